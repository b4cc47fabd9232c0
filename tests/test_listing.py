"""The report's Appendix I listing against the report's numbers and malinv."""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from itertools import islice, pairwise

import numpy as np
import pytest

import malinv
from malinv.cli import main
from malinv.reproduction.listing import (
    CSV_HEADER,
    DT_S,
    ROWS,
    STEPS_PER_ROW,
    ListingTable,
    listing_csv,
    listing_steps,
    run_listing,
)

ALPHA = 5e-3
EQ57_COEFFICIENT = 0.7051


@pytest.fixture(scope="module")
def printed() -> ListingTable:
    return run_listing(ALPHA)


@pytest.fixture(scope="module")
def corrected() -> ListingTable:
    return run_listing(ALPHA, m1_segment2_coefficient=EQ57_COEFFICIENT)


def _simulate_report(spin: float, t: np.ndarray) -> np.ndarray:
    """malinv's quaternion model in the report's arithmetic: theta (rad) at t and rows."""
    times = np.concatenate([[0.0], t])
    result = malinv.simulate("report-typical", ALPHA, spin=spin, t=times, units="report")
    return result.theta[1:]


def test_table_shape_and_times(printed):
    assert len(printed.t) == ROWS == 500
    for column in (printed.theta, printed.theta_dot, printed.theta_ddot):
        assert column.shape == printed.t.shape
    assert printed.t[0] == pytest.approx(STEPS_PER_ROW * DT_S) == pytest.approx(0.002)
    assert printed.t[-1] == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(np.diff(printed.t), 0.002, atol=1e-12)
    assert printed.diverged_at is None


def test_table_is_frozen(printed):
    with pytest.raises(dataclasses.FrozenInstanceError):
        printed.diverged_at = 0.5  # type: ignore[misc]
    with pytest.raises(ValueError):
        printed.theta[0] = 1.0


def test_theta_at_one_second_with_printed_and_eq57_coefficients(printed, corrected):
    # docs/errata.md, 2: 0.2297 rad with the listing's 1.7051, 0.1734 rad with eq. 57's .7051.
    assert printed.theta[-1] == pytest.approx(0.22968, abs=1e-4)
    assert corrected.theta[-1] == pytest.approx(0.17337, abs=1e-4)


def test_matches_malinv_in_report_units_without_spin(corrected, printed):
    theta = _simulate_report(0.0, corrected.t)
    assert theta[-1] == pytest.approx(0.17340, abs=1e-5)
    # Forward Euler at dt = 1e-4 s: 3.8e-5 rad at most over the run.
    assert np.max(np.abs(corrected.theta - theta)) < 1e-4
    # The printed 1.7051 is a different missile: 0.056 rad off at 1 s.
    assert printed.theta[-1] - theta[-1] > 0.05


def test_matches_malinv_in_report_units_at_five_rps():
    # Five rev/s survives the theta = 0 singularity; then the Euler-angle equations of the
    # listing agree with malinv's quaternion model to the integration error (8e-6 rad).
    table = run_listing(ALPHA, 5.0, EQ57_COEFFICIENT)
    assert table.diverged_at is None
    theta = _simulate_report(5.0, table.t)
    assert theta.max() > 5e-3
    assert np.max(np.abs(table.theta - theta)) < 2e-5


def test_steps_follow_the_listing_order():
    steps = list(listing_steps(ALPHA))
    assert len(steps) == ROWS * STEPS_PER_ROW
    # Step 1 starts at rest with M1(0) = 0; theta moves one step after theta-dot does.
    assert steps[0].theta == steps[0].theta_dot == 0.0
    assert steps[1].theta == 0.0 < steps[1].theta_dot
    assert steps[2].theta == pytest.approx(steps[1].theta_dot * DT_S, rel=1e-12)
    # Without spin the motion stays planar: psi-double-dot is exactly zero throughout.
    assert all(s.psi_dot == 0.0 and s.phi_dot == 0.0 for s in steps)


