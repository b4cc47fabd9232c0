"""Integrate the model over a track's sample times, with or without sensitivities.

The integration grid holds every thrust or mass-property knot (shifted by the ignition
time), so the scheme never steps across a jump or a kink; gaps wider than ``h_max`` are
split into equal substeps. The samples fall between steps and come from the scheme's
7th-order dense output. Nodes tied to a knot move with the ignition time, which makes
the discrete solution, and the interpolated samples, differentiable in it too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import _compiled, model, units
from .errors import InputError, finite
from .missile import Missile, load_missile

UNIT_SYSTEMS = ("consistent", "report")
REPORT_MOMENT_FACTOR = units.INCH_M / units.FOOT_M  # in-lb / slug-in^2 taken as rad/s^2
DEFAULT_H_MAX_S = 0.01
MAX_ROTATION_PER_STEP_RAD = 0.2
TWO_PI = 2.0 * math.pi


def default_times(t_end_s: float = 1.2, rate_hz: float = 1000.0) -> np.ndarray:
    """Sample times 0, 1/rate, ..., t_end (s)."""
    n = math.floor(t_end_s * rate_hz + 1e-9)
    return np.arange(n + 1) / rate_hz


@dataclass(frozen=True)
class Setup:
    """Everything about a run that is not a differentiated parameter."""

    missile: Missile
    units: str = "consistent"
    inertia_rate_terms: bool = False

    def constants(self) -> np.ndarray:
        """The model's constant vector ``c`` (see :mod:`malinv.model`)."""
        m = self.missile
        if self.units not in UNIT_SYSTEMS:
            raise InputError("units", None, f"expected one of {', '.join(UNIT_SYSTEMS)}")
        law0, law1 = (1.0, 0.0) if m.law == "constant" else (0.0, 1.0 / m.reference_thrust_n)
        return np.array(
            [
                m.thrust_arm_m,
                law0,
                law1,
                REPORT_MOMENT_FACTOR if self.units == "report" else 1.0,
                1.0 if self.inertia_rate_terms else 0.0,
                m.transverse_damping_n_m_s,
                m.roll_damping_n_m_s,
                m.friction_torque_n_m,
                m.friction_rate_rad_s,
                m.cg_offset_m[0],
                m.cg_offset_m[1],
                m.gravity_m_s2,
            ]
        )

    def segments(self) -> tuple[np.ndarray, np.ndarray]:
        """The missile's knots and per-interval coefficients (:meth:`Missile.segments`)."""
        return self.missile.segments()


def step_params(
    alpha: float, phase: float, ignition_time: float, thrust_scale: float
) -> np.ndarray:
    """The model's differentiated parameters ``p`` (rad, rad, s, 1)."""
    return np.array([alpha, phase, ignition_time, thrust_scale], dtype=float)


def initial_state(spin_rev_s: float) -> np.ndarray:
    """Hanging straight down, at rest but for the spin (rev/s)."""
    return np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, TWO_PI * spin_rev_s])


@dataclass(frozen=True)
class Grid:
    """Integration steps and where each sample falls among them.

    Attributes
    ----------
    data
        (N_STEP_DATA, n_steps) per-step data for the model.
    step
        For each sample, the step it falls in (-1: at or before the start, where the
        initial state holds).
    frac
        The sample's fraction of that step, in [0, 1].
    dfrac_dign
        d(frac)/d(ignition_time), 1/s: nonzero where the step's ends move with the
        thrust knots.
    """

    data: np.ndarray
    step: np.ndarray
    frac: np.ndarray
    dfrac_dign: np.ndarray


