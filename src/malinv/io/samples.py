"""A track in SI and the checks every source goes through: a CSV, a TDMS file, a pandas
DataFrame, arrays.

:class:`Track` holds a nozzle track (and a test-stand log's channels and metadata) in
SI (s, m; thrust in N, spin in rev/s); the estimators never see inches. :func:`assemble`
turns the values of any source, in its units, into a checked Track: times finite and
strictly increasing, values finite and of a sane size, units known
(:func:`check_units`), at least :data:`MIN_SAMPLES` valid samples, dropouts of the
position and of each channel, metadata strict (:func:`check_metadata`). The earliest
bad row is reported, naming the source, the row and the column in one line.

pandas is optional: it is imported only when a DataFrame is given (so it is there
already). A DataFrame's errors count rows from 0, as ``frame.iloc`` does.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .. import units
from ..errors import IncompleteTrack, InputError
from ..limits import number_text
from ..parameters import check_value
from .columns import ColumnMap, as_column_map, locate, split_name_unit

if TYPE_CHECKING:
    import pandas

MIN_SAMPLES = 20
LENGTH_UNITS = ("in", "ft", "mm", "cm", "m")
TIME_UNITS = ("s", "ms")
THRUST_UNITS = {"lbf": units.LBF_N, "lb": units.LBF_N, "n": 1.0, "kn": 1000.0}
SPIN_UNITS = {"rev/s": 1.0, "rps": 1.0, "hz": 1.0, "rpm": 1.0 / 60.0, "rad/s": 1.0 / (2 * math.pi)}
CHANNELS = {"thrust": THRUST_UNITS, "spin": SPIN_UNITS}
MAX_LENGTH_M = 1000.0  # a nozzle 1 km from the pivot is not a track
MAX_SPIN_REV_S = 1000.0
MAX_THRUST_N = 1e9
MAX_TIME_S = 1e10
LIMITS = {"thrust": MAX_THRUST_N, "spin": MAX_SPIN_REV_S}
NUMERIC_METADATA = ("ignition_time",)


def parse_number(text: str) -> float | None:
    """A cell's number: a plain decimal as the command line reads one
    (:func:`malinv.limits.number_text`: ``-1.5``, ``.5``, ``2e-3``; not ``1_0``,
    ``inf``, ``0x10``, a decimal comma or other scripts' digits) or ``nan`` (a
    dropout), as a float; else None."""
    if text.lower() == "nan":
        return math.nan
    return number_text(text)


def check_metadata(key: str, value: str, source: str, where: str) -> None:
    """Refuse a metadata value malinv would misread: ``ignition_time`` must be a plain
    number within the range the command line allows (|t| <= 1e6 s)."""
    if key not in NUMERIC_METADATA:
        return
    number = parse_number(value.strip())
    if number is None or math.isnan(number):
        raise InputError(source, where, f"{key} = {value[:40]!r} is not a number")
    check_value(key, number, source, where)


@dataclass(frozen=True)
class Channel:
    """A measured channel of a test-stand log, at its own sample times.

    Attributes
    ----------
    t
        Times (s) at which the channel has a value.
    values
        The values in SI: thrust in N, spin in rev/s.
    unit
        The file's unit for the channel.
    n_dropouts
        Samples with an empty cell (or NaN) for this channel.
    lines
        Where each value is in its source: the file's line number (CSV), or the
        sample (TDMS), row (DataFrame) or index (arrays), counted from 0.
    label
        The channel in its source, for errors: ``"column thrust"``, ``"channel
        'Stand/Load Cell'"``.
    place
        What ``lines`` count: ``"line"``, ``"sample"``, ``"row"`` or ``"index"``.
    """

    t: np.ndarray
    values: np.ndarray
    unit: str
    n_dropouts: int = 0
    lines: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    label: str = ""
    place: str = "line"

    def where(self, k: int, name: str) -> str:
        """Where value ``k`` of channel ``name`` is in the source: ``"line 306, column
        thrust"``."""
        label = self.label or f"column {name}"
        if k < len(self.lines):
            return f"{self.place} {int(self.lines[k])}, {label}"
        return label


def _floats(value: object, what: str, source: str) -> np.ndarray:
    try:
        out = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(source, what, "is not an array of numbers") from None
    if out.ndim != 1:
        raise InputError(source, what, f"must be one-dimensional, got shape {out.shape}")
    return out


