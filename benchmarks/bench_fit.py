"""Fit benchmark: malinv.fit against least squares with finite differences over solve_ivp.

Run ``python benchmarks/bench_fit.py``. On seeded noisy synthetic tracks of the
report's typical missile (0-1.2 s at 1 kHz, noise 0.02 in on x and y) it times

- ``malinv.fitting.fit`` in process, warm (one call first, so the compiled model is
  loaded), median of repeats;
- baseline A, the same job with the engine swapped: malinv's own algorithm
  (:func:`malinv.fitting.search`, then the final :func:`malinv.fitting._solve` on the full
  track) with the model integrated by ``baseline.baseline_simulate`` (numpy model,
  ``solve_ivp`` DOP853, rtol 1e-10, atol 1e-12) and scipy ``least_squares`` with a
  forward-difference Jacobian (``jac="2-point"``), one run;
- the local fit alone from the start point malinv's search found: malinv's
  ``_solve`` (exact Jacobian; median of repeats) against baseline B, scipy
  ``least_squares`` with ``jac="2-point"`` over ``baseline_simulate`` with the same
  solver settings (Levenberg-Marquardt, ``x_scale="jac"``, tolerances 1e-12, at most
  100 evaluations), one run;
- the command line ``malinv fit TRACK.csv`` as a subprocess (warm on-disk model cache),
  median wall time.

Accuracy is the distance of each estimate from a tight reference optimum, in standard
errors (those malinv reports): malinv's ``_solve`` with the exact Jacobian on an
accurate model (``h_max = 2.5e-4`` s, which agrees with a tight DOP853 solution to
~1e-12 in; see ``bench_simulate.py``), started from the true parameters. As a check
that does not lean on malinv's engine, chi^2 of the reference and of baseline A's
estimate are compared on the baseline's own model.

Targets: malinv at least 100 times faster than baseline A with estimates at least as
close to the reference; the command line at most 2 s. Failing a target is reported, not
an error: the exit status is 0 unless something breaks.
"""

from __future__ import annotations

import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import casadi
import numpy as np
import scipy
from scipy.optimize import least_squares

from baseline import baseline_simulate
from bench_simulate import malinv_command, verdict, wall_times
from malinv.fitting import (
    N_STARTS,
    _Problem,
    _solve,
    canonical,
    fit,
    noise_from_differences,
    polish,
    search,
)
from malinv.missile import load_missile
from malinv.parameters import DEFAULT_FREE, DEFAULT_VALUES
from malinv.simulate import Setup, default_times, nozzle_track
from malinv.track import Track, write_track
from malinv.units import INCH_M

MISSILE = "report-typical"
NOISE_IN = 0.02
# (label, alpha rad, phase rad, spin rev/s, noise seed)
CASES = (
    ("3 mrad, 5.3 rps", 0.003, 0.7, 5.3, 20240),
    ("1 mrad, 15 rps", 0.001, 0.7, 15.0, 20241),
)
LOSS = "linear"
# Baseline B's solver settings: those of malinv's final fit (_solve on the full track).
LOCAL_TOL = 1e-12
LOCAL_MAX_NFEV = 100
REFERENCE_H_MAX_S = 2.5e-4
AGREE_STDERR = 0.1
SPEEDUP_TARGET = 100.0
CLI_TARGET_S = 2.0
MALINV_REPEATS, CLI_REPEATS = 5, 5


class CountingEngine:
    """``baseline_simulate`` in the engine interface of :class:`malinv.fitting._Problem`.

    Returns ``(xy (n, 2) m, None)``; ``h_max`` is accepted and ignored (``solve_ivp``
    chooses its own steps); there are no sensitivities (``jacobian`` must be False).
    Counts its calls in ``calls``.
    """

    def __init__(self) -> None:
        self.calls = 0

    def __call__(
        self,
        setup: Setup,
        alpha: float,
        phase: float,
        spin: float,
        t_s: np.ndarray,
        ignition_time: float = 0.0,
        thrust_scale: float = 1.0,
        jacobian: bool = False,
        h_max: float | None = None,
    ) -> tuple[np.ndarray, None]:
        if jacobian:
            raise ValueError("the baseline engine has no sensitivities")
        self.calls += 1
        x, y = baseline_simulate(setup, alpha, phase, spin, t_s, ignition_time, thrust_scale)
        return np.stack([x, y], axis=1), None


