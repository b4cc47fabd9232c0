"""Issue 18's option values and API arguments: every reproduction is refused in one
line (exit status 2, or one of malinv's errors from the API) before any work starts;
repeated flags merge or are refused; negative numbers are values; every command's
help states its purpose and its defaults, and no option is taken by abbreviation."""

from __future__ import annotations

import argparse
import math
import re
import time
from pathlib import Path

import numpy as np
import pytest

import malinv
from malinv import InputError, MalinvError, limits
from malinv.cli import _estimator_arguments, build_parser, main, parse_fix, parse_names
from malinv.estimation.filtering import FilterOptions
from malinv.estimation.fitting import FitOptions, local_fit
from malinv.planning.design import design
from malinv.planning.study import study

DATA = Path(__file__).parents[1] / "data"
TRACK = str(DATA / "track_5rps.csv")
LOG = str(DATA / "log_hot_motor.csv")


def _refused(capsys, argv: list[str], needle: str) -> None:
    begin = time.perf_counter()
    assert main(argv) == 2
    assert time.perf_counter() - begin < 3.0  # refused before the work, not after it
    err = capsys.readouterr().err
    assert needle in err, err
    assert err.count("\n") == 1 and err.startswith("malinv: error: "), err


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["fit", TRACK, "--noise", "1e300"], "1e+300 in is outside the camera noise range"),
        (["fit", TRACK, "--noise", "1e-300"], "1e-300 in is outside the camera noise range"),
        (["filter", LOG, "--noise", "1e300"], "filter: noise: 1e+300 in is outside the camera"),
        (["design", "--noise", "1e160"], "--noise: 1e160 is outside the camera noise range"),
        (["study", "--noise", "1e300"], "--noise: 1e300 is outside the camera noise range"),
        (["study", "--ignition-time", "-1e300"], "-1e+300 s is outside the track"),
        (["study", "--rate", "1e9"], "--rate: 1e9 is outside the frame rate range"),
        (["study", "--rate", "1e7"], "--rate: 1e7 is outside the frame rate range"),
        (["curves", "--out", ""], "--out: the path is empty"),
        (["curves", "--out", "  "], "--out: the path is empty"),
        (["simulate", "--alpha", "0.001", "--noise", "1e300", "-o", "x.csv"],
         "--noise: 1e+300 in is outside the camera noise range"),
        (["listing", "--alpha", "1e300"], "--alpha: 1e300 is outside the malalignment range"),
        (["listing", "--alpha", "0.001", "--spin", "1e6"], "1e6 is outside the spin range"),
        (["simulate", "--alpha", "0.001", "--spin", "1e6", "-o", "x.csv"],
         "--spin: 1e6 is outside the spin range: from -50 to 50 rev/s"),
        (["design", "--rate", "100:1000000:100"], "100:1000000:100 is 10000 values: at most 1000"),
        (["design", "--spin", "0:100:1"], "51 is outside the spin range"),
        (["design", "--spin", "0:50:0.25"],
         "241401 samples: more than 150000 in the budgets at 201 spin(s)"),
        (["design", "--rate", "100:100000:100"],
         "60061000 samples: more than 10000000 in the bounds of 1000 settings"),
        (["design", "--rate", "100:199:1", "--duration", "1:100:1", "--alpha", "0.001,0.002"],
         "20000 settings (spins x rates x durations x alphas): more than 10000"),
        (["study", "--rate", "1000000", "--duration", "100"],
         "100000001 samples: more than 2000000 in the track of 100 s at 1e+06 Hz"),
        (["study", "--runs", "5000", "--spin", "1,2"],
         "12010000 samples: more than 5000000 in the 10000 tracks to estimate"),
        (["study", "--runs", "1000000"], "1000000 is outside the runs range"),
        (["study", "--seed", "-1"], "-1 is outside the seed range"),
        (["batch", TRACK, "-o", "r.csv", "--jobs", "1025"], "1025 is outside the jobs range"),
        (["filter", LOG, "--follow", "--timeout", "1e300"], "outside the timeout range"),
        (["design", "--budget", "thrust_level=1e300"], "thrust_level: 1e+300 fraction is outside"),
    ],
)  # fmt: skip
def test_issue_18_values_are_refused_in_one_line(capsys, tmp_path, monkeypatch, argv, needle):
    monkeypatch.chdir(tmp_path)
    _refused(capsys, argv, needle)
    assert not (tmp_path / "x.csv").exists() and not (tmp_path / "r.csv").exists()


