"""The track CSV reader (CONVENTIONS: header, units, comments, BOM, CRLF, dropouts)
and its one-line errors."""

from __future__ import annotations

import numpy as np
import pytest

from malinv import InputError
from malinv.cli import main
from malinv.io.track import parse_track, read_track, write_track


def _rows(n: int = 25, fmt: str = "{t},{x},{y}") -> str:
    return "\n".join(fmt.format(t=i * 0.01, x=0.1 * i, y=-0.2 * i) for i in range(n))


def test_header_units_comments_bom_crlf_and_extra_columns(tmp_path):
    text = "\ufeff# a comment\r\n# another\r\nT [ms],Y [mm],thrust [lbf],X [mm]\r\n"
    text += "\r\n".join(f"{i * 10},{-2.0 * i},{100 * i},{1.0 * i}" for i in range(25)) + "\r\n"
    path = tmp_path / "track.csv"
    path.write_bytes(text.encode("utf-8"))
    track = read_track(path)
    assert len(track) == 25 and track.length_unit == "mm"
    np.testing.assert_allclose(track.t[:3], [0.0, 0.01, 0.02])
    np.testing.assert_allclose(track.x[:3], [0.0, 0.001, 0.002])
    np.testing.assert_allclose(track.y[1], -0.002)
    thrust = track.channels["thrust"]
    assert thrust.unit == "lbf" and thrust.values[2] == pytest.approx(200.0 * 4.4482216152605)


def test_defaults_are_seconds_and_inches():
    track = parse_track("t,x,y\n" + _rows())
    assert track.length_unit == "in"
    assert track.x[1] == pytest.approx(0.1 * 0.0254)


def test_dropouts_are_skipped_counted_and_located():
    lines = ["t [s],x [in],y [in]", *_rows(30).splitlines()]
    lines[5] = "0.04,,"
    lines[9] = "0.08,nan,0.1"
    track = parse_track("\n".join(lines), "f.csv")
    assert len(track) == 28 and track.n_dropouts == 2
    assert track.dropout_lines == (6, 10)
    assert 0.04 not in track.t


def test_round_trip_through_the_writer(tmp_path):
    t = np.linspace(0, 1, 50)
    path = write_track(tmp_path / "w.csv", t, 0.01 * t, -0.02 * t, "cm", ["made here"])
    track = read_track(path)
    assert track.length_unit == "cm"
    np.testing.assert_allclose(track.x, 0.01 * t, atol=1e-15)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("", "no header"),
        ("0.0,1,2\n" + _rows(), "no header"),
        ("t,x\n" + _rows(fmt="{t},{x}"), "lacks column(s) y"),
        ("t,x,y\n" + _rows() + "\n0.5,abc,1", "line 27, column x: x = 'abc' is not a number"),
        ("t,x,y\nnan,1,2\n" + _rows(), "line 2: t = nan is out of range"),
        ("t,x,y\ninf,1,2\n" + _rows(), "line 2: t = 'inf' is not a number"),
        ("t,x,y\n" + _rows() + "\n0.1,1,1", "does not increase"),
        ("t,x,y\n" + _rows(10), "only 10 valid samples"),
        ("t [s],x [furlong],y [furlong]\n" + _rows(), "unknown unit [furlong]"),
        ("t [h],x,y\n" + _rows(), "unknown unit [h]"),
        ("t,x,y\n" + _rows() + "\n0.5,1_0,1", "x = '1_0' is not a number"),
        ("t,x,y,X\n" + _rows(fmt="{t},{x},{y},{x}"), "column 'x' appears twice (cells 2 and 4)"),
        ("t,x,y\n" + _rows() + "\n0.5,1,1,7", "line 27: 4 cells where the header has 3"),
        ("t;x;y\n" + _rows(fmt="{t};{x};{y}"), "separated by ';'"),
        ("t\tx\ty\n" + _rows(fmt="{t}\t{x}\t{y}"), "separated by tabs"),
        ("t,x,y\n" + _rows() + "\n0.5,1e300,1", "x = 1e+300 is out of range"),
        ("t,x,y\n" + _rows() + "\n1e300,1,1", "t = 1e+300 is out of range"),
        ("t,x,y\n" + _rows() + "\n0.5," + "1" * 200_000 + ",1", "line 27"),
        ("t, x [in,y\n" + _rows(), "is not NAME or NAME [UNIT]"),
        ("t,x,y,thrust\n" + _rows(fmt="{t},{x},{y},5"), "column thrust needs a unit"),
        (
            "t,x,y,thrust [kgm]\n" + _rows(fmt="{t},{x},{y},5"),
            "unknown unit [kgm] for column thrust",
        ),
        ("t,x,y,spin [rpm]\n" + _rows(fmt="{t},{x},{y},fast"), "column spin: spin = 'fast'"),
    ],
)
def test_bad_tracks_name_file_line_and_problem(text, needle):
    with pytest.raises(InputError) as info:
        parse_track(text, "bad.csv")
    message = str(info.value)
    assert message.startswith("bad.csv") and needle in message and "\n" not in message


