"""What the lab holds: exports with their own column names (column maps, lab profiles),
pandas DataFrames, arrays in the lab's units, and the batch as a DataFrame."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import malinv
from malinv import InputError, Track
from malinv.io.columns import ColumnMap, read_profile
from malinv.io.track import parse_track, read_track, write_log

DATA = Path(__file__).parents[1] / "data"
MM = 1e-3


@pytest.fixture(scope="module")
def plain():
    return read_track(DATA / "track_15rps_mm.csv")


def _export(track: Track) -> str:
    """The track as a motion-analysis program exports it: its own names, frame numbers,
    a z coordinate and a residual; dropouts as empty cells."""
    lines = ["Frame,Time,Point 1 X [mm],Point 1 Y [mm],Point 1 Z [mm],Residual [mm]"]
    for k, (t, x, y) in enumerate(zip(track.t, track.x / MM, track.y / MM, strict=True)):
        lines.append(f"{k + 1},{float(t)!r},{float(x)!r},{float(y)!r},{0.001 * k!r},0.12")
    middle = float(track.t[3] + track.t[4]) / 2
    lines.insert(5, f"0,{middle!r},,,,")  # a dropout between two frames
    return "\n".join(lines) + "\n"


def test_a_motion_analysis_export_is_read_through_a_column_map(plain):
    text = _export(plain)
    track = parse_track(text, "export.csv", columns='t=Time,x="Point 1 X",y="Point 1 Y"')
    np.testing.assert_array_equal(track.t, plain.t)
    np.testing.assert_array_equal(track.x, plain.x)
    assert track.length_unit == "mm" and track.n_dropouts == 1 and track.dropout_lines == (6,)
    assert sorted(track.columns) == ["frame", "point 1 z", "residual"]
    assert track.columns["point 1 z"][1] == "mm"
    # Units may be given in the map when the export has none, and must agree when it has.
    bare = text.replace(" [mm]", "", 2)
    assert (
        parse_track(bare, columns='t=Time,x="Point 1 X [mm]",y="Point 1 Y [mm]"').x[3]
        == (track.x[3])
    )
    with pytest.raises(InputError, match=r"line 1: column 'point 1 x' is in \[mm\], the column "
                                         r"map says \[in\]"):  # fmt: skip
        parse_track(text, "export.csv", columns='t=Time,x="Point 1 X [in]",y="Point 1 Y"')
    with pytest.raises(InputError) as info:
        parse_track(text, "export.csv", columns="t=Time,x=Point 2 X,y=Point 1 Y")
    assert str(info.value).startswith(
        "export.csv: line 1: columns: x = 'point 2 x' is not a column (the columns: Frame, "
        "Time, Point 1 X [mm], Point 1 Y [mm]"
    )
    lines = text.splitlines()
    cells = lines[3].split(",")
    lines[3] = ",".join([*cells[:2], "1e7", *cells[3:]])
    bad = "\n".join(lines) + "\n"
    needle = "line 4, column x (Point 1 X [mm]): x = 10000000 is out of range"
    with pytest.raises(InputError, match=re.escape(needle)):
        parse_track(bad, "export.csv", columns="t=Time,x=Point 1 X,y=Point 1 Y")


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("t=Time,x=X,t=T", "columns: t: is mapped twice"),
        ("t=Time,x=Time", "columns: x: column 'time' is mapped to t already"),
        ("z=Height", "unknown channel 'z'"),
        ('x="Point 1, X', "a double quote is not closed"),
        ("Time", "expected CHANNEL=NAME, got 'Time'"),
        ("x=", "columns: x: empty column name"),
        ("x=X [mm", "is not NAME or NAME [UNIT]"),
    ],
)
def test_bad_column_maps_are_refused(text, needle):
    with pytest.raises(InputError, match=re.escape(needle)):
        ColumnMap.parse(text, "columns")


def test_column_maps_quote_commas_merge_and_round_trip():
    given = ColumnMap.parse('t=Time [ms], x="Point 1, X [mm]", y = Y', "columns")
    assert given.get("t") == ("time", "ms") and given.get("x") == ("point 1, x", "mm")
    assert given.get("y") == ("y", "") and given.get("thrust") is None
    assert ColumnMap.parse(given.text()) == ColumnMap(given.entries, "--columns")
    merged = given.merged(ColumnMap.parse("x=Point 2 X,spin=Tacho [rpm]"))
    assert merged.get("x") == ("point 2 x", "") and merged.get("t") == ("time", "ms")
    assert merged.get("spin") == ("tacho", "rpm")


def test_a_lab_profile_names_the_columns_once(tmp_path, plain):
    profile = tmp_path / "lab.toml"
    profile.write_text(
        '# our stand\n[columns]\nt = "Time"\nx = "Point 1 X [mm]"\ny = "Point 1 Y [mm]"\n'
    )
    lab = read_profile(profile)
    assert lab.columns.get("x") == ("point 1 x", "mm") and lab.source == str(profile)
    track = parse_track(_export(plain), "export.csv", columns=lab.columns)
    np.testing.assert_array_equal(track.y, plain.y)
    for text, needle in [
        ('[columns]\nx = "A"\n[units]\nlength = "mm"\n', "units: unknown setting (a profile has"),
        ("[columns]\nx = 3\n", "columns.x: expected a column name, got a int"),
        ("[columns]\nz = 'Z'\n", "z: unknown channel 'z'"),
        ("columns = 'x'\n", "columns: must be a table"),
        ("[columns\n", "not valid TOML"),
    ]:
        profile.write_text(text)
        with pytest.raises(InputError, match=re.escape(needle)) as info:
            read_profile(profile)
        assert str(info.value).startswith(str(profile))
    with pytest.raises(InputError, match="is a folder"):
        read_profile(tmp_path)


def test_a_dataframe_fits_and_filters_as_its_csv():
    """pandas reads a CSV's numbers to the same floats: the same answer, exactly. (A
    DataFrame has no metadata lines: a log's trigger is given with them.)"""
    frame = pd.read_csv(DATA / "track_5rps.csv", comment="#")
    assert list(frame.columns) == ["t [s]", "x [in]", "y [in]"]
    a, b = malinv.fit(frame).to_dict(), malinv.fit(DATA / "track_5rps.csv").to_dict()
    assert a["parameters"] == b["parameters"] and a["noise_sigma"] == b["noise_sigma"]
    log = read_track(DATA / "log_hot_motor.csv")
    hot = pd.read_csv(DATA / "log_hot_motor.csv", comment="#")
    held = Track.from_dataframe(hot, metadata=log.metadata)
    a, b = malinv.filter(held).to_dict(), malinv.filter(log).to_dict()
    assert a["parameters"] == b["parameters"] and a["thrust"] == b["thrust"]


