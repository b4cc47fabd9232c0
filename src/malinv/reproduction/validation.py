"""The report's Appendix II checks: malinv's forward model against exact solutions.

Two cases, each a body of its own (constant inertia, zero thrust) built in SI from the
report's slug-ft^2, lb and ft, run through :func:`malinv.dynamics.simulation.run`:

- Test 1, simple pendulum: W = 32.1 lb at 1 ft below the pivot, I' = 1.0 slug-ft^2,
  I = 0.0001 slug-ft^2, released from rest 80 deg from hanging (g = 32.1 ft/s^2). Exact
  period ``T = 4 sqrt(l/g) K(k)``, ``k = sin(theta0/2)``.
- Test 2, spinning gyroscope (a heavy symmetric top): I = 0.0625, I' = 0.5324 slug-ft^2
  about the pivot, W = 64.32 lb with the CG 0.5 ft above the pivot (m g l = 32.16 ft-lb),
  tilted theta0 = 15 deg from the upward vertical and released with theta-dot = psi-dot =
  0 and spin phi-dot0 = 7500 rpm (the case's text calls it theta-dot0). The exact
  Lagrange-top solution is computed by :func:`heavy_top`.

The report's "exact" column for Test 2 (0.068 s, 0.00374 rad, 0.655 rad/s) is the
fast-top approximation (:func:`fast_top`), not the exact solution; malinv is compared with
the exact solution, with both of the report's columns alongside. ``docs/validation.md``
derives the formulas.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import astuple, dataclass

import numpy as np
from scipy.integrate import quad
from scipy.optimize import brentq
from scipy.special import ellipk

from .. import units
from ..dynamics.integrator import StepControl
from ..dynamics.missile import Missile, Table
from ..dynamics.simulation import Setup, nutation, run
from ..errors import ComputationError

SLUG_FT2_KG_M2 = units.SLUG_KG * units.FOOT_M**2
RPM_RAD_S = 2.0 * math.pi / 60.0

# Test 1 (report units: ft, lb, slug-ft^2, ft/s^2, deg).
PENDULUM_GRAVITY_FT_S2 = 32.1
PENDULUM_LENGTH_FT = 1.0
PENDULUM_WEIGHT_LBF = 32.1
PENDULUM_ROLL_INERTIA_SLUG_FT2 = 0.0001
PENDULUM_TRANSVERSE_INERTIA_SLUG_FT2 = 1.0
PENDULUM_THETA0_DEG = 80.0

# Test 2 (same units).
TOP_GRAVITY_FT_S2 = 32.16
TOP_CG_FT = 0.5
TOP_WEIGHT_LBF = 64.32
TOP_ROLL_INERTIA_SLUG_FT2 = 0.0625
TOP_TRANSVERSE_INERTIA_SLUG_FT2 = 0.5324
TOP_THETA0_DEG = 15.0
TOP_SPIN_RPM = 7500.0

# Integration steps: both converged far below the 1e-6 target (see the tests).
PENDULUM_H_MAX_S = 0.01
TOP_H_MAX_S = 1e-4
# Coarse sample grids that bracket the turning points (at most one per interval).
PENDULUM_SAMPLES_S = np.linspace(0.0, 1.5, 31)[1:]
TOP_SAMPLES_S = np.linspace(0.0, 0.1, 51)[1:]

ZERO_THRUST = np.zeros(8)  # alpha, phase, ignition_time, thrust_scale, unbalance: no thrust
PENDULUM_CASE = "Test 1: simple pendulum"
TOP_CASE = "Test 2: spinning gyroscope"


@dataclass(frozen=True)
class TopMotion:
    """Nutation and precession of a heavy symmetric top released with theta-dot = psi-dot = 0.

    Attributes
    ----------
    nutation_period_s
        Time between successive cusps (highest points of the axis), s.
    nutation_amplitude_rad
        Peak-to-peak nutation ``theta_max - theta0``, rad.
    mean_precession_rad_s
        Precession angle advanced over one nutation period divided by the period, rad/s.
    """

    nutation_period_s: float
    nutation_amplitude_rad: float
    mean_precession_rad_s: float


def pendulum_period(length_m: float, gravity_m_s2: float, theta0_rad: float) -> float:
    """Exact period of a simple pendulum, s: ``4 sqrt(l/g) K(sin(theta0/2))``.

    Parameters
    ----------
    length_m
        Pendulum length l, m (any length unit, consistent with ``gravity_m_s2``).
    gravity_m_s2
        Gravity g, m/s^2.
    theta0_rad
        Release angle from hanging, rad (released from rest).
    """
    k = math.sin(0.5 * theta0_rad)
    return 4.0 * math.sqrt(length_m / gravity_m_s2) * float(ellipk(k * k))


def _top_parameters(
    roll_inertia_kg_m2: float,
    transverse_inertia_kg_m2: float,
    static_moment_n_m: float,
    spin_rad_s: float,
) -> tuple[float, float]:
    """``a = I omega_3 / I'`` (rad/s) and ``beta = 2 m g l / I'`` (rad^2/s^2)."""
    a = roll_inertia_kg_m2 * spin_rad_s / transverse_inertia_kg_m2
    beta = 2.0 * static_moment_n_m / transverse_inertia_kg_m2
    return a, beta


def heavy_top(
    roll_inertia_kg_m2: float,
    transverse_inertia_kg_m2: float,
    static_moment_n_m: float,
    theta0_rad: float,
    spin_rad_s: float,
) -> TopMotion:
    """Exact Lagrange-top motion from rest in theta and psi, spinning at ``spin_rad_s``.

    With ``u = cos(theta)``, ``a = I omega_3 / I'`` and ``beta = 2 m g l / I'`` the
    conserved energy and vertical angular momentum give ``u-dot^2 = f(u) =
    (u0 - u) [beta (1 - u^2) - a^2 (u0 - u)] = beta (u - u1)(u - u0)(u - u2)``, with
    ``u1 < u0 = cos(theta0) < 1 < u2``: the axis starts at a cusp (its highest point)
    and falls to ``u1``. Substituting ``u = u1 + (u0 - u1) sin^2 s``:

    - nutation period ``T = 4 K(m) / sqrt(beta (u2 - u1))``, ``m = (u0 - u1)/(u2 - u1)``;
    - amplitude ``arccos(u1) - theta0``;
    - precession over one period ``2 int_0^{pi/2} psi-dot(u) 2 ds / sqrt(beta (u2 - u))``
      with ``psi-dot = a (u0 - u) / (1 - u^2)`` (smooth in s; adaptive quadrature).

    Parameters
    ----------
    roll_inertia_kg_m2
        Inertia I about the symmetry axis, kg m^2.
    transverse_inertia_kg_m2
        Transverse inertia I' about the pivot, kg m^2.
    static_moment_n_m
        ``m g l``, N m, the CG a distance l above the pivot on the axis (> 0).
    theta0_rad
        Initial angle of the axis from the upward vertical, rad, in (0, pi).
    spin_rad_s
        Spin ``omega_3 = phi-dot0``, rad/s.

    Returns
    -------
    TopMotion
        Period (s), peak-to-peak amplitude (rad) and mean precession rate (rad/s).
    """
    if not 0.0 < theta0_rad < math.pi:
        raise ValueError(f"theta0 must be in (0, pi) rad, got {theta0_rad}")
    a, beta = _top_parameters(
        roll_inertia_kg_m2, transverse_inertia_kg_m2, static_moment_n_m, spin_rad_s
    )
    u0, sin0 = math.cos(theta0_rad), math.sin(theta0_rad)
    # u = u0 - d solves beta d^2 + (a^2 - 2 beta u0) d - beta sin^2(theta0) = 0;
    # drop = u0 - u1 (the positive root), span = u2 - u1.
    lin = a * a - 2.0 * beta * u0
    disc = math.hypot(lin, 2.0 * beta * sin0)
    drop = 2.0 * beta * sin0**2 / (lin + disc) if lin > 0 else (disc - lin) / (2.0 * beta)
    span = disc / beta
    u1 = u0 - drop
    u2 = u1 + span
    period = 4.0 * float(ellipk(drop / span)) / math.sqrt(disc)

    def precession_rate_dt_ds(s: float) -> float:
        u = u1 + drop * math.sin(s) ** 2
        psi_dot = a * drop * math.cos(s) ** 2 / ((1.0 - u) * (1.0 + u))
        return psi_dot * 2.0 / math.sqrt(beta * (u2 - u))

    half, _ = quad(precession_rate_dt_ds, 0.0, 0.5 * math.pi, epsabs=0.0, epsrel=1e-13)
    return TopMotion(
        nutation_period_s=period,
        nutation_amplitude_rad=math.acos(u1) - theta0_rad,
        mean_precession_rad_s=2.0 * half / period,
    )


def fast_top(
    roll_inertia_kg_m2: float,
    transverse_inertia_kg_m2: float,
    static_moment_n_m: float,
    theta0_rad: float,
    spin_rad_s: float,
) -> TopMotion:
    """The fast-top approximations, first order in ``eps = 2 m g l I' / (I omega_3)^2``.

    ``T = 2 pi I' / (I omega_3)``, amplitude ``eps sin(theta0)`` and precession rate
    ``m g l / (I omega_3)``. These give the report's "exact" column for Test 2
    (0.068 s, 0.00368 rad against the printed 0.00374, 0.655 rad/s). The next terms
    multiply them by ``1 + eps cos(theta0)``, ``1 + 1.5 eps cos(theta0)`` and
    ``1 + 0.5 eps cos(theta0)`` respectively. Parameters as for :func:`heavy_top`.

    Returns
    -------
    TopMotion
        Period (s), peak-to-peak amplitude (rad) and mean precession rate (rad/s).
    """
    a, beta = _top_parameters(
        roll_inertia_kg_m2, transverse_inertia_kg_m2, static_moment_n_m, spin_rad_s
    )
    return TopMotion(
        nutation_period_s=2.0 * math.pi / a,
        nutation_amplitude_rad=beta / a**2 * math.sin(theta0_rad),
        mean_precession_rad_s=0.5 * beta / a,
    )


def _body(
    name: str,
    weight_lbf: float,
    cg_z_ft: float,
    roll_inertia_slug_ft2: float,
    transverse_inertia_slug_ft2: float,
    gravity_ft_s2: float,
) -> Missile:
    """A constant-inertia body without thrust, from the report's units, in SI."""

    def constant(value: float, hold: bool = True) -> Table:
        return Table(np.array([0.0]), np.array([value]), hold=hold)

    arm_m = abs(cg_z_ft) * units.FOOT_M
    return Missile(
        name=name,
        nozzle_z_m=-arm_m,
        thrust_arm_m=arm_m,
        thrust_n=constant(0.0, hold=False),
        law="constant",
        reference_thrust_n=1.0,
        weight_n=constant(weight_lbf * units.LBF_N),
        cg_z_m=constant(cg_z_ft * units.FOOT_M),
        roll_inertia_kg_m2=constant(roll_inertia_slug_ft2 * SLUG_FT2_KG_M2),
        transverse_inertia_kg_m2=constant(transverse_inertia_slug_ft2 * SLUG_FT2_KG_M2),
        gravity_m_s2=gravity_ft_s2 * units.FOOT_M,
        description="Appendix II validation body",
    )


