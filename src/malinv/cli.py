"""The ``malinv`` command line: parse, call the API, print. Nothing else lives here.

Exit status: 0 success; 1 the computation could not give an answer; 2 bad input or
usage, with one line on stderr naming the file, line or field, and the problem; 130
after Ctrl-C and 143 after SIGTERM (one line, no temporary file left). Nothing but
malinv's own lines reaches stdout and stderr: its caveats are ``malinv: warning:``
lines, and other libraries' warnings are silenced.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import sys
import warnings
from pathlib import Path
from typing import TextIO

from .errors import ComputationError, InputError, MalinvWarning
from .limits import (
    ALPHA,
    DURATION,
    JOBS,
    MAX_VALUES,
    NOISE,
    NOISE_RHO,
    OFFSET,
    PHASE,
    RATE,
    RING,
    RUNS,
    SEED,
    SIGNED_ALPHA,
    SPIN,
    TIMEOUT,
    Range,
    decimal,
    whole_text,
)
from .units import INCH_M

# A value that begins like a negative number (-10:10, -6,-5, -1e1) is a value, not an
# option: no malinv option looks like one.
_NEGATIVE = re.compile(r"^-\.?[0-9]")
PLOT_FORMATS = ("png", "pdf", "svg")


class _Once(argparse.Action):
    """An option that takes a value and may be given once: a second is refused."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        given = namespace.__dict__.setdefault("_given", set())
        if self.dest in given:
            parser.error(f"{option_string} is given twice (give it once)")
        given.add(self.dest)
        setattr(namespace, self.dest, values)


class _Merged(argparse.Action):
    """A ``NAME,...`` option that may be repeated: ``--fix spin=5 --fix thrust_scale=1``
    is ``--fix spin=5,thrust_scale=1``."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        if not values.strip():
            parser.error(f"{option_string}: the value is empty")
        given = namespace.__dict__.setdefault("_given", set())
        before = getattr(namespace, self.dest) if self.dest in given else ""
        given.add(self.dest)
        setattr(namespace, self.dest, f"{before},{values}" if before else values)


def _shown_default(value: object) -> str:
    """An option's default as it is written on the command line."""
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, tuple):
        return ",".join(_shown_default(v) for v in value)
    return str(value)


class _HelpFormatter(argparse.HelpFormatter):
    """Help that shows every option's default (unless its help already says it)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (
            action.option_strings
            and default is not None
            and default is not False
            and default not in ("", [], argparse.SUPPRESS)
            and "default" not in text
        ):
            text += f" (default: {_shown_default(default).replace('%', '%%')})"
        return text


def _command(sub, name: str, purpose: str) -> argparse.ArgumentParser:
    """A subcommand whose one-line ``purpose`` heads its help and the command list."""
    return sub.add_parser(name, help=purpose, description=f"{purpose[0].upper()}{purpose[1:]}.")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors, exit status 2, negative numbers as values, no
    abbreviated options (``--spin`` is not ``--spin-range``), defaults in the help,
    and every option that takes a value given at most once (unless it merges)."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("allow_abbrev", False)
        kwargs.setdefault("formatter_class", _HelpFormatter)
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE

    def add_argument(self, *args, **kwargs):
        if args and args[0].startswith("-") and kwargs.get("action", "store") == "store":
            kwargs["action"] = _Once
        return super().add_argument(*args, **kwargs)

    def error(self, message: str) -> None:  # type: ignore[override]
        raise InputError("command line", self.prog, message)


class Terminated(BaseException):
    """SIGTERM, raised where the program is, so that partial outputs are removed."""


def finite_json(value: object) -> object:
    """``value`` with every non-finite float replaced by None (JSON has no Infinity)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite_json(v) for v in value]
    return value


def dumps(value: object) -> str:
    """JSON text of ``value``: finite numbers only, one space of indent."""
    return json.dumps(finite_json(value), indent=1, allow_nan=False)


def plot_format(path: str) -> str:
    """The figure format from the file's extension, or an InputError."""
    ext = Path(path).suffix.lower().lstrip(".")
    if ext not in PLOT_FORMATS:
        raise InputError(
            path,
            None,
            f"the plot's extension must be one of {', '.join('.' + f for f in PLOT_FORMATS)}",
        )
    return ext


def _not_a_number(text: str) -> str:
    return f"{text[:40]!r} is not a number (write a plain decimal: 5, -0.5, 2e-3)"


