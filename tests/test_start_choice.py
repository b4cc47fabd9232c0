"""The fit's choice of the start model (issue 16): by marginal likelihood, and in the
standard errors.

On a straight-start track with a CG 0.005 in off the axis the equilibrium start, its CG
offset near zero, describes the noise about as well (2-3.5 noise variances worse on
the noise-free track at 5-10 rev/s) with the parameters pinned about 20 times tighter
(its CG offset sets its start's tilt). Chosen by likelihood alone it won 18% of such
tracks at 5 rev/s and 30% at 10, with alpha 1.2 and 0.9 bounds low and a standard
error that did not know: 91% coverage. Chosen by marginal likelihood, with the
choice's spread in the covariance, it is the truth's start's fit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import binom, chi2

from malinv import fit, simulate
from malinv.dynamics.simulation import default_times
from malinv.estimation.uncertainty import start_choice_covariance, start_score
from malinv.parameters import DEFAULT_FREE
from malinv.planning.bounds import cramer_rao

INCH = 0.0254
ALPHA, PHASE, NOISE = 2e-3, 0.4, 0.02
UNBALANCE = {"cg_offset_x": 0.005 * INCH, "tilt_x": 3e-5, "tilt_y": 5e-5}


def test_the_score_is_the_fit_plus_the_log_posterior_volume():
    """``c / sigma^2 + log det(J^T J) / 2``: a Jacobian twice as steep in every one of
    its p columns pins the parameters 2^p times tighter, log 2 per column; a direction
    the data do not determine counts at the identifiability limit, not as infinite."""
    rng = np.random.default_rng(5)
    jac = rng.normal(size=(200, 3))
    base = start_score(0.0, jac, 1.0)
    assert base == pytest.approx(0.5 * np.linalg.slogdet(jac.T @ jac)[1], rel=1e-12)
    assert start_score(0.0, 2 * jac, 1.0) - base == pytest.approx(3 * math.log(2), rel=1e-12)
    assert start_score(8.0, jac, 2.0) - base == pytest.approx(2.0, rel=1e-12)
    flat = np.column_stack([jac[:, 0], jac[:, 0], jac[:, 2]])
    assert math.isfinite(start_score(0.0, flat, 1.0))


def test_the_choice_adds_the_spread_of_the_starts_the_track_allows():
    """Equally likely starts add the mean of ``d d^T``; one 50 log units less likely
    adds nothing."""
    d = np.array([[0.0, 0.0], [1.0, 2.0]])
    assert start_choice_covariance(d, np.array([3.0, 3.0])) == pytest.approx(
        0.5 * np.array([[1.0, 2.0], [2.0, 4.0]]), rel=1e-12
    )
    assert np.abs(start_choice_covariance(d, np.array([0.0, 50.0]))).max() < 1e-21


def _track(spin: float, seed):
    run = simulate("report-typical", ALPHA, PHASE, spin, t=default_times(1.2), **UNBALANCE)
    return run.to_track(noise=NOISE, seed=seed)


def test_a_straight_track_the_equilibrium_fits_about_as_well_keeps_its_start():
    """Seed 14 at 5 rev/s: the equilibrium start fitted it better by likelihood and
    read alpha 3.5 urad low with a standard error of 1.24 urad (2.8 standard errors
    off). By marginal likelihood the fit keeps the straight start, and alpha's interval
    covers the truth."""
    result = fit(_track(5.0, 14))
    alpha = result.parameters["alpha"]
    assert result.start == "straight"
    assert alpha.ci95[0] <= ALPHA <= alpha.ci95[1], (alpha.value, alpha.stderr)


@pytest.mark.slow
def test_alphas_coverage_and_scatter_with_the_unbalance_free():
    """100 seeded straight-start tracks at 10 rev/s (of ``benchmarks/study_unbalance.py``'s
    missile): alpha's 95% intervals cover the truth within the binomial 95% range of a
    93-97% coverage, the scatter's ratio to the bound is within 10% (its chi-square 95%
    interval meets 0.9-1.1), the mean standard error within 10% of the bound, and the
    fit keeps the truth's start on at least 90% (by likelihood alone: 70%)."""
    runs, spin = 100, 10.0
    truth = {"alpha": ALPHA, "phase": PHASE, "spin": spin, **UNBALANCE}
    bound = cramer_rao(default_times(1.2), truth, NOISE * INCH, free=DEFAULT_FREE)["alpha"]
    rng = np.random.default_rng(16)
    errors, se, covered, straight = [], [], 0, 0
    for _ in range(runs):
        result = fit(_track(spin, rng))
        alpha = result.parameters["alpha"]
        errors.append(alpha.value - ALPHA)
        se.append(alpha.stderr)
        covered += alpha.ci95[0] <= ALPHA <= alpha.ci95[1]
        straight += result.start == "straight"
    assert binom.ppf(0.025, runs, 0.93) <= covered <= binom.ppf(0.975, runs, 0.97), covered
    ratio = float(np.std(errors, ddof=1)) / bound
    assert ratio * math.sqrt((runs - 1) / chi2.ppf(0.975, runs - 1)) <= 1.1, ratio
    assert ratio * math.sqrt((runs - 1) / chi2.ppf(0.025, runs - 1)) >= 0.9, ratio
    assert float(np.mean(se)) / bound == pytest.approx(1.0, abs=0.1)
    assert straight >= 90, straight
