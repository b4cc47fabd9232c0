"""Ctrl-C at any moment of a command's start is one line, never a traceback.

CPython's own start (before the first line of the ``malinv`` script runs, mostly its
``site`` import) is the interpreter's, not malinv's: the test interrupts only after it,
through the whole window in which malinv imports its command line."""

from __future__ import annotations

import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest

DATA = Path(__file__).parents[1] / "data"
SCRIPT = Path(sys.executable).with_name("malinv")


def _interpreter_start_s() -> float:
    """How long this Python takes to start and stop (its site import included)."""
    times = []
    for _ in range(5):
        begin = time.perf_counter()
        subprocess.run([sys.executable, "-c", "pass"], check=True)
        times.append(time.perf_counter() - begin)
    return statistics.median(times)


@pytest.mark.slow
@pytest.mark.skipif(not SCRIPT.exists(), reason="the malinv script is not installed beside python")
def test_an_interrupt_while_malinv_starts_is_one_line():
    start = _interpreter_start_s()
    for step in range(10):
        proc = subprocess.Popen(
            [str(SCRIPT), "fit", str(DATA / "track_5rps.csv")],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        time.sleep(1.5 * start + 0.02 * step)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
        assert "Traceback" not in err, (step, err)
        assert proc.returncode == 130, (step, err)
        assert err.strip().splitlines() == ["malinv: interrupted"]
