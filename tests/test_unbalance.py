"""The unbalance in the dynamics: the inertia, the spin-squared torque, the exact
sensitivities, the phase and delay symmetries, the integrator's order, the start
models and clocks that start anywhere."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import malinv
from conftest import nozzle
from malinv.dynamics import model, start
from malinv.dynamics.integrator import StepControl
from malinv.dynamics.simulation import Setup, _turn, run, step_params
from malinv.errors import ComputationError
from malinv.units import INCH_M, LBF_N, SLUG_KG

IN = INCH_M
UNB = {"cg_offset_x": 0.006 * IN, "cg_offset_y": -0.004 * IN, "tilt_x": 4e-5, "tilt_y": -3e-5}


@pytest.fixture(scope="module")
def typical():
    return malinv.load_missile("report-typical")


def _inertia(p, seg, c, tau=0.0):
    """The model's inertia about the pivot and its rate, evaluated numerically."""
    ps, ss, cs, ts = (model.ca.SX.sym(n, k) for n, k in (("p", 8), ("s", 11), ("c", 10), ("t", 1)))
    j, jr, *_ = model.inertia_and_loads(ts, ss, cs, model.body(ps))
    f = model.ca.Function("j", [ps, ss, cs, ts], [j, jr])
    return (np.asarray(v) for v in f(p, seg, c, tau))


def test_at_zero_tilt_the_inertia_is_the_cg_offset_model_term_for_term(typical):
    """Today's CG-offset inertia, diag(I_t, I_t, I_r) + m(|e|^2 1 - e e^T)
    - m z (z e^T + e z^T), exactly (the tilt term adds exact zeros)."""
    setup = Setup(typical)
    _, coeffs = setup.segments()
    seg = coeffs[1]
    c = setup.constants()
    e = np.array([UNB["cg_offset_x"], UNB["cg_offset_y"], 0.0])
    for tau in (0.0, 0.37):
        weight = seg[2] + seg[3] * tau
        static = seg[4] + (seg[5] + seg[6] * tau) * tau
        m, mz = weight / c[9], static / c[9]
        axis = np.array([0.0, 0.0, 1.0])
        old = np.diag([seg[9] + seg[10] * tau] * 2 + [seg[7] + seg[8] * tau])
        old = old + (weight * (e @ e * np.eye(3) - np.outer(e, e)) - static * (
            np.outer(axis, e) + np.outer(e, axis))) / c[9]  # fmt: skip
        p = step_params(0, 0, 0, 1, e[0], e[1], 0.0, 0.0)
        j, _ = _inertia(p, seg, c, tau)
        assert np.array_equal(j, old), (tau, j - old)
        assert m > 0 and mz < 0


def test_the_tilted_inertia_is_the_rotated_central_inertia_plus_the_parallel_axis_terms(typical):
    """R diag(I_tc, I_tc, I_r) R^T + m (|r|^2 1 - r r^T), R the exact rotation of
    (tilt_x, tilt_y, 0) (scipy), r = (e_x, e_y, z_cg); and its rate by differences."""
    setup = Setup(typical)
    _, coeffs = setup.segments()
    seg, c = coeffs[1], setup.constants()
    for tilt in ((4e-5, -3e-5), (0.03, 0.2), (0.0, 0.09)):  # both sides of the series switch
        p = step_params(0, 0, 0, 1, UNB["cg_offset_x"], UNB["cg_offset_y"], *tilt)
        tau = 0.21
        weight = seg[2] + seg[3] * tau
        static = seg[4] + (seg[5] + seg[6] * tau) * tau
        m, z = weight / c[9], static / weight
        central = np.diag([seg[9] + seg[10] * tau - m * z * z] * 2 + [seg[7] + seg[8] * tau])
        rot = Rotation.from_rotvec([tilt[0], tilt[1], 0.0]).as_matrix()
        r = np.array([UNB["cg_offset_x"], UNB["cg_offset_y"], z])
        want = rot @ central @ rot.T + m * (r @ r * np.eye(3) - np.outer(r, r))
        j, j_rate = _inertia(p, seg, c, tau)
        assert np.abs(j - want).max() < 1e-15 * np.abs(want).max()  # measured 1.8e-16
        h = 1e-5
        fd = (next(_inertia(p, seg, c, tau + h)) - next(_inertia(p, seg, c, tau - h))) / (2 * h)
        assert np.abs(j_rate - fd).max() < 1e-10 * np.abs(fd).max()  # measured 1.6e-11


