"""The filter's memory: a pass keeps of each sample's covariance only what is read.

A pass used to keep every sample's whole covariance (n n doubles: 1.2 GB at a million
samples); the filter's history reads only the variances and cov(a, b), and a pass
asked for those (:func:`malinv.estimation.ukf.history_kept`) keeps n + 1.
"""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest

import malinv
from malinv.dynamics.missile import load_missile
from malinv.dynamics.simulation import Setup
from malinv.estimation import ukf

INCH = 0.0254


def _case(n: int, extras: tuple[str, ...] = ()):
    """``n`` samples at 1 kHz of a 3 mrad, 5.3 rev/s firing, and a prior near it."""
    m = load_missile("report-typical")
    t = np.arange(n) / 1000.0
    track = malinv.simulate(m, 3e-3, 0.7, 5.3, t=t).to_track(0.02, 3)
    meas = np.stack([track.x, track.y], axis=1)
    layout = ukf.Layout(extras, (0.0, 1.0, 0.0, 0.0))
    x0 = np.zeros(layout.n)
    x0[5], x0[6], x0[7] = 2 * math.pi * 5.25, 2e-3, 2e-3
    var = [1e-18] * 3 + [1e-16] * 2 + [(2 * math.pi * 0.1) ** 2, 1e-4, 1e-4]
    var += [1e-4] * len(extras)
    R = np.eye(2) * (0.02 * INCH) ** 2
    return Setup(m), layout, t, meas, x0, np.diag(var), np.array([1.0, 0, 0, 0]), R


def test_the_kept_elements_are_the_whole_covariances_elements():
    args = _case(200, ("offset_x",))
    n = args[1].n
    whole = ukf.run_fast(*args)
    lean = ukf.run_fast(*args, kept=ukf.history_kept(n))
    assert whole.P.shape == (200, n, n) and lean.P_kept.shape == (200, n + 1)
    for r, c in [(5, 5), (6, 6), (7, 7), (6, 7), (7, 6), (n - 1, n - 1)]:
        assert np.array_equal(lean.cov(r, c), whole.P[:, r, c])
    assert np.array_equal(lean.x, whole.x) and np.array_equal(lean.P_end, whole.P_end)
    assert np.array_equal(lean.nis, whole.nis, equal_nan=True)
    with pytest.raises(ValueError, match="not kept"):
        lean.cov(0, 1)
    with pytest.raises(ValueError, match="only some"):
        lean.P  # noqa: B018
    with pytest.raises(ValueError, match="indices"):
        ukf.run_fast(*args, kept=np.array([n * n]))


def test_filterpy_keeps_the_same_elements():
    """The reference (35 ms a step) over 6 samples, asked for the same elements."""
    args = _case(6)
    kept = ukf.history_kept(args[1].n)
    fast = ukf.run_fast(*args, kept=kept)
    ref = ukf.run_filterpy(*args, kept=kept)
    assert ref.P_kept.shape == fast.P_kept.shape
    assert np.max(np.abs(fast.P_kept - ref.P_kept)) < 1e-9 * np.max(np.abs(ref.P_kept))


def test_a_pass_allocates_a_small_constant_a_sample():
    """At 1200 samples and 8 states: x (n), the kept elements (n + 1), the innovation
    (2), S (3), the NIS and the clock's copy, 8 bytes each: 192 bytes a sample; the
    whole covariance adds n n - n - 1 = 55 doubles."""
    N = 1200
    args = _case(N)
    n = args[1].n
    ukf.run_fast(*args)  # the library loaded, outside the count
    peaks = {}
    for name, kept in (("lean", ukf.history_kept(n)), ("whole", None)):
        tracemalloc.start()
        ukf.run_fast(*args, kept=kept)
        peaks[name] = tracemalloc.get_traced_memory()[1] / N
        tracemalloc.stop()
    assert 8 * (2 * n + 8) <= peaks["lean"] <= 8 * (2 * n + 8) + 16
    assert peaks["whole"] >= peaks["lean"] + 8 * (n * n - n - 1)


def test_the_filter_allocates_a_small_constant_a_sample():
    """A whole filter (every pass, the verdicts, the history) of 12001 samples at 10
    kHz: 594 bytes a sample at its peak (1266 when each pass kept every covariance)."""

    def track(rate: float):
        t = np.arange(round(1.2 * rate) + 1) / rate
        return malinv.simulate("report-typical", 3e-3, 0.7, 5.3, t=t).to_track(0.02, 1)

    malinv.filter(track(1000.0))  # the library and the caches, outside the count
    long = track(10000.0)
    tracemalloc.start()
    malinv.filter(long)
    peak = tracemalloc.get_traced_memory()[1] / len(long.t)
    tracemalloc.stop()
    assert peak < 650
