"""Fuzzing: random and mutated track texts, missile files and option values never
raise anything but malinv's own errors, and the options of filter, batch, design and
study give a result or a one-line error with exit status 0, 1 or 2, never a
traceback. Derandomized (the same examples every run), 200 examples a test
(``MALINV_FUZZ_EXAMPLES`` sets another number); ``benchmarks/fuzz.py`` runs 20000 a
test."""

from __future__ import annotations

from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fuzz_options import COMMAND_OPTIONS, HOSTILE_VALUES
from malinv import ComputationError, InputError, fit
from malinv.cli import build_parser, main, parse_fix, parse_names, parse_range
from malinv.dynamics.missile import parse_missile
from malinv.io.track import parse_track

ROOT = Path(__file__).parents[1]
TRACK = (ROOT / "data" / "track_15rps_mm.csv").read_text()[:6000]
MISSILE = (ROOT / "src" / "malinv" / "missiles" / "report-typical.toml").read_text()
EXAMPLES = int(__import__("os").environ.get("MALINV_FUZZ_EXAMPLES", "200"))
PARSER = build_parser()  # one parser parses every example (7 ms to build)
FUZZ = settings(
    derandomize=True, deadline=None, max_examples=EXAMPLES,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)  # fmt: skip
PIECES = st.sampled_from(
    [",", ";", "\t", "\n", "\r\n", "#", "[", "]", " ", "t", "x", "y", "[ms]", "[mm]", "nan",
     "inf", "-", "1e300", "1_0", "0.5", "\ufeff", "\x00", "thrust [lbf]", "spin [rpm]", ":",
     '"', "e", "9" * 40]
)  # fmt: skip


@st.composite
def mutated(draw, text: str):
    """``text`` with a few insertions, deletions and replacements."""
    out = text
    for _ in range(draw(st.integers(1, 6))):
        i = draw(st.integers(0, max(len(out) - 1, 0)))
        kind = draw(st.sampled_from(["insert", "delete", "replace", "cut"]))
        piece = draw(st.one_of(PIECES, st.text(max_size=8)))
        if kind == "insert":
            out = out[:i] + piece + out[i:]
        elif kind == "delete":
            out = out[:i] + out[i + draw(st.integers(1, 40)) :]
        elif kind == "replace":
            out = out[:i] + piece + out[i + len(piece) :]
        else:
            out = out[:i]
    return out


def _safe(call, *args) -> None:
    try:
        call(*args)
    except InputError as exc:
        assert "\n" not in str(exc)


@FUZZ
@given(st.one_of(mutated(TRACK), st.text(max_size=400)))
def test_track_texts(text):
    _safe(parse_track, text, "fuzz.csv")


@FUZZ
@given(mutated(MISSILE))
def test_missile_files(text):
    _safe(parse_missile, text, "fuzz.toml")


@FUZZ
@given(st.text(max_size=40), st.text(max_size=40), st.text(max_size=20))
def test_option_values(fix, free, spin_range):
    _safe(parse_fix, fix)
    _safe(parse_names, free, "--free")
    _safe(parse_range, spin_range, "--spin-range")
    argv = ["fit", "t.csv", "--fix", fix, "--free", free, "--spin-range", spin_range]
    _safe(PARSER.parse_args, argv)


@settings(derandomize=True, deadline=None, max_examples=max(EXAMPLES // 20, 10),
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])  # fmt: skip
@given(mutated(TRACK))
def test_fits_of_mutated_tracks(text):
    try:
        track = parse_track(text, "fuzz.csv")
    except InputError:
        return
    try:
        fit(track, missile="report-typical")
    except (InputError, ComputationError) as exc:
        assert "\n" not in str(exc)


# The options of filter, batch, design and study, run through the whole command line.
# The input (a log, a track, a missile) does not exist, so a command whose options all
# pass stops at it in one line: every option is parsed and checked (the API's checks
# come before the inputs are read), and nothing is computed.
OPTION_VALUES = st.one_of(st.sampled_from(HOSTILE_VALUES), st.text(max_size=12))


@st.composite
def command_lines(draw):
    """A command of filter, batch, design or study with a few options, fuzzed."""
    command = draw(st.sampled_from(sorted(COMMAND_OPTIONS)))
    argv = {
        "filter": ["filter", "nosuch-log.csv"],
        "batch": ["batch", "nosuch-track.csv", "-o", "nosuch-dir/r.csv"],
        "design": ["design", "--missile", "nosuch-missile"],
        "study": ["study", "--missile", "nosuch-missile"],
    }[command]
    for _ in range(draw(st.integers(1, 4))):
        argv += [draw(st.sampled_from(COMMAND_OPTIONS[command])), draw(OPTION_VALUES)]
    return argv


@settings(derandomize=True, deadline=None, max_examples=max(EXAMPLES // 6, 20),
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                 HealthCheck.function_scoped_fixture])  # fmt: skip
@given(command_lines())
def test_command_options(capsys, argv):
    capsys.readouterr()  # each example reads only its own output
    status = main(argv)
    err = capsys.readouterr().err
    assert status in (0, 1, 2), (argv, status, err)
    assert "Traceback" not in err, (argv, err)
    assert status == 2 and err.count("\n") == 1 and err.startswith("malinv: error: "), (argv, err)
