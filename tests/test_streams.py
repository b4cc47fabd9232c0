"""Standard streams: ``-`` as an output writes standard output, ``/dev/stdout`` and other
pipes are written in place, and the command line reads and writes ``-`` both ways."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from malinv import InputError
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
    import malinv

    missing = tmp_path / "missing.csv"
    result = malinv.fit_many([missing], output="-")
    out = capsys.readouterr().out
    assert out == result.to_csv() and out.splitlines()[1].startswith(f"{missing},error,")
    assert not (Path.cwd() / "-").exists()
    with pytest.raises(InputError, match="<stdout>: resume needs a results file"):
        malinv.fit_many([missing], output="-", resume=True)