def test_the_dynamic_unbalance_torque_is_spin_squared_times_the_product_of_inertia(typical):
    """Spinning at 10 rev/s about z' with the principal axes tilted 50 microradians about
    x': the body needs the torque Omega^2 J_yz about x' (-w x J w), J_yz =
    (I_tc - I_r) sin t cos t, by hand from the report's mass properties at ignition."""
    setup = Setup(typical)
    _, coeffs = setup.segments()
    slug_in2 = SLUG_KG * IN**2
    weight = 250.19 * LBF_N
    mass = weight / (32.174 * 0.3048)  # the file's gravity
    cg_z = -15391.2 * LBF_N * IN / weight  # eq. 63 at ignition
    central = 39196.92 * slug_in2 - mass * cg_z**2
    roll = 43.155 * slug_in2
    omega, tilt = 2 * math.pi * 10.0, 5e-5
    j_yz = (central - roll) * math.sin(tilt) * math.cos(tilt)
    hand = omega**2 * j_yz  # N m, about x'
    assert hand == pytest.approx(18.07, rel=1e-3)  # N m: 2% of the 2 mrad thrust moment
    p = step_params(0, 0, 0, 1, 0, 0, tilt, 0)
    x = np.array([1.0, 0, 0, 0, 0, 0, omega])
    j, _ = _inertia(p, coeffs[1], setup.constants())
    xs, ts = model.ca.SX.sym("x", 7), model.ca.SX.sym("t")
    ps, ss, cs = model.ca.SX.sym("p", 8), model.ca.SX.sym("s", 11), model.ca.SX.sym("c", 10)
    f = model.ca.Function("f", [xs, ts, ps, cs, ss],
                          [model.rhs(xs, ts, ps, cs, ss, model.body(ps))])  # fmt: skip
    w_dot = np.asarray(f(x, 0.0, p, setup.constants(), coeffs[1])).ravel()[4:]
    torque = j @ w_dot
    np.testing.assert_allclose(torque, [hand, 0.0, 0.0], rtol=1e-12, atol=1e-12 * hand)


# The sensitivities against central differences, on several points: an undamped stand
# (the whirl, integrated only from the ignition), a damped one from straight, and
# balanced values with the unbalance directions (the derivative at zero unbalance).
FD_STEPS = {
    "alpha": 1e-6, "phase": 1e-5, "spin": 1e-5, "ignition_time": 1e-6, "thrust_scale": 1e-5,
    "cg_offset_x": 1e-7, "cg_offset_y": 1e-7, "tilt_x": 1e-7, "tilt_y": 1e-7,
}  # fmt: skip
POINTS = [
    ("report-typical", {}, "whirl", dict(alpha=3e-3, phase=0.7, spin=7.0, ignition_time=0.02,
                                         thrust_scale=1.05, **UNB)),
    ("report-typical", {"transverse_damping_n_m_s": 2.0, "friction_torque_n_m": 0.3}, "straight",
     dict(alpha=2e-3, phase=-2.0, spin=-4.0, ignition_time=-0.01, thrust_scale=0.95, **UNB)),
    ("report-square-wave", {}, "equilibrium",
     dict(alpha=1e-3, phase=2.5, spin=12.0, ignition_time=0.013, thrust_scale=1.0)),
]  # fmt: skip


