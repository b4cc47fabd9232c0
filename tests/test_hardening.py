"""Every input and output path answers in one line and never destroys data."""

from __future__ import annotations

import json
import os
import re
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from malinv.cli import main

DATA = Path(__file__).parents[1] / "data"
MISSILES = Path(__file__).parents[1] / "src" / "malinv" / "missiles"
EXE = [sys.executable, "-m", "malinv.cli"]


@pytest.fixture
def track(tmp_path):
    path = tmp_path / "track.csv"
    path.write_bytes((DATA / "track_5rps.csv").read_bytes())
    return path


def _one_line(capsys, needle: str) -> None:
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1, err
    assert "Traceback" not in err


@pytest.mark.parametrize("flag", ["-o", "--plot"])
def test_an_output_that_is_the_input_is_refused(track, capsys, flag):
    before = track.read_bytes()
    target = str(track) if flag == "-o" else str(track.with_suffix(".png"))
    if flag == "--plot":
        track.with_suffix(".png").symlink_to(track)  # the same file under a plot's name
    assert main(["fit", str(track), flag, target]) == 2
    _one_line(capsys, "is an input of this command")
    assert track.read_bytes() == before


def test_two_outputs_on_one_file_are_refused(track, tmp_path, capsys):
    out = tmp_path / "same.png"
    assert main(["fit", str(track), "-o", str(out), "--plot", str(out)]) == 2
    _one_line(capsys, "is also the other output")
    assert not out.exists()


@pytest.mark.parametrize("flag", ["-o", "--plot"])
def test_a_folder_is_refused_before_anything_is_written(track, tmp_path, capsys, flag):
    other = tmp_path / ("r.png" if flag == "-o" else "r.json")
    other_flag = "--plot" if flag == "-o" else "-o"
    assert main(["fit", str(track), flag, str(tmp_path), other_flag, str(other)]) == 2
    _one_line(capsys, "is a folder")
    assert not other.exists()
    assert main(["fit", str(track), "-o", "/"]) == 2
    _one_line(capsys, "/: is a folder")


def test_an_empty_output_path_is_refused(capsys):
    assert main(["simulate", "--alpha", "0.001", "-o", ""]) == 2
    _one_line(capsys, "the output path is empty")


def test_a_symlink_is_followed_and_kept(track, tmp_path):
    real = tmp_path / "real.json"
    real.write_text("old")
    link = tmp_path / "link.json"
    link.symlink_to(real)
    assert main(["fit", str(track), "-o", str(link)]) == 0
    assert link.is_symlink() and json.loads(real.read_text())["converged"] is True


def test_a_device_is_written_through_not_replaced(track):
    assert main(["fit", str(track), "-o", os.devnull]) == 0
    assert stat.S_ISCHR(os.stat(os.devnull).st_mode)


def test_plot_formats_follow_the_extension(track, tmp_path, capsys, saved_figures):
    """.pdf and .svg give whole documents of that format, the figure's size (11 x 4.8
    in: 792 x 345.6 pt), the SVG with a group for each line (.png: the fit's CLI test
    checks the image it draws); any other extension is refused."""
    import xml.etree.ElementTree as ET

    for ext in ("pdf", "svg"):
        assert main(["fit", str(track), "--plot", str(tmp_path / f"fit.{ext}")]) == 0
    _, svg = saved_figures
    data = (tmp_path / "fit.pdf").read_bytes()
    assert data.startswith(b"%PDF-") and data.rstrip().endswith(b"%%EOF")
    assert re.findall(rb"/MediaBox \[ ?([0-9. ]+?) ?\]", data) == [b"0 0 792 345.6"]
    root = ET.parse(tmp_path / "fit.svg").getroot()
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    assert (root.get("width"), root.get("height")) == ("792pt", "345.6pt")
    groups = [g.get("id", "") for g in root.iter("{http://www.w3.org/2000/svg}g")]
    assert sum(g.startswith("line2d_") for g in groups) >= len(svg.axes[0].get_lines())
    capsys.readouterr()
    assert main(["fit", str(track), "--plot", str(tmp_path / "fit.jpg")]) == 2
    _one_line(capsys, "the plot's extension must be one of .png, .pdf, .svg")


