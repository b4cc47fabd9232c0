"""Acceptance: is a motor's malalignment within its spec?

A spec is a limit on alpha (``--spec 0.5mrad``). The verdict compares it with alpha's
one-sided 95% confidence limits:

- **PASS** when the 95% upper limit is below the spec;
- **FAIL** when the 95% lower limit is above it;
- **INCONCLUSIVE** otherwise (the limits straddle the spec, or touch it), and whenever
  the result is not a measurement or does not determine alpha (the reason says which).

The limits (:func:`alpha_limits`), from the intervals the result already carries:

- a detected malalignment: ``value -/+ t(0.95, dof) se``, the lower one clipped at 0,
  with ``se`` the larger of the plain and the Newey-West standard errors;
- no malalignment detected: ``0`` and the detection's 95% upper limit (which holds
  whatever the spin in the searched range, :mod:`malinv.estimation.detection`);
- an ambiguous spin: the ends of alpha's interval, which covers every candidate spin
  (the detection's profile-likelihood confidence set).

Each limit is a one-sided 95% confidence limit, so at alpha equal to the spec a motor
is passed, or failed, with probability at most 5%; both cannot happen at once (the
lower limit is below the upper one).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from ..errors import InputError
from ..units import ANGLE, UnitError, si_factor
from .uncertainty import t_quantile

VERDICTS = ("PASS", "FAIL", "INCONCLUSIVE")
LEVEL = 0.95
_SPEC = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([A-Za-zµμ]+)\s*$")


@dataclass(frozen=True)
class Acceptance:
    """The verdict of a spec on alpha (CONVENTIONS ``acceptance``).

    Attributes
    ----------
    spec
        The limit on alpha, rad.
    verdict
        ``"PASS"``, ``"FAIL"`` or ``"INCONCLUSIVE"``.
    reason
        Why, in words.
    lower95, upper95
        The one-sided 95% limits on alpha the verdict compared with the spec, rad
        (None when the result gives none: alpha fixed or not determined).
    """

    spec: float
    verdict: str
    reason: str
    lower95: float | None = None
    upper95: float | None = None

    def to_dict(self) -> dict:
        return {
            "spec": self.spec,
            "unit": "rad",
            "verdict": self.verdict,
            "reason": self.reason,
            "lower95": self.lower95,
            "upper95": self.upper95,
        }


def parse_spec(spec: str | float, source: str = "command line", where: str = "--spec") -> float:
    """A spec on alpha in rad: a number with an angle unit (``"0.5mrad"``, ``"500 urad"``,
    ``"0.03deg"``, ``"5e-4 rad"``), or a number (taken as rad).

    Raises
    ------
    InputError
        Text without a unit or with another one, or a value that is not positive and
        finite.
    """
    if isinstance(spec, bool) or not isinstance(spec, str | int | float):
        raise InputError(source, where, f"expected an angle such as 0.5mrad, got {spec!r:.40}")
    if isinstance(spec, str):
        match = _SPEC.match(spec)
        if match is None:
            raise InputError(
                source, where, f"expected a value with an angle unit (0.5mrad, 500urad), "
                f"got {spec!r:.40}",
            )  # fmt: skip
        unit = match.group(2).replace("µ", "u").replace("μ", "u")
        try:
            value = float(match.group(1)) * si_factor(unit, ANGLE)
        except UnitError as exc:
            raise InputError(source, where, str(exc)) from None
    else:
        value = float(spec)
    if not (math.isfinite(value) and value > 0):
        raise InputError(source, where, f"a spec on alpha must be positive, got {spec!r:.40}")
    return value


def alpha_limits(result) -> tuple[float, float] | str:
    """alpha's one-sided 95% lower and upper limits, rad (see the module docstring), or
    why the result gives none."""
    est = result.parameters["alpha"]
    det = result.detection
    if not est.free:
        return "alpha is fixed, not measured"
    if det is not None and det.threshold is None:
        return "the track holds no information on alpha"
    if det is not None and not det.detected:
        if det.alpha_upper95 is None:
            return "no malalignment detected and no upper limit on alpha"
        return (0.0, float(det.alpha_upper95))
    if not est.identifiable or est.stderr is None or est.ci95 is None:
        return "alpha is not determined by these data"
    if result.spin_candidates:  # the interval covers every candidate spin
        return (float(est.ci95[0]), float(est.ci95[1]))
    se = max(est.stderr, est.stderr_hac or 0.0)
    q = t_quantile(result.dof, LEVEL)
    return (max(est.value - q * se, 0.0), est.value + q * se)


def _mrad(value: float) -> str:
    return f"{value * 1e3:.4g} mrad"


def short_reason(text: str) -> str:
    """A reason why a result is not a measurement, without its ``, so the values are
    not a measurement`` tail."""
    return text.split(", so the values are not a measurement")[0].rstrip(". ")


def decide(spec: float, limits: tuple[float, float] | str, not_measured: str | None) -> Acceptance:
    """The verdict of ``spec`` (rad) from alpha's one-sided 95% ``limits`` (or why
    there are none) and, for a result that is not a measurement, why (None: it is)."""
    lower, upper = (None, None) if isinstance(limits, str) else limits
    if not_measured is not None:
        why = short_reason(not_measured) or "see the warnings"
        return Acceptance(spec, "INCONCLUSIVE", f"not a measurement: {why}", lower, upper)
    if isinstance(limits, str):
        return Acceptance(spec, "INCONCLUSIVE", limits)
    if upper < spec:
        text = f"the 95% upper limit on alpha, {_mrad(upper)}, is below the spec, {_mrad(spec)}"
        return Acceptance(spec, "PASS", text, lower, upper)
    if lower > spec:
        text = f"the 95% lower limit on alpha, {_mrad(lower)}, is above the spec, {_mrad(spec)}"
        return Acceptance(spec, "FAIL", text, lower, upper)
    text = (
        f"the 95% limits on alpha, {lower * 1e3:.4g} to {_mrad(upper)}, do not clear the "
        f"spec, {_mrad(spec)}: a longer track, a known spin or less noise may decide"
    )
    return Acceptance(spec, "INCONCLUSIVE", text, lower, upper)


def judge(result, spec: float) -> Acceptance:
    """The :class:`Acceptance` of a :class:`~malinv.estimation.result.FitResult` (or a
    filter's) against ``spec`` (rad, > 0)."""
    why = None
    if not result.measurement:
        why = result.not_a_measurement[0] if result.not_a_measurement else "see the warnings"
    return decide(spec, alpha_limits(result), why)
