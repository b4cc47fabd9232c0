"""The fit's global search: the global optimum on every valid track, balanced or not.

"Global" means no local fit, the one started at the truth included, reaches a lower
cost. The grid is dense in spin (every 0.1 rev/s: the basins of the cost are about
1 rev/s wide and the right one's dip a tenth of that), and covers long tracks, slow
and fast cameras, high spins and unknown ignition times.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import BALANCED, assert_global, noisy_track
from malinv import fit, read_track
from malinv.cli import main


def _truth(rng: np.random.Generator, spin: float) -> dict:
    return {
        "alpha": float(10 ** rng.uniform(np.log10(5e-4), np.log10(5e-3))),
        "phase": float(rng.uniform(-np.pi, np.pi)),
        "spin": spin,
    }


def _check(track, truth, free=(), near=True, fixed=BALANCED, **truth_extra):
    """The fit is global and near the truth; balanced tracks are fitted balanced
    (``fixed={"unbalance": 0}``), the unbalanced ones with the defaults (``fixed=None``)."""
    result = fit(track, free=free, fixed=fixed)
    start = dict(truth, **truth_extra)
    assert_global(track, result, start, free=free, fixed=fixed)
    assert result.converged and result.detection.detected
    if near:
        for name, value in start.items():
            est = result.parameters[name]
            assert abs(est.value - value) < 5 * est.stderr, (name, start, result)
    return result


@pytest.mark.parametrize(
    ("argv", "truth"),
    [
        (["--alpha", "0.001", "--spin", "6.9"], {"alpha": 1e-3, "phase": 0.0, "spin": 6.9}),
        (
            ["--alpha", "0.003", "--phase", "0.7", "--spin", "5.3", "--t-end", "3"],
            {"alpha": 3e-3, "phase": 0.7, "spin": 5.3},
        ),
    ],
    ids=["6.9 rev/s between the old scan points", "3 s track"],
)
def test_the_reported_tracks_fit_to_the_truth(tmp_path, argv, truth):
    out = tmp_path / "t.csv"
    assert main(["simulate", *argv, "--noise", "0.02", "--seed", "1", "-o", str(out)]) == 0
    track = read_track(out)
    _check(track, truth)


@pytest.mark.parametrize(
    "share",
    [
        pytest.param(0, id="0.3, 0.8, ..., 14.8"),
        pytest.param(1, id="the other tenths", marks=pytest.mark.slow),
    ],
)
def test_every_tenth_of_a_rev_per_second_from_0_to_15(share):
    """151 tracks, one every 0.1 rev/s: every fifth of them (0.5 rev/s apart, off the
    round numbers) by default, the other 121 in the slow run; the same tracks either
    way (each its own seed, the truths drawn in order)."""
    rng = np.random.default_rng(2026)
    for k, spin in enumerate(np.round(np.arange(0.0, 15.0001, 0.1), 1)):
        truth = _truth(rng, float(spin))
        if (k % 5 == 3) is (share == 0):
            _check(noisy_track(**truth, seed=1000 + k), truth)


@pytest.mark.parametrize(
    "t_end", [3.0, *(pytest.param(t, marks=pytest.mark.slow) for t in (2.0, 5.0, 10.0))]
)
def test_long_tracks_record_the_swing_after_burnout(t_end):
    """3 s by default; 2, 5 and 10 s in the slow run."""
    rng = np.random.default_rng(int(t_end * 10))
    for k, spin in enumerate([0.7, 5.3, 12.4]):
        truth = _truth(rng, spin)
        track = noisy_track(**truth, seed=2000 + k, t_end=t_end)
        _check(track, truth)


@pytest.mark.parametrize(
    ("rate", "spins"),
    [
        (100.0, [3.1, 18.6, 44.0]),
        pytest.param(300.0, [9.7, 31.3], marks=pytest.mark.slow),
        (3000.0, [2.2, 27.5]),
        pytest.param(10000.0, [6.4], marks=pytest.mark.slow),
    ],
)
def test_slow_and_fast_cameras(rate, spins):
    """100 Hz (spins past the Nyquist frequency) and 3 kHz by default; 300 Hz and
    10 kHz in the slow run."""
    rng = np.random.default_rng(int(rate))
    for k, spin in enumerate(spins):
        truth = _truth(rng, spin)
        track = noisy_track(**truth, seed=3000 + k, rate=rate)
        _check(track, truth)


@pytest.mark.parametrize(
    "k", [2, 4, *(pytest.param(k, marks=pytest.mark.slow) for k in (0, 1, 3))],
    ids=lambda k: f"{[22.3, 36.8, 49.5, -7.3, -31.1][k]} rev/s",
)  # fmt: skip
def test_high_and_negative_spins(k):
    """49.5 and -31.1 rev/s by default; 22.3, 36.8 and -7.3 in the slow run (the same
    tracks: the truths drawn in order)."""
    rng = np.random.default_rng(5)
    for j, spin in enumerate([22.3, 36.8, 49.5, -7.3, -31.1]):
        truth = _truth(rng, spin)
        truth["alpha"] *= 4  # the response falls as spin^-1.8
        if j == k:
            _check(noisy_track(**truth, seed=4000 + j), truth)


@pytest.mark.parametrize("ignition", [0.05, 0.4, 1.5])
def test_ignition_anywhere_in_the_track(ignition):
    rng = np.random.default_rng(int(ignition * 100))
    truth = _truth(rng, 6.6)
    track = noisy_track(**truth, seed=5000, t_end=3.0, ignition_time=ignition)
    _check(track, truth, free=["ignition_time"], ignition_time=ignition)


def test_short_tracks():
    rng = np.random.default_rng(3)
    for k, (t_end, spin) in enumerate([(0.3, 4.0), (0.3, 11.7), (0.6, 8.2)]):
        truth = _truth(rng, spin)
        truth["alpha"] = 5e-3
        track = noisy_track(**truth, seed=6000 + k, t_end=t_end)
        _check(track, truth)


UNBALANCE = {"cg_offset_x": 0.005 * 0.0254, "cg_offset_y": -0.003 * 0.0254, "tilt_x": 3e-5,
             "tilt_y": 5e-5}  # fmt: skip


def _unbalanced(truth: dict, seed: int, start: str, **kwargs):
    from malinv import simulate
    from malinv.dynamics.simulation import default_times

    t_end, rate = kwargs.pop("t_end", 1.2), kwargs.pop("rate", 1000.0)
    run = simulate("report-typical", *truth.values(), t=default_times(t_end, rate),
                   start=start, **UNBALANCE, **kwargs)  # fmt: skip
    return run.to_track(noise=0.02, seed=seed)


@pytest.mark.slow
@pytest.mark.parametrize("start", ["straight", "whirl"])
def test_unbalanced_every_half_rev_per_second_from_0_to_15(start):
    """With the unbalance in the truth (CG offset and tilt) and free in the fit."""
    rng = np.random.default_rng(2027)
    for k, spin in enumerate(np.round(np.arange(0.5, 15.0001, 0.5), 1)):
        truth = _truth(rng, float(spin))
        result = _check(_unbalanced(truth, 7000 + k, start), truth, fixed=None)
        assert result.measurement, (spin, result.warnings)


@pytest.mark.slow
def test_unbalanced_high_and_negative_spins():
    rng = np.random.default_rng(6)
    for k, spin in enumerate([22.3, 36.8, -7.3, -31.1]):
        truth = _truth(rng, spin)
        truth["alpha"] *= 4
        result = _check(_unbalanced(truth, 8000 + k, "whirl"), truth, fixed=None)
        assert result.measurement, (spin, result.warnings)


@pytest.mark.slow
@pytest.mark.parametrize("ignition", [0.05, 0.4])
def test_unbalanced_ignition_known_anywhere_in_the_track(ignition):
    rng = np.random.default_rng(int(ignition * 100) + 1)
    truth = _truth(rng, 6.6)
    track = _unbalanced(truth, 9000, "whirl", t_end=2.0, ignition_time=ignition)
    fixed = {"ignition_time": ignition}
    result = fit(track, fixed=fixed)
    assert_global(track, result, truth, fixed=fixed)
    alpha = result.parameters["alpha"]
    assert result.measurement and abs(alpha.value - truth["alpha"]) < 5 * alpha.stderr
