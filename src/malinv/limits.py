"""What malinv accepts: the range of every value a user gives, the work a command may
do, and the checks that hold the Python API's arguments to them.

The ranges are physical (a camera's noise, a frame rate, a spin the model is made
for); the work limits keep every command to minutes and to memory in proportion to
its input. The command line parses its options against the same :class:`Range`
objects, and the API's entry points check their arguments with the functions here,
so a bad value is one :class:`~malinv.errors.InputError` whichever way it comes.
``docs/cli.md`` lists them all (its table is generated from :data:`RANGES` and
:data:`WORK`).
"""

from __future__ import annotations

import contextlib
import contextvars
import math
import numbers
import re
from collections.abc import Iterator, Mapping

from .errors import InputError
from .parameters import IGNITION_MARGIN_S, MAX_ALPHA_RAD, MAX_SPIN_REV_S, THRUST_SCALE_RANGE


class Range:
    """An interval a value must lie in (a plain class, not a dataclass: the command
    line imports this module before it can take Ctrl-C, so it imports little).

    Attributes
    ----------
    what
        What the value is, in words.
    lo, hi
        The bounds, in ``unit``.
    unit
        The unit of the bounds.
    lo_open, hi_open
        Whether a bound itself is excluded.
    """

    __slots__ = ("hi", "hi_open", "lo", "lo_open", "unit", "what")

    def __init__(
        self, what: str, lo: float, hi: float, unit: str, lo_open: bool = False,
        hi_open: bool = False,
    ) -> None:  # fmt: skip
        self.what, self.lo, self.hi, self.unit = what, lo, hi, unit
        self.lo_open, self.hi_open = lo_open, hi_open

    def __repr__(self) -> str:
        return f"Range({self.what!r}, {self.lo!r}, {self.hi!r}, {self.unit!r})"

    def holds(self, value: float) -> bool:
        """Whether ``value`` (in ``unit``) lies in the range."""
        above = value > self.lo if self.lo_open else value >= self.lo
        below = value < self.hi if self.hi_open else value <= self.hi
        return above and below

    def text(self, factor: float = 1.0, unit: str | None = None) -> str:
        """The range in words, e.g. ``"above 10 and at most 1e+06 Hz"``, in ``unit``
        (``factor`` of this range's unit in one of it; default: this range's)."""
        lo, hi = _num(self.lo / factor), _num(self.hi / factor)
        shown = self.unit if unit is None else unit
        suffix = "" if shown == "1" else f" {shown}"
        if self.lo_open and self.hi_open:
            return f"strictly between {lo} and {hi}{suffix}"
        if self.lo_open:
            return f"above {lo} and at most {hi}{suffix}"
        if self.hi_open:
            return f"from {lo} to below {hi}{suffix}"
        return f"from {lo} to {hi}{suffix}"

    def check(
        self, value: object, source: str, where: str, factor: float = 1.0, unit: str | None = None
    ) -> float:
        """``value`` as a float, or an :class:`InputError` naming ``source`` and
        ``where`` when it is not a finite number in the range. ``value`` is in
        ``unit``, of which one is ``factor`` of this range's unit."""
        number = real(value, source, where)
        if not self.holds(number * factor):
            shown = self.unit if unit is None else unit
            suffix = "" if shown == "1" else f" {shown}"
            raise InputError(
                source, where, f"{number:.6g}{suffix} is outside the {self.what} range: "
                f"{self.text(factor, unit)}",
            )  # fmt: skip
        return number


# The physical ranges (SI but for the spin's rev/s).
ALPHA = Range("malalignment", 0.0, MAX_ALPHA_RAD, "rad")
SIGNED_ALPHA = Range("malalignment", -MAX_ALPHA_RAD, MAX_ALPHA_RAD, "rad")  # simulate
PHASE = Range("thrust phase", -2.0 * math.pi, 2.0 * math.pi, "rad")
SPIN = Range("spin", -MAX_SPIN_REV_S, MAX_SPIN_REV_S, "rev/s")
THRUST_SCALE = Range("thrust scale", *THRUST_SCALE_RANGE, "1")
NOISE = Range("camera noise", 1e-9, 1.0, "m")  # sigma on x and on y: 1 nm to 1 m
RATE = Range("frame rate", 10.0, 1e6, "Hz", lo_open=True)  # slower: t read as ms
DURATION = Range("duration", 0.0, 100.0, "s", lo_open=True)
OFFSET = Range("track offset", -10.0, 10.0, "m")
RING = Range("ring radius", 0.0, 10.0, "m", lo_open=True)
NOISE_RHO = Range("noise correlation", -1.0, 1.0, "1", lo_open=True, hi_open=True)
TIMEOUT = Range("timeout", 0.0, 86400.0, "s", lo_open=True)
RUNS = Range("runs", 2, 100_000, "1")
JOBS = Range("jobs", 1, 1024, "1")
SEED = Range("seed", 0, 2**63 - 1, "1")

