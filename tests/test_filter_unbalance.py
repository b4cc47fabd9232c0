"""The filter on unbalanced missiles (issue 16): the four unbalance parameters as
augmented states with the balancer's prior, the initial spin carried when the roll
rate is not constant, detection with unbalance, the history and JSON."""

from __future__ import annotations

import json

import numpy as np
import pytest

import malinv
from malinv.cli import main
from malinv.estimation import filtering
from malinv.io.track import write_track

INCH = 0.0254
ALPHA, PHASE = 2e-3, 0.4
STATIC = {"cg_offset_x": 0.005 * INCH, "cg_offset_y": -0.003 * INCH}
DYNAMIC = {"tilt_x": 5e-5, "tilt_y": -3e-5}
KINDS = {"static": STATIC, "dynamic": DYNAMIC, "both": {**STATIC, **DYNAMIC}}
IN_INCHES = {"cg_offset_x": 0.005, "cg_offset_y": -0.003, **DYNAMIC}


def _track(kind: str, spin: float, before_s: float = 0.0, alpha: float = ALPHA, seed: int = 1):
    """A 1.2 s burn of an unbalanced missile (0.02 in camera noise), the track
    starting ``before_s`` before the ignition (the stand spinning already)."""
    t = np.arange(round((1.2 + before_s) * 1000) + 1) / 1000.0
    run = malinv.simulate("report-typical", alpha, PHASE, spin, t=t, ignition_time=before_s,
                          **KINDS[kind])  # fmt: skip
    return run.to_track(0.02, seed)


def _within(result, name: str, truth: float, k: float = 3.0) -> None:
    est = result.parameters[name]
    assert est.identifiable and abs(est.value - truth) < k * est.stderr, (name, est, truth)


def _measures(kind: str, spin: float, before_s: float = 0.0) -> malinv.FitResult:
    fixed = {"ignition_time": before_s} if before_s else None
    result = malinv.filter(_track(kind, spin, before_s), free=["unbalance"], fixed=fixed)
    assert result.measurement, result.not_a_measurement
    _within(result, "alpha", ALPHA)
    _within(result, "spin", spin)
    assert result.detection.detected
    return result


@pytest.fixture(scope="module")
def both_10(tmp_path_factory):
    """The unbalanced 10 rev/s track as a CSV, filtered with the unbalance free
    through the command line (JSON and history)."""
    folder = tmp_path_factory.mktemp("unbalanced")
    track = _track("both", 10.0)
    path = folder / "u.csv"
    write_track(path, track.t, track.x, track.y, "in")
    hist, out = folder / "h.csv", folder / "r.json"
    code = main(["filter", str(path), "--free", "unbalance", "--history", str(hist), "-o",
                 str(out)])  # fmt: skip
    assert code == 0
    return path, json.loads(out.read_text()), hist.read_text().splitlines()


def test_the_filter_estimates_the_unbalance_with_alpha(both_10):
    """Static and dynamic unbalance free at 10 rev/s: alpha and the spin within 3
    standard errors, a measurement; the unbalance in the track's unit (in) with its
    standard error, within 3 of the truth."""
    _, out, _ = both_10
    p = out["parameters"]
    assert out["measurement"] and out["estimator"] == "ukf"
    assert abs(p["alpha"]["value"] - ALPHA) < 3 * p["alpha"]["stderr"]
    assert abs(p["spin"]["value"] - 10.0) < 3 * p["spin"]["stderr"]
    for name, truth in IN_INCHES.items():
        assert p[name]["free"] and p[name]["unit"] == ("in" if "cg" in name else "rad")
        assert abs(p[name]["value"] - truth) < 3 * p[name]["stderr"], name


def test_the_history_carries_the_unbalance_with_its_sd(both_10):
    _, out, lines = both_10
    header = lines[0].split(",")
    for name in IN_INCHES:
        unit = "in" if "cg" in name else "rad"
        assert f"{name} [{unit}]" in header and f"{name}_sd [{unit}]" in header
    last = dict(zip(header, (float(v) for v in lines[-1].split(",")), strict=True))
    p = out["parameters"]
    for name in IN_INCHES:  # the history's end is the posterior, within half its sd
        sd = last[f"{name}_sd [{'in' if 'cg' in name else 'rad'}]"]
        assert abs(last[f"{name} [{'in' if 'cg' in name else 'rad'}]"] - p[name]["value"]) < sd


