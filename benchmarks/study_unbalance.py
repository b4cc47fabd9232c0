"""Monte Carlo of the default fit with the unbalance free: coverage and scatter of alpha.

Run ``python benchmarks/study_unbalance.py [RUNS] [--no-doc]`` (default 100 runs). On
seeded noisy tracks (0.02 in, 1 kHz, 1.2 s) of ``report-typical`` at 2 mrad, phase 0.4
rad, with a CG 0.005 in off the axis and the principal axes tilted (30, 50) urad, from
the ``straight`` start, at 5 and 10 rev/s, it fits each track with the defaults and
prints, for alpha: the coverage of the 95% intervals, the scatter of the estimates
against the Cramér-Rao bound (the unbalance free, at the truth), the mean standard error,
and the runs that were measurements. Targets (issue 16): coverage 93-97%, scatter within
10% of the bound. The table is written into ``docs/uncertainty.md`` between its
``study_unbalance`` markers.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from docblock import replace_block
from malinv import fit, simulate
from malinv.dynamics.simulation import default_times
from malinv.parameters import DEFAULT_FREE
from malinv.planning.bounds import cramer_rao
from malinv.units import INCH_M

ALPHA, PHASE, NOISE_IN = 2e-3, 0.4, 0.02
UNBALANCE = {"cg_offset_x": 0.005 * INCH_M, "tilt_x": 3e-5, "tilt_y": 5e-5}
SPINS = (5.0, 10.0)
DOC = Path(__file__).parents[1] / "docs" / "uncertainty.md"


def main(argv: list[str]) -> int:
    runs = int(next((a for a in argv if a.isdigit()), "100"))
    lines = [
        f"{runs} runs per spin; alpha {ALPHA * 1e3:g} mrad, CG offset 0.005 in, tilt (30, 50) "
        "urad, straight start, 0.02 in noise, 1 kHz, 1.2 s; the default fit",
        f"{'spin':>5}  {'coverage':>8}  {'scatter':>8}  {'CRB':>8}  {'ratio':>6}  "
        f"{'mean se':>8}  {'measurements':>12}",
        f"{'rev/s':>5}  {'':>8}  {'urad':>8}  {'urad':>8}  {'':>6}  {'urad':>8}",
    ]
    t = default_times(1.2)
    for spin in SPINS:
        run = simulate("report-typical", ALPHA, PHASE, spin, t=t, **UNBALANCE)
        truth = {"alpha": ALPHA, "phase": PHASE, "spin": spin, **UNBALANCE}
        bound = cramer_rao(t, truth, NOISE_IN * INCH_M, free=DEFAULT_FREE)["alpha"]
        errors, covered, se, ok = [], 0, [], 0
        rng = np.random.default_rng(int(spin * 1000))
        for _ in range(runs):
            result = fit(run.to_track(noise=NOISE_IN, seed=rng))
            a = result.parameters["alpha"]
            errors.append(a.value - ALPHA)
            covered += a.ci95[0] <= ALPHA <= a.ci95[1]
            se.append(a.stderr)
            ok += result.measurement
        scatter = float(np.std(errors, ddof=1))
        lines.append(
            f"{spin:>5g}  {100 * covered / runs:>7.1f}%  {scatter * 1e6:>8.3f}  "
            f"{bound * 1e6:>8.3f}  {scatter / bound:>6.3f}  {float(np.mean(se)) * 1e6:>8.3f}  "
            f"{ok:>5d} of {runs}"
        )
        half = 1.96 * math.sqrt(0.95 * 0.05 / runs) * 100
        lines.append(f"{'':>5}  (coverage's 95% sampling band at 95%: +-{half:.1f}%)")
    text = "\n".join(lines)
    print(text)
    if "--no-doc" not in argv:
        replace_block(DOC, "study_unbalance", f"```text\n{text}\n```")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
