"""The examples run as scripts (``__main__``, in this process) and print what they
promise: their numbers checked against the truth they simulate or ship."""

from __future__ import annotations

import json
import math
import re
import runpy
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import assert_drawn, legend_labels

ROOT = Path(__file__).parents[1]
EXAMPLES = ROOT / "examples"


def _run(script: str, tmp_path, monkeypatch, capsys) -> list[str]:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", [str(EXAMPLES / script)])
    runpy.run_path(str(EXAMPLES / script), run_name="__main__")
    captured = capsys.readouterr()
    assert captured.err == ""
    return captured.out.splitlines()


def test_simulate_and_fit_recovers_its_truth(tmp_path, monkeypatch, capsys):
    lines = _run("simulate_and_fit.py", tmp_path, monkeypatch, capsys)
    assert lines[0] == "malinv fit of simulated firing: missile report-typical, consistent " + (
        "units, linear loss"
    )
    header = lines.index("parameter       truth     estimate     stderr  error/stderr")
    rows = [line.split() for line in lines[header + 1 :]]
    assert [r[0] for r in rows] == ["alpha", "phase", "spin"]
    truth = {"alpha": 2.5e-3, "phase": -0.6, "spin": 7.5}
    for name, value, estimate, stderr, z in rows:
        value, estimate, stderr, z = map(float, (value, estimate, stderr, z))
        assert value == truth[name]
        assert z == pytest.approx((estimate - value) / stderr, rel=0.05, abs=0.02)
        assert abs(z) < 4, name


def test_replay_log_converges_to_the_truth(tmp_path, monkeypatch, capsys):
    lines = _run("replay_log.py", tmp_path, monkeypatch, capsys)
    truth = json.loads((ROOT / "data" / "truth.json").read_text())["log_hot_motor.csv"]
    history = np.array([[float(v) for v in line.split()] for line in lines[1:13]])
    assert np.all(np.abs(history[:, 0] - np.arange(1, 13) / 10) < 0.04)  # every 0.1 s
    sd = history[:, 2]
    assert np.all(np.diff(sd) <= 0) and sd[-1] < sd[0] / 5  # the uncertainty shrinks
    assert np.all(np.abs(history[:, 1] - truth["alpha"] * 1e3) < 4 * sd)
    name, table_truth, filtered, fitted = lines[-2].split()
    assert name == "alpha" and float(table_truth) == pytest.approx(truth["alpha"] * 1e3)
    assert abs(float(filtered) - float(fitted)) < 0.2 * sd[-1]
    assert float(filtered) == pytest.approx(history[-1, 1], abs=0.5 * sd[-1])
    nis, lo, hi = map(
        float, re.fullmatch(r"mean NIS (\S+) \(95% band (\S+)-(\S+)\)", lines[-1]).groups()
    )
    assert lo < nis < hi


@pytest.mark.slow
def test_fit_a_lot_fits_every_motor_and_draws_the_lot(tmp_path, monkeypatch, capsys,
                                                      saved_figures):  # fmt: skip
    """24 motors on 2 worker processes (the batch layer's own tests cover the same path
    on 8 tracks by default)."""
    lines = _run("fit_a_lot.py", tmp_path, monkeypatch, capsys)
    assert lines[0] == "24 of 24 motors fitted"
    z_mean, z_sd = (float(v.split()[-1]) for v in lines[2].split(","))
    # 24 (estimate - truth) / stderr: their mean within 3/sqrt(24), their sd in the
    # chi-square(23) 99.9% band (0.54-1.5).
    assert abs(z_mean) < 3 / math.sqrt(24) and 0.54 < z_sd < 1.5
    figure = EXAMPLES / "output" / "lot_alpha.png"  # beside the script, not in the caller's
    assert lines[-2] == f"figure: {figure}" and list(tmp_path.iterdir()) == []
    assert lines[-1].startswith("against the spec 4mrad: ")
    assert lines[-1].endswith(f"page: {figure.with_name('lot.html')}")
    assert figure.with_name("lot.html").read_text().startswith("<!DOCTYPE html>")
    fig = saved_figures[-1]  # after the lot page's two
    assert_drawn(figure, fig, 110)
    spread, error = fig.axes
    assert (spread.get_xlabel(), spread.get_ylabel()) == ("alpha [mrad]", "motors")
    assert (error.get_xlabel(), error.get_ylabel()) == ("motor", "alpha error [urad]")
    assert legend_labels(spread) == ["fitted", "truth", "lot mean (fitted)"]
    assert sum(bar.get_height() for bar in spread.patches[:11]) == 24  # every motor binned
    assert len(error.get_lines()[0].get_xdata()) == 24