RANGES = (ALPHA, PHASE, SPIN, THRUST_SCALE, NOISE, RATE, DURATION, OFFSET, RING, NOISE_RHO,
          TIMEOUT, RUNS, JOBS, SEED)  # fmt: skip

# The work a command may do.
MAX_SAMPLES = 2_000_000  # samples of one track (simulated, estimated or planned)
MAX_GRID_SAMPLES = 10_000_000  # design: samples summed over its settings (a bound each)
MAX_SETTINGS = 10_000  # design: settings (a bound each; each costs a call, however short)
MAX_BUDGET_SAMPLES = 150_000  # design: samples summed over the spins of its budget
MAX_STUDY_SAMPLES = 5_000_000  # study: samples summed over every track it estimates
MAX_VALUES = 1000  # values of one list option (design --spin 0:50:0.05 is 1001)

WORK = {
    "MAX_SAMPLES": (MAX_SAMPLES, "samples of one track: simulate, fit, filter, batch, design, "
                    "study"),
    "MAX_GRID_SAMPLES": (MAX_GRID_SAMPLES, "design: samples summed over its settings (spins x "
                         "rates x durations x alphas)"),
    "MAX_SETTINGS": (MAX_SETTINGS, "design: settings, spins x rates x durations x alphas"),
    "MAX_BUDGET_SAMPLES": (MAX_BUDGET_SAMPLES, "design: samples summed over the spins at which "
                           "the error budget is drawn"),
    "MAX_STUDY_SAMPLES": (MAX_STUDY_SAMPLES, "study: samples summed over every track estimated "
                          "(runs x spins x estimators x samples)"),
    "MAX_VALUES": (MAX_VALUES, "values in one list option (A,B,C or LO:HI:STEP)"),
}  # fmt: skip


# What the work costs, in CPU seconds on one core of the 2-core x86_64 machine of
# docs/benchmarks.md, at 5 rev/s (measured warm on the studies' 1.2 s tracks at 1 kHz,
# 100 of them, and on 1e5- and 1e6-sample logs; a busy machine takes longer, as
# :func:`announce` says): an estimator per track and per sample, a design per sample
# of its settings' bounds and of its budgets. The integration's substeps grow with the
# spin, and so does the work: (|spin| + 1) / 6 of it (:func:`work_seconds`; a 101-spin
# design from 0 to 25 rev/s took 126 s of CPU, estimated 134 s). MAX_STUDY_SAMPLES is
# about 3 min of CPU for fits, 5 min for filters, divided among the workers: a study of
# 100 tracks of 1201 samples at 5 rev/s took 4.9 s (fits) and 8.2 s (filters) as a
# command, 0.5 s of it the start, so at the limit (4163 tracks) 3.1 and 5.3 min; of
# 1e6-sample logs (5) about 50 s of fits or 3 min of filters.
COST_S = {
    "fit": (0.03, 1.0e-5),  # (a track, a sample)
    "filter": (0.025, 3.8e-5),
    "design_bounds": (0.0, 4.0e-5),  # a sample of a setting
    "design_budget": (0.0, 4.5e-4),  # a sample of a budget's track
}
LONG_S = 10.0  # work expected to take longer is announced before it starts


def work_seconds(kind: str, samples: int, tracks: int = 1, spin: float = 5.0) -> float:
    """The CPU seconds of ``tracks`` tracks of ``samples`` samples each at ``spin``
    (rev/s; for a design, ``tracks`` 1 and ``samples`` those at one spin), from
    :data:`COST_S` and (|spin| + 1) / 6."""
    per_track, per_sample = COST_S[kind]
    return tracks * (per_track + per_sample * samples) * (abs(spin) + 1.0) / 6.0


def share(jobs: int, cores: int, load: float) -> float:
    """CPUs that ``jobs`` compute-bound processes get beside ``load`` others."""
    if load + jobs <= cores:
        return float(jobs)
    return cores * jobs / (load + jobs)


def about(seconds: float) -> str:
    """A duration in round words: ``about 15 s``, ``about 4 min``."""
    if seconds < 90:
        return f"about {max(5, 5 * round(seconds / 5)):.0f} s"
    return f"about {seconds / 60:.0f} min"


