"""malinv fit: recovery, global convergence, uncertainty flags, outputs."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from malinv import InputError
from malinv.cli import main
from malinv.fitting import DEFAULT_VALUES, _Problem, _solve, fit
from malinv.missile import load_missile
from malinv.simulate import Setup, default_times, nozzle_track
from malinv.track import Track, read_track

DATA = Path(__file__).parents[1] / "data"
INCH = 0.0254
SIGMA = 0.02 * INCH


def noisy_track(alpha, phase, spin, seed, ignition_time=0.0, offset=(0.0, 0.0), sigma=SIGMA):
    setup = Setup(load_missile("report-typical"))
    t = default_times()
    xy, _ = nozzle_track(setup, alpha, phase, spin, t, ignition_time)
    rng = np.random.default_rng(seed)
    return Track(
        t,
        xy[:, 0] + offset[0] + rng.normal(0, sigma, len(t)),
        xy[:, 1] + offset[1] + rng.normal(0, sigma, len(t)),
        "in",
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_round_trip_recovers_the_truth_within_its_interval(seed):
    truth = {"alpha": 3e-3, "phase": 0.7, "spin": 5.3}
    result = fit(noisy_track(*truth.values(), seed=seed))
    assert result.converged
    for name, value in truth.items():
        est = result.parameters[name]
        assert est.free and est.identifiable
        lo, hi = est.ci95
        assert lo < value < hi, (name, est)
        assert est.stderr < 1e-3 * max(abs(value), 1.0)
    assert result.noise_sigma == pytest.approx(0.02, rel=0.05)


def _assert_global(track, units, truth, near_truth=True):
    """The default fit is no worse than a local fit started at the truth, and (with
    ``near_truth``) its spin lies within a few standard errors of the truth."""
    alpha, phase, spin = truth
    setup = Setup(load_missile("report-typical"), units=units)
    result = fit(track, units=units)
    residual = np.concatenate([result.x - result.x_fit, result.y - result.y_fit]) * INCH
    cost = 0.5 * float(residual @ residual)
    problem = _Problem(
        setup, track.t, track.x, track.y, ["alpha", "phase", "spin"], dict(DEFAULT_VALUES)
    )
    start = dict(DEFAULT_VALUES, alpha=alpha, phase=phase, spin=spin)
    at_truth = _solve(problem, start, "linear", 1.0)
    assert cost <= at_truth.cost * (1 + 1e-6), (truth, result)
    if near_truth:
        est = result.parameters["spin"]
        assert abs(est.value - spin) < 5 * est.stderr, (truth, result)


def test_global_optimum_from_the_defaults_over_the_grid():
    """spin {0, 2, 5, 10, 15} rev/s x alpha {0.5, 1, 3, 5} mrad x four phases, noisy:
    the default fit ends at the global optimum."""
    grid = itertools.product(
        [0.0, 2.0, 5.0, 10.0, 15.0], [0.5e-3, 1e-3, 3e-3, 5e-3], [-2.5, -0.8, 0.6, 2.2]
    )
    for k, (spin, alpha, phase) in enumerate(grid):
        track = noisy_track(alpha, phase, spin, seed=100 + k)
        _assert_global(track, "consistent", (alpha, phase, spin))


def test_global_optimum_for_tracks_at_the_noise_level():
    """In the report's arithmetic a small alpha at high spin moves the nozzle by about
    the noise (0.02 in): the widened search on the full track still finds the global
    optimum (which, at this signal level, need not lie near the truth)."""
    setup = Setup(load_missile("report-typical"), units="report")
    t = default_times()
    grid = itertools.product([10.0, 15.0], [0.5e-3, 1e-3], [-2.5, -0.8, 0.6, 2.2])
    for k, (spin, alpha, phase) in enumerate(grid):
        xy, _ = nozzle_track(setup, alpha, phase, spin, t)
        rng = np.random.default_rng(300 + k)
        track = Track(
            t,
            xy[:, 0] + rng.normal(0, SIGMA, len(t)),
            xy[:, 1] + rng.normal(0, SIGMA, len(t)),
            "in",
        )
        _assert_global(track, "report", (alpha, phase, spin), near_truth=False)


def test_a_spin_twenty_percent_off_needs_the_search():
    """The pitfall the global search exists for: a plain local fit started with the
    spin 20 % off stops in a wrong minimum; the default fit does not."""
    setup = Setup(load_missile("report-typical"))
    track = noisy_track(3e-3, 0.7, 10.0, seed=5)
    problem = _Problem(
        setup, track.t, track.x, track.y, ["alpha", "phase", "spin"], dict(DEFAULT_VALUES)
    )
    local = _solve(problem, dict(DEFAULT_VALUES, alpha=3e-3, phase=0.7, spin=12.0), "linear", 1)
    assert abs(local.x[2] - 10.0) > 0.5
    assert fit(track).value("spin") == pytest.approx(10.0, abs=1e-3)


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


def test_fixed_parameters_are_reported_as_fixed():
    track = noisy_track(2e-3, -1.0, 5.0, seed=7)
    result = fit(track, fixed={"spin": 5.0})
    spin = result.parameters["spin"]
    assert not spin.free and spin.value == 5.0 and spin.stderr is None and spin.ci95 is None
    assert result.names == ("alpha", "phase")
    assert result.value("alpha") == pytest.approx(2e-3, rel=1e-3)


def test_no_malalignment_means_phase_and_spin_are_not_identifiable():
    track = noisy_track(0.0, 0.0, 5.0, seed=8)
    result = fit(track)
    assert result.parameters["alpha"].identifiable
    assert result.parameters["alpha"].ci95[0] == 0.0
    for name in ("phase", "spin"):
        est = result.parameters[name]
        assert est.identifiable is False and est.stderr is None and est.ci95 is None
    assert any("cannot be determined" in w for w in result.warnings)
    assert "not determined by these data" in result.report()


def test_alpha_and_thrust_scale_are_only_determined_together():
    track = noisy_track(3e-3, 0.7, 5.3, seed=9)
    result = fit(track, free=["thrust_scale"])
    assert result.parameters["alpha"].identifiable is False
    assert result.parameters["thrust_scale"].identifiable is False
    assert result.parameters["spin"].identifiable
    assert any("only in combination" in w for w in result.warnings)


def test_robust_loss_shrugs_off_camera_glitches():
    track = noisy_track(3e-3, 0.7, 5.3, seed=10)
    rng = np.random.default_rng(11)
    glitch = rng.choice(len(track.t), 30, replace=False)
    x = track.x.copy()
    x[glitch] += 2.0 * INCH
    glitched = Track(track.t, x, track.y, "in")
    plain = fit(glitched)
    robust = fit(glitched, loss="soft_l1")
    truth = 3e-3
    a_plain, a_robust = plain.parameters["alpha"], robust.parameters["alpha"]
    assert abs(a_robust.value - truth) < 4 * a_robust.stderr
    assert abs(a_plain.value - truth) > abs(a_robust.value - truth)
    assert robust.noise_sigma == pytest.approx(0.02, rel=0.15)


def test_output_is_canonical():
    """A negative alpha is reported as +alpha at phase + pi, phase in (-pi, pi]."""
    track = noisy_track(-2e-3, 2.5, 5.0, seed=12)
    result = fit(track)
    assert result.value("alpha") == pytest.approx(2e-3, rel=1e-3)
    assert result.value("phase") == pytest.approx(2.5 - math.pi, abs=1e-3)
    assert -math.pi < result.value("phase") <= math.pi


def test_bad_api_arguments():
    track = noisy_track(2e-3, 0.0, 5.0, seed=13)
    with pytest.raises(InputError, match="unknown parameter 'spinn'"):
        fit(track, free=["spinn"])
    with pytest.raises(InputError, match="loss"):
        fit(track, loss="cauchy")


def test_cli_text_json_output_and_plot(tmp_path, capsys):
    out, png = tmp_path / "result.json", tmp_path / "fit.png"
    assert (
        main(["fit", str(DATA / "track_5rps.csv"), "--json", "-o", str(out), "--plot", str(png)])
        == 0
    )
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(out.read_text())
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    # The CONVENTIONS schema.
    assert set(printed) >= {
        "parameters",
        "noise_sigma",
        "n_samples",
        "n_dropouts",
        "converged",
        "missile",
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
    }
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
    truth = json.loads((DATA / "truth.json").read_text())["track_5rps.csv"]
    lo, hi = params["alpha"]["ci95"]
    assert lo < truth["alpha"] < hi

    assert main(["fit", str(DATA / "track_15rps_mm.csv")]) == 0
    text = capsys.readouterr().out
    assert "25 dropouts skipped" in text and "mrad" in text and "+/-" in text


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--free", "spinn"], "--free: unknown parameter 'spinn'"),
        (["--fix", "spin=fast"], "--fix: spin: 'fast' is not a number"),
        (["--fix", "spin"], "--fix: expected NAME=VALUE"),
        (["--loss", "cauchy"], "--loss"),
        (["--missile", "nowhere.toml"], "nowhere.toml"),
    ],
)
def test_cli_bad_fit_arguments(tmp_path, capsys, argv, needle):
    out = tmp_path / "r.json"
    assert main(["fit", str(DATA / "track_5rps.csv"), *argv, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1
    assert not out.exists()


def test_fit_result_repr_and_dict_are_stable():
    result = fit(read_track(DATA / "track_5rps.csv"))
    text = repr(result)
    assert text.startswith("FitResult(alpha=0.0029995") and "converged=True" in text
    assert json.loads(json.dumps(result.to_dict()))["parameters"]["phase"]["free"] is True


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


def test_correlated_residuals_widen_the_corrected_interval():
    """AR(1) noise with rho = 0.8: the plain standard error is about sqrt((1 - rho) /
    (1 + rho)) = 1/3 of the right one; the (prewhitened Newey-West) corrected one is not."""
    from scipy.signal import lfilter

    setup = Setup(load_missile("report-typical"))
    t = default_times()
    xy, _ = nozzle_track(setup, 3e-3, 0.7, 5.3, t)
    rng = np.random.default_rng(21)
    rho = 0.8
    noise = lfilter([math.sqrt(1 - rho**2)], [1.0, -rho], rng.standard_normal((2, len(t))))
    track = Track(t, xy[:, 0] + SIGMA * noise[0], xy[:, 1] + SIGMA * noise[1], "in")
    result = fit(track)
    white = fit(noisy_track(3e-3, 0.7, 5.3, seed=21))
    for name in ("alpha", "phase", "spin"):
        est = result.parameters[name]
        assert 2.0 < est.stderr_hac / est.stderr < 4.5, name
        assert 0.8 < white.parameters[name].stderr_hac / white.parameters[name].stderr < 1.25
