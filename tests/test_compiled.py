"""The compiled parts: one ABI description checked at load, the Python twins against
the C on several cases, the C failure paths, bounded work, and interrupts."""

from __future__ import annotations

import ctypes
import math
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

import malinv
from malinv.dynamics import _abi, _compiled, integrator, model
from malinv.dynamics.integrator import StepControl, make_panels, nozzle_xy, nozzle_xy_jacobian
from malinv.dynamics.simulation import Setup, _sets, run, step_params
from malinv.errors import ComputationError
from malinv.estimation import ukf
from malinv.units import INCH_M

UNB = np.array([0.006 * INCH_M, -0.004 * INCH_M, 4e-5, -3e-5])
UNBALANCED = dict(zip(model.UNBALANCE, UNB, strict=True))


@pytest.fixture(scope="module")
def lib():
    loaded = _compiled.load()
    if loaded.lib is None:
        pytest.skip("no C compiler: the virtual machine runs the model")
    return loaded.lib


@pytest.fixture(scope="module")
def typical():
    return malinv.load_missile("report-typical")


def test_the_library_matches_the_one_description(lib):
    """Sizes and offsets the library reports equal the ctypes structs'; a struct that
    differs by one field is refused at load; the C text has every field in order."""
    _abi.check(lib, "lib")
    header = _abi.header()
    for c_name, cls, fields in _abi.STRUCTS:
        text = header[: header.index(f"}} {c_name};")]
        body = text[text.rindex("typedef struct {") :].splitlines()[1:]
        declared = [line.rstrip(";").replace("*", " ").split()[-1] for line in body]
        assert declared == [name for name, *_ in fields] and ctypes.sizeof(cls) > 0
    short = type("Short", (ctypes.Structure,), {"_fields_": _abi.RunArgs._fields_[:-1]})
    original = _abi.STRUCTS
    try:
        _abi.STRUCTS = ((original[0][0], short, _abi.RUN_FIELDS[:-1]), original[1])
        with pytest.raises(OSError, match="malinv_run_args does not match"):
            _abi.check(lib, "lib")
    finally:
        _abi.STRUCTS = original


def _case_sets(typical, case):
    """(setup, variant, z0, p, rotating, t, t0) for a comparison case."""
    options, names, values, start_model, t0 = case
    setup = Setup(typical.with_options(**options), start=start_model)
    p = np.array([[values.get(n, 1.0 if n == "thrust_scale" else 0.0) for n in model.PARAM_NAMES]])
    var = setup.variant(names, p[:, 4:8])
    z0, rotating = setup.start_of(np.array([values["spin"]]), p[:, 4:8], var.directions)
    t = t0 + np.linspace(-0.05, 0.45, 60)
    return setup, var, z0, p, rotating, t, t0


CASES = [  # stand options, directions, values, start, t0
    ({}, ("alpha", "phase", "spin"), dict(alpha=3e-3, phase=0.4, spin=5.0), "whirl", 0.0),
    ({}, ("alpha", "ignition_time", "thrust_scale"),
     dict(alpha=2e-3, phase=-1.0, spin=-8.0, ignition_time=0.2, thrust_scale=1.1), "whirl", 3.0),
    ({}, ("alpha", "spin", *model.UNBALANCE),
     dict(alpha=2e-3, phase=0.3, spin=6.0, ignition_time=0.05, **UNBALANCED),
     "whirl", 0.0),
    ({"roll_damping_n_m_s": 0.3, "friction_torque_n_m": 0.2}, (),
     dict(alpha=4e-3, phase=2.0, spin=10.0, **UNBALANCED), "straight", 0.0),
    ({"transverse_damping_n_m_s": 1.0}, model.SENS_NAMES,
     dict(alpha=1e-3, phase=0.0, spin=3.0, ignition_time=0.01, **UNBALANCED),
     "equilibrium", 0.0),
]  # fmt: skip