@pytest.mark.parametrize("text", ["1_0", "nan", "NaN", "inf", "+inf", "0x10", "1e", "٣", "1.5.",
                                  "1" * 101, "1e999"])  # fmt: skip
@pytest.mark.parametrize("flag", ["--noise", "--spin-range", "--fix"])
def test_numbers_are_plain_finite_decimals(capsys, text, flag):
    value = {"--noise": text, "--spin-range": f"0:{text}", "--fix": f"spin={text}"}[flag]
    _refused(capsys, ["fit", TRACK, flag, value], "not a number" if flag != "--spin-range" else
             "expected LO:HI")  # fmt: skip


def test_a_negative_word_is_not_a_value(capsys):
    _refused(capsys, ["fit", TRACK, "--noise", "-inf"], "--noise: expected one argument")


@pytest.mark.parametrize("cmd", [["design"], ["study"], ["simulate", "-o", "x.csv"]])
@pytest.mark.parametrize("text", ["1_0", "nan", "inf", "0x10", " "])
def test_design_study_and_simulate_numbers_are_strict(capsys, cmd, text):
    alpha = ["--alpha", "0.001"] if cmd[0] == "simulate" else []
    argv = [*cmd, *alpha, "--rate", text]
    _refused(capsys, argv, "--rate")


def test_repeated_names_and_values_merge():
    args = build_parser().parse_args(
        ["fit", TRACK, "--fix", "spin=5", "--fix", "thrust_scale=1", "--free", "ignition_time",
         "--free", "thrust_scale"]
    )  # fmt: skip
    assert parse_fix(args.fix) == {"spin": 5.0, "thrust_scale": 1.0}
    assert parse_names(args.free, "--free") == ["ignition_time", "thrust_scale"]
    est = _estimator_arguments(args)
    assert est["fixed"] == {"spin": 5.0, "thrust_scale": 1.0}


def test_a_name_fixed_twice_over_two_flags_is_refused(capsys):
    _refused(capsys, ["fit", TRACK, "--fix", "spin=5", "--fix", "spin=6"], "spin is given twice")


@pytest.mark.parametrize(
    "argv",
    [
        ["fit", TRACK, "--spin-range", "1:2", "--spin-range", "3:4"],
        ["fit", TRACK, "--noise", "0.1", "--noise", "0.2"],
        ["design", "--rate", "100", "--rate", "200"],
        ["study", "--offset", "1,1", "--offset", "2,2"],
        ["simulate", "--alpha", "0.001", "--alpha", "0.002", "-o", "x.csv"],
    ],
)
def test_a_value_option_given_twice_is_refused(capsys, argv):
    _refused(capsys, argv, f"{argv[-2] if argv[0] != 'simulate' else '--alpha'} is given twice")


def test_negative_numbers_are_values():
    parser = build_parser()
    assert parser.parse_args(["fit", TRACK, "--spin-range", "-10:10"]).spin_range == (-10.0, 10.0)
    assert parser.parse_args(["fit", TRACK, "--spin-range", "-10:-2e0"]).spin_range == (-10, -2)
    assert parser.parse_args(["design", "--spin", "-6,-5"]).spin == [-6.0, -5.0]
    assert parser.parse_args(["design", "--spin", "-6:-5:0.5"]).spin == [-6.0, -5.5, -5.0]
    assert parser.parse_args(["study", "--offset", "-1,2"]).offset == (-1.0, 2.0)
    assert parser.parse_args(["study", "--phase", "-.5"]).phase == -0.5
    args = parser.parse_args(["fit", TRACK, "--fix", "phase=-1"])
    assert parse_fix(args.fix) == {"phase": -1.0}


