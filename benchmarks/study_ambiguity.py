"""Monte Carlo study of malinv's intervals for weak malalignments, where the spin is
ambiguous.

Run ``python benchmarks/study_ambiguity.py [--scale S]`` (S = 1: 40 tracks a case, 16
cases, about 15 minutes on 2 cores). Every track is fitted by the default
:func:`malinv.fit` (global search over +-50 rev/s, no guesses); its phase and noise come
from ``numpy.random.default_rng([SEED, case, track])``.

The requirement (issue: honest at the edges): alpha's 95% interval covers the truth in
at least 95% of the tracks, whether the malalignment is detected (the interval then
spans every spin that fits within the detection's calibrated threshold) or not (the
interval is ``[0, upper limit]``), at 2 to 10 Cramér-Rao bounds and at spins 0 to 15
rev/s. The table also gives how often the spin was ambiguous and how wide the interval
is, relative to the true alpha, so that the price of honesty shows.

A case of 40 tracks whose true coverage is exactly 95% shows 37 or fewer covered one
time in three, so a case fails only when its count is significantly below 95% (one-sided
binomial p < 0.01); the pooled coverage over all cases, with its Clopper-Pearson 95%
interval, is the main figure. The Cramér-Rao bound that sets alpha is the balanced
missile's (alpha, phase, spin free); the default fit also estimates the unbalance, whose
bound is larger, so the signals are weaker for the fit than their count of bounds says.

The table goes to stdout and into ``docs/detection.md`` between its generated-block
markers; the per-track outcomes to ``benchmarks/results/study_ambiguity.json``.
"""

from __future__ import annotations

import os

# One BLAS thread per worker process, set before numpy loads.
os.environ.update({k: "1" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")})

import argparse
import json
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from scipy.stats import beta, binom

from docblock import replace_block

HERE = Path(__file__).parent
DOC = HERE.parent / "docs" / "detection.md"
RESULT = HERE / "results" / "study_ambiguity.json"
SEED = 20261216
NOISE_IN = 0.02
INCH_M = 0.0254
WORKERS = 2
SPINS = (0.0, 5.0, 10.0, 15.0)
BOUNDS = (2.0, 4.0, 6.0, 10.0)
LEVEL = 0.95
P_FAIL = 0.01


def clopper_pearson(k: int, n: int) -> tuple[float, float]:
    """The exact 95% interval of a binomial proportion ``k`` of ``n``."""
    lo = float(beta.ppf(0.025, k, n - k + 1)) if k > 0 else 0.0
    hi = float(beta.ppf(0.975, k + 1, n - k)) if k < n else 1.0
    return lo, hi


def _alpha(spin: float, bounds: float) -> float:
    from malinv.dynamics.simulation import default_times
    from malinv.planning.bounds import cramer_rao

    values = {"alpha": 1e-4, "phase": 0.4, "spin": spin}
    return bounds * cramer_rao(default_times(), values, NOISE_IN * INCH_M)["alpha"]


def run_one(args: tuple[int, int, float, float]) -> tuple[bool, bool, bool, float]:
    """One track: (detected, covered, ambiguous, interval width over alpha)."""
    case, index, spin, alpha = args
    import malinv

    rng = np.random.default_rng([SEED, case, index])
    phase = float(rng.uniform(-np.pi, np.pi))
    track = malinv.simulate("report-typical", alpha, phase, spin).to_track(NOISE_IN, seed=rng)
    result = malinv.fit(track)
    lo, hi = result.parameters["alpha"].ci95
    return (
        bool(result.detection.detected),
        bool(lo <= alpha <= hi),
        bool(result.spin_candidates),
        (hi - lo) / alpha,
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", type=float, default=1.0, help="fraction of the tracks")
    parser.add_argument("--no-doc", action="store_true", help="do not rewrite docs/detection.md")
    args = parser.parse_args(argv)
    n = max(5, round(40 * args.scale))
    cases = [(spin, bounds, _alpha(spin, bounds)) for spin in SPINS for bounds in BOUNDS]
    jobs = [(k, j, spin, alpha) for k, (spin, _, alpha) in enumerate(cases) for j in range(n)]
    started = time.perf_counter()
    results: dict[int, list] = {k: [] for k in range(len(cases))}
    with ProcessPoolExecutor(WORKERS) as pool:
        for (k, *_), out in zip(jobs, pool.map(run_one, jobs, chunksize=4), strict=True):
            results[k].append(out)
    rows = [
        "| spin, rev/s | alpha, CRB | tracks | detected | covered (detected) | covered "
        "(not detected) | spin ambiguous | median width / alpha | verdict |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    totals = {"det": [0, 0], "und": [0, 0]}
    all_ok = True
    for k, (spin, bounds, _) in enumerate(cases):
        got = results[k]
        det = [c for d, c, _, _ in got if d]
        und = [c for d, c, _, _ in got if not d]
        totals["det"][0] += sum(det)
        totals["det"][1] += len(det)
        totals["und"][0] += sum(und)
        totals["und"][1] += len(und)
        k_cov = sum(c for _, c, _, _ in got)
        p_low = float(binom.cdf(k_cov, len(got), LEVEL))
        ok = p_low >= P_FAIL
        all_ok &= ok

        def frac(v):
            return f"{sum(v)}/{len(v)}" if v else "-"

        rows.append(
            f"| {spin:g} | {bounds:g} | {len(got)} | {len(det)} | {frac(det)} | {frac(und)} | "
            f"{sum(a for _, _, a, _ in got)} | {np.median([w for *_, w in got]):.3g} | "
            f"{'PASS' if ok else 'FAIL'} (p {p_low:.2g}) |"
        )
    det_rate = totals["det"][0] / max(totals["det"][1], 1)
    und_rate = totals["und"][0] / max(totals["und"][1], 1)
    k_all = totals["det"][0] + totals["und"][0]
    n_all = totals["det"][1] + totals["und"][1]
    lo_all, hi_all = clopper_pearson(k_all, n_all)
    pooled_ok = hi_all >= LEVEL
    import malinv

    header = (
        f"{len(jobs)} tracks, report-typical, noise {NOISE_IN} in, default fit (spin searched "
        f"over +-50 rev/s); malinv {malinv.__version__}, Python {platform.python_version()}, "
        f"{WORKERS} workers, {time.perf_counter() - started:.0f} s\n\n"
        f"coverage of alpha's 95% interval: detected {totals['det'][0]}/{totals['det'][1]} "
        f"({100 * det_rate:.1f}%), not detected {totals['und'][0]}/{totals['und'][1]} "
        f"({100 * und_rate:.1f}%); all {k_all}/{n_all} ({100 * k_all / n_all:.1f}%, "
        f"95% interval {100 * lo_all:.1f}-{100 * hi_all:.1f}%): "
        f"{'PASS' if pooled_ok else 'FAIL'} (>= 95% within the interval); no case "
        f"significantly below 95% (binomial p >= {P_FAIL:g}): {'PASS' if all_ok else 'FAIL'}"
    )
    text = header + "\n\n" + "\n".join(rows)
    print(text)
    RESULT.write_text(
        json.dumps(
            {
                "cases": [
                    {"spin": spin, "bounds": bounds, "alpha": alpha, "tracks": results[k]}
                    for k, (spin, bounds, alpha) in enumerate(cases)
                ],
                "fields": ["detected", "covered", "ambiguous", "width_over_alpha"],
            },
            indent=1,
        )
        + "\n"
    )
    if not args.no_doc:
        replace_block(DOC, "study_ambiguity", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
