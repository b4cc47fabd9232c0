"""Nozzle tracks: read and write the track CSV of CONVENTIONS.md.

A track is read into SI (s, m) once, here; the estimators never see inches.
"""

from __future__ import annotations

import csv
import io
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import units
from .errors import InputError
from .fileio import atomic_write_text

MIN_SAMPLES = 20
LENGTH_UNITS = ("in", "ft", "mm", "cm", "m")
TIME_UNITS = ("s", "ms")
_HEADER = re.compile(r"^\s*([^\[\]]*?)\s*(?:\[\s*([^\]]*?)\s*\])?\s*$")


@dataclass(frozen=True, repr=False)
class Track:
    """A measured (or simulated) nozzle track, in SI units.

    Attributes
    ----------
    t
        Sample times, s, strictly increasing (dropouts removed).
    x, y
        Nozzle position, m.
    length_unit
        The file's length unit (results are reported in it).
    n_dropouts
        Rows skipped because x or y was empty (or NaN).
    dropout_lines
        Their line numbers in the file.
    columns
        Other columns, by lower-case name: ``(values, unit)``, values at the kept
        samples (NaN where empty or not a number).
    source
        File path, or ``"<memory>"``.
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    length_unit: str = "in"
    n_dropouts: int = 0
    dropout_lines: tuple[int, ...] = ()
    columns: dict[str, tuple[np.ndarray, str]] = field(default_factory=dict)
    source: str = "<memory>"

    def __len__(self) -> int:
        return len(self.t)

    def __repr__(self) -> str:
        return (
            f"Track(source={self.source!r}, n={len(self.t)}, "
            f"t=[{self.t[0]:.6g}, {self.t[-1]:.6g}] s, dropouts={self.n_dropouts}, "
            f"length_unit={self.length_unit!r})"
        )

    @property
    def length_factor(self) -> float:
        """Metres in one of the track's length units."""
        return units.length_factor(self.length_unit)


