"""The estimated parameters: names, defaults and units (CONVENTIONS.md)."""

from __future__ import annotations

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


def unit_of(name: str, length_unit: str) -> str:
    """Unit in which parameter ``name`` is reported."""
    return {
        "alpha": "rad",
        "phase": "rad",
        "spin": "rev/s",
        "ignition_time": "s",
        "thrust_scale": "1",
    }.get(name, length_unit)