@pytest.mark.parametrize(("name", "options", "start_model", "values"), POINTS)
def test_every_sensitivity_matches_central_differences(name, options, start_model, values):
    """Each column within 1e-8 of its largest entry of the best of three central
    differences (steps h, h/4, h/16); the measured worst is 2.0e-9."""
    missile = malinv.load_missile(name).with_options(**options)
    setup = Setup(missile, start=start_model, inertia_rate_terms=name.endswith("wave"))
    t = np.arange(1, 61) / 100.0
    full = dict(dict.fromkeys(model.UNBALANCE, 0.0), **values)
    _, jac = nozzle(setup, t, model.SENS_NAMES, **full)
    for k, direction in enumerate(model.SENS_NAMES):
        scale = np.abs(jac[:, :, k]).max()
        assert scale > 0, direction
        errors = []
        for h in FD_STEPS[direction] * np.array([1.0, 0.25, 1 / 16]):
            plus = nozzle(setup, t, **dict(full, **{direction: full[direction] + h}))[0]
            minus = nozzle(setup, t, **dict(full, **{direction: full[direction] - h}))[0]
            errors.append(np.abs((plus - minus) / (2 * h) - jac[:, :, k]).max() / scale)
        assert min(errors) < 1e-8, (direction, errors)


@pytest.mark.parametrize(
    "options", [{}, {"transverse_damping_n_m_s": 3.0, "roll_damping_n_m_s": 0.1}]
)
def test_turning_every_body_vector_turns_the_track_and_gives_the_phase_column(typical, options):
    """Turning the malalignment, the CG offset and the tilt by beta about z' turns the
    track by beta (the whirl start turns with them), so d/d(phase) = i z + e_y d/de_x
    - e_x d/de_y + t_y d/dt_x - t_x d/dt_y: the column from that relation equals the
    integrated one."""
    setup = Setup(typical.with_options(**options), start="whirl")
    t = np.arange(1, 121) / 100.0
    v = dict(alpha=3e-3, phase=0.4, spin=6.0, ignition_time=0.05, **UNB)
    beta = 1.1
    c, s = math.cos(beta), math.sin(beta)
    turned = dict(v, phase=v["phase"] + beta)
    for a, b in (("cg_offset_x", "cg_offset_y"), ("tilt_x", "tilt_y")):
        turned[a], turned[b] = c * v[a] - s * v[b], s * v[a] + c * v[b]
    xy, _ = nozzle(setup, t, **v)
    xy_t, _ = nozzle(setup, t, **turned)
    want = np.stack([c * xy[:, 0] - s * xy[:, 1], s * xy[:, 0] + c * xy[:, 1]], axis=1)
    assert np.abs(xy_t - want).max() / IN < 1e-13  # measured 3.4e-14
    names = ("phase", *model.UNBALANCE)
    _, by_symmetry = nozzle(setup, t, names, **v)
    _, integrated = nozzle(setup, t, names, symmetry=False, **v)
    scale = np.abs(integrated[:, :, 0]).max()
    assert np.abs(by_symmetry[:, :, 0] - integrated[:, :, 0]).max() < 1e-13 * scale  # 3.7e-15


def _pure(h_max_s: float) -> StepControl:
    return StepControl(h_max_s=h_max_s, max_turn_rad=float("inf"))


def test_with_unbalance_the_error_falls_at_eighth_order(typical):
    """Halving the step divides the error by 2^8 with the CG offset and the tilt on
    (the general inverse of J in every stage)."""
    setup = Setup(typical)
    t = np.arange(1, 25) * 0.05
    v = dict(alpha=3e-3, phase=0.3, spin=5.0, ignition_time=0.013, **UNB)
    ref, _ = nozzle(setup, t, control=_pure(2e-4), **v)
    errors = [np.abs(nozzle(setup, t, control=_pure(h), **v)[0] - ref).max()
              for h in (0.05, 0.025, 0.0125, 0.00625)]  # fmt: skip
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(orders > 7.3) and np.all(orders < 8.7), orders


# --------------------------------------------------------------------------- starts


def _starts(setup, name, spin, unbalance, sens=False, directions=False):
    _, coeffs = setup.segments()
    return start.start_states(name, setup.constants(), coeffs[0], np.array([spin]),
                              np.array([unbalance], float), sens, directions)  # fmt: skip


def test_for_a_balanced_missile_the_three_starts_coincide(typical):
    tracks = []
    for name in start.START_MODELS:
        setup = Setup(typical, start=name)
        x0 = _starts(setup, name, 5.0, np.zeros(4)).x0
        np.testing.assert_array_equal(x0[0], [1, 0, 0, 0, 0, 0, 2 * math.pi * 5.0])
        tracks.append(malinv.simulate(typical, 2e-3, 0.3, 5.0, ignition_time=0.1, start=name).x)
    assert np.array_equal(tracks[0], tracks[1]) and np.array_equal(tracks[0], tracks[2])