def pendulum_body() -> Missile:
    """Test 1's pendulum: 32.1 lb, CG 1 ft below the pivot, I' = 1, I = 0.0001 slug-ft^2."""
    return _body(
        "appendix-ii-pendulum",
        PENDULUM_WEIGHT_LBF,
        -PENDULUM_LENGTH_FT,
        PENDULUM_ROLL_INERTIA_SLUG_FT2,
        PENDULUM_TRANSVERSE_INERTIA_SLUG_FT2,
        PENDULUM_GRAVITY_FT_S2,
    )


def top_body() -> Missile:
    """Test 2's gyroscope: 64.32 lb, CG 0.5 ft above the pivot, I = 0.0625, I' = 0.5324."""
    return _body(
        "appendix-ii-gyroscope",
        TOP_WEIGHT_LBF,
        TOP_CG_FT,
        TOP_ROLL_INERTIA_SLUG_FT2,
        TOP_TRANSVERSE_INERTIA_SLUG_FT2,
        TOP_GRAVITY_FT_S2,
    )


def _tilted(theta0_rad: float, spin_rad_s: float) -> np.ndarray:
    """State turned by ``theta0_rad`` about inertial X, at rest but for body spin (rad/s)."""
    half = 0.5 * theta0_rad
    return np.array([math.cos(half), math.sin(half), 0.0, 0.0, 0.0, 0.0, spin_rad_s])


