"""Nozzle tracks and test-stand logs: read and write the CSV of CONVENTIONS.md.

A track is read into SI (s, m; thrust in N, spin in rev/s) once, here; the estimators
never see inches. A test-stand log is a track with more: a ``thrust`` column (the
load cell), a ``spin`` column (a tachometer), ``# key: value`` metadata before the
header, irregular times, and dropouts per channel.

The reader is strict where a lenient one would mislead: numbers are plain decimals
(no ``1_0``), a column appears once, a row has no more cells than the header, times
increase, and values are finite and of a sane size. Its errors name the file, the
line (and column), and the problem in one line, with a hint for the usual mistakes
(semicolons, tabs or decimal commas; UTF-16).
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from array import array
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import units
from ..errors import IncompleteTrack, InputError
from .fileio import atomic_write_text

MIN_SAMPLES = 20
MAX_BYTES = 1 << 30
LENGTH_UNITS = ("in", "ft", "mm", "cm", "m")
TIME_UNITS = ("s", "ms")
THRUST_UNITS = {"lbf": units.LBF_N, "lb": units.LBF_N, "n": 1.0, "kn": 1000.0}
SPIN_UNITS = {"rev/s": 1.0, "rps": 1.0, "hz": 1.0, "rpm": 1.0 / 60.0, "rad/s": 1.0 / (2 * math.pi)}
CHANNELS = {"thrust": THRUST_UNITS, "spin": SPIN_UNITS}
MAX_LENGTH_M = 1000.0  # a nozzle 1 km from the pivot is not a track
MAX_SPIN_REV_S = 1000.0
MAX_THRUST_N = 1e9
MAX_TIME_S = 1e10
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_META = re.compile(r"#\s*([A-Za-z_][\w-]*)\s*:\s*(.*?)\s*$")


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
        The file's unit for the column.
    n_dropouts
        Rows with an empty cell for this channel.
    lines
        The file's line number of each value.
    """

    t: np.ndarray
    values: np.ndarray
    unit: str
    n_dropouts: int = 0
    lines: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


