"""Standard streams: ``-`` as an output writes standard output, ``/dev/stdout`` and other
pipes are written in place, and the command line reads and writes ``-`` both ways."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import malinv
from malinv import InputError
from malinv.cli import main
from malinv.io.fileio import atomic_write_text, write_all

ROOT = Path(__file__).parents[1]


def _python(code: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, **kw)  # fmt: skip


def test_dash_writes_standard_output_after_the_files(tmp_path, capsys):
    other = tmp_path / "other.txt"
    write_all([("-", lambda p: p.write_text("to stdout\n")), (other, lambda p: p.write_text("x"))])
    assert capsys.readouterr().out == "to stdout\n" and other.read_text() == "x"
    with pytest.raises(InputError, match="<stdout>: two outputs to standard output"):
        write_all([("-", lambda p: p.write_text("a")), ("-", lambda p: p.write_text("b"))])
    assert capsys.readouterr().out == ""
    with pytest.raises(RuntimeError):  # a failed writer: nothing reaches stdout
        write_all([("-", lambda p: p.write_text("half")), (other, _fails)])
    assert capsys.readouterr().out == "" and other.read_text() == "x"
    assert not list(tmp_path.glob(".*.tmp"))


def _fails(path: Path) -> None:
    raise RuntimeError("the writer failed")


def test_dev_stdout_is_written_in_place_through_a_pipe():
    """/dev/stdout on a pipe resolved to /proc/.../pipe:[n], a path that does not exist."""
    code = "from malinv.io.fileio import atomic_write_text as w; w('/dev/stdout', 'a\\n' * 3)"
    done = _python(code)  # captured: stdout is a pipe
    assert done.returncode == 0 and done.stdout == "a\n" * 3, done.stderr
    long = code.replace("* 3", "* 300000")
    piped = subprocess.run(f'"{sys.executable}" -c "{long}" | head -n 2', shell=True,
                           capture_output=True, text=True, timeout=120)  # fmt: skip
    assert piped.stdout == "a\n" * 2 and "/proc/" not in piped.stderr, piped.stderr


def test_an_output_over_an_input_or_a_folder_is_still_refused(tmp_path):
    track = tmp_path / "t.csv"
    track.write_text("t,x,y\n")
    with pytest.raises(InputError, match="is an input of this command"):
        atomic_write_text(track, "x", inputs=[track, "-"])
    with pytest.raises(InputError, match="is a folder"):
        atomic_write_text(tmp_path, "x")


def test_a_batch_to_dash_prints_its_csv_and_cannot_resume(tmp_path, capsys):
    missing = tmp_path / "missing.csv"
    result = malinv.fit_many([missing], output="-")
    out = capsys.readouterr().out
    assert out == result.to_csv() and out.splitlines()[1].startswith(f"{missing},error,")
    assert not (Path.cwd() / "-").exists()
    with pytest.raises(InputError, match="<stdout>: resume needs a results file"):
        malinv.fit_many([missing], output="-", resume=True)


def _malinv(args: str) -> str:
    return f'"{sys.executable}" -m malinv.cli {args}'


def test_the_command_line_pipes_simulate_into_fit_and_into_head(tmp_path):
    simulate = _malinv("simulate --alpha 0.003 --spin 5 --noise 0.02 --rate 200 -o -")
    piped = subprocess.run(f"{simulate} | {_malinv('fit - --json')}", shell=True, cwd=tmp_path,
                           capture_output=True, text=True, timeout=300)  # fmt: skip
    assert piped.returncode == 0, piped.stderr
    result = json.loads(piped.stdout)
    assert result["n_samples"] == 241 and abs(result["parameters"]["alpha"]["value"] - 3e-3) < 1e-4
    assert not list(tmp_path.iterdir())  # no file named '-'
    head = subprocess.run(f"{simulate.replace('-o -', '-o /dev/stdout')} | head -n 3", shell=True,
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert head.stdout.splitlines()[2] == "t [s],x [in],y [in]" and head.stderr == "", head.stderr


@pytest.fixture(scope="module")
def track_text() -> str:
    from malinv.io.track import format_track_csv

    run = malinv.simulate("report-typical", 3e-3, 0.7, 5.3, t=np.arange(241) / 200)
    track = run.to_track(0.02, 3)
    return format_track_csv(track.t, track.x, track.y, "in")


def _stdin(monkeypatch, text: str) -> None:
    monkeypatch.setattr(sys, "stdin", io.TextIOWrapper(io.BytesIO(text.encode())))


def test_fit_and_filter_read_standard_input_and_write_standard_output(
    track_text, monkeypatch, capsys
):
    for name in ("-", "/dev/stdin"):
        _stdin(monkeypatch, track_text)
        assert main(["fit", name, "-o", "-"]) == 0
        out, err = capsys.readouterr()
        assert json.loads(out)["n_samples"] == 241  # the JSON on stdout, the report on stderr
        assert err.startswith(f"malinv fit of {'<stdin>' if name == '-' else name}:")
    _stdin(monkeypatch, track_text)
    assert main(["filter", "-", "--history", "-", "-o", "-"]) == 2
    assert "two outputs to standard output" in capsys.readouterr().err
    _stdin(monkeypatch, track_text)
    assert main(["filter", "-", "--history", "-"]) == 0
    out, err = capsys.readouterr()
    assert out.startswith("t [s],alpha [rad],") and len(out.splitlines()) == 242
    assert err.startswith("malinv filter of <stdin>: ")
    _stdin(monkeypatch, track_text)
    assert main(["filter", "-", "--follow"]) == 2
    assert "follow: log: needs a file that grows, not standard input" in capsys.readouterr().err


def test_columns_and_a_profile_on_the_command_line(track_text, tmp_path, capsys):
    lines = track_text.splitlines()
    lines[0] = "Time,Point 1 X,Point 1 Y"
    export = tmp_path / "export.csv"
    export.write_text("\n".join(lines) + "\n")
    assert main(["fit", str(export)]) == 2
    assert "a column map names other columns (--columns" in capsys.readouterr().err
    mapped = ["fit", str(export), "--json", "--columns", "t=Time,x=Point 1 X [in]",
              "--columns", 'y="Point 1 Y"']  # fmt: skip
    assert main(mapped) == 0
    alpha = json.loads(capsys.readouterr().out)["parameters"]["alpha"]["value"]
    profile = tmp_path / "lab.toml"
    profile.write_text('[columns]\nt = "Time"\nx = "Point 1 X"\ny = "Nowhere"\n')
    assert main(["fit", str(export), "--json", "--profile", str(profile)]) == 2
    assert "y = 'nowhere' is not a column" in capsys.readouterr().err
    assert main(["fit", str(export), "--json", "--profile", str(profile), "--columns",
                 "y=Point 1 Y"]) == 0  # fmt: skip
    assert json.loads(capsys.readouterr().out)["parameters"]["alpha"]["value"] == alpha
    assert main(["batch", str(export), "-o", "-", "--profile", str(profile), "--columns",
                 "y=Point 1 Y"]) == 0  # fmt: skip
    out, err = capsys.readouterr()
    assert out.splitlines()[1].startswith(f"{export},ok,,{alpha!r},")
    assert err == "1 tracks: 1 ok, 0 failed; rows in standard output\n"
