"""The report's Appendix I program ("thrust malalignment computer code"), transcribed.

This is the FORTRAN listing of Schaeffel & Reece, line for line, kept apart from malinv's
model on purpose: it reproduces what the report computed, errors included, so that the
report's numbers can be checked against malinv's (see ``docs/errata.md``).

What is transcribed as printed:

- Euler angles psi (A1-A3), theta (A4-A6), phi (A7-A9); forward Euler with
  ``T = 1e-4`` s in the listing's order: accelerations from the current state, then
  ``A1, A2, A4, A5, A7, A8`` (each angle from the old rate), then ``T1 = T1 + T``.
- ``J = 20`` steps per printed row, ``I = 500`` rows (T1 up to 1.0 s); a row holds T1
  after its last step, theta, theta-dot, and the theta-double-dot computed in that step
  (at T1 - T).
- The coefficients as printed, in the report's mixed units (in-lb moments divided by
  slug-in^2 inertias, so the accelerations are 1/12 of the physical ones), including
  1.7051 in segment 2 of M1 where eq. 57 has .7051 (``m1_segment2_coefficient``), and
  the order of the IF chain for M1.
- I1, I3 and M4 are updated only while T1 <= .95 and keep their last values after.
  I2 and I4 (the inertia rates) and M2, M3 are never set, so they stay zero.
- A3 (psi-double-dot) is skipped, keeping its last value, while sin(theta) is exactly 0
  (``IF (P2.EQ.0.) GOTO 1``). It divides by sin(theta), and every run starts at
  theta = 0, so with spin it can blow up in the first steps (it does at 10 and 15 rev/s).

Two departures, where the listing as printed cannot be the program that was run:

- T1 starts at 0 for each case (the listing's second ``I1=0.`` was meant as ``T1=0.``).
- The listing always starts with A8 = 0; here the initial spin sets A8 = 2 pi spin,
  as the report's spin cases need.

The original ran in single-precision REAL on an IBM System/370 (hexadecimal floating
point, truncating) and printed 4 significant digits (``FORMAT(4E15.4)``). This module
uses Python floats (IEEE double), so the last digits may differ from the original's.
Overflow does not stop a run: values turn inf or nan and the run goes on.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from itertools import islice
from typing import NamedTuple

import numpy as np

from .. import limits

DT_S = 1e-4  # T, the integration step
STEPS_PER_ROW = 20  # J
ROWS = 500  # I
PRINTED_M1_SEGMENT2_COEFFICIENT = 1.7051  # eq. 57 has .7051
CSV_HEADER = "T1 [s],theta [rad],theta_dot [rad/s],theta_ddot [rad/s^2]"


class ListingStep(NamedTuple):
    """The listing's Euler-angle state after one pass through its inner loop (``DO 2``).

    ``t`` is T1 after the step (s); angles in rad, rates in rad/s, accelerations in
    rad/s^2 (the report's arithmetic). The accelerations are the ones computed in the
    step, at ``t - DT_S``.
    """

    t: float
    psi: float
    psi_dot: float
    psi_ddot: float
    theta: float
    theta_dot: float
    theta_ddot: float
    phi: float
    phi_dot: float
    phi_ddot: float


@dataclass(frozen=True, eq=False)
class ListingTable:
    """The listing's printed output (``WRITE(10,3) T1,A4,A5,A6``), one entry per row.

    Attributes
    ----------
    t
        T1 at each row, s: 0.002, 0.004, ..., 1.0 (500 rows).
    theta
        Nutation angle, rad.
    theta_dot
        Nutation rate, rad/s.
    theta_ddot
        Nutation acceleration, rad/s^2, as computed in the row's last step.
    diverged_at
        T1 of the first row with a non-finite value (s), or ``None`` if the run stayed
        finite.
    """

    t: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray
    theta_ddot: np.ndarray
    diverged_at: float | None


def _sin(x: float) -> float:
    """SIN that returns nan for inf, as the run carries on after an overflow."""
    return math.sin(x) if math.isfinite(x) else math.nan


def _cos(x: float) -> float:
    """COS that returns nan for inf, as the run carries on after an overflow."""
    return math.cos(x) if math.isfinite(x) else math.nan


def listing_steps(
    alpha: float,
    spin: float = 0.0,
    m1_segment2_coefficient: float = PRINTED_M1_SEGMENT2_COEFFICIENT,
) -> Iterator[ListingStep]:
    """Run one case of the listing (one pass of its ``DO 5`` loop), step by step.

    Parameters
    ----------
    alpha
        Thrust malalignment A, rad.
    spin
        Initial spin rate, rev/s (sets A8 = 2 pi spin, rad/s).
    m1_segment2_coefficient
        The coefficient of T1 in the malalignment angle of segment 2 of M1
        (0.05 <= T1 < 0.65 s): the listing's 1.7051, or eq. 57's .7051.

    Yields
    ------
    ListingStep
        The state after each of the ``ROWS * STEPS_PER_ROW`` = 10000 steps.
    """
    a = limits.ALPHA.check(alpha, "listing", "alpha")
    c2 = limits.real(m1_segment2_coefficient, "listing", "m1_segment2_coefficient")
    a1 = a2 = a3 = a4 = a5 = a6 = a7 = a9 = 0.0
    a8 = 2.0 * math.pi * limits.SPIN.check(spin, "listing", "spin")
    # Zeroed by the listing and never set again: I2, I4 (inertia rates), M2, M3.
    i1 = i2 = i3 = i4 = 0.0
    m2 = m3 = m4 = 0.0
    t = DT_S
    t1 = 0.0
    for _ in range(ROWS * STEPS_PER_ROW):
        # ----- set the spatial constraints -----
        if t1 <= 0.95:
            i1 = -14.614 * t1 + 43.155
            i3 = -22428.59 * t1 + 39196.92
            m4 = -1252.619 * t1 * t1 + 8966.3 * t1 - 15391.2
        m1 = 0.0
        if t1 < 0.95:
            m1 = (-7.02e7 * t1 + 6.669e7) * _sin((19.0 - 20.0 * t1) * a)
        if t1 < 0.90:
            m1 = 3510000.0 * _sin(a)
        if t1 < 0.65:
            m1 = (2475000.0 * t1 + 1890000.0) * _sin((c2 * t1 + 0.5385) * a)
        if t1 < 0.05:
            m1 = 4.05e7 * t1 * _sin(11.538 * t1 * a)
        # ----- end of spatial constraints -----
        p1 = _cos(a4)
        p2 = _sin(a4)
        p3 = a2 * p1
        p4 = a2 * p2
        p5 = _cos(a7)
        p6 = _sin(a7)
        if p2 != 0.0:
            a3 = (m1 * p6 + m2 * p5 - i4 * p4 + (i1 * (a8 + p3) - 2.0 * i3 * p3) * a5) / (i3 * p2)
        a6 = (m1 * p5 - m2 * p6 + m4 * p2 - i4 * a5 + (i3 * p3 - i1 * (a8 + p3)) * p4) / i3
        a9 = (m3 - i2 * (a8 + p3) - i1 * (a3 * p1 - a5 * p4)) / i1
        a1 = a2 * t + a1
        a2 = a3 * t + a2
        a4 = a5 * t + a4
        a5 = a6 * t + a5
        a7 = a8 * t + a7
        a8 = a9 * t + a8
        t1 = t1 + t
        yield ListingStep(t1, a1, a2, a3, a4, a5, a6, a7, a8, a9)


def run_listing(
    alpha: float,
    spin: float = 0.0,
    m1_segment2_coefficient: float = PRINTED_M1_SEGMENT2_COEFFICIENT,
) -> ListingTable:
    """The listing's printed table for one case.

    Parameters
    ----------
    alpha
        Thrust malalignment, rad.
    spin
        Initial spin rate, rev/s.
    m1_segment2_coefficient
        1.7051 as printed in the listing, or .7051 as in eq. 57.

    Returns
    -------
    ListingTable
        500 rows, every 20th step; non-finite values (10 and 15 rev/s) are kept and
        ``diverged_at`` records where they start.
    """
    steps = listing_steps(alpha, spin, m1_segment2_coefficient)
    printed = islice(steps, STEPS_PER_ROW - 1, None, STEPS_PER_ROW)
    rows = np.array([(s.t, s.theta, s.theta_dot, s.theta_ddot) for s in printed])
    rows.setflags(write=False)
    finite = np.isfinite(rows[:, 1:]).all(axis=1)
    diverged_at = None if finite.all() else float(rows[np.argmin(finite), 0])
    return ListingTable(rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3], diverged_at)


def listing_csv(alpha: float, spin: float = 0.0) -> str:
    """The listing's table for one case as CSV text (``malinv listing``).

    Parameters
    ----------
    alpha
        Thrust malalignment, rad.
    spin
        Initial spin rate, rev/s.

    Returns
    -------
    str
        Header ``T1 [s],theta [rad],theta_dot [rad/s],theta_ddot [rad/s^2]``, then 500
        rows in ``%.6e`` notation (``nan``/``inf`` where the run overflowed); LF line ends.
    """
    table = run_listing(alpha, spin)
    columns = (table.t, table.theta, table.theta_dot, table.theta_ddot)
    lines = [CSV_HEADER]
    lines.extend(",".join(f"{float(v):.6e}" for v in row) for row in zip(*columns, strict=True))
    return "\n".join(lines) + "\n"
