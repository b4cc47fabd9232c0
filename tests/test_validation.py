"""Appendix II validation: exact solutions, malinv against them, and the command."""

from __future__ import annotations

import json
import math
from dataclasses import astuple

import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

from malinv import cli, units
from malinv.reproduction import validation

KEYS = {
    "case",
    "quantity",
    "unit",
    "report_exact",
    "report_computed",
    "malinv",
    "exact",
    "rel_error",
}
ROLL = validation.TOP_ROLL_INERTIA_SLUG_FT2 * validation.SLUG_FT2_KG_M2
TRANSVERSE = validation.TOP_TRANSVERSE_INERTIA_SLUG_FT2 * validation.SLUG_FT2_KG_M2
STATIC = validation.TOP_WEIGHT_LBF * units.LBF_N * validation.TOP_CG_FT * units.FOOT_M
THETA0 = math.radians(validation.TOP_THETA0_DEG)
SPIN = validation.TOP_SPIN_RPM * validation.RPM_RAD_S


def _rel(a: float, b: float) -> float:
    return abs(a - b) / abs(b)


@pytest.fixture(scope="module")
def rows() -> list[dict]:
    return validation.validate()


def test_pendulum_exact_period() -> None:
    period = validation.exact_pendulum_period()
    assert period == pytest.approx(1.2614671, abs=1e-7)
    # Independently, by the arithmetic-geometric mean: T = 2 pi sqrt(l/g) / AGM(1, cos(theta0/2)).
    a, b = 1.0, math.cos(math.radians(40.0))
    for _ in range(8):
        a, b = 0.5 * (a + b), math.sqrt(a * b)
    assert _rel(period, 2.0 * math.pi * math.sqrt(1.0 / 32.1) / a) < 1e-14


def test_top_exact_by_direct_quadrature() -> None:
    """Period, amplitude and precession from u-dot^2 = f(u) integrated directly.

    f is written from the conserved energy and momenta as a function of the drop
    ``delta = u0 - u`` (not from its factored form); the lowest point comes from bisection;
    dt = du / sqrt(f) and dpsi = psi-dot dt are integrated with
    ``delta = delta1 sin^2(tau/2)``, which removes the endpoint singularities.
    """
    u0 = math.cos(THETA0)
    l_axis = ROLL * SPIN  # I omega_3; the vertical momentum is l_axis u0 (psi-dot0 = 0)

    def f(delta: float) -> float:
        u = u0 - delta
        energy_drop = 2.0 * STATIC * delta / TRANSVERSE  # theta-dot^2 + psi-dot^2 sin^2
        return energy_drop * (1.0 - u * u) - (l_axis * delta / TRANSVERSE) ** 2

    def psi_dot(delta: float) -> float:
        u = u0 - delta
        return l_axis * delta / (TRANSVERSE * (1.0 - u * u))

    delta1 = brentq(f, 1e-9, 1.0 + u0, xtol=1e-18, rtol=1e-15)

    def dt_dtau(tau: float) -> float:
        delta = delta1 * math.sin(0.5 * tau) ** 2
        return 0.5 * delta1 * math.sin(tau) / math.sqrt(f(delta))

    def dpsi_dtau(tau: float) -> float:
        return psi_dot(delta1 * math.sin(0.5 * tau) ** 2) * dt_dtau(tau)

    half_period, _ = quad(dt_dtau, 0.0, math.pi, epsabs=0.0, epsrel=1e-10)
    half_turn, _ = quad(dpsi_dtau, 0.0, math.pi, epsabs=0.0, epsrel=1e-10)
    exact = validation.exact_top()
    assert _rel(exact.nutation_period_s, 2.0 * half_period) < 1e-9
    assert _rel(exact.nutation_amplitude_rad, math.acos(u0 - delta1) - THETA0) < 1e-9
    assert _rel(exact.mean_precession_rad_s, half_turn / half_period) < 1e-9


@pytest.mark.parametrize("spin_factor", [1.0, 2.0, 4.0])
def test_top_exact_tends_to_fast_top(spin_factor: float) -> None:
    """Exact / fast-top - 1 = k eps cos(theta0) (1 + O(eps)), eps ~ 1/spin^2."""
    spin = spin_factor * SPIN
    exact = validation.heavy_top(ROLL, TRANSVERSE, STATIC, THETA0, spin)
    fast = validation.fast_top(ROLL, TRANSVERSE, STATIC, THETA0, spin)
    eps = 2.0 * STATIC * TRANSVERSE / (ROLL * spin) ** 2
    for k, e, a in zip((1.0, 1.5, 0.5), astuple(exact), astuple(fast), strict=True):
        first_order = k * eps * math.cos(THETA0)
        assert (e / a - 1.0) / first_order == pytest.approx(1.0, abs=2.0 * eps)