@pytest.mark.parametrize(
    ("case", "mode"),
    [(CASES[0], "xy"), (CASES[1], "state"), (CASES[2], "xy"), (CASES[2], "state"),
     (CASES[3], "state"), (CASES[4], "xy")],
    ids=["mono-xy", "mono-ignition-clock-state", "loop-xy", "loop-state", "damped-state",
         "all-directions-xy"],
)  # fmt: skip
def test_the_python_twin_of_the_driver_equals_the_c(typical, case, mode):
    """Monolithic steps, the stage loop, a damped stand, the pre-ignition turn, samples
    before the start and a clock that starts at 3 s, with sensitivities. The twin runs
    the same monolithic steps (equal to 4e-16 of each column's largest entry), or, for
    the C stage loop, CasADi's forward mode on the whole step (measured 9e-12)."""
    setup, var, z0, p, rotating, t, t0 = _case_sets(typical, case)
    c_rows, c_end = _sets(setup, var, z0, p, rotating, t, t0, mode, StepControl())
    py_rows, py_end = _sets(setup, var, z0, p, rotating, t, t0, mode, StepControl(), twin=True)
    scale = np.maximum(np.abs(py_rows).max(axis=(0, 1)), 1e-300)
    tolerance = 1e-15 if var.step >= 0 else 2e-11
    assert np.all(np.abs(c_rows - py_rows).max(axis=(0, 1)) / scale <= tolerance)
    assert np.abs(c_end - py_end).max() <= tolerance * np.abs(py_end).max()


def test_the_python_twins_of_the_quaternion_helpers_and_the_nozzle_equal_the_c(lib):
    rng = np.random.default_rng(3)
    for k in range(200):
        a, b = rng.normal(size=4), rng.normal(size=4)
        e = rng.normal(size=3) * 10.0 ** rng.uniform(-12, 0.5)
        if k == 0:
            e[:] = 0.0
        out = np.zeros(4)
        lib.malinv_qmul(a.ctypes.data, b.ctypes.data, out.ctypes.data)
        np.testing.assert_allclose(out, ukf._qmul(a, b), rtol=0, atol=1e-15)
        lib.malinv_qexp(e.ctypes.data, out.ctypes.data)
        np.testing.assert_array_equal(out, ukf.qexp(e))
        q = a / np.linalg.norm(a)
        back = np.zeros(3)
        lib.malinv_qlog(q.ctypes.data, back.ctypes.data)
        np.testing.assert_allclose(back, ukf.qlog(q), rtol=0, atol=1e-15)
        n_dir = int(rng.integers(0, 5))
        S = rng.normal(size=(4, n_dir))
        xy = np.zeros(2 + 2 * n_dir)
        lib.malinv_xy(q.ctypes.data, np.ascontiguousarray(S).ctypes.data, n_dir, -3.429,
                      xy.ctypes.data)  # fmt: skip
        np.testing.assert_allclose(xy[:2], nozzle_xy(q[None], -3.429)[0], rtol=0, atol=1e-15)
        jac = nozzle_xy_jacobian(q[None], -3.429)[0] @ S
        np.testing.assert_allclose(xy[2:].reshape(2, n_dir), jac, rtol=0, atol=1e-14)


@pytest.mark.parametrize(
    ("t0", "t1", "t_ign", "h_max"),
    [(0.0, 1.2, 0.0, 0.01), (0.013, 0.9, 0.3, 0.01), (-1.0, 0.5, 0.2, 0.05),
     (0.4, 0.41, 0.0, 0.01), (0.0, 3.0, 1.0, 0.25), (2.0, 1.0, 0.0, 0.01)],
)  # fmt: skip
def test_the_python_twin_of_the_panels_equals_the_c(lib, typical, t0, t1, t_ign, h_max):
    knots, coeffs = typical.segments()
    knots, coeffs = np.ascontiguousarray(knots), np.ascontiguousarray(coeffs)
    want = make_panels(t0, t1, t_ign, knots, coeffs, h_max)
    out = np.zeros((len(want.data) + 8, model.N_STEP_DATA))
    count = lib.malinv_make_panels(
        t0, t1, t_ign, knots.ctypes.data, len(knots), coeffs.ctypes.data, h_max,
        out.ctypes.data, len(out),
    )  # fmt: skip
    assert count == len(want.data)
    np.testing.assert_allclose(out[:count], want.data, rtol=1e-15, atol=1e-18)
    if count > 1:  # too many for the buffer: refused, nothing written past it
        assert lib.malinv_make_panels(t0, t1, t_ign, knots.ctypes.data, len(knots),
                                      coeffs.ctypes.data, h_max, out.ctypes.data,
                                      count - 1) == -1  # fmt: skip


