"""Goodness of fit: a warning whenever the model does not describe the track, and
(almost) never on an honest one."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import BALANCED, noisy_track
from malinv import Track, fit
from malinv.dynamics.simulation import default_times

# The default fit estimates the unbalance; these checks are of the balanced fit.

INCH = 0.0254


def _noise(seed: int, n: int) -> np.ndarray:
    return 0.02 * INCH * np.random.default_rng(seed).standard_normal((2, n))


def _synthetic(kind: str) -> Track:
    t = default_times()
    e = _noise(7, len(t))
    shapes = {
        "constant": (0.5 * INCH + 0 * t, 0 * t),
        "sine": (
            0.8 * INCH * np.sin(2 * np.pi * 3.0 * t),
            0.3 * INCH * np.cos(2 * np.pi * 3.0 * t),
        ),
        "random walk": tuple(np.cumsum(_noise(8, len(t)) * 5, axis=1)),
        "drift": (0.4 * INCH * t, -0.25 * INCH * t),
    }
    x, y = shapes[kind]
    return Track(t, x + e[0], y + e[1], "in")


@pytest.mark.parametrize(
    ("kind", "fixed"),
    [
        pytest.param("constant", BALANCED, id="constant-balanced"),
        pytest.param("sine", BALANCED, id="sine-balanced"),
        *(
            pytest.param(k, None, id=f"{k}-unbalance free", marks=pytest.mark.slow)
            for k in ("constant", "sine", "random walk", "drift")
        ),
    ],
)
def test_tracks_the_model_cannot_make_are_not_measurements(kind, fixed):
    """A constant offset and a sine fitted balanced by default; all four with the
    unbalance free (the default fit) in the slow run. Each flagged fit searches the
    whole spin range; with the unbalance free that takes 5-11 times the CPU (18 s for
    the constant offset on a loaded machine)."""
    result = fit(_synthetic(kind), fixed=fixed)
    assert not result.goodness.ok and not result.measurement
    assert any("not a measurement" in w for w in result.warnings)
    assert "NOT A MEASUREMENT" in result.report()
    assert result.to_dict()["measurement"] is False


@pytest.mark.parametrize(
    ("simulated", "fitted"),
    [
        ({"missile": "report-typical"}, {"missile": "report-square-wave"}),
        ({"missile": "report-square-wave"}, {"missile": "report-typical"}),
        ({"units": "report"}, {"units": "consistent"}),
        ({"units": "consistent"}, {"units": "report"}),
    ],
    ids=["typical fitted as square wave", "square wave fitted as typical",
         "report units fitted as consistent", "consistent fitted as report units"],
)  # fmt: skip
@pytest.mark.parametrize(
    ("k", "alpha", "spin"),
    [(0, 2e-3, 5.3), pytest.param(1, 3e-3, 2.0, marks=pytest.mark.slow)],
    ids=["2 mrad at 5.3 rev/s", "3 mrad at 2 rev/s"],
)
def test_a_wrong_missile_or_wrong_units_is_not_a_measurement(simulated, fitted, k, alpha, spin):
    """Two tracks each (the second in the slow run: each flagged fit searches the
    whole spin range, 2-5 s). (At high spin and small alpha a report-unit track can be
    indistinguishable from a consistent one with a smaller alpha: no test can or
    should fire there.)"""
    track = noisy_track(alpha, 0.6, spin, seed=40 + k, **simulated)
    result = fit(track, fixed=BALANCED, **fitted)
    assert not result.goodness.ok, (simulated, fitted, alpha, spin, result)
    assert not result.measurement and result.goodness.on_bound == ()


def test_stated_camera_noise_far_below_the_residuals_warns():
    track = noisy_track(2e-3, 0.6, 5.3, seed=3, noise=0.05)
    assert fit(track, noise=0.05, fixed=BALANCED).goodness.ok
    loud = fit(track, noise=0.02, fixed=BALANCED)
    assert not loud.goodness.ok and loud.goodness.noise_ratio == pytest.approx(2.5, rel=0.05)
    assert any("times the stated camera noise" in w for w in loud.warnings)


def test_a_solution_on_a_bound_is_not_a_measurement():
    track = noisy_track(2e-3, 0.6, 12.0, seed=4)
    result = fit(track, spin_range=(12.03, 14.0), fixed=BALANCED)  # the optimum, 12, just outside
    assert "spin" in result.goodness.on_bound and not result.measurement


@pytest.mark.slow
def test_honest_tracks_almost_never_warn():
    """100 honest tracks (spins 0-20 rev/s, 0.5-5 mrad, three noise levels, 0.6-3 s,
    250 Hz-2 kHz): at a warning rate of 1% at most 4 warn (P < 0.1%), so a rate of 10%
    fails."""
    from scipy.stats import binom

    rng = np.random.default_rng(99)
    warned = []
    for k in range(100):
        alpha = float(10 ** rng.uniform(np.log10(5e-4), np.log10(5e-3)))
        spin = float(rng.uniform(0.0, 20.0))
        kw = {
            "noise": float(rng.choice([0.01, 0.02, 0.05])),
            "t_end": float(rng.choice([0.6, 1.2, 3.0])),
            "rate": float(rng.choice([250.0, 1000.0, 2000.0])),
        }
        track = noisy_track(alpha, float(rng.uniform(-np.pi, np.pi)), spin, seed=7000 + k, **kw)
        result = fit(track)
        if not result.goodness.ok:
            warned.append((alpha, spin, kw, result.goodness.reasons))
    assert len(warned) <= binom.isf(0.001, 100, 0.01), warned  # 5 of 100 at a 1% rate
