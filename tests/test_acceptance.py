"""Acceptance against a spec on alpha: the three verdicts, at their boundaries."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

import malinv
from conftest import BALANCED
from malinv import batch
from malinv.cli import main
from malinv.estimation.acceptance import alpha_limits, judge, parse_spec
from malinv.estimation.uncertainty import t_quantile

DATA = Path(__file__).parents[1] / "data"
CONTRACT = {"spec", "unit", "verdict", "reason"}
# The tracks here are of a balanced missile; the checks of the verdicts over many fits
# and of a wrong missile fit them balanced (a quarter of the CPU of the default fit, which
# estimates the unbalance too).


@pytest.fixture(scope="module")
def detected():
    return malinv.fit(DATA / "track_5rps.csv")


@pytest.fixture(scope="module")
def not_detected():
    track = malinv.simulate("report-typical", 0.0, 0.0, 5.0).to_track(0.02, seed=11)
    return malinv.fit(track, fixed={"spin": 5.0})  # the spin known: a quick fit


def _above(x: float) -> float:
    return float(np.nextafter(x, math.inf))


def _below(x: float) -> float:
    return float(np.nextafter(x, -math.inf))


@pytest.mark.parametrize(
    "text, rad",
    [("0.5mrad", 5e-4), ("500urad", 5e-4), ("500 µrad", 5e-4), (" 5e-4 rad ", 5e-4),
     ("0.03deg", 0.03 * math.pi / 180), ("2.5E-1 mrad", 2.5e-4), (0.002, 0.002)],
)  # fmt: skip
def test_a_spec_is_a_value_with_an_angle_unit(text, rad):
    assert parse_spec(text) == pytest.approx(rad, rel=1e-15)


@pytest.mark.parametrize(
    "text, problem",
    [("0.5", "expected a value with an angle unit"), ("0.5 kg", "is not an angle"),
     ("1 furlong", "unknown unit"), ("-1mrad", "must be positive"), ("0mrad", "must be positive"),
     ("mrad", "expected a value"), (math.nan, "must be positive"), (True, "expected an angle")],
)  # fmt: skip
def test_a_bad_spec_is_one_line_naming_the_flag(text, problem):
    with pytest.raises(malinv.InputError, match=problem) as err:
        parse_spec(text)
    assert str(err.value).startswith("command line: --spec: ") and "\n" not in str(err.value)


def test_a_detected_alpha_has_one_sided_95_percent_limits(detected):
    est = detected.parameters["alpha"]
    lower, upper = alpha_limits(detected)
    q = t_quantile(detected.dof, 0.95)
    assert q == pytest.approx(stats.t.ppf(0.95, detected.dof), rel=1e-9)  # one-sided 95%
    se = max(est.stderr, est.stderr_hac)
    assert lower == pytest.approx(est.value - q * se, rel=1e-15)
    assert upper == pytest.approx(est.value + q * se, rel=1e-15)
    assert est.ci95[0] < lower < est.value < upper < est.ci95[1]  # inside the two-sided 95%


def test_the_three_verdicts_of_a_detected_alpha_at_their_boundaries(detected):
    lower, upper = alpha_limits(detected)
    cases = [
        (_above(upper), "PASS"), (upper, "INCONCLUSIVE"), (0.5 * (lower + upper), "INCONCLUSIVE"),
        (lower, "INCONCLUSIVE"), (_below(lower), "FAIL"), (1e-9, "FAIL"), (1.0, "PASS"),
    ]  # fmt: skip
    for spec, verdict in cases:
        a = judge(detected, spec)
        assert a.verdict == verdict, (spec, a)
        assert (a.lower95, a.upper95) == (lower, upper)
    assert "is below the spec" in judge(detected, 1.0).reason
    assert "is above the spec" in judge(detected, 1e-9).reason
    assert "do not clear the spec" in judge(detected, upper).reason


def test_a_non_detection_passes_below_its_upper_limit_and_never_fails(not_detected):
    det = not_detected.detection
    assert not det.detected and det.alpha_upper95 > 0
    assert alpha_limits(not_detected) == (0.0, det.alpha_upper95)
    assert judge(not_detected, _above(det.alpha_upper95)).verdict == "PASS"
    assert judge(not_detected, det.alpha_upper95).verdict == "INCONCLUSIVE"
    for spec in np.geomspace(1e-9, det.alpha_upper95, 20):
        assert judge(not_detected, float(spec)).verdict == "INCONCLUSIVE"


def test_an_ambiguous_spin_takes_the_interval_over_every_candidate(detected):
    est = detected.parameters["alpha"]
    wide = replace(est, ci95=(0.001, 0.005))
    cand = malinv.estimation.detection.SpinCandidate(14.0, 0.002, 3.0)
    result = replace(detected, parameters={**detected.parameters, "alpha": wide},
                     spin_candidates=(cand, cand))  # fmt: skip
    assert alpha_limits(result) == (0.001, 0.005)
    assert judge(result, 0.0031).verdict == "INCONCLUSIVE"
    assert judge(result, _above(0.005)).verdict == "PASS"
    assert judge(result, _below(0.001)).verdict == "FAIL"


def test_a_result_that_is_not_a_measurement_is_inconclusive_and_says_why(detected):
    text = "the estimator did not converge (iteration limit), so the values are not a measurement."
    failed = replace(detected, converged=False, not_a_measurement=(text,))
    for spec in (1e-9, 1.0):
        a = judge(failed, spec)
        assert a.verdict == "INCONCLUSIVE"
        assert a.reason == "not a measurement: the estimator did not converge (iteration limit)"


@pytest.mark.slow  # the search goes exhaustive on a track the model does not describe
def test_a_wrong_missile_is_inconclusive_whatever_the_spec():
    result = malinv.fit(DATA / "track_5rps.csv", missile="report-square-wave", fixed=BALANCED)
    assert not result.measurement
    for spec in ("1urad", "1rad"):
        a = result.with_spec(spec).acceptance
        assert a.verdict == "INCONCLUSIVE"
        assert a.reason.startswith("not a measurement: the model does not describe this track")


def test_a_fixed_alpha_is_inconclusive(detected):
    fixed = replace(detected, parameters={**detected.parameters,
                    "alpha": replace(detected.parameters["alpha"], free=False)})  # fmt: skip
    a = judge(fixed, 1.0)
    assert (a.verdict, a.upper95) == ("INCONCLUSIVE", None)
    assert a.reason == "alpha is fixed, not measured"


def test_the_json_and_the_report_carry_the_verdict(detected):
    plain = detected.to_dict()
    assert "acceptance" not in plain and detected.acceptance is None
    judged = detected.with_spec("0.5mrad")
    out = judged.to_dict()["acceptance"]
    assert CONTRACT <= set(out) and out["unit"] == "rad" and out["spec"] == 5e-4
    assert out["verdict"] == "FAIL" and out["lower95"] == alpha_limits(detected)[0]
    line = judged.report().splitlines()[2]
    assert line.startswith("  acceptance: FAIL against the spec alpha < 0.5 mrad (the 95% lower")
    assert judged.with_spec(None).acceptance is None


def test_the_command_line_gives_the_verdict(capsys):
    assert main(["fit", str(DATA / "track_5rps.csv"), "--spec", "3.1mrad", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)["acceptance"]
    assert out["verdict"] == "PASS" and out["spec"] == pytest.approx(3.1e-3, rel=1e-15)
    assert main(["fit", str(DATA / "track_5rps.csv"), "--spec", "3"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "argument --spec: expected a value with an angle unit" in err


def test_the_filter_gives_the_verdict(capsys):
    assert main(["filter", str(DATA / "log_hot_motor.csv"), "--spec", "1mrad"]) == 0
    assert "  acceptance: FAIL against the spec alpha < 1 mrad" in capsys.readouterr().out


def test_batch_rows_carry_the_verdict_the_limits_and_the_length_unit(detected, tmp_path):
    tracks = [DATA / "track_5rps.csv", DATA / "track_15rps_mm.csv", tmp_path / "missing.csv"]
    result = batch.fit_many(tracks, spec="3.1mrad")
    ok, mm, bad = result.rows
    assert ok["length_unit"] == "in" and mm["length_unit"] == "mm"
    assert float(ok["alpha_lower95"]) == alpha_limits(detected)[0]
    assert float(ok["alpha_upper95"]) == alpha_limits(detected)[1]
    assert ok["acceptance"] == "PASS" and float(ok["spec"]) == pytest.approx(3.1e-3, rel=1e-15)
    assert mm["acceptance"] in ("PASS", "FAIL", "INCONCLUSIVE")
    assert bad["status"] == "error" and bad["acceptance"] == bad["length_unit"] == ""
    plain = batch.fit_many(tracks[:1])
    assert plain.rows[0]["acceptance"] == plain.rows[0]["spec"] == ""
    assert plain.rows[0]["alpha_upper95"] == ok["alpha_upper95"]  # the limits without a spec
    assert plain.rows[0]["key"] != ok["key"]  # a spec is part of the key
    with pytest.raises(malinv.InputError, match="fit_many: spec: a spec on alpha must be pos"):
        batch.fit_many(tracks[:1], spec=-1.0)


@pytest.mark.slow  # 200 fits
def test_at_the_spec_a_motor_is_passed_or_failed_one_time_in_twenty():
    alpha, runs = 1e-3, 200
    run = malinv.simulate("report-typical", alpha, 0.7, 5.0)
    verdicts = [
        malinv.fit(run.to_track(0.02, seed=1000 + k), fixed={"spin": 5.0, **BALANCED})
        .with_spec(alpha)
        .acceptance.verdict
        for k in range(runs)
    ]
    passed, failed = verdicts.count("PASS"), verdicts.count("FAIL")
    # Each one-sided limit misses 5% of the time: Binomial(200, 0.05), mean 10, sd 3.1;
    # [2, 21] holds 99.8% of it.
    assert 2 <= passed <= 21 and 2 <= failed <= 21, (passed, failed)
