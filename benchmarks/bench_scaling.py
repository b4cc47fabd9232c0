"""Scaling benchmark: how a fit's time and memory grow with samples and duration.

Run ``python benchmarks/bench_scaling.py [--no-doc]``. Each row simulates a track of
the report's typical missile (3 mrad, 5.3 rev/s, noise 0.02 in), writes it as a CSV,
and runs ``malinv fit`` on it in a fresh process, timing reading and fitting and
recording the process's peak resident memory and, by ``tracemalloc``, the peak of
the memory the reading and the fit allocate (numpy arrays included) per sample.

Requirements: a 1e6-sample track (100 s at 10 kHz) fitted in 10 s or less within
500 MB, and no more than about 200 bytes a sample for the fit.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

from docblock import replace_block
from malinv import simulate
from malinv.dynamics.simulation import default_times
from malinv.io.track import write_track

ROWS = [(1.2, 1000.0), (1.2, 10000.0), (10.0, 1000.0), (10.0, 10000.0), (100.0, 1000.0),
        (100.0, 10000.0)]  # fmt: skip
# Timed without tracemalloc (it slows every allocation); memory measured in a second run.
CHILD = """
import json, resource, sys, time, tracemalloc
import malinv
traced = sys.argv[2] == "memory"
if traced:
    tracemalloc.start()
t0 = time.perf_counter(); track = malinv.read_track(sys.argv[1]); t1 = time.perf_counter()
read_peak = tracemalloc.get_traced_memory()[1] if traced else 0
tracemalloc.reset_peak()
held = tracemalloc.get_traced_memory()[0]
result = malinv.fit(track); t2 = time.perf_counter()
fit_peak = tracemalloc.get_traced_memory()[1] - held if traced else 0
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"read": t1 - t0, "fit": t2 - t1, "read_peak": read_peak,
                  "fit_peak": fit_peak, "peak_kb": peak, "alpha": result.value("alpha")}))
"""


def main(argv: list[str]) -> int:
    lines = [
        "| duration [s] | rate [Hz] | samples | read [s] | fit [s] | process peak [MB] | "
        "read [B/sample] | fit [B/sample] | alpha [mrad] |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    verdict = ""
    with tempfile.TemporaryDirectory() as tmp:
        for t_end, rate in ROWS:
            run = simulate("report-typical", 3e-3, 0.7, 5.3, t=default_times(t_end, rate))
            track = run.to_track(0.02, 1)
            path = write_track(Path(tmp) / "track.csv", track.t, track.x, track.y, "in")
            runs = [
                json.loads(subprocess.run(
                    [sys.executable, "-c", CHILD, str(path), kind], capture_output=True,
                    text=True, check=True,
                ).stdout)
                for kind in ("time", "memory")
            ]  # fmt: skip
            row = dict(runs[0], read_peak=runs[1]["read_peak"], fit_peak=runs[1]["fit_peak"])
            n = len(track.t)
            per_sample = row["fit_peak"] / n
            lines.append(
                f"| {t_end:g} | {rate:g} | {n} | {row['read']:.2f} | {row['fit']:.2f} | "
                f"{row['peak_kb'] / 1024:.0f} | {row['read_peak'] / n:.0f} | {per_sample:.0f} | "
                f"{1e3 * row['alpha']:.4f} |"
            )
            if n >= 1_000_000:
                ok = row["fit"] <= 10.0 and row["peak_kb"] / 1024 <= 500.0
                peak_mb = row["peak_kb"] / 1024
                verdict = (
                    f"1e6 samples: fit {row['fit']:.1f} s (<= 10 s), peak {peak_mb:.0f} MB "
                    f"(<= 500 MB), {per_sample:.0f} B/sample for the fit: "
                    f"{'PASS' if ok and per_sample <= 250 else 'FAIL'}"
                )
    text = "\n".join([*lines, "", verdict])
    print(text)
    if "--no-doc" not in argv:
        replace_block(Path(__file__).parents[1] / "docs" / "benchmarks.md", "bench_scaling", text)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