def _number(limits: Range | None = None, factor: float = 1.0, unit: str | None = None,
            positive: bool = False):  # fmt: skip
    """An option type: a plain decimal, finite, in ``limits`` (the option's unit is
    ``factor`` of the range's, named ``unit``) or, with ``positive``, above 0."""

    def parse(text: str) -> float:
        value = decimal(text)
        if value is None:
            raise argparse.ArgumentTypeError(_not_a_number(text))
        if positive and not value > 0:
            raise argparse.ArgumentTypeError(f"{text} must be positive")
        if limits is not None and not limits.holds(value * factor):
            raise argparse.ArgumentTypeError(
                f"{text} is outside the {limits.what} range: {limits.text(factor, unit)}"
            )
        return value

    return parse


def _whole(limits: Range):
    """An option type: a whole number in ``limits``."""

    def parse(text: str) -> int:
        value = whole_text(text)
        if value is None:
            raise argparse.ArgumentTypeError(f"{text[:40]!r} is not a whole number")
        if not limits.holds(value):
            raise argparse.ArgumentTypeError(
                f"{value} is outside the {limits.what} range: {limits.text()}"
            )
        return value

    return parse


def _pair(limits: Range, factor: float, unit: str):
    """An option type: ``X,Y``, two plain decimals in ``limits``."""
    number = _number(limits, factor, unit)

    def parse(text: str) -> tuple[float, float]:
        parts = text.split(",")
        if len(parts) != 2:
            raise argparse.ArgumentTypeError(f"expected X,Y, got {text[:40]!r}")
        x, y = (number(part) for part in parts)
        return x, y

    return parse


def _values(limits: Range, factor: float = 1.0, unit: str | None = None):
    """An option type: ``V``, ``A,B,C`` or ``LO:HI:STEP`` (inclusive), at most
    ``MAX_VALUES`` numbers, each in ``limits``."""

    def parse(text: str) -> list[float]:
        try:
            return parse_values(text, limits, factor, unit)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return parse


def parse_values(
    text: str, limits: Range, factor: float = 1.0, unit: str | None = None
) -> list[float]:
    """``V``, ``A,B,C`` or ``LO:HI:STEP`` (inclusive) as numbers in ``limits``.

    Raises
    ------
    ValueError
        With the problem in words.
    """
    form = f"expected V, A,B,C or LO:HI:STEP, got {text[:40]!r}"
    if ":" in text:
        parts = [decimal(v) for v in text.split(":")]
        if len(parts) != 3 or None in parts:
            raise ValueError(form)
        lo, hi, step = parts
        if not (step > 0 and hi >= lo):
            raise ValueError(f"{form} (LO <= HI and STEP > 0)")
        count = math.floor((hi - lo) / step + 0.5) + 1
        if count > MAX_VALUES:
            raise ValueError(f"{text[:40]} is {count} values: at most {MAX_VALUES}")
        values = [round(lo + k * step, 12) for k in range(count)]
    else:
        values = [decimal(v) for v in text.split(",")]
        if None in values:
            raise ValueError(form)
        if len(values) > MAX_VALUES:
            raise ValueError(f"{len(values)} values: at most {MAX_VALUES}")
    for v in values:
        if not limits.holds(v * factor):
            raise ValueError(f"{v:g} is outside the {limits.what} range: "
                             f"{limits.text(factor, unit)}")  # fmt: skip
    return values


def _spin_range(text: str) -> tuple[float, float]:
    """An option type: ``LO:HI`` rev/s, within the model's spins."""
    lo, sep, hi = text.partition(":")
    a, b = decimal(lo), decimal(hi)
    if not sep or a is None or b is None or not a < b:
        raise argparse.ArgumentTypeError(f"expected LO:HI with LO < HI, got {text[:40]!r}")
    for v in (a, b):
        if not SPIN.holds(v):
            raise argparse.ArgumentTypeError(f"{v:g} is outside the spin range: {SPIN.text()}")
    return a, b


def parse_range(text: str, flag: str) -> tuple[float, float]:
    """Parse ``LO:HI`` (rev/s), as ``--spin-range`` does."""
    try:
        return _spin_range(text)
    except argparse.ArgumentTypeError as exc:
        raise InputError("command line", flag, str(exc)) from None


def _path(text: str) -> str:
    """An option type: a path that is not empty."""
    if not text.strip():
        raise argparse.ArgumentTypeError("the path is empty")
    return text


def _spec(text: str) -> float:
    """An option type: a spec on alpha, a value with an angle unit (0.5mrad), in rad."""
    from .estimation.acceptance import parse_spec

    try:
        return parse_spec(text)
    except InputError as exc:
        raise argparse.ArgumentTypeError(exc.problem) from None


def parse_names(text: str, flag: str) -> list[str]:
    """Parse ``NAME,...`` (``--free``); ``offset`` stands for both offsets."""
    from .parameters import expand_names

    return expand_names(text.split(","), "command line", flag)