def test_cli_bad_track_exits_2_with_one_line(tmp_path, capsys):
    path = tmp_path / "bad.csv"
    path.write_text("t,x,y\n" + _rows() + "\n0.1,1,1\n")
    out = tmp_path / "result.json"
    assert main(["fit", str(path), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "bad.csv: line 27" in err and err.count("\n") == 1
    assert not out.exists()


def test_missing_file(tmp_path, capsys):
    assert main(["fit", str(tmp_path / "nowhere.csv")]) == 2
    assert "nowhere.csv: cannot read" in capsys.readouterr().err


def test_text_columns_are_allowed_and_units_case_insensitive():
    text = "t [S],x [IN],y [In],camera\n" + "\n".join(
        f"{i * 0.01},{0.1 * i},{0.2 * i},cam-{i % 2}" for i in range(25)
    )
    track = parse_track(text)
    assert track.length_unit == "in" and np.isnan(track.columns["camera"][0][0])


def test_a_log_keeps_its_channels_metadata_and_dropouts():
    lines = ["# missile: report-typical", "# serial: SN-0042", "# ignition_time: 0.05",
             "# note without a key", "# Operator: J. Doe",
             "t [ms],x [in],y [in],thrust [kN],spin [rpm]"]  # fmt: skip
    for i in range(30):
        thrust = "" if i == 3 else f"{0.5 * i}"
        x = "" if i == 7 else f"{0.01 * i}"
        lines.append(f"{i},{x},{-0.01 * i},{thrust},{300 + i}")
    track = parse_track("\n".join(lines), "log.csv")
    assert track.metadata == {
        "missile": "report-typical", "serial": "SN-0042", "ignition_time": "0.05",
        "operator": "J. Doe",
    }  # fmt: skip
    assert len(track) == 29 and track.n_dropouts == 1
    thrust, spin = track.channels["thrust"], track.channels["spin"]
    assert len(thrust.t) == 29 and thrust.n_dropouts == 1 and 0.003 not in thrust.t
    assert 0.007 in thrust.t  # a position dropout is not a thrust dropout
    assert thrust.values[1] == pytest.approx(500.0)  # 0.5 kN in N
    assert spin.values[0] == pytest.approx(5.0) and spin.unit == "rpm"  # 300 rpm in rev/s


def test_header_parsing_is_linear():
    """A header cell of many spaces and an unmatched '[' used to take seconds."""
    import time

    text = "t,x," + " " * 20000 + "[y\n" + _rows()
    begin = time.perf_counter()
    with pytest.raises(InputError, match="is not NAME or NAME"):
        parse_track(text, "slow.csv")
    assert time.perf_counter() - begin < 0.05


def test_utf16_and_devices_are_refused_with_a_hint(tmp_path, capsys):
    path = tmp_path / "wide.csv"
    path.write_bytes(("t,x,y\n" + _rows()).encode("utf-16"))
    with pytest.raises(InputError, match="looks like UTF-16: save it as UTF-8"):
        read_track(path)
    assert main(["fit", "/dev/zero"]) == 2
    err = capsys.readouterr().err
    assert "/dev/zero: is a device, not a regular file" in err and err.count("\n") == 1


# Linear time, on the cases that took minutes (issue 18); the bound is generous against
# a loaded machine, the quadratic versions took 76 s and more than 120 s.
def _timed(call, *args):
    import time

    begin = time.perf_counter()
    try:
        return call(*args), time.perf_counter() - begin
    except InputError as exc:
        return exc, time.perf_counter() - begin


def test_a_long_digit_cell_ending_in_a_letter_is_refused_in_linear_time():
    text = "t,x,y\n" + _rows() + "\n0.5," + "1" * 130_000 + "a,1\n"
    error, seconds = _timed(parse_track, text, "digits.csv")
    assert seconds < 2.0
    assert str(error).startswith("digits.csv: line 27, column x: x = '111") and "not a number" in (
        str(error)
    )


def test_a_metadata_line_of_many_inner_spaces_is_read_in_linear_time():
    text = "# serial: A" + " " * 150_000 + "B\n#" + " " * 150_000 + "no key\nt,x,y\n" + _rows()
    track, seconds = _timed(parse_track, text, "spaces.csv")
    assert seconds < 2.0
    assert track.metadata == {"serial": "A" + " " * 150_000 + "B"}


@pytest.mark.parametrize(
    ("head", "needle"),
    [
        ("# ignition_time: 1_0\n", "line 1: ignition_time = '1_0' is not a number"),
        ("# ignition_time: 1e300\n", "line 1: ignition_time = 1e+300 s is outside +-1e+10 s"),
        ("# ignition_time: inf\n", "line 1: ignition_time = 'inf' is not a number"),
        (
            "# serial: A\n# note\n# Serial: B\n",
            "line 3: metadata key 'serial' appears twice (lines 1 and 3)",
        ),
    ],
)
def test_metadata_is_strict(head, needle):
    with pytest.raises(InputError) as info:
        parse_track(head + "t,x,y\n" + _rows(), "meta.csv")
    assert str(info.value) == f"meta.csv: {needle}"


def test_a_semicolon_header_with_units_gets_the_delimiter_hint():
    with pytest.raises(InputError, match="separated by ';'"):
        parse_track("t [s];x [mm];y [mm]\n" + _rows(fmt="{t};{x};{y}"), "semi.csv")


def test_a_cut_last_line_is_refused_or_left_out_of_a_log_being_written(tmp_path):
    text = "t,x,y\n" + _rows() + "\n0.25,0.1"
    with pytest.raises(InputError, match="line 27: the last line is cut short"):
        parse_track(text, "cut.csv")
    path = tmp_path / "live.csv"
    path.write_text(text)
    assert len(read_track(path, complete_lines=True)) == 25
    # A whole last row without a line end is a file, not a cut.
    assert len(parse_track(text + ",0.2")) == 26


def test_only_regular_files_are_read_and_fifos_refused_without_blocking(tmp_path, monkeypatch):
    import os
    import threading

    fifo = tmp_path / "f.csv"
    os.mkfifo(fifo)
    errors = []
    reader = threading.Thread(target=lambda: errors.append(_timed(read_track, fifo)[0]))
    reader.start()
    reader.join(timeout=10)
    if reader.is_alive():  # unblock it before failing
        with open(fifo, "w"):
            pass
    assert not reader.is_alive(), "read_track blocked on a FIFO"
    assert str(errors[0]).startswith(f"{fifo}: is a FIFO (a named pipe), not a regular file")
    with pytest.raises(InputError, match="is a folder, not a file"):
        read_track(tmp_path)
    with pytest.raises(InputError, match="/dev/null: is a device, not a regular file"):
        read_track("/dev/null")
    big = tmp_path / "big.csv"
    big.write_text("t,x,y\n" + _rows())
    monkeypatch.setattr("malinv.io.track.MAX_BYTES", 100)
    with pytest.raises(InputError, match=r"big.csv: is \d+ bytes: too large for a track"):
        read_track(big)


def test_standard_input_is_read_for_dash_and_dev_stdin(monkeypatch):
    import io
    import sys

    text = "# serial: S\nt [ms],x [mm],y [mm]\n" + _rows(fmt="{t},{x},{y}")
    for name in ("-", "/dev/stdin"):
        monkeypatch.setattr(sys, "stdin", io.TextIOWrapper(io.BytesIO(text.encode())))
        track = read_track(name)
        assert len(track) == 25 and track.metadata == {"serial": "S"}
        assert track.source == ("<stdin>" if name == "-" else "/dev/stdin")
    monkeypatch.setattr(sys, "stdin", io.TextIOWrapper(io.BytesIO(text.encode())))
    monkeypatch.setattr("malinv.io.track.MAX_BYTES", 100)
    with pytest.raises(InputError, match="<stdin>: is 101 bytes: too large for a track"):
        read_track("-")
