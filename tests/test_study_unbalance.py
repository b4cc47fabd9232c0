"""``malinv study`` with an unbalanced truth (issue 16 item 5): the truth's unbalance
given or drawn from the seed, the unbalance estimated, lengths reported in the
options' inches; the Monte Carlo's coverage and scatter against the bound."""

from __future__ import annotations

import json
import math

import pytest

import malinv
from malinv.cli import main
from malinv.planning.study import draw_unbalance, study

INCH = 0.0254
TRUTH = {"cg_offset_x": 0.005, "cg_offset_y": -0.003, "tilt_x": 5e-5, "tilt_y": -3e-5}


@pytest.fixture(scope="module")
def small():
    return study(spins=[10.0], alpha=2e-3, phase=0.4, runs=2, seed=3,
                 free=["unbalance"], unbalance=TRUTH)  # fmt: skip


@pytest.mark.slow
def test_the_truth_is_the_unbalanced_missile_and_the_unbalance_is_estimated(small):
    assert small.settings["free"][-4:] == ["cg_offset_x", "cg_offset_y", "tilt_x", "tilt_y"]
    assert small.settings["unbalance_truth"] == [TRUTH]
    line = small.line(10.0, "cg_offset_x")
    assert line.truth == pytest.approx(0.005 * INCH) and line.failed == 0
    assert small.line(10.0, "tilt_y").truth == -3e-5
    # Within 4 bounds of the truth on both runs (SI errors, the records in inches).
    for name in ("alpha", "cg_offset_x", "tilt_x"):
        x = small.line(10.0, name)
        assert abs(x.bias) + x.sd < 4 * x.crb, name


@pytest.mark.slow
def test_the_report_shows_cg_offsets_in_the_options_inches(small):
    text = small.report()
    row = next(r for r in text.splitlines() if "cg_offset_x" in r).split()
    x = small.line(10.0, "cg_offset_x")
    assert float(row[6]) == pytest.approx(x.crb / INCH, rel=2e-3)  # the bound column
    assert "CG offsets in in" in text


def test_a_drawn_unbalance_comes_from_the_seed_and_differs_per_point():
    first = [draw_unbalance((0.01, 1e-4), 1, point) for point in (0, 1)]
    assert first == [draw_unbalance((0.01, 1e-4), 1, point) for point in (0, 1)]
    assert first[0] != first[1] and first[0] != draw_unbalance((0.01, 1e-4), 2, 0)
    assert abs(first[0]["cg_offset_x"]) < 5 * 0.01 and abs(first[0]["tilt_y"]) < 5e-4
    # The spread's units: the CG offsets scale with the first, the tilts with the second.
    wide = draw_unbalance((0.02, 1e-4), 1, 0)
    assert (
        wide["cg_offset_y"] == 2 * first[0]["cg_offset_y"] and wide["tilt_x"] == first[0]["tilt_x"]
    )


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        ({"unbalance": {"alpha": 1.0}}, "not an unbalance parameter"),
        ({"unbalance": {"tilt_x": 1.0}}, "tilt_x"),
        ({"unbalance_spread": (0.01, -1.0)}, "two sizes >= 0"),
        ({"unbalance_spread": (0.01, 1e-4), "unbalance": TRUTH}, "no unbalance values"),
    ],
)
def test_bad_unbalance_options_are_one_line(kwargs, needle):
    with pytest.raises(malinv.InputError, match=needle):
        study(runs=2, **kwargs)


def test_the_command_line_takes_the_unbalance(capsys):
    code = main(["study", "--spin", "10", "--alpha", "0.002", "--rate", "100", "--duration",
                 "0.3", "--runs", "2", "--unbalance", "cg_offset_x=0.005,tilt_y=5e-5",
                 "--json"])  # fmt: skip
    assert code == 0
    settings = json.loads(capsys.readouterr().out)["settings"]
    assert settings["unbalance_truth"] == [{"cg_offset_x": 0.005, "tilt_y": 5e-5}]


@pytest.mark.slow
def test_with_the_unbalance_free_alpha_covers_and_scatters_as_the_bound():
    """50 runs of the fit at 10 rev/s on an unbalanced missile, the unbalance free:
    alpha's 95% coverage within three binomial deviations of 95% (+-9.2%) and its
    scatter within the sampling band of the bound (three deviations of a standard
    deviation from 50 runs: +-30%)."""
    runs = 50
    r = study(spins=[10.0], alpha=2e-3, phase=0.4, rate_hz=500.0, runs=runs, seed=11,
              free=["unbalance"], unbalance=TRUTH)  # fmt: skip
    x = r.line(10.0, "alpha")
    assert x.failed == 0
    assert abs(x.coverage - 0.95) <= 3 * math.sqrt(0.95 * 0.05 / runs)
    assert abs(x.ratio - 1.0) <= 3 / math.sqrt(2 * (runs - 1))
    assert abs(x.bias) <= 3 * x.bias_se