def parse_unbalance(text: str, length_m: float) -> dict[str, float]:
    """Parse ``NAME=VALUE,...`` (``simulate --unbalance``) into SI values: CG offsets in
    the length unit of ``length_m`` metres, tilts in rad; ``unbalance=V`` sets all four."""
    from .parameters import UNBALANCE, is_length

    values: dict[str, float] = {}
    for key, number in (parse_fix(text, "--unbalance") if text.strip() else {}).items():
        if key not in UNBALANCE:
            raise InputError("command line", "--unbalance", f"{key} is not an unbalance parameter")
        values[key] = number * (length_m if is_length(key) else 1.0)
    return values


def parse_fix(text: str, flag: str = "--fix") -> dict[str, float]:
    """Parse ``NAME=VALUE,...`` (``--fix``, or ``flag``); an alias (``offset=V``,
    ``unbalance=V``) sets each of its parameters."""
    from .parameters import check_value, expand_names

    fixed: dict[str, float] = {}
    for item in (part.strip() for part in text.split(",")):
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise InputError("command line", flag, f"expected NAME=VALUE, got {item[:40]!r}")
        number = decimal(value)
        if number is None:
            raise InputError("command line", flag, f"{name.strip()[:40]}: "
                             f"{_not_a_number(value)}")  # fmt: skip
        for key in expand_names([name], "command line", flag):
            if key in fixed:
                raise InputError("command line", flag, f"{key} is given twice")
            fixed[key] = check_value(key, number, "command line", flag)
    return fixed


def _units_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--units",
        choices=("consistent", "report"),
        default="consistent",
        help="consistent (physical) or the report's mixed in-lb/slug-in^2 arithmetic",
    )


def _thrust_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--thrust",
        choices=("auto", "measured", "nominal"),
        default="auto",
        help="the model's thrust: the log's load cell (measured), the missile's curve "
        "(nominal), or auto (measured when the log has a thrust column)",
    )


def _names_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--free", action=_Merged, default="", help="extra free parameters, comma-separated"
    )


