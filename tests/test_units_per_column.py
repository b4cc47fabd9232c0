"""One unit per column (issue 20 item 5): batch rows state their length unit, the study
reports in its options' units, the load cell's forces in the log's own unit."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import pytest

import malinv
from malinv import batch
from malinv.planning.study import Line, StudyResult
from malinv.units import INCH_M, LBF_N

DATA = Path(__file__).parents[1] / "data"


def _line(parameter: str, bias: float, sd: float, crb: float) -> Line:
    return Line(5.0, "fit", parameter, 0.0, bias, sd / 10, sd, crb, sd, 0, 0.95, 1.0, 10, 0)


def test_the_study_reports_lengths_in_inches_as_its_options_and_its_json_names_units():
    settings = {"alpha": 3e-3, "phase": 0.7, "rate_hz": 1000.0, "duration_s": 1.2,
                "noise_in": 0.02, "runs": 10, "seed": 1, "perturb": {}}  # fmt: skip
    lines = [_line("offset_x", 0.5 * INCH_M, 0.25 * INCH_M, 0.125 * INCH_M),
             _line("alpha", 2e-7, 1e-6, 8e-7)]  # fmt: skip
    result = StudyResult("report-typical", settings, lines)
    rows = {r.split()[2]: r.split() for r in result.report().splitlines() if " fit " in r}
    assert rows["offset_x"][3:7] == ["0.5", "0.025", "0.25", "0.125"]  # in, not m
    assert rows["alpha"][3:7] == ["2e-07", "1e-07", "1e-06", "8e-07"]  # rad
    assert "offsets in in as --offset and --noise" in result.report()
    units = {x["parameter"]: x["unit"] for x in result.to_dict()["lines"]}
    assert units == {"offset_x": "m", "alpha": "rad"}  # the JSON's lines are SI, and say so


def _in_newtons(path: Path, out: Path) -> Path:
    """The log with its load cell in N (values converted, header renamed)."""
    text = path.read_text()
    head, body = text.split("t [s]", 1)
    rows = list(csv.reader(io.StringIO("t [s]" + body)))
    k = rows[0].index("thrust [lbf]")
    rows[0][k] = "thrust [N]"
    for row in rows[1:]:
        if row[k]:
            row[k] = repr(float(row[k]) * LBF_N)
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    out.write_text(head + buf.getvalue())
    return out


@pytest.mark.parametrize("estimator", [malinv.fit, malinv.filter], ids=["fit", "filter"])
def test_the_load_cell_noise_is_reported_in_the_logs_unit(estimator, tmp_path):
    lbf = estimator(DATA / "log_hot_motor.csv")
    sigma_n = lbf.thrust["load_cell_sigma_n"]
    assert lbf.thrust["unit"] == "lbf"
    assert f"load-cell noise {sigma_n / LBF_N:.3g} lbf in the stderr" in lbf.report()
    newton = estimator(_in_newtons(DATA / "log_hot_motor.csv", tmp_path / "log_n.csv"))
    assert newton.thrust["unit"] == "N"
    assert math.isclose(newton.thrust["load_cell_sigma_n"], sigma_n, rel_tol=1e-6)
    assert f"load-cell noise {sigma_n:.3g} N in the stderr" in newton.report()


def test_every_length_in_a_batch_row_is_in_its_length_unit():
    result = batch.fit_many([DATA / "track_5rps.csv", DATA / "track_15rps_mm.csv"])
    inch, mm = result.rows
    assert (inch["length_unit"], mm["length_unit"]) == ("in", "mm")
    direct = malinv.fit(DATA / "track_15rps_mm.csv")
    assert direct.length_unit == "mm" and float(mm["noise_sigma"]) == direct.noise_sigma
    assert 0.3 < float(mm["noise_sigma"]) < 0.7  # about half a millimetre, not inches
    assert result.to_pandas()["length_unit"].tolist() == ["in", "mm"]
