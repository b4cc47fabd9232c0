"""Batch estimation: rows in order, errors as rows, resuming after a kill, processes,
Dask, and what must survive a process boundary."""

from __future__ import annotations

import concurrent.futures as cf
import csv
import io
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import malinv
from malinv import batch
from malinv.cli import main
from malinv.errors import ComputationError, IncompleteTrack, InputError
from malinv.units import UnitError

DATA = Path(__file__).parents[1] / "data"
EXE = [sys.executable, "-m", "malinv.cli"]
VOLATILE = ("seconds",)


def _lot(folder: Path, n: int, bad: tuple[int, ...] = ()) -> list[Path]:
    """n simulated tracks (seeded), some of them malformed."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    rng = np.random.default_rng(5)
    for i in range(n):
        path = folder / f"motor_{i:03d}.csv"
        if i in bad:
            path.write_text("t [s],x [in],y [in]\n0,0,0\n0.001,oops,0\n")
        else:
            alpha, spin = rng.uniform(1e-3, 4e-3), rng.uniform(3.0, 8.0)
            track = malinv.simulate("report-typical", alpha, rng.uniform(-3, 3), spin)
            malinv.write_track(path, *(lambda t: (t.t, t.x, t.y))(track.to_track(0.02, i)))
        paths.append(path)
    return paths


def _stable(rows):
    return [{k: v for k, v in r.items() if k not in VOLATILE} for r in rows]


def _read(path: Path) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(path.read_text())))


@pytest.fixture(scope="module")
def lot(tmp_path_factory):
    folder = tmp_path_factory.mktemp("lot")
    return _lot(folder, 8, bad=(2, 5))


@pytest.fixture(scope="module")
def serial_rows(lot):
    return batch.fit_many(lot).rows


def test_rows_come_in_input_order_and_bad_tracks_are_rows(lot, serial_rows):
    assert [r["track"] for r in serial_rows] == [str(p) for p in lot]
    status = [r["status"] for r in serial_rows]
    assert status == ["ok", "ok", "error", "ok", "ok", "error", "ok", "ok"]
    bad = serial_rows[2]
    assert bad["error"] == f"{lot[2]}: line 3, column x: x = 'oops' is not a number"
    assert bad["alpha"] == "" and bad["key"]


def test_rows_equal_a_plain_loop_over_fit(lot, serial_rows):
    for path, row in zip(lot, serial_rows, strict=True):
        if row["status"] != "ok":
            continue
        plain = batch.row_of(str(path), malinv.fit(path), row["key"])
        assert _stable([plain]) == _stable([row])
        assert float(row["alpha"]) == malinv.fit(path).value("alpha")  # bit for bit


def test_two_local_workers_give_the_serial_rows(lot, serial_rows):
    rows = batch.fit_many(lot, workers=2).rows
    assert _stable(rows) == _stable(serial_rows)


def test_tracks_and_paths_mix_and_the_filter_runs_too(lot):
    track = malinv.read_track(lot[0])
    rows = batch.fit_many([track, lot[1]], estimator="filter").rows
    assert [r["status"] for r in rows] == ["ok", "ok"]
    assert rows[0]["track"] == str(lot[0])  # a Track's source
    f = malinv.filter(lot[1])
    assert float(rows[1]["alpha"]) == f.value("alpha")


def test_the_batch_result_converts(lot, serial_rows):
    result = batch.BatchResult(serial_rows)
    assert len(result.ok) == 6 and len(result.failed) == 2
    records = result.to_records()
    assert isinstance(records[0]["alpha"], float) and records[0]["converged"] is True
    assert records[2]["alpha"] is None and records[2]["status"] == "error"
    frame = result.to_pandas()
    assert list(frame.columns) == list(batch.COLUMNS) and len(frame) == 8
    assert _read_text(result.to_csv()) == serial_rows


def _read_text(text: str) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(text)))


def test_bad_options_fail_once_before_the_batch(lot):
    with pytest.raises(InputError, match="free"):
        batch.fit_many(lot, free=["bogus"])
    with pytest.raises(InputError, match="estimator"):
        batch.fit_many(lot, estimator="guess")


def test_the_command_line_writes_one_row_per_track_and_exits_1(lot, serial_rows, tmp_path,
                                                               capsys):  # fmt: skip
    out = tmp_path / "results.csv"
    assert main(["batch", str(lot[0].parent), "-o", str(out)]) == 1
    rows = _read(out)
    assert [r["track"] for r in rows] == [str(p) for p in lot]
    captured = capsys.readouterr()
    assert "8 tracks: 6 ok, 2 failed" in captured.out
    assert captured.err.count("malinv: failed:") == 2
    good = tmp_path / "good.csv"
    assert main(["batch", str(lot[0]), str(lot[1]), "-o", str(good)]) == 0
    assert _stable(_read(good)) == _stable(serial_rows[:2])


def test_the_batch_report_counts_the_rows_and_names_each_failed_track_once():
    from malinv.presentation.reports import batch_failures

    ok = dict(batch.error_row("a.csv", ""), status="ok")
    rows = [ok, batch.error_row("b.csv", "b.csv: line 3: 'oops' is not a number"),
            batch.error_row("c.csv", "the filter failed at t = 0.1 s")]  # fmt: skip
    result = batch.BatchResult(rows)
    assert result.report() == "3 tracks: 1 ok, 2 failed"
    assert result.report(Path("out.csv")) == "3 tracks: 1 ok, 2 failed; rows in out.csv"
    assert batch_failures(result) == [
        "b.csv: line 3: 'oops' is not a number",
        "c.csv: the filter failed at t = 0.1 s",
    ]


def test_an_existing_output_needs_resume(lot, tmp_path, capsys):
    out = tmp_path / "results.csv"
    out.write_text("keep me\n")
    assert main(["batch", str(lot[0]), "-o", str(out)]) == 2
    assert "exists: --resume continues it" in capsys.readouterr().err
    assert out.read_text() == "keep me\n"
    assert main(["batch", str(lot[0]), "-o", str(out), "--resume"]) == 2  # not a results file
    assert out.read_text() == "keep me\n"
    capsys.readouterr()
    older = ",".join(batch.COLUMNS[: -len(batch.HAC)]) + "\n"  # before the Newey-West columns
    out.write_text(older)
    assert main(["batch", str(lot[0]), "-o", str(out), "--resume"]) == 2
    err = capsys.readouterr().err
    assert "line 1: has the columns of another malinv version" in err and err.count("\n") == 1
    assert out.read_text() == older


def test_the_output_is_never_an_input(lot, tmp_path, capsys):
    folder = lot[0].parent
    out = folder / "results.csv"  # inside the input folder: left out of the inputs
    try:
        assert main(["batch", str(folder), "-o", str(out)]) == 1
        assert len(_read(out)) == 8
    finally:
        out.unlink()
    assert main(["batch", str(lot[0]), "-o", str(lot[0])]) == 2
    assert "is an input of this command" in capsys.readouterr().err


def test_resume_skips_done_tracks_and_redoes_a_changed_one(lot, tmp_path):
    out = tmp_path / "results.csv"
    first = batch.fit_many(lot[:4], output=out).rows
    calls = []
    result = batch.fit_many(lot, output=out, resume=True, progress=lambda r, d, t: calls.append(t))
    assert len(calls) == 4 and calls[0] == 4  # only the four new tracks ran
    assert _stable(result.rows[:4]) == _stable(first)
    assert [r["track"] for r in _read(out)] == [str(p) for p in lot]
    # A changed file is a different track: redone.
    copy = tmp_path / "changed.csv"
    copy.write_bytes(lot[0].read_bytes())
    batch.fit_many([copy], output=tmp_path / "c.csv")
    copy.write_bytes(lot[1].read_bytes())
    seen = []
    batch.fit_many([copy], output=tmp_path / "c.csv", resume=True,
                   progress=lambda r, d, t: seen.append(r))  # fmt: skip
    assert len(seen) == 1


def test_a_half_written_last_row_is_dropped_and_redone(lot, tmp_path):
    out = tmp_path / "results.csv"
    batch.fit_many(lot[:3], output=out)
    whole = out.read_text()
    out.write_text(whole[: whole.rfind(",")])  # killed in the middle of the last row
    result = batch.fit_many(lot[:3], output=out, resume=True)
    assert _stable(_read(out)) == _stable(_read_text(whole))
    assert len(result.rows) == 3


def test_ctrl_c_keeps_the_finished_rows(lot, tmp_path):
    out = tmp_path / "results.csv"

    def stop(row, done, total):
        if done == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        batch.fit_many(lot, output=out, progress=stop)
    assert [r["track"] for r in _read(out)] == [str(p) for p in lot[:3]]
    batch.fit_many(lot, output=out, resume=True)
    assert [r["track"] for r in _read(out)] == [str(p) for p in lot]


def test_a_batch_killed_with_sigkill_and_resumed_is_an_uninterrupted_run(tmp_path, capsys):
    """Killed after five rows of twelve (a fit takes 0.1-0.3 s: the kill lands mid-run;
    the uninterrupted run is the same command in this process)."""
    lot = _lot(tmp_path / "lot", 12, bad=(6,))
    whole, out = tmp_path / "whole.csv", tmp_path / "killed.csv"
    assert main(["batch", str(tmp_path / "lot"), "-o", str(whole)]) == 1
    capsys.readouterr()
    proc = subprocess.Popen([*EXE, "batch", str(tmp_path / "lot"), "-o", str(out)])
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if out.exists() and out.read_text().count("\n") >= 6:  # the header and 5 rows
            break
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done = _read(out)
    assert 5 <= len(done) < 12, len(done)
    code = subprocess.run([*EXE, "batch", str(tmp_path / "lot"), "-o", str(out), "--resume"],
                          capture_output=True, text=True).returncode  # fmt: skip
    assert code == 1  # one malformed track
    rows = _read(out)
    assert [r["track"] for r in rows] == [str(p) for p in lot]  # each exactly once, in order
    assert _stable(rows) == _stable(_read(whole))


@pytest.mark.parametrize(
    "error",
    [
        InputError("a.csv", "line 3", "bad"),
        IncompleteTrack("a.csv", None, "no header"),
        ComputationError("no answer"),
        UnitError("unknown unit"),
    ],
)
def test_every_malinv_exception_pickles(error):
    back = pickle.loads(pickle.dumps(error))
    assert type(back) is type(error) and str(back) == str(error)


def test_a_process_pool_survives_a_bad_track(lot):
    with cf.ProcessPoolExecutor(2) as pool:
        futures = [pool.submit(malinv.fit, str(p)) for p in lot[:4]]
        outcomes = [f.exception() for f in futures]
    assert isinstance(outcomes[2], InputError) and "line 3" in str(outcomes[2])
    assert all(o is None for i, o in enumerate(outcomes) if i != 2)


def test_a_worker_runs_one_blas_thread():
    from threadpoolctl import threadpool_info

    with cf.ProcessPoolExecutor(1, initializer=batch._worker_init, initargs=(os.getpid(),)) as pool:
        info = pool.submit(threadpool_info).result()
    assert info and all(lib["num_threads"] == 1 for lib in info)


def test_a_missile_is_an_immutable_value():
    a = malinv.load_missile("report-typical")
    b = malinv.load_missile("report-typical")
    assert a == b and hash(a) == hash(b) and len({a, b}) == 1
    with pytest.raises(ValueError, match="read-only"):
        a.thrust_n.value[0] = 1.0
    c = a.with_options(roll_damping_n_m_s=1.0)
    assert c != a and batch.missile_digest(c) != batch.missile_digest(a)
    assert pickle.loads(pickle.dumps(a)) == a
    assert batch.missile_digest(a) == batch.missile_digest(pickle.loads(pickle.dumps(a)))


@pytest.mark.slow
def test_a_dask_local_cluster_gives_the_serial_rows(lot, serial_rows):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:  # fmt: skip
        with distributed.Client(cluster) as client:
            rows = batch.fit_many(lot, executor=client.get_executor()).rows
    assert _stable(rows) == _stable(serial_rows)


def test_an_outside_executor_gets_the_tracks_read_here(lot, serial_rows, tmp_path):
    """An executor that is not malinv's own pool may run where the files are not: the
    tracks are read here and sent; the rows are the serial ones."""
    log_dir = tmp_path / "logs"
    log_dir.mkdir()
    text = (Path(__file__).parents[1] / "src/malinv/missiles/report-typical.toml").read_text()
    (log_dir / "mine.toml").write_text(text.replace('name = "report-typical"', 'name = "mine"'))
    log = malinv.simulate("report-typical", 2e-3, 0.3, 6.0).to_track(
        0.02, 3, metadata={"missile": "mine.toml"}
    )
    malinv.io.track.write_log(log_dir / "log.csv", log)
    with cf.ThreadPoolExecutor(2) as pool:
        rows = batch.fit_many([*lot, log_dir / "log.csv"], executor=pool).rows
    assert _stable(rows[:-1]) == _stable(serial_rows)
    assert rows[-1]["status"] == "ok"
    assert float(rows[-1]["alpha"]) == malinv.fit(log_dir / "log.csv").value("alpha")
