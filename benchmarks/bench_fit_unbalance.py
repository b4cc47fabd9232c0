"""The default fit (unbalance free) against the balanced fit (``fixed={"unbalance": 0}``).

Run ``python benchmarks/bench_fit_unbalance.py [--no-doc]``. On seeded noisy tracks of
the report's typical missile (1 kHz, 0.02 in noise) it times, in one run, warm, the
median of repeats of:

- ``malinv.fit(track)``: the default fit, the unbalance free (its search, the start
  models, detection with the unbalance profiled);
- ``malinv.fit(track, fixed={"unbalance": 0})``: the balanced fit, as malinv fitted
  before the unbalance was estimated;

and prints the ratio, on the machine as it is and with a CPU burner beside it
(``busy.py``). Target (issue 19 item 2): the default fit at most 2x the balanced fit,
with the busy core. A missed target is reported, not an error. A balanced track with no
malalignment is among the cases: a test stand's null firing, where the default fit
searches the whole spin range with the unbalance profiled. The table is printed and written into
``docs/benchmarks.md`` between its ``bench_fit_unbalance`` markers.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

from busy import MODES, load_average, machine
from docblock import replace_block
from malinv import fit, simulate
from malinv.dynamics.simulation import default_times
from malinv.units import INCH_M

REPEATS = 3
TARGET = 2.0
DOC = Path(__file__).parents[1] / "docs" / "benchmarks.md"
E, T = 0.005 * INCH_M, 5e-5
CASES = [
    ("balanced, 3 mrad, 5.3 rev/s", 3e-3, 5.3, {}, "straight", 0.0),
    ("CG 0.005 in, 2 mrad, 5 rev/s", 2e-3, 5.0, {"cg_offset_x": E}, "straight", 0.0),
    ("CG + tilt, 2 mrad, 10 rev/s, whirl", 2e-3, 10.0, {"cg_offset_x": E, "tilt_y": T}, "whirl",
     0.0),
    ("CG + tilt, 0.3 s spin before ignition", 2e-3, 10.0, {"cg_offset_x": E, "tilt_y": T},
     "whirl", 0.3),
    ("CG 0.005 in, alpha 0, 7 rev/s", 0.0, 7.0, {"cg_offset_x": E}, "straight", 0.0),
    ("balanced, alpha 0, 5 rev/s", 0.0, 5.0, {}, "straight", 0.0),
]  # fmt: skip


def seconds(track, **kwargs) -> tuple[float, object]:
    times, result = [], None
    for _ in range(REPEATS):
        begin = time.perf_counter()
        result = fit(track, **kwargs)
        times.append(time.perf_counter() - begin)
    return statistics.median(times), result


def main(argv: list[str]) -> int:
    lines = [
        f"{'track':<40} {'machine':<7} {'default':>9} {'balanced':>9} {'ratio':>6}  "
        "default: alpha, verdict",
    ]
    worst = dict.fromkeys(MODES, 0.0)
    loads = []
    for name, alpha, spin, unbalance, start, ignition in CASES:
        run = simulate("report-typical", alpha, 0.4, spin, t=default_times(1.2 + ignition),
                       ignition_time=ignition, start=start, **unbalance)  # fmt: skip
        track = run.to_track(noise=0.02, seed=1)
        known = {"ignition_time": ignition} if ignition else {}
        fit(track, fixed=known or None)  # warm: compiled variants, caches
        for mode in MODES:
            loads.append(load_average())
            with machine(mode):
                default, result = seconds(track, fixed=known or None)
                balanced, _ = seconds(track, fixed={**known, "unbalance": 0})
            ratio = default / balanced
            worst[mode] = max(worst[mode], ratio)
            a = result.parameters["alpha"]
            verdict = "measurement" if result.measurement else "NOT A MEASUREMENT"
            detected = "detected" if result.detection.detected else "not detected"
            lines.append(
                f"{name:<40} {mode:<7} {default:>8.2f}s {balanced:>8.2f}s {ratio:>6.2f}  "
                f"{a.value * 1e3:.4f} +/- {a.stderr * 1e3:.4f} mrad, {verdict}, {detected}"
            )
    loads.append(load_average())
    for mode in MODES:
        met = "met" if worst[mode] <= TARGET else "MISSED"
        lines.append(f"worst ratio, {mode}: {worst[mode]:.2f} (target at most {TARGET:g}: {met})")
    lines.append(
        f"median of {REPEATS} warm fits each; load average {min(loads):.1f}-{max(loads):.1f} "
        "during the run (2 cores)"
    )
    text = "\n".join(lines)
    print(text)
    if "--no-doc" not in argv:
        replace_block(DOC, "bench_fit_unbalance", f"```text\n{text}\n```")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
