"""The unbalance and the compiled parts: build time, evaluation cost, accuracy, overhead.

Run ``python benchmarks/bench_unbalance.py`` (``--no-build`` skips the two cold builds).
In one run it measures

- a cold build of the compiled model as malinv does it (the generated code in one
  translation unit per core, compiled at once), against the same code compiled as one
  unit (the baseline), wall time;
- one model evaluation with sensitivities on ``report-typical`` (0-1.2 s at 1 kHz, 5
  rev/s): the default fit's (alpha, phase, spin) on a balanced missile, the baseline,
  against the same with a known unbalance, with the four unbalance parameters free, and
  with every direction; best of repeats, in the same run;
- the track of an unbalanced missile (CG offset, tilt, a damped stand, from straight and
  from the whirl) against the numpy baseline (``baseline.baseline_simulate``: the inertia
  from scipy's rotation, ``solve_ivp`` DOP853 piecewise at rtol 1e-13);
- the cost of making a compiled call interruptible (the entry point puts its signal
  handlers on and takes them off: two ``sigaction`` pairs), against one model
  evaluation.

Targets: the build under 45 s; the balanced evaluation as fast as before the unbalance
(the monolithic step); the unbalanced track within 1e-9 in of the baseline; the interrupt
overhead under 1% of an evaluation. Failing a target is reported, not an error.
"""

from __future__ import annotations

import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import malinv
from baseline import baseline_simulate
from docblock import replace_block
from malinv.dynamics import _compiled, model
from malinv.dynamics.simulation import Setup, default_times, nozzle_rows
from malinv.units import INCH_M

MISSILE = "report-typical"
UNBALANCE = {"cg_offset_x": 0.005 * INCH_M, "cg_offset_y": -0.003 * INCH_M, "tilt_x": 5e-5,
             "tilt_y": -2e-5}  # fmt: skip
BUILD_TARGET_S = 45.0


def interleaved(fns: list, repeats: int = 15) -> list[float]:
    """Best wall time of each of ``fns``, called in turn ``repeats`` times (a machine's
    load then weighs on all of them alike), s."""
    times = [[] for _ in fns]
    for _ in range(repeats):
        for k, fn in enumerate(fns):
            start = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - start)
    return [min(t) for t in times]


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def build_times() -> tuple[float, float, float, float, float]:
    """Seconds to build the CasADi model, then wall and CPU time (s) of malinv's cold
    build from it (code generation and compilation), and of the same code as one unit."""
    compiler = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    start = time.perf_counter()
    _compiled.symbolic()  # built once per process, before either build
    symbolic = time.perf_counter() - start
    with tempfile.TemporaryDirectory() as tmp:
        target = Path(tmp) / "malinv_model_bench.so"
        cpu, start = _children_cpu(), time.perf_counter()
        _compiled._compile(target, compiler)
        parallel, parallel_cpu = time.perf_counter() - start, _children_cpu() - cpu
        cpu, start = _children_cpu(), time.perf_counter()
        one = Path(tmp) / "one.c"
        generated = _compiled._generated_source(list(_compiled.symbolic().values()), "one.c")
        one.write_text(generated + "\n" + _compiled.sources()["driver.c"])
        subprocess.run([compiler, *_compiled._FLAGS, "-shared", str(one), "-o",
                        str(Path(tmp) / "one.so"), "-lm"], check=True)  # fmt: skip
        serial, serial_cpu = time.perf_counter() - start, _children_cpu() - cpu
    return symbolic, parallel, parallel_cpu, serial, serial_cpu


def evaluations() -> list[tuple[str, float, tuple[str, ...]]]:
    """(label, best time in s, directions integrated) of one evaluation each."""
    setup = Setup(malinv.load_missile(MISSILE))
    t = default_times()
    base = {"alpha": 2e-3, "phase": 0.4, "spin": 5.0, "ignition_time": 0.0, "thrust_scale": 1.0,
            **dict.fromkeys(model.UNBALANCE, 0.0)}  # fmt: skip
    unbalanced = dict(base, **UNBALANCE)
    fit = ("alpha", "phase", "spin")
    cases = [
        ("balanced, alpha phase spin (the default fit)", base, fit),
        ("balanced, no sensitivities", base, ()),
        ("known unbalance, alpha phase spin", unbalanced, fit),
        ("unbalance free: alpha phase spin + 4", unbalanced, fit + model.UNBALANCE),
        ("balanced, unbalance free", base, fit + model.UNBALANCE),
        ("every direction (9)", unbalanced, model.SENS_NAMES),
    ]
    integrated = [nozzle_rows(setup, v, t, n)[1] for _, v, n in cases]
    times = interleaved([lambda v=v, n=n: nozzle_rows(setup, v, t, n) for _, v, n in cases])
    return [(c[0], s, i) for c, s, i in zip(cases, times, integrated, strict=True)]


