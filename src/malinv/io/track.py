"""Nozzle tracks and test-stand logs: read (CSV, TDMS, DataFrames, arrays) and write (CSV).

A track is read into SI (s, m; thrust in N, spin in rev/s) once, here; the estimators
never see inches. A test-stand log is a track with more: a ``thrust`` channel (the
load cell), a ``spin`` channel (a tachometer), metadata (``# key: value`` lines before
a CSV header, a TDMS file's properties), irregular times, and dropouts per channel.

Every source goes through the same checks (:func:`_assemble`): times finite and
strictly increasing, values finite and of a sane size, units known, at least
:data:`MIN_SAMPLES` valid samples, metadata strict (a key once; ``ignition_time`` a
plain number in range). The CSV reader is strict where a lenient one would mislead:
numbers are plain decimals (no ``1_0``), a column appears once, a row has no more
cells than the header, and a last line cut short is refused (or left out, for a log
still being written). Its errors name the file, the line (and column), and the
problem in one line, with a hint for the usual mistakes (semicolons, tabs or decimal
commas; UTF-16). Parsing takes time linear in the input.
"""

from __future__ import annotations

import csv
import io
import math
import re
import sys
from array import array
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

import numpy as np

from .. import units
from ..errors import IncompleteTrack, InputError
from ..parameters import check_value
from .columns import ColumnMap, as_column_map, locate, split_name_unit
from .fileio import atomic_write_text
from .sources import is_stdin, open_input, source_name

if TYPE_CHECKING:
    import pandas

MIN_SAMPLES = 20
MAX_BYTES = 1 << 30
MAX_NUMBER_CHARS = 100  # a plain decimal longer than this is not a measurement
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
_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?")
_KEY = re.compile(r"[A-Za-z_][\w-]*")
_MAP_HINT = "; a column map names other columns (--columns t=Time,x=...,y=...)"


def parse_number(text: str) -> float | None:
    """A plain decimal (``-1.5``, ``.5``, ``2e-3``) or ``nan`` as a float, else None
    (``1_0``, ``inf``, ``0x10``, a decimal comma, more than 100 characters)."""
    if len(text) > MAX_NUMBER_CHARS:
        return None
    if _NUMBER.fullmatch(text):
        return float(text)
    return math.nan if text.lower() == "nan" else None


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

    Build one from a file with :func:`read_track`, from arrays in the lab's units with
    :meth:`from_arrays`, or from a pandas DataFrame with :meth:`from_dataframe`; the
    constructor itself takes SI arrays and checks their shape and order.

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
        return _assemble(source, data, unit_of, np.arange(n), "index", labels, meta, {})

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
        from .frames import frame_track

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