def test_a_dataframe_takes_units_a_map_and_its_index(plain):
    frame = pd.DataFrame({"Time": plain.t * 1e3, "X": plain.x / MM, "Y": plain.y / MM})
    track = Track.from_dataframe(
        frame, columns={"t": "Time", "x": "X", "y": "Y"}, length_unit="mm", time_unit="ms"
    )
    np.testing.assert_allclose(track.t, plain.t, rtol=1e-15, atol=1e-18)
    np.testing.assert_allclose(track.x, plain.x, rtol=1e-15)
    assert track.source == "<DataFrame>" and track.length_unit == "mm"
    indexed = pd.DataFrame({"x [mm]": plain.x / MM, "y [mm]": plain.y / MM},
                           index=pd.Index(plain.t, name="t [s]"))  # fmt: skip
    np.testing.assert_array_equal(Track.from_dataframe(indexed).t, plain.t)
    durations = pd.DataFrame({"t": pd.to_timedelta(plain.t, unit="s"), "x": plain.x, "y": plain.y})
    np.testing.assert_allclose(Track.from_dataframe(durations).t, plain.t, rtol=0, atol=1e-9)
    with pytest.raises(InputError, match=r"columns: column x is in \[mm\], but the unit given "
                                         r"is \[in\]"):  # fmt: skip
        Track.from_dataframe(indexed, length_unit="in")


def _frame(n=30, **columns):
    base = {"t": np.arange(n) * 0.01, "x": np.zeros(n), "y": np.zeros(n)}
    base.update(columns)
    return pd.DataFrame(base)


