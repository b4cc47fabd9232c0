"""The forward model in plain numpy, integrated by scipy's adaptive DOP853.

The same equations as :func:`malinv.dynamics.model.rhs` (state, units and parameters as there),
written without CasADi, so the benchmarks can compare malinv against a conventional
``solve_ivp`` implementation of the same model. Mass properties and thrust come from
:meth:`malinv.dynamics.simulation.Setup.segments`, evaluated at table time ``tau = t - t_ign``
on the interval ``np.searchsorted(knots, tau, side="right")`` (right-continuous at
the knots), so both implementations see identical tables.

Used by ``bench_simulate.py`` (speed and accuracy of one simulation) and by the fit
benchmark (least squares with finite differences over :func:`baseline_simulate`).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from malinv.dynamics.simulation import Setup


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors (``np.cross`` is ~10x slower on these)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def mass_properties(
    tau: float, seg: np.ndarray, c: np.ndarray, unbalance: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, float, float, float]:
    """Mass properties and thrust at table time ``tau`` on one interval.

    Parameters
    ----------
    tau
        Table time (s from ignition).
    seg
        The interval's coefficients ``(T0, T1, W0, W1, S0, S1, S2, Ir0, Ir1, It0, It1)``
        (a row of the second output of :meth:`~malinv.dynamics.simulation.Setup.segments`).
    c
        The model's constants (:meth:`~malinv.dynamics.simulation.Setup.constants`).
    unbalance
        ``(cg_offset_x, cg_offset_y, tilt_x, tilt_y)`` (m, m, rad, rad); default none.

    Returns
    -------
    inertia : numpy.ndarray
        (3, 3) inertia tensor about the pivot, kg m^2: the central inertia
        ``diag(I_tc, I_tc, I_r)`` turned by the tilt's rotation (scipy's), plus
        ``m (|r|^2 1 - r r^T)`` for the CG at ``r = (e_x, e_y, z_cg)``.
    inertia_rate : numpy.ndarray
        (3, 3) its time derivative, kg m^2/s.
    thrust : float
        Nominal thrust, N.
    weight : float
        Weight, N.
    static : float
        Static moment ``W z_cg``, N m.
    """
    ex, ey, tx, ty = (0.0, 0.0, 0.0, 0.0) if unbalance is None else unbalance
    thrust = seg[0] + seg[1] * tau
    weight, weight_rate = seg[2] + seg[3] * tau, seg[3]
    static = seg[4] + (seg[5] + seg[6] * tau) * tau
    static_rate = seg[5] + 2.0 * seg[6] * tau
    i_roll, i_roll_rate = seg[7] + seg[8] * tau, seg[8]
    i_trans, i_trans_rate = seg[9] + seg[10] * tau, seg[10]
    g = c[9]
    m, m_rate = weight / g, weight_rate / g
    z = static / weight
    z_rate = (static_rate * weight - static * weight_rate) / weight**2
    central = np.diag([i_trans - m * z * z] * 2 + [i_roll])
    central_rate = np.diag([i_trans_rate - m_rate * z * z - 2.0 * m * z * z_rate] * 2
                           + [i_roll_rate])  # fmt: skip
    turn = Rotation.from_rotvec([tx, ty, 0.0]).as_matrix()
    r, r_rate = np.array([ex, ey, z]), np.array([0.0, 0.0, z_rate])
    shift = r @ r * np.eye(3) - np.outer(r, r)
    shift_rate = 2.0 * (r @ r_rate) * np.eye(3) - np.outer(r_rate, r) - np.outer(r, r_rate)
    inertia = turn @ central @ turn.T + m * shift
    inertia_rate = turn @ central_rate @ turn.T + m_rate * shift + m * shift_rate
    return inertia, inertia_rate, thrust, weight, static


def rhs(x: np.ndarray, tau: float, p: np.ndarray, c: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """Time derivative of the state at table time ``tau`` (as :func:`malinv.dynamics.model.rhs`).

    Parameters
    ----------
    x
        State ``(q_w, q_x, q_y, q_z, w_x, w_y, w_z)``: the unit quaternion rotating body
        vectors into inertial ones and the body rates, rad/s.
    tau
        Table time (s from ignition).
    p
        Parameters ``(alpha, phase, ignition_time, thrust_scale, cg_offset_x, cg_offset_y,
        tilt_x, tilt_y)`` (rad, rad, s, 1, m, m, rad, rad).
    c
        The model's constants (:meth:`~malinv.dynamics.simulation.Setup.constants`).
    seg
        Coefficients of the table interval holding ``tau`` (see :func:`mass_properties`).

    Returns
    -------
    numpy.ndarray
        (7,) state derivative.
    """
    qw, qx, qy, qz = x[0], x[1], x[2], x[3]
    w = x[4:7]
    alpha, phase, scale = p[0], p[1], p[3]
    arm, law0, law1, factor, k_rate = c[0], c[1], c[2], c[3], c[4]
    c_t, c_r, tau_f, w_f = c[5], c[6], c[7], c[8]

    inertia, inertia_rate, thrust_nominal, weight, static = mass_properties(tau, seg, c, p[4:8])
    alpha_eff = alpha * (law0 + law1 * thrust_nominal)
    m_thrust = scale * thrust_nominal * arm * math.sin(alpha_eff)
    m_thrust_xyz = np.array([m_thrust * math.cos(phase), m_thrust * math.sin(phase), 0.0])

    # The inertial vertical in body axes: the third row of the rotation matrix.
    up = np.array(
        [
            2.0 * (qx * qz - qw * qy),
            2.0 * (qy * qz + qw * qx),
            1.0 - 2.0 * (qx * qx + qy * qy),
        ]
    )
    offset = np.array([p[4], p[5], 0.0])
    m_gravity = -weight * _cross(offset, up) - static * np.array([-up[1], up[0], 0.0])
    speed = math.sqrt(w @ w + w_f * w_f)
    m_pivot = -np.array([c_t, c_t, c_r]) * w - (tau_f / speed) * w

    torque = (
        factor * (m_thrust_xyz + m_gravity)
        + m_pivot
        - k_rate * (inertia_rate @ w)
        - _cross(w, inertia @ w)
    )
    w_dot = np.linalg.solve(inertia, torque)

    wx, wy, wz = w[0], w[1], w[2]
    return np.array(
        [
            0.5 * (-qx * wx - qy * wy - qz * wz),
            0.5 * (qw * wx + qy * wz - qz * wy),
            0.5 * (qw * wy + qz * wx - qx * wz),
            0.5 * (qw * wz + qx * wy - qy * wx),
            w_dot[0],
            w_dot[1],
            w_dot[2],
        ]
    )


def baseline_simulate(
    setup: Setup,
    alpha: float,
    phase: float,
    spin: float,
    t: np.ndarray,
    ignition_time: float = 0.0,
    thrust_scale: float = 1.0,
    rtol: float = 1e-10,
    atol: float = 1e-12,
    split: bool = False,
    unbalance: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
    x0: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Nozzle track of a firing, by ``solve_ivp`` (DOP853) over the numpy model.

    The integration starts at t = 0 from ``x0``, by default the hanging rest state with
    spin about the axis (as :func:`malinv.dynamics.simulation.simulate` for a balanced
    missile).

    Parameters
    ----------
    setup
        Missile, unit system and inertia-rate switch.
    alpha
        Malalignment angle, rad.
    phase
        Thrust phase, rad.
    spin
        Initial spin rate, rev/s.
    t
        Sample times, s: strictly increasing, ``t[0] >= 0``.
    ignition_time
        Ignition on the track clock, s.
    thrust_scale
        Factor on the thrust curve.
    rtol, atol
        ``solve_ivp`` tolerances on the state (quaternion and rad/s).
    split
        If true, integrate piecewise between the thrust and mass-property knots
        (shifted by the ignition time), each piece on one table interval, so that no
        step crosses a jump or a kink (for tight reference solutions). If false, one
        adaptive integration over the whole span, which has to find the jumps by step
        rejection.
    unbalance
        ``(cg_offset_x, cg_offset_y, tilt_x, tilt_y)`` (m, m, rad, rad).
    x0
        The state at t = 0 (default: hanging straight, spinning).

    Returns
    -------
    x_m, y_m : numpy.ndarray
        Inertial X and Y of the nozzle exit at ``t``, m.

    Raises
    ------
    ValueError
        If ``t`` is not strictly increasing from ``t[0] >= 0``.
    RuntimeError
        If ``solve_ivp`` fails.
    """
    t = np.asarray(t, float)
    if t.ndim != 1 or t.size == 0 or t[0] < 0.0 or np.any(np.diff(t) <= 0.0):
        raise ValueError("sample times must be strictly increasing from t[0] >= 0")
    knots, coeffs = setup.segments()
    c = setup.constants()
    p = np.array([alpha, phase, ignition_time, thrust_scale, *unbalance])
    if x0 is None:
        x0 = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0 * math.pi * spin])

    if split:
        knot_t = knots + ignition_time
        inner = knot_t[(knot_t > 0.0) & (knot_t < t[-1])]
        bounds = np.concatenate([[0.0], inner, [t[-1]]])
    else:
        bounds = np.array([0.0, t[-1]])
    if t[-1] == 0.0:
        bounds = bounds[:1]  # one sample at t = 0: the initial state, nothing to integrate

    def fun(time: float, x: np.ndarray, row: np.ndarray | None) -> np.ndarray:
        tau = time - ignition_time
        seg = coeffs[np.searchsorted(knots, tau, side="right")] if row is None else row
        return rhs(x, tau, p, c, seg)

    states = np.empty((7, t.size))
    states[:, t <= 0.0] = x0[:, None]
    x_start = x0
    for start, end in itertools.pairwise(bounds):
        # A piece lies on one table interval: take it at the midpoint, not at the ends.
        mid_tau = 0.5 * (start + end) - ignition_time
        row = coeffs[np.searchsorted(knots, mid_tau, side="right")] if split else None
        inside = (t > start) & (t <= end)
        t_piece = t[inside]
        t_eval = t_piece if t_piece.size and t_piece[-1] == end else np.append(t_piece, end)
        sol = solve_ivp(
            fun, (start, end), x_start, "DOP853", t_eval, args=(row,), rtol=rtol, atol=atol
        )
        if not sol.success:
            raise RuntimeError(f"solve_ivp failed on [{start}, {end}] s: {sol.message}")
        states[:, inside] = sol.y[:, : t_piece.size]
        x_start = sol.y[:, -1]

    qw, qx, qy, qz = states[:4]
    nozzle_z = setup.missile.nozzle_z_m
    return nozzle_z * 2.0 * (qx * qz + qw * qy), nozzle_z * 2.0 * (qy * qz - qw * qx)