def test_the_equilibrium_hangs_its_cg_straight_below_the_pivot(typical):
    setup = Setup(typical, start="equilibrium")
    x0 = _starts(setup, "equilibrium", 3.0, list(UNB.values())).x0[0]
    q = x0[:4]
    rot = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()
    _, coeffs = setup.segments()
    r = np.array([UNB["cg_offset_x"], UNB["cg_offset_y"], coeffs[0][4] / coeffs[0][2]])
    down = rot @ r
    assert abs(down[0]) < 1e-16 and abs(down[1]) < 1e-16 and down[2] < 0
    np.testing.assert_allclose(x0[4:], [0, 0, 2 * math.pi * 3.0], rtol=1e-15)


@pytest.mark.parametrize("spin", [0.0, 0.2, 1.0, 5.0, -12.0])
def test_the_whirl_is_an_exact_solution_that_only_turns_about_the_vertical(typical, spin):
    """Integrated through 4 s with the thrust off (the model's own steps, from the whirl
    state), the missile stays the whirl turned about the vertical: within 1e-14 in of
    the nozzle's exact circle (measured 5.2e-16: a uniform rotation is integrated to
    rounding at 0.15 rad a substep), at spins on both sides of the pendulum resonance
    (0.35 rev/s)."""
    setup = Setup(typical)
    x0 = _starts(setup, "whirl", spin, list(UNB.values())).x0[0]
    p = step_params(0.0, 0.0, 100.0, 1.0, *UNB.values())  # the ignition after the run
    t = np.linspace(0.05, 4.0, 80)
    states, _ = run(setup, x0, p, t)
    exact = _turn(x0, t, 0, -1, False)
    nozzle_z = typical.nozzle_z_m
    from malinv.dynamics.integrator import nozzle_xy

    error = np.abs(nozzle_xy(states[:, :4], nozzle_z) - nozzle_xy(exact[:, :4], nozzle_z)).max()
    assert error / IN < 1e-14
    assert np.abs(states[:, 4:] - x0[4:]).max() < 1e-15 * max(1.0, abs(x0[6]))


def test_the_whirls_sensitivities_are_the_implicit_function_theorems(typical):
    """d(state)/d(spin, unbalance) of the whirl against the best of three central
    differences, within 1e-9 of each column's largest entry."""
    setup = Setup(typical)
    base = np.array([5.0, *UNB.values()])
    got = _starts(setup, "whirl", base[0], base[1:], True, True).sens[0]
    for k, h in enumerate([1e-5, 1e-7, 1e-7, 1e-6, 1e-6]):
        errors = []
        for step in h * np.array([1.0, 0.25, 1 / 16]):
            plus, minus = base.copy(), base.copy()
            plus[k] += step
            minus[k] -= step
            fd = (_starts(setup, "whirl", plus[0], plus[1:]).x0[0]
                  - _starts(setup, "whirl", minus[0], minus[1:]).x0[0]) / (2 * step)  # fmt: skip
            errors.append(np.abs(fd - got[:, k]).max() / np.abs(got[:, k]).max())
        assert min(errors) < 1e-9, (k, errors)


def test_near_the_pendulum_resonance_there_is_no_whirl(typical):
    setup = Setup(typical)
    _, coeffs = setup.segments()
    resonance = start.resonance_rev_s(setup.constants(), coeffs[0])
    assert resonance == pytest.approx(0.345, abs=0.005)  # the report's missile
    with pytest.raises(ComputationError, match=r"resonance is at 0.34"):
        _starts(setup, "whirl", resonance, [0.01 * IN, 0, 0, 0])
    with pytest.raises(ComputationError, match="no steady whirl"):
        malinv.simulate(typical, 1e-3, spin=resonance, cg_offset_x=0.01 * IN, start="whirl")
    # The other starts exist there.
    malinv.simulate(typical, 1e-3, spin=resonance, cg_offset_x=0.01 * IN, start="straight")


