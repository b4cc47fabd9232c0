"""What the filter costs with the unbalance free, against a balanced missile, in the
same run.

Run ``python benchmarks/bench_filter_unbalance.py [--no-doc]``. At 5, 10 and 15 rev/s
(report-typical, 2 mrad, 1.2 s at 1 kHz, 0.02 in of camera noise) it times, warm and
best of repeats (the shared machine's other load only ever adds time):

- the baseline: ``malinv.filter`` on the balanced missile's track with the unbalance
  fixed at zero (``fixed={"unbalance": 0}``: today's filter, eight states);
- ``malinv.filter`` on the unbalanced missile's track (0.005, -0.003 in of CG offset,
  0.05, -0.03 mrad of tilt) with the unbalance free (twelve states, thirteen with the
  carried initial spin),

and prints the ratio, with alpha's error in its standard errors on both. The table
goes into ``docs/benchmarks.md`` (block ``bench_filter_unbalance``) unless
``--no-doc``.
"""

from __future__ import annotations

import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from docblock import replace_block
from malinv import filter as run_filter
from malinv import simulate

ROOT = Path(__file__).parents[1]
DOC = ROOT / "docs" / "benchmarks.md"
REPEATS = 3
INCH = 0.0254
UNBALANCE = {"cg_offset_x": 0.005 * INCH, "cg_offset_y": -0.003 * INCH, "tilt_x": 5e-5,
             "tilt_y": -3e-5}  # fmt: skip
SPINS = (5.0, 10.0, 15.0)


def _timed(track, **kwargs) -> tuple[float, object]:
    run_filter(track, **kwargs)  # warm
    times = []
    for _ in range(REPEATS):
        started = time.perf_counter()
        result = run_filter(track, **kwargs)
        times.append(time.perf_counter() - started)
    return min(times), result


def _error(result) -> float:
    est = result.parameters["alpha"]
    return (est.value - 2e-3) / est.stderr


def main(argv: list[str] | None = None) -> int:
    write_doc = "--no-doc" not in (argv if argv is not None else sys.argv[1:])
    import malinv

    rows = [
        "| spin [rev/s] | balanced, unbalance fixed [s] | alpha error [se] | unbalanced, "
        "unbalance free [s] | alpha error [se] | measurement | ratio |",
        "|---:|---:|---:|---:|---:|---|---:|",
    ]
    for spin in SPINS:
        balanced = simulate("report-typical", 2e-3, 0.4, spin).to_track(0.02, 1)
        unbalanced = simulate("report-typical", 2e-3, 0.4, spin, **UNBALANCE).to_track(0.02, 1)
        base, b = _timed(balanced, fixed={"unbalance": 0.0})
        cost, u = _timed(unbalanced, free=["unbalance"])
        rows.append(
            f"| {spin:g} | {base:.2f} | {_error(b):+.2f} | {cost:.2f} | {_error(u):+.2f} | "
            f"{'yes' if u.measurement else 'no'} | {cost / base:.2f} |"
        )
    text = "\n".join([
        f"malinv {malinv.__version__}, Python {platform.python_version()}, numpy "
        f"{np.__version__}, {os.cpu_count()} CPUs; best of {REPEATS} warm runs",
        "",
        *rows,
    ])  # fmt: skip
    print(text)
    if write_doc:
        replace_block(DOC, "bench_filter_unbalance", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
