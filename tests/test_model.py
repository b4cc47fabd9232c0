"""The forward model against an independent implementation, its order, and its
sensitivities."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import load_reference, nozzle, reference_cases
from malinv import load_missile, simulate
from malinv.dynamics.integrator import StepControl
from malinv.dynamics.simulation import Setup
from malinv.units import INCH_M


@pytest.mark.parametrize("case", reference_cases(), ids=lambda c: c["file"])
def test_reference_tracks(case):
    ref = load_reference(case["file"])
    missile = "report-typical" if "typical" in case["missile"] else "report-square-wave"
    units = "report" if case["units"].startswith("report") else "consistent"
    result = simulate(
        missile,
        case["alpha_rad"],
        case["phase_rad"],
        case["spin_rev_per_s"],
        t=ref[:, 0],
        ignition_time=case["ignition_time_s"],
        units=units,
        inertia_rate_terms=case["inertia_rate_terms"],
    )
    # The largest difference, over all cases, is 6.5e-10 in.
    assert np.abs(result.x / INCH_M - ref[:, 1]).max() < 1e-9
    assert np.abs(result.y / INCH_M - ref[:, 2]).max() < 1e-9
    # The reference's theta is arccos-based: resolution ~1.5e-8 rad near theta = 0.
    assert np.abs(result.theta - ref[:, 3]).max() < 3e-8
    assert np.abs(result.spin - ref[:, 4]).max() < 1e-9


def _pure(h_max_s: float) -> StepControl:
    """Panels of ``h_max_s`` exactly, with no rotation limit: the bare scheme."""
    return StepControl(h_max_s=h_max_s, max_turn_rad=float("inf"))


@pytest.mark.parametrize(
    ("missile", "spin"), [("report-typical", 5.0), ("report-square-wave", 15.0)]
)
def test_error_falls_at_eighth_order(missile, spin):
    """Halving the step divides the error by 2^8; the ignition time (0.013 s) puts the
    thrust knots off the sample grid, so this also checks the breakpoint splitting."""
    setup = Setup(load_missile(missile))
    t = np.arange(1, 25) * 0.05
    args = {"alpha": 3e-3, "phase": 0.3, "spin": spin, "ignition_time": 0.013}
    ref, _ = nozzle(setup, t, control=_pure(2e-4), **args)
    steps = [0.05, 0.025, 0.0125, 0.00625]
    errors = [np.abs(nozzle(setup, t, control=_pure(h), **args)[0] - ref).max() for h in steps]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(orders > 7.3), orders
    assert np.all(orders < 8.7), orders


def test_sensitivities_match_finite_differences(typical):
    """All five sensitivities at once (casadi issue 4383 broke cvodes with >= 3)."""
    setup = Setup(typical)
    t = np.arange(1, 1201) / 1000.0
    params = {
        "alpha": 3e-3,
        "phase": 0.7,
        "spin": 5.0,
        "ignition_time": 0.0123,
        "thrust_scale": 1.1,
    }
    _, jac = nozzle(setup, t, tuple(params), **params)
    steps = {
        "alpha": 1e-6,
        "phase": 1e-5,
        "spin": 1e-5,
        "ignition_time": 1e-6,
        "thrust_scale": 1e-5,
    }
    for k, (name, h) in enumerate(steps.items()):
        plus = dict(params, **{name: params[name] + h})
        minus = dict(params, **{name: params[name] - h})
        fd = (nozzle(setup, t, **plus)[0] - nozzle(setup, t, **minus)[0]) / (2 * h)
        scale = np.abs(jac[:, :, k]).max()
        assert scale > 0
        assert np.abs(fd - jac[:, :, k]).max() < 1e-7 * scale, name


def test_no_thrust_means_no_motion(typical):
    result = simulate(typical, 0.0, spin=5.0)
    assert np.abs(result.x).max() < 1e-15 and np.abs(result.y).max() < 1e-15
    np.testing.assert_allclose(result.spin, 5.0, rtol=1e-13)


def test_alpha_sign_symmetry(typical):
    """(alpha, phase) and (-alpha, phase + pi) give the same track."""
    a = simulate(typical, 3e-3, 0.4, 5.0)
    b = simulate(typical, -3e-3, 0.4 + np.pi, 5.0)
    assert np.abs(a.x - b.x).max() < 1e-12 and np.abs(a.y - b.y).max() < 1e-12


def test_phase_rotates_a_no_spin_track(typical):
    """Without spin the whole track turns with the phase (axisymmetric body)."""
    a = simulate(typical, 1e-3, 0.0, 0.0)
    b = simulate(typical, 1e-3, 0.9, 0.0)
    c, s = np.cos(0.9), np.sin(0.9)
    assert np.abs(c * a.x - s * a.y - b.x).max() < 1e-12
    assert np.abs(s * a.x + c * a.y - b.y).max() < 1e-12


def test_report_units_are_one_twelfth(typical):
    """Report arithmetic: every moment / 12, so early on theta is 12 times smaller."""
    t = np.array([2.5e-4, 5e-4, 1e-3])
    a = simulate(typical, 1e-3, t=t)
    b = simulate(typical, 1e-3, t=t, units="report")
    np.testing.assert_allclose(a.theta / b.theta, 12.0, rtol=1e-6)


def test_quaternion_stays_normalised(typical):
    result = simulate(typical, 5e-3, 0.0, 15.0)
    norm = np.linalg.norm(result.state[:, :4], axis=1)
    assert np.abs(norm - 1.0).max() < 1e-12


def test_damping_and_friction_slow_the_spin(typical):
    t = np.linspace(0.0, 1.0, 11)
    damped = typical.with_options(roll_damping_n_m_s=0.5)
    result = simulate(damped, 0.0, spin=5.0, t=t)
    inertia = 43.155 * 14.593902937206364 * INCH_M**2  # slug-in^2 -> kg m^2 at t = 0
    assert result.spin[-1] < result.spin[0]
    # Early on, d(spin)/dt = -c w / I.
    early = simulate(damped, 0.0, spin=5.0, t=np.array([1e-4]))
    rate = (early.spin[0] - 5.0) / 1e-4
    np.testing.assert_allclose(rate, -0.5 * 5.0 / inertia, rtol=2e-3)
    friction = typical.with_options(friction_torque_n_m=0.2)
    slowed = simulate(friction, 0.0, spin=5.0, t=t)
    assert slowed.spin[-1] < slowed.spin[0]


def test_cg_offset_makes_an_unbalanced_missile_swing(typical):
    """Static unbalance: with no thrust the CG offset alone starts a swing, towards
    the offset's side (the body tips so its CG moves below the pivot)."""
    offset = typical.with_options(cg_offset_m=(0.01, 0.0))
    result = simulate(offset, 0.0, spin=0.0, t=np.linspace(0.01, 0.3, 30))
    assert result.theta.max() > 1e-4
    # The CG at +x' swings down: the nozzle (far below) moves towards -X.
    assert result.x[5] < 0 and abs(result.y[5]) < 1e-9


