"""The unscented Kalman filter: the compiled loop against filterpy, agreement with the
fit, the measured thrust, the history and JSON, --follow, failures."""

from __future__ import annotations

import itertools
import json
import math
import re
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import malinv
from conftest import BALANCED, assert_drawn
from malinv.cli import main
from malinv.dynamics.missile import load_missile
from malinv.dynamics.simulation import Setup
from malinv.errors import ComputationError
from malinv.estimation import filtering, ukf
from malinv.io.track import read_track, write_log
from malinv.presentation.reports import follow_line

# The filter estimates the unbalance only when asked (--free unbalance); the fits it is
# compared with hold it at the missile file's values too.
DATA = Path(__file__).parents[1] / "data"
TRUTH = json.loads((DATA / "truth.json").read_text())
INCH = 0.0254


UNBALANCE = {"cg_offset_x": 0.004 * INCH, "cg_offset_y": -0.002 * INCH, "tilt_x": 3e-5,
             "tilt_y": 2e-5}  # fmt: skip
DROPOUTS = (12, 13, 25, 35, 40, 41, 120, 200)


def _replay_case(extras: tuple[str, ...], n: int = 260, unbalance: dict | None = None):
    """A short jittered track (``n`` samples) with the ``DROPOUTS`` it holds, and a prior
    for the layout (``unbalance``: the missile's, fixed or as states)."""
    m = load_missile("report-typical")
    rng = np.random.default_rng(7)
    t = np.arange(n) / 1000.0 + rng.uniform(-2e-4, 2e-4, n)
    t[0] = 0.0
    run = malinv.simulate(m, 3e-3, 0.7, 5.3, t=t, ignition_time=0.03, thrust_scale=1.02,
                          **(unbalance or {}))  # fmt: skip
    track = run.to_track(0.02, 3)
    meas = np.stack([track.x + 0.1 * INCH, track.y - 0.05 * INCH], axis=1)
    meas[[k for k in DROPOUTS if k < n]] = np.nan  # dropouts: predict-only steps
    fixed = (0.03, 1.0, 0.1 * INCH, -0.05 * INCH,
             *(unbalance or dict.fromkeys(ukf.UNBALANCE, 0.0)).values())  # fmt: skip
    layout = ukf.Layout(extras, fixed)
    x0 = np.zeros(layout.n)
    x0[5], x0[6], x0[7] = 2 * np.pi * 5.25, 2e-3, 2e-3
    var = [1e-18] * 3 + [1e-16] * 2 + [(2 * np.pi * 0.1) ** 2, 1e-4, 1e-4]
    start = {"ignition_time": (0.031, 1e-5), "thrust_scale": (1.0, 1e-2),
             "offset_x": (0.0, 1e-4), "offset_y": (0.0, 1e-4),
             **{k: (0.9 * v, (0.5 * v) ** 2) for k, v in (unbalance or {}).items()}}  # fmt: skip
    for name in extras:
        x0[layout.index(name)] = start[name][0]
        var.append(start[name][1])
    R = np.eye(2) * (0.02 * INCH) ** 2
    return Setup(m), layout, t, meas, x0, np.diag(var), np.array([1.0, 0, 0, 0]), R


@pytest.mark.parametrize(
    "n", [pytest.param(40, id="40 steps"), pytest.param(260, id="260", marks=pytest.mark.slow)]
)
@pytest.mark.parametrize("extras", [(), ("ignition_time", "thrust_scale", "offset_x", "offset_y")])
def test_the_compiled_filter_equals_filterpy(extras, n):
    """Step for step (stock filterpy takes 35 ms a step: 40 steps by default, through
    the ignition at 30 ms and four dropouts; all 260 in the slow run)."""
    _compiled_equals_filterpy(_replay_case(extras, n))


