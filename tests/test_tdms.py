"""TDMS logs (CONVENTIONS, "TDMS logs"): files written here with npTDMS itself, read as
their CSV twins are, fitted and filtered to the same answer; their one-line errors."""

from __future__ import annotations

import csv
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import malinv
from malinv import InputError
from malinv.io.track import read_track, write_track

nptdms = pytest.importorskip("nptdms")
from nptdms import ChannelObject, RootObject, TdmsWriter  # noqa: E402
from nptdms.timestamp import TdmsTimestamp  # noqa: E402

DATA = Path(__file__).parents[1] / "data"
HOT = DATA / "log_hot_motor.csv"


def _csv_columns(path: Path) -> dict[str, np.ndarray]:
    """A CSV's columns as the file's numbers (NaN where empty), by header cell."""
    lines = [line for line in path.read_text().splitlines() if not line.startswith("#")]
    rows = list(csv.reader(lines))
    return {
        name: np.array([float(r[i]) if r[i] else math.nan for r in rows[1:]])
        for i, name in enumerate(rows[0])
    }


def _write(path: Path, channels: list[tuple[str, str, np.ndarray, dict]], props=None) -> Path:
    with TdmsWriter(str(path)) as writer:
        objects = [RootObject(props or {})]
        objects += [ChannelObject(g, c, np.asarray(v), p) for g, c, v, p in channels]
        writer.write_segment(objects)
    return path


HOT_PROPERTIES = {"missile": "report-typical", "ignition_time": 0.05, "serial": "SN-0042"}


def _hot_tdms(path: Path, **overrides) -> Path:
    """The bundled hot-motor log as LabVIEW would write it: camera and stand groups,
    channel names in their own case, units as properties, metadata as file properties."""
    c = _csv_columns(HOT)
    channels = {
        "t": ("Camera", "t", c["t [s]"], {"unit_string": "s"}),
        "x": ("Camera", "X", c["x [in]"], {"unit_string": "in"}),
        "y": ("Camera", "Y", c["y [in]"], {"unit_string": "in"}),
        "thrust": ("Stand", "Thrust", c["thrust [lbf]"], {"unit_string": "lbf"}),
        "spin": ("Stand", "Spin", c["spin [rev/s]"], {"unit_string": "rev/s"}),
    }
    for name, value in overrides.items():
        if value is None:
            del channels[name]
        else:
            channels[name] = value
    return _write(path, list(channels.values()), HOT_PROPERTIES)


@pytest.fixture(scope="module")
def hot(tmp_path_factory):
    return _hot_tdms(tmp_path_factory.mktemp("tdms") / "hot.tdms")


def test_a_tdms_log_reads_as_its_csv_twin(hot):
    twin, log = read_track(HOT), read_track(hot)
    for name in ("t", "x", "y"):
        np.testing.assert_array_equal(getattr(log, name), getattr(twin, name))
    assert log.length_unit == "in" and log.source == str(hot)
    assert log.metadata == {"missile": "report-typical", "ignition_time": "0.05",
                            "serial": "SN-0042"}  # fmt: skip
    for name in ("thrust", "spin"):
        a, b = log.channels[name], twin.channels[name]
        np.testing.assert_array_equal(a.t, b.t)
        np.testing.assert_array_equal(a.values, b.values)
        assert a.unit == b.unit and a.n_dropouts == b.n_dropouts == 15
    assert log.channels["thrust"].where(3, "thrust") == "sample 3, channel 'Stand/Thrust'"


def test_a_tdms_log_fits_and_filters_to_its_csv_twins_answer(hot):
    for estimator in (malinv.fit, malinv.filter):
        a, b = estimator(hot).to_dict(), estimator(HOT).to_dict()
        assert a["parameters"] == b["parameters"], estimator
        assert a["noise_sigma"] == b["noise_sigma"] and a["thrust"] == b["thrust"]
        assert a["metadata"] == b["metadata"]


