"""A busy core beside the timed code: the benchmarks time each figure twice, once as
the machine is and once with a CPU burner process spinning beside it (as a user's
machine runs another job), and report both.

``with machine("busy"):`` starts the burner (a Python process in an endless loop) and
stops it after the block; ``machine("quiet")`` adds nothing. :func:`load_note` says
what else ran: the one-minute load average before and after, which on a shared
machine is not zero even in the quiet case.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from collections.abc import Iterator

MODES = ("quiet", "busy")
SPIN_UP_S = 0.3  # the burner is running at full speed before the timing starts


@contextlib.contextmanager
def machine(mode: str) -> Iterator[None]:
    """Run the block on the machine as it is (``"quiet"``) or beside one CPU burner
    (``"busy"``)."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if mode == "quiet":
        yield
        return
    # It spins until its parent goes, so a benchmark killed mid-run leaves none behind.
    burner = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import os, sys\nwhile os.getppid() == int(sys.argv[1]):\n    pass",
            str(os.getpid()),
        ],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        time.sleep(SPIN_UP_S)
        yield
    finally:
        burner.kill()
        burner.wait()


def load_average() -> float:
    """The one-minute load average (runnable processes)."""
    return os.getloadavg()[0]


def load_note(before: dict[str, float], after: dict[str, float]) -> str:
    """One line: the load average at the start and end of each mode's timings."""
    parts = [f"{m} {before[m]:.1f}-{after[m]:.1f}" for m in MODES if m in before]
    return (
        f"load average (runnable processes, {os.cpu_count()} CPUs) at the start and end of "
        f"each mode's timings: {', '.join(parts)}; busy adds one CPU burner process"
    )


def each_mode(run):
    """``{mode: run(mode)}`` for both modes, each inside :func:`machine`, with the load
    averages; returns ``(results, note)``."""
    results, before, after = {}, {}, {}
    for mode in MODES:
        with machine(mode):
            before[mode] = load_average()
            results[mode] = run(mode)
            after[mode] = load_average()
    return results, load_note(before, after)
