"""Test-stand logs: channels, metadata, the measured thrust in the fit, bad logs."""

from __future__ import annotations

import importlib.util
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import malinv
from conftest import BALANCED
from malinv.cli import main
from malinv.dynamics.missile import Table, load_missile
from malinv.estimation import logs
from malinv.io.track import Channel, read_track, write_log

# The default fit estimates the unbalance; these checks are of the balanced fit.

ROOT = Path(__file__).parents[1]
DATA = ROOT / "data"
TRUTH = json.loads((DATA / "truth.json").read_text())
LOG_FILES = ("log_hot_motor.csv", "log_cold_motor.csv")


def _log(thrust_scale=1.05, seed=1, metadata=None, alpha=3e-3, **kw):
    run = malinv.simulate("report-typical", alpha, 0.7, 5.3, thrust_scale=thrust_scale, **kw)
    return run.to_track(0.02, seed, thrust_noise=0.015, spin_noise=0.05, metadata=metadata)


def _generator():
    spec = importlib.util.spec_from_file_location("data_generate", DATA / "generate.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", LOG_FILES)
def test_bundled_logs_are_what_their_generator_writes(name):
    gen = _generator()
    example = next(e for e in gen.LOGS if e["file"] == name)
    made, read = gen.make_log(example), read_track(DATA / name)
    assert read.metadata["serial"] == example["serial"]
    np.testing.assert_allclose(read.t, made.t, atol=1e-9)
    np.testing.assert_allclose(read.x, made.x, rtol=1e-9, atol=1e-15)
    for channel in ("thrust", "spin"):
        assert read.channels[channel].n_dropouts == gen.LOG_DROPOUTS
        np.testing.assert_allclose(
            read.channels[channel].values, made.channels[channel].values, rtol=1e-7
        )
    # Jittered and with a 30 ms gap: irregular sample times.
    assert np.max(np.diff(read.t)) > 0.025 and np.std(np.diff(read.t)[:300]) > 5e-5


def test_a_log_round_trips_with_channels_metadata_and_dropouts(tmp_path):
    log = _log(metadata={"missile": "report-typical", "serial": "A 1", "bench": "north"})
    ch = log.channels["thrust"]
    keep = np.ones(ch.t.size, bool)
    keep[[10, 20, 30]] = False
    thinned = replace(ch, t=ch.t[keep], values=ch.values[keep])
    log = replace(log, channels={**log.channels, "thrust": thinned})
    write_log(tmp_path / "log.csv", log)
    back = read_track(tmp_path / "log.csv")
    assert back.metadata == {"missile": "report-typical", "serial": "A 1", "bench": "north"}
    assert back.channels["thrust"].n_dropouts == 3
    np.testing.assert_allclose(back.channels["thrust"].values, ch.values[keep], rtol=1e-8)
    np.testing.assert_allclose(back.channels["spin"].values, log.channels["spin"].values, rtol=1e-8)
    # Each value keeps the file's line number (for errors naming the line).
    lines = (tmp_path / "log.csv").read_text().splitlines()
    k = 100
    line = lines[int(back.channels["spin"].lines[k]) - 1]
    assert float(line.split(",")[4]) == pytest.approx(back.channels["spin"].values[k], rel=1e-8)


def test_thrust_noise_is_estimated_from_the_load_cell():
    log = _log()
    peak = float(np.max(malinv.simulate("report-typical", 0.0, thrust_scale=1.05).thrust()))
    assert logs.thrust_noise(log.channels["thrust"]) == pytest.approx(0.015 * peak, rel=0.06)


@pytest.mark.parametrize("level, stretch", [(1.05, 1.0), (0.96, 1.0), (1.03, 0.94)])
def test_the_curve_fit_recovers_level_stretch_and_onset(level, stretch):
    nominal = load_missile("report-typical")
    table = nominal.thrust_n
    motor = replace(
        nominal, thrust_n=Table(table.time_s * stretch, table.value * level, table.hold)
    )
    run = malinv.simulate(motor, 3e-3, 0.7, 5.3, ignition_time=0.07)
    acting = run.thrust()
    rng = np.random.default_rng(3)
    measured = acting + rng.normal(0.0, 0.015 * acting.max(), acting.size)
    channel = Channel(run.t, measured, "N")
    curve = logs.fit_curve(channel, nominal, None)
    sd = np.sqrt(np.diag(curve.covariance))
    for got, want, s in zip(curve.vector(), (level, stretch, 0.07), sd, strict=True):
        assert abs(got - want) < 4 * s
    assert sd[0] < 2e-3 and sd[1] < 5e-3 and sd[2] < 2e-3  # (1, 1, s)
    held = logs.fit_curve(channel, nominal, 0.07)
    assert held.onset == 0.07 and held.covariance.shape == (2, 2)