_QUIET = contextvars.ContextVar("malinv_quiet_estimates", default=False)


@contextlib.contextmanager
def quiet_estimates() -> Iterator[None]:
    """Within the block, :func:`announce` says nothing (a caller that repeats one
    estimate, as ``--follow`` re-filtering a growing log, has said it once)."""
    token = _QUIET.set(True)
    try:
        yield
    finally:
        _QUIET.reset(token)


def announce(cpu_s: float, what: str, jobs: int = 1, stream=None) -> float:
    """Say on stderr, in one line, how long ``what`` should take, when it is long.

    ``cpu_s`` (CPU seconds, :func:`work_seconds`) is spread over ``jobs`` processes (at
    most one a core); when that exceeds :data:`LONG_S` the line ``malinv: WHAT: about
    N s of work, estimated from its size (...)`` is written to ``stream`` (default
    stderr). The machine's load is left out on purpose: the same inputs say the same
    thing (a busy machine takes longer, and the line says so); within
    :func:`quiet_estimates` nothing is said. Returns the expected seconds.
    """
    import os
    import sys

    workers = max(1, min(jobs, os.cpu_count() or 1))
    seconds = cpu_s / workers
    if seconds > LONG_S and not _QUIET.get():
        spread = f" over {workers} processes" if workers > 1 else ""
        out = sys.stderr if stream is None else stream
        try:
            out.write(f"malinv: {what}: {about(seconds)}{spread}, estimated from its size "
                      "(longer on a busy machine)\n")  # fmt: skip
            out.flush()
        except (OSError, ValueError, AttributeError):  # no stderr to say it on
            pass
    return seconds


def describe() -> str:
    """The ranges and the work limits as a text table (``docs/cli.md`` shows it)."""
    rows = [f"{'value':<20} {'range':<44} unit", f"{'-' * 20} {'-' * 44} ----"]
    for r in (*RANGES, SIGNED_ALPHA):
        what = "alpha (simulate)" if r is SIGNED_ALPHA else r.what
        rows.append(f"{what:<20} {r.text(unit='1'):<44} {r.unit}")
    rows += ["", f"{'work limit':<20} {'at most':>12}  what"]
    rows.append(f"{'-' * 20} {'-' * 12}  {'-' * 30}")
    for name, (value, what) in WORK.items():
        rows.append(f"{name:<20} {value:>12,}  {what}")
    return "\n".join(rows)


# The one grammar of a number written as text, for option values and file cells alike:
# a plain decimal in ASCII digits (not ``1_0``, ``inf``, ``0x10``, a decimal comma or
# digits of other scripts), at most MAX_NUMBER_TEXT characters.
_DECIMAL = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_WHOLE = re.compile(r"[+-]?[0-9]+")
MAX_NUMBER_TEXT = 100  # characters of a number written as text


def number_text(text: str) -> float | None:
    """The value of ``text`` (no spaces around it) if it is written as a plain decimal
    (``-1.5``, ``.5``, ``2e-3``), else None; one too large for a float is ``inf``
    (a file's reader then says it is not finite)."""
    if len(text) > MAX_NUMBER_TEXT or not _DECIMAL.fullmatch(text):
        return None
    return float(text)


def decimal(text: str) -> float | None:
    """A number written as a plain decimal (:func:`number_text`), spaces around it
    allowed, as a float; None if the text is not one, or too large to be finite."""
    number = number_text(text.strip())
    return number if number is not None and math.isfinite(number) else None


def whole_text(text: str) -> int | None:
    """A whole number written in decimal digits (``12``, ``+12``, ``-3``), as an int; None if
    the text is not one."""
    s = text.strip()
    if len(s) > MAX_NUMBER_TEXT or not _WHOLE.fullmatch(s):
        return None
    return int(s)


def real(value: object, source: str, where: str) -> float:
    """A finite real number (an int, a float, a numpy scalar; not a bool or a string)
    as a float, or an :class:`InputError`."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InputError(source, where, f"expected a number, got {_shown(value)}")
    try:
        number = float(value)
    except (OverflowError, ValueError):
        raise InputError(source, where, f"{_shown(value)} is not a finite number") from None
    if not math.isfinite(number):
        raise InputError(source, where, f"{number} is not a finite number")
    return number


def whole(value: object, source: str, where: str, limits: Range) -> int:
    """A whole number (an int or a numpy integer; not a bool, a float or a string) in
    ``limits``, or an :class:`InputError`."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise InputError(source, where, f"expected a whole number, got {_shown(value)}")
    number = int(value)
    if not limits.holds(number):
        raise InputError(
            source, where, f"{number} is outside the {limits.what} range: {limits.text()}"
        )
    return number


