"""Batch benchmark: malinv.fit_many on 2 local workers against the serial rate.

Run ``python benchmarks/bench_batch.py [--logs N] [--no-doc]``. It writes ``N``
(default 60) seeded test-stand logs of a lot of motors (0-1.2 s at 1 kHz, a load cell
and a tachometer, motors within +-5% of the nominal thrust) to a temporary folder and
times, in one run:

- a plain loop of ``malinv.fit`` over the files (the baseline for the overhead);
- ``fit_many`` serially, with a durable results file (each row written and flushed to
  the disk as it finishes);
- ``fit_many(workers=2)``, a new pool each time (start-up included);
- ``fit_many`` on a pool that is already running (warm);
- a worker's first fit: a new Python process importing malinv and fitting one log
  (the compiled model in the on-disk cache);
- ``fit_many(workers=1)`` (``malinv batch --jobs 1``) per log against one worker of
  ``fit_many(workers=2)`` (twice the wall time per log of the two), both on the machine
  as it is and with a CPU burner process beside it (``busy.py``).

Targets: 2 workers at least 1.8 times the serial rate warm and 1.6 times with the
start-up; the first fit at most 1 s; the serial batch's overhead over the plain loop
under 5%. The rows of every run must be the serial ones. The table goes into
``docs/benchmarks.md`` (block ``bench_batch``) unless ``--no-doc``.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import multiprocessing
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from busy import each_mode
from docblock import replace_block

DOC = Path(__file__).parents[1] / "docs" / "benchmarks.md"
REPEATS = 3
WARM_TARGET, COLD_TARGET = 1.8, 1.6
FIRST_FIT_TARGET_S = 1.0
OVERHEAD_TARGET = 0.05
JOBS_SLACK = 1.1


def make_lot(folder: Path, n: int) -> list[Path]:
    """n seeded logs of a lot of motors."""
    import malinv
    from malinv.io.track import write_log

    rng = np.random.default_rng(2026)
    paths = []
    for i in range(n):
        alpha, phase, spin = rng.normal(2.5e-3, 5e-4), rng.uniform(-3, 3), rng.uniform(4, 7)
        run = malinv.simulate("report-typical", alpha, phase, spin,
                              thrust_scale=rng.uniform(0.95, 1.05))  # fmt: skip
        log = run.to_track(0.02, rng, thrust_noise=0.015, spin_noise=0.05,
                           metadata={"serial": f"LOT7-{i:03d}"})  # fmt: skip
        path = folder / f"motor_{i:03d}.csv"
        write_log(path, log)
        paths.append(path)
    return paths


def _best(fn) -> tuple[float, object]:
    times, value = [], None
    for _ in range(REPEATS):
        started = time.perf_counter()
        value = fn()
        times.append(time.perf_counter() - started)
    return min(times), value


def _stable(rows):
    return [{k: v for k, v in r.items() if k != "seconds"} for r in rows]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", type=int, default=60)
    parser.add_argument("--no-doc", action="store_true")
    args = parser.parse_args(argv)
    import malinv
    from malinv import batch

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        paths = make_lot(folder, args.logs)
        malinv.fit(paths[0])  # warm this process

        plain, _ = _best(lambda: [malinv.fit(p) for p in paths])

        def serial():
            out = folder / "serial.csv"
            out.unlink(missing_ok=True)
            return batch.fit_many(paths, output=out).rows

        t_serial, rows = _best(serial)
        t_cold, cold_rows = _best(lambda: batch.fit_many(paths, workers=2).rows)
        context = multiprocessing.get_context("fork")
        with cf.ProcessPoolExecutor(
            2, mp_context=context, initializer=batch._worker_init, initargs=(os.getpid(),)
        ) as pool:
            list(pool.map(batch.run_one, paths[:2], [batch.Settings()] * 2))  # start both
            t_warm, warm_rows = _best(lambda: batch.fit_many(paths, executor=pool).rows)
        first = []
        code = (
            "import time; t = time.perf_counter(); import malinv; "
            f"malinv.fit({str(paths[1])!r}); print(time.perf_counter() - t)"
        )
        for _ in range(REPEATS):
            out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                 check=True, env=dict(os.environ))  # fmt: skip
            first.append(float(out.stdout.strip()))

        def jobs(mode: str) -> tuple[float, float]:
            one, _ = _best(lambda: batch.fit_many(paths, workers=1).rows)
            two, _ = _best(lambda: batch.fit_many(paths, workers=2).rows)
            return one, two

        by_mode, note = each_mode(jobs)
    same = _stable(cold_rows) == _stable(rows) == _stable(warm_rows)
    warm, cold = t_serial / t_warm, t_serial / t_cold
    overhead = t_serial / plain - 1.0
    first_s = statistics.median(first)

    def verdict(ok: bool) -> str:
        return "PASS" if ok and same else "FAIL"

    n = args.logs
    lines = [
        f"malinv {malinv.__version__}, Python {platform.python_version()}, numpy "
        f"{np.__version__}, {os.cpu_count()} CPUs; {n} logs (0-1.2 s at 1 kHz, load cell, "
        f"tachometer), best of {REPEATS}; rows identical across runs: {same}",
        "",
        "| run | wall [s] | per log [ms] | vs serial | target |",
        "|---|---:|---:|---:|---|",
        f"| plain loop of malinv.fit | {plain:.2f} | {1e3 * plain / n:.1f} | | |",
        f"| fit_many, serial, durable results file | {t_serial:.2f} | {1e3 * t_serial / n:.1f} "
        f"| 1.00 | overhead {100 * overhead:+.1f}% over the loop: "
        f"{verdict(overhead < OVERHEAD_TARGET)} (< 5%) |",
        f"| fit_many, 2 workers, start-up included | {t_cold:.2f} | {1e3 * t_cold / n:.1f} | "
        f"{cold:.2f} | {verdict(cold >= COLD_TARGET)} (>= {COLD_TARGET}) |",
        f"| fit_many, 2 warm workers | {t_warm:.2f} | {1e3 * t_warm / n:.1f} | {warm:.2f} | "
        f"{verdict(warm >= WARM_TARGET)} (>= {WARM_TARGET}) |",
        "",
        f"A worker's first fit (a new process: import malinv, load the cached model, fit one "
        f"log): median {first_s:.2f} s of {REPEATS}: {verdict(first_s <= FIRST_FIT_TARGET_S)} "
        f"(<= {FIRST_FIT_TARGET_S:g} s)",
        "",
        "`--jobs 1` against one worker of `--jobs 2` (start-up included; a worker of two "
        f"takes twice the wall time per log of the pair); {note}:",
        "",
        "| machine | --jobs 1 per log [ms] | one worker of --jobs 2 per log [ms] | ratio | "
        "target <= 1.1 |",
        "|---|---:|---:|---:|---|",
        *(
            f"| {mode} | {1e3 * one / n:.1f} | {2e3 * two / n:.1f} | {one / (2 * two):.2f} | "
            f"{'PASS' if one / (2 * two) <= JOBS_SLACK else 'FAIL'} |"
            for mode, (one, two) in by_mode.items()
        ),
    ]
    text = "\n".join(lines)
    print(text)
    if not args.no_doc:
        replace_block(DOC, "bench_batch", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