def test_waveform_timing_gives_the_times_and_a_faster_load_cell_keeps_its_own(tmp_path):
    """No t channel: t = wf_start_offset + k wf_increment; a load cell at 2 kHz that
    started 0.25 ms after the camera (wf_start_time) keeps its own sample times."""
    run = malinv.simulate("report-typical", 3e-3, 0.7, 5.3, t=np.arange(1200) * 1e-3)
    track = run.to_track(0.5, 7, "mm")
    twin = write_track(tmp_path / "twin.csv", track.t, track.x, track.y, "mm")
    cells = _csv_columns(twin)
    start = TdmsTimestamp(3_900_000_000, 0)
    later = TdmsTimestamp(3_900_000_000, int(0.25e-3 * 2**64))
    wave = {"wf_start_offset": 0.0, "wf_increment": 1e-3, "wf_start_time": start}
    load_t = 0.25e-3 + np.arange(2400) * 0.5e-3
    load = np.full(load_t.size, 1000.0)
    load[7] = math.nan
    path = _write(tmp_path / "wave.tdms", [
        ("Camera", "x", cells["x [mm]"], {"unit_string": "mm", **wave}),
        ("Camera", "y", cells["y [mm]"], {"unit_string": "mm", **wave}),
        ("Stand", "thrust", load, {"unit_string": "N", "wf_start_offset": 0.0,
                                   "wf_increment": 0.5e-3, "wf_start_time": later}),
    ], {"serial": "W-1", "bench": 3,
        "ignition_time": TdmsTimestamp(3_900_000_000, 2**60)})  # fmt: skip
    log = read_track(path)
    np.testing.assert_allclose(log.t, np.arange(1200) * 1e-3, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(log.x, read_track(twin).x)
    thrust = log.channels["thrust"]
    assert thrust.n_dropouts == 1 and len(thrust.t) == 2399
    np.testing.assert_allclose(thrust.t, np.delete(load_t, 7), rtol=0, atol=1e-15)
    assert log.metadata["bench"] == "3" and log.metadata["serial"] == "W-1"
    assert float(log.metadata["ignition_time"]) == pytest.approx(2**-4, abs=1e-15)
    # t from the waveform is k * 1e-3 within an ulp of the CSV's "%.9f": the answers
    # agree to 1e-14 (measured); the CSV itself keeps ten digits.
    a = malinv.fit(path, thrust="nominal", fixed={"ignition_time": 0.0, "unbalance": 0}).parameters
    b = malinv.fit(twin, fixed={"unbalance": 0}).parameters
    for name in ("alpha", "phase", "spin"):
        assert a[name].value == pytest.approx(b[name].value, rel=1e-12, abs=0), name
        assert a[name].stderr == pytest.approx(b[name].stderr, rel=1e-12, abs=0), name


def test_names_map_to_channels_by_name_or_group_path(tmp_path):
    c = _csv_columns(HOT)
    path = _write(tmp_path / "two.tdms", [
        ("Camera", "Time", c["t [s]"], {"unit_string": "s"}),
        ("Camera", "Point 1 X", c["x [in]"], {"unit_string": "in"}),
        ("Camera", "Point 1 Y", c["y [in]"], {}),
        ("Backup", "Point 1 Y", c["y [in]"] + 1.0, {"unit_string": "in"}),
    ])  # fmt: skip
    with pytest.raises(InputError, match="channel 'point 1 y' appears 2 times") as info:
        read_track(path, columns="t=Time,x=Point 1 X,y=Point 1 Y")
    assert "Camera/Point 1 Y" in str(info.value) and "Backup/Point 1 Y" in str(info.value)
    assert str(info.value).endswith("map it as group/channel")
    log = read_track(path, columns='t=Time,x=Point 1 X,y="camera/point 1 y [in]"')
    np.testing.assert_array_equal(log.y, read_track(HOT).y)


def _refused(path, needle, **kw):
    with pytest.raises(InputError) as info:
        read_track(path, **kw)
    message = str(info.value)
    assert message.startswith(str(path)) and needle in message and "\n" not in message, message


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        ({"x": None}, "no channel(s) x (channels: Camera/t, Camera/Y, Stand/Thrust, Stand/Spin"),
        (
            {"x": ("Camera", "x", np.zeros(1170), {"unit_string": "furlong"})},
            "unknown unit [furlong] for channel x",
        ),
        ({"thrust": ("Stand", "thrust", np.ones(1170), {})}, "channel thrust needs a unit"),
        (
            {"t": ("Camera", "t", np.r_[0.0, np.arange(1169) * 1e-3], {})},
            "sample 1: t = 0 does not increase",
        ),
        (
            {"x": ("Camera", "x", np.r_[1e6, np.zeros(1169)], {"unit_string": "in"})},
            "sample 0, channel 'Camera/x': x = 1000000 is out of range",
        ),
        (
            {"y": ("Camera", "y", np.zeros(1000), {})},
            "channel 'Camera/y': has 1000 samples, channel 'Camera/t' has 1170",
        ),
        (
            {"x": ("Camera", "x", np.array(["a"] * 1170), {})},
            "channel 'Camera/x': holds text, not numbers",
        ),
        ({"t": None}, "there is no t channel, and x has no waveform timing (wf_increment)"),
    ],
)
def test_bad_tdms_logs_are_one_line_naming_file_and_channel(tmp_path, overrides, needle):
    _refused(_hot_tdms(tmp_path / "bad.tdms", **overrides), needle)