class _Trajectory:
    """A run at coarse samples; the state at any time by integrating on from a sample."""

    def __init__(self, missile: Missile, x0: np.ndarray, t_s: np.ndarray, h_max_s: float):
        self.setup = Setup(missile)
        self.control = StepControl(h_max_s=h_max_s)
        self.t_s = np.concatenate([[0.0], t_s])
        self.states = np.vstack([x0, run(self.setup, x0, ZERO_THRUST, t_s, self.control)[0]])

    def state(self, t_s: float) -> np.ndarray:
        """State at ``t_s`` (s), integrated from the nearest sample at or before it."""
        k = int(np.searchsorted(self.t_s, t_s, side="right")) - 1
        t = np.array([t_s])
        x = run(self.setup, self.states[k], ZERO_THRUST, t, self.control, t0_s=self.t_s[k])[0]
        return x[0]

    def roots(self, fn: Callable[[np.ndarray], float], count: int) -> list[float]:
        """Times (s) of the first ``count`` sign changes of ``fn(state)``, to ~1e-14 s.

        The start is itself a turning point (``fn = 0`` there); the search starts after the
        first sample interval.
        """
        values = np.array([fn(x) for x in self.states])
        brackets = np.flatnonzero(values[1:-1] * values[2:] < 0) + 1
        if len(brackets) < count:
            raise ComputationError(
                f"validation: found {len(brackets)} turning points, expected {count}"
            )
        return [
            brentq(lambda t: fn(self.state(t)), self.t_s[k], self.t_s[k + 1], xtol=1e-14)
            for k in brackets[:count]
        ]


