"""Detection: does the track show a malalignment, calibrated for the spin search?"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import BALANCED, BALANCED_AND_FREE, noisy_track
from malinv import Track, fit, load_missile, simulate
from malinv.dynamics.missile import Table
from malinv.dynamics.simulation import default_times
from malinv.parameters import MAX_ALPHA_RAD
from malinv.planning.bounds import cramer_rao

# The default fit estimates the unbalance; these checks are of the balanced fit.

INCH = 0.0254


@pytest.mark.parametrize("fixed", BALANCED_AND_FREE)
def test_pure_noise_is_not_detected_and_gets_an_upper_limit(fixed):
    """Balanced by default; with the unbalance free (the default fit: its null field
    profiles the unbalance, ten times the CPU) in the slow run."""
    result = fit(noisy_track(0.0, 0.0, 5.0, seed=11), fixed=fixed)
    det = result.detection
    assert det.detected is False and det.p_value > 0.05
    assert det.statistic < det.threshold
    alpha = result.parameters["alpha"]
    # The limit is set where alpha is least determined, at the fastest spin searched
    # (50 rev/s, one bound 5.9e-5 rad): with no signal a few bounds (2.5 here, 2.5-2.7
    # over three seeds, balanced; 2.9 here with the unbalance free).
    t = default_times()
    fastest = cramer_rao(t, {"alpha": 1e-6, "phase": 0.0, "spin": 50.0}, 0.02 * INCH,
                         free=["alpha", "phase"])["alpha"]  # fmt: skip
    assert 1.5 * fastest < det.alpha_upper95 < 3.5 * fastest, det.alpha_upper95 / fastest
    assert alpha.identifiable and alpha.ci95 == (0.0, det.alpha_upper95)
    for name in ("phase", "spin"):
        est = result.parameters[name]
        assert est.identifiable is False and est.stderr is None and est.ci95 is None
    assert "NO malalignment detected" in result.report()
    assert any("no malalignment detected" in w for w in result.warnings)
    as_json = result.to_dict()["detection"]
    assert as_json["detected"] is False and as_json["alpha_upper95"] == det.alpha_upper95


def test_a_known_spin_tightens_the_limit():
    track = noisy_track(0.0, 0.0, 5.0, seed=12)
    wide = fit(track, fixed=BALANCED).detection
    narrow = fit(track, spin_range=(4.0, 6.0), fixed=BALANCED).detection
    known = fit(track, fixed={"spin": 5.0, **BALANCED}).detection
    assert not (wide.detected or narrow.detected or known.detected)
    assert known.threshold < narrow.threshold < wide.threshold
    assert known.alpha_upper95 < narrow.alpha_upper95 < wide.alpha_upper95


def test_a_clear_malalignment_is_detected():
    result = fit(noisy_track(2e-3, 0.3, 5.0, seed=13))
    det = result.detection
    assert det.detected and det.p_value < 1e-12 and det.alpha_upper95 is None
    assert all(result.parameters[n].identifiable for n in ("alpha", "phase", "spin"))
    assert "malalignment DETECTED" in result.report()


def test_no_thrust_means_no_information_on_alpha():
    m = load_missile("report-typical")
    silent = m.with_options(thrust_n=Table(np.array([0.0, 1.0]), np.array([0.0, 0.0]), False))
    t = default_times()
    e = 0.02 * INCH * np.random.default_rng(3).standard_normal((2, len(t)))
    result = fit(Track(t, e[0], e[1], "in"), missile=silent, fixed=BALANCED)
    assert result.parameters["alpha"].identifiable is False
    assert result.parameters["alpha"].ci95 is None
    assert result.detection.detected is False and result.detection.alpha_upper95 is None
    assert "no information" in result.detection.method


def test_ignition_after_the_track_means_no_information_on_alpha():
    track = noisy_track(0.0, 0.0, 5.0, seed=14)
    result = fit(track, fixed={"ignition_time": 5.0, **BALANCED})
    assert result.parameters["alpha"].identifiable is False
    assert result.detection.threshold is None and result.detection.alpha_upper95 is None


def _binomial(n: int, p: float) -> tuple[int, int]:
    """The counts k with P(X < k) <= 0.1% and P(X > k) <= 0.1% for X ~ Bin(n, p)."""
    from scipy.stats import binom

    return int(binom.ppf(0.001, n, p)), int(binom.isf(0.001, n, p))


@pytest.mark.slow
def test_false_detections_are_not_above_the_nominal_five_percent():
    """60 pure-noise tracks (0.3 and 0.6 s, 250 and 500 Hz): at a 5% false-alarm rate
    at most 9 detections (P < 0.1%), so a rate of 20% or more fails; the rate itself
    (5.0% over 1250 tracks) is measured by benchmarks/study_detection.py."""
    rng = np.random.default_rng(1)
    hits = 0
    for k in range(60):
        t_end, rate = [(0.3, 500.0), (0.6, 250.0)][k % 2]
        track = noisy_track(
            0.0, 0.0, float(rng.uniform(0, 20)), seed=9000 + k, t_end=t_end, rate=rate
        )
        hits += fit(track).detection.detected
    assert hits <= _binomial(60, 0.05)[1] == 9, hits


@pytest.mark.slow
@pytest.mark.parametrize("spin", [0.0, 5.0, 12.0])
def test_a_malalignment_of_five_bounds_is_usually_detected(spin):
    """At alpha = 5 Cramér-Rao bounds, 10 tracks at each spin: at a power of 95% at
    least 6 are detected (P < 0.1%; the study finds 97.5% and more over 1000)."""
    t = default_times()
    crb = cramer_rao(t, {"alpha": 1e-4, "phase": 0.4, "spin": spin}, 0.02 * INCH)["alpha"]
    hits = sum(
        fit(noisy_track(5 * crb, 0.4, spin, seed=9500 + k), fixed=BALANCED).detection.detected
        for k in range(10)
    )
    assert hits >= _binomial(10, 0.95)[0] == 6, (spin, crb, hits)


@pytest.mark.slow
def test_the_upper_limit_covers():
    """At alpha = 1 bound (mostly undetected; 30 tracks), the 95% upper limit is above
    the truth in at least the share of the undetected tracks that a 95% coverage
    reaches with probability 99.9%. Fitted balanced, as the bound is."""
    t = default_times()
    crb = cramer_rao(t, {"alpha": 1e-4, "phase": 0.4, "spin": 6.0}, 0.02 * INCH)["alpha"]
    limits = []
    for k in range(30):
        det = fit(noisy_track(crb, 0.4, 6.0, seed=9700 + k), fixed=BALANCED).detection
        if not det.detected:
            limits.append(det.alpha_upper95)
    assert len(limits) >= 20
    covered = int(np.sum(np.array(limits) >= crb))
    assert covered >= _binomial(len(limits), 0.95)[0], (covered, len(limits))


@pytest.mark.parametrize(
    "spin, bounds, case, index",
    [
        (5.0, 10.0, 7, 0),
        pytest.param(10.0, 6.0, 10, 1, marks=pytest.mark.slow),
    ],
)
def test_a_weak_malalignment_not_detected_with_the_unbalance_free_is_below_the_limit(
    spin, bounds, case, index
):
    """A balanced missile's weak malalignment (6-10 balanced bounds), fitted by the
    default fit (the unbalance free), is not detected on these tracks of
    ``benchmarks/study_ambiguity.py`` (the same seeds); its upper limit must still lie
    above the truth. It did not when the limit was taken only over the spins where the
    unbalance alone fits best (the weak malalignment's drift is absorbed there by the
    unbalance's templates): 0 of 15 such tracks at 5 rev/s and 10 bounds covered,
    1 of 23 at 10 rev/s and 6 bounds, these two among them."""
    rng = np.random.default_rng([20261216, case, index])
    alpha = bounds * cramer_rao(default_times(), {"alpha": 1e-4, "phase": 0.4, "spin": spin},
                                0.02 * INCH)["alpha"]  # fmt: skip
    phase = float(rng.uniform(-np.pi, np.pi))
    track = simulate("report-typical", alpha, phase, spin).to_track(0.02, seed=rng)
    det = fit(track).detection
    assert not det.detected
    assert alpha < det.alpha_upper95 < MAX_ALPHA_RAD, (alpha, det.alpha_upper95)
    # The limit is the largest over every spin the data allow (5-6e-4 rad here, 60-120
    # times alpha: a fast spin barely responds to alpha); the stand's spin range,
    # as the report advises, detects it.
    assert fit(track, spin_range=(spin - 1.0, spin + 1.0)).detection.detected