def test_with_the_unbalance_fixed_and_as_states_the_compiled_filter_equals_filterpy():
    """Two unbalance parameters estimated (states), the other two known (fixed, nonzero),
    over 30 samples (the reference costs 0.1 s a sample)."""
    args = _replay_case(("cg_offset_x", "tilt_y"), 30, UNBALANCE)
    layout, x0 = args[1], args[4]
    assert layout.params(x0)[4] == pytest.approx(0.9 * UNBALANCE["cg_offset_x"])
    assert layout.params(x0)[5] == UNBALANCE["cg_offset_y"] and layout.unbalanced()
    _compiled_equals_filterpy(args)


def test_the_compiled_filter_at_epoch_time_equals_the_same_at_zero():
    """The compiled loop runs on a clock starting at the prior's time: a log at Unix-epoch
    time filters exactly as the same log at 0 (the ignition state shifted back)."""
    setup, layout, t, meas, x0, P0, q0, R = _replay_case(("ignition_time",), 80)
    clock = 1.7e9
    k = layout.index("ignition_time")
    t_big = clock + t
    x0_big = x0.copy()
    x0_big[k] += clock
    big = ukf.Layout(layout.extras, (clock + 0.03, *layout.fixed[1:]))
    # At 1.7e9 s a double resolves 2.4e-7 s: compare at the offsets the big clock holds.
    x0[k] = x0_big[k] - clock
    layout = ukf.Layout(layout.extras, (big.fixed[0] - clock, *layout.fixed[1:]))
    zero = ukf.run_fast(setup, layout, t_big - clock, meas, x0, P0, q0, R)
    epoch = ukf.run_fast(setup, big, t_big, meas, x0_big, P0, q0, R, t_start=clock)
    assert np.array_equal(np.delete(epoch.x, k, 1), np.delete(zero.x, k, 1))
    assert np.array_equal(epoch.P, zero.P) and np.array_equal(epoch.nis, zero.nis, equal_nan=True)
    assert np.array_equal(epoch.x[:, k], zero.x[:, k] + clock)  # as the big clock holds it


