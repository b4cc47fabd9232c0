"""Nozzle tracks and test-stand logs: read (CSV, TDMS, DataFrames) and write (CSV).

A track is read into SI (s, m; thrust in N, spin in rev/s) once, here; the estimators
never see inches. A test-stand log is a track with more: a ``thrust`` channel (the
load cell), a ``spin`` channel (a tachometer), metadata (``# key: value`` lines before
a CSV header, a TDMS file's properties), irregular times, and dropouts per channel.
:func:`read_track` reads a CSV or a TDMS file (:mod:`.tdms`), :func:`as_track` what
an analyst holds (a path, a :class:`~.samples.Track`, a DataFrame).

Every source goes through the same checks (:func:`.samples.assemble`): times finite
and strictly increasing, values finite and of a sane size, units known, at least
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
import os
import re
import sys
from array import array
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

import numpy as np

from .. import limits, units
from ..errors import IncompleteTrack, InputError
from .columns import ColumnMap, as_column_map, locate, split_name_unit
from .fileio import atomic_write_text
from .samples import (
    CHANNELS,
    MIN_SAMPLES,
    Channel,
    Track,
    assemble,
    check_metadata,
    check_units,
    parse_number,
)
from .sources import is_stdin, open_input, source_name

__all__ = [  # Channel and Track live in .samples; they are read and written here
    "CHANNELS", "MIN_SAMPLES", "Channel", "Track", "as_track", "format_track_csv",
    "parse_track", "read_track", "write_log", "write_track",
]  # fmt: skip

if TYPE_CHECKING:
    import pandas

MAX_BYTES = 1 << 30
_KEY = re.compile(r"[A-Za-z_][\w-]*")
_MAP_HINT = "; a column map names other columns (--columns t=Time,x=...,y=...)"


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
    """The lines of a text stream, remembering the last one (was it ended?), the
    characters read so far and the longest line since :meth:`measure` was called."""

    def __init__(self, stream: TextIO) -> None:
        self.stream, self.last = stream, ""
        self.chars = self.longest = 0

    def measure(self) -> None:
        """Start measuring the longest line (the data rows, past the header)."""
        self.longest = 0

    def __iter__(self) -> Iterator[str]:
        for line in self.stream:
            self.last = line
            self.chars += len(line)
            self.longest = max(self.longest, len(line))
            yield line


# A file is sized up from its first ROWS_SEEN data rows: at their longest, the bytes
# left mean at least so many rows more. Past twice the samples a track may have it is
# refused before the rest is read (twice: later rows may be longer, some rows are
# dropouts); otherwise reading stops at the first sample past the limit.
ROWS_SEEN = 1000


def _too_many_rows(source: str, rows: int, size: int, lines: _Lines) -> InputError | None:
    """An error if a file of ``size`` bytes, ``rows`` rows and ``lines.chars``
    characters in, holds at least twice :data:`malinv.limits.MAX_SAMPLES` rows."""
    at_least = rows + max(size - lines.chars, 0) / max(lines.longest, 1)
    if at_least <= 2 * limits.MAX_SAMPLES:
        return None
    return InputError(
        source, None, f"{size / 1e6:.0f} MB at {lines.longest} bytes or fewer a row is "
        f"{at_least:.2g} rows or more: more than {limits.MAX_SAMPLES} samples in a track "
        "(refused before reading it all; cut it to the firing)",
    )  # fmt: skip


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
    size: int | None = None,
) -> Track:
    """Parse a track from a text stream, one line at a time (``size``: the stream's
    bytes, when known, to refuse a file far too large from its first rows)."""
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
    at_x, at_y = wanted.index("x"), wanted.index("y")
    n_samples = 0
    lines.measure()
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
            n_samples += not (math.isnan(values[at_x]) or math.isnan(values[at_y]))
            if n_samples > limits.MAX_SAMPLES:
                failure = InputError(
                    source, f"line {number}", f"more than {limits.MAX_SAMPLES} samples in a "
                    "track (cut it to the firing)",
                )  # fmt: skip
                break
            for name, value in zip(wanted, values, strict=True):
                cols[name].append(value)
            for name, i in zip(extra, extra_positions, strict=True):
                value = parse_number(row[i].strip()) if i < len(row) else None
                cols[name].append(math.nan if value is None else value)
            row_lines.append(number)
            if size is not None and len(row_lines) == ROWS_SEEN:
                failure = _too_many_rows(source, len(row_lines), size, lines)
                if failure is not None:
                    break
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
            assemble(source, data, unit_of, places, "line", labels, metadata, extras)
        except IncompleteTrack:
            pass
        raise failure
    return assemble(source, data, unit_of, places, "line", labels, metadata, extras)


def _size(stream) -> int | None:
    """The bytes of a regular file's stream from where it stands, or None."""
    try:
        return os.fstat(stream.fileno()).st_size - stream.tell()
    except (OSError, ValueError, io.UnsupportedOperation):
        return None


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
        binary, size = stream, _size(stream) if seekable else None
        if complete_lines:
            data = stream.read()
            binary = io.BytesIO(data[: data.rfind(b"\n") + 1])
            size = data.rfind(b"\n") + 1
        text = io.TextIOWrapper(binary, encoding="utf-8-sig", newline="")
        try:
            return _parse(text, source, column_map, length_unit, time_unit, size)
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