def build_grid(
    t_s: np.ndarray,
    ignition_time_s: float,
    knots_s: np.ndarray,
    coeffs: np.ndarray,
    h_max_s: float,
    t0_s: float = 0.0,
) -> Grid:
    """Integration steps from ``t0_s`` to the last sample time.

    The steps split at every thrust or mass-property knot (table time plus the
    ignition time) and are at most ``h_max_s`` long; the samples fall between them
    and are reported through the scheme's dense output.
    """
    t_end = float(t_s[-1])
    knot_t = knots_s + ignition_time_s
    inside = (knot_t > t0_s) & (knot_t < t_end)
    # Fixed points (u, v) at time u + v * t_ign: the start, the knots, the end.
    u = np.concatenate([[t0_s], knots_s[inside], [t_end]])
    v = np.concatenate([[0.0], np.ones(inside.sum()), [0.0]])
    if t_end <= t0_s:
        u, v = u[:1], v[:1]
    order = np.argsort(u + v * ignition_time_s, kind="stable")
    u, v = u[order], v[order]
    gaps = np.diff(u + v * ignition_time_s)
    n_sub = np.maximum(1, np.ceil(gaps / h_max_s - 1e-9)).astype(int)
    first = np.repeat(np.arange(len(gaps)), n_sub)
    offset = np.arange(n_sub.sum()) - np.repeat(np.cumsum(n_sub) - n_sub, n_sub)
    frac = offset / n_sub[first]
    du, dv = np.diff(u), np.diff(v)
    t_u = u[first] + frac * du[first]
    t_v = v[first] + frac * dv[first]
    h_u = du[first] / n_sub[first]
    h_v = dv[first] / n_sub[first]
    start = t_u + t_v * ignition_time_s
    h = h_u + h_v * ignition_time_s
    mid_tau = start + 0.5 * h - ignition_time_s
    segment = coeffs[np.searchsorted(knots_s, mid_tau, side="right")]
    data = np.vstack([t_u, t_v, h_u, h_v, segment.T])

    after = t_s > t0_s
    if len(start) == 0:
        after[:] = False
    step = np.where(after, np.clip(np.searchsorted(start, t_s, side="right") - 1, 0, None), -1)
    i = np.maximum(step, 0)
    if len(start) == 0:
        return Grid(data, step, np.zeros(len(t_s)), np.zeros(len(t_s)))
    h_i = np.where(after, h[i], 1.0)
    sample_frac = np.where(after, np.clip((t_s - start[i]) / h_i, 0.0, 1.0), 0.0)
    dfrac = np.where(after, -(t_v[i] + sample_frac * h_v[i]) / h_i, 0.0)
    return Grid(data, step, sample_frac, dfrac)


