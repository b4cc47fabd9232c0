"""malinv fit: recovery, fixed and free parameters, identifiability, outputs."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from conftest import assert_drawn, legend_labels, noisy_track
from malinv import InputError, Track, fit, read_track
from malinv.cli import main

DATA = Path(__file__).parents[1] / "data"
INCH = 0.0254


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_round_trip_recovers_the_truth_within_its_interval(seed):
    truth = {"alpha": 3e-3, "phase": 0.7, "spin": 5.3}
    result = fit(noisy_track(*truth.values(), seed=seed))
    assert result.converged and result.measurement and result.detection.detected
    for name, value in truth.items():
        est = result.parameters[name]
        assert est.free and est.identifiable
        lo, hi = est.ci95
        assert lo < value < hi, (name, est)
    assert result.noise_sigma == pytest.approx(0.02, rel=0.05)


def test_ignition_time_and_offset_free():
    truth = json.loads((DATA / "truth.json").read_text())["track_delayed.csv"]
    result = fit(DATA / "track_delayed.csv", free=["ignition_time", "offset"])
    expected = {
        "alpha": truth["alpha"],
        "phase": truth["phase"],
        "spin": truth["spin"],
        "ignition_time": truth["ignition_time"],
        "offset_x": truth["offset"][0],
        "offset_y": truth["offset"][1],
    }
    for name, value in expected.items():
        est = result.parameters[name]
        assert est.free and abs(est.value - value) < 4 * est.stderr, (name, est)
    assert result.parameters["offset_x"].unit == "in"


def test_report_units_fit_from_the_command_line(tmp_path, capsys):
    """A track made in the report's arithmetic is fitted in it (--units report)."""
    out = tmp_path / "t.csv"
    argv = ["--alpha", "0.003", "--phase", "0.7", "--spin", "5.3", "--units", "report"]
    assert main(["simulate", *argv, "--noise", "0.02", "--seed", "4", "-o", str(out)]) == 0
    capsys.readouterr()
    assert main(["fit", str(out), "--units", "report", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["units"] == "report" and printed["measurement"] is True
    for name, value in (("alpha", 3e-3), ("phase", 0.7), ("spin", 5.3)):
        lo, hi = printed["parameters"][name]["ci95"]
        assert lo < value < hi, name


def test_fixed_parameters_are_reported_as_fixed():
    track = noisy_track(2e-3, -1.0, 5.0, seed=7)
    result = fit(track, fixed={"spin": 5.0})
    spin = result.parameters["spin"]
    assert not spin.free and spin.value == 5.0 and spin.stderr is None and spin.ci95 is None
    assert result.names == ("alpha", "phase", "cg_offset_x", "cg_offset_y", "tilt_x", "tilt_y")
    alpha = result.parameters["alpha"]
    assert abs(alpha.value - 2e-3) < 4 * alpha.stderr


def test_alpha_and_thrust_scale_are_only_determined_together():
    track = noisy_track(3e-3, 0.7, 5.3, seed=9)
    result = fit(track, free=["thrust_scale"])
    assert result.parameters["alpha"].identifiable is False
    assert result.parameters["thrust_scale"].identifiable is False
    assert result.parameters["spin"].identifiable
    _check_repr(result)
    assert "alpha=" in repr(result) and "thrust_scale=" in repr(result)
    assert repr(result).count("(not identifiable)") == 2
    text = next(w for w in result.warnings if "only in combination" in w)
    # The proportional law determines alpha * thrust_scale^2: the default fit's alpha.
    combo = float(text.split("thrust_scale^2 = ")[1].split()[0])
    default = fit(track).parameters["alpha"]
    assert abs(combo - default.value) < 0.01 * default.stderr + 1e-9


def test_robust_loss_shrugs_off_camera_glitches():
    track = noisy_track(3e-3, 0.7, 5.3, seed=10)
    rng = np.random.default_rng(11)
    glitch = rng.choice(len(track.t), 30, replace=False)
    x = track.x.copy()
    x[glitch] += 2.0 * INCH
    glitched = Track(track.t, x, track.y, "in")
    plain = fit(glitched)
    for loss in ("soft_l1", "huber"):
        robust = fit(glitched, loss=loss)
        a_plain, a_robust = plain.parameters["alpha"], robust.parameters["alpha"]
        assert abs(a_robust.value - 3e-3) < 4 * a_robust.stderr, loss
        assert abs(a_plain.value - 3e-3) > 5 * abs(a_robust.value - 3e-3), loss
        assert robust.noise_sigma == pytest.approx(0.02, rel=0.15)


def test_output_is_canonical():
    """A negative alpha is reported as +alpha at phase + pi, phase in (-pi, pi]."""
    track = noisy_track(-2e-3, 2.5, 5.0, seed=12)
    result = fit(track)
    alpha, phase = result.parameters["alpha"], result.parameters["phase"]
    assert abs(alpha.value - 2e-3) < 4 * alpha.stderr
    assert abs(phase.value - (2.5 - math.pi)) < 4 * phase.stderr
    assert -math.pi < phase.value <= math.pi


def test_bad_api_arguments():
    track = noisy_track(2e-3, 0.0, 5.0, seed=13)
    with pytest.raises(InputError, match="unknown parameter 'spinn'"):
        fit(track, free=["spinn"])
    with pytest.raises(InputError, match="loss"):
        fit(track, loss="cauchy")
    with pytest.raises(InputError, match="both free and fixed"):
        fit(track, free=["thrust_scale"], fixed={"thrust_scale": 1.0})
    with pytest.raises(InputError, match=r"alpha = -0.003 rad is outside"):
        fit(track, fixed={"alpha": -0.003})
    with pytest.raises(InputError, match="thrust_scale = 0 is outside"):
        fit(track, fixed={"thrust_scale": 0.0})
    with pytest.raises(InputError, match="noise"):
        fit(track, noise=-1.0)
    with pytest.raises(InputError, match="spin_range"):
        fit(track, spin_range=(5.0, 1.0))


def test_cli_text_json_output_and_plot(tmp_path, capsys, saved_figures):
    out, png = tmp_path / "result.json", tmp_path / "fit.png"
    assert (
        main(["fit", str(DATA / "track_5rps.csv"), "--json", "-o", str(out), "--plot", str(png)])
        == 0
    )
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(out.read_text())
    _check_fit_figure(saved_figures, png, printed)
    # The CONVENTIONS schema.
    assert set(printed) >= {
        "parameters",
        "noise_sigma",
        "n_samples",
        "n_dropouts",
        "converged",
        "missile",
        "detection",
    }
    params = printed["parameters"]
    assert set(params) == {
        "alpha",
        "phase",
        "spin",
        "ignition_time",
        "offset_x",
        "offset_y",
        "thrust_scale",
        "cg_offset_x",
        "cg_offset_y",
        "tilt_x",
        "tilt_y",
    }
    assert params["cg_offset_x"]["unit"] == "in" and params["tilt_y"]["unit"] == "rad"
    for name, entry in params.items():
        assert set(entry) >= {"value", "stderr", "ci95", "unit", "free", "identifiable"}
        if entry["free"]:
            assert entry["identifiable"] is True and len(entry["ci95"]) == 2
        else:
            assert entry["stderr"] is None and entry["ci95"] is None, name
    assert params["alpha"]["unit"] == "rad" and params["spin"]["unit"] == "rev/s"
    assert params["offset_x"]["unit"] == "in"
    assert printed["noise_sigma"]["unit"] == "in" and printed["n_samples"] == 1201
    assert printed["missile"] == "report-typical" and printed["converged"] is True
    assert set(printed["detection"]) >= {"detected", "p_value", "alpha_upper95", "method"}
    assert printed["detection"]["detected"] is True
    assert printed["detection"]["alpha_upper95"] is None
    truth = json.loads((DATA / "truth.json").read_text())["track_5rps.csv"]
    lo, hi = params["alpha"]["ci95"]
    assert lo < truth["alpha"] < hi

    # The text report of a millimetre track with dropouts: the samples counted, and
    # the table's alpha (mrad), phase and spin interval holding the file's truth.
    assert main(["fit", str(DATA / "track_15rps_mm.csv")]) == 0
    text = capsys.readouterr().out
    truth = json.loads((DATA / "truth.json").read_text())["track_15rps_mm.csv"]
    assert "1176 samples, t = 0 to 1.2 s, 25 dropouts skipped" in text
    assert "noise sigma 0." in text and text.count(" mm") >= 3
    rows = {line.split()[0]: line for line in text.splitlines() if line.startswith("  ")}
    for name, unit, scale in (("alpha", "mrad", 1e3), ("phase", "rad", 1), ("spin", "rev/s", 1)):
        cells = rows[name].split()
        assert cells[2] == "+/-" and cells[4] == unit, rows[name]
        lo, hi = map(float, re.search(r"\[(\S+), (\S+?)\]", rows[name]).groups())
        assert lo < truth[name] * scale < hi, (name, lo, hi)


def _check_fit_figure(figures, png, printed) -> None:
    """The fit's figure: labelled axes with units, the legend, the track file's own
    numbers as the measured points, residuals that are measured minus fitted with the
    reported noise, and all of it visible in the PNG."""
    (fig,) = figures
    assert_drawn(png, fig, 110)
    ax_xy, ax_res = fig.axes
    assert (ax_xy.get_xlabel(), ax_xy.get_ylabel()) == ("X [in]", "Y [in]")
    assert (ax_res.get_xlabel(), ax_res.get_ylabel()) == ("t [s]", "measured - fitted model [in]")
    sigma = printed["noise_sigma"]["value"]
    assert legend_labels(ax_xy) == ["measured", "fitted model", "pivot (below the ball joint)"]
    assert legend_labels(ax_res) == [
        "x residual",
        "y residual",
        f"+/- 2 sigma ({2 * sigma:.3g} in)",
    ]
    alpha = printed["parameters"]["alpha"]["value"]
    assert f"(alpha = {alpha * 1e3:.4g} mrad, spin = " in fig.get_suptitle()
    t, x, y = np.loadtxt(DATA / "track_5rps.csv", delimiter=",", skiprows=3, unpack=True)
    measured, fitted, pivot = ax_xy.get_lines()
    # The file's numbers, through in -> m -> in (one rounding each way).
    np.testing.assert_allclose(measured.get_xydata(), np.column_stack([x, y]), rtol=1e-15, atol=0)
    assert pivot.get_xydata().tolist() == [[0.0, 0.0]]  # the offset is fixed at 0
    rx, ry = ax_res.get_lines()
    fx, fy = fitted.get_data()
    np.testing.assert_allclose(rx.get_xydata(), np.column_stack([t, x - fx]), rtol=0, atol=1e-15)
    np.testing.assert_allclose(ry.get_xydata(), np.column_stack([t, y - fy]), rtol=0, atol=1e-15)
    rss = float(np.sum((x - fx) ** 2 + (y - fy) ** 2))
    free = sum(v["free"] for v in printed["parameters"].values())  # the unbalance's too
    assert math.sqrt(rss / (2 * len(t) - free)) == pytest.approx(sigma, rel=1e-9)


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--free", "spinn"], "--free: unknown parameter 'spinn'"),
        (["--fix", "spin=fast"], "--fix: spin: 'fast' is not a number"),
        (["--fix", "spin"], "--fix: expected NAME=VALUE"),
        (["--fix", "=3"], "--fix: expected NAME=VALUE"),
        (["--fix", "alpha=-0.003"], "alpha = -0.003 rad is outside"),
        (["--fix", "thrust_scale=-1"], "thrust_scale = -1 is outside"),
        (["--fix", "offset=1e300"], "offset_x = 1e+300 is outside +-1e+06"),
        (["--free", "thrust_scale", "--fix", "thrust_scale=1"], "both free and fixed"),
        (["--loss", "cauchy"], "--loss"),
        (["--missile", "nowhere.toml"], "nowhere.toml"),
        (["--spin-range", "5"], "--spin-range: expected LO:HI"),
    ],
)
def test_cli_bad_fit_arguments(tmp_path, capsys, argv, needle):
    out = tmp_path / "r.json"
    assert main(["fit", str(DATA / "track_5rps.csv"), *argv, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1
    assert not out.exists()


@pytest.fixture(scope="module")
def fitted_5rps():
    """The balanced fit (``fixed={"unbalance": 0}``: three free parameters)."""
    return fit(read_track(DATA / "track_5rps.csv"), fixed={"unbalance": 0})


REPR = re.compile(
    r"FitResult\((?P<parameters>.+), noise_sigma=(?P<sigma>\S+) (?P<unit>\w+), "
    r"n_samples=(?P<n>\d+), converged=(?P<converged>True|False), "
    r"detected=(?P<detected>True|False)\)"
)
ESTIMATE = re.compile(r"(?P<name>\w+)=(?P<value>\S+)(?: \+/- (?P<se>\S+)| \(not identifiable\))")


def _check_repr(result) -> None:
    """The repr's form, and its numbers are the result's to the digits it shows (six
    for values, three for standard errors and the noise)."""
    match = REPR.fullmatch(repr(result))
    assert match, repr(result)
    parts = [ESTIMATE.fullmatch(part) for part in match["parameters"].split(", ")]
    assert all(parts), match["parameters"]
    estimates = [m.groupdict() for m in parts]
    assert tuple(e["name"] for e in estimates) == result.names
    for e in estimates:
        est = result.parameters[e["name"]]
        assert float(e["value"]) == pytest.approx(est.value, rel=5e-6, abs=1e-300)
        if est.stderr is None:
            assert e["se"] is None
        else:
            assert float(e["se"]) == pytest.approx(est.stderr, rel=5e-3)
    assert float(match["sigma"]) == pytest.approx(result.noise_sigma, rel=5e-3)
    assert match["unit"] == result.length_unit and int(match["n"]) == result.n_samples
    assert match["converged"] == str(result.converged)
    assert match["detected"] == str(result.detection.detected)


def test_fit_result_repr_and_dict(fitted_5rps):
    _check_repr(fitted_5rps)
    assert repr(fitted_5rps).startswith("FitResult(alpha=0.0029995")  # the file's 3 mrad
    assert json.loads(json.dumps(fitted_5rps.to_dict()))["parameters"]["phase"]["free"] is True


def test_covariance_and_statistics_like_lmfit(fitted_5rps):
    result = fitted_5rps
    cov, corr = result.covariance, result.correlation
    assert cov.names == ("alpha", "phase", "spin") and cov.units == ("rad", "rad", "rev/s")
    assert math.sqrt(cov["alpha", "alpha"]) == pytest.approx(result.parameters["alpha"].stderr)
    expected = cov["phase", "spin"] / math.sqrt(cov["phase", "phase"] * cov["spin", "spin"])
    assert corr["phase", "spin"] == pytest.approx(expected, rel=1e-9)
    assert corr["spin", "phase"] == corr["phase", "spin"]
    n = 2 * result.n_samples
    rss = float(np.sum(result.residual_x**2 + result.residual_y**2))
    assert result.chisqr == pytest.approx(rss, rel=1e-12) and result.chisqr_unit == "in^2"
    assert result.redchi == pytest.approx(rss / (n - 3), rel=1e-12)
    assert result.aic == pytest.approx(n * math.log(rss / n) + 6, rel=1e-12)
    assert result.bic == pytest.approx(n * math.log(rss / n) + 3 * math.log(n), rel=1e-12)
    stated = fit(read_track(DATA / "track_5rps.csv"), noise=0.02, fixed={"unbalance": 0})
    assert stated.chisqr == pytest.approx(rss / 0.02**2, rel=1e-9) and stated.chisqr_unit == "1"
    assert "chi-square" in result.report() and "AIC" in result.report()


def test_no_output_is_written_unless_all_can_be(tmp_path, capsys):
    png = tmp_path / "fit.png"
    code = main(
        [
            "fit",
            str(DATA / "track_5rps.csv"),
            "--plot",
            str(png),
            "-o",
            str(tmp_path / "missing" / "r.json"),
        ]
    )
    assert code == 2 and not png.exists()
    assert "cannot write" in capsys.readouterr().err
