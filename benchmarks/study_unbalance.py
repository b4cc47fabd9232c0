"""Monte Carlo of the default fit with the unbalance free: coverage and scatter of alpha.

Run ``python benchmarks/study_unbalance.py [RUNS] [--no-doc]`` (default 100 runs). On
seeded noisy tracks (0.02 in, 1 kHz, 1.2 s) of ``report-typical`` at 2 mrad, phase 0.4
rad, with a CG 0.005 in off the axis and the principal axes tilted (30, 50) urad, from
the ``straight`` start, at 5 and 10 rev/s, it fits each track with the defaults and
prints, for alpha: the coverage of the 95% intervals, the scatter of the estimates
against the Cramér-Rao bound (the unbalance free, at the truth, from the truth's start),
the mean standard error and the mean error (bias) against the bound, the start models
the fit chose, and the runs that were measurements. Targets (issue 16): coverage
93-97%, scatter within 10% of the bound. The coverage's verdict allows for the run
count: it passes when the count covered lies in the binomial 95% range of a true
coverage within 93-97%. The scatter's passes when its ratio to the bound is within
0.9-1.1; the ratio's 95% chi-square interval is printed beside it (about +-10% at 200
runs). The table is written into ``docs/uncertainty.md`` between its
``study_unbalance`` markers.
"""

from __future__ import annotations

import math
import sys
from collections import Counter
from pathlib import Path

import numpy as np
from scipy.stats import binom, chi2

from docblock import replace_block
from malinv import fit, simulate
from malinv.dynamics.simulation import default_times
from malinv.parameters import DEFAULT_FREE
from malinv.planning.bounds import cramer_rao
from malinv.units import INCH_M

ALPHA, PHASE, NOISE_IN = 2e-3, 0.4, 0.02
UNBALANCE = {"cg_offset_x": 0.005 * INCH_M, "tilt_x": 3e-5, "tilt_y": 5e-5}
SPINS = (5.0, 10.0)
COVERAGE = (0.93, 0.97)  # issue 16's target for the 95% intervals
SCATTER = (0.9, 1.1)  # the scatter within 10% of the bound
DOC = Path(__file__).parents[1] / "docs" / "uncertainty.md"


def coverage_range(runs: int) -> tuple[int, int]:
    """The counts of covered runs (of ``runs``) consistent with a true coverage within
    ``COVERAGE``: from the lower target's 2.5% to the upper one's 97.5% binomial
    quantile."""
    return int(binom.ppf(0.025, runs, COVERAGE[0])), int(binom.ppf(0.975, runs, COVERAGE[1]))


def ratio_band(ratio: float, runs: int) -> tuple[float, float]:
    """The 95% interval of a standard deviation's ratio to the bound from ``runs``
    draws (chi-square with ``runs - 1`` degrees of freedom)."""
    dof = runs - 1
    low, high = (math.sqrt(dof / chi2.ppf(q, dof)) for q in (0.975, 0.025))
    return ratio * low, ratio * high


def main(argv: list[str]) -> int:
    runs = int(next((a for a in argv if a.isdigit()), "100"))
    lo_count, hi_count = coverage_range(runs)
    lines = [
        f"{runs} runs per spin; alpha {ALPHA * 1e3:g} mrad, CG offset 0.005 in, tilt (30, 50) "
        "urad, straight start, 0.02 in noise, 1 kHz, 1.2 s; the default fit",
        f"{'spin':>5}  {'coverage':>8}  {'scatter':>8}  {'CRB':>8}  {'ratio':>6}  "
        f"{'mean se':>8}  {'bias':>6}  {'measurements':>12}  starts chosen",
        f"{'rev/s':>5}  {'':>8}  {'urad':>8}  {'urad':>8}  {'':>6}  {'urad':>8}  {'CRB':>6}",
    ]
    verdicts = []
    t = default_times(1.2)
    for spin in SPINS:
        run = simulate("report-typical", ALPHA, PHASE, spin, t=t, **UNBALANCE)
        truth = {"alpha": ALPHA, "phase": PHASE, "spin": spin, **UNBALANCE}
        bound = cramer_rao(t, truth, NOISE_IN * INCH_M, free=DEFAULT_FREE)["alpha"]
        errors, covered, se, ok, starts = [], 0, [], 0, Counter()
        rng = np.random.default_rng(int(spin * 1000))
        for _ in range(runs):
            result = fit(run.to_track(noise=NOISE_IN, seed=rng))
            a = result.parameters["alpha"]
            errors.append(a.value - ALPHA)
            covered += a.ci95[0] <= ALPHA <= a.ci95[1]
            se.append(a.stderr)
            ok += result.measurement
            starts[result.start] += 1
        scatter = float(np.std(errors, ddof=1))
        ratio = scatter / bound
        band = ratio_band(ratio, runs)
        chosen = ", ".join(f"{name} {count}" for name, count in starts.most_common())
        lines.append(
            f"{spin:>5g}  {100 * covered / runs:>7.1f}%  {scatter * 1e6:>8.3f}  "
            f"{bound * 1e6:>8.3f}  {ratio:>6.3f}  {float(np.mean(se)) * 1e6:>8.3f}  "
            f"{float(np.mean(errors)) / bound:>+6.2f}  {ok:>5d} of {runs}  {chosen}"
        )
        cover_ok = lo_count <= covered <= hi_count
        scatter_ok = SCATTER[0] <= ratio <= SCATTER[1]
        verdicts.append(cover_ok and scatter_ok)
        lines.append(
            f"{'':>5}  coverage {'PASS' if cover_ok else 'FAIL'} ({covered} of {runs} covered; "
            f"93-97% allows {lo_count}-{hi_count}), scatter {'PASS' if scatter_ok else 'FAIL'} "
            f"(ratio {ratio:.3f}, target 0.9-1.1; its 95% interval {band[0]:.3f}-{band[1]:.3f})"
        )
    lines.append(f"verdict: {'PASS' if all(verdicts) else 'FAIL'}")
    text = "\n".join(lines)
    print(text)
    if "--no-doc" not in argv:
        replace_block(DOC, "study_unbalance", f"```text\n{text}\n```")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