@dataclass(frozen=True, repr=False)
class Track:
    """A measured (or simulated) nozzle track, in SI units.

    Build one from a file with :func:`malinv.io.track.read_track`, from arrays in the
    lab's units with :meth:`from_arrays`, or from a pandas DataFrame with
    :meth:`from_dataframe`; the constructor itself takes SI arrays and checks their
    shape and order.

    Attributes
    ----------
    t
        Sample times, s, finite and strictly increasing (position dropouts removed).
    x, y
        Nozzle position, m, finite.
    length_unit
        The source's length unit (results are reported in it).
    n_dropouts
        Samples skipped because x or y was empty (or NaN).
    dropout_lines
        Where they were (line numbers in a CSV; sample, row or index otherwise).
    columns
        Other numeric columns, by lower-case name: ``(values, unit)`` at the kept
        samples (NaN where empty or not a number).
    channels
        Test-stand channels (``thrust``, ``spin``), each at its own times.
    metadata
        ``# key: value`` lines before a CSV header, or a TDMS file's properties
        (``missile``, ``ignition_time``, ``serial``, and any other key).
    source
        File path, ``"<stdin>"``, or a description such as ``"<memory>"``.
    lines
        Where each sample is in its source: the file's line number (CSV), or the
        sample (TDMS), row (DataFrame) or index (arrays), counted from 0; empty for a
        track built here.
    place
        What ``lines`` count: ``"line"``, ``"sample"``, ``"row"`` or ``"index"``.

    Raises
    ------
    InputError
        Arrays that are not 1-D numbers of one length, empty, not finite, times not
        strictly increasing, an unknown length unit, bad metadata.
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    length_unit: str = "in"
    n_dropouts: int = 0
    dropout_lines: tuple[int, ...] = ()
    columns: dict[str, tuple[np.ndarray, str]] = field(default_factory=dict)
    channels: dict[str, Channel] = field(default_factory=dict)
    metadata: dict[str, str] = field(default_factory=dict)
    source: str = "<memory>"
    lines: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    place: str = "line"

    def __post_init__(self) -> None:
        source = str(self.source)
        arrays = [_floats(getattr(self, n), n, source) for n in ("t", "x", "y")]
        sizes = [len(a) for a in arrays]
        if len(set(sizes)) > 1:
            raise InputError(
                source, None, f"t, x and y have {sizes[0]}, {sizes[1]} and {sizes[2]} samples"
            )
        if not sizes[0]:
            raise InputError(source, None, "the track has no samples")
        for name, values in zip("txy", arrays, strict=True):
            if not np.all(np.isfinite(values)):
                k = int(np.flatnonzero(~np.isfinite(values))[0])
                raise InputError(source, f"{name}[{k}]", f"{values[k]} is not finite")
        if sizes[0] > 1 and not np.all(np.diff(arrays[0]) > 0):
            k = int(np.flatnonzero(np.diff(arrays[0]) <= 0)[0]) + 1
            raise InputError(source, f"t[{k}]", "t must strictly increase")
        if self.length_unit not in LENGTH_UNITS:
            raise InputError(
                source, "length_unit", f"{self.length_unit!r} is not one of {LENGTH_UNITS}"
            )
        lines = np.asarray(self.lines, dtype=np.int64).reshape(-1)
        if len(lines) not in (0, sizes[0]):
            raise InputError(source, "lines", f"has {len(lines)} values, t has {sizes[0]}")
        object.__setattr__(self, "lines", lines)
        for name, channel in self.channels.items():
            if name not in CHANNELS or not isinstance(channel, Channel):
                raise InputError(source, "channels", f"{name!r} is not a thrust or spin Channel")
        metadata = {}
        for key, value in dict(self.metadata).items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise InputError(source, "metadata", f"{key!r}: keys and values must be text")
            check_metadata(key, value, source, f"metadata {key}")
            metadata[key] = value
        for name, values in zip("txy", arrays, strict=True):
            object.__setattr__(self, name, values)
        object.__setattr__(self, "metadata", metadata)
        object.__setattr__(self, "source", source)

    def __len__(self) -> int:
        return len(self.t)

    def __repr__(self) -> str:
        extra = f", channels={sorted(self.channels)}" if self.channels else ""
        return (
            f"Track(source={self.source!r}, n={len(self.t)}, "
            f"t=[{self.t[0]:.6g}, {self.t[-1]:.6g}] s, dropouts={self.n_dropouts}, "
            f"length_unit={self.length_unit!r}{extra})"
        )

    @property
    def length_factor(self) -> float:
        """Metres in one of the track's length units."""
        return units.length_factor(self.length_unit)

    @classmethod
    def from_arrays(
        cls,
        t: np.ndarray,
        x: np.ndarray,
        y: np.ndarray,
        *,
        length_unit: str = "in",
        time_unit: str = "s",
        thrust: np.ndarray | None = None,
        thrust_unit: str | None = None,
        spin: np.ndarray | None = None,
        spin_unit: str | None = None,
        metadata: Mapping[str, str] | None = None,
        source: str = "<arrays>",
    ) -> Track:
        """A track (or log) from arrays in the lab's units, checked as a file is.

        Parameters
        ----------
        t, x, y
            Times in ``time_unit`` and the nozzle's position in ``length_unit``, one
            value per sample. A NaN x or y is a dropout (skipped and counted).
        length_unit, time_unit
            ``in``, ``ft``, ``mm``, ``cm`` or ``m``; ``s`` or ``ms``.
        thrust, thrust_unit
            A load cell at the same samples (NaN: a dropout of the channel), in
            ``lbf``, ``lb``, ``N`` or ``kN``.
        spin, spin_unit
            A tachometer at the same samples, in ``rev/s``, ``rpm``, ``Hz`` or
            ``rad/s``.
        metadata
            As a log's metadata lines: ``missile``, ``ignition_time`` (s, as text
            or a number), ``serial``, any other key.
        source
            The name errors and results give the track.

        Returns
        -------
        Track
            In SI units.

        Raises
        ------
        InputError
            Naming the array and the index: lengths that differ, a time not finite
            or not increasing, a value out of range, an unknown unit, fewer than 20
            valid samples.
        """
        data = {"t": _floats(t, "t", source), "x": _floats(x, "x", source)}
        data["y"] = _floats(y, "y", source)
        unit_of = {"t": str(time_unit).lower(), "x": str(length_unit).lower()}
        unit_of["y"] = unit_of["x"]
        for name, values, unit in (("thrust", thrust, thrust_unit), ("spin", spin, spin_unit)):
            if values is None:
                continue
            data[name] = _floats(values, name, source)
            unit_of[name] = "" if unit is None else str(unit).lower()
        n = len(data["t"])
        for name, values in data.items():
            if len(values) != n:
                raise InputError(source, name, f"has {len(values)} values, t has {n}")
        check_units(unit_of, source, "units", "array")
        meta = {}
        for key, value in (metadata or {}).items():
            text = repr(float(value)) if isinstance(value, int | float) else value
            meta[str(key).lower()] = text
        labels = {c: f"array {c}" for c in data}
        return assemble(source, data, unit_of, np.arange(n), "index", labels, meta, {})

    @classmethod
    def from_dataframe(
        cls,
        frame: pandas.DataFrame,
        *,
        columns: ColumnMap | Mapping[str, str] | str | None = None,
        length_unit: str | None = None,
        time_unit: str | None = None,
        metadata: Mapping[str, str] | None = None,
        source: str = "<DataFrame>",
    ) -> Track:
        """A track (or log) from a pandas DataFrame whose columns are named as a CSV's.

        Parameters
        ----------
        frame
            Columns ``t``, ``x``, ``y`` (``thrust``, ``spin``), each optionally with a
            unit in brackets (``"x [mm]"``), case-insensitive; a named index counts
            as a column. NaN (or None) x or y is a dropout.
        columns
            A column map for other names (see :class:`~malinv.io.columns.ColumnMap`),
            e.g. ``{"x": "Point 1 X [mm]"}``.
        length_unit, time_unit
            The unit of ``x``/``y`` and of ``t`` when their names carry none
            (defaults in and s).
        metadata, source
            As for :meth:`from_arrays`.

        Raises
        ------
        InputError
            Naming the column and the row (counted from 0, as ``frame.iloc``).
        """
        return frame_track(frame, as_column_map(columns), length_unit, time_unit, metadata, source)


