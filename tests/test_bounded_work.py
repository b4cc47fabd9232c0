"""Bounded work: a file far too large is refused from its first rows, reading stops at
the first sample past the limit, one number grammar serves options and cells, and
long work is announced before it starts."""

from __future__ import annotations

import io
import os
import time
from pathlib import Path

import pytest

import malinv
from malinv import limits
from malinv.cli import main
from malinv.errors import InputError
from malinv.estimation import filtering
from malinv.io import samples, track
from malinv.io.track import read_track

DATA = Path(__file__).parents[1] / "data"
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


class _Stop(Exception):
    """Raised by the recorder: the work announced is not done."""


@pytest.fixture
def announced(monkeypatch):
    """What the commands announce, with the work stopped at the announcement."""
    seen = []

    def record(cpu_s, what, jobs=1, stream=None):
        seen.append((cpu_s, what, jobs))
        raise _Stop

    monkeypatch.setattr(limits, "announce", record)
    return seen


def test_long_work_is_announced_in_one_line_and_short_work_is_not():
    out = io.StringIO()
    assert limits.announce(9.0, "fit of a.csv", stream=out) == 9.0 and out.getvalue() == ""
    assert limits.announce(95.0, "study of 400 tracks", jobs=1, stream=out) == 95.0
    assert out.getvalue() == ("malinv: study of 400 tracks: about 2 min, estimated from its "
                              "size (longer on a busy machine)\n")  # fmt: skip
    out = io.StringIO()
    two = min(2, os.cpu_count() or 1)
    assert limits.announce(60.0, "design", jobs=2, stream=out) == 60.0 / two
    assert out.getvalue().startswith(f"malinv: design: about {60 // two} s")


def test_the_cost_grows_with_samples_tracks_and_spin():
    fit = limits.work_seconds("fit", 1201, 10)
    assert fit == pytest.approx(10 * (0.03 + 1.201e-2))
    assert limits.work_seconds("fit", 1201, 10, spin=11.0) == pytest.approx(2 * fit)
    assert limits.work_seconds("filter", 1_000_000) == pytest.approx(38.025)


@pytest.mark.parametrize("estimator", ["fit", "filter"])
def test_the_estimators_announce_their_samples(announced, estimator):
    with pytest.raises(_Stop):
        getattr(malinv, estimator)(DATA / "track_5rps.csv", fixed={"unbalance": 0})
    (cpu_s, what, jobs), = announced  # fmt: skip
    assert what == f"{estimator} of {DATA / 'track_5rps.csv'} (1201 samples)" and jobs == 1
    assert cpu_s == limits.work_seconds(estimator, 1201)


def test_a_study_announces_every_track_at_its_spin(announced):
    with pytest.raises(_Stop):
        malinv.study(spins=[5.0, 11.0], runs=300, estimator="both", workers=2)
    (cpu_s, what, jobs), = announced  # fmt: skip
    assert what == "study of 1200 tracks of 1201 samples" and jobs == 2
    per = limits.work_seconds("fit", 1201, 300) + limits.work_seconds("filter", 1201, 300)
    assert cpu_s == pytest.approx(3 * per)  # 5 rev/s once, 11 rev/s twice the work


def test_a_design_announces_its_bounds_and_budgets(announced):
    with pytest.raises(_Stop):
        malinv.design(spins=[5.0, 11.0], rates_hz=[1000.0, 500.0], budget_spins=[11.0])
    (cpu_s, what, _), = announced  # fmt: skip
    assert what == "design of 4 settings and 1 budgets"
    bounds = limits.work_seconds("design_bounds", 1201 + 601)
    assert cpu_s == pytest.approx(3 * bounds + 2 * limits.work_seconds("design_budget", 1201))


def test_the_command_line_says_it_before_the_work(capsys, monkeypatch):
    """``study --runs 1000`` at 7.5 rev/s: about 60 s of fits; said, then stopped."""
    from malinv.planning import study

    def no_work(*args, **kwargs):
        raise _Stop

    monkeypatch.setattr(study, "tracks_for", no_work)
    with pytest.raises(_Stop):
        main(["study", "--spin", "7.5", "--runs", "1000"])
    err = capsys.readouterr().err
    assert err.startswith("malinv: study of 1000 tracks of 1201 samples: about 60 s")


def test_following_a_log_says_the_filters_estimate_once(monkeypatch, tmp_path):
    """``--follow`` re-filters the log at each new line: the time estimate is said at the
    first filter only (it repeated on every line of a log over ~260k samples), and
    :func:`limits.quiet_estimates` silences only its block."""
    out = io.StringIO()

    def slow_filter(track, **kwargs):
        return limits.announce(95.0, "filter", stream=out)

    monkeypatch.setattr(filtering, "filter", slow_filter)
    live = filtering.follow(tmp_path / "stand.csv")
    for _ in range(3):
        live._filter(None)
    assert out.getvalue().count("malinv: filter: about") == 1
    with limits.quiet_estimates():
        limits.announce(95.0, "study", stream=out)
    limits.announce(95.0, "design", stream=out)
    assert "study" not in out.getvalue() and out.getvalue().count("\n") == 2