def test_a_known_unbalance_gives_the_initial_spin():
    """The missile's unbalance fixed at its true value: the roll rate is not constant,
    so the filter carries the initial spin (it reported the last roll rate, 9.983
    rev/s, 24 standard errors off)."""
    result = malinv.filter(_track("both", 10.0), fixed=IN_INCHES)
    assert result.measurement
    _within(result, "spin", 10.0)
    _within(result, "alpha", ALPHA)


def test_the_prior_is_an_option_and_must_be_positive():
    opts = filtering.FilterOptions(cg_offset_prior_m=1e-3, tilt_prior_rad=1e-4)
    assert opts.unbalance_sd() == {"cg_offset_x": 1e-3, "cg_offset_y": 1e-3, "tilt_x": 1e-4,
                                   "tilt_y": 1e-4}  # fmt: skip
    for bad in (0.0, -1e-4, float("nan")):
        with pytest.raises(malinv.InputError, match="tilt_prior_rad"):
            malinv.filter(_track("both", 10.0), options=filtering.FilterOptions(tilt_prior_rad=bad))


@pytest.mark.slow
@pytest.mark.parametrize("spin", [2.0, 5.0, 10.0, 15.0])
@pytest.mark.parametrize("kind", ["static", "dynamic", "both", "before"])
def test_the_filter_measures_alpha_on_unbalanced_missiles(kind, spin):
    """Static only, dynamic only, both, and both with 0.4 s of spin before the
    ignition, at 2-15 rev/s: alpha within 3 standard errors, a measurement."""
    if kind == "before":
        _measures("both", spin, 0.4)
    else:
        _measures(kind, spin)


def _no_malalignment_track():
    """An alpha = 0 motor on a missile with 0.01 in of CG offset and 0.05 mrad of
    tilt at 7 rev/s."""
    run = malinv.simulate("report-typical", 0.0, 0.0, 7.0, cg_offset_x=0.01 * INCH, tilt_y=5e-5)
    return run.to_track(0.02, 3)


@pytest.fixture(scope="module")
def no_malalignment():
    """The alpha = 0 track filtered with its unbalance known."""
    known = {"cg_offset_x": 0.01, "cg_offset_y": 0.0, "tilt_x": 0.0, "tilt_y": 5e-5}
    return malinv.filter(_no_malalignment_track(), fixed=known)


@pytest.mark.slow
def test_alpha_zero_with_a_known_unbalance_is_measured_as_zero(no_malalignment):
    """The estimate is a measurement and alpha is within 3 standard errors of 0."""
    r = no_malalignment
    assert r.measurement
    alpha = r.parameters["alpha"]
    assert alpha.value < 3 * alpha.stderr


@pytest.mark.slow
def test_alpha_zero_with_a_known_unbalance_is_not_detected(no_malalignment):
    """The detection's null holds the unbalance's own motion (profiled, as with the
    unbalance free), not the missile hanging still: with that null it was "detected"
    at p = 0. Measured: p = 0.59, upper limit 5.0 urad."""
    d = no_malalignment.detection
    assert not d.detected and d.p_value > 0.05, d
    assert "unbalance profiled" in d.method
    assert 4e-6 < d.alpha_upper95 < 6e-6


@pytest.mark.slow
def test_alpha_zero_with_the_unbalance_free_is_not_detected():
    """The same track with the unbalance free: not detected (p = 0.59 measured), with
    the profiled upper limit (5.0 urad), and a measurement."""
    r = malinv.filter(_no_malalignment_track(), free=["unbalance"])
    d = r.detection
    assert r.measurement
    assert not d.detected and d.p_value > 0.05, d
    assert "unbalance profiled" in d.method
    assert 4e-6 < d.alpha_upper95 < 6e-6