def check_units(
    unit_of: dict[str, str],
    source: str,
    where: str,
    kind: str = "column",
    length_unit: str | None = None,
    time_unit: str | None = None,
) -> None:
    """Fill in and check each channel's unit (in place): ``t`` in s or ms (default s),
    ``x`` and ``y`` in one length unit (default in), ``thrust`` and ``spin`` with a unit
    always. ``length_unit`` and ``time_unit`` replace the defaults; a file's own unit
    that disagrees with them is refused."""
    for name, allowed, given, default in (
        ("t", TIME_UNITS, time_unit, "s"),
        ("x", LENGTH_UNITS, length_unit, "in"),
        ("y", LENGTH_UNITS, length_unit, "in"),
    ):
        if name not in unit_of:
            continue
        given = None if given is None else str(given).lower()
        if given is not None and given not in allowed:
            what = "length_unit" if name != "t" else "time_unit"
            raise InputError(source, what, f"unknown unit [{given}] (use {', '.join(allowed)})")
        unit = unit_of[name] or given or default
        if given is not None and unit != given:
            raise InputError(
                source, where, f"{kind} {name} is in [{unit}], but the unit given is [{given}]"
            )
        if unit not in allowed:
            raise InputError(
                source, where, f"unknown unit [{unit}] for {kind} {name} (use {', '.join(allowed)})"
            )
        unit_of[name] = unit
    if "x" in unit_of and unit_of["x"] != unit_of.get("y", unit_of["x"]):
        raise InputError(source, where, "x and y must have the same unit")
    for name, allowed in CHANNELS.items():
        if name not in unit_of:
            continue
        if not unit_of[name]:
            raise InputError(source, where, f"{kind} {name} needs a unit ({', '.join(allowed)})")
        if unit_of[name] not in allowed:
            raise InputError(
                source,
                where,
                f"unknown unit [{unit_of[name]}] for {kind} {name} (use {', '.join(allowed)})",
            )