@dataclass(frozen=True)
class Case:
    """A synthetic firing: its label, true parameters, setup and noisy track."""

    label: str
    truth: dict[str, float]
    setup: Setup
    track: Track


def make_case(label: str, alpha: float, phase: float, spin: float, seed: int) -> Case:
    """Simulate the firing with malinv and add seeded white noise of ``NOISE_IN``."""
    setup = Setup(load_missile(MISSILE))
    t = default_times()
    xy, _ = nozzle_track(setup, alpha, phase, spin, t)
    noise = NOISE_IN * INCH_M * np.random.default_rng(seed).standard_normal(xy.shape)
    noisy = xy + noise
    track = Track(t, noisy[:, 0], noisy[:, 1], "in")
    return Case(label, {"alpha": alpha, "phase": phase, "spin": spin}, setup, track)


def make_problem(
    case: Case,
    engine: Callable[..., tuple[np.ndarray, np.ndarray | None]] = nozzle_track,
    exact_jacobian: bool = True,
    h_max: float | None = None,
) -> _Problem:
    """The default-free (alpha, phase, spin) least-squares problem, as ``fit()`` builds it."""
    tr = case.track
    return _Problem(
        case.setup,
        tr.t,
        tr.x,
        tr.y,
        list(DEFAULT_FREE),
        dict(DEFAULT_VALUES),
        h_max,
        engine,
        exact_jacobian=exact_jacobian,
    )


def noise_scales(case: Case) -> tuple[float, float]:
    """Difference-based noise sigma (m) and robust-loss scale, as ``fit()`` sets them."""
    sigma_d = noise_from_differences(np.stack([case.track.x, case.track.y], axis=1))
    return sigma_d, 2.0 * max(sigma_d, 1e-12)


def estimates(problem: _Problem, vector: np.ndarray) -> dict[str, float]:
    """alpha, phase, spin of a solver vector, canonical (alpha >= 0, phase in (-pi, pi])."""
    values = canonical(problem.full(vector))
    return {name: values[name] for name in DEFAULT_FREE}


@dataclass(frozen=True)
class Run:
    """One method on one case: wall time (s), estimates, baseline model runs (or None)."""

    method: str
    seconds: float | None
    values: dict[str, float]
    model_runs: int | None = None


def run_baseline_a(case: Case) -> tuple[Run, dict[str, float]]:
    """malinv's search and final fit with the engine swapped; also the search's start."""
    engine = CountingEngine()
    problem = make_problem(case, engine, exact_jacobian=False)
    sigma_d, f_scale = noise_scales(case)
    begin = time.perf_counter()
    fits, coarse, _ = search(problem, LOSS, f_scale, N_STARTS, sigma_d)
    final = polish(problem, coarse, fits, LOSS, f_scale)
    seconds = time.perf_counter() - begin
    method = "baseline A: search + fit, FD over solve_ivp"
    return Run(method, seconds, estimates(problem, final.x), engine.calls), coarse.full(fits[0].x)


def run_baseline_b(case: Case, start: dict[str, float]) -> Run:
    """Plain scipy ``least_squares``, ``jac="2-point"``, over ``baseline_simulate``."""
    tr = case.track
    calls = 0

    def residual(v: np.ndarray) -> np.ndarray:
        nonlocal calls
        calls += 1
        x, y = baseline_simulate(case.setup, v[0], v[1], v[2], tr.t)
        return np.concatenate([x - tr.x, y - tr.y])

    x0 = np.array([start[name] for name in DEFAULT_FREE])
    begin = time.perf_counter()
    sol = least_squares(
        residual,
        x0,
        jac="2-point",
        method="lm",
        x_scale="jac",
        xtol=LOCAL_TOL,
        ftol=LOCAL_TOL,
        gtol=LOCAL_TOL,
        max_nfev=LOCAL_MAX_NFEV,
    )
    seconds = time.perf_counter() - begin
    values = canonical(dict(DEFAULT_VALUES, **dict(zip(DEFAULT_FREE, sol.x, strict=True))))
    return Run(
        "baseline B: local fit, FD over solve_ivp",
        seconds,
        {name: values[name] for name in DEFAULT_FREE},
        calls,
    )


