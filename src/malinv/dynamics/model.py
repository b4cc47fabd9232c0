"""The tethered missile as a CasADi model: dynamics, one integrator step, sensitivities.

State (SI): ``x = (q_w, q_x, q_y, q_z, w_x, w_y, w_z)``, the unit quaternion that
rotates body vectors into inertial ones and the body angular rates (rad/s). The
quaternion keeps the attitude free of the Euler-angle singularity at theta = 0.

The body turns about the fixed pivot under

    J w' = M - k_rate J' w - w x (J w)

with J(t) the inertia about the pivot, ``k_rate`` the switch for the report's
inertia-rate terms (eqs. 14-16), and M the sum of

- the malalignment moment ``f_u T(t) L_t sin(alpha_eff) (cos phase, sin phase, 0)``;
- gravity ``f_u r x R^T (0, 0, -W)`` at the CG ``r = (e_x, e_y, z_cg)``, written with
  the static moment ``S = W z_cg``;
- pivot damping ``-(c_t w_x, c_t w_y, c_r w_z)`` and regularised Coulomb friction.

``f_u`` is 1 for consistent units and 1/12 for the report's arithmetic.

The unbalance (CONVENTIONS "Unbalance") enters J and the gravity moment. The CG is
offset from the axis by ``e = (e_x, e_y, 0)`` (static unbalance), and the principal
axes of inertia through the CG are those of x'y'z' turned by the rotation vector
``(tilt_x, tilt_y, 0)`` (dynamic unbalance): the central inertia is
``R_tilt diag(I_tc, I_tc, I_r) R_tilt^T`` with ``I_tc = I_t - m z_cg^2`` the central
transverse inertia, and the inertia about the pivot adds ``m (|r|^2 1 - r r^T)``.
With ``n = R_tilt z`` the tilted axis, that is

    J = diag(I_t, I_t, I_r) + m (|e|^2 1 - e e^T) - m z_cg (z e^T + e z^T)
        + (I_r - I_tc) (n n^T - z z^T),

today's CG-offset model plus a tilt term that vanishes at zero tilt. Its time
derivative follows from the same expression.

Everything time-varying (thrust, weight, CG, inertias) is linear in time between
table knots, so a step takes the coefficients of its segment as data. One compiled
function therefore serves every missile and every track.

Per-step data ``d`` (length ``N_STEP_DATA``):
``(t_u, t_v, h_u, h_v, T0, T1, W0, W1, S0, S1, S2, Ir0, Ir1, It0, It1)``. The step
starts at ``t = t_u + t_v t_ign`` and lasts ``h = h_u + h_v t_ign`` (nodes tied to
thrust knots move with the ignition time). At table time ``tau = t - t_ign`` thrust T,
weight W and the inertias are ``c0 + c1 tau``; the static moment ``S = W z_cg`` is
``S0 + S1 tau + S2 tau^2`` (the product of linear W and z_cg, or the report's eq. 63).

Parameters ``p`` (:data:`PARAM_NAMES`) are differentiated; constants ``c``
(:data:`CONST_NAMES`) are not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca

from . import _tableau

N_STATE = 7
UNBALANCE = ("cg_offset_x", "cg_offset_y", "tilt_x", "tilt_y")
PARAM_NAMES = ("alpha", "phase", "ignition_time", "thrust_scale", *UNBALANCE)
N_PARAM = len(PARAM_NAMES)
# Sensitivity directions: the step parameters and the spin (which enters through the
# initial state only).
SENS_NAMES = ("alpha", "phase", "spin", "ignition_time", "thrust_scale", *UNBALANCE)
N_SENS = len(SENS_NAMES)
N_STEP_DATA = 15
CONST_NAMES = (
    "thrust_arm_m",
    "law_c0",
    "law_c1_per_n",
    "moment_factor",
    "inertia_rates",
    "transverse_damping_n_m_s",
    "roll_damping_n_m_s",
    "friction_torque_n_m",
    "friction_rate_rad_s",
    "gravity_m_s2",
)
N_CONST = len(CONST_NAMES)
PIVOT = (5, 6, 7)  # the constants of the pivot's damping and friction
_PARAM_INDEX = {name: i for i, name in enumerate(PARAM_NAMES)}
_UNBALANCE_INDEX = tuple(_PARAM_INDEX[n] for n in UNBALANCE)
# Below this tilt (rad) cos and sin(x)/x are their Taylor series to x^12 (exact to
# double precision, and smooth through zero tilt); above it, the functions.
TILT_SERIES_RAD = 0.1


@dataclass(frozen=True)
class Stand:
    """What a compiled variant takes as literal zeros (CasADi folds their terms away).

    Attributes
    ----------
    name
        ``"balanced"``: no pivot damping or friction and no unbalance (the diagonal
        inertia of the axisymmetric body); ``"undamped"``: no pivot damping or
        friction; ``"general"``: nothing.
    pivot_free, balanced
        Whether the pivot's constants, and the four unbalance parameters, are zero.
    """

    name: str
    pivot_free: bool
    balanced: bool


STANDS = {
    "balanced": Stand("balanced", True, True),
    "undamped": Stand("undamped", True, False),
    "general": Stand("general", False, False),
}


def undamped(c: object) -> bool:
    """Whether the constants ``c`` have no pivot damping or friction."""
    return all(float(c[i]) == 0.0 for i in PIVOT)  # type: ignore[index]


def _cross(a: ca.SX, b: ca.SX) -> ca.SX:
    return ca.vertcat(
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    )


def _inv3_sym(m: ca.SX) -> ca.SX:
    """Inverse of a symmetric 3x3 matrix by its adjugate (cheap, exact)."""
    a, b, c = m[0, 0], m[0, 1], m[0, 2]
    d, e, f = m[1, 1], m[1, 2], m[2, 2]
    c00 = d * f - e * e
    c01 = c * e - b * f
    c02 = b * e - c * d
    c11 = a * f - c * c
    c12 = b * c - a * e
    c22 = a * d - b * b
    det = a * c00 + b * c01 + c * c02
    adj = ca.vertcat(
        ca.horzcat(c00, c01, c02),
        ca.horzcat(c01, c11, c12),
        ca.horzcat(c02, c12, c22),
    )
    return adj * (1 / det)


def _series(s: ca.SX, coefficients: tuple[float, ...]) -> ca.SX:
    """The polynomial sum_k coefficients[k] s^k (Horner)."""
    acc = 0
    for coefficient in reversed(coefficients):
        acc = acc * s + coefficient
    return acc


_COS = tuple((-1) ** k / float(math.factorial(2 * k)) for k in range(7))
_SINC = tuple((-1) ** k / float(math.factorial(2 * k + 1)) for k in range(7))


def tilt_axis(tilt_x: ca.SX, tilt_y: ca.SX) -> ca.SX:
    """The principal axis ``n = R z`` of the rotation vector ``(tilt_x, tilt_y, 0)``:
    ``(sinc(t) tilt_y, -sinc(t) tilt_x, cos t)`` with ``t`` the tilt angle (rad).

    Exact (Rodrigues' formula), and smooth through zero tilt: below
    ``TILT_SERIES_RAD`` the even functions are their Taylor series in ``t^2``.
    """
    s = tilt_x * tilt_x + tilt_y * tilt_y
    small = s < TILT_SERIES_RAD**2
    # The functions only where they are used: at zero tilt their derivatives would be
    # 0/0, and NaN survives a derivative's zero weight.
    angle = ca.sqrt(ca.if_else(small, TILT_SERIES_RAD**2, s))
    cos_t = ca.if_else(small, _series(s, _COS), ca.cos(angle))
    sinc_t = ca.if_else(small, _series(s, _SINC), ca.sin(angle) / angle)
    return ca.vertcat(sinc_t * tilt_y, -sinc_t * tilt_x, cos_t)


@dataclass
class Body:
    """What a step needs of the unbalance, computed once per step.

    ``e`` is the CG's lateral offset (m), ``tilt`` the matrix ``n n^T - z z^T`` of the
    tilted axis (None when balanced: both are then literal zeros).
    """

    e: ca.SX | None
    tilt: ca.SX | None


def body(p: ca.SX) -> Body:
    """The unbalance terms of the parameters ``p`` (literal zeros give None)."""
    ex, ey, tx, ty = (p[i] for i in _UNBALANCE_INDEX)
    e = None if ex.is_zero() and ey.is_zero() else ca.vertcat(ex, ey, 0)
    tilt = None
    if not (tx.is_zero() and ty.is_zero()):
        n = tilt_axis(tx, ty)
        tilt = n @ n.T - ca.diag(ca.vertcat(0, 0, 1))
    return Body(e, tilt)


def inertia_and_loads(tau: ca.SX, seg: ca.SX, c: ca.SX, b: Body) -> tuple[ca.SX, ...]:
    """Mass properties at table time ``tau`` from segment coefficients ``seg``.

    Returns the inertia tensor about the pivot (kg m^2) and its time derivative
    (kg m^2/s), the nominal thrust (N), the weight (N) and the static moment
    ``W z_cg`` (N m).
    """
    thrust = seg[0] + seg[1] * tau
    weight, weight_rate = seg[2] + seg[3] * tau, seg[3]
    static = seg[4] + (seg[5] + seg[6] * tau) * tau
    static_rate = seg[5] + 2 * seg[6] * tau
    i_roll, i_roll_rate = seg[7] + seg[8] * tau, seg[8]
    i_trans, i_trans_rate = seg[9] + seg[10] * tau, seg[10]
    g = c[9]
    inertia = ca.diag(ca.vertcat(i_trans, i_trans, i_roll))
    inertia_rate = ca.diag(ca.vertcat(i_trans_rate, i_trans_rate, i_roll_rate))
    if b.e is not None:
        # Parallel-axis terms of a lateral CG offset e = (ex, ey, 0): with m = W/g and
        # z_cg = S/W, m (|e|^2 1 - e e^T) - m z_cg (a e^T + e a^T), a the axis.
        e = b.e
        axis = ca.vertcat(0, 0, 1)
        ee = ca.dot(e, e) * ca.SX.eye(3) - e @ e.T
        ae = axis @ e.T + e @ axis.T
        inertia = inertia + (weight * ee - static * ae) / g
        inertia_rate = inertia_rate + (weight_rate * ee - static_rate * ae) / g
    if b.tilt is not None:
        # The central inertia's principal axes tilted: (I_r - I_tc)(n n^T - z z^T), with
        # the central transverse inertia I_tc = I_t - m z_cg^2 = I_t - S^2 / (W g).
        central = i_trans - static * static / (weight * g)
        central_rate = i_trans_rate - (
            2 * static * static_rate * weight - static * static * weight_rate
        ) / (weight * weight * g)
        inertia = inertia + (i_roll - central) * b.tilt
        inertia_rate = inertia_rate + (i_roll_rate - central_rate) * b.tilt
    return inertia, inertia_rate, thrust, weight, static


def rotation(q: ca.SX) -> ca.SX:
    """Rotation matrix (body to inertial) of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return ca.vertcat(
        ca.horzcat(1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        ca.horzcat(2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        ca.horzcat(2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def rhs(x: ca.SX, tau: ca.SX, p: ca.SX, c: ca.SX, seg: ca.SX, b: Body) -> ca.SX:
    """Time derivative of the state at table time ``tau``."""
    q, w = x[0:4], x[4:7]
    alpha, phase, scale = p[0], p[1], p[3]
    arm, law0, law1, factor, k_rate = c[0], c[1], c[2], c[3], c[4]
    c_t, c_r, tau_f, w_f = c[5], c[6], c[7], c[8]

    inertia, inertia_rate, thrust_nominal, weight, static = inertia_and_loads(tau, seg, c, b)
    thrust = scale * thrust_nominal
    alpha_eff = alpha * (law0 + law1 * thrust)  # CONVENTIONS: alpha T(t) / T_ref
    m_thrust = thrust * arm * ca.sin(alpha_eff) * ca.vertcat(ca.cos(phase), ca.sin(phase), 0)

    up_body = ca.vertcat(
        2 * (q[1] * q[3] - q[0] * q[2]),
        2 * (q[2] * q[3] + q[0] * q[1]),
        1 - 2 * (q[1] * q[1] + q[2] * q[2]),
    )
    m_gravity = -static * ca.vertcat(-up_body[1], up_body[0], 0)
    if b.e is not None:
        m_gravity = m_gravity - weight * _cross(b.e, up_body)
    speed = ca.sqrt(ca.dot(w, w) + w_f * w_f)
    m_pivot = -ca.vertcat(c_t * w[0], c_t * w[1], c_r * w[2]) - tau_f * w / speed

    torque = (
        factor * (m_thrust + m_gravity)
        + m_pivot
        - k_rate * (inertia_rate @ w)
        - _cross(w, inertia @ w)
    )
    if all(inertia[i, j].is_zero() for i in range(3) for j in range(3) if i != j):
        w_dot = torque * (1 / ca.diag(inertia))  # balanced: no products of inertia
    else:
        w_dot = _inv3_sym(inertia) @ torque

    q_dot = 0.5 * ca.vertcat(
        -q[1] * w[0] - q[2] * w[1] - q[3] * w[2],
        q[0] * w[0] + q[2] * w[2] - q[3] * w[1],
        q[0] * w[1] + q[3] * w[0] - q[1] * w[2],
        q[0] * w[2] + q[1] * w[1] - q[2] * w[0],
    )
    return ca.vertcat(q_dot, w_dot)


def rk_step(x: ca.SX, p: ca.SX, c: ca.SX, d: ca.SX) -> tuple[ca.SX, ca.SX]:
    """One step of the 8th-order Dormand-Prince scheme over the step in ``d``.

    Returns the state at the end of the step and the 7 x 7 coefficients ``F`` of the
    7th-order continuous extension: with ``s`` the fraction of the step,
    ``x(s) = x + F0 s + (1-s)(F1 s + s (F2 (1-s) + ...))`` evaluated as in
    :func:`malinv.dynamics.integrator.dense_value`.
    """
    t_ign = p[2]
    tau0 = d[0] + (d[1] - 1) * t_ign
    h = d[2] + d[3] * t_ign
    seg = d[4:]
    b = body(p)

    def stage(c_i: float, row: tuple, stages: list[ca.SX]) -> ca.SX:
        xi = x
        for j, a_ij in row:
            xi = xi + (h * a_ij) * stages[j]
        return rhs(xi, tau0 + c_i * h, p, c, seg, b)

    stages: list[ca.SX] = []
    for c_i, row in zip(_tableau.C, _tableau.A, strict=True):
        stages.append(stage(c_i, row, stages))
    increment = 0
    for b_i, k_i in zip(_tableau.B, stages, strict=True):
        if b_i != 0.0:
            increment = increment + b_i * k_i
    x_next = x + h * increment

    stages.append(rhs(x_next, tau0 + h, p, c, seg, b))  # f at the end of the step
    for c_i, row in zip(_tableau.C_EXTRA, _tableau.A_EXTRA, strict=True):
        stages.append(stage(c_i, row, stages))
    delta = x_next - x
    f_old, f_new = stages[0], stages[12]
    coeffs = [delta, h * f_old - delta, 2 * delta - h * (f_new + f_old)]
    for row in _tableau.D:
        acc = 0
        for j, d_rj in row:
            acc = acc + d_rj * stages[j]
        coeffs.append(h * acc)
    return x_next, ca.horzcat(*coeffs)


def _inputs(stand: Stand) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX, ca.SX, ca.SX]:
    """Symbols x, p, c, d and the p, c the model sees (literal zeros per ``stand``)."""
    x = ca.SX.sym("x", N_STATE)
    p_in = ca.SX.sym("p", N_PARAM)
    c_in = ca.SX.sym("c", N_CONST)
    d = ca.SX.sym("d", N_STEP_DATA)
    zero_p = _UNBALANCE_INDEX if stand.balanced else ()
    zero_c = PIVOT if stand.pivot_free else ()
    p = ca.vertcat(*[0 if i in zero_p else p_in[i] for i in range(N_PARAM)])
    c = ca.vertcat(*[0 if i in zero_c else c_in[i] for i in range(N_CONST)])
    return x, p_in, c_in, d, p, c


def step_function(name: str, stand: Stand) -> ca.Function:
    """``step(x, p, c, d) -> (x_next, vec(F))``, F the dense-output coefficients."""
    x, p_in, c_in, d, p, c = _inputs(stand)
    x_next, dense = rk_step(x, p, c, d)
    return ca.Function(
        name, [x, p_in, c_in, d], [x_next, ca.vec(dense)], ["x", "p", "c", "d"], ["x_next", "F"]
    )


def sensitivity_function(name: str, stand: Stand, directions: tuple[str, ...]) -> ca.Function:
    """``(z, p, c, d) -> (z_next, [vec(F); vec(dF)])`` with ``z = [x; vec(S)]``.

    S is the 7 x k sensitivity of x along ``directions`` (spin enters through the
    initial S), propagated as the exact derivative of the discrete step, and dF
    (49 x k) the derivative of F along them.
    """
    x, p_in, c_in, d, p, c = _inputs(stand)
    x_next, dense = rk_step(x, p, c, d)
    k = len(directions)
    sens = ca.SX.sym("S", N_STATE, k)
    seed_p = ca.SX.zeros(N_PARAM, k)
    for j, direction in enumerate(directions):
        if direction in _PARAM_INDEX:
            seed_p[_PARAM_INDEX[direction], j] = 1
    seeds = ca.vertcat(sens, seed_p)
    sens_next = ca.jtimes(x_next, ca.vertcat(x, p_in), seeds)
    dense_sens = ca.jtimes(ca.vec(dense), ca.vertcat(x, p_in), seeds)
    z = ca.vertcat(x, ca.vec(sens))
    return ca.Function(
        name,
        [z, p_in, c_in, d],
        [ca.vertcat(x_next, ca.vec(sens_next)), ca.vertcat(ca.vec(dense), ca.vec(dense_sens))],
        ["z", "p", "c", "d"],
        ["z_next", "F"],
    )


def rhs_function(name: str, stand: Stand) -> ca.Function:
    """``rhs(x, t, p, c, d) -> x_dot`` at track time t (for derived outputs)."""
    x, p_in, c_in, d, p, c = _inputs(stand)
    t = ca.SX.sym("t")
    x_dot = rhs(x, t - p[2], p, c, d[4:], body(p))
    return ca.Function(name, [x, t, p_in, c_in, d], [x_dot], ["x", "t", "p", "c", "d"], ["x_dot"])


def start_function(name: str) -> ca.Function:
    """The start models' algebra before ignition (mass properties held, no thrust).

    ``(y, omega, p, c, seg) -> (res, res_y, res_theta, x_whirl, x_whirl_y,
    x_whirl_theta, x_eq, x_eq_theta)`` where ``y = (u_x, u_y)`` are the body-frame
    components of the vertical ``u = (u_x, u_y, sqrt(1 - u_x^2 - u_y^2))``,
    ``omega`` the rate about it (rad/s), and ``theta = (omega, e_x, e_y, tilt_x,
    tilt_y)``:

    - ``res``: the x, y components of ``u x (omega^2 J u - f_u W r)``, zero for the
      steady whirl (Euler's equations with ``w = omega u`` constant in the body);
    - ``x_whirl``: the state of that whirl, the smallest rotation taking ``u`` to the
      vertical and ``w = omega u``;
    - ``x_eq``: hanging at the static equilibrium (``u = -r / |r|``), ``w = (0, 0,
      omega)``;

    and their Jacobians in ``y`` and ``theta``.
    """
    y = ca.SX.sym("y", 2)
    omega = ca.SX.sym("omega")
    p = ca.SX.sym("p", N_PARAM)
    c = ca.SX.sym("c", N_CONST)
    seg = ca.SX.sym("seg", N_STEP_DATA - 4)
    theta = ca.vertcat(omega, *(p[i] for i in _UNBALANCE_INDEX))
    b = body(p)
    inertia, _, _, weight, static = inertia_and_loads(ca.SX(0), seg, c, b)
    r = ca.vertcat(p[_UNBALANCE_INDEX[0]], p[_UNBALANCE_INDEX[1]], static / weight)

    def state(u: ca.SX, w: ca.SX) -> ca.SX:
        # The smallest rotation taking u to the vertical: q = (1 + u_z, u x z) normalised.
        q = ca.vertcat(1 + u[2], u[1], -u[0], 0) / ca.sqrt(2 * (1 + u[2]))
        return ca.vertcat(q, w)

    u = ca.vertcat(y[0], y[1], ca.sqrt(1 - y[0] * y[0] - y[1] * y[1]))
    res = _cross(u, omega * omega * (inertia @ u) - c[3] * weight * r)[0:2]
    x_whirl = state(u, omega * u)
    x_eq = state(-r / ca.norm_2(r), ca.vertcat(0, 0, omega))
    outs = [
        res,
        ca.jacobian(res, y),
        ca.jacobian(res, theta),
        x_whirl,
        ca.jacobian(x_whirl, y),
        ca.jacobian(x_whirl, theta),
        x_eq,
        ca.jacobian(x_eq, theta),
    ]
    return ca.Function(
        name,
        [y, omega, p, c, seg],
        outs,
        ["y", "omega", "p", "c", "seg"],
        ["res", "res_y", "res_theta", "x_whirl", "x_whirl_y", "x_whirl_theta", "x_eq",
         "x_eq_theta"],
    )  # fmt: skip
