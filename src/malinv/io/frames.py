"""pandas DataFrames in and out: a track from an analyst's DataFrame.

pandas is optional: this module is imported only when a DataFrame is given (so pandas
is there already). The DataFrame's columns are named as a CSV's header cells, and go
through the same checks as a file (:func:`malinv.io.track._assemble`); errors name the
column and the row, counted from 0 as ``frame.iloc`` counts.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ..errors import InputError
from .columns import ColumnMap, locate, split_name_unit
from .track import Track, _assemble, check_metadata, check_units, parse_number


def frame_track(
    frame,
    columns: ColumnMap | None,
    length_unit: str | None,
    time_unit: str | None,
    metadata: Mapping[str, str] | None,
    source: str,
) -> Track:
    """The Track of a DataFrame (see :meth:`malinv.io.track.Track.from_dataframe`)."""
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
    return _assemble(source, data, unit_of, places, "row", labels, meta, extra)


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