def run_malinv_local(case: Case, start: dict[str, float]) -> Run:
    """malinv's final ``_solve`` (exact Jacobian) from ``start``, median of repeats."""
    _, f_scale = noise_scales(case)
    times, values = [], {}
    for _ in range(MALINV_REPEATS):
        problem = make_problem(case)  # fresh: no cached evaluation from the last repeat
        begin = time.perf_counter()
        sol = _solve(problem, start, LOSS, f_scale)
        times.append(time.perf_counter() - begin)
        values = estimates(problem, sol.x)
    return Run("malinv local fit (_solve)", statistics.median(times), values)


def run_reference(case: Case) -> Run:
    """The tight reference optimum: exact Jacobian, ``h_max = REFERENCE_H_MAX_S``.

    Started from the true parameters, not from malinv's estimate: from there the
    solver would stop at once (its gradient test already holds) and the reference
    would be malinv's answer by construction.
    """
    problem = make_problem(case, h_max=REFERENCE_H_MAX_S)
    start = dict(DEFAULT_VALUES, **case.truth)
    sol = _solve(problem, start, LOSS, noise_scales(case)[1])
    return Run(
        f"reference (malinv, h_max {REFERENCE_H_MAX_S:g} s)", None, estimates(problem, sol.x)
    )


def baseline_chi2(case: Case, values: dict[str, float], sigma_m: float) -> float:
    """Sum of squared residuals over ``sigma_m**2`` on the baseline's own model."""
    tr = case.track
    x, y = baseline_simulate(case.setup, values["alpha"], values["phase"], values["spin"], tr.t)
    residual = np.concatenate([x - tr.x, y - tr.y])
    return float(residual @ residual) / sigma_m**2


@dataclass(frozen=True)
class Summary:
    """What a case's table leaves out.

    Attributes
    ----------
    stderr
        malinv's standard errors of alpha, phase, spin.
    worst
        Largest distance of a timed method's estimate from the reference, stderr.
    chi2_gap
        chi^2 of the reference minus that of baseline A's estimate, both on the
        baseline's model (negative: the reference fits the baseline's model better
        than the baseline's own answer does).
    """

    stderr: dict[str, float]
    worst: float
    chi2_gap: float


def deltas(values: dict[str, float], ref: dict[str, float], se: dict[str, float]) -> np.ndarray:
    """|values - ref| per parameter (alpha, phase, spin), in standard errors."""
    out = []
    for name in DEFAULT_FREE:
        diff = values[name] - ref[name]
        if name == "phase":
            diff = math.remainder(diff, 2.0 * math.pi)
        out.append(abs(diff) / se[name])
    return np.array(out)