def test_inertia_rate_terms_spin_up(typical):
    """With d(I w)/dt = M_z = 0 the spin rises as the roll inertia falls."""
    result = simulate(typical, 0.0, spin=5.0, t=np.array([0.5]), inertia_rate_terms=True)
    roll = lambda t: 43.155 - 14.614 * t  # noqa: E731 - report eq. 65
    np.testing.assert_allclose(result.spin[0], 5.0 * roll(0.0) / roll(0.5), rtol=1e-10)


def test_samples_before_start_are_at_rest(typical):
    result = simulate(typical, 3e-3, spin=5.0, t=np.array([-0.2, -0.1, 0.0, 0.1]))
    assert np.all(result.x[:3] == 0) and np.all(result.y[:3] == 0)
    assert result.x[3] != 0


def test_ideal_and_general_compiled_models_agree(typical):
    """The ideal-stand variant (zero damping, friction and offset folded away) and
    the general model give the same track."""
    nearly_ideal = typical.with_options(transverse_damping_n_m_s=1e-300)
    a = simulate(typical, 3e-3, 0.2, 5.0)
    b = simulate(nearly_ideal, 3e-3, 0.2, 5.0)
    assert np.abs(a.x - b.x).max() < 1e-14 and np.abs(a.y - b.y).max() < 1e-14


@pytest.mark.parametrize(
    ("missile", "alpha", "spin", "t_end"),
    [
        ("report-typical", 0.2, 0.0, 1.2),  # the fit's alpha bound, no spin: whirls
        ("report-typical", 0.2, 50.0, 1.2),  # both bounds
        ("report-typical", 1e-3, 50.0, 10.0),  # high spin, long track
        ("report-typical", 5e-3, 0.0, 1.2),  # large nutation (2.2 rad)
        ("report-square-wave", 0.2, 15.0, 3.0),
        ("report-typical", 0.05, 30.0, 3.0),
    ],
)
def test_halving_the_steps_changes_the_track_by_less_than_the_tolerance(
    missile, alpha, spin, t_end
):
    """The default step control keeps the track within 1e-9 in everywhere in the
    fit's bounds: halving both the panel length and the turn per substep moves it by
    less than that."""
    setup = Setup(load_missile(missile))
    t = np.arange(int(t_end * 1000) + 1) / 1000
    default, _ = nozzle(setup, t, alpha=alpha, phase=0.3, spin=spin)
    finer = StepControl(h_max_s=0.005, max_turn_rad=0.075)
    halved, _ = nozzle(setup, t, control=finer, alpha=alpha, phase=0.3, spin=spin)
    assert np.abs(default - halved).max() / INCH_M < 1e-9


def test_the_square_wave_missile_at_a_huge_alpha_is_integrated_not_nan():
    """alpha = 1.5 rad whirls the square-wave missile 150 times round the pivot in
    1.2 s (1355 rad/s); the step control follows it and the track is finite and
    converged (it used to be 2400 NaN cells)."""
    setup = Setup(load_missile("report-square-wave"))
    t = np.arange(1201) / 1000
    default, _ = nozzle(setup, t, alpha=1.5)
    halved, _ = nozzle(setup, t, control=StepControl(0.005, 0.075), alpha=1.5)
    assert np.all(np.isfinite(default))
    assert np.abs(default - halved).max() / INCH_M < 5e-9


def test_a_motion_too_violent_to_integrate_is_a_computation_error(tmp_path, capsys):
    from malinv import ComputationError
    from malinv.cli import main

    m = load_missile("report-typical")
    feather = m.with_options(
        transverse_inertia_kg_m2=type(m.transverse_inertia_kg_m2)(
            m.transverse_inertia_kg_m2.time_s, m.transverse_inertia_kg_m2.value * 1e-15
        )
    )
    with pytest.raises(ComputationError):
        simulate(feather, 5e-3)
    with pytest.raises(ComputationError, match="more than 100 integration steps"):
        simulate(m, 5e-3, spin=5.0, control=StepControl(max_steps=100))
    out = tmp_path / "t.csv"
    # The CLI: exit 1 with one line, and no file.
    toml = tmp_path / "feather.toml"
    text = (Path(__file__).parents[1] / "src/malinv/missiles/report-typical.toml").read_text()
    toml.write_text(text.replace("39196.92, 17889.7595", "3.919692e-11, 1.78897595e-11"))
    assert main(["simulate", "--missile", str(toml), "--alpha", "0.005", "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("malinv: cannot compute:") and err.count("\n") == 1
    assert not out.exists()