def _assemble(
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


def _delimiter_hint(line: str) -> str:
    if ";" in line and "," not in line.replace(";", ""):
        return " (the columns look separated by ';': malinv reads commas)"
    if "\t" in line:
        return " (the columns look separated by tabs: malinv reads commas)"
    if ";" in line:
        return (
            " (semicolons and decimal commas? malinv reads commas between columns and "
            "points in numbers)"
        )
    return ""


def _metadata(comments: list[tuple[int, str]], source: str) -> dict[str, str]:
    """``# key: value`` lines (line number, stripped text) as metadata: each key once,
    ``ignition_time`` a plain number in range."""
    metadata: dict[str, str] = {}
    first_line: dict[str, int] = {}
    for number, text in comments:
        key, sep, value = text[1:].partition(":")
        key = key.strip()
        if not sep or not _KEY.fullmatch(key):
            continue
        key = key.lower()
        if key in metadata:
            raise InputError(
                source,
                f"line {number}",
                f"metadata key {key!r} appears twice (lines {first_line[key]} and {number})",
            )
        value = value.strip()
        check_metadata(key, value, source, f"line {number}")
        metadata[key] = value
        first_line[key] = number
    return metadata


class _Lines:
    """The lines of a text stream, remembering the last one (was it ended?)."""

    def __init__(self, stream: TextIO) -> None:
        self.stream, self.last = stream, ""

    def __iter__(self) -> Iterator[str]:
        for line in self.stream:
            self.last = line
            yield line


def parse_track(
    text: str,
    source: str = "<memory>",
    *,
    columns: ColumnMap | Mapping[str, str] | str | None = None,
    length_unit: str | None = None,
    time_unit: str | None = None,
) -> Track:
    """Parse the text of a track CSV or test-stand log (see :func:`read_track`)."""
    stream = io.StringIO(text[1:] if text.startswith("\ufeff") else text)
    return _parse(stream, source, as_column_map(columns), length_unit, time_unit)


def _header(
    cells: list[str],
    source: str,
    line: int,
    columns: ColumnMap | None,
    length_unit: str | None,
    time_unit: str | None,
) -> tuple[dict[str, int], dict[str, str], dict[str, str], dict[str, int], dict[str, str]]:
    """The header row: each channel's cell, unit and label for errors (``column x``, or
    ``column x (Point 1 X)`` when mapped), and the other columns' cells and units."""
    where = f"line {line}"
    hint = _delimiter_hint(",".join(cells))
    split = [split_name_unit(raw, source, f"{where}: header cell", hint) for raw in cells]
    seen: dict[str, int] = {}
    for i, (name, _) in enumerate(split):
        if name and name in seen:
            raise InputError(
                source, where, f"column {name!r} appears twice (cells {seen[name] + 1} and {i + 1})"
            )
        seen.setdefault(name, i)
    found = locate(split, columns, source, where, shown=[c.strip() for c in cells])
    missing = [c for c in ("t", "x", "y") if c not in found]
    if missing:
        raise InputError(
            source,
            where,
            f"header lacks column(s) {', '.join(missing)} (need t, x, y; got "
            f"{', '.join(c.strip() for c in cells)[:200]}){hint or _MAP_HINT}",
        )
    index = {channel: i for channel, (i, _) in found.items()}
    unit_of = {channel: unit for channel, (_, unit) in found.items()}
    check_units(unit_of, source, where, "column", length_unit, time_unit)
    labels = {
        c: f"column {c}" if split[i][0] == c else f"column {c} ({cells[i].strip()[:40]})"
        for c, i in index.items()
    }
    used = set(index.values())
    extra = {name: i for i, (name, _) in enumerate(split) if name and i not in used}
    extra_units = {name: split[i][1] for name, i in extra.items()}
    return index, unit_of, labels, extra, extra_units


def _parse(
    stream: TextIO,
    source: str,
    columns: ColumnMap | None = None,
    length_unit: str | None = None,
    time_unit: str | None = None,
) -> Track:
    """Parse a track from a text stream, one line at a time."""
    lines = _Lines(stream)
    comments: list[tuple[int, str]] = []
    start, line = 0, ""
    for start, line in enumerate(lines):
        stripped = line.strip()
        if stripped and not stripped.startswith("#"):
            break
        if stripped:
            comments.append((start + 1, stripped))
    else:
        raise IncompleteTrack(source, None, "no header row (expected e.g. 't [s],x [in],y [in]')")
    metadata = _metadata(comments, source)
    try:
        header = next(csv.reader([line]))
    except (csv.Error, StopIteration) as exc:
        raise InputError(source, f"line {start + 1}", f"cannot read the header: {exc}") from None
    if any(h.strip() for h in header) and all(
        parse_number(h.strip()) is not None for h in header if h.strip()
    ):
        raise InputError(
            source, f"line {start + 1}", "no header row (expected e.g. 't [s],x [in],y [in]')"
        )
    index, unit_of, labels, extra, extra_units = _header(
        header, source, start + 1, columns, length_unit, time_unit
    )
    wanted = list(index)
    positions = [index[c] for c in wanted]
    extra_positions = list(extra.values())
    width = len(header)
    cols = {name: array("d") for name in (*wanted, *extra)}
    row_lines = array("q")
    reader = csv.reader(lines)
    number = start + 1
    failure: InputError | None = None
    cut = False  # the last row: fewer cells than the header and no line end
    try:
        for row in reader:
            number = start + 1 + reader.line_num
            if not row or all(not cell.strip() for cell in row):
                continue
            if len(row) > width:
                failure = InputError(
                    source,
                    f"line {number}",
                    f"{len(row)} cells where the header has {width}"
                    + _delimiter_hint(",".join(row)),
                )
                break
            cut = len(row) < width and not lines.last.endswith(("\n", "\r"))
            values = []
            for name, i in zip(wanted, positions, strict=True):
                text = row[i].strip() if i < len(row) else ""
                if not text:
                    if name == "t":
                        failure = InputError(source, f"line {number}", "t is empty")
                        break
                    values.append(math.nan)
                    continue
                value = parse_number(text)
                if value is None:
                    failure = _not_a_number(source, number, name, text, labels[name])
                    break
                values.append(value)
            if failure is not None:
                break
            for name, value in zip(wanted, values, strict=True):
                cols[name].append(value)
            for name, i in zip(extra, extra_positions, strict=True):
                value = parse_number(row[i].strip()) if i < len(row) else None
                cols[name].append(math.nan if value is None else value)
            row_lines.append(number)
    except csv.Error as exc:
        failure = InputError(source, f"line {number + 1}", f"cannot read the row: {exc}")
    except UnicodeDecodeError as exc:
        raise InputError(source, f"line {number + 1}", f"not UTF-8 text ({exc.reason})") from None
    if failure is None and cut:
        failure = InputError(
            source,
            f"line {number}",
            "the last line is cut short (no line end, fewer cells than the header): a file "
            "still being written? (filter --follow reads up to the last complete line)",
        )
    data = {name: np.frombuffer(cols[name], dtype=float) for name in wanted}
    places = np.frombuffer(row_lines, dtype=np.int64)
    extras = {name: (np.frombuffer(cols[name], dtype=float), extra_units[name]) for name in extra}
    if failure is not None:
        try:  # an earlier row's problem comes first
            _assemble(source, data, unit_of, places, "line", labels, metadata, extras)
        except IncompleteTrack:
            pass
        raise failure
    return _assemble(source, data, unit_of, places, "line", labels, metadata, extras)


def _not_a_number(source: str, line: int, name: str, text: str, label: str) -> InputError:
    where = f"line {line}" if name == "t" else f"line {line}, {label}"
    hint = ""
    head, comma, tail = text.partition(",")
    if comma and head.lstrip("+-").isdigit() and tail.isdigit():
        hint = " (a decimal comma? malinv reads points)"
    return InputError(source, where, f"{name} = {text[:40]!r} is not a number{hint}")


def read_track(
    path: str | Path,
    complete_lines: bool = False,
    *,
    columns: ColumnMap | Mapping[str, str] | str | None = None,
    length_unit: str | None = None,
    time_unit: str | None = None,
) -> Track:
    """Read a nozzle track or test-stand log: a CSV, or a TDMS file (NI LabVIEW).

    A CSV has an optional BOM, LF or CRLF line ends, ``#`` comment lines (and ``#
    key: value`` metadata) before a header row, and columns found by name: ``t``,
    ``x``, ``y``, each optionally with a unit in brackets (``t [ms]``, ``x [mm]``;
    defaults s and in), and for a log ``thrust [lbf|N|kN]`` and ``spin
    [rev/s|rpm|Hz|rad/s]``. Rows with an empty (or NaN) x or y are dropouts: skipped
    and counted; an empty thrust or spin cell is a dropout of that channel. A TDMS
    file (it starts with ``TDSm``) is read as :mod:`malinv.io.tdms` describes; it
    needs npTDMS (``pip install 'malinv[tdms]'``).

    Parameters
    ----------
    path
        The file; ``-`` (or ``/dev/stdin``) reads standard input. Only a regular
        file (or standard input) is read, up to 1 GiB.
    complete_lines
        A file a running stand is still writing: read only up to the last line end
        (a TDMS file: its complete segments). Otherwise a last line cut short (no
        line end, fewer cells than the header) is refused.
    columns
        Which column (or channel) is which, for other names: a
        :class:`~malinv.io.columns.ColumnMap`, a mapping ``{"x": "Point 1 X [mm]"}``
        or ``--columns`` text.
    length_unit, time_unit
        The unit of ``x``/``y`` and of ``t`` when the file gives none (defaults in
        and s); a file's own unit that disagrees is refused.

    Returns
    -------
    Track
        In SI units (s, m; thrust N, spin rev/s).

    Raises
    ------
    InputError
        Naming the file and the line: not a regular file or too large, no header or
        a missing or repeated column, a bad number, unit or metadata line, t not
        strictly increasing, fewer than 20 valid samples, a row longer than the
        header, a last line cut short.
    """
    source = source_name(path)
    column_map = as_column_map(columns)
    if str(path).lower().endswith(".tdms_index"):
        raise InputError(source, None, "is a TDMS index file: give the .tdms file beside it")
    stream, seekable = open_input(path, MAX_BYTES, "a track")
    try:
        head = stream.peek(200)[:200]
        if head.startswith(b"TDSm") or str(path).lower().endswith(".tdms"):
            if not head.startswith(b"TDSm"):
                raise InputError(source, None, "is not a TDMS file (it does not start with TDSm)")
            if not seekable:
                raise InputError(
                    source, None, "a TDMS file must be read from a seekable file (give its path, "
                    "or redirect it: malinv fit - < log.tdms), not from a pipe",
                )  # fmt: skip
            from .tdms import read_tdms

            return read_tdms(stream, source, column_map, length_unit, time_unit, complete_lines)
        if head.startswith((b"\xff\xfe", b"\xfe\xff")) or head.count(b"\x00") > 10:
            raise InputError(source, None, "the file looks like UTF-16: save it as UTF-8")
        binary = stream
        if complete_lines:
            data = stream.read()
            binary = io.BytesIO(data[: data.rfind(b"\n") + 1])
        text = io.TextIOWrapper(binary, encoding="utf-8-sig", newline="")
        try:
            return _parse(text, source, column_map, length_unit, time_unit)
        finally:
            text.detach()
    except UnicodeDecodeError as exc:
        raise InputError(source, None, f"not UTF-8 text ({exc.reason})") from None
    except OSError as exc:
        raise InputError(source, None, f"cannot read: {exc.strerror or exc}") from None
    finally:
        if not is_stdin(path):
            stream.close()


def as_track(
    value: Track | str | Path | pandas.DataFrame,
    *,
    columns: ColumnMap | Mapping[str, str] | str | None = None,
    length_unit: str | None = None,
    time_unit: str | None = None,
) -> Track:
    """A :class:`Track` from what an analyst holds: a Track, a path (CSV, TDMS, ``-``)
    or a pandas DataFrame (see :func:`read_track` and :meth:`Track.from_dataframe`).

    A Track already given is checked for its sample count; ``columns`` and the units
    apply to files and DataFrames only.
    """
    if isinstance(value, Track):
        if columns is not None or length_unit is not None or time_unit is not None:
            raise InputError(
                value.source, None, "a Track is read already: columns and units apply to files "
                "and DataFrames",
            )  # fmt: skip
        if len(value) < MIN_SAMPLES:
            raise IncompleteTrack(
                value.source, None, f"only {len(value)} samples (need at least {MIN_SAMPLES})"
            )
        return value
    if isinstance(value, str | Path):
        return read_track(value, columns=columns, length_unit=length_unit, time_unit=time_unit)
    pandas = sys.modules.get("pandas")
    if pandas is not None and isinstance(value, pandas.DataFrame):
        return Track.from_dataframe(
            value, columns=columns, length_unit=length_unit, time_unit=time_unit
        )
    raise InputError(
        "track",
        None,
        f"expected a path, a Track or a pandas DataFrame, got {type(value).__name__}",
    )


def format_track_csv(
    t_s: np.ndarray,
    x_m: np.ndarray,
    y_m: np.ndarray,
    length_unit: str = "in",
    comments: list[str] | None = None,
    channels: dict[str, tuple[np.ndarray, str]] | None = None,
    metadata: dict[str, str] | None = None,
) -> str:
    """Track CSV text: ``# key: value`` metadata and ``#`` comment lines, then
    ``t [s],x [unit],y [unit]`` and any channels (``name: (values in SI at t, unit)``,
    NaN written as an empty cell: a dropout)."""
    factor = units.length_factor(length_unit)
    out = io.StringIO()
    for key, value in (metadata or {}).items():
        out.write(f"# {key}: {value}\n")
    for line in comments or []:
        out.write(f"# {line}\n")
    channels = channels or {}
    scaled = {}
    for name, (values, unit) in channels.items():
        scaled[name] = np.asarray(values, float) / CHANNELS[name][unit.lower()]
    header = ["t [s]", f"x [{length_unit}]", f"y [{length_unit}]"]
    header += [f"{name} [{unit}]" for name, (_, unit) in channels.items()]
    out.write(",".join(header) + "\n")
    xs, ys = np.asarray(x_m) / factor, np.asarray(y_m) / factor
    for k, ti in enumerate(t_s):
        cells = [f"{ti:.9f}"]
        cells += ["" if math.isnan(v) else f"{v:.10e}" for v in (xs[k], ys[k])]
        cells += ["" if math.isnan(v[k]) else f"{v[k]:.8e}" for v in scaled.values()]
        out.write(",".join(cells) + "\n")
    return out.getvalue()


def write_track(
    path: str | Path,
    t_s: np.ndarray,
    x_m: np.ndarray,
    y_m: np.ndarray,
    length_unit: str = "in",
    comments: list[str] | None = None,
    inputs: tuple | list = (),
    channels: dict[str, tuple[np.ndarray, str]] | None = None,
    metadata: dict[str, str] | None = None,
) -> Path:
    """Write a track CSV (or a log, with ``channels`` and ``metadata``) atomically, never
    over one of ``inputs``; ``-`` writes standard output (see
    :func:`format_track_csv`)."""
    text = format_track_csv(t_s, x_m, y_m, length_unit, comments, channels, metadata)
    return atomic_write_text(path, text, inputs)


def write_log(path: str | Path, track: Track, comments: list[str] | None = None) -> Path:
    """Write a :class:`Track` with its channels and metadata as a test-stand log: one
    row per time of the track or of a channel (a channel's sample where the camera had
    a dropout is a row with empty x and y)."""
    t = np.union1d(track.t, np.concatenate([ch.t for ch in track.channels.values()] or [[]]))
    x, y = np.full(len(t), np.nan), np.full(len(t), np.nan)
    rows = np.searchsorted(t, track.t)
    x[rows], y[rows] = track.x, track.y
    channels = {}
    for name, ch in track.channels.items():
        full = np.full(len(t), np.nan)
        full[np.searchsorted(t, ch.t)] = ch.values
        channels[name] = (full, ch.unit)
    return write_track(
        path, t, x, y, track.length_unit, comments, channels=channels, metadata=track.metadata
    )
