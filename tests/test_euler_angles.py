"""The quaternion model against the report's Euler-angle equations (eqs. 31-33 as the
Appendix I listing codes them), integrated independently with SciPy, away from the
singular start theta = 0: the same moments, the same motion."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from malinv.dynamics.integrator import nozzle_xy
from malinv.dynamics.missile import load_missile
from malinv.dynamics.simulation import Setup, run, step_params
from malinv.units import FOOT_M, INCH_M

ALPHA, SPIN, THETA0, T_END = 3e-3, 5.0, 0.1, 1.0  # rad, rev/s, rad, s


def _euler_track(missile, moment_factor: float, t: np.ndarray) -> np.ndarray:
    """Nozzle X, Y (m) from eqs. 31-33 (no inertia rates, no roll moment), the 3-1-3
    angles starting at theta = THETA0, psi = phi = 0, spinning at SPIN."""
    knots, coeffs = missile.segments()

    def rhs(time: float, y: np.ndarray) -> list[float]:
        th, _, ph, thd, psd, phd = y
        row = coeffs[int(np.searchsorted(knots, time, side="right"))]
        thrust = row[0] + row[1] * time
        static = row[4] + row[5] * time + row[6] * time**2  # W R_gz, the report's m
        roll, transverse = row[7] + row[8] * time, row[9] + row[10] * time
        alpha = ALPHA * thrust / missile.reference_thrust_n  # the proportional law
        mx = moment_factor * thrust * missile.thrust_arm_m * math.sin(alpha)  # phase 0
        mu, eps, rho = math.sin(th), math.cos(ph), math.sin(ph)
        v, lam = psd * math.cos(th), psd * math.sin(th)
        thdd = (mx * eps + moment_factor * static * mu
                + (transverse * v - roll * (phd + v)) * lam) / transverse  # fmt: skip
        psdd = (mx * rho + (roll * (phd + v) - 2 * transverse * v) * thd) / (transverse * mu)
        phdd = -(psdd * math.cos(th) - thd * lam)
        return [thd, psd, phd, thdd, psdd, phdd]

    y = np.array([THETA0, 0.0, 0.0, 0.0, 0.0, 2 * math.pi * SPIN])
    edges = [0.0, *[k for k in knots if 0 < k < T_END], T_END]
    rows = []
    for a, b in itertools.pairwise(edges):  # split at every knot
        inside = t[(t >= a) & ((t < b) | (b == T_END))]
        sol = solve_ivp(rhs, (a, b), y, method="DOP853", rtol=1e-13, atol=1e-15,
                        t_eval=inside, dense_output=True)  # fmt: skip
        rows.append(sol.y.T)
        y = sol.sol(b)
    th, ps = np.concatenate(rows)[:, :2].T
    z = missile.nozzle_z_m  # R = Rz(psi) Rx(theta) Rz(phi) applied to (0, 0, z)
    return np.stack([z * np.sin(ps) * np.sin(th), -z * np.cos(ps) * np.sin(th)], axis=1)


@pytest.mark.parametrize(("units", "factor"), [("consistent", 1.0), ("report", INCH_M / FOOT_M)])
def test_the_quaternion_model_is_the_euler_angle_equations_away_from_theta_zero(units, factor):
    m = load_missile("report-typical")
    t = np.linspace(0.0, T_END, 1001)
    euler = _euler_track(m, factor, t)
    h = THETA0 / 2  # the quaternion of a tilt THETA0 about x, and the spin about the axis
    x0 = np.array([math.cos(h), math.sin(h), 0.0, 0.0, 0.0, 0.0, 2 * math.pi * SPIN])
    states, _ = run(Setup(m, units), x0, step_params(ALPHA, 0.0, 0.0, 1.0), t)
    gap = np.hypot(*(nozzle_xy(states[:, :4], m.nozzle_z_m) - euler).T).max() / INCH_M
    assert np.hypot(*euler.T).max() / INCH_M > 10.0  # a swing of 10+ in, not a rest
    assert gap < 5e-12  # measured 2.5e-12 in (consistent), 1.5e-13 in (report units)