def time_cli(track: Track, repeats: int) -> tuple[float, float]:
    """Wall time of ``malinv fit TRACK.csv`` as a subprocess: (first run, median of rest)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = write_track(Path(tmp) / "track.csv", track.t, track.x, track.y, "in")
        cmd = [*malinv_command(), "fit", str(path)]

        def once() -> None:
            subprocess.run(cmd, check=True, capture_output=True)

        first = wall_times(once, 1)[0]  # warms the on-disk model cache if it was cold
        return first, statistics.median(wall_times(once, repeats))


def bench_case(case: Case) -> Summary:
    """Run all methods on one case, print its table rows and return the rest."""
    result = fit(case.track)  # warm: the compiled model is loaded by the first call
    malinv_s = statistics.median(wall_times(lambda: fit(case.track), MALINV_REPEATS))
    se = {name: result.parameters[name].stderr for name in DEFAULT_FREE}
    malinv_run = Run(
        "malinv fit (search + fit)", malinv_s, {n: result.value(n) for n in DEFAULT_FREE}
    )
    base_a, start = run_baseline_a(case)
    local = run_malinv_local(case, start)
    base_b = run_baseline_b(case, start)
    reference = run_reference(case)
    truth = Run("truth", None, case.truth)
    runs = [truth, reference, malinv_run, base_a, local, base_b]
    # baseline -> the malinv run it is compared with
    pairs = {base_a.method: malinv_run, base_b.method: local}
    worst = 0.0
    for run in runs:
        d_ref = deltas(run.values, reference.values, se)
        d_true = deltas(run.values, case.truth, se)
        if run.seconds is not None:
            worst = max(worst, float(d_ref.max()))
        mine = pairs.get(run.method)
        ratio = speed = accuracy = "-"
        if mine is not None and run.seconds is not None and mine.seconds is not None:
            r = run.seconds / mine.seconds
            closer = deltas(mine.values, reference.values, se).max() <= d_ref.max()
            ratio, speed, accuracy = f"{r:.0f}", verdict(r >= SPEEDUP_TARGET), verdict(closer)
        seconds = "-" if run.seconds is None else f"{run.seconds:.3g}"
        runs_text = "-" if run.model_runs is None else str(run.model_runs)
        v = run.values
        print(
            f"| {case.label} | {run.method} | {seconds} | {ratio} | {runs_text} "
            f"| {v['alpha']:.8g} | {v['phase']:.8g} | {v['spin']:.8g} "
            f"| {' / '.join(f'{d:.1e}' for d in d_ref)} | {d_true.max():.2f} "
            f"| {speed} | {accuracy} |"
        )
    sigma_m = result.noise_sigma * case.track.length_factor
    gap = baseline_chi2(case, reference.values, sigma_m) - baseline_chi2(
        case, base_a.values, sigma_m
    )
    return Summary(se, worst, gap)


def main() -> int:
    """Run the benchmark and print its tables."""
    cases = [make_case(*spec) for spec in CASES]
    t = cases[0].track.t
    print("# Fit benchmark")
    print(
        f"missile {MISSILE}, {t[0]:g}-{t[-1]:g} s at 1 kHz ({t.size} samples), white noise "
        f"{NOISE_IN:g} in on x and y (seeded); free alpha, phase, spin; {os.cpu_count()} CPUs, "
        f"{platform.machine()}, Python {platform.python_version()}, numpy {np.__version__}, "
        f"scipy {scipy.__version__}, casadi {casadi.__version__}"
    )
    print(
        f"malinv: fit() warm, median of {MALINV_REPEATS}; local fit: _solve from the start "
        f"malinv's search found, median of {MALINV_REPEATS}. Baselines (one run): numpy model + "
        "solve_ivp DOP853 (rtol 1e-10, atol 1e-12), least_squares jac='2-point'; A runs "
        "malinv's search() and polish() on it, B least_squares alone (lm, x_scale='jac', "
        f"tol {LOCAL_TOL:g}) from the same start as malinv's local fit."
    )
    print(
        "Deltas: |estimate - reference| per parameter (alpha / phase / spin) and the largest "
        "|estimate - truth|, in units of malinv's standard errors; 'accuracy' on a baseline "
        "row: malinv's estimate at least as close to the reference."
    )
    cold_start = time.perf_counter()
    fit(cases[0].track)
    cold_s = time.perf_counter() - cold_start
    print(f"first malinv fit in this process (loads the compiled model): {cold_s:.3f} s")
    print()

    print(
        "| case | method | time [s] | ratio | baseline model runs | alpha [rad] | phase [rad] "
        "| spin [rev/s] | delta ref [stderr] | delta truth [stderr] | speed >= 100x "
        "| accuracy |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|---|---:|---|---|")
    summaries = [(case, bench_case(case)) for case in cases]
    print()

    for case, summary in summaries:
        ses = ", ".join(f"{name} {summary.stderr[name]:.3g}" for name in DEFAULT_FREE)
        print(
            f"- {case.label}: stderr {ses}; every method within {summary.worst:.1e} stderr of "
            f"the reference: {verdict(summary.worst < AGREE_STDERR)} (< {AGREE_STDERR:g}); on "
            f"the baseline's own model chi2(reference) - chi2(baseline A) = "
            f"{summary.chi2_gap:.2g}"
        )
    print()

    first, cli = time_cli(cases[0].track, CLI_REPEATS)
    print(
        f"Command line `malinv fit TRACK.csv` ({cases[0].label} track; subprocess wall time, "
        f"warm cache): median {cli:.2f} s of {CLI_REPEATS} (first run {first:.2f} s): "
        f"{verdict(cli <= CLI_TARGET_S)} (<= {CLI_TARGET_S:g} s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
