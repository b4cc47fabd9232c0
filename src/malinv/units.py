"""Units: parse unit strings and convert to SI once, at the edges.

Everything inside malinv (model, integrator, estimators) works in SI: m, kg, s, N, rad.
Units are converted when a missile file or a track is read and when results are
written, nowhere else.

A unit string is a product of base units with optional integer powers, e.g.
``"slug*in^2"``, ``"kg m^2"``, ``"lbf*in*s"``, ``"ft/s^2"``. The conversion factors
are exact: 1 in = 0.0254 m, 1 lbf = 4.4482216152605 N, and 1 slug = 1 lbf s^2/ft, so
that 1 in-lbf / 1 slug-in^2 is exactly 12 rad/s^2.
"""

from __future__ import annotations

import math
import re

INCH_M = 0.0254
FOOT_M = 0.3048
LBF_N = 4.4482216152605
SLUG_KG = LBF_N / FOOT_M
LBM_KG = 0.45359237
OUNCE_KG = LBM_KG / 16.0  # avoirdupois ounce (mass)
STANDARD_GRAVITY_M_S2 = 9.80665

# Dimension vectors are (mass, length, time) exponents.
_BASE: dict[str, tuple[float, tuple[int, int, int]]] = {
    "m": (1.0, (0, 1, 0)),
    "cm": (0.01, (0, 1, 0)),
    "mm": (0.001, (0, 1, 0)),
    "in": (INCH_M, (0, 1, 0)),
    "ft": (FOOT_M, (0, 1, 0)),
    "s": (1.0, (0, 0, 1)),
    "ms": (0.001, (0, 0, 1)),
    "kg": (1.0, (1, 0, 0)),
    "g": (0.001, (1, 0, 0)),
    "lbm": (LBM_KG, (1, 0, 0)),
    "oz": (OUNCE_KG, (1, 0, 0)),
    "slug": (SLUG_KG, (1, 0, 0)),
    "n": (1.0, (1, 1, -2)),
    "lbf": (LBF_N, (1, 1, -2)),
    "lb": (LBF_N, (1, 1, -2)),
    "kgf": (STANDARD_GRAVITY_M_S2, (1, 1, -2)),
    "rad": (1.0, (0, 0, 0)),
    "mrad": (0.001, (0, 0, 0)),
    "urad": (1e-6, (0, 0, 0)),
    "deg": (math.pi / 180.0, (0, 0, 0)),
    "1": (1.0, (0, 0, 0)),
}

# Named dimensions a field may require.
LENGTH = (0, 1, 0)
TIME = (0, 0, 1)
MASS = (1, 0, 0)
MASS_LENGTH = (1, 1, 0)  # a static unbalance
FORCE = (1, 1, -2)
INERTIA = (1, 2, 0)
TORQUE = (1, 2, -2)
ROTARY_DAMPING = (1, 2, -1)
ACCELERATION = (0, 1, -2)
ANGLE = (0, 0, 0)
RATE = (0, 0, -1)

DIMENSION_NAMES = {
    LENGTH: "a length (m, cm, mm, in, ft)",
    TIME: "a time (s, ms)",
    MASS: "a mass (kg, g, lbm, oz, slug)",
    MASS_LENGTH: "a static unbalance, mass times length (e.g. g*mm, oz*in)",
    FORCE: "a force (N, lbf, kgf)",
    INERTIA: "a moment of inertia (e.g. kg*m^2, slug*in^2, slug*ft^2)",
    TORQUE: "a torque (e.g. N*m, lbf*in, lbf*ft)",
    ROTARY_DAMPING: "a rotary damping (e.g. N*m*s, lbf*in*s)",
    ACCELERATION: "an acceleration (e.g. m/s^2, ft/s^2)",
    ANGLE: "an angle (rad, mrad, urad, deg)",
    RATE: "an angular rate (rad/s)",
}

MAX_POWER = 4  # the highest power any physical unit here needs is 2
_TOKEN = re.compile(r"^([A-Za-z]+|1)(?:(?:\^|\*\*)(-?\d+))?$")


class UnitError(ValueError):
    """A unit string that malinv does not know, or of the wrong dimension."""


def parse_unit(unit: str) -> tuple[float, tuple[int, int, int]]:
    """Parse a unit string.

    Parameters
    ----------
    unit
        e.g. ``"in"``, ``"slug*in^2"``, ``"N m s"``, ``"ft/s^2"``.

    Returns
    -------
    factor, dimension
        The SI value of one unit, and its (mass, length, time) exponents.

    Raises
    ------
    UnitError
        If a part of the string is not a known unit.
    """
    text = unit.strip().replace("**", "^")
    if not text:
        raise UnitError("empty unit")
    factor = 1.0
    dims = [0, 0, 0]
    numerator, _, denominator = text.partition("/")
    if "/" in denominator:
        raise UnitError(f"unknown unit {unit!r}: use at most one '/'")
    for sign, part in ((1, numerator), (-1, denominator)):
        if sign < 0 and not denominator:
            continue
        tokens = [t for t in re.split(r"[\s*·-]+(?![0-9])", part.strip()) if t]
        if not tokens:
            raise UnitError(f"unknown unit {unit!r}")
        for token in tokens:
            match = _TOKEN.match(token)
            base = _BASE.get(match.group(1).lower()) if match else None
            if base is None:
                raise UnitError(f"unknown unit {unit!r}")
            power = sign * int(match.group(2) or 1)
            if abs(power) > MAX_POWER:
                raise UnitError(f"unit {unit!r}: a power beyond {MAX_POWER} is not a unit")
            factor *= base[0] ** power
            for k in range(3):
                dims[k] += base[1][k] * power
    return factor, (dims[0], dims[1], dims[2])


def si_factor(unit: str, dimension: tuple[int, int, int]) -> float:
    """SI value of one ``unit``, checking that it has the expected ``dimension``.

    Raises
    ------
    UnitError
        If the unit is unknown or is not of ``dimension``.
    """
    factor, dims = parse_unit(unit)
    if dims != dimension:
        raise UnitError(f"unit {unit!r} is not {DIMENSION_NAMES[dimension]}")
    return factor


def length_factor(unit: str) -> float:
    """Metres in one ``unit`` of length (m, cm, mm, in, ft)."""
    return si_factor(unit, LENGTH)


def time_factor(unit: str) -> float:
    """Seconds in one ``unit`` of time (s, ms)."""
    return si_factor(unit, TIME)
