"""TDMS logs (NI LabVIEW), read with npTDMS (``pip install 'malinv[tdms]'``).

A TDMS file holds groups of channels, each with properties. malinv reads it as it
reads a CSV log (CONVENTIONS.md, "TDMS logs"):

- channels are found by name in any group, as CSV columns are (``t``, ``x``, ``y``,
  ``thrust``, ``spin``, case-insensitive); a column map names others, by channel
  name or as ``group/channel`` (a name in two groups must be given so);
- each channel's ``unit_string`` property gives its unit (defaults s and in, as in a
  CSV; thrust and spin need one);
- without a ``t`` channel, time comes from the x channel's waveform timing:
  ``wf_start_offset + k wf_increment`` (in ``wf_xunit_string``, default s), y sharing
  it. A thrust or spin channel with waveform timing of its own keeps its own sample
  times, shifted by its ``wf_start_time`` less x's when both have one (a load cell
  sampled faster than the camera); otherwise it has the track's samples;
- the file's properties are the metadata: ``missile``, ``ignition_time`` (s on the
  track's clock, or a timestamp, placed on the clock by x's ``wf_start_time``),
  ``serial``, and any other property, kept as text.

All the CSV rules hold: NaN is a dropout (of x and y: the sample; of a channel: that
channel's), t strictly increasing, units and ranges checked, one-line errors naming
the file and the channel. A file whose last segment was cut off is refused, or read
up to its last complete samples for a log still being written (``complete_lines``).
"""

from __future__ import annotations

import logging
from contextlib import contextmanager
from typing import BinaryIO

import numpy as np

from .. import limits, units
from ..errors import InputError
from .columns import ColumnMap, locate
from .samples import TIME_UNITS, Track, assemble, check_metadata, check_units

TWO_TO_MINUS_64 = 2.0**-64


def _nptdms(source: str):
    try:
        import nptdms
    except ImportError:
        raise InputError(
            source, None, "reading TDMS needs npTDMS: pip install 'malinv[tdms]'"
        ) from None
    return nptdms


@contextmanager
def _quiet():
    """npTDMS logs its caveats (an incomplete last segment) on stderr itself: malinv
    says what they mean instead."""
    loggers = [
        logging.getLogger(name)
        for name in list(logging.root.manager.loggerDict)
        if name.startswith("nptdms")
    ]
    before = [log.disabled for log in loggers]
    for log in loggers:
        log.disabled = True
    try:
        yield
    finally:
        for log, was in zip(loggers, before, strict=True):
            log.disabled = was


def _timestamp_seconds(stamp) -> float | None:
    """A TDMS timestamp's seconds since 1904 (None if it is not one)."""
    if hasattr(stamp, "seconds") and hasattr(stamp, "second_fractions"):
        return float(stamp.seconds) + float(stamp.second_fractions) * TWO_TO_MINUS_64
    return None


def _between(later, earlier) -> float:
    """Seconds from one TDMS timestamp to another, without losing the fraction."""
    whole = int(later.seconds) - int(earlier.seconds)
    return whole + (int(later.second_fractions) - int(earlier.second_fractions)) * TWO_TO_MINUS_64


class _Timing:
    """A channel's waveform timing: start offset and increment (s), start time."""

    def __init__(self, channel, source: str, label: str) -> None:
        props = channel.properties
        self.increment = _finite(props["wf_increment"], source, label, "wf_increment")
        self.offset = _finite(props.get("wf_start_offset", 0.0), source, label, "wf_start_offset")
        unit = str(props.get("wf_xunit_string", "s") or "s").strip().lower()
        if unit not in TIME_UNITS:
            allowed = ", ".join(TIME_UNITS)
            raise InputError(
                source, label, f"wf_xunit_string [{unit}] is not a time unit ({allowed})"
            )
        factor = units.time_factor(unit)
        self.increment *= factor
        self.offset *= factor
        if not self.increment > 0:
            raise InputError(source, label, f"wf_increment must be positive, got {self.increment}")
        self.start = props.get("wf_start_time")
        if self.start is not None and _timestamp_seconds(self.start) is None:
            raise InputError(source, label, "wf_start_time is not a timestamp")

    def times(self, n: int, reference: _Timing | None = None) -> np.ndarray:
        """The sample times (s), on ``reference``'s clock when both have a start time."""
        shift = 0.0
        if reference is not None and self.start is not None and reference.start is not None:
            shift = _between(self.start, reference.start)
        return self.offset + shift + np.arange(n) * self.increment

    def same(self, other: _Timing) -> bool:
        starts = (self.start is None) == (other.start is None) and (
            self.start is None or _between(self.start, other.start) == 0.0
        )
        return self.increment == other.increment and self.offset == other.offset and starts


def _finite(value, source: str, label: str, name: str) -> float:
    """A waveform property's number: a number (:func:`malinv.limits.real`), or text
    written as the one grammar of numbers has it (:func:`malinv.limits.number_text`)."""
    if isinstance(value, str):
        number = limits.number_text(value.strip())
        if number is None:
            raise InputError(source, label, f"{name} = {value[:40]!r} is not a number")
        value = number
    return limits.real(value, source, f"{label}, {name}")


def _timing(channel, source: str, label: str) -> _Timing | None:
    return _Timing(channel, source, label) if "wf_increment" in channel.properties else None