def _estimator_args(p: argparse.ArgumentParser, loss: bool) -> None:
    """The options every estimator takes (``fit``, ``filter``, ``batch``)."""
    p.add_argument(
        "--missile", help="bundled name or TOML path (default: the log's, else report-typical)"
    )
    _names_arg(p)
    p.add_argument(
        "--fix", action=_Merged, default="",
        help="NAME=VALUE,... fixed parameters (unbalance=0: a balanced missile)",
    )  # fmt: skip
    if loss:
        p.add_argument("--loss", choices=("linear", "soft_l1", "huber"), default="linear",
                       help="least-squares loss (soft_l1, huber: robust to outliers)")  # fmt: skip
    _thrust_arg(p)
    p.add_argument(
        "--noise",
        type=_number(positive=True),
        help="the camera's noise sigma, track length unit (warns if the residuals are larger)",
    )
    p.add_argument(
        "--spin-range",
        type=_spin_range,
        help="LO:HI rev/s to search (default -50:50); the stand's set spin tightens detection",
    )
    p.add_argument(
        "--columns",
        action="append",
        default=[],
        help='the file\'s names for the channels: t=Time,x="Point 1 X [mm]",y=... (repeatable)',
    )
    p.add_argument("--profile", help="a lab profile (TOML) whose [columns] names the channels")
    p.add_argument(
        "--spec",
        type=_spec,
        help="the limit on alpha, with its unit (0.5mrad, 500urad): a PASS, FAIL or "
        "INCONCLUSIVE verdict (docs/acceptance.md)",
    )


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (flags as in CONVENTIONS.md; ranges from :mod:`malinv.limits`)."""
    from ._version import __version__

    inch = {"factor": INCH_M, "unit": "in"}
    parser = _Parser(prog="malinv", description="Thrust malalignment from nozzle tracks.")
    parser.add_argument("--version", action="version", version=f"malinv {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    s = _command(sub, "simulate", "write a simulated nozzle track CSV (noise-free unless --noise)")
    s.add_argument("--missile", default="report-typical", help="bundled name or TOML path")
    s.add_argument("--alpha", type=_number(SIGNED_ALPHA), required=True,
                   help="malalignment, rad")  # fmt: skip
    s.add_argument("--phase", type=_number(PHASE), default=0.0, help="thrust phase, rad")
    s.add_argument("--spin", type=_number(SPIN), default=0.0, help="initial spin, rev/s")
    s.add_argument("--ignition-time", type=_number(), default=0.0, help="s on the track clock")
    s.add_argument("--t-end", type=_number(DURATION), default=1.2, help="last sample time, s")
    s.add_argument("--rate", type=_number(RATE), default=1000.0, help="sample rate, Hz")
    s.add_argument("--noise", type=_number(), default=0.0,
                   help="noise sigma, track length unit (default: 0, noise-free)")  # fmt: skip
    s.add_argument("--seed", type=_whole(SEED), default=0, help="noise seed")
    s.add_argument("--length-unit", choices=("in", "ft", "mm", "cm", "m"), default="in",
                   help="the track's length unit")  # fmt: skip
    s.add_argument("--inertia-rates", action="store_true", help="include dI/dt terms (eqs. 14-16)")
    s.add_argument(
        "--unbalance",
        default="",
        help="NAME=VALUE,...: cg_offset_x, cg_offset_y (the length unit), tilt_x, tilt_y (rad); "
        "default the missile file's",
    )
    s.add_argument(
        "--start",
        choices=("whirl", "equilibrium", "straight"),
        default="straight",
        help="the state at the start of an unbalanced missile's track",
    )
    _units_arg(s)
    s.add_argument("-o", "--output", required=True, help="output CSV (- for standard output)")
    s.add_argument("--json", action="store_true", help="print a JSON summary")

    f = _command(sub, "fit", "estimate alpha, phase and spin from a track or log by least squares")
    f.add_argument("track", help="track or test-stand log: CSV or TDMS (- for standard input)")
    _estimator_args(f, loss=True)
    f.add_argument("--inertia-rates", action="store_true", help="include dI/dt terms (eqs. 14-16)")
    _units_arg(f)
    f.add_argument("--json", action="store_true", help="print the result as JSON")
    f.add_argument("-o", "--output", help="write the JSON result here")
    f.add_argument("--plot", help="write a figure of the fit (PNG)")

    flt = _command(
        sub, "filter", "replay a track or test-stand log through the unscented Kalman filter"
    )
    flt.add_argument("log", help="test-stand log or track: CSV or TDMS (- for standard input)")
    _estimator_args(flt, loss=False)
    flt.add_argument("--history", help="write the estimate after each sample here (CSV)")
    flt.add_argument("--json", action="store_true", help="print the result as JSON")
    flt.add_argument("-o", "--output", help="write the JSON result here")
    flt.add_argument(
        "--plot", help="write a figure of the filter's result: track, estimates, innovations (PNG)"
    )
    flt.add_argument(
        "--follow",
        action="store_true",
        help="keep reading a log that is still being written, printing the estimate, until "
        "it stops growing for --timeout seconds or Ctrl-C",
    )
    flt.add_argument("--timeout", type=_number(TIMEOUT), default=10.0,
                     help="--follow: seconds without new data")  # fmt: skip
    bt = _command(sub, "batch", "estimate many tracks or logs: one CSV row each")
    bt.add_argument("tracks", nargs="+", help="track or log CSVs, folders (their *.csv), globs")
    bt.add_argument(
        "-o", "--output", required=True, help="results CSV, one row per track (- for stdout)"
    )
    bt.add_argument("--estimator", choices=("fit", "filter"), default="fit",
                    help="the estimator run on each track")  # fmt: skip
    bt.add_argument("--jobs", type=_whole(JOBS), default=1, help="local worker processes")
    bt.add_argument("--scheduler", help="address of a running Dask scheduler (malinv[dask])")
    bt.add_argument("--resume", action="store_true", help="skip the tracks already in -o")
    _estimator_args(bt, loss=True)
    bt.add_argument("--inertia-rates", action="store_true", help="include dI/dt terms (eqs. 14-16)")
    _units_arg(bt)
    lt = _command(sub, "lot", "a lot's self-contained HTML page from a batch's results CSV")
    lt.add_argument("results", type=_path,
                    help="the results CSV of malinv batch (- for standard input)")  # fmt: skip
    lt.add_argument("-o", "--output", type=_path, required=True,
                    help="the HTML page (- for standard output)")  # fmt: skip
    lt.add_argument("--spec", type=_spec, help="the limit on alpha (0.5mrad); default the batch's")
    dg = _command(sub, "design", "plan a test: precision, error budget, excursion")
    dg.add_argument("--missile", default="report-typical", help="bundled name or TOML path")
    dg.add_argument("--spin", type=_values(SPIN), default="0",
                    help="rev/s: a value, a list A,B,C or a range LO:HI:STEP")  # fmt: skip
    dg.add_argument("--rate", type=_values(RATE), default="1000", help="frame rate(s), Hz")
    dg.add_argument("--duration", type=_values(DURATION), default="1.2",
                    help="track duration(s), s")  # fmt: skip
    dg.add_argument("--noise", type=_number(NOISE, **inch), default=0.02,
                    help="camera noise sigma, in")  # fmt: skip
    dg.add_argument("--alpha", type=_values(ALPHA), default="0.001", help="expected alpha(s), rad")
    dg.add_argument("--phase", type=_number(PHASE), default=0.0, help="thrust phase, rad")
    dg.add_argument("--ring-radius", type=_number(RING, **inch),
                    help="the stand's ring radius at the nozzle, in")  # fmt: skip
    _names_arg(dg)
    dg.add_argument("--budget", action=_Merged, default="",
                    help="NAME=SIZE,... budget sizes (docs/design-a-test.md)")  # fmt: skip
    dg.add_argument("--budget-at", type=_values(SPIN),
                    help="spins for the budget and the verdict (default: all)")  # fmt: skip
    _units_arg(dg)
    dg.add_argument("--json", action="store_true", help="print the result as JSON")
    dg.add_argument("-o", "--output", help="write the JSON result here")
    dg.add_argument("--plot", help="the bound against spin and the budget's bars (PNG)")
    st = _command(sub, "study", "Monte Carlo of the estimators at design points")
    st.add_argument("--missile", default="report-typical", help="bundled name or TOML path")
    st.add_argument("--spin", type=_values(SPIN), default="5.3",
                    help="rev/s: a value, a list or a range LO:HI:STEP")  # fmt: skip
    st.add_argument("--alpha", type=_number(ALPHA), default=3e-3, help="true alpha, rad")
    st.add_argument("--phase", type=_number(PHASE), default=0.7, help="true thrust phase, rad")
    st.add_argument("--rate", type=_number(RATE), default=1000.0, help="frame rate, Hz")
    st.add_argument("--duration", type=_number(DURATION), default=1.2, help="track duration, s")
    st.add_argument("--noise", type=_number(NOISE, **inch), default=0.02,
                    help="camera noise sigma, in")  # fmt: skip
    st.add_argument("--noise-rho", type=_number(NOISE_RHO), default=0.0,
                    help="lag-one correlation of the noise (AR(1)); 0 is white")  # fmt: skip
    st.add_argument("--ignition-time", type=_number(), default=0.0, help="true ignition time, s")
    st.add_argument("--offset", type=_pair(OFFSET, **inch), default=(0.0, 0.0),
                    help="true track offset X,Y, in")  # fmt: skip
    st.add_argument("--runs", type=_whole(RUNS), default=200, help="tracks per design point")
    st.add_argument("--seed", type=_whole(SEED), default=20261216, help="the noise's seed")
    st.add_argument("--estimator", choices=("fit", "filter", "both"), default="fit",
                    help="the estimator(s) run on each simulated track")  # fmt: skip
    _names_arg(st)
    st.add_argument("--perturb", action=_Merged, default="",
                    help="NAME=SIZE,... budget terms in the truth only")  # fmt: skip
    st.add_argument("--unbalance", default="",
                    help="NAME=VALUE,...: the true unbalance, cg_offset_x, cg_offset_y (in), "
                    "tilt_x, tilt_y (rad)")  # fmt: skip
    spread = Range("unbalance spread", 0.0, 2.0, "")
    st.add_argument("--unbalance-spread", type=_pair(spread, 1.0, ""),
                    help="CG_IN,TILT_RAD: draw each point's true unbalance, these sds")  # fmt: skip
    st.add_argument("--jobs", type=_whole(JOBS), default=1, help="local worker processes")
    st.add_argument("--scheduler", help="address of a running Dask scheduler (malinv[dask])")
    st.add_argument("--json", action="store_true", help="print the result as JSON")
    st.add_argument("-o", "--output", help="write the JSON result here")
    v = _command(
        sub, "validate", "check the model against the report's Appendix II exact solutions"
    )
    v.add_argument("--json", action="store_true", help="print the checks as JSON")

    ls = _command(sub, "listing", "the report's Appendix I listing, as CSV")
    ls.add_argument("--alpha", type=_number(ALPHA), required=True, help="malalignment, rad")
    ls.add_argument("--spin", type=_number(SPIN), default=0.0, help="initial spin, rev/s")

    k = _command(sub, "cache", "the compiled-model cache: where it is, or clean it")
    k.add_argument("action", choices=("info", "clean"), help="info: list; clean: delete")
    k.add_argument("--all", action="store_true", help="clean: also this version's library")

    c = _command(sub, "curves", "regenerate the report's prediction curves (PNG)")
    _units_arg(c)
    c.add_argument("--out", type=_path, required=True, help="output directory")
    return parser


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .dynamics.missile import load_missile
    from .dynamics.simulation import default_times, sample_count, simulate
    from .io.track import write_track
    from .limits import MAX_SAMPLES, ignition
    from .units import length_factor

    if args.noise != 0:
        NOISE.check(args.noise, "command line", "--noise", length_factor(args.length_unit),
                    args.length_unit)  # fmt: skip
    count = sample_count(args.t_end, args.rate)
    if count > MAX_SAMPLES:
        raise InputError(
            "command line",
            "--t-end/--rate",
            f"{args.t_end:g} s at {args.rate:g} Hz is {count} samples: more than {MAX_SAMPLES}",
        )
    t = default_times(args.t_end, args.rate)
    if len(t) < 2:
        raise InputError("command line", "--t-end/--rate", "fewer than two samples")
    ignition(args.ignition_time, 0.0, None, "command line", "--ignition-time")
    missile = load_missile(args.missile)
    factor = length_factor(args.length_unit)
    result = simulate(
        missile,
        args.alpha,
        args.phase,
        args.spin,
        t=t,
        ignition_time=args.ignition_time,
        units=args.units,
        inertia_rate_terms=args.inertia_rates,
        start=args.start,
        **parse_unbalance(args.unbalance, factor),
    )
    unbalance = {
        name: result.params[name] / (factor if name.startswith("cg_") else 1.0)
        for name in ("cg_offset_x", "cg_offset_y", "tilt_x", "tilt_y")
    }
    track = result.to_track(noise=args.noise, seed=args.seed, length_unit=args.length_unit)
    comments = [
        f"malinv simulate: missile={missile.name} alpha={args.alpha!r} rad "
        f"phase={args.phase!r} rad spin={args.spin!r} rev/s "
        f"ignition_time={args.ignition_time!r} s units={args.units}",
        f"noise={args.noise!r} {args.length_unit} seed={args.seed} "
        f"inertia_rates={args.inertia_rates} "
        + " ".join(f"{k}={v!r}" for k, v in unbalance.items())
        + f" ({args.length_unit}, rad) start={args.start}",
    ]
    write_track(
        args.output, track.t, track.x, track.y, args.length_unit, comments, inputs=[args.missile]
    )
    if args.json:
        print(dumps({
            "output": str(args.output),
            **result.summary(args.length_unit),
            "rate": args.rate,
            "noise_sigma": {"value": args.noise, "unit": args.length_unit},
            "seed": args.seed,
        }), file=_console(args.output))  # fmt: skip
    return 0


def _cmd_fit(args: argparse.Namespace) -> int:
    from .estimation.fitting import fit
    from .presentation.plots import fit_figure

    inputs = [p for p in (args.track, args.missile) if p]
    _check_outputs(args, inputs)
    result = fit(
        args.track,
        loss=args.loss,
        units=args.units,
        inertia_rate_terms=args.inertia_rates,
        **_estimator_arguments(args),
    ).with_spec(args.spec)
    text = dumps(result.to_dict())
    _write_outputs(args, inputs, text, figure=lambda: fit_figure(result))
    print(text if args.json else result.report(), file=_console(args.output, args.plot))
    _say_why_not(result)
    return 0


def _say_why_not(result) -> None:
    """A result that is not a measurement says why on stderr too, one ``malinv:
    warning:`` line a reason, whatever stdout carries (the report or the JSON)."""
    for reason in result.not_a_measurement:
        print(f"malinv: warning: {reason}", file=sys.stderr)


def _estimator_arguments(args: argparse.Namespace) -> dict:
    """The estimator keywords shared by ``fit``, ``filter`` and ``batch``."""
    return {
        "missile": args.missile,
        "free": parse_names(args.free, "--free") if args.free else [],
        "fixed": parse_fix(args.fix) if args.fix else {},
        "noise": args.noise,
        "spin_range": args.spin_range,
        "thrust": args.thrust,
        "columns": parse_columns(args.columns, args.profile),
    }


def parse_columns(given: list[str], profile: str | None):
    """The column map of ``--profile`` and ``--columns`` (repeated flags merged; a
    channel given twice refused; the command line's over the profile's), or None."""
    from .io.columns import ColumnMap, read_profile

    flags = ColumnMap.parse(",".join(given), "--columns") if given else None
    if profile is None:
        return flags
    return read_profile(profile).columns.merged(flags)


def _console(*outputs: str | None) -> TextIO:
    """Where the report goes: standard output, or standard error when an output is
    standard output itself (``-``)."""
    return sys.stderr if "-" in outputs else sys.stdout


def _follow(args: argparse.Namespace, kwargs: dict):
    """Print the filter's estimates while the log grows; the result for the data at
    the end (timeout or Ctrl-C)."""
    from .estimation.filtering import follow
    from .presentation.reports import follow_line

    live = follow(args.log, timeout=args.timeout, **kwargs)
    stream = sys.stderr if args.json else sys.stdout
    try:
        for update in live:
            if update.result is None:
                print(f"malinv: waiting: {update.waiting}", file=sys.stderr, flush=True)
            else:
                print(follow_line(update.result), file=stream, flush=True)
    except KeyboardInterrupt:
        print("malinv: interrupted: the result for the data so far", file=sys.stderr)
    return live.result()


def _cmd_filter(args: argparse.Namespace) -> int:
    from .estimation.filtering import filter as run_filter
    from .estimation.filtering import format_history
    from .presentation.plots import filter_figure

    kwargs = _estimator_arguments(args)
    inputs = [p for p in (args.log, args.missile) if p]
    _check_outputs(args, inputs)
    result = _follow(args, kwargs) if args.follow else run_filter(args.log, **kwargs)
    result = result.with_spec(args.spec)
    text = dumps(result.to_dict())
    _write_outputs(args, inputs, text, figure=lambda: filter_figure(result),
                   history=lambda: format_history(result))  # fmt: skip
    console = _console(args.output, args.plot, args.history)
    print(text if args.json else result.report(), file=console)
    _say_why_not(result)
    return 0


def _cmd_batch(args: argparse.Namespace) -> int:
    from .batch import expand_inputs, fit_many
    from .io.fileio import check_targets
    from .presentation.reports import batch_failures

    kwargs = _estimator_arguments(args)
    tracks = expand_inputs(args.tracks, exclude=(args.output,))
    check_targets([args.output], [*tracks, *([args.missile] if args.missile else [])])
    client, executor = _executor(args.scheduler)
    try:
        result = fit_many(
            tracks, loss=args.loss, estimator=args.estimator, units=args.units,
            inertia_rate_terms=args.inertia_rates, workers=args.jobs, executor=executor,
            progress=True if sys.stderr.isatty() else None, output=args.output,
            resume=args.resume, spec=args.spec, **kwargs,
        )  # fmt: skip
    finally:
        if client is not None:
            client.close()
    where = "standard output" if args.output == "-" else args.output
    print(result.report(where), file=_console(args.output))
    for line in batch_failures(result):
        print(f"malinv: failed: {line}", file=sys.stderr)
    return 1 if result.failed else 0


def _cmd_lot(args: argparse.Namespace) -> int:
    from .lot import write_lot_report

    lot = write_lot_report(args.results, args.output, args.spec)
    counts = ", ".join(f"{c} {v}" for v, c in lot.counts.items()) or "no spec"
    where = "standard output" if args.output == "-" else args.output
    print(f"{len(lot.motors)} motors, {len(lot.measured)} measured; {counts}; page in {where}",
          file=_console(args.output))  # fmt: skip
    return 0


def _executor(address: str | None):
    """A Dask client and its executor for ``--scheduler``, or (None, None)."""
    if not address:
        return None, None
    try:
        from distributed import Client
    except ImportError:
        raise InputError(
            "command line", "--scheduler", "needs Dask: pip install 'malinv[dask]'"
        ) from None
    try:
        client = Client(address, timeout="10s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise InputError("command line", "--scheduler", f"cannot reach {address}: {exc}") from None
    return client, client.get_executor()


def _check_outputs(args: argparse.Namespace, inputs: list[str]) -> None:
    """Refuse a command's output paths (``-o``, ``--plot``, ``--history``) before any
    work: a folder, an input, two outputs that are one file, a plot's extension."""
    from .io.fileio import check_targets

    targets = [getattr(args, name, None) for name in ("output", "plot", "history")]
    check_targets([t for t in targets if t is not None], inputs)
    if getattr(args, "plot", None) is not None:
        plot_format(args.plot)


