"""Batch under concurrency and faults: a locked results file, whole rows or none,
interrupts and dying parents, regular files only, bounded workers, malinv's own errors."""

from __future__ import annotations

import csv
import errno
import io
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import malinv
from malinv import batch
from malinv.errors import ComputationError, InputError, MalinvError

EXE = [sys.executable, "-m", "malinv.cli"]
QUIET = {"stdout": subprocess.PIPE, "stderr": subprocess.PIPE, "text": True}


def _short_track(path: Path, seed: int) -> Path:
    """A short, cheap track (0.6 s at 200 Hz): a batch row costs little."""
    t = np.arange(121) / 200.0
    run = malinv.simulate("report-typical", 3e-3, 0.5, 5.0 + 0.1 * seed, t=t)
    malinv.write_track(path, *(lambda tr: (tr.t, tr.x, tr.y))(run.to_track(0.02, seed)))
    return path


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    root = tmp_path_factory.mktemp("lots")
    out = {}
    for name, seeds in (("A", range(4)), ("B", range(10, 14))):
        (root / name).mkdir()
        out[name] = [_short_track(root / name / f"{name.lower()}{s}.csv", s) for s in seeds]
    return out


def _rows(path: Path) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(path.read_text())))


def _children(pid: int) -> set[int]:
    found = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        found.update(int(p) for p in text)
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


def test_a_second_batch_on_the_same_file_waits_and_nothing_is_lost(folders, tmp_path):
    results = tmp_path / "r.csv"
    first = batch.Output(results, resume=True)  # this process holds the file
    first.append(batch.error_row("held.csv", "a row of the first batch", key="k-held"))
    code = (
        "import sys, malinv; "
        f"r = malinv.fit_many({[str(p) for p in folders['B']]!r}, output={str(results)!r}, "
        "resume=True); print(len(r.rows))"
    )
    second = subprocess.Popen([sys.executable, "-c", code], **QUIET)
    said = second.stderr.readline()  # blocks until the second batch reaches the lock
    assert "r.csv is being written by another batch: waiting for it to finish" in said
    time.sleep(0.5)
    assert second.poll() is None, "the second batch waits for the lock"
    first.finish(["k-held"])
    out, err = second.communicate(timeout=120)
    assert second.returncode == 0, err
    assert out.strip() == "4"
    tracks = [r["track"] for r in _rows(results)]
    assert tracks[:4] == [str(p) for p in folders["B"]] and tracks[4:] == ["held.csv"]


@pytest.mark.slow
def test_two_resumed_command_line_batches_at_once_keep_every_row(folders, tmp_path):
    results = tmp_path / "r.csv"
    runs = [
        subprocess.Popen([*EXE, "batch", str(p.parent), "-o", str(results), "--resume"], **QUIET)
        for p in (folders["A"][0], folders["B"][0])
    ]
    for run in runs:
        run.communicate(timeout=180)
        assert run.returncode == 0
    tracks = [r["track"] for r in _rows(results)]
    assert sorted(tracks) == sorted(str(p) for p in folders["A"] + folders["B"])


def test_a_write_the_disk_cannot_take_is_undone_and_said(folders, tmp_path, monkeypatch):
    results = tmp_path / "r.csv"
    out = batch.Output(results, resume=False)
    out.append(batch.error_row("one.csv", "first", key="k1"))
    size = results.stat().st_size
    calls = {"n": 0}
    real_write = os.write

    def full_disk(fd, data):
        calls["n"] += 1
        if calls["n"] == 1:
            return real_write(fd, data[:7])  # a short write, then the disk is full
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(batch.os, "write", full_disk)
    with pytest.raises(InputError, match=r"r\.csv: cannot write a row \(No space left on device\)"):
        out.append(batch.error_row("two.csv", "second", key="k2"))
    monkeypatch.undo()
    assert results.stat().st_size == size  # the cut row is gone
    out.finish(["k1", "k2"])
    assert [r["track"] for r in _rows(results)] == ["one.csv"]


def test_fifos_devices_and_folders_are_rows_never_opened(folders, tmp_path):
    lot = tmp_path / "lot"
    lot.mkdir()
    good = _short_track(lot / "good.csv", 1)
    os.mkfifo(lot / "fifo.csv")
    (lot / "zero.csv").symlink_to("/dev/zero")
    started = time.perf_counter()
    rows = batch.fit_many(lot).rows
    assert time.perf_counter() - started < 20
    by_name = {Path(r["track"]).name: r for r in rows}
    assert by_name["good.csv"]["status"] == "ok"
    kinds = {"fifo.csv": "a FIFO (a named pipe)", "zero.csv": "a device"}
    for name, kind in kinds.items():
        assert by_name[name]["status"] == "error"
        assert by_name[name]["error"] == f"{lot / name}: is {kind}, not a regular file"
    assert batch.key_of(str(lot / "fifo.csv"), batch.Settings()) != batch.key_of(
        str(good), batch.Settings()
    )