def integrate(
    x0: np.ndarray,
    p: np.ndarray,
    c: np.ndarray,
    data: np.ndarray,
    sens0: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Run the compiled chunks over all steps.

    Returns
    -------
    ends
        The state after each step, (n_steps, 7), or with ``sens0`` (7, 5) the
        augmented state (n_steps, 7 + 35): state, then the sensitivity matrix in
        column-major order.
    dense
        The dense-output coefficients of each step, (n_steps, 49) or, with
        sensitivities, (n_steps, 49 + 245) (see :func:`malinv.model.build_functions`).
    """
    fns = _compiled.functions()
    suffix = "_ideal" if model.is_ideal(c) else ""
    chunk = _compiled.CHUNK
    n = data.shape[1]
    n_pad = -n % chunk
    if n_pad:
        pad = np.repeat(data[:, -1:], n_pad, axis=1)
        pad[2:4] = 0.0  # zero-length steps: the state stays put
        data = np.hstack([data, pad])
    if sens0 is None:
        fn, z0 = fns["chunk" + suffix], np.asarray(x0, float)
    else:
        fn, z0 = fns["chunk_sens" + suffix], np.concatenate([x0, sens0.ravel(order="F")])
    # Evaluate on our own contiguous buffers (row-major (steps, k) arrays hold the
    # column-major (k, steps) CasADi matrices): no conversions, no copies.
    steps = np.ascontiguousarray(data.T)
    params = np.ascontiguousarray(np.tile(np.asarray(p, float), (chunk, 1)))
    consts = np.ascontiguousarray(np.tile(np.asarray(c, float), (chunk, 1)))
    ends = np.empty((steps.shape[0], z0.size))
    dense = np.empty((steps.shape[0], fn.size1_out(1)))
    buffer, evaluate = fn.buffer()
    buffer.set_arg(1, memoryview(params))
    buffer.set_arg(2, memoryview(consts))
    z = z0
    for begin in range(0, steps.shape[0], chunk):
        block = slice(begin, begin + chunk)
        buffer.set_arg(0, memoryview(z))
        buffer.set_arg(3, memoryview(steps[block]))
        buffer.set_res(0, memoryview(ends[block]))
        buffer.set_res(1, memoryview(dense[block]))
        evaluate()
        if buffer.ret() != 0:
            raise FloatingPointError("the compiled model failed to evaluate")
        z = ends[begin + chunk - 1]
    return ends[:n], dense[:n]


def interpolate(coeffs: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The dense-output polynomial and its derivative at step fractions ``s``.

    ``coeffs`` is (n, 7, ...): F0..F6 of each sample's step; returns the increment
    over the step's start state and its derivative in ``s`` (per unit fraction),
    each (n, ...).
    """
    shape = (-1,) + (1,) * (coeffs.ndim - 2)
    s = s.reshape(shape)
    value = np.zeros_like(coeffs[:, 0])
    slope = np.zeros_like(value)
    for k, f in enumerate(coeffs.transpose(1, 0, *range(2, coeffs.ndim))[::-1]):
        value = value + f
        factor, dfactor = (s, 1.0) if k % 2 == 0 else (1.0 - s, -1.0)
        slope = slope * factor + value * dfactor
        value = value * factor
    return value, slope


def nozzle_xy(q: np.ndarray, nozzle_z_m: float) -> np.ndarray:
    """Inertial X, Y (m) of the nozzle exit for quaternions ``q`` (n, 4)."""
    w, x, y, z = q.T
    return nozzle_z_m * np.stack([2 * (x * z + w * y), 2 * (y * z - w * x)], axis=-1)


def nozzle_xy_jacobian(q: np.ndarray, nozzle_z_m: float) -> np.ndarray:
    """d(X, Y)/dq, shape (n, 2, 4)."""
    w, x, y, z = q.T
    jac = np.stack([np.stack([y, z, w, x], axis=-1), np.stack([-x, -w, z, y], axis=-1)], axis=1)
    return 2.0 * nozzle_z_m * jac


def nutation(q: np.ndarray) -> np.ndarray:
    """Angle between the body axis z' and the vertical Z (rad), accurate near 0."""
    w, x, y, z = q.T
    return 2.0 * np.arctan2(np.hypot(x, y), np.hypot(w, z))


@dataclass(frozen=True, repr=False)
class SimulationResult:
    """A simulated firing at the requested sample times.

    Attributes
    ----------
    t
        Sample times, s (track clock).
    x, y
        Inertial X and Y of the nozzle exit, m.
    theta
        Nutation: angle between the missile axis and the vertical, rad.
    spin
        Body rate about the missile axis, rev/s.
    state
        Full state at each sample, (n, 7): quaternion (w, x, y, z) and body rates
        (rad/s).
    missile
        The missile simulated.
    params
        alpha (rad), phase (rad), spin (rev/s), ignition_time (s), thrust_scale.
    units
        ``"consistent"`` or ``"report"``.
    inertia_rate_terms
        Whether the report's dI/dt terms were on.
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    spin: np.ndarray
    state: np.ndarray
    missile: Missile
    params: dict[str, float] = field(default_factory=dict)
    units: str = "consistent"
    inertia_rate_terms: bool = False

    def nutation_rates(self) -> tuple[np.ndarray, np.ndarray]:
        """Nutation rate (rad/s) and acceleration (rad/s^2) at the samples.

        From the model's state derivative (right-continuous at thrust jumps). Where
        the axis is exactly vertical (the rest state), the limits for motion starting
        from rest are returned.
        """
        setup = Setup(self.missile, self.units, self.inertia_rate_terms)
        pr = self.params
        p = step_params(pr["alpha"], pr["phase"], pr["ignition_time"], pr["thrust_scale"])
        x_dot = state_derivative(setup, self.state, self.t, p)
        return nutation_rates(self.state, x_dot)

    def __repr__(self) -> str:
        p = ", ".join(f"{k}={v:.6g}" for k, v in self.params.items())
        return (
            f"SimulationResult(missile={self.missile.name!r}, {p}, units={self.units!r}, "
            f"n={len(self.t)}, t=[{self.t[0]:.6g}, {self.t[-1]:.6g}] s)"
        )


def simulate(
    missile: Missile | str,
    alpha: float,
    phase: float = 0.0,
    spin: float = 0.0,
    t: np.ndarray | None = None,
    ignition_time: float = 0.0,
    units: str = "consistent",
    thrust_scale: float = 1.0,
    inertia_rate_terms: bool = False,
    h_max: float | None = None,
) -> SimulationResult:
    """Simulate a firing on the stand.

    Parameters
    ----------
    missile
        A :class:`~malinv.missile.Missile` or a name/path for :func:`load_missile`.
    alpha
        Malalignment angle, rad.
    phase
        Thrust phase: body clock angle of the malalignment moment, rad.
    spin
        Initial spin rate, rev/s.
    t
        Sample times, s (strictly increasing); default 0 to 1.2 s at 1 kHz.
    ignition_time
        Ignition on the track clock, s.
    units
        ``"consistent"`` (physical) or ``"report"`` (the report's in-lb over slug-in^2
        arithmetic: angular accelerations 1/12 of the physical ones).
    thrust_scale
        Factor on the thrust curve.
    inertia_rate_terms
        Include the report's dI/dt terms (eqs. 14-16).
    h_max
        Largest integration step, s; default 10 ms, or less at high spin (the
        body turns at most 0.2 rad a step).

    Returns
    -------
    SimulationResult
    """
    m = load_missile(missile)
    setup = Setup(m, units, inertia_rate_terms)
    names = ("alpha", "phase", "spin", "ignition_time", "thrust_scale")
    values = [
        finite("simulate", n, v)
        for n, v in zip(names, (alpha, phase, spin, ignition_time, thrust_scale), strict=True)
    ]
    t_s = default_times() if t is None else np.asarray(t, float)
    if t_s.ndim != 1 or t_s.size == 0 or np.any(np.diff(t_s) <= 0) or not np.all(np.isfinite(t_s)):
        raise InputError("simulate", "t", "sample times must be finite and strictly increasing")
    x0 = initial_state(values[2])
    p = step_params(values[0], values[1], values[3], values[4])
    states = run(setup, x0, p, t_s, h_max)
    q = states[:, :4]
    xy = nozzle_xy(q, m.nozzle_z_m)
    return SimulationResult(
        t=t_s,
        x=xy[:, 0],
        y=xy[:, 1],
        theta=nutation(q),
        spin=states[:, 6] / TWO_PI,
        state=states,
        missile=m,
        params=dict(zip(names, values, strict=True)),
        units=units,
        inertia_rate_terms=inertia_rate_terms,
    )


def step_limit(x0: np.ndarray, h_max: float | None) -> float:
    """Largest step: ``h_max``, or 10 ms capped so the body turns < 0.2 rad a step."""
    if h_max is not None:
        return float(h_max)
    rate = float(np.linalg.norm(x0[4:7]))
    return min(DEFAULT_H_MAX_S, MAX_ROTATION_PER_STEP_RAD / rate) if rate > 0 else DEFAULT_H_MAX_S


def run(
    setup: Setup,
    x0: np.ndarray,
    p: np.ndarray,
    t_s: np.ndarray,
    h_max: float | None = None,
    sens0: np.ndarray | None = None,
    t0_s: float = 0.0,
) -> np.ndarray:
    """States (or augmented states with ``sens0``) at the sample times ``t_s``.

    Samples at or before ``t0_s`` get the initial state. Between steps the states
    come from the 7th-order dense output; with ``sens0`` the sensitivities are the
    exact derivatives of those interpolated states (including the motion of the
    steps with the ignition time).
    """
    knots, coeffs = setup.segments()
    grid = build_grid(t_s, p[2], knots, coeffs, step_limit(x0, h_max), t0_s)
    z0 = np.asarray(x0, float) if sens0 is None else np.concatenate([x0, sens0.ravel(order="F")])
    out = np.tile(z0, (len(t_s), 1))
    later = grid.step >= 0
    if grid.data.shape[1] == 0 or not later.any():
        return out
    ends, dense = integrate(x0, p, setup.constants(), grid.data, sens0)
    step = grid.step[later]
    starts = np.vstack([z0, ends])[step]  # state at the start of each sample's step
    n_x = model.N_STATE
    f_x = dense[step, : n_x * n_x].reshape(-1, n_x, n_x)
    dx, dx_ds = interpolate(f_x, grid.frac[later])
    out[later, :n_x] = starts[:, :n_x] + dx
    if sens0 is not None:
        f_s = dense[step, n_x * n_x :].reshape(-1, model.N_SENS, n_x, n_x).transpose(0, 2, 1, 3)
        d_sens, _ = interpolate(f_s, grid.frac[later])  # (n, 5, 7)
        d_sens[:, model.SENS_NAMES.index("ignition_time")] += (
            dx_ds * grid.dfrac_dign[later][:, None]
        )
        out[later, n_x:] = starts[:, n_x:] + d_sens.reshape(len(step), -1)
    return out


def state_derivative(
    setup: Setup, states: np.ndarray, t_s: np.ndarray, p: np.ndarray
) -> np.ndarray:
    """Model right-hand side at each sample, (n, 7); right-continuous at knots."""
    knots, coeffs = setup.segments()
    segment = coeffs[np.searchsorted(knots, t_s - p[2], side="right")]
    data = np.hstack([np.zeros((len(t_s), 4)), segment]).T
    c = setup.constants()
    name = "rhs_ideal" if model.is_ideal(c) else "rhs"
    rhs = _compiled.functions()[name].map(len(t_s))
    return rhs(states.T, t_s[None, :], p, c, data).full().T


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate body vectors ``v`` (n, 3) into the inertial frame by quaternions ``q``."""
    w, u = q[:, :1], q[:, 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def nutation_rates(states: np.ndarray, x_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nutation rate and acceleration from states and their derivatives."""
    q = states[:, :4]
    axis = _rotate(q, np.tile([0.0, 0.0, 1.0], (len(q), 1)))
    w_in = _rotate(q, states[:, 4:7])
    w_dot_in = _rotate(q, x_dot[:, 4:7])
    n_dot = np.cross(w_in, axis)
    n_ddot = np.cross(w_dot_in, axis) + np.cross(w_in, n_dot)
    s = np.hypot(axis[:, 0], axis[:, 1])
    vertical = s < 1e-12
    s_safe = np.where(vertical, 1.0, s)
    s_dot = np.where(
        vertical,
        np.hypot(n_dot[:, 0], n_dot[:, 1]),
        np.einsum("ij,ij->i", axis[:, :2], n_dot[:, :2]) / s_safe,
    )
    s_ddot = np.where(
        vertical,
        np.hypot(n_ddot[:, 0], n_ddot[:, 1]),
        (
            np.einsum("ij,ij->i", n_dot[:, :2], n_dot[:, :2])
            + np.einsum("ij,ij->i", axis[:, :2], n_ddot[:, :2])
            - s_dot**2
        )
        / s_safe,
    )
    theta_dot = s_dot * axis[:, 2] - s * n_dot[:, 2]
    theta_ddot = s_ddot * axis[:, 2] - s * n_ddot[:, 2]
    return theta_dot, theta_ddot


def nozzle_track(
    setup: Setup,
    alpha: float,
    phase: float,
    spin: float,
    t_s: np.ndarray,
    ignition_time: float = 0.0,
    thrust_scale: float = 1.0,
    jacobian: bool = False,
    h_max: float | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Nozzle X, Y (m) at ``t_s`` and, optionally, their exact sensitivities.

    Parameters
    ----------
    setup
        Missile and model options.
    alpha, phase
        Malalignment angle and thrust phase, rad.
    spin
        Initial spin, rev/s.
    t_s
        Sample times, s, strictly increasing.
    ignition_time
        s on the track clock.
    thrust_scale
        Factor on the thrust curve.
    jacobian
        Also return d(X, Y)/d(alpha, phase, spin, ignition_time, thrust_scale),
        propagated through the integrator as the derivative of the discrete solution.

    Returns
    -------
    xy
        (n, 2), m.
    jac
        (n, 2, 5) in m per (rad, rad, rev/s, s, 1), or None.
    """
    x0 = initial_state(spin)
    p = step_params(alpha, phase, ignition_time, thrust_scale)
    if not jacobian:
        states = run(setup, x0, p, t_s, h_max)
        return nozzle_xy(states[:, :4], setup.missile.nozzle_z_m), None
    sens0 = np.zeros((model.N_STATE, model.N_SENS))
    sens0[6, model.SENS_NAMES.index("spin")] = TWO_PI
    z = run(setup, x0, p, t_s, h_max, sens0=sens0)
    q = z[:, :4]
    sens = z[:, model.N_STATE :].reshape(len(t_s), model.N_SENS, model.N_STATE)
    dq = sens[:, :, :4].transpose(0, 2, 1)  # (n, 4, 5)
    jac = np.einsum("nij,njk->nik", nozzle_xy_jacobian(q, setup.missile.nozzle_z_m), dq)
    return nozzle_xy(q, setup.missile.nozzle_z_m), jac
