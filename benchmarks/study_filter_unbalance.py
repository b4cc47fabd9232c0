"""A Monte Carlo of the fit and the filter with the unbalance free, on an unbalanced
missile: alpha's coverage and its scatter against the Cramér-Rao bound.

Run ``python benchmarks/study_filter_unbalance.py [--runs N] [--no-doc]``. At 10 rev/s
(report-typical, 2 mrad, phase 0.4 rad, 1.2 s at 1 kHz, 0.02 in of camera noise; truth
0.005, -0.003 in of CG offset and 0.05, -0.03 mrad of tilt) it runs
:func:`malinv.planning.study.study` with ``free=["unbalance"]`` for the fit and the
filter and prints each parameter's bias, scatter over the bound and coverage, with the
95% band of a coverage over that many runs. The table goes into
``docs/design-a-test.md`` (block ``study_filter_unbalance``) unless ``--no-doc``.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

from docblock import replace_block
from malinv.planning.study import study

ROOT = Path(__file__).parents[1]
DOC = ROOT / "docs" / "design-a-test.md"
TRUTH = {"cg_offset_x": 0.005, "cg_offset_y": -0.003, "tilt_x": 5e-5, "tilt_y": -3e-5}
RUNS = 100
SEED = 16


def main(argv: list[str] | None = None) -> int:
    args = list(argv if argv is not None else sys.argv[1:])
    runs = int(args[args.index("--runs") + 1]) if "--runs" in args else RUNS
    result = study(spins=[10.0], alpha=2e-3, phase=0.4, runs=runs, seed=SEED,
                   estimator="both", free=["unbalance"], unbalance=TRUTH)  # fmt: skip
    half = 1.96 * math.sqrt(0.95 * 0.05 / runs)
    sd_band = 1.96 / math.sqrt(2 * (runs - 1))
    rows = [
        f"{runs} runs, seed {SEED}; a coverage's 95% band over {runs} runs is "
        f"{100 * (0.95 - half):.1f}-{100 * (0.95 + half):.1f}%, a scatter's "
        f"+-{100 * sd_band:.0f}%",
        "",
        "| estimator | parameter | bias / bound | scatter / bound | reported se / scatter "
        "| coverage 95% |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for x in result.lines:
        if x.parameter in ("alpha", "spin", *TRUTH):
            rows.append(
                f"| {x.estimator} | {x.parameter} | {x.bias / x.crb:+.2f} | {x.ratio:.3f} | "
                f"{x.honesty:.3f} | {100 * x.coverage:.0f}% |"
            )
    text = "\n".join(rows)
    print(text)
    if "--no-doc" not in args:
        replace_block(DOC, "study_filter_unbalance", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