@pytest.mark.parametrize(
    ("frame", "needle"),
    [
        (_frame(x=["0.1"] * 5 + ["abc"] + ["0"] * 24), "row 5, column 'x': x = 'abc' is not a"),
        (_frame(x=[True] * 30), "column 'x': holds true/false values"),
        (
            _frame(t=pd.date_range("2026-01-01", periods=30, freq="ms")),
            "column 't': holds timestamps, not numbers (give seconds on the track's clock)",
        ),
        (_frame(t=np.r_[np.arange(29) * 0.01, 0.1]), "row 29: t = 0.1 does not increase"),
        (_frame(x=np.r_[np.zeros(29), np.inf]), "row 29, column 'x': x = inf is out of range"),
        (_frame(x=np.r_[np.zeros(15), np.full(15, np.nan)]), "only 15 valid samples"),
        (pd.DataFrame({"t": [0.0], "x": [0.0]}), "no column(s) y (need t, x, y; got t, x"),
        (_frame(**{"x [furlong]": np.zeros(30)}).drop(columns="x"), "unknown unit [furlong]"),
    ],
)
def test_bad_dataframes_name_the_column_and_row(frame, needle):
    with pytest.raises(InputError) as info:
        malinv.fit(frame)
    message = str(info.value)
    assert message.startswith("<DataFrame>") and needle in message and "\n" not in message


def test_a_dataframe_dropout_and_text_numbers():
    frame = _frame(x=["0.1"] * 3 + [None] + ["2e-3"] * 26)
    track = Track.from_dataframe(frame)
    assert track.n_dropouts == 1 and track.dropout_lines == (3,) and len(track) == 29
    assert track.x[0] == pytest.approx(0.1 * 0.0254)


def test_from_arrays_converts_units_and_checks_as_a_file(plain):
    meta = {"serial": "A-1", "ignition_time": 0.0}
    track = Track.from_arrays(plain.t * 1e3, plain.x / MM, plain.y / MM, length_unit="mm",
                              time_unit="ms", metadata=meta)  # fmt: skip
    np.testing.assert_allclose(track.x, plain.x, rtol=1e-15)
    assert track.metadata == {"serial": "A-1", "ignition_time": "0.0"}
    n = 40
    t, z = np.arange(n) * 0.01, np.zeros(n)
    thrust = np.full(n, 100.0)
    thrust[4] = np.nan
    log = Track.from_arrays(t, z, z, thrust=thrust, thrust_unit="lbf")
    assert log.channels["thrust"].n_dropouts == 1
    assert log.channels["thrust"].values[0] == pytest.approx(444.82216152605)
    for kwargs, needle in [
        ({"t": t[::-1]}, "index 1: t = 0.38 does not increase"),
        ({"x": z[:-1]}, "<arrays>: x: has 39 values, t has 40"),
        ({"length_unit": "furlong"}, "unknown unit [furlong] for array x"),
        ({"thrust": thrust}, "array thrust needs a unit"),
        ({"x": np.full(n, np.nan)}, "only 0 valid samples"),
        ({"x": [[0.0]] * n}, "x: must be one-dimensional"),
        ({"x": ["a"] * n}, "x: is not an array of numbers"),
        ({"metadata": {"ignition_time": "1_0"}}, "ignition_time = '1_0' is not a number"),
    ]:
        args = {"t": t, "x": z, "y": z, **kwargs}
        with pytest.raises(InputError) as info:
            Track.from_arrays(args.pop("t"), args.pop("x"), args.pop("y"), **args)
        assert needle in str(info.value), (kwargs, str(info.value))


@pytest.mark.parametrize(
    ("arguments", "needle"),
    [
        ((np.arange(3.0), np.zeros(3), np.zeros(2)), "t, x and y have 3, 3 and 2 samples"),
        ((np.zeros(0), np.zeros(0), np.zeros(0)), "the track has no samples"),
        ((np.array([0.0, 2.0, 1.0]), np.zeros(3), np.zeros(3)), "t[2]: t must strictly increase"),
        ((np.arange(3.0), np.array([0, np.nan, 0]), np.zeros(3)), "x[1]: nan is not finite"),
        ((None, np.zeros(3), np.zeros(3)), "t: must be one-dimensional, got shape ()"),
        ((["a", "b"], np.zeros(2), np.zeros(2)), "t: is not an array of numbers"),
    ],
)
def test_a_hand_built_track_raises_malinvs_error(arguments, needle):
    with pytest.raises(InputError, match=re.escape(needle)):
        Track(*arguments)


