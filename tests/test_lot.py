"""The lot report: a batch's rows read, judged, bounded, and drawn as one HTML page."""

from __future__ import annotations

import base64
import math
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import malinv
from malinv import batch
from malinv.cli import main
from malinv.lot import read_lot, tolerance_factor, write_lot_report

BROWSERS = ("chromium", "chromium-browser", "google-chrome")


def _row(track: str, alpha: float | None, low: float | None, high: float | None,
         measurement: bool = True, spec: float | None = None, **extra: str) -> dict:  # fmt: skip
    row = dict.fromkeys(batch.COLUMNS, "")
    row.update(track=track, status="ok", measurement="true" if measurement else "false",
               length_unit="in")  # fmt: skip
    for name, value in (("alpha", alpha), ("alpha_lower95", low), ("alpha_upper95", high),
                        ("spec", spec)):  # fmt: skip
        row[name] = "" if value is None else repr(value)
    row.update(extra)
    return row


SPEC = 2e-3
ROWS = [
    _row("pass.csv", 1.0e-3, 0.9e-3, 1.1e-3),
    _row("edge_pass.csv", 1.9e-3, 1.8e-3, float(np.nextafter(SPEC, 0))),
    _row("at_spec.csv", 1.9e-3, 1.8e-3, SPEC),
    _row("straddle.csv", 2.0e-3, 1.7e-3, 2.3e-3),
    _row("edge_fail.csv", 2.2e-3, float(np.nextafter(SPEC, 1)), 2.4e-3),
    _row("fail.csv", 3.0e-3, 2.9e-3, 3.1e-3),
    _row("not_detected.csv", 1e-5, 0.0, 1.5e-4),
    _row("wrong.csv", 1.5e-3, 1.4e-3, 1.6e-3, measurement=False,
         not_a_measurement="the model does not describe this track, so the values are not a "
         "measurement: residuals correlated | another"),
    {**dict.fromkeys(batch.COLUMNS, ""), "track": "bad.csv", "status": "error",
     "error": "bad.csv: line 3, column x: x = 'oops' is not a number"},
]  # fmt: skip
VERDICTS = ["PASS", "PASS", "INCONCLUSIVE", "INCONCLUSIVE", "FAIL", "FAIL", "PASS",
            "INCONCLUSIVE", "INCONCLUSIVE"]  # fmt: skip


@pytest.fixture
def results(tmp_path) -> Path:
    path = tmp_path / "results.csv"
    path.write_text(batch.format_rows(ROWS))
    return path


@pytest.fixture(scope="module")
def page(tmp_path_factory) -> Path:
    """The page of ROWS against a 2 mrad spec (drawn once: the figures take a while)."""
    folder = tmp_path_factory.mktemp("lot")
    (folder / "results.csv").write_text(batch.format_rows(ROWS))
    write_lot_report(folder / "results.csv", folder / "lot.html", "2mrad")
    return folder / "lot.html"


@pytest.mark.parametrize("n, k", [(5, 4.203), (10, 2.911), (20, 2.396), (30, 2.220), (50, 2.065)])
def test_the_tolerance_factor_is_the_tables(n, k):
    # One-sided normal tolerance factors, 95% content, 95% confidence (Natrella 1963,
    # Table A-7; NIST/SEMATECH e-Handbook 7.2.6.3), to their three decimals.
    assert tolerance_factor(n) == pytest.approx(k, abs=6e-4)


@pytest.mark.parametrize("n", [3, 10, 40])
def test_the_tolerance_bound_covers_95_percent_of_the_lot_in_95_percent_of_lots(n):
    rng = np.random.default_rng(n)
    draws = rng.standard_normal((40_000, n))
    bound = draws.mean(axis=1) + tolerance_factor(n) * draws.std(axis=1, ddof=1)
    covered = np.mean(bound >= 1.6448536269514722)  # the population's 95% point
    assert abs(covered - 0.95) < 0.005  # 4.6 binomial standard deviations


def test_each_row_is_judged_at_the_boundaries_and_the_bound_uses_the_measured_motors(results):
    lot = read_lot(results, spec=SPEC)
    assert [m.acceptance.verdict for m in lot.motors] == VERDICTS
    assert lot.counts == {"PASS": 3, "FAIL": 2, "INCONCLUSIVE": 4}
    alphas = [float(r["alpha"]) for r in ROWS[:7]]
    assert lot.measured == tuple(alphas)
    assert lot.mean == pytest.approx(np.mean(alphas), rel=1e-14)
    assert lot.sd == pytest.approx(np.std(alphas, ddof=1), rel=1e-14)
    assert lot.tolerance_upper == pytest.approx(lot.mean + tolerance_factor(7) * lot.sd, rel=1e-14)
    why = {m.track: m.why_not for m in lot.not_measurements}
    assert why == {"wrong.csv": "the model does not describe this track",
                   "bad.csv": "the estimate failed: bad.csv: line 3, column x: x = 'oops' is "
                              "not a number"}  # fmt: skip
    assert lot.motors[7].acceptance.reason == "not a measurement: the model does not describe " \
                                              "this track"  # fmt: skip