def _write_outputs(args, inputs, text: str, figure=None, history=None) -> None:
    """Write a command's outputs all or none, never over an input: ``-o`` (the JSON
    ``text``), ``--plot`` (the Figure that ``figure()`` draws) and ``--history`` (the
    CSV text ``history()`` gives)."""
    from .io.fileio import write_all

    def text_writer(content: str):
        return lambda tmp: tmp.write_text(content, encoding="utf-8")

    writers = []
    if args.output is not None:
        writers.append((args.output, text_writer(text + "\n")))
    if getattr(args, "plot", None) is not None:
        from .presentation.plots import figure_writer

        writers.append((args.plot, figure_writer(figure(), plot_format(args.plot))))
    if getattr(args, "history", None) is not None:
        writers.append((args.history, text_writer(history())))
    write_all(writers, inputs)


def _cmd_design(args: argparse.Namespace) -> int:
    from .planning.design import design, parse_sizes
    from .presentation.plots import design_figure

    _check_outputs(args, [args.missile])
    result = design(
        args.missile,
        spins=args.spin,
        rates_hz=args.rate,
        durations_s=args.duration,
        noise_in=args.noise,
        alphas=args.alpha,
        phase=args.phase,
        ring_radius_in=args.ring_radius,
        free=parse_names(args.free, "--free") if args.free else [],
        sizes=parse_sizes(args.budget) if args.budget else None,
        units=args.units,
        budget_spins=args.budget_at,
        progress=True if sys.stderr.isatty() else None,
    )
    text = dumps(result.to_dict())
    _write_outputs(args, [args.missile], text, figure=lambda: design_figure(result))
    print(text if args.json else result.report(), file=_console(args.output, args.plot))
    return 0