def test_waveform_timing_must_agree_and_be_positive(tmp_path):
    wave = {"wf_start_offset": 0.0, "wf_increment": 1e-3}
    x = ("g", "x", np.zeros(100), wave)
    path = _write(
        tmp_path / "a.tdms", [x, ("g", "y", np.zeros(100), dict(wave, wf_increment=2e-3))]
    )
    _refused(path, "channel 'g/y': its waveform timing differs from x's")
    path = _write(tmp_path / "b.tdms", [("g", "x", np.zeros(100), dict(wave, wf_increment=0.0)),
                                        ("g", "y", np.zeros(100), {})])  # fmt: skip
    _refused(path, "wf_increment must be positive")


@pytest.mark.parametrize(
    ("props", "needle"),
    [
        ({"ignition_time": "1_0"}, "file property ignition_time: ignition_time = '1_0' is not a"),
        ({"ignition_time": 1e300}, "ignition_time = 1e+300 s is outside +-1e+10 s"),
        ({"serial": "A", "Serial": "B"}, "file property 'Serial': is the same key as 'serial'"),
        ({"ignition_time": TdmsTimestamp(3_900_000_000, 0)}, "channel x has no wf_start_time"),
    ],
)
def test_bad_file_properties_are_refused(tmp_path, props, needle):
    c = _csv_columns(HOT)
    path = _write(tmp_path / "p.tdms", [("g", "t", c["t [s]"], {}), ("g", "x", c["x [in]"], {}),
                                        ("g", "y", c["y [in]"], {})], props)  # fmt: skip
    _refused(path, needle)


def test_a_cut_file_is_refused_or_read_to_its_complete_samples(hot, tmp_path):
    data = hot.read_bytes()
    cut = tmp_path / "cut.tdms"
    cut.write_bytes(data[: len(data) - 4000])
    _refused(cut, "its last segment is cut off")
    partial = read_track(cut, complete_lines=True)
    full = read_track(hot)
    assert 0 < len(partial) < len(full)
    np.testing.assert_array_equal(partial.x, full.x[: len(partial)])


def test_not_tdms_index_or_without_nptdms(tmp_path, monkeypatch, hot):
    fake = tmp_path / "fake.tdms"
    fake.write_text("t,x,y\n")
    _refused(fake, "is not a TDMS file (it does not start with TDSm)")
    _refused(tmp_path / "a.tdms_index", "is a TDMS index file: give the .tdms file beside it")
    monkeypatch.setitem(sys.modules, "nptdms", None)
    _refused(hot, "reading TDMS needs npTDMS: pip install 'malinv[tdms]'")


def test_standard_input_reads_tdms_when_seekable_and_says_why_not_from_a_pipe(hot):
    code = "import malinv.io.track as t; print(len(t.read_track('-')))"
    with open(hot, "rb") as stdin:  # a redirect: seekable
        done = subprocess.run([sys.executable, "-c", code], stdin=stdin, capture_output=True,
                              text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0 and done.stdout.strip() == "1170", done.stderr
    done = subprocess.run([sys.executable, "-c", code], input=hot.read_bytes(),
                          capture_output=True, timeout=120)  # fmt: skip
    err = done.stderr.decode().strip().splitlines()[-1]
    assert "<stdin>: a TDMS file must be read from a seekable file" in err
