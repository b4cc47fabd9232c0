"""Forward-model benchmark: malinv.simulate against scipy's DOP853 on the same model.

Run ``python benchmarks/bench_simulate.py``. On the report's typical missile, 0-1.2 s
at 1 kHz, it times

- ``malinv.simulate`` warm (the compiled model already loaded), best of repeats;
- the numpy baseline (``baseline.baseline_simulate``: ``solve_ivp`` DOP853, one
  adaptive integration, rtol 1e-10, atol 1e-12), best of repeats, in the same run;
- the command line ``malinv simulate`` as a subprocess (warm on-disk model cache),
  median wall time.

Accuracy is the largest nozzle-position error (in) against a tight reference: the
baseline integrated piecewise between the thrust and mass knots at rtol 1e-13,
atol 1e-15. malinv at ``h_max = 2.5e-4`` s is a cross-check of the reference.

Targets: malinv at least 100 times faster than the baseline at equal or better
accuracy; the command line under 1 s. Failing a target is reported, not an error: the
exit status is 0 unless something breaks.
"""

from __future__ import annotations

import os
import platform
import shutil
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

import malinv
from baseline import baseline_simulate
from docblock import replace_block
from malinv.dynamics.integrator import StepControl
from malinv.dynamics.simulation import Setup, default_times
from malinv.units import INCH_M

MISSILE = "report-typical"
# (label, alpha rad, phase rad, spin rev/s)
CASES = (
    ("3 mrad, 5 rps, phase 0", 0.003, 0.0, 5.0),
    ("2 mrad, 15 rps, phase 1.2", 0.002, 1.2, 15.0),
)
BASELINE_RTOL = 1e-10
# atol: the state is a unit quaternion and rates up to ~100 rad/s, so rtol sets the steps on
# all but the small lateral quaternion components q_x, q_y, which carry the track
# (X = 2 L (q_x q_z + q_w q_y)). An error of 1e-12 in them is 2 L 1e-12 = 7e-12 m (3e-10 in)
# on the track, under the ~1e-8 in that rtol = 1e-10 leaves. Measured: atol 1e-14 gives the
# same time and error within a factor 3; atol 1e-9 halves the time but is 50-1000x less accurate.
BASELINE_ATOL = 1e-12
REFERENCE_RTOL, REFERENCE_ATOL = 1e-13, 1e-15
CROSS_CHECK_H_MAX_S = 2.5e-4
SAME_MODEL_TOL_IN = 1e-9
SPEEDUP_TARGET = 100.0
CLI_TARGET_S = 1.0
MALINV_REPEATS, BASELINE_REPEATS, CLI_REPEATS = 20, 5, 5


def wall_times(fn: Callable[[], object], repeats: int) -> list[float]:
    """Wall times of ``repeats`` calls of ``fn()``, s."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return times


def max_error_in(x: np.ndarray, y: np.ndarray, ref: tuple[np.ndarray, np.ndarray]) -> float:
    """Largest distance between two nozzle tracks (m), in inches."""
    return float(np.max(np.hypot(x - ref[0], y - ref[1]))) / INCH_M


def malinv_command() -> list[str]:
    """The ``malinv`` console script of this interpreter's environment."""
    script = Path(sys.executable).with_name("malinv")
    found = str(script) if script.is_file() else shutil.which("malinv")
    if found is None:
        raise RuntimeError("the malinv command is not installed next to this Python")
    return [found]