def test_workers_are_capped_by_the_tracks_and_the_cores(folders, monkeypatch):
    seen = []
    real = batch.cf.ProcessPoolExecutor

    def recording(n, **kwargs):
        seen.append(n)
        return real(n, **kwargs)

    monkeypatch.setattr(batch.cf, "ProcessPoolExecutor", recording)
    rows = batch.fit_many(folders["A"][:2], workers=1024).rows
    assert seen == [min(2, os.cpu_count())] and len(rows) == 2


@pytest.mark.parametrize(
    ("kwargs", "where"),
    [
        ({"tracks": [None]}, "tracks[0]: expected a path or a Track, got None"),
        ({"tracks": 5}, "tracks: expected paths or Tracks, got int"),
        ({"workers": "2"}, "workers: expected a whole number >= 1, got '2'"),
        ({"workers": 0}, "workers: expected a whole number >= 1, got 0"),
        ({"workers": True}, "workers: expected a whole number >= 1, got True"),
        ({"executor": object()}, "executor: has no submit method"),
        ({"tracks_per_task": 1.5}, "tracks_per_task: expected a whole number >= 1, got 1.5"),
        ({"free": [1]}, "free: expected parameter names, got [1]"),
        ({"fixed": {"spin": "5"}}, "fixed spin: expected a number, got '5'"),
        ({"fixed": [("spin", 5)]}, "fixed: expected a dict of values"),
        ({"spin_range": (1,)}, "spin_range: expected (low, high) in rev/s, got (1,)"),
        ({"progress": 3}, "progress: expected None, True, False, a label or a callable"),
        ({"output": 3}, "output: expected a path, got int"),
    ],
)
def test_bad_arguments_are_malinv_errors(folders, kwargs, where):
    args = {"tracks": folders["A"][:1], **kwargs}
    with pytest.raises(InputError, match="^fit_many: " + __import__("re").escape(where)):
        batch.fit_many(args.pop("tracks"), **args)


def test_one_path_is_one_input_not_its_characters(folders):
    one = batch.fit_many(str(folders["A"][0])).rows
    assert [r["track"] for r in one] == [str(folders["A"][0])]
    folder = batch.fit_many(folders["A"][0].parent).rows
    assert [r["track"] for r in folder] == [str(p) for p in sorted(folders["A"])]


def test_every_error_malinv_raises_is_a_malinv_error():
    assert issubclass(InputError, MalinvError) and issubclass(ComputationError, MalinvError)
    assert issubclass(InputError, ValueError) and issubclass(ComputationError, RuntimeError)
    assert malinv.MalinvError is MalinvError
    with pytest.raises(MalinvError):
        malinv.fit_many([None])


def _slow_batch(tmp_path: Path, folders, jobs: int) -> tuple[subprocess.Popen, Path]:
    """A command-line batch of many tracks on local workers, started in its own session
    (so that a signal to its group is what a terminal's Ctrl-C sends)."""
    lot = tmp_path / "many"
    lot.mkdir()
    for k in range(24):
        (lot / f"m{k:02d}.csv").write_bytes(folders["A"][k % 4].read_bytes())
    results = tmp_path / "r.csv"
    proc = subprocess.Popen(
        [*EXE, "batch", str(lot), "-o", str(results), "--jobs", str(jobs)],
        start_new_session=True, **QUIET,
    )  # fmt: skip
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if results.exists() and len(_rows(results)) >= 2:
            break
        time.sleep(0.05)
    return proc, results


@pytest.mark.slow
def test_ctrl_c_with_workers_exits_130_keeps_rows_and_stops_the_workers(folders, tmp_path):
    proc, results = _slow_batch(tmp_path, folders, 2)
    workers = _children(proc.pid)
    assert workers, "the batch runs on worker processes"
    os.killpg(proc.pid, signal.SIGINT)  # the whole group, as a terminal does
    _, err = proc.communicate(timeout=20)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "Exception in initializer" not in err
    assert err.strip().splitlines()[-1] == "malinv: interrupted"
    rows = _rows(results)
    assert 2 <= len(rows) < 24 and all(r["status"] == "ok" for r in rows)
    time.sleep(1.0)
    assert not any(_alive(pid) for pid in workers)


@pytest.mark.slow
def test_workers_die_with_a_parent_killed_with_sigkill(folders, tmp_path):
    proc, _ = _slow_batch(tmp_path, folders, 2)
    workers = _children(proc.pid)
    assert workers
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=20)
    deadline = time.monotonic() + 3 * batch.PARENT_POLL_S + 5
    while time.monotonic() < deadline and any(_alive(pid) for pid in workers):
        time.sleep(0.1)
    assert not any(_alive(pid) for pid in workers)