def test_no_option_is_taken_by_abbreviation(capsys):
    _refused(capsys, ["fit", TRACK, "--spin", "5"], "unrecognized arguments: --spin 5")
    _refused(capsys, ["simulate", "--alpha", "0", "--rat", "5", "-o", "x.csv"],
             "unrecognized arguments: --rat 5")  # fmt: skip
    _refused(capsys, ["design", "--budget-a", "5"], "unrecognized arguments")


def _commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def test_every_command_states_its_purpose():
    parser = build_parser()
    top = parser.format_help()
    for name, command in _commands().items():
        assert command.description and command.description.endswith("."), name
        purpose = command.description[:-1].lower()
        assert purpose in command.format_help().lower().replace("\n", " "), name
        listed = re.search(rf"^    {name} +(.+(?:\n {{24}}.+)*)", top, re.MULTILINE)
        assert listed and " ".join(listed.group(1).split()).lower() == purpose, name
    assert "noise-free" in _commands()["simulate"].description


def _option_help(help_text: str, flag: str) -> str:
    """The help of option ``flag`` in a command's ``--help`` (its lines joined)."""
    lines = help_text.split("\n")
    start = next(
        i for i, line in enumerate(lines)
        if re.match(rf"  (-\w[ ,\w]*, )?{re.escape(flag)}\b", line)
    )  # fmt: skip
    block = [lines[start]]
    for line in lines[start + 1 :]:
        if not line.startswith(" " * 24):
            break
        block.append(line)
    return " ".join(" ".join(block).split())


def test_every_option_with_a_default_shows_it(monkeypatch):
    monkeypatch.setenv("COLUMNS", "400")  # one line an option
    checked = 0
    for name, command in _commands().items():
        text = command.format_help()
        for action in command._actions:
            default = action.default
            if not action.option_strings or default in (None, "", [], argparse.SUPPRESS):
                continue
            if default is False or action.help == argparse.SUPPRESS:
                continue
            shown = _option_help(text, action.option_strings[-1])
            assert "default" in shown, (name, shown)
            if isinstance(default, int | float) and "(default: " in shown:
                value = shown.split("(default: ")[1].split(")")[0].split(",")[0]
                assert float(value) == pytest.approx(default), (name, shown)
            checked += 1
    assert checked >= 40
    simulate = _commands()["simulate"].format_help()
    assert "(default: 0, noise-free)" in _option_help(simulate, "--noise")


# The Python API: malinv's errors only.
@pytest.fixture(scope="module")
def track():
    return malinv.read_track(TRACK)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"fixed": {"spin": "5"}}, {"fixed": {"spin": math.nan}}, {"fixed": [("spin", 5)]},
        {"fixed": {5: 1.0}}, {"fixed": {"spin": 1e300}}, {"fixed": {"nosuch": 1.0}},
        {"free": 3}, {"free": [None]}, {"free": ["nosuch"]},
        {"spin_range": "1:2"}, {"spin_range": (1,)}, {"spin_range": (1, math.inf)},
        {"spin_range": (5, 1)}, {"spin_range": ("a", 1)},
        {"options": object()}, {"options": FitOptions(hac="yes")},
        {"options": FitOptions(control="fine")}, {"loss": "cubic"}, {"loss": None},
        {"thrust": 3}, {"units": "imperial"}, {"inertia_rate_terms": "no"},
        {"noise": "0.1"}, {"noise": -1.0}, {"noise": 1e300}, {"noise": math.nan},
    ],
)  # fmt: skip
def test_fit_arguments_raise_input_errors(track, kwargs):
    with pytest.raises(InputError) as caught:
        malinv.fit(track, **kwargs)
    assert "\n" not in str(caught.value)


@pytest.mark.parametrize(
    "options",
    [
        object(), FilterOptions(passes=3), FilterOptions(passes=True), FilterOptions(starts=0),
        FilterOptions(starts=2.5), FilterOptions(recentre=math.nan),
        FilterOptions(implementation="fast"), FilterOptions(tuning=None),
        FilterOptions(control=None),
    ],
)  # fmt: skip
def test_filter_options_raise_input_errors(options):
    with pytest.raises(InputError):
        malinv.filter(LOG, options=options)