def test_nothing_but_malinv_reaches_stdout_and_stderr(track, tmp_path):
    """A plot (matplotlib) and a huge fit (LAPACK) print nothing of their own."""
    proc = subprocess.run(
        [*EXE, "fit", str(track), "--plot", str(tmp_path / "f.png"), "--json"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0 and proc.stderr == ""
    json.loads(proc.stdout)


def test_a_full_stdout_is_one_line(track):
    with open("/dev/full", "w") as full:
        proc = subprocess.run([*EXE, "fit", str(track)], stdout=full, stderr=subprocess.PIPE)
    err = proc.stderr.decode()
    assert proc.returncode == 2 and err.count("\n") == 1 and "No space left" in err


def test_a_closed_pipe_exits_quietly():
    proc = subprocess.run(
        f"{sys.executable} -m malinv.cli listing --alpha 0.005 | head -1",
        shell=True,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0 and proc.stderr == "" and proc.stdout.count("\n") == 1


@pytest.mark.parametrize(
    ("sig", "code", "word"),
    [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")],
)
def test_interrupted_runs_leave_one_line_and_no_files(tmp_path, sig, code, word):
    """A long fit (a weak 10 s track) interrupted at 1 s: one line, no output, no
    temporary file."""
    out = tmp_path / "t.csv"
    assert main(["simulate", "--alpha", "0", "--spin", "3", "--t-end", "10", "--noise", "0.02",
                 "-o", str(out)]) == 0  # fmt: skip
    proc = subprocess.Popen(
        [*EXE, "fit", str(out), "-o", str(tmp_path / "r.json"), "--plot", str(tmp_path / "f.png")],
        stderr=subprocess.PIPE,
        text=True,
    )
    time.sleep(1.0)
    proc.send_signal(sig)
    err = proc.communicate(timeout=60)[1]
    assert proc.returncode == code and err == f"malinv: {word}\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.csv"]


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["simulate", "--alpha", "0.001", "--t-end", "1e9", "-o", "x.csv"],
         "1e9 is outside the duration range: above 0 and at most 100 s"),
        (["simulate", "--alpha", "0.001", "--rate", "1e9", "-o", "x.csv"],
         "1e9 is outside the frame rate range: above 10 and at most 1000000 Hz"),
        (["simulate", "--alpha", "0.001", "--t-end", "100", "--rate", "1e5", "-o", "x.csv"],
         "100 s at 100000 Hz is 10000001 samples: more than 2000000"),
        (["simulate", "--alpha", "0.001", "--spin", "-1e1", "--t-end", "0.1", "-o", "/"],
         "is a folder"),
        (["fit", "TRACK", "--fix", "spin=1e300"], "spin = 1e+300 rev/s is outside"),
        (["fit", "TRACK", "--fix", "spin=1e6"], "spin = 1e+06 rev/s is outside"),
    ],
)  # fmt: skip
def test_bounded_work(track, tmp_path, capsys, argv, needle):
    argv = [str(track) if a == "TRACK" else a for a in argv]
    begin = time.perf_counter()
    assert main(argv) == 2
    assert time.perf_counter() - begin < 2.0
    _one_line(capsys, needle)


def _shifted(tmp_path, scale: float, offset: float, unit: str = "s") -> Path:
    lines = (DATA / "track_5rps.csv").read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("t "))
    out = [f"t [{unit}],x [in],y [in]"]
    for line in lines[start + 1 :]:
        t, x, y = line.split(",")
        out.append(f"{float(t) * scale + offset!r},{x},{y}")
    path = tmp_path / "shifted.csv"
    path.write_text("\n".join(out) + "\n")
    return path


@pytest.mark.parametrize(
    ("scale", "offset", "needle"),
    [
        (1000.0, 0.0, "t looks like milliseconds (label the column `t [ms]`)"),
        (1.0, 1000.0, "t starts at 1000 s, 999.05 s after the burn ends"),
        (1.0, 1.7e9, "t starts at 1.7e+09 s"),
    ],
    ids=["milliseconds labelled seconds", "a clock offset", "Unix epoch"],
)
def test_a_wrong_clock_is_refused_at_once_with_a_hint(tmp_path, capsys, scale, offset, needle):
    path = _shifted(tmp_path, scale, offset)
    begin = time.perf_counter()
    assert main(["fit", str(path)]) == 2
    assert time.perf_counter() - begin < 1.0
    _one_line(capsys, needle)


def test_a_clock_offset_with_the_ignition_fitted_is_quick(tmp_path, capsys):
    """The ideal stand only spins until ignition: nothing is integrated before it."""
    path = _shifted(tmp_path, 1.0, 1000.0)
    begin = time.perf_counter()
    assert main(["fit", str(path), "--fix", "ignition_time=1000", "--json"]) == 0
    assert time.perf_counter() - begin < 2.0
    printed = json.loads(capsys.readouterr().out)
    assert printed["measurement"] and abs(printed["parameters"]["alpha"]["value"] - 3e-3) < 1e-5


@pytest.mark.parametrize(
    ("old", "new", "needle"),
    [
        ("value = -135.0", "value = -" + "9" * 400, "geometry.nozzle_z.value: 99999"),
        ('unit = "slug*in^2"', 'unit = "slug*in^99999999999"', "a power beyond 4 is not a unit"),
        ('unit = "in" }', 'unit = "in^-400" }', "a power beyond 4"),
        ("[environment]", "[environment]\nx = " + "[" * 2000 + "]" * 2000, "nested too deeply"),
    ],
    ids=["400-digit number", "unit power", "negative unit power", "deep nesting"],
)  # fmt: skip
def test_hostile_missile_files_are_one_line(tmp_path, capsys, old, new, needle):
    text = (MISSILES / "report-typical.toml").read_text()
    path = tmp_path / "hostile.toml"
    path.write_text(text.replace(old, new, 1))
    assert main(["simulate", "--missile", str(path), "--alpha", "0.001", "-o",
                 str(tmp_path / "x.csv")]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert needle.replace("99999", "-99999") in err or needle in err, err
    assert err.count("\n") == 1 and not (tmp_path / "x.csv").exists()


def test_json_never_holds_infinity(track, capsys):
    assert main(["fit", str(track), "--free", "thrust_scale", "--json"]) == 0
    text = capsys.readouterr().out
    assert "Infinity" not in text and "NaN" not in text
    json.loads(text)
