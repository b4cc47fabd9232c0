"""The fit estimates the unbalance by default (issue 16): tracks of unbalanced missiles.

The tracks are simulated with static unbalance only, dynamic only, both, and both with
spin before ignition, at 2, 5, 10 and 15 rev/s, from each start model; the default fit
must recover alpha within 3 standard errors and call the result a measurement. A few
cases run by default; the whole matrix is slow.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import malinv
from malinv import Track, fit, simulate
from malinv.dynamics.simulation import default_times
from malinv.units import INCH_M

ALPHA, PHASE = 2e-3, 0.4
KINDS = {
    "static": {"cg_offset_x": 0.005 * INCH_M, "cg_offset_y": -0.003 * INCH_M},
    "dynamic": {"tilt_x": 3e-5, "tilt_y": 5e-5},
    "both": {
        "cg_offset_x": 0.005 * INCH_M,
        "cg_offset_y": -0.003 * INCH_M,
        "tilt_x": 3e-5,
        "tilt_y": 5e-5,
    },
}
SPIN_BEFORE_S = 0.3  # "both, with spin before ignition": the ignition 0.3 s into the track
SPINS = (2.0, 5.0, 10.0, 15.0)
STARTS = ("straight", "whirl", "equilibrium")
FAST = {("static", 5.0, "straight"), ("both", 10.0, "whirl"), ("before", 15.0, "equilibrium")}
# Known open cases (the issue note lists them): alpha is recovered, another check fails.
OPEN_NULL = {
    ("dynamic", 2.0): "not detected, but the search keeps the spin at 14.6 rev/s, not 2",
}


def unbalanced_track(kind: str, spin: float, start: str, seed: int = 1, alpha: float = ALPHA):
    """A 1.2 s (1.5 s with spin before ignition) track at 1 kHz, 0.02 in noise."""
    before = kind == "before"
    unbalance = KINDS["both" if before else kind]
    ignition = SPIN_BEFORE_S if before else 0.0
    run = simulate(
        "report-typical", alpha, PHASE, spin, t=default_times(1.2 + ignition),
        ignition_time=ignition, start=start, **unbalance,
    )  # fmt: skip
    return run.to_track(noise=0.02, seed=seed), ignition


def cases():
    """Every kind at every spin once, the start models in turn: every spin meets all
    three start models, and every kind at least two (the fast cases keep theirs)."""
    chosen = {(kind, spin): start for kind, spin, start in FAST}
    for k, kind in enumerate((*KINDS, "before")):
        for j, spin in enumerate(SPINS):
            start = chosen.get((kind, spin), STARTS[(k + j) % len(STARTS)])
            marks = () if (kind, spin, start) in FAST else (pytest.mark.slow,)
            yield pytest.param(kind, spin, start, marks=marks, id=f"{kind}-{spin:g}-{start}")


@pytest.mark.parametrize(("kind", "spin", "start"), list(cases()))
def test_the_default_fit_recovers_alpha_and_is_a_measurement(kind, spin, start):
    track, ignition = unbalanced_track(kind, spin, start)
    result = fit(track, fixed={"ignition_time": ignition} if ignition else None)
    alpha = result.parameters["alpha"]
    assert result.measurement, result.warnings
    assert result.detection.detected
    assert all(result.parameters[n].free for n in ("cg_offset_x", "tilt_y"))
    assert abs(alpha.value - ALPHA) < 3 * alpha.stderr, (alpha.value, alpha.stderr)
    assert abs(result.value("spin") - spin) < 3 * result.parameters["spin"].stderr
    assert result.start in STARTS


def test_the_balanced_fit_is_todays_and_the_unbalance_is_free_by_default():
    """``fixed={"unbalance": 0}`` is the balanced fit (no unbalance in the result);
    the default frees all four, and on the unbalanced track only it is a measurement."""
    track, _ = unbalanced_track("static", 10.0, "straight")
    balanced = fit(track, fixed={"unbalance": 0})
    assert balanced.names == ("alpha", "phase", "spin")
    assert balanced.unbalance is None and balanced.to_dict()["unbalance"] is None
    assert not balanced.measurement  # the symptom: alpha 1.84 mrad, NOT A MEASUREMENT
    default = fit(track)
    assert default.names == ("alpha", "phase", "spin", "cg_offset_x", "cg_offset_y", "tilt_x",
                             "tilt_y")  # fmt: skip
    assert default.measurement
    assert abs(default.value("alpha") - ALPHA) < 3 * default.parameters["alpha"].stderr


def test_one_fixed_component_and_known_values_from_the_missile_file(tmp_path):
    """``fixed={"cg_offset_x": v}`` fixes one; a missile file's [unbalance] fixes the
    kind it gives (here the static unbalance) at its values unless freed."""
    track, _ = unbalanced_track("static", 5.0, "straight")
    one = fit(track, fixed={"cg_offset_x": 0.005})
    assert not one.parameters["cg_offset_x"].free and one.value("cg_offset_x") == 0.005
    assert one.parameters["cg_offset_y"].free and one.parameters["tilt_x"].free
    path = tmp_path / "unbal.toml"
    bundled = Path(malinv.__file__).parent / "missiles" / "report-typical.toml"
    path.write_text(
        bundled.read_text() + '\n[unbalance]\ncg_offset_x = { value = 0.005, unit = "in" }\n'
        'cg_offset_y = { value = -0.003, unit = "in" }\n'
    )
    known = fit(track, missile=str(path))
    assert not known.parameters["cg_offset_x"].free and not known.parameters["cg_offset_y"].free
    assert known.value("cg_offset_y") == pytest.approx(-0.003, rel=1e-12)
    assert known.parameters["tilt_x"].free and known.parameters["tilt_y"].free
    assert known.measurement
    freed = fit(track, missile=str(path), free=["unbalance"])
    assert all(freed.parameters[n].free for n in ("cg_offset_x", "cg_offset_y", "tilt_x"))


def test_the_unbalance_is_reported_in_a_balancers_units():
    """Static unbalance in g mm and couple unbalance in g mm^2 with magnitude, angle
    and standard errors, in the JSON and the report; where the data do not separate
    them (a track from the ignition at constant spin), the equivalent static
    unbalance, which recovers the truth's CG offset when there is no tilt."""
    track, _ = unbalanced_track("static", 5.0, "straight")
    result = fit(track)
    u = json.loads(json.dumps(result.to_dict()))["unbalance"]
    mass = malinv.load_missile("report-typical").at_ignition()[0]
    assert u["static"]["unit"] == "g mm" and u["couple"]["unit"] == "g mm^2"
    x = result.value("cg_offset_x") * INCH_M * mass * 1e6
    assert u["static"]["x"] == pytest.approx(x, rel=1e-12)
    assert not u["separated"] and u["canonical_correlation"] > 0.9
    eq = u["equivalent_static"]
    for k, truth in enumerate((0.005, -0.003)):
        assert abs(eq["cg_offset"][k] - truth) < 3 * eq["cg_offset_stderr"][k]
    assert eq["cg_offset_stderr"][0] < 0.1 * result.parameters["cg_offset_x"].stderr
    report = result.report()
    assert "static unbalance" in report and "g mm^2" in report and "equivalent static" in report
    assert any("not separated" in w and "not a failure" in w for w in result.warnings)
    assert result.to_dict()["start"] == result.start