@pytest.mark.parametrize("value", [None, 3, object(), b"track.csv"])
def test_what_is_not_a_track_is_refused(value):
    with pytest.raises(InputError):
        malinv.fit(value)
    with pytest.raises(InputError):
        local_fit(value, {})


@pytest.mark.parametrize(
    ("t", "x", "y"),
    [
        ([0.0, 0.1], [0.0], [0.0, 0.0]), ([], [], []), ([0.0, math.nan], [0, 0], [0, 0]),
        ([0.1, 0.0], [0, 0], [0, 0]), ([[0.0, 0.1]], [[0, 0]], [[0, 0]]), ("ab", "cd", "ef"),
    ],
)  # fmt: skip
def test_a_hand_built_track_that_cannot_be_fitted_is_refused(t, x, y):
    with pytest.raises(InputError):
        malinv.fit(malinv.Track(np.asarray(t), np.asarray(x), np.asarray(y)))


def test_a_track_beyond_the_work_limits_is_refused_before_the_fit():
    n = limits.MAX_SAMPLES + 1
    t = np.linspace(0.0, 10.0, n)
    big = malinv.Track(t, np.zeros(n), np.zeros(n))
    begin = time.perf_counter()
    with pytest.raises(InputError, match=f"{n} samples: more than {limits.MAX_SAMPLES}"):
        malinv.fit(big)
    assert time.perf_counter() - begin < 3.0
    n = 150_001
    long = malinv.Track(np.linspace(0.0, 150.0, n), np.zeros(n), np.zeros(n))
    with pytest.raises(InputError, match="the track spans 150 s: more than 100 s"):
        malinv.fit(long, fixed={"ignition_time": 0.0})


@pytest.mark.parametrize(
    "kwargs",
    [
        {"phase": math.nan}, {"phase": "0"}, {"spins": [math.nan]}, {"spins": []},
        {"spins": "5"}, {"spins": 100.0}, {"rates_hz": 1e9}, {"rates_hz": [0.0]},
        {"durations_s": [-1.0]}, {"noise_in": 1e160}, {"alphas": [-0.1]}, {"units": "x"},
        {"sizes": {"nosuch": 1.0}}, {"sizes": {"thrust_level": math.inf}}, {"sizes": [1]},
        {"free": 3}, {"budget_spins": [3.0]}, {"ring_radius_in": 0.0},
        {"spins": np.arange(1001) * 0.01}, {"progress": "yes"},
    ],
)  # fmt: skip
def test_design_arguments_raise_input_errors(kwargs):
    with pytest.raises(InputError):
        design(**kwargs)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"seed": -1}, {"seed": 1.5}, {"seed": True}, {"runs": 1}, {"runs": 2.0},
        {"rate_hz": 1e9}, {"rate_hz": 1e7}, {"noise_in": 1e300}, {"ignition_time": -1e300},
        {"offset_in": (1.0,)}, {"offset_in": (math.nan, 0.0)}, {"noise_rho": 1.0},
        {"estimator": "ukf"}, {"perturb": {"nosuch": 1}}, {"alpha": 1.0},
        {"runs": 100_000, "spins": [1.0, 2.0]},
    ],
)  # fmt: skip
def test_study_arguments_raise_input_errors(kwargs):
    begin = time.perf_counter()
    with pytest.raises(InputError):
        study(**kwargs)
    assert time.perf_counter() - begin < 2.0


@pytest.mark.parametrize(
    "kwargs",
    [
        {"alpha": "0.001"}, {"alpha": 1.0}, {"phase": math.inf}, {"spin": 1e6},
        {"thrust_scale": 0.0}, {"ignition_time": -1e300}, {"t": "abc"}, {"t": [[0.0, 1.0]]},
        {"t": np.linspace(0.0, 200.0, 100)}, {"inertia_rate_terms": "no"},
        {"control": "fine"},
    ],
)  # fmt: skip
def test_simulate_arguments_raise_input_errors(kwargs):
    args = {"alpha": 0.001, **kwargs}
    with pytest.raises(InputError):
        malinv.simulate("report-typical", **args)


def test_every_error_is_a_malinv_error():
    for error in (InputError("a", "b", "c"), malinv.ComputationError("a", "b", "c")):
        assert isinstance(error, MalinvError)