def _cmd_study(args: argparse.Namespace) -> int:
    from .planning.design import parse_sizes
    from .planning.study import study

    _check_outputs(args, [args.missile])
    client, executor = _executor(args.scheduler)
    try:
        result = study(
            args.missile,
            spins=args.spin,
            alpha=args.alpha,
            phase=args.phase,
            rate_hz=args.rate,
            duration_s=args.duration,
            noise_in=args.noise,
            runs=args.runs,
            seed=args.seed,
            estimator=args.estimator,
            free=parse_names(args.free, "--free") if args.free else [],
            perturb=parse_sizes(args.perturb, where="--perturb") if args.perturb else None,
            workers=args.jobs,
            executor=executor,
            progress=True if sys.stderr.isatty() else None,
            ignition_time=args.ignition_time,
            offset_in=args.offset,
            noise_rho=args.noise_rho,
            unbalance=parse_unbalance(args.unbalance, 1.0) or None,
            unbalance_spread=args.unbalance_spread,
        )
    finally:
        if client is not None:
            client.close()
    text = dumps(result.to_dict())
    _write_outputs(args, [args.missile], text)
    print(text if args.json else result.report(), file=_console(args.output))
    return 0


def _cmd_validate(args: argparse.Namespace) -> int:
    from .reproduction.validation import format_table, validate

    rows = validate()
    print(dumps(rows) if args.json else format_table(rows))
    return 0