def time_cli(repeats: int) -> tuple[float, float]:
    """Wall time of ``malinv simulate`` as a subprocess: (first run, median of the rest)."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [
            *malinv_command(),
            "simulate",
            "--alpha",
            "0.003",
            "--spin",
            "5",
            "-o",
            str(Path(tmp) / "track.csv"),
        ]

        def once() -> None:
            subprocess.run(cmd, check=True, capture_output=True)

        first = wall_times(once, 1)[0]  # warms the on-disk model cache if it was cold
        return first, statistics.median(wall_times(once, repeats))


@dataclass(frozen=True)
class CaseResult:
    """Times (s) and largest nozzle-position errors against the reference (in) of a case."""

    malinv_s: float
    baseline_s: float
    malinv_err_in: float
    baseline_err_in: float
    fine_err_in: float
    excursion_in: float


def bench_case(setup: Setup, t: np.ndarray, alpha: float, phase: float, spin: float) -> CaseResult:
    """Time and check malinv and the baseline on one firing.

    Parameters
    ----------
    setup
        Missile and model options.
    t
        Sample times, s.
    alpha, phase, spin
        Malalignment (rad), thrust phase (rad), initial spin (rev/s).
    """

    def run_malinv(h_max: float | None = None) -> malinv.SimulationResult:
        control = None if h_max is None else StepControl(h_max_s=h_max)
        return malinv.simulate(setup.missile, alpha, phase, spin, t=t, control=control)

    def run_baseline(
        rtol: float = BASELINE_RTOL, atol: float = BASELINE_ATOL, split: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        return baseline_simulate(setup, alpha, phase, spin, t, rtol=rtol, atol=atol, split=split)

    ref = run_baseline(REFERENCE_RTOL, REFERENCE_ATOL, split=True)
    fast, fine, base = run_malinv(), run_malinv(CROSS_CHECK_H_MAX_S), run_baseline()
    return CaseResult(
        malinv_s=min(wall_times(run_malinv, MALINV_REPEATS)),
        baseline_s=min(wall_times(run_baseline, BASELINE_REPEATS)),
        malinv_err_in=max_error_in(fast.x, fast.y, ref),
        baseline_err_in=max_error_in(*base, ref),
        fine_err_in=max_error_in(fine.x, fine.y, ref),
        excursion_in=float(np.max(np.hypot(*ref))) / INCH_M,
    )


def verdict(ok: bool) -> str:
    """PASS or FAIL."""
    return "PASS" if ok else "FAIL"


def main() -> int:
    """Run the benchmark, print its tables and write them into docs/benchmarks.md."""
    lines: list[str] = []
    say = lines.append
    missile = malinv.load_missile(MISSILE)
    setup = Setup(missile)
    t = default_times()
    say("# Forward-model benchmark")
    say(
        f"missile {MISSILE}, {t[0]:g}-{t[-1]:g} s at 1 kHz ({t.size} samples); "
        f"{os.cpu_count()} CPUs, {platform.machine()}, Python {platform.python_version()}, "
        f"numpy {np.__version__}, scipy {scipy.__version__}, casadi {casadi.__version__}"
    )
    say(
        f"baseline: numpy rhs + solve_ivp DOP853, rtol {BASELINE_RTOL:g}, atol "
        f"{BASELINE_ATOL:g}, best of {BASELINE_REPEATS}; malinv.simulate warm, best of "
        f"{MALINV_REPEATS}; errors: max nozzle distance to the reference (split DOP853, "
        f"rtol {REFERENCE_RTOL:g}, atol {REFERENCE_ATOL:g})"
    )
    _, alpha0, phase0, spin0 = CASES[0]
    cold_start = time.perf_counter()
    malinv.simulate(missile, alpha0, phase0, spin0, t=t)
    cold_ms = 1e3 * (time.perf_counter() - cold_start)
    say(
        "first malinv.simulate in this process (loads the compiled model, or compiles it on a "
        f"cold cache): {cold_ms:.1f} ms"
    )
    say("")

    say(
        "| case | malinv [ms] | baseline [ms] | ratio | malinv err [in] | baseline err [in] "
        "| malinv h_max=2.5e-4 err [in] | speed >= 100x | accuracy >= baseline |"
    )
    say("|---|---:|---:|---:|---:|---:|---:|---|---|")
    results = []
    for label, alpha, phase, spin in CASES:
        res = bench_case(setup, t, alpha, phase, spin)
        results.append((label, res))
        ratio = res.baseline_s / res.malinv_s
        say(
            f"| {label} | {1e3 * res.malinv_s:.2f} | {1e3 * res.baseline_s:.1f} | {ratio:.0f} "
            f"| {res.malinv_err_in:.1e} | {res.baseline_err_in:.1e} | {res.fine_err_in:.1e} "
            f"| {verdict(ratio >= SPEEDUP_TARGET)} "
            f"| {verdict(res.malinv_err_in <= res.baseline_err_in)} |"
        )
    say("")

    say("Same equations (malinv against the tight baseline reference):")
    for label, res in results:
        ok = max(res.malinv_err_in, res.fine_err_in) < SAME_MODEL_TOL_IN
        say(
            f"- {label}: max |malinv - reference| {res.malinv_err_in:.1e} in "
            f"(h_max=2.5e-4: {res.fine_err_in:.1e} in), largest excursion "
            f"{res.excursion_in:.3f} in: {verdict(ok)} (< {SAME_MODEL_TOL_IN:g} in)"
        )
    say("")

    first, cli = time_cli(CLI_REPEATS)
    say(
        f"Command line `malinv simulate --alpha 0.003 --spin 5 -o OUT.csv` (subprocess wall "
        f"time, warm cache): median {cli:.2f} s of {CLI_REPEATS} (first run {first:.2f} s): "
        f"{verdict(cli < CLI_TARGET_S)} (< {CLI_TARGET_S:g} s)"
    )
    text = "\n".join(lines)
    print(text)
    if "--no-doc" not in sys.argv[1:]:
        replace_block(Path(__file__).parents[1] / "docs" / "benchmarks.md", "bench_simulate", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
