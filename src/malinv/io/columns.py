"""Which column of a file is which channel: names as the lab's files have them.

malinv finds its channels (``t``, ``x``, ``y``, and a log's ``thrust`` and ``spin``) by
name, case-insensitive, in a CSV header, a TDMS file's channels or a DataFrame's
columns. A motion-analysis export calls them otherwise ("Time", "Point 1 X [mm]"): a
:class:`ColumnMap` says which is which, on the command line (``--columns
t=Time,x="Point 1 X",y="Point 1 Y"``) or in a lab profile's ``[columns]`` table
(:func:`read_profile`), written once per lab. A mapped name may carry a unit in
brackets, ``x="Point 1 X [mm]"``: it matches the column ``Point 1 X [mm]`` (whose
bracket agrees) or ``Point 1 X`` (which then is in mm).

Everything here runs in time linear in its input.
"""

from __future__ import annotations

import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from ..errors import InputError
from .sources import read_bytes

CHANNEL_NAMES = ("t", "x", "y", "thrust", "spin")
PROFILE_TABLES = ("columns",)
MAX_PROFILE_BYTES = 1 << 20


def split_name_unit(raw: str, source: str, where: str, hint: str = "") -> tuple[str, str]:
    """``NAME [UNIT]`` -> (lower-case name, lower-case unit or ""), in linear time.

    ``hint`` is appended to an error (a delimiter hint for a CSV header).
    """
    cell = raw.strip()
    open_at = cell.find("[")
    if open_at < 0:
        if "]" in cell:
            raise InputError(source, where, f"{raw[:40]!r} has ']' without '['{hint}")
        return cell.lower(), ""
    close_at = cell.find("]", open_at)
    if close_at < 0 or cell[close_at + 1 :].strip() or "[" in cell[open_at + 1 :]:
        raise InputError(source, where, f"{raw[:40]!r} is not NAME or NAME [UNIT]{hint}")
    return cell[:open_at].strip().lower(), cell[open_at + 1 : close_at].strip().lower()


@dataclass(frozen=True)
class ColumnMap:
    """Which column (or TDMS channel) holds each channel of a track or log.

    Attributes
    ----------
    entries
        ``(channel, name, unit)``: the channel (``t``, ``x``, ``y``, ``thrust``,
        ``spin``), the file's lower-case name for it, and the unit given with it
        (lower-case, ``""`` when the map gives none).
    origin
        Where the map came from (``"--columns"``, a profile's path), for errors.
    """

    entries: tuple[tuple[str, str, str], ...] = ()
    origin: str = "columns"

    def __post_init__(self) -> None:
        seen: dict[str, str] = {}
        for channel, name, _ in self.entries:
            if channel not in CHANNEL_NAMES:
                raise InputError(
                    self.origin,
                    channel,
                    f"unknown channel {channel!r} (channels: {', '.join(CHANNEL_NAMES)})",
                )
            if not name:
                raise InputError(self.origin, channel, "empty column name")
            if channel in seen:
                raise InputError(self.origin, channel, "is mapped twice")
            for other, other_name in seen.items():
                if other_name == name:
                    raise InputError(
                        self.origin, channel, f"column {name!r} is mapped to {other} already"
                    )
            seen[channel] = name

    @classmethod
    def parse(cls, text: str, origin: str = "--columns") -> ColumnMap:
        """A map from ``CHANNEL=NAME,...``; a name in double quotes may hold commas.

        Examples
        --------
        >>> ColumnMap.parse('t=Time,x="Point 1 X [mm]",y=Point 1 Y').get("x")
        ('point 1 x', 'mm')
        """
        items: list[tuple[str, str]] = []
        for item in _split_items(text, origin):
            key, sep, value = item.partition("=")
            if not sep:
                raise InputError(origin, None, f"expected CHANNEL=NAME, got {item.strip()[:60]!r}")
            items.append((key.strip().lower(), _unquote(value.strip())))
        return cls.from_pairs(items, origin)

    @classmethod
    def from_pairs(cls, pairs: Iterable[tuple[str, str]], origin: str = "columns") -> ColumnMap:
        """A map from ``(channel, "NAME [UNIT]")`` pairs."""
        entries = []
        for channel, value in pairs:
            if not isinstance(value, str):
                raise InputError(origin, str(channel), f"expected a column name, got {value!r}")
            name, unit = split_name_unit(value, origin, str(channel))
            entries.append((str(channel).strip().lower(), name, unit))
        return cls(tuple(entries), origin)

    def get(self, channel: str) -> tuple[str, str] | None:
        """The (name, unit) mapped to ``channel``, or None."""
        for key, name, unit in self.entries:
            if key == channel:
                return name, unit
        return None

    def merged(self, other: ColumnMap | None) -> ColumnMap:
        """This map with ``other``'s channels replacing its own (the command line's
        ``--columns`` over a profile's ``[columns]``)."""
        if other is None:
            return self
        given = {channel for channel, _, _ in other.entries}
        kept = tuple(e for e in self.entries if e[0] not in given)
        return ColumnMap(kept + other.entries, other.origin)

    def text(self) -> str:
        """The map as ``--columns`` text (canonical: lower-case, quoted)."""
        parts = []
        for channel, name, unit in self.entries:
            parts.append(f'{channel}="{name}{f" [{unit}]" if unit else ""}"')
        return ",".join(parts)