@pytest.mark.parametrize("scale", [1.05, 0.96])
def test_a_hot_or_cold_motor_biases_the_nominal_fit_but_not_the_measured(scale):
    log = _log(thrust_scale=scale, seed=2)
    nominal = malinv.fit(log, thrust="nominal", fixed=BALANCED).parameters["alpha"]
    measured = malinv.fit(log, thrust="measured", fixed=BALANCED)
    a = measured.parameters["alpha"]
    # The side moment is T sin(alpha T / T_ref) (the report's law): a motor 5% hot
    # reads alpha 1.05^2 - 1 = 10% high with the nominal curve, hundreds of its
    # standard errors.
    assert abs(nominal.value / 3e-3 - scale**2) < 0.003
    assert abs(nominal.value - 3e-3) > 100 * nominal.stderr
    assert abs(a.value - 3e-3) < 3 * a.stderr
    assert measured.thrust["source"] == "measured"
    assert measured.thrust["level"] == pytest.approx(scale, abs=3e-3)
    # The load cell's noise widens the interval beyond the camera's alone.
    assert a.stderr > 3 * nominal.stderr


@pytest.mark.slow
def test_measured_thrust_alpha_is_unbiased_and_its_interval_covers():
    """Monte Carlo, 50 logs per motor (5% hot, 4% cold), load cell 1.5%."""
    for scale in (1.05, 0.96):
        z = []
        for seed in range(50):
            r = malinv.fit(_log(thrust_scale=scale, seed=100 + seed), thrust="measured")
            a = r.parameters["alpha"]
            z.append((a.value - 3e-3) / a.stderr)
        z = np.array(z)
        # Mean within 3 standard errors of 0 (sd of the mean ~ 1/sqrt(50)).
        assert abs(z.mean()) < 3 / math.sqrt(50), (scale, z.mean())
        assert 0.7 < z.std() < 1.25, (scale, z.std())
        assert np.mean(np.abs(z) < 1.96) >= 0.9, (scale, np.mean(np.abs(z) < 1.96))


def test_auto_uses_the_thrust_column_and_nominal_ignores_it():
    log = _log()
    assert malinv.fit(log).thrust["source"] == "measured"
    assert malinv.fit(log, thrust="nominal", fixed=BALANCED).thrust == {"source": "nominal"}
    plain = malinv.fit(DATA / "track_5rps.csv")
    assert plain.thrust == {"source": "nominal"}
    with pytest.raises(malinv.InputError, match="no thrust column"):
        malinv.fit(DATA / "track_5rps.csv", thrust="measured")
    with pytest.raises(malinv.InputError, match="cannot be free"):
        malinv.fit(log, free=["ignition_time"])


def test_the_trigger_sets_the_ignition_and_a_fix_overrides_it():
    log = _log(ignition_time=0.05, metadata={"ignition_time": "0.05"})
    r = malinv.fit(log)
    assert r.value("ignition_time") == 0.05 and not r.parameters["ignition_time"].free
    assert abs(r.value("alpha") - 3e-3) < 3 * r.parameters["alpha"].stderr
    wrong = malinv.fit(log, fixed={"ignition_time": 0.0})
    assert wrong.value("ignition_time") == 0.0
    # Without a trigger the onset is measured from the load cell.
    onset = malinv.fit(replace(log, metadata={})).thrust["onset_s"]
    assert abs(onset - 0.05) < 2e-3


