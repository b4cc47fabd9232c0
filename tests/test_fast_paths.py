"""The estimators take their fast path wherever it holds: correlated (AR(1)) camera
noise is judged prewhitened, so the fit trusts its first stage as on white noise, and
the filter's trust test is made at a least-squares optimum, so it holds at low spin.
Counted in starts and passes, not timed (the times are in ``benchmarks/``)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import lfilter

from conftest import BALANCED, BALANCED_AND_FREE
from malinv import FitOptions, Track, fit, simulate
from malinv import filter as run_filter
from malinv.dynamics.simulation import default_times
from malinv.estimation import filtering, goodness, lsq, search
from malinv.estimation.pipeline import prepare

# The default fit estimates the unbalance; these checks are of the balanced fit.

INCH = 0.0254
N = 1201


def _ar1(rho: float, seed: int, n: int = N, sigma: float = 1.0) -> np.ndarray:
    """Stationary AR(1) noise of marginal sd ``sigma`` on two axes."""
    e = np.random.default_rng(seed).normal(0.0, sigma, (2, n))
    if rho == 0:
        return e
    out = np.empty_like(e)
    for j in range(2):
        out[j, 0] = e[j, 0]
        out[j, 1:], _ = lfilter([np.sqrt(1 - rho**2)], [1.0, -rho], e[j, 1:], zi=[rho * e[j, 0]])
    return out


def _assess(t: np.ndarray, r: np.ndarray) -> goodness.Goodness:
    n = len(t)
    sigma = float(np.sqrt(r @ r / (2 * n - 3)))
    return goodness.assess(t, r, n, 2 * n - 3, sigma, None, (), 1.0, "m")


@pytest.mark.parametrize("rho", [-0.5, 0.3, 0.6, 0.9])
def test_prewhitened_ar1_noise_passes_where_the_raw_noise_fails(rho):
    t = default_times()
    for seed in range(3):
        r = _ar1(rho, seed).ravel()
        white = goodness.prewhitened(r, N)
        assert not _assess(t, r).ok and _assess(t, white).ok
        assert abs(goodness.autocorrelation(white[:N], 1)[0]) < 0.06
        assert np.std(white) == pytest.approx(np.std(r), rel=0.1)  # the same variance


def test_white_residuals_are_left_nearly_as_they_are():
    r = _ar1(0.0, 4).ravel()
    white = goodness.prewhitened(r, N)
    assert np.max(np.abs(white - r)) < 0.2 * np.max(np.abs(r))
    assert _assess(default_times(), white).ok


@pytest.mark.parametrize("kind", ["drift", "smooth swing", "line", "random walk"])
def test_a_model_miss_still_fails_once_prewhitened(kind):
    t = default_times()
    e = _ar1(0.0, 5)
    misses = {
        "drift": np.array([1.5 * t**2, -t]),
        "smooth swing": np.array([np.sin(2 * np.pi * 0.8 * t), np.cos(2 * np.pi * 0.8 * t)]),
        # about 80 noise variances in one line of the periodogram
        "line": 0.26 * np.array([np.cos(2 * np.pi * 40 * t), np.sin(2 * np.pi * 40 * t)]),
        "random walk": np.cumsum(_ar1(0.0, 6), axis=1) * 0.3,
    }
    r = (e + misses[kind]).ravel()
    verdict = _assess(t, goodness.prewhitened(r, N))
    assert not verdict.ok
    if kind == "line":
        assert verdict.line_p < goodness.WHITENESS_P
        assert verdict.line_frequency == pytest.approx(40, abs=0.5)


@pytest.fixture(scope="module")
def ar1_tracks():
    run = simulate("report-typical", 3e-3, 0.7, 5.3)
    clean = run.to_track(0.0)
    out = []
    for rho, seed in [(0.5, 1), (0.9, 2)]:
        e = _ar1(rho, seed, len(clean.t), 0.02 * INCH)
        out.append((rho, Track(clean.t.copy(), clean.x + e[0], clean.y + e[1], "in")))
    return out


def test_a_track_with_ar1_camera_noise_is_fitted_from_the_first_stage(ar1_tracks):
    for rho, track in ar1_tracks:
        result = fit(track)
        # The first stage's local fits only (the white track's; every stage's before).
        assert result.n_starts <= search.N_LOCAL
        assert abs(result.value("alpha") - 3e-3) < 4 * result.parameters["alpha"].stderr / (1 - rho)
        # Not a measurement by the white-noise checks, and said to be the camera's noise.
        assert not result.goodness.ok
        (why,) = [w for w in result.warnings if "not a measurement" in w]
        assert "The residuals point to the cause: camera noise correlated in time" in why


@pytest.mark.slow
def test_the_first_stage_on_ar1_noise_finds_the_exhaustive_searchs_optimum(ar1_tracks):
    for _, track in ar1_tracks:
        fast = fit(track, fixed=BALANCED)
        full = fit(track, fixed=BALANCED, options=FitOptions(exhaustive=True))
        for name in ("alpha", "phase", "spin"):
            stderr = full.parameters[name].stderr
            assert abs(fast.value(name) - full.value(name)) < 1e-4 * stderr


@pytest.mark.parametrize("fixed", BALANCED_AND_FREE)
def test_correlated_noise_is_not_taken_for_a_wrong_basin(fixed):
    # Local fits in the wrong basins of the spin, with AR(1) camera noise: the residual
    # holds the true spiral's wobble, prewhitened or not; the right basin is trusted.
    # Balanced by default; with the unbalance free (the default fit's problem: 15 times
    # the CPU) in the slow run.
    run = simulate("report-typical", 3e-3, 0.7, 5.3)
    clean = run.to_track(0.0)
    e = _ar1(0.5, 7, len(clean.t), 0.02 * INCH)
    track = Track(clean.t.copy(), clean.x + e[0], clean.y + e[1], "in")
    prep = prepare(track, None, (), fixed, "consistent", False, None, None, "auto",
                   FitOptions().control)  # fmt: skip
    p, s = prep.problem, prep.search
    wrong = 0
    for spin in (3.6, 4.4, 5.3, 6.2, 7.0):
        x0 = p.vector(dict(p.values, alpha=3e-3, phase=0.7, spin=spin))
        sol = lsq.solve(p.residual, p.residual_and_jacobian, x0, s.lower, s.upper)
        right = abs(p.full(sol.x)["spin"] - 5.3) < 0.05
        wrong += not right
        assert s.trusted(sol.residual, s.verdict(sol.residual, sol.x)) is right
    assert wrong >= 3


def _low_spin_filters_accept_their_first_start(spin: float, seeds: range) -> None:
    for seed in seeds:
        run = simulate(
            "report-typical",
            2e-3,
            math.remainder(0.7 + seed, 2 * math.pi),
            spin,
            t=default_times(0.9, 1000.0),
        )
        result = run_filter(run.to_track(0.02, seed))
        # one first pass, then the second passes (at most NOISE_ITERATIONS)
        assert result.n_starts <= 1 + filtering.NOISE_ITERATIONS
        assert abs(result.value("spin") - spin) < 4 * result.parameters["spin"].stderr


def test_the_filter_at_0_rev_s_accepts_its_first_start():
    # Seeds 0, 2, 3 and 5 failed the trust test at the first pass's estimate and ran six
    # more passes from the other starts.
    _low_spin_filters_accept_their_first_start(0.0, range(6))


@pytest.mark.slow
@pytest.mark.parametrize("spin", [0.0, 0.25, 0.5, 1.0, 2.0])
def test_the_filter_at_low_spin_accepts_its_first_start(spin):
    _low_spin_filters_accept_their_first_start(spin, range(6, 30))