def _split_items(text: str, origin: str) -> list[str]:
    """Split at commas outside double quotes."""
    items, start, quoted = [], 0, False
    for i, char in enumerate(text):
        if char == '"':
            quoted = not quoted
        elif char == "," and not quoted:
            items.append(text[start:i])
            start = i + 1
    if quoted:
        raise InputError(origin, None, "a double quote is not closed")
    items.append(text[start:])
    return [item for item in items if item.strip()]


def _unquote(value: str) -> str:
    return value[1:-1] if len(value) >= 2 and value[0] == value[-1] == '"' else value


def as_column_map(value: ColumnMap | Mapping[str, str] | str | None) -> ColumnMap | None:
    """A :class:`ColumnMap` from a map, ``{"x": "Point 1 X [mm]", ...}``, or
    ``--columns`` text (None stays None)."""
    if value is None or isinstance(value, ColumnMap):
        return value
    if isinstance(value, str):
        return ColumnMap.parse(value, "columns")
    if isinstance(value, Mapping):
        return ColumnMap.from_pairs(value.items(), "columns")
    raise InputError(
        "columns", None, f"expected a mapping or CHANNEL=NAME text, got {type(value).__name__}"
    )


def locate(
    available: list[tuple[str, str]],
    columns: ColumnMap | None,
    source: str,
    where: str,
    kind: str = "column",
    qualified: list[str] | None = None,
    shown: list[str] | None = None,
) -> dict[str, tuple[int, str]]:
    """Each channel's position in ``available`` (``(name, unit)`` pairs, lower-case) and
    its unit (the file's, else the map's; ``""`` when neither gives one).

    A channel the map names must be there; an unmapped one is found by its own name
    when present. A name that occurs twice is refused only when a channel needs it.
    ``qualified`` gives each entry a second, unique name (a TDMS channel's
    ``group/channel``), which a mapped name may use; ``shown`` the names as the source
    spells them, for errors.
    """
    where_is: dict[str, list[int]] = {}
    for i, (name, _) in enumerate(available):
        where_is.setdefault(name, []).append(i)
    full = {name: i for i, name in enumerate(qualified or [])}
    listed = shown or qualified or [name for name, _ in available]
    mapped_names = {name for _, name, _ in (columns.entries if columns else ())}
    found: dict[str, tuple[int, str]] = {}
    for channel in CHANNEL_NAMES:
        entry = columns.get(channel) if columns else None
        if entry is None and channel in mapped_names:
            continue  # a column of that name is mapped to another channel
        name, given_unit = entry if entry else (channel, "")
        hits = [full[name]] if name in full else where_is.get(name, [])
        if not hits:
            if entry is not None:
                raise InputError(
                    source,
                    where,
                    f"{columns.origin}: {channel} = {name!r} is not a {kind} (the {kind}s: "
                    f"{', '.join(listed)[:200]})",
                )
            continue
        if len(hits) > 1:
            places = ", ".join(listed[h] if qualified else f"{kind} {h + 1}" for h in hits)
            hint = ": map it as group/channel" if qualified else ""
            problem = f"{kind} {name!r} appears {len(hits)} times ({places}){hint}"
            raise InputError(source, where, problem)
        index = hits[0]
        file_unit = available[index][1]
        if file_unit and given_unit and file_unit != given_unit:
            raise InputError(
                source,
                where,
                f"{kind} {name!r} is in [{file_unit}], the column map says [{given_unit}]",
            )
        found[channel] = (index, file_unit or given_unit)
    return found


@dataclass(frozen=True)
class Profile:
    """A lab profile: how the lab's files name their channels.

    Attributes
    ----------
    columns
        The ``[columns]`` table, as a :class:`ColumnMap`.
    source
        The profile's path.
    """

    columns: ColumnMap
    source: str


def read_profile(path: str | Path) -> Profile:
    """Read a lab profile (TOML), e.g. ``lab.toml``::

        # how our stand's files name their channels
        [columns]
        t = "Time [s]"
        x = "Point 1 X [mm]"
        y = "Point 1 Y [mm]"
        thrust = "Load Cell"

    Parameters
    ----------
    path
        The TOML file. Its only table is ``[columns]`` (channel = name, with an
        optional unit in brackets); anything else is refused, so that a setting
        never silently does nothing.

    Raises
    ------
    InputError
        Naming the file and the key: not readable, not TOML, an unknown table or
        channel, a name that is not text.
    """
    source = str(path)
    data = read_bytes(path, MAX_PROFILE_BYTES, "a lab profile")
    try:
        table = tomllib.loads(data.decode("utf-8-sig"))
    except UnicodeDecodeError as exc:
        raise InputError(source, None, f"not UTF-8 text ({exc.reason})") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(source, None, f"not valid TOML: {exc}") from None
    for key, value in table.items():
        if key not in PROFILE_TABLES:
            raise InputError(
                source, key, f"unknown setting (a profile has {', '.join(PROFILE_TABLES)})"
            )
        if not isinstance(value, dict):
            raise InputError(source, key, "must be a table ([columns])")
    pairs = table.get("columns", {})
    for channel, value in pairs.items():
        if not isinstance(value, str):
            kind = type(value).__name__
            raise InputError(source, f"columns.{channel}", f"expected a column name, got a {kind}")
    return Profile(ColumnMap.from_pairs(pairs.items(), source), source)