def _pitch_rate(x: np.ndarray) -> float:
    """Body rate about x' (rad/s): zero at the pendulum's turning points."""
    return float(x[4])


def _axis_rise_rate(x: np.ndarray) -> float:
    """d/dt of the axis' vertical component cos(theta), 1/s: zero at nutation turning points.

    ``d(Z . R e_z)/dt = (R^T Z) . (w x e_z) = up_x w_y - up_y w_x``.
    """
    w, qx, qy, qz = x[:4]
    up_x = 2.0 * (qx * qz - w * qy)
    up_y = 2.0 * (qy * qz + w * qx)
    return float(up_x * x[5] - up_y * x[4])


def _precession_angle(x: np.ndarray) -> float:
    """Azimuth psi of the axis (rad), psi = 0 for a tilt about +X (axis toward -Y)."""
    w, qx, qy, qz = x[:4]
    return math.atan2(2.0 * (qx * qz + w * qy), -2.0 * (qy * qz - w * qx))


def measure_pendulum_period(h_max_s: float = PENDULUM_H_MAX_S) -> float:
    """malinv's period of Test 1's pendulum, s.

    Released from rest at 80 deg (a turn about inertial X); the period is the second zero
    of the body rate w_x after release (the first is the far turning point).

    Parameters
    ----------
    h_max_s
        Largest integration step, s.
    """
    x0 = _tilted(math.radians(PENDULUM_THETA0_DEG), 0.0)
    track = _Trajectory(pendulum_body(), x0, PENDULUM_SAMPLES_S, h_max_s)
    return track.roots(_pitch_rate, 2)[1]


def measure_top(h_max_s: float = TOP_H_MAX_S) -> TopMotion:
    """malinv's nutation and precession of Test 2's gyroscope.

    Tilted 15 deg about inertial X and spinning at 7500 rpm about z'. The turning points
    are the zeros of d cos(theta)/dt: the lowest point (amplitude ``theta - theta0``) and
    the next cusp (the period); the mean precession rate is the axis' azimuth there over
    the period.

    Parameters
    ----------
    h_max_s
        Largest integration step, s.

    Returns
    -------
    TopMotion
        Period (s), peak-to-peak amplitude (rad) and mean precession rate (rad/s).
    """
    theta0 = math.radians(TOP_THETA0_DEG)
    x0 = _tilted(theta0, TOP_SPIN_RPM * RPM_RAD_S)
    track = _Trajectory(top_body(), x0, TOP_SAMPLES_S, h_max_s)
    t_low, t_cusp = track.roots(_axis_rise_rate, 2)
    theta_low = float(nutation(track.state(t_low)[None, :4])[0])
    return TopMotion(
        nutation_period_s=t_cusp,
        nutation_amplitude_rad=theta_low - theta0,
        mean_precession_rad_s=_precession_angle(track.state(t_cusp)) / t_cusp,
    )