@pytest.mark.parametrize("twin", [False, True])
def test_the_failure_paths_are_computation_errors(typical, twin):
    setup = Setup(typical)
    p = step_params(3e-3, 0.0, 0.0, 1.0)
    x0 = np.array([1.0, 0, 0, 0, 0, 0, 2 * math.pi * 5.0])
    t = np.linspace(0.01, 1.0, 50)
    var = setup.variant(())

    def go(x, control):
        z = np.asarray(x, float)[None]
        return _sets(setup, var, z, p[None], np.array([False]), t, 0.0, "state", control,
                     twin=twin)  # fmt: skip

    bad = x0.copy()
    bad[4] = np.nan
    with pytest.raises(ComputationError, match="non-finite"):
        go(bad, StepControl())
    with pytest.raises(ComputationError, match="more than 100 integration steps"):
        go(x0, StepControl(max_steps=100))
    with pytest.raises(ComputationError, match="faster than 20 rad/s"):
        go(x0, StepControl(max_rate_rad_s=20.0))


def test_bad_arguments_are_refused_by_the_driver(lib):
    args = _abi.UkfArgs(step=0, n=_abi.UKF_MAX_STATE + 1, n_samples=1, max_panels=1)
    assert integrator.call(lib.malinv_ukf, args) == _abi.CODE["BAD_ARGUMENTS"]
    run_args = _abi.RunArgs(step=len(_abi.STEPS), n_dir=0, mode=0, n_const=1)
    assert integrator.call(lib.malinv_run, run_args) == _abi.CODE["BAD_ARGUMENTS"]
    loop = _abi.RunArgs(step=-1, stand=0, n_dir=_abi.MAX_DIR + 1, mode=0, n_const=1)
    assert integrator.call(lib.malinv_run, loop) == _abi.CODE["BAD_ARGUMENTS"]


def _filter_case(typical, n: int, dt: float, spin: float = 5.0):
    t = np.arange(1, n + 1) * dt
    meas = np.zeros((n, 2))
    layout = ukf.Layout((), (0.0, 1.0, 0.0, 0.0))
    x0 = np.zeros(layout.n)
    x0[5], x0[6] = 2 * math.pi * spin, 1e-3
    P0 = np.diag([1e-18] * 3 + [1e-16] * 2 + [1e-2, 1e-6, 1e-6])
    return Setup(typical), layout, t, meas, x0, P0, np.array([1.0, 0, 0, 0]), np.eye(2) * 1e-6


def test_the_filters_compiled_loop_is_bounded_per_call(typical):
    """Issue 17: one wild sample drove the filter's state to a body spinning at millions
    of rad/s, and the compiled loop integrated it for more than 10 minutes (50 million
    substeps allowed per step, per sigma point). A body above the step control's rate
    now ends the pass at once, and the substeps are counted over the whole pass."""
    args = list(_filter_case(typical, 400, 1e-3))
    wild = args[4].copy()
    wild[3] = 1e7  # rad/s about x': what the wild update made of the state
    started = time.perf_counter()
    with pytest.raises(ComputationError, match="turned faster than the step control allows"):
        ukf.run_fast(*args[:4], wild, *args[5:])
    assert time.perf_counter() - started < 1.0
    # 400 samples of 17 sigma points need 6800 substeps at least: 2000 is too few for the
    # pass, though every single step needs only one.
    with pytest.raises(ComputationError, match="too many integration steps"):
        ukf.run_fast(*args, control=StepControl(max_steps=2000))
    assert ukf.run_fast(*args, control=StepControl(max_steps=20000)).n_steps >= 6800


CHILD = textwrap.dedent(
    """
    import resource, sys, numpy as np, malinv
    from malinv.dynamics import _compiled
    from malinv.estimation import ukf
    sys.path.insert(0, {tests!r})
    from test_compiled import _filter_case
    _compiled.load()
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    used = int(open("/proc/self/statm").read().split()[0]) * resource.getpagesize()
    resource.setrlimit(resource.RLIMIT_AS, (used + 300 * 2**20, hard))
    args = list(_filter_case(malinv.load_missile("report-typical"), 3, 1.0))
    args[2] = np.array([1.0, 2.0, 50000.0])  # a gap of 5e6 panels: 600 MB of panels
    try:
        ukf.run_fast(*args)
    except malinv.ComputationError as exc:
        print(exc)
    """
)


