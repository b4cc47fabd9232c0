"""Monte Carlo check of malinv's uncertainties against the Cramér-Rao bound.

Run ``python benchmarks/study_uncertainty.py [--tracks N]``. For each case, ``N``
noisy tracks of the report's typical missile (0-1.2 s at 1 kHz) are fitted by the
full default :func:`malinv.fit` (global search, no guesses), on 2 worker
processes. Every random draw comes from ``numpy.random.default_rng([SEED, case,
track])``, so the output does not depend on how the work is scheduled.

For each free parameter the study reports

- the empirical standard deviation of the estimates and the Cramér-Rao bound at the
  truth, from the exact Jacobian of :func:`malinv.simulation.nozzle_track` (offset
  columns are ones): ``(J^T Sigma^-1 J)^-1``, which is ``sigma^2 (J^T J)^-1`` for
  white noise;
- the mean reported standard error (plain and Newey-West) over the empirical one;
- the coverage of the reported 95% intervals ``ci95`` and ``ci95_hac``.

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
import multiprocessing
import os
import platform
import sys
import time
from dataclasses import dataclass
from functools import cache

import numpy as np
import scipy
from scipy.linalg import toeplitz
from scipy.signal import lfilter

import malinv
from malinv import Track, fit
from malinv.missile import load_missile
from malinv.model import SENS_NAMES
from malinv.parameters import PARAMETERS
from malinv.simulation import Setup, default_times, nozzle_track
from malinv.units import INCH_M

SEED = 20240611
MISSILE = "report-typical"
SIGMA_IN = 0.02
N_TRACKS = 800
WORKERS = 2
CHUNK = 10
# One BLAS thread per worker: the fit's small matrix products lose time to thread hand-offs
# (measured alone: ~0.09 s a fit with one thread, ~0.15 s with OpenBLAS's default two).
SINGLE_THREAD = {
    name: "1" for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
}
RATIO_RANGE = (0.9, 1.1)
COVERAGE_RANGE = (0.93, 0.97)
REQUIRED = ("alpha", "phase", "spin")
UNITS = {
    "alpha": "rad",
    "phase": "rad",
    "spin": "rev/s",
    "ignition_time": "s",
    "offset_x": "in",
    "offset_y": "in",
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

    @property
    def names(self) -> tuple[str, ...]:
        """All free parameters, in malinv's order."""
        extra = [n for n in self.free if n != "offset"]
        if "offset" in self.free:
            extra += ["offset_x", "offset_y"]
        return tuple(n for n in PARAMETERS if n in (*REQUIRED, *extra))

    def truth(self) -> dict[str, float]:
        """True parameter values in malinv's reporting units (rad, rev/s, s, in)."""
        return {
            "alpha": self.alpha,
            "phase": self.phase,
            "spin": self.spin,
            "ignition_time": self.ignition_time,
            "offset_x": self.offset_in[0],
            "offset_y": self.offset_in[1],
        }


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


@cache
def _setup() -> Setup:
    return Setup(load_missile(MISSILE))


