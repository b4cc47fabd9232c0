"""A lot of motors from a batch's results: verdicts, the spread of alpha, a tolerance bound.

:func:`read_lot` reads a results CSV of ``malinv batch`` (or :func:`malinv.fit_many`)
and gives a :class:`Lot`: every motor with its alpha and its one-sided 95% limits,
the verdict of each against a spec (the ``--spec`` given here, else the batch's own),
the motors that are not measurements with the reason, and over the **measured**
motors (rows ``ok`` whose values are a measurement) the mean and standard deviation of
alpha and an upper tolerance bound:

    U = mean + k s,    k = t'(confidence; n - 1, z(content) sqrt(n)) / sqrt(n),

the one-sided normal tolerance bound that lies above ``content`` (95%) of the lot's
alphas with ``confidence`` (95%), ``t'`` the quantile of the noncentral t distribution
with n - 1 degrees of freedom and noncentrality ``z(content) sqrt(n)`` (Owen 1963;
NIST/SEMATECH e-Handbook 7.2.6.3). It assumes the lot's alphas are normal; each is an
estimate, so the measurement's own scatter is in the spread (the bound errs high).
:func:`write_lot_report` writes the HTML page of
:func:`malinv.presentation.lot.lot_html`, atomically.
"""

from __future__ import annotations

import csv
import io
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from .errors import InputError
from .estimation.acceptance import VERDICTS, Acceptance, decide, parse_spec, short_reason

MAX_RESULTS_BYTES = 1 << 28
CONTENT = 0.95
CONFIDENCE = 0.95
NEEDED = ("track", "status", "error", "alpha", "alpha_stderr", "measurement",
          "not_a_measurement", "length_unit", "alpha_lower95", "alpha_upper95", "spec",
          "acceptance")  # fmt: skip


@dataclass(frozen=True)
class Motor:
    """One row of the results.

    Attributes
    ----------
    track, line
        The track as the batch named it, and its line in the results file.
    ok
        Whether the estimate succeeded (``status`` ok).
    measurement
        Whether its values are a measurement.
    alpha, lower95, upper95
        alpha and its one-sided 95% limits, rad (None where the row has none).
    why_not
        Why it is not a measurement (the error of a failed track), or ``""``.
    acceptance
        Its verdict against the lot's spec, or None without a spec.
    """

    track: str
    line: int
    ok: bool
    measurement: bool
    alpha: float | None
    lower95: float | None
    upper95: float | None
    why_not: str = ""
    acceptance: Acceptance | None = None


@dataclass(frozen=True)
class Lot:
    """A lot of motors (see the module docstring).

    Attributes
    ----------
    source
        The results file.
    spec
        The spec on alpha, rad, or None.
    motors
        Every row, in the file's order.
    measured
        The alphas of the measured motors, rad.
    mean, sd
        Their mean and standard deviation (n - 1), rad (nan below two motors).
    k, tolerance_upper
        The tolerance factor and the bound ``mean + k sd``, rad (nan below two).
    content, confidence
        The bound's content and confidence.
    """

    source: str
    spec: float | None
    motors: tuple[Motor, ...]
    measured: tuple[float, ...]
    mean: float
    sd: float
    k: float
    tolerance_upper: float
    content: float = CONTENT
    confidence: float = CONFIDENCE
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def not_measurements(self) -> list[Motor]:
        """The motors whose values are not a measurement (failed tracks included)."""
        return [m for m in self.motors if not m.measurement]


def tolerance_factor(n: int, content: float = CONTENT, confidence: float = CONFIDENCE) -> float:
    """The one-sided normal tolerance factor k of ``n`` values (n >= 2): ``mean + k s``
    lies above ``content`` of the population with ``confidence``."""
    from scipy.special import nctdtrit, ndtri

    if n < 2:
        raise ValueError("a tolerance factor needs two values or more")
    nc = float(ndtri(content)) * math.sqrt(n)
    return float(nctdtrit(n - 1, nc, confidence)) / math.sqrt(n)


def _number(text: str, source: str, line: int, column: str) -> float | None:
    if text == "":
        return None
    try:
        value = float(text)
    except ValueError:
        raise InputError(
            source, f"line {line}", f"{column} = {text!r:.40} is not a number"
        ) from None
    if not math.isfinite(value):
        raise InputError(source, f"line {line}", f"{column} = {text!r:.40} is not finite")
    return value


