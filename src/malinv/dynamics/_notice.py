"""What a first run says while the compiled model is built.

Building the model (generating its C code, then compiling it) takes from about 15 s on
a quiet 2-core machine to a minute or more on a busy one, once per malinv version. So
that nobody waits in silence, :class:`Build` writes one line to stderr before the build
starts, with an estimate of how long it takes; on a terminal it also counts the
elapsed seconds and says when it is done. The estimate comes from the CPU time the
last build took on this machine (recorded in the cache directory), or from the
figures measured for the benchmarks when there is none, spread over the cores the
compilers can get at the current load average.

This module is not part of the compiled library's hash: changing what it says does
not force a rebuild.
"""

from __future__ import annotations

import json
import os
import resource
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from ..limits import about, share

RECORD = "build-time.json"
# A build's CPU seconds on a 2-core x86_64 machine (benchmarks/bench_unbalance.py):
# generating the C code (one thread), then compiling it (split over the units).
CODEGEN_CPU_S = 3.0
COMPILE_CPU_S = 30.0
TICK_S = 1.0


@dataclass(frozen=True)
class Estimate:
    """How long a build should take here and now.

    Attributes
    ----------
    seconds : float
        Expected wall time of the whole build [s].
    cores : int
        CPUs of the machine.
    load : float
        One-minute load average when estimated (runnable processes).
    measured : bool
        True when the CPU times come from an earlier build on this machine, False when
        they are the benchmarks' figures.
    """

    seconds: float
    cores: int
    load: float
    measured: bool


def estimate(
    cache: Path, units: int, cores: int | None = None, load: float | None = None
) -> Estimate:
    """The expected wall time of a build compiled in ``units`` parallel units.

    Parameters
    ----------
    cache : Path
        The cache directory (where the last build's times are recorded).
    units : int
        Translation units compiled at once.
    cores : int, optional
        CPUs (default: ``os.cpu_count()``).
    load : float, optional
        Other runnable processes (default: the one-minute load average).
    """
    cores = cores or os.cpu_count() or 1
    if load is None:
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else 0.0
    codegen, compile_, measured = CODEGEN_CPU_S, COMPILE_CPU_S, False
    try:
        record = json.loads((cache / RECORD).read_text(encoding="utf-8"))
        codegen, compile_ = float(record["codegen_cpu_s"]), float(record["compile_cpu_s"])
        measured = True
    except (OSError, ValueError, KeyError, TypeError):
        pass
    seconds = codegen / share(1, cores, load) + compile_ / share(units, cores, load)
    return Estimate(seconds, cores, load, measured)


def message(est: Estimate, cache: Path, waiting: bool = False) -> str:
    """The line said before a build (or while waiting for another process's)."""
    basis = "as the last build here took" if est.measured else "as measured for the benchmarks"
    head = (
        "malinv: another process is building the compiled model; waiting for it"
        if waiting
        else f"malinv: building the compiled model once for this version (cached in {cache})"
    )
    return f"{head}: {about(est.seconds)} on {est.cores} cores at load {est.load:.1f}, {basis}"


class Build:
    """Announce a build on ``stream``, time it, and record its CPU times in ``cache``.

    Use as a context manager around the build. Before it: the line of
    :func:`message`. During it, on a terminal only: the elapsed seconds, rewritten
    each second. After it, on a terminal: how long it took. The record is written only
    when the build succeeds.
    """

    def __init__(
        self, cache: Path, units: int, stream: TextIO | None = None, waiting: bool = False
    ):
        self.cache = cache
        self.stream = stream if stream is not None else sys.stderr
        self.estimate = estimate(cache, units)
        self.waiting = waiting
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._stop = threading.Event()
        self._ticker: threading.Thread | None = None

    def _say(self, text: str) -> None:
        try:
            self.stream.write(text)
            self.stream.flush()
        except (OSError, ValueError):  # a closed or broken stderr must not stop a build
            pass

    def _tick(self) -> None:
        while not self._stop.wait(TICK_S):
            self._say(f"\r  {time.perf_counter() - self._started:.0f} s")

    def __enter__(self) -> Build:
        self._say(message(self.estimate, self.cache, self.waiting) + "\n")
        self._started = time.perf_counter()
        self._cpu = time.process_time()
        self._children = _children_cpu()
        if self._tty:
            self._ticker = threading.Thread(target=self._tick, daemon=True)
            self._ticker.start()
        return self

    def __exit__(self, kind, value, traceback) -> None:
        wall = time.perf_counter() - self._started
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join()
            verb = "failed after" if kind else "done in"
            self._say(f"\r  {verb} {wall:.0f} s\n")
        if kind is None and not self.waiting:
            self._record(wall)

    def _record(self, wall: float) -> None:
        record = {
            "codegen_cpu_s": round(time.process_time() - self._cpu, 2),
            "compile_cpu_s": round(_children_cpu() - self._children, 2),
            "wall_s": round(wall, 2),
            "load": round(self.estimate.load, 2),
            "cores": self.estimate.cores,
        }
        path = self.cache / RECORD
        partial = path.with_name(f".{RECORD}.{os.getpid()}")
        try:
            partial.write_text(json.dumps(record) + "\n", encoding="utf-8")
            os.replace(partial, path)
        except OSError:  # a read-only cache keeps the benchmarks' figures
            partial.unlink(missing_ok=True)


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime
