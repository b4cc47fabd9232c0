"""Missile definitions: mass properties, thrust curve, geometry, malalignment law.

A missile is read from a TOML file (format in ``docs/missile-format.md``) and held in
SI units. The two missiles of the Auburn report ship with the package:
``report-typical`` (eqs. 48-68, thrust-proportional malalignment, eq. 53) and
``report-square-wave`` (eqs. 69-70, constant malalignment).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from functools import cached_property
from importlib import resources
from pathlib import Path

import numpy as np

from .. import units
from ..errors import InputError

BUNDLED = ("report-typical", "report-square-wave")
LAWS = ("constant", "proportional")
FORMAT = "malinv-missile/1"
DEFAULT_FRICTION_RATE_RAD_S = 0.01
MAX_MAGNITUDE = 1e30  # no missile quantity is larger in any unit


@dataclass(frozen=True, eq=False)
class Table:
    """A piecewise-linear function of time: an immutable value.

    ``time_s`` increases; a time may appear twice in a row to mark a step (the value
    jumps there). Outside the table the end values are held (``hold=True``) or the
    function is zero (``hold=False``, as for thrust). The arrays are read-only copies,
    and tables compare and hash by their contents.
    """

    time_s: np.ndarray
    value: np.ndarray
    hold: bool = True

    def __post_init__(self) -> None:
        for name in ("time_s", "value"):
            array = np.array(getattr(self, name), dtype=float)  # a copy, never a view
            array.flags.writeable = False
            object.__setattr__(self, name, array)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Table):
            return NotImplemented
        return (
            self.hold == other.hold
            and np.array_equal(self.time_s, other.time_s)
            and np.array_equal(self.value, other.value)
        )

    def __hash__(self) -> int:
        return hash((self.time_s.tobytes(), self.value.tobytes(), self.hold))

    def limits(self, tau_s: float) -> tuple[float, float]:
        """Left and right limits of the function at table time ``tau_s``."""
        t = self.time_s
        return (
            self._between(int(np.searchsorted(t, tau_s, side="left")), tau_s),
            self._between(int(np.searchsorted(t, tau_s, side="right")), tau_s),
        )

    def _between(self, index: int, tau_s: float) -> float:
        """Value on the open interval (time_s[index - 1], time_s[index]) at ``tau_s``."""
        t, v = self.time_s, self.value
        if index == 0 or index == len(t):
            return float(v[min(index, len(t) - 1)]) if self.hold else 0.0
        t0, t1, v0, v1 = t[index - 1], t[index], v[index - 1], v[index]
        return float(v0 + (v1 - v0) * (tau_s - t0) / (t1 - t0))

    def __call__(self, tau_s: np.ndarray | float) -> np.ndarray:
        """Right-continuous values at table times ``tau_s``."""
        tau = np.atleast_1d(np.asarray(tau_s, dtype=float))
        t, v = self.time_s, self.value
        i = np.searchsorted(t, tau, side="right")
        out = np.zeros(len(tau))
        if self.hold:
            out[i == 0], out[i == len(t)] = v[0], v[-1]
        inside = (i > 0) & (i < len(t))
        j = i[inside]
        t0, t1, v0, v1 = t[j - 1], t[j], v[j - 1], v[j]
        out[inside] = v0 + (v1 - v0) * (tau[inside] - t0) / (t1 - t0)
        return out


@dataclass(frozen=True)
class Missile:
    """A test article on the stand, in SI units: an immutable value (its tables are
    read-only; missiles compare and hash by their contents, so one can be a key or be
    sent once to each worker of a batch).

    Attributes
    ----------
    name
        Short name (``report-typical``) or the file's stem.
    nozzle_z_m
        z' of the nozzle exit, m (negative: below the pivot).
    thrust_arm_m
        Lever arm of the thrust about the pivot, m (the report's 135 in).
    thrust_n
        Thrust against table time (s from ignition), N; zero outside the table.
    law
        ``"constant"``: alpha_eff = alpha. ``"proportional"``: alpha_eff =
        alpha T(t) / T_ref (report eq. 53).
    reference_thrust_n
        T_ref for the proportional law, N.
    weight_n, cg_z_m, roll_inertia_kg_m2, transverse_inertia_kg_m2
        Mass properties against table time: weight (N), z' of the CG (m), and the
        inertias about the pivot (kg m^2). End values are held outside the table.
    static_moment_poly_n_m
        Optional polynomial coefficients (c0, c1, c2) of the static moment
        ``W z_cg`` in table time (N m, N m/s, N m/s^2), valid over the mass table's
        time range and held outside it. When given it replaces ``weight * cg_z`` in
        the gravity torque (the report's eq. 63).
    gravity_m_s2
        Local gravity, m/s^2; only used to get the mass from the weight (for the
        inertia of a CG offset).
    cg_offset_m
        (x', y') offset of the CG from the axis, m (static unbalance); default 0.
    tilt_rad
        (tilt_x, tilt_y): the rotation vector (tilt_x, tilt_y, 0) in body axes that
        takes x'y'z' to the principal axes of inertia (dynamic unbalance), rad;
        default 0.
    transverse_damping_n_m_s, roll_damping_n_m_s
        Viscous pivot damping about the transverse axes and about the axis, N m s.
    friction_torque_n_m
        Coulomb pivot friction torque, N m, opposing the angular velocity;
        regularised below ``friction_rate_rad_s``.
    """

    name: str
    nozzle_z_m: float
    thrust_arm_m: float
    thrust_n: Table
    law: str
    reference_thrust_n: float
    weight_n: Table
    cg_z_m: Table
    roll_inertia_kg_m2: Table
    transverse_inertia_kg_m2: Table
    description: str = ""
    static_moment_poly_n_m: tuple[float, ...] | None = None
    gravity_m_s2: float = units.STANDARD_GRAVITY_M_S2
    cg_offset_m: tuple[float, float] = (0.0, 0.0)
    tilt_rad: tuple[float, float] = (0.0, 0.0)
    transverse_damping_n_m_s: float = 0.0
    roll_damping_n_m_s: float = 0.0
    friction_torque_n_m: float = 0.0
    friction_rate_rad_s: float = DEFAULT_FRICTION_RATE_RAD_S
    source: str = field(default="", compare=False)

    @property
    def tables(self) -> tuple[Table, ...]:
        """Thrust, weight, CG, roll and transverse inertia tables, in that order."""
        return (
            self.thrust_n,
            self.weight_n,
            self.cg_z_m,
            self.roll_inertia_kg_m2,
            self.transverse_inertia_kg_m2,
        )

    @property
    def burn_s(self) -> tuple[float, float]:
        """Table times (s from ignition) of the first and last nonzero thrust."""
        t, v = self.thrust_n.time_s, self.thrust_n.value
        on = np.flatnonzero(v != 0)
        if on.size == 0:
            return (0.0, 0.0)
        lo = float(t[max(on[0] - 1, 0)]) if on[0] > 0 else float(t[0])
        hi = float(t[min(on[-1] + 1, len(t) - 1)])
        return (lo, hi)

    def knots_s(self) -> np.ndarray:
        """Table times (s from ignition) where any property changes slope or jumps."""
        return np.unique(np.concatenate([[0.0]] + [tb.time_s for tb in self.tables]))

    def segments(self) -> tuple[np.ndarray, np.ndarray]:
        """Knots (table time, s) and the model's coefficients on each interval.

        Returns ``knots`` (k,) and ``coeffs`` (k + 1, 11): row i holds interval i
        (before knot 0, between knots i-1 and i, after the last) as
        ``(T0, T1, W0, W1, S0, S1, S2, Ir0, Ir1, It0, It1)`` in SI (see
        :mod:`malinv.dynamics.model`): thrust, weight and inertias linear in table time, the
        static moment ``W z_cg`` quadratic. Computed once per missile; read-only.
        """
        return self._segments

    @cached_property
    def _segments(self) -> tuple[np.ndarray, np.ndarray]:
        knots = self.knots_s()
        tables = self.tables
        lin = np.zeros((len(knots) + 1, len(tables), 2))
        for j, table in enumerate(tables):
            lim = np.array([table.limits(k) for k in knots])
            slope = (lim[1:, 0] - lim[:-1, 1]) / np.diff(knots)
            lin[0, j, 0], lin[-1, j, 0] = lim[0, 0], lim[-1, 1]
            lin[1:-1, j] = np.stack([lim[:-1, 1] - slope * knots[:-1], slope], axis=-1)
        thrust, weight, cg, roll, trans = (lin[:, j] for j in range(len(tables)))
        if self.static_moment_poly_n_m is None:
            static = np.stack(
                [
                    weight[:, 0] * cg[:, 0],
                    weight[:, 0] * cg[:, 1] + weight[:, 1] * cg[:, 0],
                    weight[:, 1] * cg[:, 1],
                ],
                axis=-1,
            )
        else:
            poly = np.zeros(3)
            poly[: len(self.static_moment_poly_n_m)] = self.static_moment_poly_n_m
            t_lo, t_hi = self.weight_n.time_s[0], self.weight_n.time_s[-1]
            mid = np.concatenate([[t_lo - 1.0], 0.5 * (knots[1:] + knots[:-1]), [t_hi + 1.0]])
            static = np.tile(poly, (len(mid), 1))
            for bound, rows in ((t_lo, mid < t_lo), (t_hi, mid > t_hi)):
                static[rows] = [np.polyval(poly[::-1], bound), 0.0, 0.0]
        coeffs = np.hstack([thrust, weight, static, roll, trans])
        knots.flags.writeable = False  # cached: shared by every caller
        coeffs.flags.writeable = False
        return knots, coeffs

    @property
    def unbalance(self) -> dict[str, float]:
        """The known unbalance by parameter name: ``cg_offset_x``, ``cg_offset_y`` (m),
        ``tilt_x``, ``tilt_y`` (rad)."""
        names = ("cg_offset_x", "cg_offset_y", "tilt_x", "tilt_y")
        return dict(zip(names, (*self.cg_offset_m, *self.tilt_rad), strict=True))

    def at_ignition(self) -> tuple[float, float, float, float]:
        """Mass (kg), z' of the CG (m), and the central transverse and the roll inertia
        (kg m^2) at ignition (table time 0, right-continuous): what turns a balancing
        machine's unbalance into a CG offset and a tilt."""
        knots, coeffs = self.segments()
        row = coeffs[int(np.searchsorted(knots, 0.0, side="right"))]
        weight, static, roll, trans = row[2], row[4], row[7], row[9]
        mass = weight / self.gravity_m_s2
        cg_z = static / weight
        return mass, cg_z, trans - mass * cg_z * cg_z, roll

    def with_options(self, **changes: object) -> Missile:
        """A copy with some fields changed, e.g. ``cg_offset_m=(0.001, 0.0)`` or
        ``tilt_rad=(0.0, 5e-5)``."""
        return replace(self, **changes)


# --------------------------------------------------------------------------- reading


def load_missile(name_or_path: str | Path | Missile) -> Missile:
    """Load a missile by bundled name or from a TOML file.

    Parameters
    ----------
    name_or_path
        ``"report-typical"``, ``"report-square-wave"``, a path to a ``.toml`` missile
        file, or a :class:`Missile` (returned as is).

    Raises
    ------
    InputError
        If the file is missing or breaks the format (the message names the field).
    """
    if isinstance(name_or_path, Missile):
        return name_or_path
    text = str(name_or_path)
    if text in BUNDLED:
        resource = resources.files("malinv") / "missiles" / f"{text}.toml"
        return parse_missile(resource.read_text(encoding="utf-8"), source=text)
    path = Path(text)
    if not path.is_file():
        known = ", ".join(BUNDLED)
        raise InputError(text, None, f"no such missile file (bundled missiles: {known})")
    try:
        content = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(text, None, f"cannot read: {exc}") from None
    return parse_missile(content, source=text, base_dir=path.parent)


_Q = ("value", "unit")  # a quantity
_S = ("values", "unit")  # a series
SCHEMA: dict = {
    "format": None,
    "name": None,
    "description": None,
    "source": None,
    "geometry": {"nozzle_z": _Q, "thrust_arm": _Q},
    "thrust": {"time": _S, "thrust": _S, "eng": None},
    "malalignment": {"law": None, "reference_thrust": _Q},
    "mass_properties": {
        "time": _S,
        "weight": _S,
        "cg_z": _S,
        "roll_inertia": _S,
        "transverse_inertia": _S,
        "static_moment": ("polynomial", "unit", "time_unit"),
    },
    "environment": {"gravity": _Q},
    "unbalance": {
        "cg_offset_x": _Q,
        "cg_offset_y": _Q,
        "tilt_x": _Q,
        "tilt_y": _Q,
        "static_x": _Q,
        "static_y": _Q,
        "couple_x": _Q,
        "couple_y": _Q,
        "static": {"value": None, "unit": None, "angle": _Q},
        "couple": {"value": None, "unit": None, "angle": _Q},
    },
    "pivot": {
        "transverse_damping": _Q,
        "roll_damping": _Q,
        "friction_torque": _Q,
        "friction_rate": _Q,
    },
}


def _check_keys(node: dict, schema: dict | tuple, fail: object, prefix: str = "") -> None:
    """Reject keys the format does not know (a typo would silently keep a default)."""
    allowed = schema if isinstance(schema, tuple) else tuple(schema)
    for key, value in node.items():
        where = f"{prefix}{key}"
        if key not in allowed:
            raise fail(where, f"unknown field (expected one of: {', '.join(allowed)})")  # type: ignore[operator]
        sub = schema.get(key) if isinstance(schema, dict) else None
        if sub is not None and isinstance(value, dict):
            _check_keys(value, sub, fail, f"{where}.")


class _Reader:
    """Field access with one-line errors naming the file and the field."""

    def __init__(self, data: dict, source: str) -> None:
        self.data = data
        self.source = source

    def fail(self, where: str, problem: str) -> InputError:
        return InputError(self.source, where, problem)

    def get(self, where: str, required: bool = True) -> object:
        node: object = self.data
        for part in where.split("."):
            if not isinstance(node, dict) or part not in node:
                if required:
                    raise self.fail(where, "missing field")
                return None
            node = node[part]
        return node

    def _unit(self, where: str, node: dict, dimension: tuple[int, int, int]) -> float:
        unit = node.get("unit")
        if dimension == units.ANGLE and unit is None:
            unit = "rad"
        if not isinstance(unit, str):
            raise self.fail(f"{where}.unit", "missing field")
        try:
            return units.si_factor(unit, dimension)
        except units.UnitError as exc:
            raise self.fail(f"{where}.unit", str(exc)) from None

    def quantity(
        self,
        where: str,
        dimension: tuple[int, int, int],
        default: float | None = None,
        positive: bool = False,
        nonnegative: bool = False,
    ) -> float:
        node = self.get(where, required=default is None)
        if node is None:
            return float(default)  # type: ignore[arg-type]
        if not isinstance(node, dict) or "value" not in node:
            raise self.fail(where, 'expected a table like { value = 1.0, unit = "in" }')
        value = self._number(f"{where}.value", node["value"])
        value *= self._unit(where, node, dimension)
        if positive and value <= 0.0:
            raise self.fail(f"{where}.value", "must be positive")
        if nonnegative and value < 0.0:
            raise self.fail(f"{where}.value", "must not be negative")
        return value

    def _number(self, where: str, value: object) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(where, f"expected a number, got {str(value)[:40]!r}")
        try:
            number = float(value)
        except OverflowError:
            raise self.fail(where, f"{str(value)[:20]}... is too large") from None
        if not math.isfinite(number) or abs(number) > MAX_MAGNITUDE:
            raise self.fail(where, f"not a finite number of sane size ({number:g})")
        return number

    def series(
        self, where: str, dimension: tuple[int, int, int], length: int | None = None
    ) -> np.ndarray:
        node = self.get(where)
        if not isinstance(node, dict) or "values" not in node:
            raise self.fail(where, 'expected a table like { values = [...], unit = "s" }')
        raw = node["values"]
        if not isinstance(raw, list) or not raw:
            raise self.fail(f"{where}.values", "expected a non-empty list of numbers")
        values = np.array([self._number(f"{where}.values[{i}]", v) for i, v in enumerate(raw)])
        if length is not None and len(values) != length:
            raise self.fail(
                f"{where}.values", f"has {len(values)} entries, the time table has {length}"
            )
        return values * self._unit(where, node, dimension)


def check_times(time_s: np.ndarray, fail: object, where: str) -> None:
    """Times must increase; a time may repeat once to mark a jump."""
    diffs = np.diff(time_s)
    bad = np.flatnonzero(diffs < 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise fail(f"{where}[{i}]", "times must increase (table is not increasing)")  # type: ignore[operator]
    repeats = np.flatnonzero(diffs == 0)
    if repeats.size and np.any(np.diff(repeats) == 1):
        i = int(repeats[np.flatnonzero(np.diff(repeats) == 1)[0]]) + 2
        raise fail(f"{where}[{i}]", "a time may appear at most twice (a jump)")  # type: ignore[operator]


def parse_missile(text: str, source: str = "<string>", base_dir: Path | None = None) -> Missile:
    """Parse the TOML text of a missile file.

    Parameters
    ----------
    text
        TOML document (format ``docs/missile-format.md``).
    source
        Name used in error messages.
    base_dir
        Directory against which a relative ``thrust.eng`` path is resolved.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(source, None, f"not valid TOML ({exc})") from None
    except RecursionError:
        raise InputError(source, None, "not a missile file: nested too deeply") from None
    r = _Reader(data, source)
    if data.get("format", FORMAT) != FORMAT:
        raise r.fail("format", f"expected {FORMAT!r}, got {data['format']!r}")
    _check_keys(data, SCHEMA, r.fail)

    name = data.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise r.fail("name", "expected a string")
    law = r.get("malalignment.law")
    if law not in LAWS:
        raise r.fail("malalignment.law", f"expected one of {', '.join(LAWS)}, got {law!r}")
    reference_thrust = 1.0
    if law == "proportional":
        reference_thrust = r.quantity("malalignment.reference_thrust", units.FORCE, positive=True)

    if r.get("thrust.eng", required=False) is not None:
        eng = r.get("thrust.eng")
        if not isinstance(eng, str):
            raise r.fail("thrust.eng", "expected a file path")
        eng_path = Path(eng) if base_dir is None else base_dir / eng
        thrust = read_eng(eng_path)
    else:
        t_thrust = r.series("thrust.time", units.TIME)
        check_times(t_thrust, r.fail, "thrust.time.values")
        if t_thrust[0] < 0:
            raise r.fail("thrust.time.values[0]", "thrust starts before ignition (t < 0)")
        f_thrust = r.series("thrust.thrust", units.FORCE, len(t_thrust))
        if np.any(f_thrust < 0):
            raise r.fail("thrust.thrust.values", "thrust must not be negative")
        thrust = Table(t_thrust, f_thrust, hold=False)

    t_mass = r.series("mass_properties.time", units.TIME)
    check_times(t_mass, r.fail, "mass_properties.time.values")
    n = len(t_mass)
    weight = r.series("mass_properties.weight", units.FORCE, n)
    cg = r.series("mass_properties.cg_z", units.LENGTH, n)
    roll = r.series("mass_properties.roll_inertia", units.INERTIA, n)
    trans = r.series("mass_properties.transverse_inertia", units.INERTIA, n)
    for where, values in (
        ("mass_properties.weight", weight),
        ("mass_properties.roll_inertia", roll),
        ("mass_properties.transverse_inertia", trans),
    ):
        if np.any(values <= 0):
            i = int(np.flatnonzero(values <= 0)[0])
            raise r.fail(f"{where}.values[{i}]", "must be positive (negative or zero)")

    static_poly = None
    node = r.get("mass_properties.static_moment", required=False)
    if node is not None:
        where = "mass_properties.static_moment"
        if not isinstance(node, dict) or not isinstance(node.get("polynomial"), list):
            raise r.fail(where, 'expected { polynomial = [c0, c1, c2], unit = "lbf*in" }')
        coefs = [r._number(f"{where}.polynomial[{i}]", c) for i, c in enumerate(node["polynomial"])]
        if not 1 <= len(coefs) <= 3:
            raise r.fail(f"{where}.polynomial", "give 1 to 3 coefficients (degree <= 2)")
        factor = r._unit(where, node, units.TORQUE)
        time_unit = node.get("time_unit", "s")
        try:
            per_s = units.time_factor(str(time_unit))
        except units.UnitError as exc:
            raise r.fail(f"{where}.time_unit", str(exc)) from None
        static_poly = tuple(c * factor / per_s**k for k, c in enumerate(coefs))

    nozzle_z = r.quantity("geometry.nozzle_z", units.LENGTH)
    if nozzle_z >= 0:
        raise r.fail("geometry.nozzle_z.value", "the nozzle must be below the pivot (z' < 0)")
    arm = r.quantity("geometry.thrust_arm", units.LENGTH, positive=True)
    gravity = r.quantity(
        "environment.gravity", units.ACCELERATION, units.STANDARD_GRAVITY_M_S2, positive=True
    )
    description = data.get("description", "")
    missile = Missile(
        name=name,
        description=description if isinstance(description, str) else "",
        nozzle_z_m=nozzle_z,
        thrust_arm_m=arm,
        thrust_n=thrust,
        law=law,
        reference_thrust_n=reference_thrust,
        weight_n=Table(t_mass, weight),
        cg_z_m=Table(t_mass, cg),
        roll_inertia_kg_m2=Table(t_mass, roll),
        transverse_inertia_kg_m2=Table(t_mass, trans),
        static_moment_poly_n_m=static_poly,
        gravity_m_s2=gravity,
        transverse_damping_n_m_s=r.quantity(
            "pivot.transverse_damping", units.ROTARY_DAMPING, 0.0, nonnegative=True
        ),
        roll_damping_n_m_s=r.quantity(
            "pivot.roll_damping", units.ROTARY_DAMPING, 0.0, nonnegative=True
        ),
        friction_torque_n_m=r.quantity(
            "pivot.friction_torque", units.TORQUE, 0.0, nonnegative=True
        ),
        friction_rate_rad_s=r.quantity(
            "pivot.friction_rate", units.RATE, DEFAULT_FRICTION_RATE_RAD_S, positive=True
        ),
        source=source,
    )
    return _with_unbalance(missile, r)


# The [unbalance] table: each quantity by one of its three forms (CONVENTIONS names,
# a balancing machine's Cartesian components, ISO 21940 magnitude and angle).
UNBALANCE_FORMS = {
    "static": (("cg_offset_x", "cg_offset_y"), ("static_x", "static_y"), ("static",)),
    "couple": (("tilt_x", "tilt_y"), ("couple_x", "couple_y"), ("couple",)),
}


def _form(r: _Reader, node: dict, kind: str) -> int | None:
    """Which form of the static or couple unbalance the table uses (None: none);
    naming the same quantity in two forms is an error."""
    used = [k for k, keys in enumerate(UNBALANCE_FORMS[kind]) if any(key in node for key in keys)]
    if len(used) > 1:
        first, second = (UNBALANCE_FORMS[kind][k][0] for k in used[:2])
        raise r.fail(
            f"unbalance.{second}",
            f"gives the {kind} unbalance again (unbalance.{first} gives it already): use one "
            "of its forms",
        )
    return used[0] if used else None


def _balancer(r: _Reader, kind: str, form: int, dimension: tuple[int, int, int]) -> np.ndarray:
    """A balancing machine's unbalance vector (SI) from its Cartesian or polar form."""
    if form == 1:
        keys = UNBALANCE_FORMS[kind][1]
        return np.array([r.quantity(f"unbalance.{k}", dimension, 0.0) for k in keys])
    where = f"unbalance.{kind}"
    size = r.quantity(where, dimension, nonnegative=True)
    if r.get(f"{where}.angle", required=False) is None:
        raise r.fail(f"{where}.angle", "missing field (the angle from x' toward y')")
    angle = r.quantity(f"{where}.angle", units.ANGLE)
    return size * np.array([math.cos(angle), math.sin(angle)])


def _with_unbalance(missile: Missile, r: _Reader) -> Missile:
    """The missile with the file's ``[unbalance]`` (docs/missile-format.md)."""
    node = r.get("unbalance", required=False)
    if node is None:
        return missile
    if not isinstance(node, dict):
        raise r.fail("unbalance", "expected a table")
    mass, _, central, roll = missile.at_ignition()
    offset, tilt = (0.0, 0.0), (0.0, 0.0)
    static = _form(r, node, "static")
    if static == 0:
        offset = (
            r.quantity("unbalance.cg_offset_x", units.LENGTH, 0.0),
            r.quantity("unbalance.cg_offset_y", units.LENGTH, 0.0),
        )
    elif static is not None:
        u = _balancer(r, "static", static, units.MASS_LENGTH) / mass  # U = m e
        offset = (float(u[0]), float(u[1]))
    couple = _form(r, node, "couple")
    if couple == 0:
        tilt = (
            r.quantity("unbalance.tilt_x", units.ANGLE, 0.0),
            r.quantity("unbalance.tilt_y", units.ANGLE, 0.0),
        )
    elif couple is not None:
        u = _balancer(r, "couple", couple, units.INERTIA)
        tilt = couple_to_tilt(
            u, central - roll, r, f"unbalance.{UNBALANCE_FORMS['couple'][couple][0]}"
        )
    return replace(missile, cg_offset_m=offset, tilt_rad=tilt)


def couple_to_tilt(
    couple: np.ndarray, inertia_gap: float, r: _Reader | None = None, where: str = "couple"
) -> tuple[float, float]:
    """The tilt (rad) of a couple unbalance ``couple`` (kg m^2, the vector of its
    unbalance in the correction plane nearer the nose).

    The principal axes turned by the tilt t carry the products of inertia
    ``(I_tc - I_r) sin(t) cos(t)`` toward ``z x t``, so the couple unbalance ``U`` gives
    ``t = asin(2 |U| / (I_tc - I_r)) / 2`` about ``z x U`` turned back: ``(t_x, t_y) =
    t (-U_y, U_x) / |U|`` (to first order ``U / (I_tc - I_r)``).
    """
    size = float(np.hypot(couple[0], couple[1]))
    if size == 0.0:
        return (0.0, 0.0)
    ratio = 2.0 * size / inertia_gap if inertia_gap > 0 else math.inf
    if not ratio <= 1.0:
        problem = (
            f"a couple unbalance of {size:g} kg m^2 cannot be (the central transverse inertia "
            f"exceeds the roll inertia by only {inertia_gap:g} kg m^2)"
        )
        if r is None:
            raise ValueError(problem)
        raise r.fail(where, problem)
    angle = 0.5 * math.asin(ratio)
    return (float(-angle * couple[1] / size), float(angle * couple[0] / size))


def read_eng(path: str | Path) -> Table:
    """Read a RASP ``.eng`` motor file as a thrust table.

    Comment lines start with ``;``. The header line holds seven fields (name,
    diameter mm, length mm, delays, propellant mass kg, total mass kg, maker); then
    one ``time_s thrust_N`` pair a line. A point (0, 0) is added in front when the
    curve does not start at t = 0.

    Raises
    ------
    InputError
        Naming the file and the line, if the file breaks the format.
    """
    source = str(path)
    try:
        lines = Path(path).read_text(encoding="utf-8-sig").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(source, None, f"cannot read RASP file: {exc}") from None
    header_seen = False
    times: list[float] = []
    forces: list[float] = []
    for number, line in enumerate(lines, start=1):
        stripped = line.split(";", 1)[0].strip()
        if not stripped:
            continue
        parts = stripped.split()
        where = f"line {number}"
        if not header_seen:
            if len(parts) < 7:
                raise InputError(
                    source,
                    where,
                    "RASP header needs 7 fields "
                    "(name diameter length delays propellant-kg total-kg maker)",
                )
            try:
                [float(p) for p in parts[1:3] + parts[4:6]]
            except ValueError:
                raise InputError(
                    source, where, "RASP header: diameter, length and masses must be numbers"
                ) from None
            header_seen = True
            continue
        if len(parts) != 2:
            raise InputError(source, where, "expected 'time thrust'")
        try:
            t, f = float(parts[0]), float(parts[1])
        except ValueError:
            raise InputError(source, where, f"not a number in {stripped!r}") from None
        if not (math.isfinite(t) and math.isfinite(f)):
            raise InputError(source, where, "not a finite number")
        if f < 0 or t < 0:
            raise InputError(source, where, "time and thrust must not be negative")
        if times and t <= times[-1]:
            raise InputError(source, where, "times must increase")
        times.append(t)
        forces.append(f)
    if not header_seen:
        raise InputError(source, None, "no RASP header line")
    if len(times) < 1:
        raise InputError(source, None, "no thrust points")
    if times[0] > 0:
        times.insert(0, 0.0)
        forces.insert(0, 0.0)
    return Table(np.array(times), np.array(forces), hold=False)
