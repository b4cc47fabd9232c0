"""Monte Carlo check of malinv's uncertainties against the Cramér-Rao bound.

Run ``python benchmarks/study_uncertainty.py [--tracks N]``. Each case is one call of
:func:`malinv.study`: ``N`` noisy tracks of the report's typical missile (0-1.2 s at
1 kHz), each fitted by the full default :func:`malinv.fit` (global search, no
guesses) through the batch layer on 2 worker processes. Case ``k`` takes the seed
``SEED + k``; ``malinv.study`` draws every track's noise from its own generator, so
the output does not depend on how the work is scheduled.

For each free parameter the study reports

- the empirical standard deviation of the estimates and the Cramér-Rao bound at the
  truth, ``(J^T Sigma^-1 J)^-1`` from the model's exact Jacobian
  (:func:`malinv.planning.bounds.noise_covariances`), which is ``sigma^2 (J^T J)^-1`` for white
  noise;
- the mean reported standard error (plain and Newey-West) over the empirical one;
- the coverage of the reported 95% intervals, plain and Newey-West.

Requirements (white-noise cases): empirical std / CRB of alpha in 0.9-1.1, and
coverage of the plain 95% intervals of alpha, phase and spin in 93-97%. The AR(1)
case compares the plain and the Newey-West intervals under correlated noise; there the
least-squares estimator cannot reach the bound, and its linearised covariance, the
sandwich ``B J^T Sigma J B`` with ``B = (J^T J)^-1``, is shown beside it. A failed
requirement is reported, not an error: the exit status is 0 unless something breaks.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time
from dataclasses import dataclass

import numpy as np
import scipy

import malinv
from malinv import study
from malinv.dynamics.simulation import default_times
from malinv.planning.study import Line, StudyResult

SEED = 20240611
MISSILE = "report-typical"
SIGMA_IN = 0.02
N_TRACKS = 800
WORKERS = 2
RATIO_RANGE = (0.9, 1.1)
COVERAGE_RANGE = (0.93, 0.97)
REQUIRED = ("alpha", "phase", "spin")
UNITS = {
    "alpha": "rad",
    "phase": "rad",
    "spin": "rev/s",
    "ignition_time": "s",
    "offset_x": "m",
    "offset_y": "m",
}


@dataclass(frozen=True)
class Case:
    """One Monte Carlo case: the truth, the extra free parameters, the noise.

    Attributes
    ----------
    label
        Name in the tables.
    alpha, phase, spin
        True malalignment (rad), thrust phase (rad), initial spin (rev/s).
    ignition_time
        True ignition time, s.
    offset_in
        True track offset (x, y), in.
    free
        Parameters freed besides the default alpha, phase and spin.
    rho
        Lag-one correlation of the AR(1) noise (0: white); the marginal standard
        deviation is ``SIGMA_IN`` either way.
    """

    label: str
    alpha: float
    phase: float
    spin: float
    ignition_time: float = 0.0
    offset_in: tuple[float, float] = (0.0, 0.0)
    free: tuple[str, ...] = ()
    rho: float = 0.0


CASES = (
    Case("report-typical: 3 mrad, 5 rps", 3e-3, 0.0, 5.0),
    Case("1 mrad, 0 rps", 1e-3, 0.0, 0.0),
    Case("2 mrad, 10 rps, phase 1.0", 2e-3, 1.0, 10.0),
    Case("0.5 mrad, 15 rps, phase -2.0", 5e-4, -2.0, 15.0),
    Case(
        "3 mrad, 5 rps, phase 0.7, ignition 0.1 s, offset (0.3, -0.2) in; "
        "free ignition_time, offset",
        3e-3,
        0.7,
        5.0,
        ignition_time=0.1,
        offset_in=(0.3, -0.2),
        free=("ignition_time", "offset"),
    ),
    Case("AR(1) noise rho 0.8: 3 mrad, 5 rps", 3e-3, 0.0, 5.0, rho=0.8),
)


def run_case(index: int, tracks: int) -> tuple[StudyResult, float]:
    """The study of case ``index`` and its wall time, s."""
    case = CASES[index]
    start = time.perf_counter()
    result = study(
        MISSILE,
        spins=[case.spin],
        alpha=case.alpha,
        phase=case.phase,
        noise_in=SIGMA_IN,
        runs=tracks,
        seed=SEED + index,
        free=case.free,
        workers=WORKERS,
        ignition_time=case.ignition_time,
        offset_in=case.offset_in,
        noise_rho=case.rho,
    )
    return result, time.perf_counter() - start


def _verdict(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


def _in(value: float, bounds: tuple[float, float]) -> bool:
    return bounds[0] <= value <= bounds[1]


def _ratio_se(line: Line) -> float:
    """Approximate standard error of std / CRB (Gaussian estimates)."""
    return line.ratio / math.sqrt(2 * (line.runs - 1))


def _max_error(result: StudyResult, line: Line) -> float:
    """Largest absolute error over the bound."""
    errors = result.errors[line.spin, "fit"][:, result.settings["free"].index(line.parameter)]
    return float(np.max(np.abs(errors)) / line.crb)


Results = list[tuple[Case, StudyResult, float]]


def alpha_table(results: Results) -> list[str]:
    """The headline table: alpha against its CRB, coverage of alpha, phase and spin."""
    lines = [
        "| case | fits | std(alpha-hat) [rad] | CRB std [rad] | ratio | mean stderr / std "
        "| bias / CRB | cov. alpha | cov. phase | cov. spin | HAC cov. alpha | HAC cov. phase "
        "| HAC cov. spin | ratio 0.9-1.1 | coverage 93-97% |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|",
    ]
    for case, result, _ in results:
        by = {x.parameter: x for x in result.lines}
        a = by["alpha"]
        cov = " | ".join(f"{100 * by[n].coverage:.1f}%" for n in REQUIRED)
        hac = " | ".join(f"{100 * by[n].coverage_hac:.1f}%" for n in REQUIRED)
        if case.rho:
            ratio_ok, cov_ok = "n/a (AR)", "n/a (AR)"
        else:
            ratio_ok = _verdict(_in(a.ratio, RATIO_RANGE))
            cov_ok = _verdict(all(_in(by[n].coverage, COVERAGE_RANGE) for n in REQUIRED))
        lines.append(
            f"| {case.label} | {a.runs} | {a.sd:.4g} | {a.crb:.4g} | {a.ratio:.3f} "
            f"+/- {_ratio_se(a):.3f} | {a.honesty:.3f} | {a.bias / a.crb:+.3f} | "
            f"{cov} | {hac} | {ratio_ok} | {cov_ok} |"
        )
    return lines


def parameter_table(results: Results) -> list[str]:
    """Every free parameter of every case."""
    lines = [
        "| case | parameter | unit | std | robust std | CRB std | LS std | std / CRB "
        "| mean stderr / std | mean HAC stderr / std | bias / std | max abs err / CRB "
        "| coverage | HAC coverage |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for case, result, _ in results:
        for x in result.lines:
            lines.append(
                f"| {case.label} | {x.parameter} | {UNITS[x.parameter]} | {x.sd:.4g} "
                f"| {x.robust_sd:.4g} | {x.crb:.4g} | {x.ls_sd:.4g} | {x.ratio:.3f} "
                f"| {x.honesty:.3f} | {x.mean_stderr_hac / x.sd:.3f} | {x.bias / x.sd:+.3f} "
                f"| {_max_error(result, x):.1f} | {100 * x.coverage:.1f}% "
                f"| {100 * x.coverage_hac:.1f}% |"
            )
    return lines


def run_table(results: Results) -> list[str]:
    """Noise estimate, convergence and time per case."""
    lines = [
        "| case | noise sigma mean [in] | noise sigma std [in] | not converged | failed "
        "| mean fit time [s] | wall time [s] |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for case, result, wall in results:
        records = result.records[case.spin, "fit"]
        ok = [r for r in records if r["status"] == "ok"]
        sigma = np.array([r["noise_sigma"] for r in ok])
        lines.append(
            f"| {case.label} | {sigma.mean():.5f} | {sigma.std(ddof=1):.2g} "
            f"| {sum(not r['converged'] for r in ok)} | {len(records) - len(ok)} "
            f"| {np.mean([r['seconds'] for r in records]):.3f} | {wall:.1f} |"
        )
    return lines


def main() -> None:
    """Run every case, print the markdown tables."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tracks", type=int, default=N_TRACKS, help="noisy tracks per case")
    args = parser.parse_args()
    n = len(default_times())
    print("# Monte Carlo check of malinv's uncertainties")
    print(
        f"missile {MISSILE}, 0-1.2 s at 1 kHz ({n} samples, {2 * n} residuals), Gaussian noise "
        f"sigma {SIGMA_IN} in on x and y, {args.tracks} tracks per case, seed {SEED} + case, "
        f"{WORKERS} workers; {os.cpu_count()} CPUs, {platform.machine()}, Python "
        f"{platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
        f"malinv {malinv.__version__}"
    )
    print(
        "each case: malinv.study(..., runs=N, free=...), fits with malinv.fit's defaults "
        "(least squares, global search, no guesses); CRB = (J^T Sigma^-1 J)^-1 at the truth; "
        "LS std = linearised least-squares std (B J^T Sigma J B), equal to the CRB for white "
        "noise; ratio +/- its approximate standard error 1/sqrt(2(N-1)); binomial standard "
        f"error of a 95% coverage over {args.tracks} fits: "
        f"{100 * math.sqrt(0.95 * 0.05 / args.tracks):.1f}%"
    )
    print()
    results = []
    total = time.perf_counter()
    for index, case in enumerate(CASES):
        result, wall = run_case(index, args.tracks)
        results.append((case, result, wall))
        print(f"case {index + 1}/{len(CASES)} done in {wall:.0f} s", file=sys.stderr)
    print("## alpha against the Cramér-Rao bound; coverage of the 95% intervals")
    print()
    print("\n".join(alpha_table(results)))
    print()
    print("## Every free parameter")
    print()
    print("\n".join(parameter_table(results)))
    print()
    print("## Noise estimate and run")
    print()
    print("\n".join(run_table(results)))
    print()
    white = [(c, {x.parameter: x for x in r.lines}) for c, r, _ in results if not c.rho]
    ratio_ok = all(_in(by["alpha"].ratio, RATIO_RANGE) for _, by in white)
    cov_ok = all(_in(by[n].coverage, COVERAGE_RANGE) for _, by in white for n in REQUIRED)
    print(
        f"Requirements (white-noise cases): std/CRB of alpha in {RATIO_RANGE[0]}-"
        f"{RATIO_RANGE[1]}: {_verdict(ratio_ok)}; plain 95% coverage of alpha, phase, spin in "
        f"{100 * COVERAGE_RANGE[0]:.0f}-{100 * COVERAGE_RANGE[1]:.0f}%: {_verdict(cov_ok)}"
    )
    print(f"Total wall time: {time.perf_counter() - total:.0f} s")


if __name__ == "__main__":
    main()