def test_a_track_object_is_taken_as_it_is_and_a_wrong_type_refused(plain):
    with pytest.raises(InputError, match="a Track is read already"):
        malinv.fit(plain, length_unit="mm")
    with pytest.raises(InputError, match="only 10 samples"):
        malinv.fit(Track(plain.t[:10], plain.x[:10], plain.y[:10], "mm"))
    with pytest.raises(
        InputError, match="expected a path, a Track or a pandas DataFrame, got list"
    ):
        malinv.fit([1, 2, 3])


def test_a_batch_is_a_typed_dataframe(monkeypatch):
    result = malinv.fit_many([DATA / "track_5rps.csv", DATA / "nowhere.csv"], fixed={"spin": 5.3})
    frame = result.to_pandas()
    assert len(frame) == 2 and frame["alpha"].dtype == np.float64
    assert frame["ignition_time_stderr"].dtype == np.float64  # empty in every row: NaN
    assert str(frame["converged"].dtype) == "boolean" and str(frame["track"].dtype) == "string"
    assert frame["converged"][0] and frame["converged"].isna()[1]
    assert frame["alpha"][0] == pytest.approx(3e-3, rel=0.01) and np.isnan(frame["alpha"][1])
    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(InputError, match=r"needs pandas: pip install 'malinv\[pandas\]'"):
        result.to_pandas()


@settings(derandomize=True, deadline=None, max_examples=15)
@given(
    st.lists(
        st.tuples(
            st.floats(1e-4, 0.1),
            st.one_of(st.none(), st.floats(-100, 100)),
            st.floats(-100, 100),
            st.one_of(st.none(), st.floats(0, 1e4)),
        ),
        min_size=20,
        max_size=60,
    ),
    st.sampled_from(["in", "mm", "m"]),
    st.sampled_from(["s", "ms"]),
)
def test_a_csv_its_dataframe_and_its_arrays_are_the_same_track(samples, length, time):
    """Every source goes through the same checks to the same Track: position dropouts,
    a channel's own dropouts, units."""
    t = np.cumsum([s[0] for s in samples])
    x = np.array([np.nan if s[1] is None else s[1] for s in samples])
    y = np.array([s[2] for s in samples])
    thrust = np.array([np.nan if s[3] is None else s[3] for s in samples])
    lines = [f"t [{time}],x [{length}],y [{length}],thrust [N]"]
    for row in zip(t, x, y, thrust, strict=True):
        lines.append(",".join("" if np.isnan(v) else repr(float(v)) for v in row))
    try:
        from_csv = parse_track("\n".join(lines) + "\n", "s")
    except InputError as exc:  # too few valid samples: every source says so
        with pytest.raises(InputError, match=re.escape(exc.problem)):
            Track.from_arrays(t, x, y, length_unit=length, time_unit=time)
        return
    frame = pd.DataFrame({lines[0].split(",")[k]: v for k, v in enumerate((t, x, y, thrust))})
    from_arrays = Track.from_arrays(t, x, y, length_unit=length, time_unit=time, thrust=thrust,
                                    thrust_unit="N", source="s")  # fmt: skip
    for other in (Track.from_dataframe(frame, source="s"), from_arrays):
        for name in ("t", "x", "y"):
            np.testing.assert_array_equal(getattr(other, name), getattr(from_csv, name))
        assert other.n_dropouts == from_csv.n_dropouts == int(np.isnan(x).sum())
        a, b = other.channels["thrust"], from_csv.channels["thrust"]
        np.testing.assert_array_equal(a.t, b.t)
        np.testing.assert_array_equal(a.values, b.values)
        assert a.n_dropouts == b.n_dropouts == int(np.isnan(thrust).sum())


def test_write_log_keeps_a_channels_sample_at_a_camera_dropout(tmp_path):
    n = 30
    t, x = np.arange(n) * 0.01, np.arange(n) * 1e-3
    x[5] = np.nan
    thrust = np.arange(n) * 10.0 + 1.0
    log = Track.from_arrays(t, x, x * 0 + 0.1, thrust=thrust, thrust_unit="N")
    assert log.n_dropouts == 1 and 0.05 in log.channels["thrust"].t
    back = read_track(write_log(tmp_path / "log.csv", log))
    np.testing.assert_array_equal(back.t, log.t)
    assert back.n_dropouts == 1 and back.dropout_lines == (7,)
    np.testing.assert_allclose(back.channels["thrust"].values, thrust, rtol=1e-8)
