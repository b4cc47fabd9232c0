"""Fit benchmark: malinv.fit against plain scipy least squares over solve_ivp.

Run ``python benchmarks/bench_fit.py [--no-doc]``. On seeded noisy synthetic tracks
of the report's typical missile (0-1.2 s at 1 kHz, noise 0.02 in on x and y) it times,
in one run:

- ``malinv.fit`` in process with no guess (the global search, the local fit, the
  uncertainty, detection and goodness of fit), warm, median of repeats;
- the baseline: scipy ``least_squares`` (Levenberg-Marquardt, forward-difference
  Jacobian, ``x_scale="jac"``, tolerances 1e-10) over ``baseline.baseline_simulate``
  (the same equations in numpy, ``solve_ivp`` DOP853, rtol 1e-10, atol 1e-12),
  started *near the truth* (each parameter off by 0.1%): the local job alone, which
  the baseline cannot do without being handed a start;
- the same fit on tracks with AR(1) camera noise (the same marginal sd) against the
  white track's fit;
- the physical limit: the cost of one model pass with sensitivities (and without),
  and the passes a local fit from the truth needs, against the no-guess fit;
- the command line ``malinv fit TRACK.csv`` as a subprocess (warm model cache),
  median wall time; and where the in-process time goes.

Each in-process figure is measured twice (``busy.py``): on the machine as it is, and
with a CPU burner process beside it; the ratios are within one mode.

The fits are the balanced ones (``fixed={"unbalance": 0}``, ``--fix unbalance=0``), the
baseline's model; ``bench_fit_unbalance.py`` times the default fit, the unbalance free,
against them.

Targets: the no-guess fit at least 100 times faster than the baseline with a busy core
(aim 300), with estimates within 0.1 standard errors of the baseline's; an AR(1) track
at most 2 times the white one's time; the command line at most 1 s (aim 0.5 s). A
missed target is reported, not an error.

The table is printed and written into ``docs/benchmarks.md`` between its
``bench_fit`` markers.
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
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from baseline import baseline_simulate
from busy import MODES, each_mode
from docblock import replace_block
from malinv import Track, fit, load_missile, simulate
from malinv.dynamics.simulation import Setup
from malinv.estimation import lsq, scan
from malinv.estimation.fitting import local_fit
from malinv.estimation.problem import TrackProblem
from malinv.io.track import write_track

NOISE_IN = 0.02
CASES = [
    ("3 mrad, 5.3 rev/s", 3e-3, 0.7, 5.3, 1),
    ("2 mrad, 0 rev/s", 2e-3, -1.0, 0.0, 3),
]
REPEATS = 5
CLI_REPEATS = 5
SPEED_TARGET, SPEED_AIM = 100.0, 300.0
CLI_TARGET_S, CLI_AIM_S = 1.0, 0.5
AGREE_STDERR = 0.1
AR1_RHOS = (0.5, 0.9)
AR1_TARGET = 2.0
PASS_REPEATS = 15
BALANCED = {"unbalance": 0}
DOC = Path(__file__).parents[1] / "docs" / "benchmarks.md"


def baseline_fit(track, setup: Setup, truth: dict) -> tuple[float, np.ndarray]:
    """scipy least squares, forward differences over solve_ivp, from near the truth."""
    names = ("alpha", "phase", "spin")
    x0 = np.array([truth[n] * 1.001 if truth[n] else 1e-3 for n in names])

    def residual(v: np.ndarray) -> np.ndarray:
        x, y = baseline_simulate(setup, v[0], v[1], v[2], track.t)
        return np.concatenate([x - track.x, y - track.y])

    begin = time.perf_counter()
    sol = least_squares(
        residual, x0, jac="2-point", method="lm", x_scale="jac", xtol=1e-10, ftol=1e-10,
        gtol=1e-10,
    )  # fmt: skip
    seconds = time.perf_counter() - begin
    x = sol.x.copy()
    if x[0] < 0:
        x[0], x[1] = -x[0], x[1] + math.pi
    x[1] = math.remainder(x[1], 2 * math.pi)
    return seconds, x


def malinv_fit(track) -> tuple[float, object]:
    fit(track, fixed=BALANCED)  # warm
    times = []
    result = None
    for _ in range(REPEATS):
        begin = time.perf_counter()
        result = fit(track, fixed=BALANCED)
        times.append(time.perf_counter() - begin)
    return statistics.median(times), result


def breakdown(track) -> dict[str, float]:
    """Where a no-guess fit's time goes: the search's scans, the local fits, the rest."""
    spent = {"scan": 0.0, "local fits": 0.0}
    scan_profile = scan.Scanner.profile
    solve = lsq.solve

    def timed(key, fn):
        def wrapper(*args, **kwargs):
            begin = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[key] += time.perf_counter() - begin

        return wrapper

    scan.Scanner.profile = timed("scan", scan_profile)
    lsq.solve = timed("local fits", solve)
    try:
        begin = time.perf_counter()
        for _ in range(REPEATS):
            fit(track, fixed=BALANCED)
        total = (time.perf_counter() - begin) / REPEATS
    finally:
        scan.Scanner.profile = scan_profile
        lsq.solve = solve
    out = {k: v / REPEATS for k, v in spent.items()}
    out["uncertainty, detection, goodness, result"] = total - sum(out.values())
    out["total"] = total
    return out


def cli_times(track) -> tuple[float, float, float]:
    """``malinv fit`` wall time (median), and ``malinv --version`` (the interpreter and
    the CLI's import), both as subprocesses."""
    with tempfile.TemporaryDirectory() as tmp:
        path = write_track(Path(tmp) / "track.csv", track.t, track.x, track.y, "in")
        exe = [sys.executable, "-m", "malinv.cli"]

        def wall(args) -> float:
            begin = time.perf_counter()
            subprocess.run([*exe, *args], check=True, capture_output=True)
            return time.perf_counter() - begin

        wall(["fit", str(path), "--fix", "unbalance=0"])
        fits = [wall(["fit", str(path), "--fix", "unbalance=0"]) for _ in range(CLI_REPEATS)]
        bare = [wall(["--version"]) for _ in range(CLI_REPEATS)]
        imports = [
            wall(["cache", "info"]) for _ in range(CLI_REPEATS)
        ]  # numpy and casadi, no model and no fit
        return statistics.median(fits), statistics.median(bare), statistics.median(imports)


def ar1_track(run, rho: float, seed: int) -> Track:
    """The run's track with stationary AR(1) noise of marginal sd NOISE_IN on x and y."""
    from scipy.signal import lfilter

    clean = run.to_track(0.0)
    e = np.random.default_rng(seed).normal(0.0, NOISE_IN * 0.0254, (2, len(clean.t)))
    for j in range(2):
        e[j, 1:], _ = lfilter([math.sqrt(1 - rho**2)], [1.0, -rho], e[j, 1:], zi=[rho * e[j, 0]])
    return Track(clean.t.copy(), clean.x + e[0], clean.y + e[1], "in")


def physical_limit(track, truth: dict) -> dict[str, float]:
    """One model pass with and without sensitivities (best of PASS_REPEATS) at the
    truth, and the passes a local fit from the truth needs (counted)."""
    setup = Setup(load_missile("report-typical"))
    free = ["alpha", "phase", "spin"]
    problem = TrackProblem(setup, track.t, track.x, track.y, free, _values(track, truth))
    x = problem.vector(problem.values)

    def best(fn) -> float:
        fn()
        times = []
        for _ in range(PASS_REPEATS):
            begin = time.perf_counter()
            fn()
            times.append(time.perf_counter() - begin)
        return min(times)

    counts = {"residual": 0, "jacobian": 0}
    res, jac = TrackProblem.residual, TrackProblem.residual_and_jacobian

    def counted(key, fn):
        def wrapper(self, *args):
            counts[key] += 1
            return fn(self, *args)

        return wrapper

    TrackProblem.residual = counted("residual", res)
    TrackProblem.residual_and_jacobian = counted("jacobian", jac)
    try:
        local_fit(track, truth, fixed=BALANCED)
        local = dict(counts)
        counts.update(residual=0, jacobian=0)
        fit(track, fixed=BALANCED)
        full = dict(counts)
    finally:
        TrackProblem.residual, TrackProblem.residual_and_jacobian = res, jac
    return {
        "jacobian_s": best(lambda: problem.residual_and_jacobian(x)),
        "residual_s": best(lambda: problem.residual(x)),
        "local_jacobians": local["jacobian"], "local_residuals": local["residual"],
        "fit_jacobians": full["jacobian"], "fit_residuals": full["residual"],
    }  # fmt: skip


def _values(track, truth: dict) -> dict[str, float]:
    from malinv.estimation.problem import resolve_parameters

    _, values = resolve_parameters(track, (), None, load_missile("report-typical").unbalance)
    values.update(truth)
    return values


def measure(mode: str, setup: Setup) -> dict:
    """Every in-process figure of the benchmark, on the machine in ``mode``."""
    out: dict = {"cases": [], "ar1": []}
    first = None
    for label, alpha, phase, spin, seed in CASES:
        truth = {"alpha": alpha, "phase": phase, "spin": spin}
        run = simulate("report-typical", alpha, phase, spin)
        track = run.to_track(NOISE_IN, seed)
        seconds, result = malinv_fit(track)
        base_s, base_x = baseline_fit(track, setup, truth)
        diff = max(
            abs(math.remainder(result.value(n) - base_x[k], 2 * math.pi) if n == "phase"
                else result.value(n) - base_x[k]) / result.parameters[n].stderr
            for k, n in enumerate(("alpha", "phase", "spin"))
        )  # fmt: skip
        out["cases"].append((label, seconds, base_s, diff))
        print(f"{mode}: {label}: {1e3 * seconds:.1f} ms, baseline {base_s:.2f} s", file=sys.stderr)
        if first is None:
            first = (run, track, truth, seconds)
    run, track, truth, white_s = first
    for rho in AR1_RHOS:
        seconds, result = malinv_fit(ar1_track(run, rho, 11))
        out["ar1"].append((rho, seconds, white_s, result.value("alpha")))
    out["limit"] = physical_limit(track, truth)
    out["white_s"] = white_s
    out["parts"] = breakdown(track)
    return out


def main(argv: list[str] | None = None) -> int:
    write_doc = "--no-doc" not in (argv if argv is not None else sys.argv[1:])
    setup = Setup(load_missile("report-typical"))
    found, note = each_mode(lambda mode: measure(mode, setup))
    rows = [
        "| case | machine | malinv no-guess fit [ms] | baseline from near the truth [s] | "
        "ratio | target >= 100 busy (aim 300) | max difference [stderr] |",
        "|---|---|---:|---:|---:|---|---:|",
    ]
    for k, (label, *_rest) in enumerate(CASES):
        for mode in MODES:
            _, seconds, base_s, diff = found[mode]["cases"][k]
            ratio = base_s / seconds
            target = SPEED_TARGET if mode == "busy" else 0.0
            verdict = "PASS" if ratio >= target and diff <= AGREE_STDERR else "FAIL"
            verdict += " (aim met)" if ratio >= SPEED_AIM else ""
            rows.append(
                f"| {label} | {mode} | {1e3 * seconds:.1f} | {base_s:.2f} | {ratio:.0f} | "
                f"{verdict} | {diff:.3f} |"
            )
    ar1 = [
        "| camera noise | machine | fit [ms] | white track's fit [ms] | ratio | target <= 2 |",
        "|---|---|---:|---:|---:|---|",
    ]
    for k, rho in enumerate(AR1_RHOS):
        for mode in MODES:
            _, seconds, white_s, _ = found[mode]["ar1"][k]
            ratio = seconds / white_s
            ar1.append(
                f"| AR(1), lag-1 correlation {rho:g} | {mode} | {1e3 * seconds:.1f} | "
                f"{1e3 * white_s:.1f} | {ratio:.2f} | "
                f"{'PASS' if ratio <= AR1_TARGET else 'FAIL'} |"
            )
    limit = [
        "| machine | pass with sensitivities [ms] | plain pass [ms] | local fit from the truth "
        "[passes with / without] | its floor [ms] | no-guess fit [passes with / without] | "
        "no-guess fit [ms] | fit / floor |",
        "|---|---:|---:|---|---:|---|---:|---:|",
    ]
    for mode in MODES:
        lim, white_s = found[mode]["limit"], found[mode]["white_s"]
        floor = (
            lim["local_jacobians"] * lim["jacobian_s"] + lim["local_residuals"] * lim["residual_s"]
        )
        limit.append(
            f"| {mode} | {1e3 * lim['jacobian_s']:.2f} | {1e3 * lim['residual_s']:.2f} | "
            f"{lim['local_jacobians']} / {lim['local_residuals']} | {1e3 * floor:.1f} | "
            f"{lim['fit_jacobians']} / {lim['fit_residuals']} | {1e3 * white_s:.1f} | "
            f"{white_s / floor:.1f} |"
        )
    parts = found["quiet"]["parts"]
    cli_fit, cli_bare, cli_import = cli_times(
        simulate("report-typical", *CASES[0][1:4]).to_track(NOISE_IN, CASES[0][4])
    )
    import casadi
    import scipy

    import malinv

    lines = [
        f"malinv {malinv.__version__}, Python {platform.python_version()}, numpy "
        f"{np.__version__}, scipy {scipy.__version__}, casadi {casadi.__version__}, "
        f"{os.cpu_count()} CPUs; tracks 0-1.2 s at 1 kHz, noise {NOISE_IN} in; malinv "
        f"median of {REPEATS} warm runs, baseline one run; {note}",
        "",
        *rows,
        "",
        "Correlated camera noise (the first case's track with AR(1) noise of the same "
        "marginal sd), against the white track's fit in the same mode:",
        "",
        *ar1,
        "",
        "The physical limit (first case): a local fit from the truth needs the passes "
        "below, a pass with sensitivities costing what is shown (best of "
        f"{PASS_REPEATS}); the no-guess fit's passes include the search's coarse ones "
        "(about 1e-7 of the track, cheaper):",
        "",
        *limit,
        "",
        f"Where the no-guess fit's time goes (first case, quiet, {1e3 * parts['total']:.1f} ms):",
        "",
        "| part | ms |",
        "|---|---:|",
        *(f"| {k} | {1e3 * v:.1f} |" for k, v in parts.items() if k != "total"),
        "",
        f"Command line `malinv fit TRACK.csv` (subprocess, warm cache, quiet): median "
        f"{cli_fit:.2f} s of {CLI_REPEATS}: "
        f"{'PASS' if cli_fit <= CLI_TARGET_S else 'FAIL'} (<= {CLI_TARGET_S:g} s"
        f"{', aim met' if cli_fit <= CLI_AIM_S else ''}); of which the interpreter and "
        f"`malinv --version` {cli_bare:.2f} s, and importing numpy and casadi "
        f"(`malinv cache info`) {cli_import:.2f} s.",
    ]
    text = "\n".join(lines)
    print(text)
    if write_doc:
        replace_block(DOC, "bench_fit", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