def test_the_spec_is_the_batchs_unless_given(tmp_path):
    path = tmp_path / "judged.csv"
    path.write_text(batch.format_rows([_row("a.csv", 1e-3, 0.9e-3, 1.1e-3, spec=1.05e-3)]))
    assert read_lot(path).spec == 1.05e-3
    assert read_lot(path).motors[0].acceptance.verdict == "INCONCLUSIVE"
    assert read_lot(path, "2mrad").motors[0].acceptance.verdict == "PASS"
    plain = tmp_path / "plain.csv"
    plain.write_text(batch.format_rows([_row("a.csv", 1e-3, 0.9e-3, 1.1e-3)]))
    lot = read_lot(plain)
    assert lot.spec is None and lot.counts == {} and lot.motors[0].acceptance is None
    assert math.isnan(lot.tolerance_upper)  # one measured motor: no bound


@pytest.mark.parametrize(
    "text, problem",
    [("", "line 1: is not a malinv batch results file"),
     ("a,b\n1,2\n", "line 1: is not a malinv batch results file"),
     ("track,status,error\nx,ok,\n", "line 1: has no alpha, alpha_stderr, measurement"),
     (None, "holds no motor")],
)  # fmt: skip
def test_a_file_that_is_not_results_is_one_line(tmp_path, text, problem):
    path = tmp_path / "r.csv"
    path.write_text(batch.format_rows([]) if text is None else text)
    with pytest.raises(malinv.InputError, match=re.escape(problem)) as err:
        read_lot(path)
    assert str(err.value).startswith(str(path)) and "\n" not in str(err.value)


def test_a_bad_cell_is_named_by_its_line(tmp_path):
    rows = [ROWS[0], {**ROWS[1], "alpha_upper95": "lots"}]
    path = tmp_path / "r.csv"
    path.write_text(batch.format_rows(rows))
    with pytest.raises(malinv.InputError, match="line 3: alpha_upper95 = 'lots' is not a number"):
        read_lot(path, SPEC)
    path.write_text(batch.format_rows(rows[:1]) + "x.csv,ok\n")
    with pytest.raises(malinv.InputError, match=r"line 3: has 2 cells, the header \d+"):
        read_lot(path)
    path.write_text(batch.format_rows([_row("a", 1e-3, 0, 2e-3, spec=1e-3),
                                       _row("b", 1e-3, 0, 2e-3, spec=2e-3)]))  # fmt: skip
    with pytest.raises(malinv.InputError, match="different specs: give --spec"):
        read_lot(path)


def test_the_page_holds_everything_and_needs_nothing_outside(page):
    page = page.read_text()
    assert page.startswith("<!DOCTYPE html>") and page.rstrip().endswith("</html>")
    sources = re.findall(r'(?:src|href)="([^"]*)"', page)
    assert len(sources) == 2 and all(s.startswith("data:image/png;base64,") for s in sources)
    for s in sources:
        assert base64.b64decode(s.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    assert "http" not in page and "<link" not in page and "<script" not in page
    assert "9 motors, 7 measured; spec alpha &lt; 2 mrad" in page
    assert f"k = {tolerance_factor(7):.4f}" in page and "From the 7 measured motors (of 9)" in page
    for verdict, count in (("PASS", 3), ("FAIL", 2), ("INCONCLUSIVE", 4)):
        assert f'<td class="{verdict}">{verdict}</td><td class="n">{count}</td>' in page
    assert "the estimate failed: bad.csv: line 3, column x: x = &#x27;oops&#x27;" in page


def test_the_command_line_writes_the_page_or_nothing(results, tmp_path, capsys, page):
    out = tmp_path / "lot.html"
    assert main(["lot", str(page.parent / "results.csv"), "-o", str(out), "--spec", "2mrad"]) == 0
    assert capsys.readouterr().out == (
        f"9 motors, 7 measured; 3 PASS, 2 FAIL, 4 INCONCLUSIVE; page in {out}\n"
    )
    assert out.read_bytes() == page.read_bytes()  # the same page, to the byte
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y\n0,0,0\n")
    fresh = tmp_path / "fresh.html"
    assert main(["lot", str(bad), "-o", str(fresh)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is not a malinv batch results file" in err
    assert not fresh.exists() and sorted(p.name for p in tmp_path.iterdir()) == [
        "bad.csv", "lot.html", "results.csv"]  # fmt: skip
    assert main(["lot", str(results), "-o", str(results)]) == 2
    assert "is an input of this command" in capsys.readouterr().err
    assert results.read_text() == batch.format_rows(ROWS)


def _browser() -> str | None:
    return next((b for b in map(shutil.which, BROWSERS) if b), None)


@pytest.mark.slow  # a browser's start takes seconds
def test_a_headless_browser_renders_the_page(page, tmp_path):
    browser = _browser()
    if browser is None:
        pytest.skip("no headless browser (apt-get install chromium) to render the lot page")
    from matplotlib.image import imread

    shot = tmp_path / "shot.png"
    width, height = 1100, 3000
    subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                    f"--window-size={width},{height}", f"--screenshot={shot}", page.as_uri()],
                   capture_output=True, timeout=120, check=True)  # fmt: skip
    rgb = imread(shot)[..., :3]
    assert rgb.shape == (height, width, 3)
    ink = rgb.min(axis=2) < 0.9
    rows = np.flatnonzero(ink.any(axis=1))
    assert ink.mean() > 0.02  # not blank
    assert 1200 < rows[-1] < height - 100  # the whole page, figures and tables, and no more
    fail = np.all(np.abs(rgb - np.array([0xC6, 0x28, 0x28]) / 255) < 0.08, axis=2)
    assert fail.sum() > 50  # the FAIL motors' red, in the figure and the tables
    figure_rows = ink[:, 100:1000].mean(axis=1) > 0.6  # a figure's frame spans the page
    assert figure_rows.sum() >= 2
