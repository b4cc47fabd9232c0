"""The track CSV reader (CONVENTIONS: header, units, comments, BOM, CRLF, dropouts)
and its one-line errors."""

from __future__ import annotations

import numpy as np
import pytest

from malinv import InputError
from malinv.cli import main
from malinv.track import parse_track, read_track, write_track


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
    values, unit = track.columns["thrust"]
    assert unit == "lbf" and values[2] == 200.0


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
        ("t,x,y\n" + _rows() + "\n0.5,abc,1", "line 27: x = 'abc' is not a number"),
        ("t,x,y\nnan,1,2\n" + _rows(), "line 2: t is nan"),
        ("t,x,y\ninf,1,2\n" + _rows(), "line 2: t is inf"),
        ("t,x,y\n" + _rows() + "\n0.1,1,1", "does not increase"),
        ("t,x,y\n" + _rows(10), "only 10 valid samples"),
        ("t [s],x [furlong],y [furlong]\n" + _rows(), "unknown unit [furlong]"),
        ("t [h],x,y\n" + _rows(), "unknown unit [h]"),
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