def test_a_failed_allocation_is_a_computation_error_not_a_crash(tmp_path):
    """The UKF's panel buffer cannot be allocated under a 300 MB address-space limit:
    the call returns its status and frees what it holds once (it used to free twice)."""
    code = CHILD.format(tests=os.path.dirname(__file__))
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "out of memory" in done.stdout


READY = textwrap.dedent(
    """
    import sys
    from malinv.cli import main
    from malinv.dynamics import _compiled, simulation
    _compiled.load()
    # 50 times the default's substeps: the longest track malinv takes (100 s at 45
    # rev/s, malinv.limits) is then a minute in the compiled loop
    simulation.DEFAULT_CONTROL = simulation.StepControl(max_turn_rad=0.003)
    print("ready", flush=True)
    sys.exit(main({argv!r}))
    """
)


def _interrupted(argv: list[str], sig: int, tmp_path) -> tuple[int, str, float]:
    """Start the CLI on ``argv``, send ``sig`` once it is running, return (exit status,
    stderr, seconds from the signal to the exit)."""
    proc = subprocess.Popen([sys.executable, "-c", READY.format(argv=argv)], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    assert proc.stdout.readline().strip() == "ready"
    time.sleep(0.5)  # into the compiled loop
    sent = time.perf_counter()
    proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=10)
    finally:
        proc.kill()
    return proc.returncode, err, time.perf_counter() - sent


LONG_SIMULATION = ["simulate", "--alpha", "0.001", "--spin", "45", "--t-end", "100",
                   "--rate", "20", "-o", "long.csv"]  # fmt: skip


@pytest.mark.parametrize(
    ("sig", "status", "line"),
    [(signal.SIGINT, 130, "malinv: interrupted"), (signal.SIGTERM, 143, "malinv: terminated")],
)
def test_a_signal_stops_a_long_compiled_call_at_once(tmp_path, sig, status, line):
    """A 100 s track at 45 rev/s, finely stepped, is a minute in the compiled loop;
    Ctrl-C or SIGTERM ends the command within a second, with its one line and no file."""
    code, err, seconds = _interrupted(LONG_SIMULATION, sig, tmp_path)
    assert code == status and err.strip() == line, err
    assert seconds < 1.5
    assert not (tmp_path / "long.csv").exists()


UKF_CHILD = textwrap.dedent(
    """
    import sys, time, malinv
    from malinv.dynamics import _compiled
    from malinv.estimation import ukf
    sys.path.insert(0, {tests!r})
    from test_compiled import _filter_case
    _compiled.load()
    args = _filter_case(malinv.load_missile("report-typical"), 20000, 0.1)
    print("ready", flush=True)
    started = time.perf_counter()
    try:
        ukf.run_fast(*args)
    except KeyboardInterrupt:
        print("interrupted after", time.perf_counter() - started, flush=True)
    """
)


def test_ctrl_c_stops_the_filters_compiled_loop(tmp_path):
    """2000 s of log between 0.1 s samples: Ctrl-C raises KeyboardInterrupt from the
    compiled filter within a second."""
    code = UKF_CHILD.format(tests=os.path.dirname(__file__))
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    assert proc.stdout.readline().strip() == "ready"
    time.sleep(0.5)
    sent = time.perf_counter()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=10)
    assert out.startswith("interrupted after"), (out, err)
    assert time.perf_counter() - sent < 1.5 and proc.returncode == 0


def test_outside_a_call_the_signal_handlers_are_pythons_again(typical):
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    run(Setup(typical), np.array([1.0, 0, 0, 0, 0, 0, 1.0]), step_params(1e-3, 0, 0, 1),
        np.linspace(0, 0.1, 5))  # fmt: skip
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
    with pytest.raises(KeyboardInterrupt):
        signal.raise_signal(signal.SIGINT)


def test_a_prior_hours_before_the_first_sample_is_refused_not_overflowed(typical):
    """The filter's panel buffer is sized from the largest gap between its times, in
    64-bit arithmetic on its own clock; a prior at 0 for a log at Unix-epoch time (a gap
    of 1.7e9 s, which overflowed an int: status 4) is refused with the gap named."""
    args = list(_filter_case(typical, 5, 1e-3))
    args[2] = 1.7e9 + args[2]
    with pytest.raises(ComputationError, match=r"integrate 1.7e\+09 s between two samples"):
        ukf.run_fast(*args)
    done = ukf.run_fast(*args, t_start=1.7e9)  # the prior at the clock's start: fine
    assert np.all(np.isfinite(done.x))
