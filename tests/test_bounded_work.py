"""Bounded work: a file far too large is refused from its first rows, reading stops at
the first sample past the limit, and one number grammar serves options and cells."""

from __future__ import annotations

import time

import pytest

from malinv import limits
from malinv.cli import main
from malinv.errors import InputError
from malinv.io import samples, track
from malinv.io.track import read_track

HEADER = "t [s],x [in],y [in]\n"


def _rows(n: int, start: int = 0) -> str:
    return "".join(f"{k / 1000:.4f},{0.01 * (k % 7):.4f},{-0.01 * (k % 5):.4f}\n"
                   for k in range(start, start + n))  # fmt: skip


def test_a_file_far_too_large_is_refused_from_its_first_rows(tmp_path, capsys):
    """1000 rows, then 4.5 GB (a sparse tail: nothing written, nothing to read): the
    size at the first rows' longest line is refused at once, before the tail is read
    (the tail's NUL bytes would fail otherwise, and the 1 GiB limit first)."""
    path = tmp_path / "huge.csv"
    path.write_text(HEADER + _rows(track.ROWS_SEEN))
    with path.open("r+b") as f:
        f.truncate(4_500_000_000 // 20)  # 225 MB at 20 bytes a row: 11e6 rows
    started = time.perf_counter()
    with pytest.raises(InputError, match=r"225 MB at \d+ bytes or fewer a row is 1e\+07 rows or "
                       r"more: more than 2000000 samples in a track \(refused before"):  # fmt: skip
        read_track(path)
    assert time.perf_counter() - started < 1.0
    assert main(["fit", str(path)]) == 2
    assert "refused before reading it all" in capsys.readouterr().err


def test_a_file_just_within_twice_the_limit_is_read_up_to_the_limit(tmp_path, monkeypatch):
    """Under the size rule (1999 rows at most where 1000 may be samples: read on), the
    sample past the limit stops the reading at its line; dropouts do not count."""
    monkeypatch.setattr(limits, "MAX_SAMPLES", 1000)
    monkeypatch.setattr(track, "ROWS_SEEN", 100)
    path = tmp_path / "long.csv"
    body = _rows(1001).splitlines(keepends=True)
    body[50] = body[50].split(",")[0] + ",,\n"  # a dropout
    path.write_text(HEADER + "".join(body) + _rows(200, 1001))
    with pytest.raises(InputError, match=r"long.csv: line 1003: more than 1000 samples"):
        read_track(path)
    path.write_text(HEADER + "".join(body))  # 1001 rows, 1000 samples
    assert len(read_track(path).t) == 1000


def test_the_size_rule_counts_what_is_left_after_the_first_rows(tmp_path, monkeypatch):
    monkeypatch.setattr(limits, "MAX_SAMPLES", 1000)
    monkeypatch.setattr(track, "ROWS_SEEN", 100)
    path = tmp_path / "big.csv"
    path.write_text(HEADER + _rows(2100))  # 21 bytes a row at most, 2100 rows: > 2000
    with pytest.raises(InputError, match="rows or more: more than 1000 samples"):
        read_track(path)


@pytest.mark.parametrize("cell", ["\u0663", "1_0", "0x10", "1.5.", "1e"])
def test_a_cell_is_a_number_as_an_option_value_is(cell):
    """One grammar: what an option value may not be, a cell may not be either (other
    scripts' digits were read in cells)."""
    assert limits.decimal(cell) is None and samples.parse_number(cell) is None
    with pytest.raises(InputError, match="is not a number"):
        track.parse_track(HEADER + _rows(30) + f"0.0300,{cell},0\n")


def test_a_cell_may_be_nan_and_too_large_a_cell_is_out_of_range():
    assert samples.parse_number("NaN") != samples.parse_number("NaN")  # a dropout
    assert limits.decimal("1e999") is None and samples.parse_number("1e999") == float("inf")
    with pytest.raises(InputError, match="line 32, column x: x = inf is out of range"):
        track.parse_track(HEADER + _rows(30) + "0.0300,1e999,0\n")