def _parse_header(
    names: list[str], source: str, line: int
) -> tuple[dict[str, int], dict[str, str]]:
    index: dict[str, int] = {}
    unit_of: dict[str, str] = {}
    for i, raw in enumerate(names):
        match = _HEADER.match(raw)
        name = (match.group(1) if match else raw).strip().lower()
        unit = (match.group(2) if match and match.group(2) is not None else "").strip().lower()
        if name and name not in index:
            index[name] = i
            unit_of[name] = unit
    missing = [c for c in ("t", "x", "y") if c not in index]
    if missing:
        raise InputError(
            source,
            f"line {line}",
            f"header lacks column(s) {', '.join(missing)} (need t, x, y; got {', '.join(names)})",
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
    return index, unit_of


def parse_track(text: str, source: str = "<memory>") -> Track:
    """Parse the text of a track CSV (see :func:`read_track`)."""
    if text.startswith("\ufeff"):
        text = text[1:]
    lines = text.splitlines()
    start = 0
    while start < len(lines) and (
        not lines[start].strip() or lines[start].lstrip().startswith("#")
    ):
        start += 1
    if start == len(lines):
        raise InputError(source, None, "no header row (expected e.g. 't [s],x [in],y [in]')")
    reader = csv.reader(io.StringIO("\n".join(lines[start:])))
    header = next(reader)
    try:
        [float(h) for h in header if h.strip()]
        numeric_header = any(h.strip() for h in header)
    except ValueError:
        numeric_header = False
    if numeric_header:
        raise InputError(
            source, f"line {start + 1}", "no header row (expected e.g. 't [s],x [in],y [in]')"
        )
    index, unit_of = _parse_header(header, source, start + 1)
    extra = {n: i for n, i in index.items() if n not in ("t", "x", "y")}

    t_list: list[float] = []
    x_list: list[float] = []
    y_list: list[float] = []
    extra_lists: dict[str, list[float]] = {n: [] for n in extra}
    dropouts: list[int] = []
    for offset, row in enumerate(reader):
        number = start + 2 + offset
        if not row or all(not cell.strip() for cell in row):
            continue
        where = f"line {number}"

        def cell(name: str, row: list[str] = row) -> str:
            i = index[name]
            return row[i].strip() if i < len(row) else ""

        t_text = cell("t")
        if not t_text:
            raise InputError(source, where, "t is empty")
        t_val = _number(t_text, source, where, "t")
        if not math.isfinite(t_val):
            raise InputError(source, where, f"t is {t_text} (must be finite)")
        if t_list and t_val <= t_list[-1]:
            raise InputError(
                source, where, f"t = {t_text} does not increase (t must strictly increase)"
            )
        x_text, y_text = cell("x"), cell("y")
        xy = [
            _number(v, source, where, n) if v else math.nan
            for v, n in ((x_text, "x"), (y_text, "y"))
        ]
        if any(math.isinf(v) for v in xy):
            raise InputError(source, where, "x or y is infinite")
        if any(math.isnan(v) for v in xy):
            dropouts.append(number)
            t_list.append(t_val)  # keeps the monotonicity check across dropouts
            x_list.append(math.nan)
            y_list.append(math.nan)
        else:
            t_list.append(t_val)
            x_list.append(xy[0])
            y_list.append(xy[1])
        for name in extra:
            extra_lists[name].append(_number_or_nan(cell(name)))

    t = np.array(t_list)
    x = np.array(x_list)
    keep = ~np.isnan(x)
    if keep.sum() < MIN_SAMPLES:
        raise InputError(
            source, None, f"only {int(keep.sum())} valid samples (need at least {MIN_SAMPLES})"
        )
    t_factor = units.time_factor(unit_of["t"])
    l_factor = units.length_factor(unit_of["x"])
    columns = {
        name: (np.array(values)[keep], _unit_of(header[extra[name]]))
        for name, values in extra_lists.items()
    }
    return Track(
        t=t[keep] * t_factor,
        x=x[keep] * l_factor,
        y=np.array(y_list)[keep] * l_factor,
        length_unit=unit_of["x"],
        n_dropouts=len(dropouts),
        dropout_lines=tuple(dropouts),
        columns=columns,
        source=source,
    )


def _number_or_nan(text: str) -> float:
    """Other columns are kept where numeric; text (a camera id, a note) becomes NaN."""
    try:
        return float(text) if text else math.nan
    except ValueError:
        return math.nan


def _unit_of(header_cell: str) -> str:
    match = _HEADER.match(header_cell)
    return (match.group(2) or "") if match else ""


def _number(text: str, source: str, where: str, name: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise InputError(source, where, f"{name} = {text!r} is not a number") from None


def read_track(path: str | Path) -> Track:
    """Read a nozzle track CSV.

    The file has an optional BOM, LF or CRLF line ends, ``#`` comment lines before
    a header row, and columns found by name: ``t``, ``x``, ``y``, each optionally
    with a unit in brackets (``t [ms]``, ``x [mm]``; defaults s and in). Rows with
    an empty (or NaN) x or y are dropouts: skipped and counted.

    Parameters
    ----------
    path
        The CSV file.

    Returns
    -------
    Track
        In SI units (s, m).

    Raises
    ------
    InputError
        Naming the file and the line: no header or a missing column, a non-numeric
        value, NaN or infinity in t, t not strictly increasing, fewer than 20 valid
        samples, or an unknown unit.
    """
    source = str(path)
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise InputError(source, None, f"cannot read: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(
            source, None, f"not UTF-8 text ({exc.reason} at byte {exc.start})"
        ) from None
    return parse_track(text, source)


def format_track_csv(
    t_s: np.ndarray,
    x_m: np.ndarray,
    y_m: np.ndarray,
    length_unit: str = "in",
    comments: list[str] | None = None,
) -> str:
    """Track CSV text: ``t [s],x [unit],y [unit]``, with ``#`` comment lines first."""
    factor = units.length_factor(length_unit)
    out = io.StringIO()
    for line in comments or []:
        out.write(f"# {line}\n")
    out.write(f"t [s],x [{length_unit}],y [{length_unit}]\n")
    for ti, xi, yi in zip(t_s, np.asarray(x_m) / factor, np.asarray(y_m) / factor, strict=True):
        out.write(f"{ti:.9f},{xi:.10e},{yi:.10e}\n")
    return out.getvalue()


def write_track(
    path: str | Path,
    t_s: np.ndarray,
    x_m: np.ndarray,
    y_m: np.ndarray,
    length_unit: str = "in",
    comments: list[str] | None = None,
) -> Path:
    """Write a track CSV atomically (see :func:`format_track_csv`)."""
    return atomic_write_text(path, format_track_csv(t_s, x_m, y_m, length_unit, comments))
