"""Uncertainty: covariances against Monte Carlo and the Cramér-Rao bound, the
robust-loss sandwich, wrapped phase intervals, flags from detection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import BALANCED, noisy_track
from malinv import Track, fit
from malinv.dynamics.simulation import default_times
from malinv.parameters import BALANCED_FREE, DEFAULT_FREE
from malinv.planning.bounds import cramer_rao

# The default fit estimates the unbalance; these checks are of the balanced fit.

INCH = 0.0254


@pytest.mark.parametrize("unbalance", ["free", "fixed"])
def test_stderr_matches_the_cramer_rao_bound(unbalance):
    """At the truth the reported standard errors are the bound's to within 10%, with
    the unbalance free (the default) and fixed (``fixed={"unbalance": 0}``), each
    against the bound of its own free set."""
    truth = {"alpha": 3e-3, "phase": 0.7, "spin": 5.3}
    free = DEFAULT_FREE if unbalance == "free" else BALANCED_FREE
    bound = cramer_rao(default_times(), truth, 0.02 * INCH, free=free)
    track = noisy_track(**truth, seed=31)
    result = fit(track, fixed=None if unbalance == "free" else {"unbalance": 0})
    assert result.names == free
    for name, crb in bound.items():
        crb = crb / INCH if name.startswith("cg_offset") else crb  # the track's unit
        assert result.parameters[name].stderr == pytest.approx(crb, rel=0.1), name


@pytest.mark.slow
def test_robust_stderr_follows_the_scatter_of_glitched_tracks():
    """Huber's sandwich with the loss weights: on tracks with 3% glitches of 1 in the
    soft_l1 standard error agrees with the Monte Carlo scatter (40 tracks) to within
    the scatter's own uncertainty (about 11% at 40)."""
    rng = np.random.default_rng(5)
    values, errors = [], []
    for k in range(40):
        track = noisy_track(3e-3, 0.7, 5.3, seed=3100 + k)
        x = track.x.copy()
        bad = rng.choice(len(x), 36, replace=False)
        x[bad] += rng.choice([-1.0, 1.0], 36) * INCH
        result = fit(
            Track(track.t, x, track.y, "in"), loss="soft_l1", fixed={"spin": 5.3, **BALANCED}
        )
        values.append(result.parameters["alpha"].value)
        errors.append(result.parameters["alpha"].stderr)
    ratio = np.std(values, ddof=1) / np.mean(errors)
    assert 0.75 < ratio < 1.3, ratio


def test_phase_intervals_wrap_through_pi():
    result = fit(noisy_track(2e-4, 3.14, 5.0, seed=32))
    phase = result.parameters["phase"]
    lo, hi = phase.ci95
    assert -math.pi < lo <= math.pi and -math.pi < hi <= math.pi
    width = (hi - lo) % (2 * math.pi)
    assert width == pytest.approx(2 * 1.96 * phase.stderr, rel=1e-3)
    assert lo > hi  # the interval runs through pi


@pytest.mark.slow
def test_identifiability_follows_detection_everywhere():
    """From a half to eight bounds (12 tracks, each a weak track's full search of
    1.5 s): phase and spin are determined exactly when the malalignment is detected
    (no separate significance test to flip them)."""
    t = default_times()
    crb = cramer_rao(t, {"alpha": 1e-4, "phase": 0.4, "spin": 6.0}, 0.02 * INCH)["alpha"]
    seen = set()
    for k, factor in enumerate(np.geomspace(0.5, 8.0, 12)):
        result = fit(noisy_track(factor * crb, 0.4, 6.0, seed=3300 + k), fixed=BALANCED)
        detected = result.detection.detected
        seen.add(detected)
        for name in ("phase", "spin"):
            est = result.parameters[name]
            assert est.identifiable is detected, (factor, name)
            assert (est.stderr is not None) is detected
    assert seen == {True, False}