def test_mass_properties_hold_after_burnout():
    # I3 and M4 stop at their T1 = .95 values; M1 = 0 after .95 s. Recompute A6.
    i3 = -22428.59 * 0.95 + 39196.92
    m4 = -1252.619 * 0.95**2 + 8966.3 * 0.95 - 15391.2
    steps = list(islice(listing_steps(ALPHA), 9600, 9700))
    for before, step in pairwise(steps):
        assert step.theta_ddot == pytest.approx(m4 * math.sin(before.theta) / i3, rel=1e-9)


def test_spin_sets_phi_dot_in_rad_per_s():
    first = next(listing_steps(ALPHA, 5.0))
    assert first.phi_dot == pytest.approx(2 * math.pi * 5.0)
    assert first.phi == pytest.approx(2 * math.pi * 5.0 * DT_S)


def test_psi_double_dot_skipped_while_sin_theta_is_zero_then_psi_dot_explodes():
    steps = list(islice(listing_steps(ALPHA, 10.0), 20))
    # theta is exactly 0 at the start of steps 1-3: A3 is skipped there.
    assert all(s.psi_ddot == 0.0 and s.psi_dot == 0.0 for s in steps[:3])
    # docs/errata.md, 11: psi-dot 1.7e3, -5.6e3, 9.5e3 rad/s (steps from T1 = 0.3, 0.4, 0.5 ms).
    psi_dot = [s.psi_dot for s in steps[3:6]]
    np.testing.assert_allclose(psi_dot, [1.697e3, -5.551e3, 9.475e3], rtol=1e-3)
    assert abs(steps[15].theta) > math.pi
    assert not math.isfinite(steps[19].theta_dot)


@pytest.mark.parametrize("spin", [10.0, 15.0])
def test_ten_and_fifteen_rps_diverge_in_the_first_row(spin):
    table = run_listing(ALPHA, spin)
    assert table.diverged_at == pytest.approx(0.002)
    assert not np.isfinite(table.theta_dot[0])
    assert np.isnan(table.theta[-1])
    assert len(table.t) == ROWS


@pytest.mark.parametrize("spin", [0.0, 5.0])
def test_zero_and_five_rps_stay_finite(spin):
    table = run_listing(ALPHA, spin)
    assert table.diverged_at is None
    for column in (table.theta, table.theta_dot, table.theta_ddot):
        assert np.isfinite(column).all()


@pytest.mark.parametrize("name", ["alpha", "spin", "m1_segment2_coefficient"])
def test_non_finite_input_is_refused(name):
    kwargs = {"alpha": ALPHA, name: math.nan}
    with pytest.raises(malinv.InputError, match=name):
        run_listing(**kwargs)


def test_csv_round_trips(printed):
    text = listing_csv(ALPHA)
    lines = text.split("\n")
    assert lines[0] == CSV_HEADER
    assert lines[-1] == ""
    assert len(lines) == ROWS + 2
    assert lines[1].split(",")[0] == "2.000000e-03"
    rows = np.array(list(csv.reader(io.StringIO(text)))[1:], dtype=float)
    assert rows.shape == (ROWS, 4)
    expected = np.column_stack([printed.t, printed.theta, printed.theta_dot, printed.theta_ddot])
    np.testing.assert_allclose(rows, expected, rtol=1e-6)


def test_csv_of_a_diverged_run_writes_nan():
    rows = list(csv.reader(io.StringIO(listing_csv(ALPHA, 15.0))))[1:]
    assert len(rows) == ROWS
    assert rows[-1][1:] == ["nan", "nan", "nan"]


def test_cli_prints_the_csv(capsys):
    assert main(["listing", "--alpha", "0.005"]) == 0
    out, err = capsys.readouterr()
    assert out == listing_csv(0.005)
    assert err == ""


def test_cli_passes_the_spin(capsys):
    assert main(["listing", "--alpha", "0.005", "--spin", "5"]) == 0
    out, _ = capsys.readouterr()
    assert out == listing_csv(0.005, 5.0)
    assert out != listing_csv(0.005)


def test_cli_bad_alpha_is_one_line_exit_2(capsys):
    assert main(["listing", "--alpha", "abc"]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.count("\n") == 1
    assert "abc" in err