def test_report_exact_column_is_fast_top(rows: list[dict]) -> None:
    fast = validation.fast_top(ROLL, TRANSVERSE, STATIC, THETA0, SPIN)
    assert round(fast.nutation_period_s, 3) == 0.068
    assert round(fast.mean_precession_rad_s, 3) == 0.655
    assert round(fast.nutation_amplitude_rad, 5) == 0.00368  # printed: 0.00374
    top = {r["quantity"]: r for r in rows if r["case"] == validation.TOP_CASE}
    assert [top[q]["report_exact"] for q in top] == [0.068, 0.00374, 0.655]
    # The exact solution differs from that column in the third digit.
    exact = validation.exact_top()
    assert round(exact.nutation_period_s, 4) == 0.0691
    assert round(exact.nutation_amplitude_rad, 5) == 0.00376
    assert round(exact.mean_precession_rad_s, 3) == 0.660


def test_heavy_top_rejects_a_vertical_start() -> None:
    with pytest.raises(ValueError, match="theta0"):
        validation.heavy_top(ROLL, TRANSVERSE, STATIC, 0.0, SPIN)


def test_malinv_agrees_with_exact(rows: list[dict]) -> None:
    assert [(r["case"], r["quantity"]) for r in rows] == [
        (validation.PENDULUM_CASE, "period"),
        (validation.TOP_CASE, "nutation period"),
        (validation.TOP_CASE, "nutation amplitude"),
        (validation.TOP_CASE, "mean precession rate"),
    ]
    # The exact column against values computed here independently (the AGM period,
    # and the direct quadrature of the top, both above), and malinv within 2e-13 of it.
    independent = [1.2614670669, 0.06910165626, 0.003755713785, 0.6597130789]
    for row, value in zip(rows, independent, strict=True):
        assert row["exact"] == pytest.approx(value, rel=1e-9), row
        assert abs(row["malinv"] - value) / value < 1e-9, row
        assert row["rel_error"] < 2e-13, row


def test_measurements_are_converged_in_the_step() -> None:
    """Halving h_max changes malinv's values far less than the 1e-6 target."""
    pendulum = validation.measure_pendulum_period()
    assert (
        _rel(validation.measure_pendulum_period(0.5 * validation.PENDULUM_H_MAX_S), pendulum)
        < 1e-10
    )
    top = astuple(validation.measure_top())
    finer = astuple(validation.measure_top(0.5 * validation.TOP_H_MAX_S))
    for a, b in zip(top, finer, strict=True):
        assert _rel(b, a) < 1e-10


def test_rows_follow_the_json_schema(rows: list[dict]) -> None:
    units_by_quantity = {
        "period": "s",
        "nutation period": "s",
        "nutation amplitude": "rad",
        "mean precession rate": "rad/s",
    }
    for row in rows:
        assert set(row) == KEYS
        assert row["unit"] == units_by_quantity[row["quantity"]]
        for key in KEYS - {"case", "quantity", "unit"}:
            assert isinstance(row[key], float)
    assert json.loads(json.dumps(rows)) == rows


def test_format_table_is_aligned(rows: list[dict]) -> None:
    lines = validation.format_table(rows).splitlines()
    assert len(lines) == 2 + len(rows)
    assert lines[0].split("  ")[0] == "case"
    for name in ("quantity", "report exact", "report computed", "malinv", "exact", "rel. error"):
        assert name in lines[0]
    assert set(lines[1]) == {"-", " "}
    assert len({len(line) for line in lines}) == 1  # numbers right-aligned to one edge
    assert lines[2].startswith(validation.PENDULUM_CASE)
    assert "1.261467067" in lines[2]


def test_cli_validate_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["validate", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert isinstance(printed, list)
    assert len(printed) == 4
    assert all(set(row) == KEYS for row in printed)
    assert all(row["rel_error"] < 1e-6 for row in printed)


def test_cli_validate_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["validate"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].startswith("case")
    assert validation.TOP_CASE in out
