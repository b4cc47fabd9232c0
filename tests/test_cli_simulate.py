"""`malinv simulate` from the command line."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from malinv import simulate
from malinv.cli import main
from malinv.io.track import read_track
from malinv.units import INCH_M


def test_simulate_writes_a_track_that_reads_back(tmp_path, capsys):
    out = tmp_path / "track.csv"
    code = main(
        [
            "simulate",
            "--alpha",
            "0.003",
            "--spin",
            "5",
            "--phase",
            "0.4",
            "--t-end",
            "0.5",
            "--rate",
            "200",
            "-o",
            str(out),
            "--json",
        ]
    )
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["n_samples"] == 101 and summary["missile"] == "report-typical"
    assert summary["parameters"]["spin"] == {"value": 5.0, "unit": "rev/s"}
    lines = out.read_text().splitlines()
    assert lines[2] == "t [s],x [in],y [in]" and lines[0].startswith("# malinv simulate")
    track = read_track(out)
    expected = simulate("report-typical", 0.003, 0.4, 5.0, t=track.t)
    assert np.abs(track.x - expected.x).max() < 1e-9 * INCH_M * 10
    assert summary["max_radius"]["value"] == pytest.approx(
        np.hypot(expected.x, expected.y).max() / INCH_M, rel=1e-9
    )


def test_noise_is_seeded(tmp_path):
    paths = [tmp_path / f"{k}.csv" for k in range(3)]
    for path, seed in zip(paths, (7, 7, 8), strict=True):
        assert (
            main(
                [
                    "simulate",
                    "--alpha",
                    "0.001",
                    "--noise",
                    "0.02",
                    "--seed",
                    str(seed),
                    "--length-unit",
                    "mm",
                    "-o",
                    str(path),
                ]
            )
            == 0
        )
    a, b, c = (read_track(p) for p in paths)
    assert np.array_equal(a.x, b.x) and not np.array_equal(a.x, c.x)
    clean = simulate("report-typical", 0.001, t=a.t)
    residual = np.concatenate([a.x - clean.x, a.y - clean.y]) / 0.001  # mm
    assert residual.std() == pytest.approx(0.02, rel=0.05)
    assert a.length_unit == "mm"


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--alpha", "abc"], "--alpha"),
        (["--alpha", "0.001", "--rate", "-5"], "--rate"),
        (["--alpha", "0.001", "--noise", "-1"], "--noise"),
        (["--alpha", "0.001", "--t-end", "nan"], "--t-end"),
        (["--alpha", "0.001", "--missile", "nowhere.toml"], "nowhere.toml"),
        (["--alpha", "0.001", "--units", "imperial"], "--units"),
    ],
)
def test_bad_values_exit_2_with_one_line(tmp_path, capsys, argv, needle):
    out = tmp_path / "never.csv"
    assert main(["simulate", *argv, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1
    assert not out.exists()


def test_console_script_has_no_traceback(tmp_path):
    out = tmp_path / "x.csv"
    proc = subprocess.run(
        [sys.executable, "-m", "malinv.cli", "simulate", "--alpha", "x", "-o", str(out)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1
    assert not out.exists()


def test_existing_output_survives_a_failed_run(tmp_path, capsys):
    out = tmp_path / "keep.csv"
    out.write_text("precious")
    assert main(["simulate", "--alpha", "0.001", "--rate", "0", "-o", str(out)]) == 2
    assert out.read_text() == "precious"


def test_a_write_that_fails_half_way_leaves_the_old_file_and_no_temporary(tmp_path):
    """The write itself fails (a file-size limit of 4 kB, like a full disk): the
    existing output is untouched, no temporary file is left, one line, exit 2."""
    out = tmp_path / "keep.csv"
    out.write_text("precious")

    def limit() -> None:
        import resource
        import signal

        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))

    proc = subprocess.run(
        [sys.executable, "-m", "malinv.cli", "simulate", "--alpha", "0.001", "-o", str(out)],
        capture_output=True,
        text=True,
        preexec_fn=limit,
    )
    assert proc.returncode == 2, proc.stderr
    assert out.read_text() == "precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.csv"]
    assert "cannot write" in proc.stderr and proc.stderr.count("\n") == 1


def test_the_summary_is_the_runs_numbers_in_the_asked_unit():
    run = simulate("report-typical", 0.002, 0.3, 4.0, t=np.linspace(0.0, 0.6, 301),
                   thrust_scale=1.05)  # fmt: skip
    inches, mm = run.summary(), run.summary("mm")
    radius = np.hypot(run.x, run.y)
    assert inches["max_radius"] == {"value": radius.max() / INCH_M, "unit": "in"}
    assert mm["max_radius"]["value"] == pytest.approx(radius.max() * 1e3, rel=1e-15)
    final = mm["final_position"]
    assert (final["x"], final["y"]) == pytest.approx((run.x[-1] * 1e3, run.y[-1] * 1e3), 1e-15)
    assert final["unit"] == "mm"
    assert inches["max_theta"] == {"value": run.theta.max(), "unit": "rad"}
    assert inches["parameters"] == {
        "alpha": {"value": 0.002, "unit": "rad"},
        "phase": {"value": 0.3, "unit": "rad"},
        "spin": {"value": 4.0, "unit": "rev/s"},
        "ignition_time": {"value": 0.0, "unit": "s"},
        "thrust_scale": {"value": 1.05, "unit": "1"},
        "cg_offset_x": {"value": 0.0, "unit": "in"},
        "cg_offset_y": {"value": 0.0, "unit": "in"},
        "tilt_x": {"value": 0.0, "unit": "rad"},
        "tilt_y": {"value": 0.0, "unit": "rad"},
    }
    assert inches["start"] == "straight"
    assert (inches["n_samples"], inches["t_end"], inches["missile"]) == (301, 0.6, "report-typical")
    assert inches["units"] == "consistent" and inches["inertia_rate_terms"] is False


def test_simulate_takes_the_unbalance_and_the_start(tmp_path, capsys):
    """--unbalance in the output's length unit and rad, over the missile file's values;
    the header and the JSON summary record them, and the track is the API's."""
    out = tmp_path / "u.csv"
    args = ["simulate", "--alpha", "0.002", "--spin", "7", "--length-unit", "mm", "-o", str(out),
            "--unbalance", "cg_offset_x=0.1,tilt_y=4e-5", "--start", "equilibrium",
            "--json"]  # fmt: skip
    assert main(args) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["parameters"]["cg_offset_x"] == {"value": pytest.approx(0.1), "unit": "mm"}
    assert summary["parameters"]["tilt_y"] == {"value": 4e-5, "unit": "rad"}
    assert (
        summary["parameters"]["cg_offset_y"]["value"] == 0.0 and summary["start"] == "equilibrium"
    )
    header = out.read_text().splitlines()[1]  # the second comment line
    assert "cg_offset_x=0.1" in header and "start=equilibrium" in header
    track = read_track(out)
    want = simulate("report-typical", 0.002, spin=7.0, t=track.t, cg_offset_x=1e-4, tilt_y=4e-5,
                    start="equilibrium")  # fmt: skip
    assert np.abs(track.x - want.x).max() / 1e-3 < 1e-9  # written with 10 significant digits
    balanced = simulate("report-typical", 0.002, spin=7.0, t=track.t)
    assert np.abs(track.x - balanced.x).max() / 1e-3 > 0.5  # the unbalance moves it 0.9 mm


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("alpha=0.1", "alpha is not an unbalance parameter"),
        ("cg_offset_z=1", "unknown parameter 'cg_offset_z'"),
        ("tilt_x=0.3", "tilt_x = 0.3 rad is outside +-0.05 rad"),
        ("unbalance=0,tilt_x=1e-5", "tilt_x is given twice"),
        ("tilt_x", "expected NAME=VALUE"),
    ],
)
def test_a_bad_unbalance_is_one_line(tmp_path, capsys, value, message):
    out = tmp_path / "u.csv"
    assert main(["simulate", "--alpha", "0.001", "--unbalance", value, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("malinv: error: command line: --unbalance:") and message in err
    assert err.count("\n") == 1 and not out.exists()
