"""A first run says on stderr that the model is being built once, and about how long it
takes, before it starts; a terminal also sees the elapsed seconds. Tested without a real
compile: the code generation is replaced by a stand-in that fails or returns nothing."""

from __future__ import annotations

import fcntl
import io
import json
import re
import threading
import time

import pytest

from malinv.dynamics import _compiled, _notice


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.fixture
def cold_cache(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv("MALINV_CACHE_DIR", str(cache))
    return cache


def test_a_cold_cache_says_what_it_builds_before_generating_any_code(cold_cache, monkeypatch):
    target = _compiled.library_path()
    assert target.parent == cold_cache and not target.exists()
    stderr = io.StringIO()
    monkeypatch.setattr("sys.stderr", stderr)
    seen = []

    def sources():
        seen.append(stderr.getvalue())
        raise OSError("stand-in for the code generation")

    monkeypatch.setattr(_compiled, "sources", sources)
    with pytest.raises(OSError, match="stand-in"):
        _compiled._compile(target, "cc")
    assert len(seen) == 1
    line = seen[0]
    assert line.count("\n") == 1 and line.endswith("\n")  # one line, not a terminal
    assert line.startswith("malinv: building the compiled model once for this version")
    assert str(cold_cache) in line
    assert re.search(r": about \d+ (s|min) on \d+ cores at load \d+\.\d, as ", line)
    assert stderr.getvalue() == line  # no elapsed count or summary off a terminal
    assert not (cold_cache / _notice.RECORD).exists()  # a failed build records nothing


def test_a_warm_cache_says_nothing(cold_cache, monkeypatch):
    target = _compiled.library_path()
    target.parent.mkdir(parents=True)
    target.write_bytes(b"")
    stderr = io.StringIO()
    monkeypatch.setattr("sys.stderr", stderr)
    assert _compiled._compile(target, "cc") is False
    assert stderr.getvalue() == ""


def test_a_process_waiting_for_anothers_build_says_so(cold_cache, monkeypatch):
    target = _compiled.library_path()
    target.parent.mkdir(parents=True)
    stderr = io.StringIO()
    monkeypatch.setattr("sys.stderr", stderr)
    outcome = []
    with open(target.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # the other builder
        waiter = threading.Thread(target=lambda: outcome.append(_compiled._compile(target, "cc")))
        waiter.start()
        deadline = time.monotonic() + 10
        while "waiting" not in stderr.getvalue() and time.monotonic() < deadline:
            time.sleep(0.01)
        target.write_bytes(b"")  # the other builder finishes
    waiter.join(10)
    assert outcome == [False]
    assert stderr.getvalue().startswith(
        "malinv: another process is building the compiled model; waiting for it: about "
    )


def test_a_terminal_sees_the_elapsed_seconds_and_the_end(tmp_path, monkeypatch):
    monkeypatch.setattr(_notice, "TICK_S", 0.01)
    stream = _Terminal()
    with _notice.Build(tmp_path, 2, stream):
        deadline = time.monotonic() + 10
        while "\r  0 s" not in stream.getvalue() and time.monotonic() < deadline:
            time.sleep(0.01)
    head, *rest = stream.getvalue().split("\n")
    assert head.startswith("malinv: building the compiled model once")
    assert rest[0].startswith("\r  0 s") and rest[0].endswith("\r  done in 0 s")
    assert rest[1:] == [""]
    stream = _Terminal()
    with pytest.raises(RuntimeError), _notice.Build(tmp_path / "failed", 2, stream):
        raise RuntimeError
    assert stream.getvalue().endswith("\r  failed after 0 s\n")


def test_the_estimate_spreads_the_build_over_the_cores_the_load_leaves(tmp_path):
    cpu = _notice.CODEGEN_CPU_S + _notice.COMPILE_CPU_S
    quiet = _notice.estimate(tmp_path, 2, cores=2, load=0.0)
    assert quiet.seconds == pytest.approx(_notice.CODEGEN_CPU_S + _notice.COMPILE_CPU_S / 2)
    assert not quiet.measured
    one_core = _notice.estimate(tmp_path, 1, cores=1, load=0.0)
    assert one_core.seconds == pytest.approx(cpu)
    # Beside 6 busy processes, 1 job gets 2/7 of the 2 cores and 2 jobs get 4/8.
    busy = _notice.estimate(tmp_path, 2, cores=2, load=6.0)
    expected = _notice.CODEGEN_CPU_S * 7 / 2 + _notice.COMPILE_CPU_S / 0.5
    assert busy.seconds == pytest.approx(expected)
    loads = [0.0, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0]
    times = [_notice.estimate(tmp_path, 2, cores=2, load=x).seconds for x in loads]
    assert times == sorted(times) and times[0] < times[-1]


def test_a_finished_build_records_its_cpu_time_for_the_next_estimate(tmp_path):
    with _notice.Build(tmp_path, 2, io.StringIO()):
        time.process_time()
    record = json.loads((tmp_path / _notice.RECORD).read_text())
    assert set(record) == {"codegen_cpu_s", "compile_cpu_s", "wall_s", "load", "cores"}
    record.update(codegen_cpu_s=4.0, compile_cpu_s=50.0)
    (tmp_path / _notice.RECORD).write_text(json.dumps(record))
    est = _notice.estimate(tmp_path, 2, cores=2, load=0.0)
    assert est.measured and est.seconds == pytest.approx(4.0 + 25.0)
    assert "as the last build here took" in _notice.message(est, tmp_path)
    (tmp_path / _notice.RECORD).write_text("not json")
    assert not _notice.estimate(tmp_path, 2, cores=2, load=0.0).measured


@pytest.mark.parametrize(
    ("seconds", "said"), [(1.0, "about 5 s"), (17.0, "about 15 s"), (62.0, "about 60 s"),
                          (200.0, "about 3 min")],
)  # fmt: skip
def test_the_estimate_is_said_in_round_figures(tmp_path, seconds, said):
    est = _notice.Estimate(seconds, 2, 0.3, False)
    assert f": {said} on 2 cores at load 0.3, as measured" in _notice.message(est, tmp_path)