def accuracy() -> list[tuple[str, float]]:
    """Largest nozzle difference (in) from the numpy baseline on unbalanced missiles."""
    missile = malinv.load_missile(MISSILE)
    t = np.arange(0, 1201) / 1000.0
    unb = tuple(UNBALANCE[n] for n in model.UNBALANCE)
    out = []
    for label, options, start, ignition in (
        ("undamped, from straight", {}, "straight", 0.02),
        ("damped and with friction, from straight",
         {"transverse_damping_n_m_s": 2.0, "friction_torque_n_m": 0.3}, "straight", 0.02),
        ("undamped, from the whirl, ignition at 0.3 s", {}, "whirl", 0.3),
    ):  # fmt: skip
        m = missile.with_options(**options)
        run = malinv.simulate(m, 3e-3, 0.7, 7.0, t=t, ignition_time=ignition, start=start,
                              **UNBALANCE)  # fmt: skip
        x, y = baseline_simulate(Setup(m), 3e-3, 0.7, 7.0, t, ignition_time=ignition,
                                 rtol=1e-13, atol=1e-15, split=True, unbalance=unb,
                                 x0=run.state[0])  # fmt: skip
        out.append((label, max(np.abs(run.x - x).max(), np.abs(run.y - y).max()) / INCH_M))
    return out


def watch_overhead() -> float:
    """Seconds a compiled call takes longer when it is interruptible: an empty run
    (no parameter sets) with and without the signal handlers put on and taken off."""
    import ctypes

    from malinv.dynamics import _abi

    run = _compiled.load().run
    flag = ctypes.c_int(0)

    def calls(watch: int):
        args = _abi.RunArgs(step=0, n_dir=0, n_sets=0, mode=0, n_const=1,
                            cancel=ctypes.addressof(flag), watch=watch)  # fmt: skip

        def go() -> None:
            for _ in range(2000):
                run(ctypes.byref(args))

        return go

    watched, plain = interleaved([calls(1), calls(0)], 9)
    return (watched - plain) / 2000


def main(argv: list[str]) -> int:
    lines = ["# The unbalance and the compiled parts", ""]
    if "--no-build" not in argv:
        symbolic, parallel, parallel_cpu, serial, serial_cpu = build_times()
        cores, load = os.cpu_count(), os.getloadavg()[0]
        total = symbolic + parallel
        lines += [
            f"cold build of the compiled model, {cores} cores (load average {load:.1f}): "
            f"{total:.1f} s wall: the CasADi model {symbolic:.1f} s, then code generation and "
            f"compilation {parallel:.1f} s ({parallel_cpu:.1f} s of compiler CPU) in "
            f"{len(_compiled.sources()) - 1} units at once, against {serial:.1f} s "
            f"({serial_cpu:.1f} s CPU) as one unit (ratio {serial / parallel:.2f}); target "
            f"under {BUILD_TARGET_S:g} s: " + ("PASS" if total < BUILD_TARGET_S else "FAIL"),
            "",
        ]
    evals = evaluations()
    reference = evals[0][1]
    lines += [
        f"one evaluation with sensitivities, {MISSILE}, 0-1.2 s at 1 kHz, 5 rev/s (best of 15, "
        "the cases in turn):",
        "",
        "| model evaluation | ms | against the default fit's | integrated directions |",
        "|---|---|---|---|",
    ]
    for label, seconds, integrated in evals:
        names = ", ".join(integrated) or "-"
        lines.append(f"| {label} | {seconds * 1e3:.2f} | {seconds / reference:.2f} | {names} |")
    lines += ["", "an unbalanced missile's track against the numpy baseline (scipy DOP853, "
              "rtol 1e-13, the inertia from scipy's rotation):", ""]  # fmt: skip
    worst = 0.0
    for label, error in accuracy():
        worst = max(worst, error)
        lines.append(f"  {label}: {error:.2g} in")
    lines.append(f"  target within 1e-9 in: {'PASS' if worst < 1e-9 else 'FAIL'}")
    pair = watch_overhead()
    lines += [
        "",
        f"making a compiled call interruptible: {pair * 1e6:.2f} us a call, "
        f"{pair / reference * 100:.3f}% of the default fit's evaluation; target under 1%: "
        + ("PASS" if pair / reference < 1e-2 else "FAIL"),
    ]
    text = "\n".join(lines)
    print(text)
    if "--no-doc" not in argv:
        doc = Path(__file__).parents[1] / "docs" / "benchmarks.md"
        replace_block(doc, "bench_unbalance", f"```text\n{text}\n```")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