@dataclass(frozen=True, repr=False)
class Track:
    """A measured (or simulated) nozzle track, in SI units.

    Attributes
    ----------
    t
        Sample times, s, strictly increasing (position dropouts removed).
    x, y
        Nozzle position, m.
    length_unit
        The file's length unit (results are reported in it).
    n_dropouts
        Rows skipped because x or y was empty (or NaN).
    dropout_lines
        Their line numbers in the file.
    columns
        Other numeric columns, by lower-case name: ``(values, unit)`` at the kept
        samples (NaN where empty or not a number).
    channels
        Test-stand channels (``thrust``, ``spin``), each at its own times.
    metadata
        ``# key: value`` lines before the header (``missile``, ``ignition_time``,
        ``serial``, and any other key).
    source
        File path, or ``"<memory>"``.
    lines
        The file's line number of each sample (empty for a track not read from a
        file).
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


def _split_header_cell(raw: str, source: str, line: int) -> tuple[str, str]:
    """``name [unit]`` -> (lower-case name, lower-case unit or ""), in linear time."""
    cell = raw.strip()
    open_at = cell.find("[")
    if open_at < 0:
        if "]" in cell:
            raise InputError(source, f"line {line}", f"header cell {raw!r} has ']' without '['")
        return cell.lower(), ""
    close_at = cell.find("]", open_at)
    if close_at < 0 or cell[close_at + 1 :].strip() or "[" in cell[open_at + 1 :]:
        raise InputError(
            source, f"line {line}", f"header cell {raw[:40]!r} is not NAME or NAME [UNIT]"
        )
    return cell[:open_at].strip().lower(), cell[open_at + 1 : close_at].strip().lower()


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


def _parse_header(
    cells: list[str], source: str, line: int
) -> tuple[dict[str, int], dict[str, str]]:
    index: dict[str, int] = {}
    unit_of: dict[str, str] = {}
    for i, raw in enumerate(cells):
        name, unit = _split_header_cell(raw, source, line)
        if not name:
            continue
        if name in index:
            raise InputError(
                source,
                f"line {line}",
                f"column {name!r} appears twice (cells {index[name] + 1} and {i + 1})",
            )
        index[name] = i
        unit_of[name] = unit
    missing = [c for c in ("t", "x", "y") if c not in index]
    if missing:
        raise InputError(
            source,
            f"line {line}",
            f"header lacks column(s) {', '.join(missing)} (need t, x, y; got "
            f"{', '.join(c.strip() for c in cells)[:200]}){_delimiter_hint(','.join(cells))}",
        )
    for name, allowed, default in (
        ("t", TIME_UNITS, "s"),
        ("x", LENGTH_UNITS, "in"),
        ("y", LENGTH_UNITS, "in"),
    ):
        unit = unit_of[name] or default
        if unit not in allowed:
            raise InputError(
                source,
                f"line {line}",
                f"unknown unit [{unit}] for column {name} (use {', '.join(allowed)})",
            )
        unit_of[name] = unit
    if unit_of["x"] != unit_of["y"]:
        raise InputError(source, f"line {line}", "x and y must have the same unit")
    for name, allowed in CHANNELS.items():
        if name in index:
            if not unit_of[name]:
                raise InputError(
                    source, f"line {line}", f"column {name} needs a unit ({', '.join(allowed)})"
                )
            if unit_of[name] not in allowed:
                raise InputError(
                    source,
                    f"line {line}",
                    f"unknown unit [{unit_of[name]}] for column {name} (use {', '.join(allowed)})",
                )
    return index, unit_of


def _number(text: str, source: str, where: str, name: str) -> float:
    if not _NUMBER.fullmatch(text):
        if text.lower() == "nan":
            return math.nan
        hint = (
            " (a decimal comma? malinv reads points)" if re.fullmatch(r"[+-]?\d+,\d+", text) else ""
        )
        raise InputError(source, where, f"{name} = {text[:40]!r} is not a number{hint}")
    value = float(text)
    if not math.isfinite(value):
        raise InputError(source, where, f"{name} = {text[:40]} is out of range")
    return value


def parse_track(text: str, source: str = "<memory>") -> Track:
    """Parse the text of a track CSV or test-stand log (see :func:`read_track`)."""
    return _parse(io.StringIO(text[1:] if text.startswith("\ufeff") else text), source)


def _parse(stream, source: str) -> Track:
    """Parse a track from a text stream, one line at a time."""
    metadata: dict[str, str] = {}
    start = 0
    line = ""
    for start, line in enumerate(stream):  # noqa: B007 - the header's index is kept
        stripped = line.strip()
        if stripped and not stripped.startswith("#"):
            break
        match = _META.match(stripped)
        if match:
            metadata[match.group(1).lower()] = match.group(2)
    else:
        raise IncompleteTrack(source, None, "no header row (expected e.g. 't [s],x [in],y [in]')")
    try:
        header = next(csv.reader([line]))
    except (csv.Error, StopIteration) as exc:
        raise InputError(source, f"line {start + 1}", f"cannot read the header: {exc}") from None
    reader = csv.reader(stream)
    if (
        header
        and all(_NUMBER.fullmatch(h.strip()) for h in header if h.strip())
        and any(h.strip() for h in header)
    ):
        raise InputError(
            source, f"line {start + 1}", "no header row (expected e.g. 't [s],x [in],y [in]')"
        )
    index, unit_of = _parse_header(header, source, start + 1)
    t_factor = units.time_factor(unit_of["t"])
    l_factor = units.length_factor(unit_of["x"])
    channel_factor = {n: CHANNELS[n][unit_of[n]] for n in CHANNELS if n in index}
    limits = {"thrust": MAX_THRUST_N, "spin": MAX_SPIN_REV_S}
    extra = {n: i for n, i in index.items() if n not in ("t", "x", "y", *CHANNELS)}
    width = len(header)
    cols = {n: array("d") for n in ("t", "x", "y", *channel_factor, *extra)}
    row_lines = array("q")
    dropouts: list[int] = []
    number = start + 1
    previous = -math.inf
    try:
        for row in reader:
            number = start + 1 + reader.line_num
            if not row or all(not cell.strip() for cell in row):
                continue
            where = f"line {number}"
            if len(row) > width:
                raise InputError(
                    source,
                    where,
                    f"{len(row)} cells where the header has {width}"
                    + _delimiter_hint(",".join(row)),
                )

            def cell(name: str, row: list[str] = row) -> str:
                i = index[name]
                return row[i].strip() if i < len(row) else ""

            t_text = cell("t")
            if not t_text:
                raise InputError(source, where, "t is empty")
            t_val = _number(t_text, source, where, "t")
            if math.isnan(t_val) or abs(t_val) * t_factor > MAX_TIME_S:
                raise InputError(source, where, f"t = {t_text[:40]} is out of range")
            if t_val <= previous:
                raise InputError(
                    source, where, f"t = {t_text} does not increase (t must strictly increase)"
                )
            previous = t_val
            xy = []
            for name in ("x", "y"):
                text_value = cell(name)
                value = (
                    _number(text_value, source, f"{where}, column {name}", name)
                    if text_value
                    else math.nan
                )
                if abs(value) * l_factor > MAX_LENGTH_M:
                    raise InputError(
                        source,
                        f"{where}, column {name}",
                        f"{name} = {text_value[:40]} is out of range",
                    )
                xy.append(value)
            if math.isnan(xy[0]) or math.isnan(xy[1]):
                dropouts.append(number)
                xy = [math.nan, math.nan]
            cols["t"].append(t_val * t_factor)
            row_lines.append(number)
            cols["x"].append(xy[0] * l_factor)
            cols["y"].append(xy[1] * l_factor)
            for name, factor in channel_factor.items():
                text_value = cell(name)
                value = (
                    _number(text_value, source, f"{where}, column {name}", name) * factor
                    if text_value
                    else math.nan
                )
                if abs(value) > limits[name]:
                    raise InputError(
                        source,
                        f"{where}, column {name}",
                        f"{name} = {text_value[:40]} is out of range",
                    )
                cols[name].append(value)
            for name in extra:
                text_value = cell(name)
                cols[name].append(float(text_value) if _NUMBER.fullmatch(text_value) else math.nan)
    except csv.Error as exc:
        raise InputError(source, f"line {number + 1}", f"cannot read the row: {exc}") from None
    except UnicodeDecodeError as exc:
        raise InputError(source, f"line {number + 1}", f"not UTF-8 text ({exc.reason})") from None

    t = np.frombuffer(cols["t"], dtype=float)
    x = np.frombuffer(cols["x"], dtype=float)
    keep = ~np.isnan(x)
    if keep.sum() < MIN_SAMPLES:
        raise IncompleteTrack(
            source, None, f"only {int(keep.sum())} valid samples (need at least {MIN_SAMPLES})"
        )
    channels = {}
    numbers = np.frombuffer(row_lines, dtype=np.int64)
    for name in channel_factor:
        values = np.frombuffer(cols[name], dtype=float)
        present = ~np.isnan(values)
        channels[name] = Channel(
            t[present].copy(), values[present].copy(), unit_of[name], int((~present).sum()),
            numbers[present].copy(),
        )  # fmt: skip
    columns = {
        name: (np.frombuffer(cols[name], dtype=float)[keep].copy(), unit_of[name]) for name in extra
    }
    return Track(
        t=t[keep].copy(),
        x=x[keep].copy(),
        y=np.frombuffer(cols["y"], dtype=float)[keep].copy(),
        length_unit=unit_of["x"],
        n_dropouts=len(dropouts),
        dropout_lines=tuple(dropouts),
        columns=columns,
        channels=channels,
        metadata=metadata,
        source=source,
        lines=numbers[keep].copy(),
    )


def read_track(path: str | Path, complete_lines: bool = False) -> Track:
    """Read a nozzle track CSV or test-stand log.

    The file has an optional BOM, LF or CRLF line ends, ``#`` comment lines (and
    ``# key: value`` metadata) before a header row, and columns found by name:
    ``t``, ``x``, ``y``, each optionally with a unit in brackets (``t [ms]``,
    ``x [mm]``; defaults s and in), and for a log ``thrust [lbf|N|kN]`` and
    ``spin [rev/s|rpm|Hz|rad/s]``. Rows with an empty (or NaN) x or y are dropouts:
    skipped and counted; an empty thrust or spin cell is a dropout of that channel.

    Parameters
    ----------
    path
        The CSV file.
    complete_lines
        Read only up to the last line end (a file a running stand is still writing:
        its last line may be half written).

    Returns
    -------
    Track
        In SI units (s, m; thrust N, spin rev/s).

    Raises
    ------
    InputError
        Naming the file and the line: not a regular file or too large, no header or
        a missing or repeated column, a bad number or unit, t not strictly
        increasing, fewer than 20 valid samples, a row longer than the header.
    """
    source = str(path)
    try:
        info = os.stat(path)
    except OSError as exc:
        raise InputError(source, None, f"cannot read: {exc.strerror or exc}") from None
    if not os.path.isfile(path):
        raise InputError(source, None, "is not a regular file")
    if info.st_size > MAX_BYTES:
        raise InputError(source, None, f"is {info.st_size / 2**30:.1f} GiB: too large for a track")
    try:
        with open(path, "rb") as raw:
            head = raw.read(200)
            if head.startswith((b"\xff\xfe", b"\xfe\xff")) or head.count(b"\x00") > 10:
                raise InputError(source, None, "the file looks like UTF-16: save it as UTF-8")
            raw.seek(0)
            stream = raw
            if complete_lines:
                data = raw.read()
                stream = io.BytesIO(data[: data.rfind(b"\n") + 1])
            with io.TextIOWrapper(stream, encoding="utf-8-sig", newline="") as text:
                return _parse(text, source)
    except UnicodeDecodeError as exc:
        raise InputError(source, None, f"not UTF-8 text ({exc.reason})") from None
    except OSError as exc:
        raise InputError(source, None, f"cannot read: {exc.strerror or exc}") from None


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
    over one of ``inputs`` (see :func:`format_track_csv`)."""
    text = format_track_csv(t_s, x_m, y_m, length_unit, comments, channels, metadata)
    return atomic_write_text(path, text, inputs)


def write_log(path: str | Path, track: Track, comments: list[str] | None = None) -> Path:
    """Write a :class:`Track` with its channels and metadata as a test-stand log."""
    channels = {}
    for name, ch in track.channels.items():
        full = np.full(len(track.t), np.nan)
        full[np.searchsorted(track.t, ch.t)] = ch.values
        channels[name] = (full, ch.unit)
    return write_track(
        path, track.t, track.x, track.y, track.length_unit, comments,
        channels=channels, metadata=track.metadata,
    )  # fmt: skip
