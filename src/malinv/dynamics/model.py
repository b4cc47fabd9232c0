"""The tethered missile as a CasADi model: dynamics, one integrator step, sensitivities.

State (SI): ``x = (q_w, q_x, q_y, q_z, w_x, w_y, w_z)``, the unit quaternion that
rotates body vectors into inertial ones and the body angular rates (rad/s). The
quaternion keeps the attitude free of the Euler-angle singularity at theta = 0.

The body turns about the fixed pivot under

    J w' = M - k_rate J' w - w x (J w)

with J(t) the inertia about the pivot (axisymmetric, plus the parallel-axis terms of a
CG offset), ``k_rate`` the switch for the report's inertia-rate terms (eqs. 14-16), and
M the sum of

- the malalignment moment ``f_u T(t) L_t sin(alpha_eff) (cos phase, sin phase, 0)``;
- gravity ``f_u r_cg x R^T (0, 0, -W)``, written with the static moment ``S = W z_cg``;
- pivot damping ``-(c_t w_x, c_t w_y, c_r w_z)`` and regularised Coulomb friction.

``f_u`` is 1 for consistent units and 1/12 for the report's arithmetic.

Everything time-varying (thrust, weight, CG, inertias) is linear in time between
table knots, so a step takes the coefficients of its segment as data. One compiled
function therefore serves every missile and every track.

Per-step data ``d`` (length ``N_STEP_DATA``):
``(t_u, t_v, h_u, h_v, T0, T1, W0, W1, S0, S1, S2, Ir0, Ir1, It0, It1)``. The step
starts at ``t = t_u + t_v t_ign`` and lasts ``h = h_u + h_v t_ign`` (nodes tied to
thrust knots move with the ignition time). At table time ``tau = t - t_ign`` thrust T,
weight W and the inertias are ``c0 + c1 tau``; the static moment ``S = W z_cg`` is
``S0 + S1 tau + S2 tau^2`` (the product of linear W and z_cg, or the report's eq. 63).

Parameters ``p = (alpha, phase, t_ign, thrust_scale)`` are differentiated; constants
``c`` (``N_CONST``) are not.
"""

from __future__ import annotations

import casadi as ca

from . import _tableau

N_STATE = 7
N_PARAM = 4
N_SENS = 5  # sensitivity columns: alpha, phase, spin, ignition_time, thrust_scale
SENS_NAMES = ("alpha", "phase", "spin", "ignition_time", "thrust_scale")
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
    "cg_offset_x_m",
    "cg_offset_y_m",
    "gravity_m_s2",
)
N_CONST = len(CONST_NAMES)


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


def inertia_and_loads(tau: ca.SX, seg: ca.SX, c: ca.SX) -> tuple[ca.SX, ...]:
    """Mass properties at table time ``tau`` from segment coefficients ``seg``.

    Returns the inertia tensor about the pivot (kg m^2) and its time derivative
    (kg m^2/s), the nominal thrust (N), the weight (N) and the static moment
    ``W z_cg`` (N m).
    """
    thrust = seg[0] + seg[1] * tau
    weight, weight_rate = seg[2] + seg[3] * tau, seg[3]
    static = seg[4] + (seg[5] + seg[6] * tau) * tau
    static_rate = seg[5] + 2 * seg[6] * tau
    i_roll = seg[7] + seg[8] * tau
    i_trans = seg[9] + seg[10] * tau
    ex, ey, g = c[9], c[10], c[11]
    # Parallel-axis terms of a lateral CG offset e = (ex, ey, 0): the axisymmetric
    # body, whose inertia about the pivot is given, moved sideways by e as a whole.
    # With m = W/g and z_cg = S/W: m (|e|^2 1 - e e^T) - m z_cg (a e^T + e a^T).
    e = ca.vertcat(ex, ey, 0)
    axis = ca.vertcat(0, 0, 1)
    ee = ca.dot(e, e) * ca.SX.eye(3) - e @ e.T
    ae = axis @ e.T + e @ axis.T
    inertia = ca.diag(ca.vertcat(i_trans, i_trans, i_roll)) + (weight * ee - static * ae) / g
    inertia_rate = (
        ca.diag(ca.vertcat(seg[10], seg[10], seg[8])) + (weight_rate * ee - static_rate * ae) / g
    )
    return inertia, inertia_rate, thrust, weight, static


