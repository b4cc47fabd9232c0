"""Consistency of the unscented Kalman filter (``malinv.filter``), by Monte Carlo.

Run ``python benchmarks/study_filter.py [--logs N] [--no-doc]``. For each case, ``N``
(default 60) noisy logs of the report's typical missile (0-1.2 s at 1 kHz, camera
0.02 in) go through the default :func:`malinv.filter` (two passes, no guesses) and the
default :func:`malinv.fit`, on 2 worker processes; every draw comes from
``numpy.random.default_rng([SEED, case, log])``. Per case it reports

- the mean NEES of (alpha, phase, spin): ``e^T C^-1 e`` with ``e`` the filter's error
  and ``C`` its covariance, against the chi-square 95% band of a mean of ``N`` draws
  with 3 degrees of freedom;
- the fraction of runs whose mean NIS lies inside its own 95% band, and the mean of
  the runs' mean NIS;
- covariance failures (a ``ComputationError``);
- the largest ``|filter - fit| / fit stderr`` over the runs and parameters, and the
  range of the filter's sd over the fit's stderr.

Requirements: mean NEES inside its band, at least 90% of the runs' mean NIS inside
theirs, no failure, filter minus fit within 0.2 fit standard errors and the sd
ratio within 0.9-1.1 (over 95% of the runs and parameters; the worst are shown). A
failed requirement is reported, not an error. The table goes into ``docs/filter.md``
(block ``study_filter``) unless ``--no-doc``.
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
from pathlib import Path

import numpy as np

from docblock import replace_block

SEED = 20261215
N_LOGS = 60
WORKERS = 2
NAMES = ("alpha", "phase", "spin")
DOC = Path(__file__).parents[1] / "docs" / "filter.md"
SINGLE_THREAD = {n: "1" for n in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}


@dataclass(frozen=True)
class Case:
    """A case: the truth, and a load cell (thrust noise, fraction of peak) or none."""

    label: str
    alpha: float
    phase: float
    spin: float
    thrust_scale: float = 1.0
    thrust_noise: float | None = None


CASES = (
    Case("1 mrad, 0 rev/s", 1e-3, 0.4, 0.0),
    Case("2 mrad, 2 rev/s, phase -1", 2e-3, -1.0, 2.0),
    Case("3 mrad, 5.3 rev/s, phase 0.7", 3e-3, 0.7, 5.3),
    Case("2 mrad, 15 rev/s, phase 2.4", 2e-3, 2.4, 15.0),
    Case("3 mrad, 30 rev/s, phase 0.7", 3e-3, 0.7, 30.0),
    Case("3 mrad, -10 rev/s, phase -2.5", 3e-3, -2.5, -10.0),
    Case("3 mrad, 5.3 rev/s, motor 5% hot, load cell 1.5%", 3e-3, 0.7, 5.3, 1.05, 0.015),
)


def _chi2_band(k: int, m: int) -> tuple[float, float]:
    """95% band of the mean of m chi-square(k) draws (Wilson-Hilferty)."""
    dof = k * m
    c = 2.0 / (9.0 * dof)
    z = 1.959963984540054
    return tuple(dof * (1 - c + s * z * math.sqrt(c)) ** 3 / m for s in (-1.0, 1.0))


def one(args: tuple[int, int]) -> dict:
    """Filter and fit one log; the errors and ratios."""
    import malinv
    from malinv.errors import ComputationError

    ci, li = args
    case = CASES[ci]
    rng = np.random.default_rng([SEED, ci, li])
    run = malinv.simulate("report-typical", case.alpha, case.phase, case.spin,
                          thrust_scale=case.thrust_scale)  # fmt: skip
    log = run.to_track(0.02, rng, thrust_noise=case.thrust_noise)
    started = time.perf_counter()
    try:
        r = malinv.filter(log)
    except ComputationError as exc:
        return {"failed": str(exc)}
    seconds = time.perf_counter() - started
    f = malinv.fit(log)
    truth = {"alpha": case.alpha, "phase": case.phase, "spin": case.spin}
    e = np.array([r.value(n) - truth[n] for n in NAMES])
    e[1] = math.remainder(e[1], 2 * math.pi)
    cov = np.array([[r.covariance[a, b] for b in NAMES] for a in NAMES])
    n_updates = int(np.sum(~np.isnan(r.history.nis)))
    lo, hi = r.nis_band
    return {
        "nees": float(e @ np.linalg.solve(cov, e)),
        "nis": r.mean_nis,
        "nis_inside": lo <= r.mean_nis <= hi,
        "updates": n_updates,
        "diff": [abs(r.value(n) - f.value(n)) / f.parameters[n].stderr for n in NAMES],
        "ratio": [r.parameters[n].stderr / f.parameters[n].stderr for n in NAMES],
        "seconds": seconds,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", type=int, default=N_LOGS)
    parser.add_argument("--no-doc", action="store_true")
    args = parser.parse_args(argv)
    os.environ.update(SINGLE_THREAD)
    import malinv

    n = args.logs
    started = time.perf_counter()
    jobs = [(ci, li) for ci in range(len(CASES)) for li in range(n)]
    with multiprocessing.get_context("spawn").Pool(WORKERS) as pool:
        results = pool.map(one, jobs, chunksize=5)
    lo, hi = _chi2_band(len(NAMES), n)
    lines = [
        f"malinv {malinv.__version__}, Python {platform.python_version()}, numpy "
        f"{np.__version__}; {n} logs per case, 0-1.2 s at 1 kHz, camera 0.02 in; seed {SEED}",
        f"mean NEES of (alpha, phase, spin): 95% band for {n} runs {lo:.2f}-{hi:.2f}; "
        "'filter - fit': the 95th percentile over runs and parameters (the worst in "
        "brackets); 'sd / stderr': the central 95% (the extremes in brackets)",
        "",
        "| case | mean NEES | runs' mean NIS in band | mean NIS | failures | filter - fit [fit se] "
        "| filter sd / fit stderr | filter [ms] | pass |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    verdicts = []
    for ci, case in enumerate(CASES):
        rows = results[ci * n : (ci + 1) * n]
        ok = [r for r in rows if "failed" not in r]
        failures = len(rows) - len(ok)
        nees = float(np.mean([r["nees"] for r in ok]))
        inside = float(np.mean([r["nis_inside"] for r in ok]))
        nis = float(np.mean([r["nis"] for r in ok]))
        diff = np.array([r["diff"] for r in ok])
        ratio = np.array([r["ratio"] for r in ok])
        d95 = float(np.percentile(diff, 95))
        r_lo, r_hi = (float(np.percentile(ratio, q)) for q in (2.5, 97.5))
        ms = 1e3 * float(np.median([r["seconds"] for r in ok]))
        good = (
            lo <= nees <= hi and inside >= 0.9 and failures == 0 and d95 <= 0.2
            and r_lo >= 0.9 and r_hi <= 1.1
        )  # fmt: skip
        verdicts.append(good)
        lines.append(
            f"| {case.label} | {nees:.2f} | {100 * inside:.0f}% | {nis:.3f} | {failures} | "
            f"{d95:.3f} ({diff.max():.3f}) | {r_lo:.3f}-{r_hi:.3f} ({ratio.min():.3f}-"
            f"{ratio.max():.3f}) | {ms:.0f} | {'PASS' if good else 'FAIL'} |"
        )
    lines += ["", f"{sum(verdicts)} of {len(CASES)} cases pass; wall time "
              f"{time.perf_counter() - started:.0f} s on {WORKERS} processes"]  # fmt: skip
    text = "\n".join(lines)
    print(text)
    if not args.no_doc:
        replace_block(DOC, "study_filter", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