def null_cases():
    for kind in (*KINDS, "before"):
        for spin in SPINS:
            fast = (kind, spin) == ("static", 5.0)
            marks = () if fast else (pytest.mark.slow,)
            if (kind, spin) in OPEN_NULL:
                marks = (*marks, pytest.mark.xfail(strict=True, reason=OPEN_NULL[kind, spin]))
            yield pytest.param(kind, spin, fast, marks=marks, id=f"{kind}-{spin:g}")


@pytest.mark.parametrize(("kind", "spin", "narrow"), list(null_cases()))
def test_no_malalignment_with_unbalance_is_not_detected(kind, spin, narrow):
    """alpha = 0 with unbalance: not detected at the calibrated false-alarm rate (the
    null field profiles the unbalance), with an upper limit, and a measurement. The
    default case searches the stand's spin range (a narrower scan), the slow ones +-50
    rev/s."""
    track, ignition = unbalanced_track(kind, spin, "straight", seed=3, alpha=0.0)
    result = fit(
        track,
        fixed={"ignition_time": ignition} if ignition else None,
        spin_range=(spin - 3.0, spin + 3.0) if narrow else None,
    )
    det = result.detection
    assert not det.detected, det
    assert "unbalance profiled" in det.method
    # the unbalance fixes the spin: a tight limit (at 2 rev/s the bound with the unbalance
    # free is 7.5 times the balanced one, docs/uncertainty.md: 0.2 mrad measured). The
    # limit spans the spins within the detection's threshold (11.3) of the best fit: the
    # tilt alone at 5 rev/s (its spin-squared torque a quarter of 10 rev/s's) leaves a
    # wider stretch of spins there, and 0.153 mrad is measured.
    weak = abs(spin) <= 2 or (kind == "dynamic" and abs(spin) <= 5)
    assert 0.0 < det.alpha_upper95 < (0.25e-3 if weak else 0.05e-3)
    assert result.measurement, result.warnings
    assert abs(result.value("spin") - spin) < 3 * result.parameters["spin"].stderr


@pytest.mark.slow
def test_a_track_before_ignition_that_no_start_model_describes_is_warned_about():
    """The missile released 0.37 s before the track starts (straight, CG 0.01 in): at the
    track's start it swings in a state none of the start models has; the 0.3 s before
    the ignition fail the goodness tests under each, and the fit says so. From the
    straight start at the track's first sample there is no such warning."""
    t = np.arange(-370, 1501) / 1000
    warned = []
    for t0 in (0.0, -0.37):
        run = simulate("report-typical", ALPHA, PHASE, 5.0, t=t[t >= t0], ignition_time=0.3,
                       cg_offset_x=0.01 * INCH_M, t0=t0)  # fmt: skip
        keep = run.t >= 0
        rng = np.random.default_rng(2)
        x, y = (v[keep] + rng.normal(0, 0.02 * INCH_M, keep.sum()) for v in (run.x, run.y))
        result = fit(Track(run.t[keep], x, y, "in"), fixed={"ignition_time": 0.3})
        warned.append(any("contradicts every start model" in w for w in result.warnings))
    assert warned == [False, True]