def test_a_later_ignition_only_delays_and_turns_the_track_from_a_whirl(typical):
    """On an undamped stand the whirl only turns about the vertical until ignition:
    z(t; t_ign) = exp(i Omega t_ign) z(t - t_ign; 0) after it (the search's delay
    symmetry), and before it the nozzle rides the whirl's circle; and the exact turn
    agrees with integrating through the wait (a stand damped by 1e-300 N m s)."""
    spin, t_ign = 7.0, 0.1234
    t = t_ign + np.arange(1, 101) / 100.0
    whirl = {"start": "whirl", **UNB}
    late = malinv.simulate(typical, 2e-3, 0.5, spin, t=t, ignition_time=t_ign, **whirl)
    now = malinv.simulate(typical, 2e-3, 0.5, spin, t=t - t_ign, ignition_time=0.0, **whirl)
    turn = np.exp(2j * math.pi * spin * t_ign)
    z_late, z_now = late.x + 1j * late.y, now.x + 1j * now.y
    assert np.abs(z_late - turn * z_now).max() / IN < 5e-14  # measured 1.4e-14
    before = malinv.simulate(typical, 2e-3, 0.5, spin, t=np.linspace(0, t_ign, 9),
                             ignition_time=t_ign, **whirl)  # fmt: skip
    radius = np.hypot(before.x, before.y)
    assert np.ptp(radius) / IN < 1e-16 and radius[0] / IN > 1e-2  # a 0.012 in circle
    slow = typical.with_options(transverse_damping_n_m_s=1e-300)
    integrated = malinv.simulate(slow, 2e-3, 0.5, spin, t=t, ignition_time=t_ign, **whirl)
    assert np.abs(integrated.x - late.x).max() / IN < 5e-14  # measured 5.2e-15


@pytest.mark.parametrize("clock", [2.0, 10.0, 1.7e9])
def test_a_clock_that_starts_anywhere_changes_nothing(typical, clock):
    """The track, and its Jacobian (the ignition time's too), from a start at ``clock``
    equal those from a start at 0 shifted, exactly: every time is taken relative to the
    start before anything is computed. At Unix-epoch time the times are represented to
    2.4e-7 s, so the samples and ignition are compared at the same represented
    offsets."""
    setup = Setup(typical)
    t_big = clock + np.arange(0, 1201) / 1000.0
    t_local = t_big - clock  # exact
    ign_big = clock + 0.1
    v = dict(alpha=3e-3, phase=0.4, spin=5.0, **UNB)
    names = ("alpha", "phase", "spin", "ignition_time", "cg_offset_x", "tilt_y")
    xy_b, jac_b = nozzle(setup, t_big, names, t0_s=clock, ignition_time=ign_big, **v)
    xy_0, jac_0 = nozzle(setup, t_local, names, ignition_time=ign_big - clock, **v)
    assert np.array_equal(xy_b, xy_0) and np.array_equal(jac_b, jac_0)
    run_b = malinv.simulate(typical, 3e-3, 0.4, 5.0, t=t_big, ignition_time=ign_big, t0=clock)
    run_0 = malinv.simulate(typical, 3e-3, 0.4, 5.0, t=t_local, ignition_time=ign_big - clock)
    assert np.array_equal(run_b.x, run_0.x) and np.array_equal(run_b.y, run_0.y)


def test_the_simulation_records_the_unbalance_and_the_start(typical):
    unbalanced = typical.with_options(cg_offset_m=(0.002, 0.0), tilt_rad=(0.0, 1e-4))
    result = malinv.simulate(unbalanced, 1e-3, spin=3.0, start="equilibrium", tilt_x=2e-5)
    assert result.params["cg_offset_x"] == 0.002 and result.params["tilt_y"] == 1e-4
    assert result.params["tilt_x"] == 2e-5 and result.start == "equilibrium"
    assert "cg_offset_x=0.002" in repr(result)
    with pytest.raises(malinv.InputError, match="start"):
        malinv.simulate(typical, 1e-3, start="sideways")


