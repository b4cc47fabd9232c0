"""Filter benchmark: malinv.filter against stock filterpy, in the same run.

Run ``python benchmarks/bench_filter.py [--no-doc]``. On the bundled logs
(``data/log_hot_motor.csv``, ``data/log_cold_motor.csv``: 0-1.2 s at 1 kHz with
jitter, a gap, a load cell and a tachometer) and a plain 1.2 s track it times:

- ``malinv.filter`` in process, warm, best of repeats (the shared machine's other load
  only ever adds time): everything from the file to the result (the scan for the
  start, both passes, the verdicts);
- the baseline: the same filter with ``implementation="filterpy"``: filterpy's
  ``UnscentedKalmanFilter`` and ``MerweScaledSigmaPoints``, the model called once per
  sigma point through :func:`malinv.dynamics.simulation.advance` (one run); the two must give
  the same estimate (to 1e-9 relative);
- the command line ``malinv filter LOG.csv`` as a subprocess (warm model cache).

Targets: the filter at least 20 times faster than real time (1.2 s of log in at most
60 ms), and the command line at most 2 s. A missed target is reported, not an error.
The table goes into ``docs/benchmarks.md`` (block ``bench_filter``) unless
``--no-doc``.
"""

from __future__ import annotations

import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from docblock import replace_block
from malinv import FilterOptions, read_track, simulate
from malinv import filter as run_filter

ROOT = Path(__file__).parents[1]
DOC = ROOT / "docs" / "benchmarks.md"
REPEATS = 9
CLI_REPEATS = 5
REAL_TIME_TARGET = 20.0
CLI_TARGET_S = 2.0
AGREE = 1e-9


def _cases():
    yield (
        "log_hot_motor.csv (5.3 rev/s, load cell)",
        read_track(ROOT / "data" / "log_hot_motor.csv"),
    )
    yield (
        "log_cold_motor.csv (12 rev/s, load cell)",
        read_track(ROOT / "data" / "log_cold_motor.csv"),
    )
    yield "track, 3 mrad, 30 rev/s", simulate("report-typical", 3e-3, 0.7, 30.0).to_track(0.02, 1)


def _timed(track) -> tuple[float, object]:
    run_filter(track)  # warm
    times = []
    for _ in range(REPEATS):
        started = time.perf_counter()
        result = run_filter(track)
        times.append(time.perf_counter() - started)
    return min(times), result


def _cli(path: Path) -> float:
    times = []
    for _ in range(CLI_REPEATS):
        started = time.perf_counter()
        subprocess.run([sys.executable, "-m", "malinv.cli", "filter", str(path)], check=True,
                       capture_output=True)  # fmt: skip
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    write_doc = "--no-doc" not in (argv if argv is not None else sys.argv[1:])
    import casadi
    import filterpy

    import malinv

    rows = [
        "| case | duration [s] | malinv.filter [ms] | x real time | stock filterpy [s] | "
        "ratio | largest relative difference | >= 20x real time |",
        "|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for label, track in _cases():
        seconds, fast = _timed(track)
        started = time.perf_counter()
        slow = run_filter(track, options=FilterOptions(implementation="filterpy"))
        base = time.perf_counter() - started
        diff = max(
            abs(fast.value(n) - slow.value(n)) / abs(slow.value(n)) for n in ("alpha", "spin")
        )
        diff = max(diff, abs(fast.value("phase") - slow.value("phase")))
        duration = float(np.ptp(track.t))
        speed = duration / seconds
        verdict = "PASS" if speed >= REAL_TIME_TARGET and diff <= AGREE else "FAIL"
        rows.append(
            f"| {label} | {duration:.2f} | {1e3 * seconds:.1f} | {speed:.0f} | {base:.1f} | "
            f"{base / seconds:.0f} | {diff:.1e} | {verdict} |"
        )
    cli = _cli(ROOT / "data" / "log_hot_motor.csv")
    lines = [
        f"malinv {malinv.__version__}, Python {platform.python_version()}, numpy "
        f"{np.__version__}, casadi {casadi.__version__}, filterpy {filterpy.__version__}, "
        f"{os.cpu_count()} CPUs; malinv best of {REPEATS} warm runs, filterpy one run",
        "",
        *rows,
        "",
        f"Command line `malinv filter data/log_hot_motor.csv` (subprocess, warm cache): "
        f"median {cli:.2f} s of {CLI_REPEATS}: {'PASS' if cli <= CLI_TARGET_S else 'FAIL'} "
        f"(<= {CLI_TARGET_S:g} s)",
    ]
    text = "\n".join(lines)
    print(text)
    if write_doc:
        replace_block(DOC, "bench_filter", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