def _compiled_equals_filterpy(args):
    fast = ukf.run_fast(*args)
    ref = ukf.run_filterpy(*args)
    scale_x = np.max(np.abs(ref.x), axis=0) + 1e-300
    assert np.max(np.abs(fast.x - ref.x) / scale_x) < 1e-9
    assert np.max(np.abs(fast.P - ref.P)) < 1e-9 * np.max(np.abs(ref.P))
    np.testing.assert_allclose(fast.nis, ref.nis, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(fast.q_end, ref.q_end, rtol=0, atol=1e-12)
    # Dropouts are predict-only steps.
    dropouts = [k for k in DROPOUTS if k < len(fast.nis)]
    assert np.isnan(fast.nis[dropouts]).all()
    assert np.isfinite(np.delete(fast.nis, dropouts)).all()


def test_the_covariance_stays_symmetric_and_positive_definite():
    p = ukf.run_fast(*_replay_case(("offset_x", "offset_y")))
    assert np.array_equal(p.P, np.transpose(p.P, (0, 2, 1)))
    d = np.sqrt(np.einsum("kii->ki", p.P))
    correlation = p.P / (d[:, :, None] * d[:, None, :])
    assert np.min(np.linalg.eigvalsh(correlation)) > 0
    np.linalg.cholesky(p.P)  # every step's P factorises


def test_a_covariance_that_is_not_positive_definite_is_a_computation_error():
    setup, layout, t, meas, x0, P0, q0, R = _replay_case(())
    P0[6, 6] = -1e-4
    for runner in (ukf.run_fast, ukf.run_filterpy):
        with pytest.raises(ComputationError, match="lost positive definiteness"):
            runner(setup, layout, t[:5], meas[:5], x0, P0, q0, R)


def _compare(result, fit, names=("alpha", "phase", "spin"), within=0.2):
    for name in names:
        f = fit.parameters[name]
        r = result.parameters[name]
        assert abs(r.value - f.value) < within * f.stderr, (name, r.value, f.value, f.stderr)
        assert 0.9 < r.stderr / f.stderr < 1.1, (name, r.stderr, f.stderr)


@pytest.mark.parametrize("name", ["log_hot_motor.csv", "log_cold_motor.csv", "track_5rps.csv"])
def test_the_filter_agrees_with_the_fit_on_the_bundled_data(name):
    result = malinv.filter(DATA / name)
    fit = malinv.fit(DATA / name, fixed=BALANCED)
    assert result.estimator == "ukf" and result.measurement and result.detection.detected
    _compare(result, fit)
    lo, hi = result.nis_band
    assert lo < result.mean_nis < hi
    truth = TRUTH[name]
    a = result.parameters["alpha"]
    assert abs(a.value - truth["alpha"]) < 3.5 * a.stderr


@pytest.mark.parametrize("spin", [0.0, 2.0, 15.0, -10.0])
def test_the_filter_agrees_with_the_fit_across_spins(spin):
    track = malinv.simulate("report-typical", 2.5e-3, -1.1, spin).to_track(0.02, 11)
    _compare(malinv.filter(track), malinv.fit(track, fixed=BALANCED))


@pytest.mark.parametrize(
    ("missile", "alpha", "spin", "t_end"),
    [
        ("report-typical", 0.2, 0.0, 1.2),
        ("report-typical", 0.2, 50.0, 1.2),
        ("report-typical", 1e-3, 50.0, 10.0),
        ("report-square-wave", 0.2, 15.0, 3.0),
        ("report-typical", 0.05, 30.0, 3.0),
    ],
)
def test_the_filters_coarser_steps_keep_the_track_within_2e8_in(missile, alpha, spin, t_end):
    from conftest import nozzle
    from malinv.dynamics.integrator import StepControl

    setup = Setup(load_missile(missile))
    t = np.arange(int(t_end * 1000) + 1) / 1000
    values = {"alpha": alpha, "phase": 0.3, "spin": spin}
    coarse, _ = nozzle(setup, t, control=filtering.FILTER_CONTROL, **values)
    fine, _ = nozzle(setup, t, control=StepControl(0.0025, 0.0375), **values)
    assert np.abs(coarse - fine).max() / 0.0254 < 2e-8


def test_the_filters_steps_do_not_move_its_estimate():
    from malinv.dynamics.integrator import DEFAULT_CONTROL

    track = malinv.simulate("report-typical", 3e-3, 0.7, 30.0).to_track(0.02, 1)
    coarse = malinv.filter(track)
    fine = malinv.filter(track, options=filtering.FilterOptions(control=DEFAULT_CONTROL))
    for name in ("alpha", "phase", "spin"):
        a, b = coarse.parameters[name], fine.parameters[name]
        assert abs(a.value - b.value) < 1e-9 * a.stderr and abs(a.stderr / b.stderr - 1) < 1e-9


@pytest.mark.slow
def test_the_filter_reaches_the_fits_optimum_on_a_dense_grid_of_spins():
    """Every 0.2 rev/s from 0 to 15 and 20 spins from -30 to 30, random alpha and phase
    (96 tracks): the filter's estimate is the fit's (measured: at most 0.135 of the
    fit's standard error, the spin at 21.4 rev/s, since the filter carries the initial
    spin with the unbalance states; 0.086 before, over 191 such tracks; a pass in
    another basin of the spin is thousands)."""
    rng = np.random.default_rng(0)
    spins = [*np.round(np.arange(0, 15.01, 0.2), 1), *rng.uniform(-30, 30, 20)]
    worst = []
    for k, spin in enumerate(spins):
        alpha, phase = rng.uniform(0.5e-3, 5e-3), rng.uniform(-np.pi, np.pi)
        track = malinv.simulate("report-typical", alpha, phase, spin).to_track(0.02, 1000 + k)
        fit, result = malinv.fit(track, fixed=BALANCED), malinv.filter(track)
        for name in ("alpha", "phase", "spin"):
            d = result.value(name) - fit.value(name)
            if name == "phase":
                d = math.remainder(d, 2 * math.pi)
            worst.append((abs(d) / fit.parameters[name].stderr, spin, name))
    assert max(worst)[0] < 0.2, max(worst)


def test_optional_parameters_are_states():
    track = malinv.read_track(DATA / "track_delayed.csv")
    free = ["ignition_time", "offset"]
    result = malinv.filter(track, free=free)
    fit = malinv.fit(track, free=free, fixed=BALANCED)
    names = ("alpha", "phase", "spin", "ignition_time", "offset_x", "offset_y")
    _compare(result, fit, names, within=0.3)
    assert set(result.history.values) == {"alpha", "phase", "spin", "ignition_time",
                                          "offset_x", "offset_y"}  # fmt: skip


def test_a_wrong_start_does_not_matter(monkeypatch):
    track = malinv.simulate("report-typical", 3e-3, 0.7, 5.3).to_track(0.02, 5)
    good = filtering._starts

    def wrong(prep, count, stage):
        start = good(prep, 1, 0)[0]
        return [dict(start, spin=start["spin"] + 0.15, alpha=1e-3, phase=-2.0)]

    monkeypatch.setattr(filtering, "_starts", wrong)
    result = malinv.filter(track)
    assert abs(result.pass_summaries[0]["start_spin"] - 5.45) < 0.05
    _compare(result, malinv.fit(track, fixed=BALANCED))


def test_a_hot_motor_log_gives_an_unbiased_alpha_with_the_measured_thrust():
    run = malinv.simulate("report-typical", 3e-3, 0.7, 5.3, thrust_scale=1.05)
    log = run.to_track(0.02, 4, thrust_noise=0.015)
    measured = malinv.filter(log).parameters["alpha"]
    nominal = malinv.filter(log, thrust="nominal").parameters["alpha"]
    assert abs(measured.value - 3e-3) < 3 * measured.stderr
    assert abs(nominal.value / 3e-3 - 1.05**2) < 0.003  # biased 10% without the load cell


@pytest.mark.slow
def test_the_filter_with_measured_thrust_is_unbiased_and_covers():
    """Monte Carlo: 30 logs of a motor 5% hot and 30 of one 4% cold, load cell 1.5%."""
    for scale in (1.05, 0.96):
        z = []
        for seed in range(30):
            run = malinv.simulate("report-typical", 3e-3, 0.7, 5.3, thrust_scale=scale)
            a = malinv.filter(run.to_track(0.02, 200 + seed, thrust_noise=0.015))
            z.append((a.value("alpha") - 3e-3) / a.parameters["alpha"].stderr)
        z = np.array(z)
        assert abs(z.mean()) < 3 / math.sqrt(30), (scale, z.mean())
        assert 0.6 < z.std() < 1.3, (scale, z.std())
        assert np.mean(np.abs(z) < 1.96) >= 0.85


@pytest.mark.parametrize("damping", [0.5, 5.0])
def test_a_stand_with_roll_damping_reports_the_initial_spin(damping):
    m = load_missile("report-typical")
    damped = replace(m, roll_damping_n_m_s=float(damping))
    run = malinv.simulate(damped, 3e-3, 0.7, 6.0)
    assert run.spin[-1] < 0.97 * run.spin[0]  # the roll rate decays visibly
    result = malinv.filter(run.to_track(0.02, 2), missile=damped)
    spin = result.parameters["spin"]
    assert abs(spin.value - 6.0) < 4 * spin.stderr


def test_alpha_and_phase_are_fixed_together():
    with pytest.raises(malinv.InputError, match="alpha and phase together"):
        malinv.filter(DATA / "track_5rps.csv", fixed={"phase": 0.7})
    fixed = malinv.filter(DATA / "track_5rps.csv", fixed={"phase": 0.7, "alpha": 3e-3})
    assert not fixed.parameters["alpha"].free and fixed.parameters["spin"].free


def test_history_csv_and_json_follow_the_conventions(tmp_path, capsys):
    hist, out = tmp_path / "h.csv", tmp_path / "r.json"
    code = main(["filter", str(DATA / "log_hot_motor.csv"), "--history", str(hist),
                 "-o", str(out), "--json"])  # fmt: skip
    assert code == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(out.read_text())
    assert printed["estimator"] == "ukf" and printed["metadata"]["serial"] == "SN-0042"
    lo, hi = printed["nis_band95"]
    assert lo < printed["mean_nis"] < hi and len(printed["passes"]) == 2
    lines = hist.read_text().splitlines()
    assert lines[0] == ("t [s],alpha [rad],alpha_sd [rad],phase [rad],phase_sd [rad],"
                        "spin [rev/s],spin_sd [rev/s],nis")  # fmt: skip
    last = [float(v) for v in lines[-1].split(",")]
    p = printed["parameters"]
    # The history is the filter's own; the final stderr adds the load cell's share.
    assert abs(last[1] - p["alpha"]["value"]) < 0.3 * last[2] < p["alpha"]["stderr"]
    assert abs(last[5] - p["spin"]["value"]) < 0.3 * last[6]
    assert len(lines) == 1 + printed["n_samples"]


def test_the_history_ends_near_the_final_estimate(tmp_path):
    """The history is the second pass as it ran, its prior (3 first-pass standard
    deviations) included; the final estimate has that prior removed: they differ by
    under half a standard deviation, the final sd about 5% wider."""
    result = malinv.filter(DATA / "track_5rps.csv")
    for name in ("alpha", "phase", "spin"):
        est = result.parameters[name]
        assert abs(result.history.values[name][-1] - est.value) < 0.5 * est.stderr
        assert 0.9 < result.history.sd[name][-1] / est.stderr < 1.0
    assert result.first_pass.t.size == (result.n_samples + 1) // 2  # every other sample


@pytest.fixture(scope="module")
def hot_filter():
    return malinv.filter(DATA / "log_hot_motor.csv")


def test_the_figure_draws_the_filters_own_result(hot_filter):
    from malinv.presentation.plots import filter_figure

    r = hot_filter
    fig = filter_figure(r)
    axes = {ax.get_ylabel(): ax for ax in fig.axes}
    assert set(axes) == {"Y [in]", "measured - final estimate [in]", "alpha [mrad]",
                         "phase [rad]", "spin [rev/s]", "X innovation [in]",
                         "Y innovation [in]"}  # fmt: skip
    assert axes["Y [in]"].get_xlabel() == "X [in]"
    assert axes["Y innovation [in]"].get_xlabel() == "t [s]"
    labels = [line.get_label() for ax in fig.axes for line in ax.get_lines()]
    assert not any("fit" in label for label in labels)  # the filter's figure, no fit's
    lines = {line.get_label(): line for line in axes["Y [in]"].get_lines()}
    np.testing.assert_array_equal(lines["final estimate"].get_xdata(), r.x_fit)
    np.testing.assert_array_equal(lines["final estimate"].get_ydata(), r.y_fit)
    for name, factor in (("alpha", 1e3), ("phase", 1.0), ("spin", 1.0)):
        ax = axes[{"alpha": "alpha [mrad]", "phase": "phase [rad]", "spin": "spin [rev/s]"}[name]]
        drawn = {line.get_label(): line for line in ax.get_lines()}
        value = r.parameters[name].value * factor
        final = drawn[f"final estimate: {value:.6g}"]
        assert list(final.get_ydata()) == [value, value]
        np.testing.assert_array_equal(drawn["filter estimate"].get_ydata(),
                                      r.history.values[name] * factor)  # fmt: skip
        np.testing.assert_array_equal(drawn["filter estimate"].get_xdata(), r.history.t)
        first = drawn["first pass (from the scan's start)"]
        np.testing.assert_array_equal(first.get_ydata(), r.first_pass.values[name] * factor)
    innovation = {line.get_label(): line for line in axes["X innovation [in]"].get_lines()}
    np.testing.assert_array_equal(
        innovation["X innovation"].get_ydata(), r.history.innovation[:, 0]
    )


def test_the_plot_is_the_filters_without_a_fit(tmp_path, monkeypatch, capsys, hot_filter,
                                               saved_figures):  # fmt: skip
    from malinv.estimation import fitting
    from malinv.presentation import plots

    def no_fit(*args, **kwargs):
        raise AssertionError("filter --plot ran a fit")

    monkeypatch.setattr(fitting, "fit", no_fit)
    png = tmp_path / "f.png"
    assert main(["filter", str(DATA / "track_5rps.csv"), "--plot", str(png)]) == 0
    (fig,) = saved_figures
    assert_drawn(png, fig, plots.DPI)  # the PNG is the figure, every line in it visible
    assert "malinv filter of" in capsys.readouterr().out

    saved = {}
    monkeypatch.setattr(plots, "save_figure", lambda fig, path: saved.update(fig=fig, path=path))
    hot_filter.plot(tmp_path / "g.png")  # the result's own method draws the filter's figure
    assert saved["fig"].get_suptitle().startswith("malinv filter: log_hot_motor.csv")
    assert saved["path"] == tmp_path / "g.png"


def test_the_report_is_the_fits_with_the_filters_line(hot_filter):
    from malinv.presentation.reports import filter_report, fit_report

    r = hot_filter
    lines = filter_report(r).splitlines()
    lo, hi = r.nis_band
    assert lines[2] == (
        f"  unscented Kalman filter, 2 passes (the last re-centred on the one before); mean NIS "
        f"{r.mean_nis:.3f} (95% band for a consistent filter {lo:.3f} to {hi:.3f})"
    )
    assert lines[:2] + lines[3:] == fit_report(r).splitlines()
    assert r.report() == filter_report(r) and lines[0].startswith("malinv filter of ")


def test_a_filter_failure_is_exit_1_in_one_line(monkeypatch, tmp_path, capsys):
    def fail(*args, **kwargs):
        raise ukf._failure(5, 0.123)

    monkeypatch.setattr(ukf, "run_fast", fail)
    out = tmp_path / "r.json"
    assert main(["filter", str(DATA / "track_5rps.csv"), "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("malinv: cannot compute: the filter failed at t = 0.123 s")
    assert err.count("\n") == 1 and not out.exists()


def _writer(
    source: Path, target: Path, chunks: int, pause: float, mode: str = "wb"
) -> threading.Thread:
    """Write ``source`` into ``target`` in pieces cut mid-line, like a running stand
    (after a pause when appending)."""
    data = source.read_bytes()
    cuts = np.linspace(0, len(data), chunks + 1).astype(int)

    def run() -> None:
        if mode == "ab":
            time.sleep(0.7)
        with open(target, mode) as f:
            for a, b in itertools.pairwise(cuts):
                f.write(data[a:b])
                f.flush()
                time.sleep(pause)

    return threading.Thread(target=run, daemon=True)


def test_follow_filters_a_file_that_is_still_being_written(tmp_path, monkeypatch, capsys):
    live, hist = tmp_path / "live.csv", tmp_path / "h.csv"
    data = (DATA / "log_hot_motor.csv").read_bytes()
    cuts = np.linspace(0, len(data), 7).astype(int)  # pieces cut mid-line
    live.write_bytes(b"")
    _growing(live, [data[a:b] for a, b in itertools.pairwise(cuts)], monkeypatch)
    code = main(["filter", str(live), "--follow", "--timeout", "25", "--json",
                 "--history", str(hist)])  # fmt: skip
    assert code == 0
    captured = capsys.readouterr()
    followed = json.loads(captured.out)
    assert captured.err.count("samples: alpha") >= 2  # estimates printed as it grew
    whole = malinv.filter(DATA / "log_hot_motor.csv")
    assert followed["n_samples"] == whole.n_samples
    assert followed["parameters"]["alpha"]["value"] == pytest.approx(whole.value("alpha"), 1e-12)
    assert hist.read_text().count("\n") == 1 + whole.n_samples


def test_follow_keeps_the_data_so_far_after_ctrl_c(tmp_path, monkeypatch, capsys):
    live, hist = tmp_path / "live.csv", tmp_path / "h.csv"
    data = (DATA / "log_hot_motor.csv").read_bytes()
    live.write_bytes(data[: len(data) // 2] + b"0.5")  # half a file, cut mid-line
    calls = {"n": 0}
    real_sleep = time.sleep

    def sleep(seconds: float) -> None:
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        real_sleep(min(seconds, 0.01))

    monkeypatch.setattr(time, "sleep", sleep)
    code = main(["filter", str(live), "--follow", "--history", str(hist)])
    assert code == 0
    captured = capsys.readouterr()
    assert "interrupted: the result for the data so far" in captured.err
    n = len(read_track(live, complete_lines=True).t)
    assert hist.read_text().count("\n") == 1 + n
    assert "malinv filter of" in captured.out


def test_follow_waits_for_a_file_that_has_no_header_yet(tmp_path, capsys):
    live = tmp_path / "live.csv"
    live.write_text("# the stand is starting\n")  # (a metadata key may not come twice)
    writer = _writer(DATA / "log_hot_motor.csv", live, 4, 0.3, "ab")
    writer.start()
    assert main(["filter", str(live), "--follow", "--timeout", "1.5"]) == 0
    writer.join()
    assert "malinv: waiting: no header row" in capsys.readouterr().err


def _growing(target: Path, pieces: list[bytes], monkeypatch) -> None:
    """Make ``target`` grow by one piece at each of follow's sleeps, on a clock that
    only those sleeps advance (10 s each): the follow sees every piece, whatever the
    machine's load."""
    clock = {"now": 0.0}
    queue = list(pieces)

    def sleep(seconds: float) -> None:
        clock["now"] += 10.0
        if queue:
            with open(target, "ab") as f:
                f.write(queue.pop(0))

    monkeypatch.setattr(time, "monotonic", lambda: clock["now"])
    monkeypatch.setattr(time, "sleep", sleep)


def test_follow_yields_an_estimate_for_each_growth_and_the_result_at_the_end(tmp_path, monkeypatch):
    data = (DATA / "log_hot_motor.csv").read_bytes()
    header = data.index(b"\nt ") + 1  # the metadata lines, then the header row
    cuts = [header, len(data) // 2 + 7, 3 * len(data) // 4 + 3, len(data)]
    live = tmp_path / "live.csv"
    live.write_bytes(data[:header])
    _growing(live, [data[a:b] for a, b in itertools.pairwise(cuts)], monkeypatch)
    follower = filtering.follow(live, timeout=25.0)
    updates = list(follower)
    assert updates[0].result is None and "no header row" in updates[0].waiting
    results = [u.result for u in updates if u.result is not None]
    so_far = tmp_path / "so_far.csv"
    samples = []
    for cut in cuts[1:]:  # the complete lines of each stage (two end mid-line)
        so_far.write_bytes(data[: data.rindex(b"\n", 0, cut) + 1])
        samples.append(len(read_track(so_far).t))
    whole = malinv.filter(DATA / "log_hot_motor.csv")
    assert [r.n_samples for r in results] == samples and samples[-1] == whole.n_samples
    final = follower.result()
    assert final.value("alpha") == pytest.approx(whole.value("alpha"), rel=1e-12)
    assert final.n_samples == whole.n_samples


def test_follow_refuses_a_file_that_is_no_track_and_a_bad_timeout(tmp_path, monkeypatch):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x\n" + "".join(f"{k},{k}\n" for k in range(30)))
    _growing(bad, [], monkeypatch)
    with pytest.raises(malinv.InputError, match=r"bad\.csv"):
        list(filtering.follow(bad, timeout=25.0))
    with pytest.raises(malinv.InputError, match="timeout"):
        filtering.follow(bad, timeout=0.0)


def test_follow_waits_for_the_ignition_of_a_log_that_has_not_reached_it(tmp_path, monkeypatch):
    data = (DATA / "log_hot_motor.csv").read_text().splitlines(keepends=True)
    header = next(i for i, line in enumerate(data) if line.startswith("t ["))
    early = [line for line in data[header + 1 :] if float(line.split(",")[0]) < 0.06]
    live = tmp_path / "live.csv"
    live.write_text("".join(data[: header + 1]))
    pieces = ["".join(early[k : k + 20]).encode() for k in range(0, len(early), 20)]
    _growing(live, pieces, monkeypatch)
    updates = list(filtering.follow(live, timeout=25.0))
    assert all(u.result is None for u in updates)  # the trigger is at 0.05 s
    assert any(u.waiting.startswith("waiting for the ignition (at 0.05 s") for u in updates)


def test_follow_says_when_the_log_shrinks(tmp_path, monkeypatch):
    data = (DATA / "log_hot_motor.csv").read_bytes()
    live = tmp_path / "live.csv"
    live.write_bytes(data)
    clock = {"now": 0.0, "n": 0}

    def sleep(seconds: float) -> None:
        clock["now"] += 10.0
        clock["n"] += 1
        if clock["n"] == 1:
            live.write_bytes(data[: len(data) // 2])  # replaced by a shorter file

    monkeypatch.setattr(time, "monotonic", lambda: clock["now"])
    monkeypatch.setattr(time, "sleep", sleep)
    updates = list(filtering.follow(live, timeout=25.0))
    said = [u.waiting for u in updates if u.result is None]
    assert any(w.startswith(f"the log shrank from {len(data)} to {len(data) // 2} bytes")
               for w in said)  # fmt: skip
    finals = [u.result for u in updates if u.result is not None]
    assert len(finals) == 2 and finals[1].n_samples < finals[0].n_samples


def test_a_live_line_gives_the_upper_limit_before_a_detection(tmp_path):
    log = tmp_path / "early.csv"
    lines = (DATA / "log_hot_motor.csv").read_text().splitlines()
    log.write_text("\n".join(lines[:69]) + "\n")  # 14 ms of burn: nothing to see yet
    line = follow_line(malinv.filter(log))
    assert re.search(r"alpha < [\d.e+-]+ mrad \(not detected\), phase --, spin --", line)


def test_follow_with_a_plot_on_a_half_written_last_line(tmp_path, monkeypatch, capsys):
    data = (DATA / "log_hot_motor.csv").read_bytes()
    live, plot = tmp_path / "live.csv", tmp_path / "f.png"
    live.write_bytes(data[: len(data) - 40])  # the last line cut in the middle
    _growing(live, [], monkeypatch)
    code = main(["filter", str(live), "--follow", "--timeout", "25", "--plot", str(plot)])
    assert code == 0, capsys.readouterr().err
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_filter_on_a_written_log_matches_the_track_object(tmp_path):
    run = malinv.simulate("report-typical", 2e-3, 1.0, 8.0)
    log = run.to_track(0.02, 9, spin_noise=0.05, metadata={"serial": "X"})
    write_log(tmp_path / "log.csv", log)
    a, b = malinv.filter(log), malinv.filter(tmp_path / "log.csv")
    assert a.value("alpha") == pytest.approx(b.value("alpha"), rel=1e-7)
    assert b.metadata == {"serial": "X"}