def _rows(path: str | Path) -> list[tuple[int, dict[str, str]]]:
    from .io.sources import read_bytes, source_name

    source = source_name(path)
    data = read_bytes(path, MAX_RESULTS_BYTES, "a results file")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InputError(source, None, "is not UTF-8 text (a batch's results CSV)") from None
    reader = csv.reader(io.StringIO(text))
    header = next(reader, None)
    missing = [c for c in NEEDED if header is None or c not in header]
    if header is None or "track" not in header or "status" not in header:
        raise InputError(source, "line 1", "is not a malinv batch results file")
    if missing:
        raise InputError(
            source, "line 1", f"has no {', '.join(missing)} column (write it with this "
            "malinv's batch)",
        )  # fmt: skip
    rows = []
    for cells in reader:
        line = reader.line_num
        if not cells:
            continue
        if len(cells) != len(header):
            raise InputError(
                source, f"line {line}", f"has {len(cells)} cells, the header {len(header)}"
            )
        rows.append((line, dict(zip(header, cells, strict=True))))
    if not rows:
        raise InputError(source, None, "holds no motor (no row after the header)")
    return rows


def _motor(line: int, row: dict[str, str], source: str, spec: float | None) -> Motor:
    if row["status"] not in ("ok", "error"):
        raise InputError(
            source, f"line {line}", f"status = {row['status']!r:.40}: expected ok or error"
        )
    ok = row["status"] == "ok"
    values = {
        c: _number(row[c], source, line, c) for c in ("alpha", "alpha_lower95", "alpha_upper95")
    }
    measured = ok and row["measurement"] == "true"
    if not ok:
        why = f"the estimate failed: {row['error']}"
    elif not measured:
        why = short_reason(row["not_a_measurement"].split(" | ")[0]) or "see its warnings"
    else:
        why = ""
    verdict = None
    if spec is not None:
        low, high = values["alpha_lower95"], values["alpha_upper95"]
        limits = (low, high) if low is not None and high is not None else "alpha has no limits"
        verdict = decide(spec, limits, None if measured else why)
    return Motor(row["track"], line, ok, measured, values["alpha"], values["alpha_lower95"],
                 values["alpha_upper95"], why, verdict)  # fmt: skip


def _batch_spec(rows: list[tuple[int, dict[str, str]]], source: str) -> float | None:
    """The batch's own spec: the same in every row that has one, or None."""
    specs = {row["spec"] for _, row in rows if row["spec"]}
    if len(specs) > 1:
        raise InputError(
            source, "spec", "the rows were judged against different specs: give --spec"
        )
    if not specs:
        return None
    return parse_spec(float(specs.pop()), source, "spec")


def read_lot(path: str | Path, spec: str | float | None = None) -> Lot:
    """The :class:`Lot` of a batch's results CSV.

    Parameters
    ----------
    path
        The results file (``-``: standard input).
    spec
        A limit on alpha (rad, or text with an angle unit: ``"0.5mrad"``); default the
        batch's own (its ``spec`` column), else no verdicts.

    Raises
    ------
    InputError
        A file that is not a batch's results (the line and the problem named), or a bad
        spec.
    """
    from .io.sources import source_name

    source = source_name(path)
    rows = _rows(path)
    spec = parse_spec(spec, "read_lot", "spec") if spec is not None else _batch_spec(rows, source)
    motors = tuple(_motor(line, row, source, spec) for line, row in rows)
    measured = tuple(m.alpha for m in motors if m.measurement and m.alpha is not None)
    n = len(measured)
    mean = math.fsum(measured) / n if n else math.nan
    sd = math.sqrt(math.fsum((a - mean) ** 2 for a in measured) / (n - 1)) if n > 1 else math.nan
    k = tolerance_factor(n) if n > 1 else math.nan
    found = Counter(m.acceptance.verdict for m in motors if m.acceptance is not None)
    counts = {v: found.get(v, 0) for v in VERDICTS} if spec is not None else {}
    return Lot(source, spec, motors, measured, mean, sd, k, mean + k * sd, counts=counts)


def write_lot_report(
    results: str | Path, output: str | Path, spec: str | float | None = None
) -> Lot:
    """Write the lot's HTML page (:func:`malinv.presentation.lot.lot_html`) to
    ``output``, atomically (``-``: standard output), never over ``results``; the
    :class:`Lot`."""
    from .io.fileio import atomic_write_text, check_targets
    from .presentation.lot import lot_html

    check_targets([output], [results])
    lot = read_lot(results, spec)
    atomic_write_text(output, lot_html(lot), inputs=[results])
    return lot
