"""Gross outliers of a track: samples a tracker reported when it lost the marker.

A nozzle moves smoothly between frames, so each sample lies close to the straight line
through its two neighbours (in time): the deviation is the camera's noise plus the
path's curvature over two frame intervals. Where that deviation is more than
``OUTLIER_SIGMAS`` times the typical one (the deviations' median, as the scale of a
two-dimensional normal), the sample or one next to it is suspect; each suspect is then
judged against the median of the ``WINDOW`` samples around it, which a burst of up to
three wild frames does not move: one that lies ``OUTLIER_SIGMAS`` typical deviations
off that median is a gross outlier, left out (a dropout). Both estimators see the
same cleaned track.

For the white camera noise of a real track the threshold is never reached by chance (a
deviation of 10 sigma of a two-dimensional normal has probability exp(-50)), and a
real motion is smooth at the frame rate, so only samples that no motion could produce
are removed.
"""

from __future__ import annotations

import math

import numpy as np

OUTLIER_SIGMAS = 10.0
MAX_OUTLIER_FRACTION = 0.02  # more than this is not a glitch but a broken track
WINDOW = 7
RAYLEIGH_MEDIAN = math.sqrt(2.0 * math.log(2.0))  # median of |N(0, I_2)|


def _deviations(t: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Each sample's distance from the line through its neighbours (the first and last
    from the line through the next two, extrapolated)."""
    n = len(t)
    if n < 5:
        return np.zeros(n)
    w = (t[1:-1] - t[:-2]) / (t[2:] - t[:-2])
    first = (t[0] - t[1]) / (t[2] - t[1])
    last = (t[-1] - t[-2]) / (t[-2] - t[-3])

    def off(v: np.ndarray) -> np.ndarray:
        guess = np.empty(n)
        guess[1:-1] = v[:-2] + w * (v[2:] - v[:-2])
        guess[0] = v[1] + (v[2] - v[1]) * first
        guess[-1] = v[-2] + (v[-2] - v[-3]) * last
        return v - guess

    return np.hypot(off(x), off(y))


def gross_outliers(t: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Indices (sorted) of the gross outliers of a track (see the module docstring);
    none when more than ``MAX_OUTLIER_FRACTION`` of the samples would be (that is a
    track the model does not describe, not a glitch, and the goodness of fit says so)."""
    n = len(t)
    d = _deviations(t, x, y)
    scale = float(np.median(d)) / RAYLEIGH_MEDIAN
    if n < 2 * WINDOW or not scale > 0:
        return np.zeros(0, dtype=np.int64)
    suspects = np.flatnonzero(d > OUTLIER_SIGMAS * scale)
    if suspects.size == 0:
        return suspects
    half = WINDOW // 2
    near = np.unique(np.clip(suspects[:, None] + np.arange(-1, 2), 0, n - 1))
    lo = np.clip(near - half, 0, n - WINDOW)
    rows = lo[:, None] + np.arange(WINDOW)
    off = np.hypot(x[near] - np.median(x[rows], axis=1), y[near] - np.median(y[rows], axis=1))
    bad = near[off > OUTLIER_SIGMAS * scale]
    if bad.size > MAX_OUTLIER_FRACTION * n:
        return np.zeros(0, dtype=np.int64)
    return bad


def deviation_sigmas(t: np.ndarray, x: np.ndarray, y: np.ndarray, index: int) -> float:
    """How many typical deviations sample ``index`` lies off the line through its
    neighbours (for the warning that names it)."""
    d = _deviations(t, x, y)
    scale = float(np.median(d)) / RAYLEIGH_MEDIAN
    return float(d[index] / max(scale, 1e-300))
