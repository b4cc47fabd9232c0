"""Honest at the edges: ambiguous spins, the filter's detection, bounded estimates,
non-detections in a narrow search, wild samples, and advice that names the cause."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import binom

import malinv
from conftest import BALANCED
from malinv import batch
from malinv.cli import main
from malinv.dynamics.simulation import default_times
from malinv.planning.bounds import cramer_rao
from malinv.units import INCH_M

DATA = Path(__file__).parents[1] / "data"
# The bundled and simulated tracks here are of a balanced missile. The checks of the
# advice, the candidates and the warnings' channels fit them balanced: with the
# unbalance free (tested in test_fit_unbalance.py) a track the model does not describe
# costs 3-4 times the CPU.
FIX_BALANCED = ["--fix", "unbalance=0"]


def _weak(spin: float, bounds: float, seed: int, phase: float = 0.3):
    """A track whose malalignment is ``bounds`` Cramer-Rao bounds."""
    crb = cramer_rao(default_times(), {"alpha": 3e-3, "phase": phase, "spin": spin}, 0.02 * INCH_M)
    alpha = bounds * crb["alpha"]
    return alpha, malinv.simulate("report-typical", alpha, phase, spin).to_track(0.02, seed)


@pytest.fixture(scope="module")
def ambiguous():
    # 5 bounds at 5 rev/s; this noise puts the best fit at 14 rev/s (a wrong basin). The
    # balanced fit, whose bound _weak uses (the unbalance free widens it, uncertainty.md).
    alpha, track = _weak(5.0, 5.0, 3)
    return alpha, malinv.fit(track, fixed={"unbalance": 0})


def test_a_weak_signal_at_a_wrong_spin_says_so_and_its_interval_covers(ambiguous):
    alpha, result = ambiguous
    est = result.parameters["alpha"]
    assert result.detection.detected
    assert abs(result.parameters["spin"].value - 5.0) > 1.0  # the best fit is elsewhere
    assert len(result.spin_candidates) > 1
    first = result.spin_candidates[0]
    assert first.spin == result.parameters["spin"].value and first.delta_chi2 == 0.0
    assert all(c.delta_chi2 <= result.detection.threshold for c in result.spin_candidates)
    assert any(abs(c.spin - 5.0) < 0.6 for c in result.spin_candidates)
    assert est.ci95[0] <= alpha <= est.ci95[1]
    lo, hi = result.parameters["spin"].ci95
    assert lo <= 5.0 <= hi
    assert result.parameters["phase"].ci95 == (-np.pi, np.pi)
    assert any(w.startswith("the spin is ambiguous") for w in result.warnings)
    assert "spin AMBIGUOUS" in result.report().splitlines()[1]
    out = result.to_dict()["spin_candidates"]
    assert out[0] == {"spin": first.spin, "alpha": first.alpha, "delta_chi2": 0.0}


def test_a_strong_signal_has_one_spin_and_its_local_interval():
    result = malinv.fit(DATA / "track_5rps.csv")
    assert result.spin_candidates == () and result.to_dict()["spin_candidates"] == []
    est = result.parameters["alpha"]
    assert est.ci95[1] - est.ci95[0] == pytest.approx(2 * 1.9609 * est.stderr, rel=1e-3)


@pytest.mark.slow
@pytest.mark.parametrize("spin", [0.0, 5.0, 12.0])
def test_weak_signals_intervals_cover(spin):
    covered = []
    for seed in range(12):
        alpha, track = _weak(spin, 4.0, 100 + seed)
        ci = malinv.fit(track, fixed={"unbalance": 0}).parameters["alpha"].ci95
        covered.append(ci[0] <= alpha <= ci[1])
    # A 95% coverage gives fewer than 8 of 12 in 0.03% of runs (a 90% one in 0.4%, an
    # 80% one in 7%): this catches intervals that hardly cover; the coverage itself is
    # measured on 40 tracks a case by benchmarks/study_ambiguity.py (docs/detection.md).
    assert sum(covered) >= binom.ppf(1e-3, len(covered), 0.95)


@pytest.fixture(scope="module")
def noise_track():
    return malinv.simulate("report-typical", 0.0, 0.0, 5.0).to_track(0.02, 11)


def test_the_filter_states_the_fit_s_detection_and_upper_limit(noise_track):
    # The filter fixes the unbalance (it does not estimate it yet): the balanced fit.
    fit, flt = malinv.fit(noise_track, fixed={"unbalance": 0}), malinv.filter(noise_track)
    for result in (fit, flt):
        assert not result.detection.detected
        assert result.detection.alpha_upper95 is not None
        lo, hi = result.parameters["alpha"].ci95
        assert lo == 0.0 and hi == result.detection.alpha_upper95
        assert not result.parameters["spin"].identifiable
    assert flt.detection.p_value == pytest.approx(fit.detection.p_value, rel=1e-9)
    assert flt.detection.threshold == pytest.approx(fit.detection.threshold, rel=1e-9)
    assert flt.detection.alpha_upper95 == pytest.approx(fit.detection.alpha_upper95, rel=1e-6)


def test_a_log_that_ends_at_ignition_gives_bounded_values_and_an_upper_limit(tmp_path):
    path = tmp_path / "first64.csv"
    path.write_text("\n".join((DATA / "log_hot_motor.csv").read_text().splitlines()[:69]) + "\n")
    for result in (malinv.filter(path), malinv.fit(path)):
        assert result.measurement
        assert 0.0 <= result.parameters["alpha"].value <= 0.2
        assert 4.2 <= result.parameters["spin"].value <= 6.4  # the tachometer's range
        assert not result.detection.detected
        assert result.parameters["alpha"].ci95 == (0.0, result.detection.alpha_upper95)


@pytest.mark.parametrize("seed", range(8))
def test_no_malalignment_in_a_narrow_spin_search_is_a_measurement(seed, tmp_path):
    track = malinv.simulate("report-typical", 0.0, 0.0, 5.0).to_track(0.02, seed)
    result = malinv.fit(track, spin_range=(4.0, 6.0))
    assert not result.detection.detected
    assert result.measurement, result.warnings
    assert not any("--spin-range" in w and "bound" in w for w in result.warnings)


def _wild(tmp_path: Path) -> Path:
    lines = (DATA / "log_hot_motor.csv").read_text().splitlines()
    cells = lines[123].split(",")
    cells[2] = "26000"  # line 124: the tracker lost the marker
    lines[123] = ",".join(cells)
    path = tmp_path / "wild.csv"
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def hot_fit():
    return malinv.fit(DATA / "log_hot_motor.csv")


@pytest.mark.parametrize("estimator", [malinv.fit, malinv.filter], ids=["fit", "filter"])
def test_a_wild_sample_is_named_by_line_and_left_out(estimator, tmp_path, hot_fit):
    result = estimator(_wild(tmp_path))
    assert result.measurement
    named = [w for w in result.warnings if "gross outlier" in w]
    assert len(named) == 1 and "line 124 (t = 0.117918 s" in named[0] and "26000 in" in named[0]
    assert result.n_dropouts == 1 and result.n_samples == hot_fit.n_samples - 1
    a, b = result.parameters["alpha"], hot_fit.parameters["alpha"]
    assert abs(a.value - b.value) < 0.1 * b.stderr


def test_a_clean_track_loses_no_sample():
    for name in ("track_5rps.csv", "track_0rps.csv", "track_15rps_mm.csv", "log_cold_motor.csv"):
        result = malinv.fit(DATA / name)
        assert not any("gross outlier" in w for w in result.warnings)


def _shifted(offset_in=(0.0, 0.0), ignition=0.0, seed=3):
    run = malinv.simulate("report-typical", 3e-3, 0.5, 5.3, ignition_time=ignition)
    track = run.to_track(0.02, seed)
    return dataclasses.replace(
        track, x=track.x + offset_in[0] * INCH_M, y=track.y + offset_in[1] * INCH_M
    )


@pytest.mark.parametrize(
    ("offset", "ignition", "names", "fixed"),
    [
        pytest.param((0.2, -0.1), 0.0, ["--free offset"], BALANCED, id="offset"),
        pytest.param((0.0, 0.0), 0.1, ["--free ignition_time"], BALANCED, id="ignition"),
        pytest.param((0.3, -0.2), 0.085, ["--free offset", "--free ignition_time"], BALANCED,
                     id="both"),
        pytest.param((0.3, -0.2), 0.085, ["--free offset", "--free ignition_time"], None,
                     id="both-unbalance free", marks=pytest.mark.slow),
    ],
)  # fmt: skip
def test_the_advice_names_the_cause(offset, ignition, names, fixed):
    """Fitted balanced by default; the default fit (the unbalance free) in the slow run."""
    result = malinv.fit(_shifted(offset, ignition), fixed=fixed)
    assert not result.measurement
    text = result.warnings[0]
    found = re.findall(r"\((--free [a-z_]+)\)", text)
    assert found == names
    if "--free offset" in names:
        x, y = (float(v) for v in re.search(r"offset \(([-\d.e]+), ([-\d.e]+)\) in", text).groups())
        assert x == pytest.approx(offset[0], abs=0.01) and y == pytest.approx(offset[1], abs=0.01)
    if ignition:
        at = float(re.search(r"ignition at ([\d.]+) s", text).group(1))
        assert at == pytest.approx(ignition, abs=2e-3)


@pytest.fixture(scope="module")
def wrong_missile():
    return batch.fit_many([DATA / "track_5rps.csv"], missile="report-square-wave", fixed=BALANCED)


def test_a_wrong_missile_gets_no_false_advice(wrong_missile):
    row = wrong_missile.rows[0]
    assert row["measurement"] == "false"
    assert "point to no offset or ignition delay: check the missile" in row["warnings"]


def test_the_detection_states_the_ignition_window_it_searched(tmp_path):
    run = malinv.simulate("report-typical", 0.001, 2.5, 12.0, ignition_time=0.04)
    result = malinv.fit(run.to_track(0.02, 5), free=["ignition_time"])
    lo, hi = (float(v) for v in re.search(r"ignition ([-\d.e]+) to ([-\d.e]+) s",
                                           result.detection.method).groups())  # fmt: skip
    assert lo <= result.parameters["ignition_time"].value <= hi


def test_batch_rows_say_whether_each_is_a_measurement(wrong_missile, hot_fit):
    assert batch.row_of("hot", hot_fit)["measurement"] == "true"
    assert wrong_missile.rows[0]["measurement"] == "false"
    assert wrong_missile.to_records()[0]["measurement"] is False
    assert batch.COLUMNS.index("measurement") == batch.COLUMNS.index("warnings") + 1


def test_the_json_carries_the_candidates(tmp_path, capsys):
    _, track = _weak(5.0, 5.0, 3)
    path = tmp_path / "weak.csv"
    malinv.write_track(path, track.t, track.x, track.y)
    assert main(["fit", str(path), "--json", *FIX_BALANCED]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["spin_candidates"]) > 1
    assert out["spin_candidates"][0]["delta_chi2"] == 0.0
    lo, hi = out["parameters"]["alpha"]["ci95"]
    assert lo <= out["spin_candidates"][1]["alpha"] <= hi


@pytest.mark.parametrize("json_flag", [[], ["--json"]], ids=["text", "json"])
def test_not_a_measurement_is_said_on_stderr_whatever_stdout_carries(json_flag, capsys):
    assert main(["fit", str(DATA / "track_delayed.csv"), *json_flag, *FIX_BALANCED]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err and all(line.startswith("malinv: warning: ") for line in err)
    assert "so the values are not a measurement" in err[0] and "--free offset" in err[0]
    assert main(["fit", str(DATA / "track_5rps.csv"), *json_flag]) == 0
    assert capsys.readouterr().err == ""


def test_a_figure_s_title_carries_the_verdict():
    from malinv.presentation.plots import fit_figure

    good = fit_figure(malinv.fit(DATA / "track_5rps.csv"))
    bad = fit_figure(malinv.fit(DATA / "track_delayed.csv", fixed=BALANCED))
    assert "NOT A MEASUREMENT" not in good._suptitle.get_text()
    assert bad._suptitle.get_text().startswith("malinv fit: track_delayed.csv (NOT A MEASUREMENT:")
    assert bad._suptitle.get_color() == "darkred"
