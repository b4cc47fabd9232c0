"""The estimated parameters: names, defaults, units, bounds (CONVENTIONS.md).

Every estimator (the fit, the filter) speaks this vocabulary; values are SI inside
(rad, rev/s for spin, s, m, 1). The unbalance (CONVENTIONS "Unbalance") is four
parameters: the CG's offset from the axis (``cg_offset_x``, ``cg_offset_y``, a length)
and the tilt of the principal axes (``tilt_x``, ``tilt_y``, rad); ``unbalance`` names
all four.
"""

from __future__ import annotations

import math

from .errors import InputError

UNBALANCE = ("cg_offset_x", "cg_offset_y", "tilt_x", "tilt_y")
PARAMETERS = (
    "alpha", "phase", "spin", "ignition_time", "offset_x", "offset_y", "thrust_scale", *UNBALANCE
)  # fmt: skip
BALANCED_FREE = ("alpha", "phase", "spin")
# The fit estimates the unbalance by default: a real missile always has some. Where the
# missile file's [unbalance] gives a kind (static: the CG offset, couple: the tilt), that
# kind is known and fixed at the file's values unless named in ``free``.
DEFAULT_FREE = (*BALANCED_FREE, *UNBALANCE)
STATIC = ("cg_offset_x", "cg_offset_y")
COUPLE = ("tilt_x", "tilt_y")
DEFAULT_VALUES = {
    "alpha": 0.0,
    "phase": 0.0,
    "spin": 0.0,
    "ignition_time": 0.0,
    "offset_x": 0.0,
    "offset_y": 0.0,
    "thrust_scale": 1.0,
    "cg_offset_x": 0.0,
    "cg_offset_y": 0.0,
    "tilt_x": 0.0,
    "tilt_y": 0.0,
}
ALIASES = {"offset": ("offset_x", "offset_y"), "unbalance": UNBALANCE}
LENGTHS = ("offset_x", "offset_y", "cg_offset_x", "cg_offset_y")  # in the track's unit
# Parameters that act only through the thrust moment: with no malalignment they have
# no effect on the track.
THRUST_ONLY = ("phase", "spin", "ignition_time", "thrust_scale")

MAX_ALPHA_RAD = 0.2
MAX_SPIN_REV_S = 50.0
THRUST_SCALE_RANGE = (0.05, 20.0)
IGNITION_MARGIN_S = 1.0  # the ignition may precede the first sample by this much
MAX_CG_OFFSET_M = 0.05  # 5 cm off the axis: no balanced-by-design missile is that far out
MAX_TILT_RAD = 0.05  # 3 degrees of principal-axis tilt
MAX_CLOCK_S = 1e10  # a clock reading: Unix epoch seconds reach it in the year 2286
MAX_OFFSET = 1e6  # a track offset, in the reporting length unit
TWO_PI = 2.0 * math.pi


def unit_of(name: str, length_unit: str) -> str:
    """Unit in which parameter ``name`` is reported."""
    return {
        "alpha": "rad",
        "phase": "rad",
        "spin": "rev/s",
        "ignition_time": "s",
        "thrust_scale": "1",
        "tilt_x": "rad",
        "tilt_y": "rad",
    }.get(name, length_unit)


def is_length(name: str) -> bool:
    """Whether parameter ``name`` is a length (reported in the track's length unit)."""
    return name in LENGTHS


def expand_names(names: list[str] | tuple[str, ...], source: str, where: str) -> list[str]:
    """Parameter names with the aliases expanded (``offset``: ``offset_x``, ``offset_y``;
    ``unbalance``: ``cg_offset_x``, ``cg_offset_y``, ``tilt_x``, ``tilt_y``).

    Raises
    ------
    InputError
        For an unknown or empty name (``source`` and ``where`` say where it came from).
    """
    out: list[str] = []
    for raw in names:
        name = raw.strip()
        if not name:
            raise InputError(source, where, "empty parameter name")
        for item in ALIASES.get(name, (name,)):
            if item not in PARAMETERS:
                raise InputError(
                    source,
                    where,
                    f"unknown parameter {name!r} (parameters: {', '.join(PARAMETERS)}, "
                    f"{', '.join(ALIASES)})",
                )
            if item not in out:
                out.append(item)
    return out


def check_value(
    name: str, value: float, source: str, where: str, length_m: float | None = None
) -> float:
    """A fixed value in its reporting unit, refused when outside the model's range.

    ``length_m`` is the metres in the reporting unit of a length (default: the range
    of a CG offset is not checked, its unit being unknown).
    """
    number = float(value)
    if not math.isfinite(number):
        raise InputError(source, where, f"{name} = {value!r} is not a finite number")
    if name == "alpha" and not 0.0 <= number <= MAX_ALPHA_RAD:
        raise InputError(
            source,
            where,
            f"alpha = {number:g} rad is outside [0, {MAX_ALPHA_RAD:g}] "
            "(a negative alpha is the same malalignment at phase + pi)",
        )
    if name == "spin" and abs(number) > MAX_SPIN_REV_S:
        raise InputError(
            source, where, f"spin = {number:g} rev/s is outside +-{MAX_SPIN_REV_S:g} rev/s"
        )
    if name == "thrust_scale" and not THRUST_SCALE_RANGE[0] <= number <= THRUST_SCALE_RANGE[1]:
        lo, hi = THRUST_SCALE_RANGE
        raise InputError(source, where, f"thrust_scale = {number:g} is outside [{lo:g}, {hi:g}]")
    if name == "ignition_time" and abs(number) > MAX_CLOCK_S:
        raise InputError(
            source, where, f"ignition_time = {number:g} s is outside +-{MAX_CLOCK_S:g} s"
        )
    if name in ("offset_x", "offset_y") and abs(number) > MAX_OFFSET:
        raise InputError(source, where, f"{name} = {number:g} is outside +-{MAX_OFFSET:g}")
    if name in ("cg_offset_x", "cg_offset_y") and length_m is not None:
        if abs(number) * length_m > MAX_CG_OFFSET_M:
            limit = MAX_CG_OFFSET_M / length_m
            raise InputError(source, where, f"{name} = {number:g} is outside +-{limit:g}")
    if name in ("tilt_x", "tilt_y") and abs(number) > MAX_TILT_RAD:
        raise InputError(
            source, where, f"{name} = {number:g} rad is outside +-{MAX_TILT_RAD:g} rad"
        )
    return number


def wrap_phase(phase: float) -> float:
    """The phase in (-pi, pi]."""
    wrapped = math.remainder(phase, TWO_PI)
    return math.pi if wrapped == -math.pi else wrapped


def canonical(values: dict[str, float], phase_free: bool = True) -> dict[str, float]:
    """alpha >= 0 and phase in (-pi, pi]: (alpha, phase) ~ (-alpha, phase + pi).

    With the phase fixed, a negative alpha is kept (the fixed phase is not moved).
    """
    out = dict(values)
    if out["alpha"] < 0 and phase_free:
        out["alpha"] = -out["alpha"]
        out["phase"] += math.pi
    out["phase"] = wrap_phase(out["phase"])
    return out