def exact_top() -> TopMotion:
    """The exact motion of Test 2's gyroscope (:func:`heavy_top` with the case's data)."""
    return heavy_top(
        TOP_ROLL_INERTIA_SLUG_FT2 * SLUG_FT2_KG_M2,
        TOP_TRANSVERSE_INERTIA_SLUG_FT2 * SLUG_FT2_KG_M2,
        TOP_WEIGHT_LBF * units.LBF_N * TOP_CG_FT * units.FOOT_M,
        math.radians(TOP_THETA0_DEG),
        TOP_SPIN_RPM * RPM_RAD_S,
    )


def exact_pendulum_period() -> float:
    """The exact period of Test 1's pendulum, s (1.2614671 s)."""
    return pendulum_period(
        PENDULUM_LENGTH_FT * units.FOOT_M,
        PENDULUM_GRAVITY_FT_S2 * units.FOOT_M,
        math.radians(PENDULUM_THETA0_DEG),
    )


# Test 2's quantities in TopMotion's field order: (quantity, unit, report exact, report computed).
TOP_REPORT = (
    ("nutation period", "s", 0.068, 0.069),
    ("nutation amplitude", "rad", 0.00374, 0.00378),
    ("mean precession rate", "rad/s", 0.655, 0.642),
)


def _row(
    case: str,
    quantity: str,
    unit: str,
    report_exact: float,
    report_computed: float,
    ours: float,
    exact: float,
) -> dict:
    return {
        "case": case,
        "quantity": quantity,
        "unit": unit,
        "report_exact": report_exact,
        "report_computed": report_computed,
        "malinv": ours,
        "exact": exact,
        "rel_error": abs(ours - exact) / abs(exact),
    }


def validate() -> list[dict]:
    """Run Appendix II's cases through malinv's model and compare with exact solutions.

    Returns
    -------
    list of dict
        One dict per compared quantity, with the keys ``case``, ``quantity``, ``unit``
        (``"s"``, ``"rad"`` or ``"rad/s"``; all values below are in it),
        ``report_exact`` and ``report_computed`` (the report's two columns),
        ``malinv`` (measured on malinv's simulation), ``exact`` (computed here) and
        ``rel_error = |malinv - exact| / |exact|``.
    """
    period = (measure_pendulum_period(), exact_pendulum_period())
    rows = [_row(PENDULUM_CASE, "period", "s", 1.2615, 1.2618, *period)]
    measured, exact = astuple(measure_top()), astuple(exact_top())
    for report, ours, value in zip(TOP_REPORT, measured, exact, strict=True):
        rows.append(_row(TOP_CASE, *report, ours, value))
    return rows


def format_table(rows: list[dict]) -> str:
    """An aligned plain-text table of :func:`validate`'s rows.

    Columns: case, quantity, unit, report exact, report computed, malinv, exact,
    rel. error. malinv and exact values are printed to 10 significant digits.
    """
    header = (
        "case",
        "quantity",
        "unit",
        "report exact",
        "report computed",
        "malinv",
        "exact",
        "rel. error",
    )
    body = [
        (
            r["case"],
            r["quantity"],
            r["unit"],
            f"{r['report_exact']:g}",
            f"{r['report_computed']:g}",
            f"{r['malinv']:.10g}",
            f"{r['exact']:.10g}",
            f"{r['rel_error']:.1e}",
        )
        for r in rows
    ]
    widths = [max(len(line[i]) for line in (header, *body)) for i in range(len(header))]
    numeric = range(3, len(header))

    def line(cells: tuple[str, ...]) -> str:
        return "  ".join(
            c.rjust(w) if i in numeric else c.ljust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        ).rstrip()

    rule = "  ".join("-" * w for w in widths)
    return "\n".join([line(header), rule, *(line(cells) for cells in body)])