def _cmd_listing(args: argparse.Namespace) -> int:
    from .reproduction.listing import listing_csv

    sys.stdout.write(listing_csv(args.alpha, args.spin))
    return 0


def _cmd_curves(args: argparse.Namespace) -> int:
    from .reproduction.curves import make_curves

    paths = make_curves(Path(args.out), units=args.units)
    for path in paths:
        print(path)
    return 0


def _cmd_cache(args: argparse.Namespace) -> int:
    from .dynamics import _compiled

    if args.action == "clean":
        for path in _compiled.clean_cache(keep_current=not args.all):
            print(f"removed {path}")
        return 0
    current = _compiled.library_path()
    print(f"cache: {_compiled.cache_dir()}")
    for path in sorted(_compiled.cache_dir().glob(_compiled.LIBRARY_GLOB)):
        tag = " (this version)" if path == current else ""
        print(f"  {path.name}  {path.stat().st_size // 1024} kB{tag}")
    if not current.is_file():
        print(f"  (this version's {current.name} is not built yet)")
    return 0


COMMANDS = {
    "simulate": _cmd_simulate,
    "fit": _cmd_fit,
    "filter": _cmd_filter,
    "batch": _cmd_batch,
    "lot": _cmd_lot,
    "design": _cmd_design,
    "study": _cmd_study,
    "validate": _cmd_validate,
    "listing": _cmd_listing,
    "curves": _cmd_curves,
    "cache": _cmd_cache,
}


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """malinv's own caveats as one line each; every other library's warning dropped."""
    if issubclass(category, MalinvWarning):
        print(f"malinv: warning: {message}", file=sys.stderr)


def _terminate(signum, frame) -> None:
    raise Terminated


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``malinv`` console script."""
    previous = signal.getsignal(signal.SIGTERM)
    try:
        signal.signal(signal.SIGTERM, _terminate)
    except ValueError:  # not the main thread: leave SIGTERM alone
        previous = None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always")
            warnings.showwarning = _show_warning
            args = build_parser().parse_args(argv)
            return COMMANDS[args.command](args)
    except InputError as exc:
        print(f"malinv: error: {exc}", file=sys.stderr)
        return 2
    except ComputationError as exc:
        print(f"malinv: cannot compute: {exc}", file=sys.stderr)
        return 1
    except BrokenPipeError:
        # The reader went away (| head): exit quietly, with nothing left to flush.
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        return 0
    except OSError as exc:  # stdout itself could not be written (a full disk)
        print(f"malinv: error: standard output: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("malinv: interrupted", file=sys.stderr)
        return 130
    except Terminated:
        print("malinv: terminated", file=sys.stderr)
        return 143
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