def test_the_log_names_its_missile_and_a_flag_overrides_it(tmp_path):
    log = _log(metadata={"missile": "report-typical"})
    write_log(tmp_path / "log.csv", log)
    assert malinv.fit(tmp_path / "log.csv").missile == "report-typical"
    path = tmp_path / "sub"
    path.mkdir()
    text = (ROOT / "src" / "malinv" / "missiles" / "report-typical.toml").read_text()
    (path / "m.toml").write_text(text.replace('name = "report-typical"', 'name = "mine"'))
    write_log(path / "log.csv", replace(log, metadata={"missile": "m.toml"}))
    assert malinv.fit(path / "log.csv").missile == "mine"
    assert malinv.fit(path / "log.csv", missile="report-typical").missile == "report-typical"


def test_a_tachometer_narrows_the_spin_search():
    log = _log()
    lo, hi = logs.spin_range_from(log, (-50.0, 50.0))
    assert lo < 5.3 < hi and hi - lo <= 2.5
    assert logs.spin_range_from(replace(log, channels={}), (-50.0, 50.0)) == (-50.0, 50.0)


@pytest.mark.parametrize("name", LOG_FILES)
def test_bundled_logs_fit_their_truth(name):
    truth = TRUTH[name]
    r = malinv.fit(DATA / name)
    assert r.measurement and r.metadata["serial"] == truth["serial"]
    for key in ("alpha", "phase", "spin"):
        est = r.parameters[key]
        assert abs(est.value - truth[key]) < 3.5 * est.stderr, (key, est.value, est.stderr)


def _edit(path: Path, tmp_path: Path, edit) -> Path:
    lines = path.read_text().splitlines()
    edit(lines)
    out = tmp_path / "bad.csv"
    out.write_text("\n".join(lines) + "\n")
    return out


def _row(lines: list[str], t: float) -> int:
    rows = (i for i, line in enumerate(lines) if line[:1].isdigit())
    return next(i for i in rows if float(lines[i].split(",")[0]) >= t)


def _set(lines: list[str], i: int, column: int, value: str) -> None:
    cells = lines[i].split(",")
    cells[column] = value
    lines[i] = ",".join(cells)


BAD = {
    "thrust not a number": (
        lambda ls: _set(ls, _row(ls, 0.3), 3, "12.5x"),
        "line {line}, column thrust",
    ),
    "thrust unit": (
        lambda ls: ls.__setitem__(
            next(i for i, line in enumerate(ls) if line.startswith("t ")),
            "t [s],x [in],y [in],thrust [lbs],spin [rev/s]",
        ),
        "unknown unit [lbs] for column thrust",
    ),
    "thrust below zero in the burn": (
        lambda ls: _set(ls, _row(ls, 0.3), 3, "-20000"),
        "line {line}, column thrust: thrust",
    ),
    "spin out of range": (
        lambda ls: _set(ls, _row(ls, 0.3), 4, "75"),
        "line {line}, column spin: spin 75 rev/s is outside +-50 rev/s",
    ),
    "missing missile": (
        lambda ls: ls.__setitem__(0, "# missile: nowhere.toml"),
        "metadata missile: no missile file",
    ),
    "unknown missile": (
        lambda ls: ls.__setitem__(0, "# missile: no-such-missile"),
        "metadata missile: 'no-such-missile' is neither",
    ),
    "time backwards": (
        lambda ls: _set(ls, _row(ls, 0.3), 0, "0.25"),
        "line {line}: t = 0.25",
    ),
    "trigger not a number": (
        lambda ls: ls.__setitem__(1, "# ignition_time: soon"),
        "line 2: ignition_time = 'soon' is not a number",
    ),
}


@pytest.mark.parametrize("command", ["fit", "filter"])
@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_log_is_one_line_naming_file_line_and_column(case, command, tmp_path, capsys):
    edit, needle = BAD[case]
    lines = (DATA / "log_hot_motor.csv").read_text().splitlines()
    row = _row(lines, 0.3) + 1
    bad = _edit(DATA / "log_hot_motor.csv", tmp_path, edit)
    out = tmp_path / "r.json"
    assert main([command, str(bad), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"malinv: error: {bad}: ") and err.count("\n") == 1, err
    assert needle.format(line=row) in err, err
    assert not out.exists()


def test_a_load_cell_offset_near_zero_is_not_an_error(tmp_path):
    log = _log()
    ch = log.channels["thrust"]
    shifted = replace(ch, values=ch.values - 0.02 * ch.values.max())  # -2% offset
    r = malinv.fit(replace(log, channels={**log.channels, "thrust": shifted}))
    assert r.thrust["source"] == "measured" and r.converged