def _values(channel, source: str, label: str) -> np.ndarray:
    data = channel[:]
    kind = getattr(getattr(data, "dtype", None), "kind", "")
    if not kind or kind not in "iuf":
        what = {"O": "text", "U": "text", "b": "true/false values", "c": "complex numbers"}
        raise InputError(source, label, f"holds {what.get(kind, 'timestamps')}, not numbers")
    return np.asarray(data, dtype=float)


def _property_text(value, key: str, clock: _Timing | None, source: str) -> str:
    """A file property as metadata text; a timestamp ``ignition_time`` placed on the
    track's clock (x's waveform start)."""
    if _timestamp_seconds(value) is not None:
        if key != "ignition_time":
            return str(value)
        if clock is None or clock.start is None:
            raise InputError(
                source, "file property ignition_time", "is a timestamp, but channel x has no "
                "wf_start_time to place it on the track's clock (give it in s)",
            )  # fmt: skip
        return repr(clock.offset + _between(value, clock.start))
    if isinstance(value, bool | np.bool_):
        return "true" if value else "false"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        return repr(float(value))
    return str(value).strip()


def read_tdms(
    stream: BinaryIO,
    source: str,
    columns: ColumnMap | None = None,
    length_unit: str | None = None,
    time_unit: str | None = None,
    complete_lines: bool = False,
) -> Track:
    """Read a TDMS log from a seekable binary stream (see the module docstring; called
    by :func:`malinv.io.track.read_track`, which opens the file)."""
    nptdms = _nptdms(source)
    try:
        with _quiet():
            tdms = nptdms.TdmsFile.read(stream, raw_timestamps=True)
            incomplete = tdms.file_status.incomplete_final_segment
    except InputError:
        raise
    except Exception as exc:  # npTDMS raises many kinds on a damaged file; say it in one line
        first = (str(exc).splitlines() or [type(exc).__name__])[0][:200]
        raise InputError(source, None, f"cannot read it as TDMS: {first}") from None
    if incomplete and not complete_lines:
        raise InputError(
            source, None, "its last segment is cut off (a file still being written? filter "
            "--follow reads up to the last complete samples)",
        )  # fmt: skip
    entries = [(group.name, channel) for group in tdms.groups() for channel in group.channels()]
    available = [
        (str(ch.name).strip().lower(), str(ch.properties.get("unit_string", "")).strip().lower())
        for _, ch in entries
    ]
    paths = [f"{group}/{ch.name}" for group, ch in entries]
    qualified = [path.lower() for path in paths]
    found = locate(available, columns, source, "channels", "channel", qualified, paths)
    missing = [c for c in ("x", "y") if c not in found]
    if missing:
        listed = ", ".join(paths)[:200] or "none"
        raise InputError(
            source, "channels", f"no channel(s) {', '.join(missing)} (channels: {listed}; "
            "a column map names others)",
        )  # fmt: skip
    chosen = {c: entries[i][1] for c, (i, _) in found.items()}
    labels = {c: f"channel '{entries[i][0]}/{entries[i][1].name}'" for c, (i, _) in found.items()}
    unit_of = {c: unit for c, (_, unit) in found.items()}
    timing = {c: _timing(chosen[c], source, labels[c]) for c in chosen}
    values = {c: _values(chosen[c], source, labels[c]) for c in chosen}
    has_t = "t" in chosen
    clock = timing["x"]
    if not has_t:
        if clock is None:
            raise InputError(
                source, labels["x"], "there is no t channel, and x has no waveform timing "
                "(wf_increment) to give the sample times",
            )  # fmt: skip
        unit_of["t"] = "s"  # the waveform's times are converted already
        time_unit = None
        if timing["y"] is not None and not timing["y"].same(clock):
            raise InputError(source, labels["y"], "its waveform timing differs from x's")
    check_units(unit_of, source, "channels", "channel", length_unit, time_unit)
    base = "t" if has_t else "x"
    n = len(values[base])
    rows = ["x", "y"] + [c for c in ("thrust", "spin") if c in chosen]
    own = {}
    for name in ("thrust", "spin"):
        if name not in chosen:
            continue
        mine = timing[name]
        shared = (
            mine is None or (not has_t and mine.same(clock)) or (has_t and len(values[name]) == n)
        )
        if not shared:
            rows.remove(name)
            own[name] = (mine.times(len(values[name]), None if has_t else clock), values[name])
    if incomplete:  # a log still being written: its samples complete in every channel
        n = min(len(values[c]) for c in [base, *rows])
    for name in rows:
        if len(values[name]) < n or (len(values[name]) > n and not incomplete):
            raise InputError(
                source, labels[name], f"has {len(values[name])} samples, {labels[base]} has "
                f"{n}, and it has no waveform timing of its own",
            )  # fmt: skip
    data = {name: values[name][:n] for name in rows}
    if has_t:
        data["t"] = values["t"][:n]
    else:
        data["t"] = clock.times(n)
    metadata: dict[str, str] = {}
    original: dict[str, str] = {}
    for key, value in tdms.properties.items():
        name = str(key).strip().lower()
        if name in metadata:
            raise InputError(
                source, f"file property {key!r}", f"is the same key as {original[name]!r}"
            )
        text = _property_text(value, name, None if has_t else clock, source)
        check_metadata(name, text, source, f"file property {key}")
        metadata[name], original[name] = text, str(key)
    return assemble(source, data, unit_of, np.arange(n), "sample", labels, metadata, {}, own)
