"""Scaling benchmark: how a fit's time and memory grow with samples and duration.

Run ``python benchmarks/bench_scaling.py [--no-doc]``. Each row simulates a track of
the report's typical missile (3 mrad, 5.3 rev/s, noise 0.02 in) of 1e4, 1e5 and 1e6
samples, writes it as a CSV, and runs ``malinv fit`` on it in a fresh process, timing
reading and fitting and recording the process's peak resident memory and, by
``tracemalloc`` (in a second run), the peak of the memory the reading and the fit
allocate (numpy arrays included) per sample. The timed run is made twice
(``busy.py``): on the machine as it is, and with a CPU burner process beside it.

Targets: a 1e6-sample track (100 s at 10 kHz) fitted in 3 s or less with a busy core,
within 300 MB peak; the cost linear in the samples (the fit's time per sample at 1e6
at most 1.5 times the one at 1e5).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

from busy import MODES, machine
from docblock import replace_block
from malinv import simulate
from malinv.dynamics.simulation import default_times
from malinv.io.track import write_track

ROWS = [(10.0, 1000.0), (10.0, 10000.0), (100.0, 10000.0)]
TIME_TARGET_S, PEAK_TARGET_MB, LINEAR_TARGET = 3.0, 300.0, 1.5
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


def _child(path: Path, kind: str) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, str(path), kind], capture_output=True,
                         text=True, check=True)  # fmt: skip
    return json.loads(out.stdout)


def main(argv: list[str]) -> int:
    lines = [
        "| duration [s] | rate [Hz] | samples | machine | read [s] | fit [s] | fit [us/sample] "
        "| process peak [MB] | read [B/sample] | fit [B/sample] | alpha [mrad] |",
        "|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    per_sample: dict[tuple[str, int], float] = {}
    last: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for t_end, rate in ROWS:
            run = simulate("report-typical", 3e-3, 0.7, 5.3, t=default_times(t_end, rate))
            track = run.to_track(0.02, 1)
            path = write_track(Path(tmp) / "track.csv", track.t, track.x, track.y, "in")
            del run, track
            memory = _child(path, "memory")
            for mode in MODES:
                with machine(mode):
                    row = dict(_child(path, "time"), read_peak=memory["read_peak"],
                               fit_peak=memory["fit_peak"])  # fmt: skip
                n = round(t_end * rate) + 1
                per_sample[mode, n] = row["fit"] / n
                last[mode] = dict(row, n=n)
                lines.append(
                    f"| {t_end:g} | {rate:g} | {n} | {mode} | {row['read']:.2f} | "
                    f"{row['fit']:.2f} | {1e6 * row['fit'] / n:.2f} | "
                    f"{row['peak_kb'] / 1024:.0f} | {row['read_peak'] / n:.0f} | "
                    f"{row['fit_peak'] / n:.0f} | {1e3 * row['alpha']:.4f} |"
                )
    verdicts = []
    n_big, n_mid = sorted({n for _, n in per_sample})[-1], sorted({n for _, n in per_sample})[-2]
    for mode in MODES:
        row = last[mode]
        peak_mb = row["peak_kb"] / 1024
        growth = per_sample[mode, n_big] / per_sample[mode, n_mid]
        time_ok = row["fit"] <= TIME_TARGET_S or mode == "quiet"
        ok = time_ok and peak_mb <= PEAK_TARGET_MB and growth <= LINEAR_TARGET
        verdicts.append(
            f"{mode}: {n_big} samples fitted in {row['fit']:.1f} s (<= {TIME_TARGET_S:g} s "
            f"busy), peak {peak_mb:.0f} MB (<= {PEAK_TARGET_MB:g} MB), time per sample "
            f"{growth:.2f} times the one at {n_mid} (<= {LINEAR_TARGET}): "
            f"{'PASS' if ok else 'FAIL'}"
        )
    text = "\n".join([*lines, "", *verdicts])
    print(text)
    if "--no-doc" not in argv:
        replace_block(Path(__file__).parents[1] / "docs" / "benchmarks.md", "bench_scaling", text)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