def flag(value: object, source: str, where: str) -> bool:
    """``True`` or ``False`` (a numpy bool too), or an :class:`InputError`."""
    if not isinstance(value, bool) and type(value).__name__ != "bool_":
        raise InputError(source, where, f"expected True or False, got {_shown(value)}")
    return bool(value)


def choice(value: object, choices: tuple[str, ...], source: str, where: str) -> str:
    """One of ``choices``, or an :class:`InputError` listing them."""
    if not isinstance(value, str) or value not in choices:
        raise InputError(
            source, where, f"expected one of {', '.join(choices)}, got {_shown(value)}"
        )
    return value


def names(value: object, source: str, where: str) -> list[str]:
    """Parameter names: one name (a string) or a list or tuple of them."""
    items = [value] if isinstance(value, str) else value
    if not isinstance(items, list | tuple) or not all(isinstance(n, str) for n in items):
        raise InputError(source, where, f"expected parameter names, got {_shown(value)}")
    return list(items)


def fixed_values(value: object, source: str, where: str) -> dict[str, float]:
    """``{name: value}`` with names as strings and values finite numbers (their
    ranges are the parameters', :func:`malinv.parameters.check_value`)."""
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise InputError(source, where, f"expected a dict of name: value, got {_shown(value)}")
    out = {}
    for name, number in value.items():
        if not isinstance(name, str):
            raise InputError(source, where, f"expected parameter names, got {_shown(name)}")
        out[name] = real(number, source, f"{where} {name}")
    return out


def pair(value: object, source: str, where: str) -> tuple[float, float]:
    """Two finite numbers (a tuple, list or array of two)."""
    try:
        items = list(value)  # type: ignore[call-overload]
    except TypeError:
        items = None
    if isinstance(value, str) or items is None or len(items) != 2:
        raise InputError(source, where, f"expected two numbers, got {_shown(value)}")
    lo, hi = (real(v, source, where) for v in items)
    return lo, hi


def values(value: object, source: str, where: str, limits: Range) -> list[float]:
    """One number or a sequence of at most :data:`MAX_VALUES` numbers, each in
    ``limits``."""
    if isinstance(value, str | bytes | Mapping):
        raise InputError(source, where, f"expected a number or numbers, got {_shown(value)}")
    if isinstance(value, numbers.Real):
        items = [value]
    else:
        try:
            items = list(value)  # type: ignore[call-overload]
        except TypeError:
            raise InputError(
                source, where, f"expected a number or numbers, got {_shown(value)}"
            ) from None
    if not items:
        raise InputError(source, where, "needs one or more numbers")
    if len(items) > MAX_VALUES:
        raise InputError(source, where, f"{len(items)} values: at most {MAX_VALUES}")
    return [limits.check(v, source, where) for v in items]


def ignition(value: object, t0_s: float, t_end_s: float | None, source: str, where: str) -> float:
    """An ignition time (s) on a track's clock: from ``IGNITION_MARGIN_S`` before its
    first sample ``t0_s`` to its last ``t_end_s`` (the fit's bounds), or, with
    ``t_end_s`` None (a simulation, in which a later ignition is no work), any time
    from the first bound on."""
    number = real(value, source, where)
    lo = t0_s - IGNITION_MARGIN_S
    if t_end_s is None and number < lo:
        raise InputError(
            source, where, f"{number:.6g} s is before the track: the ignition may come "
            f"{IGNITION_MARGIN_S:g} s before its first sample (from {lo:.6g} s)",
        )  # fmt: skip
    if t_end_s is not None and not lo <= number <= t_end_s:
        raise InputError(
            source, where, f"{number:.6g} s is outside the track: the ignition may come "
            f"{IGNITION_MARGIN_S:g} s before its first sample to its last ({lo:.6g} to "
            f"{t_end_s:.6g} s)",
        )  # fmt: skip
    return number


def samples(count: int, source: str, where: str, limit: int = MAX_SAMPLES, what: str = "") -> int:
    """``count`` samples, or an :class:`InputError` when they are more than ``limit``."""
    if count > limit:
        text = what or "a track"
        raise InputError(source, where, f"{count} samples: more than {limit} in {text}")
    return count


def _num(value: float) -> str:
    """A bound in words: whole numbers below ten million in full, others to 3 digits."""
    if float(value).is_integer() and abs(value) < 1e7:
        return f"{int(value)}"
    return f"{value:.3g}"


def _shown(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."