@cache
def clean_track(index: int) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free track of case ``index`` (m, offsets included) and its Jacobian.

    Returns
    -------
    xy
        (n, 2) nozzle position, m.
    jac
        (2 n, p) d(x; y)/d(free parameters), m per reporting unit (x rows, then y).
    """
    case = CASES[index]
    t = default_times()
    xy, jac5 = nozzle_track(
        _setup(), case.alpha, case.phase, case.spin, t, case.ignition_time, jacobian=True
    )
    xy = xy + np.array(case.offset_in) * INCH_M
    n = len(t)
    columns = []
    for name in case.names:
        column = np.zeros(2 * n)
        if name == "offset_x":
            column[:n] = INCH_M
        elif name == "offset_y":
            column[n:] = INCH_M
        else:
            k = SENS_NAMES.index(name)
            column[:n], column[n:] = jac5[:, 0, k], jac5[:, 1, k]
        columns.append(column)
    return xy, np.stack(columns, axis=1)


def noise(rng: np.random.Generator, n: int, rho: float) -> np.ndarray:
    """Stationary Gaussian AR(1) noise, (n, 2), marginal std ``SIGMA_IN`` in metres."""
    w = rng.standard_normal((n, 2))
    if rho == 0.0:
        return SIGMA_IN * INCH_M * w
    start = rng.standard_normal(2)
    e = np.empty_like(w)
    for j in range(2):
        e[:, j], _ = lfilter([math.sqrt(1 - rho**2)], [1.0, -rho], w[:, j], zi=[rho * start[j]])
    return SIGMA_IN * INCH_M * e


def reference_covariances(index: int) -> tuple[np.ndarray, np.ndarray]:
    """Cramér-Rao bound and linearised least-squares covariance at the truth.

    Returns
    -------
    crb
        ``(J^T Sigma^-1 J)^-1``, reporting units squared.
    sandwich
        ``B J^T Sigma J B``, ``B = (J^T J)^-1`` (equal to ``crb`` for white noise).
    """
    case = CASES[index]
    _, jac = clean_track(index)
    n = jac.shape[0] // 2
    sigma2 = (SIGMA_IN * INCH_M) ** 2
    corr = toeplitz(case.rho ** np.arange(n))
    blocks = (jac[:n], jac[n:])
    info = sum(b.T @ np.linalg.solve(corr, b) for b in blocks) / sigma2
    meat = sum(b.T @ corr @ b for b in blocks) * sigma2
    bread = np.linalg.inv(jac.T @ jac)
    return np.linalg.inv(info), bread @ meat @ bread


def fit_one(task: tuple[int, int]) -> dict[str, object]:
    """Fit one noisy track of one case (runs in a worker).

    Parameters
    ----------
    task
        (case index, track index); the noise comes from ``default_rng([SEED, case,
        track])``.

    Returns
    -------
    dict
        Per free parameter ``value``, ``stderr``, ``ci95``, ``stderr_hac``, ``ci95_hac``
        (None where malinv says not identifiable), plus ``noise_sigma`` (in),
        ``converged`` and ``seconds``.
    """
    index, k = task
    case = CASES[index]
    xy, _ = clean_track(index)
    t = default_times()
    rng = np.random.default_rng([SEED, index, k])
    measured = xy + noise(rng, len(t), case.rho)
    start = time.perf_counter()
    result = fit(Track(t, measured[:, 0], measured[:, 1], "in"), missile=MISSILE, free=case.free)
    out: dict[str, object] = {
        "noise_sigma": result.noise_sigma,
        "converged": result.converged,
        "seconds": time.perf_counter() - start,
    }
    for name in case.names:
        est = result.parameters[name]
        out[name] = (est.value, est.stderr, est.ci95, est.stderr_hac, est.ci95_hac)
    return out


@dataclass(frozen=True)
class Summary:
    """Monte Carlo statistics of one free parameter of one case.

    Attributes
    ----------
    name, unit
        Parameter and reporting unit.
    n, n_unidentified
        Fits used, and fits where malinv reported the parameter not identifiable.
    bias
        Mean error (estimate - truth), reporting unit.
    std, robust_std
        Empirical standard deviation (ddof 1) and 1.4826 MAD of the errors.
    crb, ls_std
        Cramér-Rao bound std and linearised least-squares std at the truth.
    mean_stderr, mean_stderr_hac
        Mean reported standard errors, plain and Newey-West.
    coverage, coverage_hac
        Fraction of fits whose ``ci95`` (``ci95_hac``) holds the truth.
    max_error
        Largest absolute error over the CRB std.
    """

    name: str
    unit: str
    n: int
    n_unidentified: int
    bias: float
    std: float
    robust_std: float
    crb: float
    ls_std: float
    mean_stderr: float
    mean_stderr_hac: float
    coverage: float
    coverage_hac: float
    max_error: float

    @property
    def ratio(self) -> float:
        """Empirical std over the CRB std."""
        return self.std / self.crb

    @property
    def ratio_se(self) -> float:
        """Approximate standard error of :attr:`ratio` (Gaussian estimates)."""
        return self.ratio / math.sqrt(2 * (self.n - 1))

    @property
    def coverage_se(self) -> float:
        """Binomial standard error of a 95% coverage over ``n`` fits."""
        return math.sqrt(0.95 * 0.05 / self.n)


def _covers(interval: tuple[float, float] | None, value: float, truth: float, name: str) -> bool:
    if interval is None:
        return False
    if name == "phase":  # compare on the circle: the truth taken within pi of the estimate
        truth = value + math.remainder(truth - value, 2 * math.pi)
    return interval[0] <= truth <= interval[1]


def summarise(index: int, rows: list[dict[str, object]]) -> list[Summary]:
    """Statistics of every free parameter of case ``index`` over its fits."""
    case = CASES[index]
    truth = case.truth()
    crb, sandwich = reference_covariances(index)
    out = []
    for j, name in enumerate(case.names):
        records = [row[name] for row in rows]
        values = np.array([r[0] for r in records])
        errors = values - truth[name]
        if name == "phase":
            errors = np.array([math.remainder(e, 2 * math.pi) for e in errors])
        ok = [r for r in records if r[1] is not None]
        mad = np.median(np.abs(errors - np.median(errors)))
        out.append(
            Summary(
                name=name,
                unit=UNITS[name],
                n=len(records),
                n_unidentified=len(records) - len(ok),
                bias=float(errors.mean()),
                std=float(errors.std(ddof=1)),
                robust_std=float(1.4826 * mad),
                crb=math.sqrt(crb[j, j]),
                ls_std=math.sqrt(sandwich[j, j]),
                mean_stderr=float(np.mean([r[1] for r in ok])) if ok else math.nan,
                mean_stderr_hac=float(np.mean([r[3] for r in ok])) if ok else math.nan,
                coverage=float(np.mean([_covers(r[2], r[0], truth[name], name) for r in records])),
                coverage_hac=float(
                    np.mean([_covers(r[4], r[0], truth[name], name) for r in records])
                ),
                max_error=float(np.max(np.abs(errors)) / math.sqrt(crb[j, j])),
            )
        )
    return out


def _verdict(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


def _in(value: float, bounds: tuple[float, float]) -> bool:
    return bounds[0] <= value <= bounds[1]


def alpha_table(results: list[tuple[Case, list[Summary], dict[str, float]]]) -> list[str]:
    """The headline table: alpha against its CRB, coverage of alpha, phase and spin."""
    lines = [
        "| case | fits | std(alpha-hat) [rad] | CRB std [rad] | ratio | mean stderr / std "
        "| bias / CRB | cov. alpha | cov. phase | cov. spin | HAC cov. alpha | HAC cov. phase "
        "| HAC cov. spin | ratio 0.9-1.1 | coverage 93-97% |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|",
    ]
    for case, summaries, _ in results:
        by = {s.name: s for s in summaries}
        a = by["alpha"]
        cov = " | ".join(f"{100 * by[n].coverage:.1f}%" for n in REQUIRED)
        hac = " | ".join(f"{100 * by[n].coverage_hac:.1f}%" for n in REQUIRED)
        if case.rho:
            ratio_ok, cov_ok = "n/a (AR)", "n/a (AR)"
        else:
            ratio_ok = _verdict(_in(a.ratio, RATIO_RANGE))
            cov_ok = _verdict(all(_in(by[n].coverage, COVERAGE_RANGE) for n in REQUIRED))
        lines.append(
            f"| {case.label} | {a.n} | {a.std:.4g} | {a.crb:.4g} | {a.ratio:.3f} "
            f"+/- {a.ratio_se:.3f} | {a.mean_stderr / a.std:.3f} | {a.bias / a.crb:+.3f} | "
            f"{cov} | {hac} | {ratio_ok} | {cov_ok} |"
        )
    return lines


def parameter_table(results: list[tuple[Case, list[Summary], dict[str, float]]]) -> list[str]:
    """Every free parameter of every case."""
    lines = [
        "| case | parameter | unit | std | robust std | CRB std | LS std | std / CRB "
        "| mean stderr / std | mean HAC stderr / std | bias / std | max abs err / CRB "
        "| coverage | HAC coverage | not identifiable |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for case, summaries, _ in results:
        for s in summaries:
            lines.append(
                f"| {case.label} | {s.name} | {s.unit} | {s.std:.4g} | {s.robust_std:.4g} "
                f"| {s.crb:.4g} | {s.ls_std:.4g} | {s.ratio:.3f} | {s.mean_stderr / s.std:.3f} "
                f"| {s.mean_stderr_hac / s.std:.3f} | {s.bias / s.std:+.3f} "
                f"| {s.max_error:.1f} | {100 * s.coverage:.1f}% | {100 * s.coverage_hac:.1f}% "
                f"| {s.n_unidentified} |"
            )
    return lines


def run_table(results: list[tuple[Case, list[Summary], dict[str, float]]]) -> list[str]:
    """Noise estimate, convergence and time per case."""
    lines = [
        "| case | noise sigma mean [in] | noise sigma std [in] | not converged "
        "| mean fit time [s] | wall time [s] |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for case, _, run in results:
        lines.append(
            f"| {case.label} | {run['sigma_mean']:.5f} | {run['sigma_std']:.2g} "
            f"| {int(run['not_converged'])} | {run['fit_seconds']:.3f} | {run['wall']:.1f} |"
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
        f"sigma {SIGMA_IN} in on x and y, {args.tracks} tracks per case, seed {SEED}, "
        f"{WORKERS} workers; {os.cpu_count()} CPUs, {platform.machine()}, Python "
        f"{platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
        f"malinv {malinv.__version__}"
    )
    print(
        "fit: malinv.fit(track, free=...) with defaults (least squares, global search, no "
        "guesses); CRB = (J^T Sigma^-1 J)^-1 at the truth from nozzle_track(jacobian=True); "
        "LS std = linearised least-squares std (B J^T Sigma J B), equal to the CRB for white "
        "noise; ratio +/- its approximate standard error 1/sqrt(2(N-1)); binomial standard "
        f"error of a 95% coverage over {args.tracks} fits: "
        f"{100 * math.sqrt(0.95 * 0.05 / args.tracks):.1f}%"
    )
    print()
    results = []
    total = time.perf_counter()
    os.environ.update(SINGLE_THREAD)  # read by the spawned workers as they import numpy
    context = multiprocessing.get_context("spawn")
    with context.Pool(WORKERS) as pool:
        for index, case in enumerate(CASES):
            start = time.perf_counter()
            tasks = [(index, k) for k in range(args.tracks)]
            rows = pool.map(fit_one, tasks, chunksize=CHUNK)
            sigma = np.array([row["noise_sigma"] for row in rows])
            run = {
                "sigma_mean": float(sigma.mean()),
                "sigma_std": float(sigma.std(ddof=1)),
                "not_converged": float(sum(not row["converged"] for row in rows)),
                "fit_seconds": float(np.mean([row["seconds"] for row in rows])),
                "wall": time.perf_counter() - start,
            }
            results.append((case, summarise(index, rows), run))
            print(f"case {index + 1}/{len(CASES)} done in {run['wall']:.0f} s", file=sys.stderr)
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
    white = [(c, {s.name: s for s in ss}) for c, ss, _ in results if not c.rho]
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