def rotation(q: ca.SX) -> ca.SX:
    """Rotation matrix (body to inertial) of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return ca.vertcat(
        ca.horzcat(1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        ca.horzcat(2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        ca.horzcat(2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def rhs(x: ca.SX, tau: ca.SX, p: ca.SX, c: ca.SX, seg: ca.SX) -> ca.SX:
    """Time derivative of the state at table time ``tau``."""
    q, w = x[0:4], x[4:7]
    alpha, phase, scale = p[0], p[1], p[3]
    arm, law0, law1, factor, k_rate = c[0], c[1], c[2], c[3], c[4]
    c_t, c_r, tau_f, w_f = c[5], c[6], c[7], c[8]

    inertia, inertia_rate, thrust_nominal, weight, static = inertia_and_loads(tau, seg, c)
    thrust = scale * thrust_nominal
    alpha_eff = alpha * (law0 + law1 * thrust)  # CONVENTIONS: alpha T(t) / T_ref
    m_thrust = thrust * arm * ca.sin(alpha_eff) * ca.vertcat(ca.cos(phase), ca.sin(phase), 0)

    up_body = ca.vertcat(
        2 * (q[1] * q[3] - q[0] * q[2]),
        2 * (q[2] * q[3] + q[0] * q[1]),
        1 - 2 * (q[1] * q[1] + q[2] * q[2]),
    )
    offset = ca.vertcat(c[9], c[10], 0)
    m_gravity = -weight * _cross(offset, up_body) - static * ca.vertcat(-up_body[1], up_body[0], 0)
    speed = ca.sqrt(ca.dot(w, w) + w_f * w_f)
    m_pivot = -ca.vertcat(c_t * w[0], c_t * w[1], c_r * w[2]) - tau_f * w / speed

    torque = (
        factor * (m_thrust + m_gravity)
        + m_pivot
        - k_rate * (inertia_rate @ w)
        - _cross(w, inertia @ w)
    )
    if all(inertia[i, j].is_zero() for i in range(3) for j in range(3) if i != j):
        w_dot = torque * (1 / ca.diag(inertia))  # ideal stand: no products of inertia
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

    def stage(c_i: float, row: tuple, stages: list[ca.SX]) -> ca.SX:
        xi = x
        for j, a_ij in row:
            xi = xi + (h * a_ij) * stages[j]
        return rhs(xi, tau0 + c_i * h, p, c, seg)

    stages: list[ca.SX] = []
    for c_i, row in zip(_tableau.C, _tableau.A, strict=True):
        stages.append(stage(c_i, row, stages))
    increment = 0
    for b_i, k_i in zip(_tableau.B, stages, strict=True):
        if b_i != 0.0:
            increment = increment + b_i * k_i
    x_next = x + h * increment

    stages.append(rhs(x_next, tau0 + h, p, c, seg))  # f at the end of the step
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


# Constants that are zero for an ideal stand (no pivot damping or friction, no CG
# offset). The "ideal" variant of the functions is built with them as literal zeros,
# so CasADi folds their terms away: the same equations, about half the operations.
IDEAL_ZERO = (5, 6, 7, 9, 10)


def is_ideal(c: object) -> bool:
    """Whether the constants ``c`` have every ``IDEAL_ZERO`` entry at zero."""
    return all(float(c[i]) == 0.0 for i in IDEAL_ZERO)  # type: ignore[index]


# Sensitivity directions of the compiled step variants. ``sens5`` carries all five;
# ``sens2`` (alpha, spin) serves the default fit on an ideal stand, where the phase
# sensitivity follows from the rotational symmetry (see malinv.dynamics.integrator).
SENS_VARIANTS = {"sens5": SENS_NAMES, "sens2": ("alpha", "spin")}
_PARAM_INDEX = {"alpha": 0, "phase": 1, "ignition_time": 2, "thrust_scale": 3}


def build_functions(ideal: bool = False) -> dict[str, ca.Function]:
    """CasADi functions of the model: the step, its sensitivity steps, the rhs.

    With ``ideal`` the constants in ``IDEAL_ZERO`` are taken as zero (the inputs stay,
    unused), which makes a smaller, faster function for the common case.

    - ``step(x, p, c, d) -> (x_next, vec(F))``, F the dense-output coefficients;
    - ``sens5``, ``sens2`` ``(z, p, c, d) -> (z_next, [vec(F); vec(dF)])`` with
      ``z = [x; vec(S)]``, S the 7 x k sensitivity of x along the directions of
      ``SENS_VARIANTS`` (spin enters through the initial S), propagated as the exact
      derivative of the discrete step, and dF (49 x k) the derivative of F along them;
    - ``rhs(x, t, p, c, d) -> x_dot`` at track time t (for derived outputs).
    """
    x = ca.SX.sym("x", N_STATE)
    p = ca.SX.sym("p", N_PARAM)
    c_in = ca.SX.sym("c", N_CONST)
    d = ca.SX.sym("d", N_STEP_DATA)
    c = ca.vertcat(*[0 if ideal and i in IDEAL_ZERO else c_in[i] for i in range(N_CONST)])
    x_next, dense = rk_step(x, p, c, d)
    out = {
        "step": ca.Function(
            "step", [x, p, c_in, d], [x_next, ca.vec(dense)], ["x", "p", "c", "d"], ["x_next", "F"]
        )
    }
    for name, directions in SENS_VARIANTS.items():
        k = len(directions)
        sens = ca.SX.sym("S", N_STATE, k)
        seed_p = ca.SX.zeros(N_PARAM, k)
        for j, direction in enumerate(directions):
            if direction in _PARAM_INDEX:
                seed_p[_PARAM_INDEX[direction], j] = 1
        seeds = ca.vertcat(sens, seed_p)
        sens_next = ca.jtimes(x_next, ca.vertcat(x, p), seeds)
        dense_sens = ca.jtimes(ca.vec(dense), ca.vertcat(x, p), seeds)
        z = ca.vertcat(x, ca.vec(sens))
        out[name] = ca.Function(
            name,
            [z, p, c_in, d],
            [ca.vertcat(x_next, ca.vec(sens_next)), ca.vertcat(ca.vec(dense), ca.vec(dense_sens))],
            ["z", "p", "c", "d"],
            ["z_next", "F"],
        )

    t = ca.SX.sym("t")
    tau = t - p[2]
    x_dot = rhs(x, tau, p, c, d[4:])
    out["rhs"] = ca.Function(
        "rhs", [x, t, p, c_in, d], [x_dot], ["x", "t", "p", "c", "d"], ["x_dot"]
    )
    return out