def _show(value: float) -> str:
    return f"{value:.10g}"


def _first(mask: np.ndarray) -> int | None:
    hits = np.flatnonzero(mask)
    return int(hits[0]) if hits.size else None


def assemble(
    source: str,
    data: dict[str, np.ndarray],
    unit_of: dict[str, str],
    places: np.ndarray,
    place: str,
    labels: dict[str, str],
    metadata: dict[str, str],
    extra: dict[str, tuple[np.ndarray, str]],
    own: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
) -> Track:
    """The checked Track of values in their source's units (NaN: empty).

    ``data`` holds ``t``, ``x``, ``y`` and the channels sampled at the same rows;
    ``places[i]`` is row ``i``'s line (or sample, row, index) in the source. ``own``
    holds channels at their own times: ``name -> (t in s, values)`` (TDMS waveforms).
    The earliest bad row is the one reported.
    """
    t_factor = units.time_factor(unit_of["t"])
    l_factor = units.length_factor(unit_of["x"])
    t = data["t"]
    problems: list[tuple[int, int, str, str]] = []  # (row, order, channel, problem)

    def add(order: int, name: str, k: int | None, problem: str) -> None:
        if k is not None:
            value = _show(float(data[name][k]))
            problems.append((k, order, name, problem.format(name=name, value=value)))

    out_of_range = "{name} = {value} is out of range"
    add(0, "t", _first(~(np.abs(t) * t_factor <= MAX_TIME_S)), out_of_range)
    k = _first(np.diff(t) <= 0)
    add(1, "t", None if k is None else k + 1,
        "{name} = {value} does not increase (t must strictly increase)")  # fmt: skip
    add(2, "x", _first(np.abs(data["x"]) * l_factor > MAX_LENGTH_M), out_of_range)
    add(3, "y", _first(np.abs(data["y"]) * l_factor > MAX_LENGTH_M), out_of_range)
    factors = {name: CHANNELS[name][unit_of[name]] for name in CHANNELS if name in unit_of}
    for order, name in enumerate((n for n in CHANNELS if n in data), 4):
        add(order, name, _first(np.abs(data[name]) * factors[name] > LIMITS[name]), out_of_range)
    if problems:
        k, _, name, problem = min(problems)
        where = f"{place} {int(places[k])}"
        raise InputError(source, where if name == "t" else f"{where}, {labels[name]}", problem)
    t_s = t * t_factor
    channels: dict[str, Channel] = {}
    for name in (n for n in CHANNELS if n in data):
        values = data[name]
        present = ~np.isnan(values)
        channels[name] = Channel(
            t_s[present], values[present] * factors[name], unit_of[name],
            int((~present).sum()), places[present].astype(np.int64), labels[name], place,
        )  # fmt: skip
    for name, (times, values) in (own or {}).items():
        k = _first(np.abs(values) * factors[name] > LIMITS[name])
        if k is not None:
            value = _show(float(values[k]))
            problem = out_of_range.format(name=name, value=value)
            raise InputError(source, f"sample {k}, {labels[name]}", problem)
        present = ~np.isnan(values)
        channels[name] = Channel(
            times[present], values[present] * factors[name], unit_of[name],
            int((~present).sum()), np.flatnonzero(present), labels[name], "sample",
        )  # fmt: skip
    keep = ~(np.isnan(data["x"]) | np.isnan(data["y"]))
    if keep.sum() < MIN_SAMPLES:
        raise IncompleteTrack(
            source, None, f"only {int(keep.sum())} valid samples (need at least {MIN_SAMPLES})"
        )
    return Track(
        t=t_s[keep],
        x=data["x"][keep] * l_factor,
        y=data["y"][keep] * l_factor,
        length_unit=unit_of["x"],
        n_dropouts=int((~keep).sum()),
        dropout_lines=tuple(int(p) for p in places[~keep]),
        columns={name: (values[keep], unit) for name, (values, unit) in extra.items()},
        channels=channels,
        metadata=metadata,
        source=source,
        lines=places[keep].astype(np.int64),
        place=place,
    )


