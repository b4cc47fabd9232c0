"""Filter benchmark: malinv.filter against real time and against stock filterpy.

Run ``python benchmarks/bench_filter.py [--no-doc]``. On tracks of the report's
typical missile at 0, 2, 5, 10 and 15 rev/s (0-1.2 s at 1 kHz, noise 0.02 in; and a
0.9 s one at 0 rev/s), and on the bundled logs (``data/log_hot_motor.csv``,
``data/log_cold_motor.csv``: 0-1.2 s at 1 kHz with jitter, a gap, a load cell and a
tachometer) it times:

- ``malinv.filter`` in process, warm, best of repeats (the shared machine's other load
  only ever adds time): everything from the file to the result (the scan for the
  start, every pass, the verdicts), against the log's duration (real time);
- the baseline on the hot-motor log: the same filter with
  ``implementation="filterpy"``: filterpy's ``UnscentedKalmanFilter`` and
  ``MerweScaledSigmaPoints``, the model called once per sigma point through
  :func:`malinv.dynamics.simulation.advance` (one run); the two must give the same
  estimate (to 1e-9 relative);
- the command line ``malinv filter LOG.csv`` as a subprocess (warm model cache).

Each in-process figure is measured twice (``busy.py``): on the machine as it is, and
with a CPU burner process beside it.

Targets: the filter at least 30 times faster than real time on every log, at 0 rev/s
too, with a busy core (aim 50); the command line at most 2 s. A missed target is
reported, not an error. The table goes into ``docs/benchmarks.md`` (block
``bench_filter``) unless ``--no-doc``.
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

from busy import MODES, each_mode
from docblock import replace_block
from malinv import FilterOptions, read_track, simulate
from malinv import filter as run_filter
from malinv.dynamics.simulation import default_times

ROOT = Path(__file__).parents[1]
DOC = ROOT / "docs" / "benchmarks.md"
REPEATS = 7
CLI_REPEATS = 3
REAL_TIME_TARGET, REAL_TIME_AIM = 30.0, 50.0
SPINS = (0.0, 2.0, 5.0, 10.0, 15.0)
CLI_TARGET_S = 2.0
AGREE = 1e-9


def _cases():
    for k, spin in enumerate(SPINS):
        track = simulate("report-typical", 3e-3, 0.7, spin).to_track(0.02, 1 + k)
        yield f"track, 3 mrad, {spin:g} rev/s", track
    run = simulate("report-typical", 2e-3, 2.7, 0.0, t=default_times(0.9, 1000.0))
    yield "track, 2 mrad, 0 rev/s, 0.9 s", run.to_track(0.02, 2)
    yield (
        "log_hot_motor.csv (5.3 rev/s, load cell)",
        read_track(ROOT / "data" / "log_hot_motor.csv"),
    )
    yield (
        "log_cold_motor.csv (12 rev/s, load cell)",
        read_track(ROOT / "data" / "log_cold_motor.csv"),
    )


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


def measure(mode: str) -> dict:
    """The filter's times on every case, and the filterpy baseline on the hot log."""
    out = {"cases": []}
    for label, track in _cases():
        seconds, fast = _timed(track)
        out["cases"].append((label, float(np.ptp(track.t)), seconds, fast.n_starts))
        print(f"{mode}: {label}: {1e3 * seconds:.1f} ms", file=sys.stderr)
        if label.startswith("log_hot_motor"):
            started = time.perf_counter()
            slow = run_filter(track, options=FilterOptions(implementation="filterpy"))
            base = time.perf_counter() - started
            diff = max(
                abs(fast.value(n) - slow.value(n)) / abs(slow.value(n)) for n in ("alpha", "spin")
            )
            diff = max(diff, abs(fast.value("phase") - slow.value("phase")))
            out["filterpy"] = (label, seconds, base, diff)
    return out


def main(argv: list[str] | None = None) -> int:
    write_doc = "--no-doc" not in (argv if argv is not None else sys.argv[1:])
    import casadi
    import filterpy

    import malinv

    found, note = each_mode(measure)
    rows = [
        "| case | duration [s] | machine | malinv.filter [ms] | passes | x real time | "
        ">= 30x busy (aim 50x) |",
        "|---|---:|---|---:|---:|---:|---|",
    ]
    for k in range(len(found["quiet"]["cases"])):
        for mode in MODES:
            label, duration, seconds, passes = found[mode]["cases"][k]
            speed = duration / seconds
            verdict = "- (the target is the busy run's)"
            if mode == "busy":
                verdict = "PASS" if speed >= REAL_TIME_TARGET else "FAIL"
                verdict += " (aim met)" if speed >= REAL_TIME_AIM else ""
            rows.append(
                f"| {label} | {duration:.2f} | {mode} | {1e3 * seconds:.1f} | {passes} | "
                f"{speed:.0f} | {verdict} |"
            )
    base_rows = [
        "| case | machine | malinv.filter [ms] | stock filterpy [s] | ratio | "
        "largest relative difference |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for mode in MODES:
        label, seconds, base, diff = found[mode]["filterpy"]
        base_rows.append(
            f"| {label} | {mode} | {1e3 * seconds:.1f} | {base:.1f} | {base / seconds:.0f} | "
            f"{diff:.1e} {'PASS' if diff <= AGREE else 'FAIL'} |"
        )
    cli = _cli(ROOT / "data" / "log_hot_motor.csv")
    lines = [
        f"malinv {malinv.__version__}, Python {platform.python_version()}, numpy "
        f"{np.__version__}, casadi {casadi.__version__}, filterpy {filterpy.__version__}, "
        f"{os.cpu_count()} CPUs; malinv best of {REPEATS} warm runs, filterpy one run; {note}",
        "",
        *rows,
        "",
        "Against stock filterpy (the same filter, one model call per sigma point):",
        "",
        *base_rows,
        "",
        f"Command line `malinv filter data/log_hot_motor.csv` (subprocess, warm cache, quiet): "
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