def test_the_compiled_stage_loop_equals_casadis_monolithic_step(typical):
    """The driver's own loop over the stages (any directions) against CasADi's forward
    mode on the whole step, run by the Python twin in the virtual machine."""
    from malinv.dynamics.simulation import _sets

    for options, names in (
        ({}, ("alpha", "spin", "cg_offset_x", "cg_offset_y", "tilt_x", "tilt_y")),
        ({"roll_damping_n_m_s": 0.2}, ("alpha", "phase", "ignition_time", "tilt_x")),
    ):
        setup = Setup(typical.with_options(**options))
        var = setup.variant(names, np.array(list(UNB.values())), symmetry=False)
        assert var.step == -1 and var.directions == names
        v = dict(alpha=3e-3, phase=0.4, spin=5.0, ignition_time=0.02, thrust_scale=1.0, **UNB)
        p = np.array([[v[n] for n in model.PARAM_NAMES]])
        z0, rotating = setup.start_of(np.array([5.0]), p[:, 4:8], names)
        t = np.arange(1, 301) / 500.0
        rows, _ = _sets(setup, var, z0, p, rotating, t, 0.0, "state", StepControl())
        ref, _ = _sets(setup, var, z0, p, rotating, t, 0.0, "state", StepControl(), twin=True)
        scale = np.abs(ref).max(axis=(0, 1))
        error = np.abs(rows - ref).max(axis=(0, 1)) / np.maximum(scale, 1e-300)
        assert np.all(error <= 2e-12), error.max()  # measured 5.8e-13


@pytest.fixture(scope="module")
def unbalanced_track(tmp_path_factory):
    """An unbalanced missile's noisy track (10 rev/s, 2 mrad), and its missile file."""
    folder = tmp_path_factory.mktemp("unbalanced")
    text = (Path(malinv.__file__).parent / "missiles" / "report-typical.toml").read_text()
    missile_file = folder / "unbalanced.toml"
    missile_file.write_text(text + '\n[unbalance]\ncg_offset_x = { value = 0.005, unit = "in" }\n'
                            'cg_offset_y = { value = -0.003, unit = "in" }\n')  # fmt: skip
    from malinv.io.track import write_track

    noisy = malinv.simulate(str(missile_file), 2e-3, 0.4, 10.0).to_track(0.02, 1)
    track = folder / "u.csv"
    write_track(track, noisy.t, noisy.x, noisy.y, "in")
    return track, missile_file


def test_the_fit_estimates_the_unbalance_and_takes_the_missile_files_as_known(
    unbalanced_track, capsys
):
    """The CG offset free (--free), through the local fit's exact Jacobian, in the
    track's length unit; or known from the missile file's [unbalance]."""
    from malinv.cli import main

    track, missile_file = unbalanced_track
    assert main(["fit", str(track), "--free", "cg_offset_x,cg_offset_y", "--json"]) == 0
    free = json.loads(capsys.readouterr().out)
    p = free["parameters"]
    assert p["cg_offset_x"]["unit"] == "in" and p["cg_offset_x"]["free"]
    assert abs(p["cg_offset_x"]["value"] - 0.005) < 3 * p["cg_offset_x"]["stderr"]
    assert abs(p["cg_offset_y"]["value"] + 0.003) < 3 * p["cg_offset_y"]["stderr"]
    assert abs(p["alpha"]["value"] - 2e-3) < 3 * p["alpha"]["stderr"] and free["measurement"]
    assert main(["fit", str(track), "--missile", str(missile_file), "--json"]) == 0
    known = json.loads(capsys.readouterr().out)
    k = known["parameters"]
    assert k["cg_offset_x"]["value"] == pytest.approx(0.005) and not k["cg_offset_x"]["free"]
    assert abs(k["alpha"]["value"] - 2e-3) < 3 * k["alpha"]["stderr"] and known["measurement"]


@pytest.mark.slow
def test_forgetting_the_unbalance_is_not_a_measurement(unbalanced_track, capsys):
    """--fix unbalance=0 on the unbalanced track: the balanced model's alpha is many
    standard errors off (6.8 measured), and the track is not a measurement."""
    from malinv.cli import main

    track, missile_file = unbalanced_track
    assert main(["fit", str(track), "--missile", str(missile_file), "--fix", "unbalance=0",
                 "--json"]) == 0  # fmt: skip
    wrong = json.loads(capsys.readouterr().out)
    alpha = wrong["parameters"]["alpha"]
    assert abs(alpha["value"] - 2e-3) > 5 * alpha["stderr"] and not wrong["measurement"]