def frame_track(
    frame,
    columns: ColumnMap | None,
    length_unit: str | None,
    time_unit: str | None,
    metadata: Mapping[str, str] | None,
    source: str,
) -> Track:
    """The Track of a DataFrame (see :meth:`Track.from_dataframe`)."""
    import pandas as pd

    if not isinstance(frame, pd.DataFrame):
        raise InputError(source, None, f"expected a pandas DataFrame, got {type(frame).__name__}")
    if frame.index.name is not None and frame.index.name not in frame.columns:
        frame = frame.reset_index()
    names = [str(c) for c in frame.columns]
    split = [split_name_unit(name, source, f"column {name[:40]!r}") for name in names]
    found = locate(split, columns, source, "columns", shown=names)
    missing = [c for c in ("t", "x", "y") if c not in found]
    if missing:
        raise InputError(
            source,
            "columns",
            f"no column(s) {', '.join(missing)} (need t, x, y; got {', '.join(names)[:200]}; "
            "a column map names others)",
        )
    unit_of = {channel: unit for channel, (_, unit) in found.items()}
    timedelta = pd.api.types.is_timedelta64_dtype(frame.iloc[:, found["t"][0]])
    if timedelta:
        if unit_of["t"] not in ("", "s") or time_unit not in (None, "s"):
            label = f"column {names[found['t'][0]][:40]!r}"
            raise InputError(source, label, "holds durations: they are read in s")
        unit_of["t"] = "s"
    check_units(unit_of, source, "columns", "column", length_unit, time_unit)
    data = {}
    labels = {}
    for channel, (i, _) in found.items():
        labels[channel] = f"column {names[i][:40]!r}"
        series = frame.iloc[:, i]
        if channel == "t" and timedelta:
            data[channel] = series.dt.total_seconds().to_numpy(dtype=float, na_value=np.nan)
        else:
            data[channel] = _numbers(series, source, labels[channel], channel)
    used = {i for i, _ in found.values()}
    extra = {}
    for i, (name, unit) in enumerate(split):
        if i not in used and name and name not in extra:
            values = pd.to_numeric(frame.iloc[:, i], errors="coerce")
            extra[name] = (values.to_numpy(dtype=float, na_value=np.nan), unit)
    meta = {}
    for key, value in (metadata or {}).items():
        text = repr(float(value)) if isinstance(value, int | float) else str(value)
        check_metadata(str(key).lower(), text, source, f"metadata {key}")
        meta[str(key).lower()] = text
    places = np.arange(len(frame))
    return assemble(source, data, unit_of, places, "row", labels, meta, extra)


def _numbers(series, source: str, label: str, name: str) -> np.ndarray:
    """A column as floats (missing values NaN); anything but plain numbers (text that
    is not one, booleans, timestamps, complex numbers) is refused naming its row."""
    import pandas as pd

    dtype = series.dtype
    if pd.api.types.is_bool_dtype(dtype):
        raise InputError(source, label, "holds true/false values, not numbers")
    if pd.api.types.is_datetime64_any_dtype(dtype):
        hint = " (give seconds on the track's clock)" if name == "t" else ""
        raise InputError(source, label, f"holds timestamps, not numbers{hint}")
    if pd.api.types.is_complex_dtype(dtype):
        raise InputError(source, label, "holds complex numbers")
    if pd.api.types.is_numeric_dtype(dtype):
        return series.to_numpy(dtype=float, na_value=np.nan)
    out = np.empty(len(series))
    for k, value in enumerate(series.to_numpy(dtype=object)):
        number = _cell(value)
        if number is None:
            raise InputError(
                source, f"row {k}, {label}", f"{name} = {str(value)[:40]!r} is not a number"
            )
        out[k] = number
    return out


def _cell(value: object) -> float | None:
    """One value of a text (object) column as a float, or None if it is not a number."""
    import pandas as pd

    if value is None or value is pd.NA or value is pd.NaT:
        return np.nan
    if isinstance(value, bool | np.bool_):
        return None
    if isinstance(value, int | float | np.integer | np.floating):
        return float(value)
    if isinstance(value, str):
        return np.nan if not value.strip() else parse_number(value.strip())
    return None
