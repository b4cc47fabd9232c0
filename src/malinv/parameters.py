"""The estimated parameters: names, defaults, units, bounds (CONVENTIONS.md).

Every estimator (the fit, the filter) speaks this vocabulary; values are SI inside
(rad, rev/s for spin, s, m, 1).
"""

from __future__ import annotations

import math

from .errors import InputError

PARAMETERS = ("alpha", "phase", "spin", "ignition_time", "offset_x", "offset_y", "thrust_scale")
DEFAULT_FREE = ("alpha", "phase", "spin")
DEFAULT_VALUES = {
    "alpha": 0.0,
    "phase": 0.0,
    "spin": 0.0,
    "ignition_time": 0.0,
    "offset_x": 0.0,
    "offset_y": 0.0,
    "thrust_scale": 1.0,
}
ALIASES = {"offset": ("offset_x", "offset_y")}
# Parameters that act only through the thrust moment: with no malalignment they have
# no effect on the track.
THRUST_ONLY = ("phase", "spin", "ignition_time", "thrust_scale")

MAX_ALPHA_RAD = 0.2
MAX_SPIN_REV_S = 50.0
THRUST_SCALE_RANGE = (0.05, 20.0)
IGNITION_MARGIN_S = 1.0  # the ignition may precede the first sample by this much
TWO_PI = 2.0 * math.pi


def unit_of(name: str, length_unit: str) -> str:
    """Unit in which parameter ``name`` is reported."""
    return {
        "alpha": "rad",
        "phase": "rad",
        "spin": "rev/s",
        "ignition_time": "s",
        "thrust_scale": "1",
    }.get(name, length_unit)


def expand_names(names: list[str] | tuple[str, ...], source: str, where: str) -> list[str]:
    """Parameter names with ``offset`` expanded to ``offset_x``, ``offset_y``.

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
                    f"unknown parameter {name!r} (parameters: {', '.join(PARAMETERS)}, offset)",
                )
            if item not in out:
                out.append(item)
    return out


def check_value(name: str, value: float, source: str, where: str) -> float:
    """A fixed value in its reporting unit, refused when outside the model's range."""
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
    if name in ("ignition_time", "offset_x", "offset_y") and abs(number) > 1e6:
        raise InputError(source, where, f"{name} = {number:g} is out of range")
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
