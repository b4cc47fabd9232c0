"""The result layer: what every estimator (the fit, the filter) reports, one way.

An estimator hands a :class:`Solve` (its values, covariance, residuals, status and
verdicts, in SI) to :func:`build_result`, which converts to the track's units, makes
the intervals and the plain-language warnings, and returns a :class:`FitResult`: a
documented bag of fields with a stable repr and ``to_dict()`` (the JSON of
CONVENTIONS.md). Text reports live in :mod:`malinv.presentation.reports`, figures in
:mod:`malinv.presentation.plots`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..dynamics.missile import Missile
from ..io.track import Track
from ..parameters import PARAMETERS, THRUST_ONLY, UNBALANCE, is_length, unit_of, wrap_phase
from ..presentation.reports import fit_report, force_in_log_unit
from .acceptance import Acceptance, judge, parse_spec
from .detection import ConfidenceSet, Detection, SpinCandidate
from .goodness import Goodness
from .uncertainty import Uncertainty, information_inverse, t_quantile


@dataclass(frozen=True)
class Estimate:
    """One parameter of a fit, in its reporting unit.

    Attributes
    ----------
    name, unit
        Parameter name and unit (rad, rev/s, s, the track's length unit, 1).
    value
        Estimate (or the fixed value).
    free
        Whether it was estimated.
    identifiable
        Whether the data determine it (None for fixed parameters).
    stderr, ci95
        Standard error and 95% interval (None if fixed or not identifiable). A phase
        interval is wrapped into (-pi, pi]: ``lo > hi`` means it runs through pi. With
        no malalignment detected, alpha's interval is ``[0, upper limit]``.
    stderr_hac, ci95_hac
        The same, corrected for correlated residuals (Newey-West), or None.
    """

    name: str
    value: float
    unit: str
    free: bool
    identifiable: bool | None
    stderr: float | None = None
    ci95: tuple[float, float] | None = None
    stderr_hac: float | None = None
    ci95_hac: tuple[float, float] | None = None

    def to_dict(self) -> dict:
        return {
            "value": self.value,
            "stderr": self.stderr,
            "ci95": list(self.ci95) if self.ci95 else None,
            "unit": self.unit,
            "free": self.free,
            "identifiable": self.identifiable,
            "stderr_hac": self.stderr_hac,
            "ci95_hac": list(self.ci95_hac) if self.ci95_hac else None,
        }


@dataclass(frozen=True)
class NamedMatrix:
    """A square matrix over named parameters (covariance, correlation).

    ``m["alpha", "spin"]`` reads an entry by name; ``m.matrix`` is the array,
    ``m.units`` the unit of each axis.
    """

    names: tuple[str, ...]
    matrix: np.ndarray
    units: tuple[str, ...] = ()

    def __getitem__(self, key: tuple[str | int, str | int]) -> float:
        i, j = (self.names.index(k) if isinstance(k, str) else k for k in key)
        return float(self.matrix[i, j])

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        return np.asarray(self.matrix, dtype=dtype)

    def to_dict(self, digits: int = 12) -> dict:
        finite = np.where(np.isfinite(self.matrix), self.matrix, np.nan)
        rows = [
            [None if math.isnan(v) else float(f"{v:.{digits}g}") for v in row] for row in finite
        ]
        out = {"names": list(self.names), "matrix": rows}
        if self.units:
            out["units"] = list(self.units)
        return out


@dataclass(frozen=True)
class Solve:
    """What an estimator hands to :func:`build_result` (SI units).

    Attributes
    ----------
    names
        The free parameters, in the estimator's order.
    values
        Every parameter's value (SI, canonical: alpha >= 0, phase in (-pi, pi]).
    uncertainty
        Covariance and identifiability of the free parameters.
    residual
        Model minus measured, m (x rows then y rows).
    jacobian
        d(residual)/d(free parameters), or None.
    converged, message
        The estimator's status, in its own words.
    n_evaluations, n_starts
        Model integrations, and local fits (or filter passes) made.
    not_determined
        Free parameters the data cannot determine.
    detection, goodness
        The verdicts (None: not applicable).
    estimator
        ``"least_squares"`` or ``"ukf"``.
    seconds
        Wall time of the estimate.
    thrust
        The thrust that drove the model: ``{"source": "nominal"}``, or ``"measured"``
        with the load-cell curve's ``level``, ``stretch`` and ``onset_s``.
    doubts
        What in the log makes the estimate not a measurement, besides the thrust.
    confidence
        The detection's profile-likelihood confidence set over the spins (a detected
        malalignment with the spin searched), or None.
    notes
        What was done to the track before the estimate (each becomes a warning).
    advice
        What the residuals of a fit that fails point to (an offset, an ignition
        elsewhere), each with the option that mends it.
    start
        The start model of the estimate (:mod:`malinv.dynamics.start`).
    """

    names: tuple[str, ...]
    values: dict[str, float]
    uncertainty: Uncertainty
    residual: np.ndarray
    jacobian: np.ndarray | None
    converged: bool
    message: str
    n_evaluations: int
    n_starts: int
    not_determined: frozenset[str]
    detection: Detection | None
    goodness: Goodness | None
    estimator: str
    seconds: float
    thrust: dict = field(default_factory=lambda: {"source": "nominal"})
    doubts: tuple[str, ...] = ()
    confidence: ConfidenceSet | None = None
    notes: tuple[str, ...] = ()
    advice: tuple[str, ...] = ()
    start: str = "straight"


@dataclass(frozen=True, repr=False)
class FitResult:
    """A fitted track.

    Attributes
    ----------
    parameters
        Every model parameter, by name (alpha, phase, spin, ignition_time, offset_x,
        offset_y, thrust_scale), as :class:`Estimate`.
    names
        The free parameters, in solver order.
    covariance, correlation
        :class:`NamedMatrix` of the free parameters, in their reporting units.
    noise_sigma
        Noise standard deviation estimated from the residuals, track length unit.
    length_unit
        The track's length unit.
    n_samples, n_dropouts
        Samples used, and rows skipped as dropouts.
    converged
        The fit: whether its Levenberg-Marquardt stopped on a criterion rather than
        at its iteration limit (:attr:`malinv.estimation.lsq.Solution.converged`:
        the scaled gradient vanished or every free parameter is held at a bound, the
        last step changed the cost or the parameters by less than ``ftol``/``xtol``
        relative, or no step lowers the cost). Not a test of the global optimum nor
        of the goodness of fit. The filter: always True (it ran to the end).
    missile, loss, units
        Missile name, loss function and model arithmetic.
    rms_residual
        Root-mean-square residual, track length unit.
    dof
        Residual degrees of freedom (2 n - number of free parameters).
    chisqr, redchi, aic, bic
        Chi-square (sum of squared residuals over the stated camera noise squared;
        without one, in the track's length unit squared, as lmfit does unweighted),
        reduced chi-square, and Akaike and Bayesian information criteria
        ``N ln(chisqr / N) + 2 p`` and ``N ln(chisqr / N) + p ln N``.
    detection
        :class:`~malinv.estimation.detection.Detection` (None when alpha is fixed).
    goodness
        :class:`~malinv.estimation.goodness.Goodness`: whether the model describes the track.
    n_evaluations, n_starts
        Model integrations, and local fits started.
    hac_bandwidth
        Lags of the Newey-West correction (None if not computed).
    warnings
        Plain-language caveats.
    t, x, y, x_fit, y_fit
        Sample times (s), measured and fitted nozzle positions (track length unit).
    source, message, estimator, seconds
        The track's file, the estimator's message and name, its wall time (s).
    metadata
        The log's ``# key: value`` lines.
    thrust
        The thrust that drove the model (see :class:`Solve`).
    doubts
        Reasons, besides the goodness of fit, why the values are not a measurement
        (e.g. a load cell whose level says its unit is wrong); each is also a warning.
    not_a_measurement
        Why the values are not a measurement, in words (empty when they are); each is
        also the first of the warnings.
    acceptance
        The verdict against a spec on alpha (:meth:`with_spec`), or None.
    spin_candidates
        When the spin is ambiguous (more than one spin fits within the detection's
        calibrated threshold), each candidate, best first (the estimate's own spin
        first); empty otherwise. The intervals of alpha, phase and spin then cover
        them all.
    start
        The start model the estimate uses (``straight``, ``whirl`` or
        ``equilibrium``: :mod:`malinv.dynamics.start`; the fit chooses the one that
        describes the track best).
    unbalance
        The unbalance in a balancing machine's terms, or None when the missile is
        balanced and the unbalance fixed: see :func:`unbalance_summary`.
    """

    parameters: dict[str, Estimate]
    names: tuple[str, ...]
    covariance: NamedMatrix
    correlation: NamedMatrix
    noise_sigma: float
    length_unit: str
    n_samples: int
    n_dropouts: int
    converged: bool
    missile: str
    loss: str
    units: str
    rms_residual: float
    dof: int
    chisqr: float
    redchi: float
    aic: float
    bic: float
    detection: Detection | None
    goodness: Goodness | None
    n_evaluations: int
    n_starts: int
    hac_bandwidth: int | None
    warnings: tuple[str, ...]
    t: np.ndarray = field(repr=False)
    x: np.ndarray = field(repr=False)
    y: np.ndarray = field(repr=False)
    x_fit: np.ndarray = field(repr=False)
    y_fit: np.ndarray = field(repr=False)
    source: str = ""
    message: str = ""
    estimator: str = "least_squares"
    seconds: float = 0.0
    chisqr_unit: str = ""
    metadata: dict[str, str] = field(default_factory=dict)
    thrust: dict = field(default_factory=lambda: {"source": "nominal"})
    doubts: tuple[str, ...] = ()
    spin_candidates: tuple[SpinCandidate, ...] = ()
    not_a_measurement: tuple[str, ...] = ()
    start: str = "straight"
    unbalance: dict | None = None
    acceptance: Acceptance | None = None

    def __repr__(self) -> str:
        parts = []
        for name in PARAMETERS:
            est = self.parameters[name]
            if est.free:
                se = f" +/- {est.stderr:.3g}" if est.stderr is not None else " (not identifiable)"
                parts.append(f"{name}={est.value:.6g}{se}")
        detected = "" if self.detection is None else f", detected={self.detection.detected}"
        return (
            f"FitResult({', '.join(parts)}, noise_sigma={self.noise_sigma:.3g} "
            f"{self.length_unit}, n_samples={self.n_samples}, converged={self.converged}"
            f"{detected})"
        )

    @property
    def measurement(self) -> bool:
        """Whether the values are a measurement: converged, the model describes the
        track, and nothing else casts doubt on them (:attr:`doubts`)."""
        return self.converged and (self.goodness is None or self.goodness.ok) and not self.doubts

    @property
    def residual_x(self) -> np.ndarray:
        """Measured minus fitted x, track length unit."""
        return self.x - self.x_fit

    @property
    def residual_y(self) -> np.ndarray:
        """Measured minus fitted y, track length unit."""
        return self.y - self.y_fit

    def with_spec(self, spec: str | float | None) -> FitResult:
        """This result with its :attr:`acceptance` against ``spec``, a limit on alpha
        (rad, or text with an angle unit: ``"0.5mrad"``; None: no verdict).
        :mod:`malinv.estimation.acceptance` says how it is decided."""
        if spec is None:
            return replace(self, acceptance=None)
        return replace(self, acceptance=judge(self, parse_spec(spec, "with_spec", "spec")))

    def value(self, name: str) -> float:
        """Estimated (or fixed) value of parameter ``name``."""
        return self.parameters[name].value

    def to_dict(self) -> dict:
        """The JSON object of CONVENTIONS.md (plus extra keys); finite numbers only."""
        return {
            "parameters": {name: self.parameters[name].to_dict() for name in PARAMETERS},
            "noise_sigma": {"value": self.noise_sigma, "unit": self.length_unit},
            "n_samples": self.n_samples,
            "n_dropouts": self.n_dropouts,
            "converged": self.converged,
            "missile": self.missile,
            "detection": None if self.detection is None else self.detection.to_dict(),
            "goodness_of_fit": None if self.goodness is None else self.goodness.to_dict(),
            "measurement": self.measurement,
            "doubts": list(self.doubts),
            "spin_candidates": [c.to_dict() for c in self.spin_candidates],
            "estimator": self.estimator,
            "track": self.source,
            "loss": self.loss,
            "units": self.units,
            "rms_residual": {"value": self.rms_residual, "unit": self.length_unit},
            "dof": self.dof,
            "chisqr": {"value": self.chisqr, "unit": self.chisqr_unit},
            "redchi": {"value": self.redchi, "unit": self.chisqr_unit},
            "aic": self.aic,
            "bic": self.bic,
            "covariance": self.covariance.to_dict(),
            "correlation": self.correlation.to_dict(6),
            "hac_bandwidth": self.hac_bandwidth,
            "n_evaluations": self.n_evaluations,
            "n_starts": self.n_starts,
            "seconds": self.seconds,
            "warnings": list(self.warnings),
            "thrust": dict(self.thrust),
            "metadata": dict(self.metadata),
            "start": self.start,
            "unbalance": self.unbalance,
            **({} if self.acceptance is None else {"acceptance": self.acceptance.to_dict()}),
        }

    def report(self, correlation_threshold: float = 0.5) -> str:
        """A plain-text report (see :func:`malinv.presentation.reports.fit_report`)."""
        return fit_report(self, correlation_threshold)

    def plot(self, path: str | Path) -> Path:
        """Write a figure of the fit to ``path`` (PNG, PDF or SVG by its extension)."""
        from ..presentation.plots import fit_figure, save_figure

        return save_figure(fit_figure(self), path)


def _interval(value: float, se: float, q: float, name: str) -> tuple[float, float]:
    lo, hi = value - q * se, value + q * se
    if name == "alpha":
        lo = max(lo, 0.0)  # alpha >= 0 by convention
    if name == "phase":
        if q * se >= math.pi:
            return (-math.pi, math.pi)
        return (wrap_phase(lo), wrap_phase(hi))
    return (lo, hi)


def _conditional_stderr(jac: np.ndarray, names: list[str], sigma: float, name: str,
                        held: set[str]) -> float:  # fmt: skip
    """Standard error of ``name`` with the parameters in ``held`` fixed."""
    keep = [j for j, n in enumerate(names) if n == name or n not in held]
    inv = information_inverse(jac[:, keep])
    k = keep.index(names.index(name))
    return sigma * math.sqrt(max(inv[k, k], 0.0))


def build_result(
    solve: Solve,
    track: Track,
    missile: Missile,
    loss: str,
    units: str,
    hac: bool,
    stated_noise_m: float | None,
) -> FitResult:
    """Assemble a :class:`FitResult` from an estimator's :class:`Solve`."""
    names = list(solve.names)
    unc = solve.uncertainty
    factor = track.length_factor
    scales = np.array([1.0 / factor if is_length(n) else 1.0 for n in names])
    cov = unc.covariance * np.outer(scales, scales)
    cov_hac = None if unc.covariance_hac is None else unc.covariance_hac * np.outer(scales, scales)
    q = t_quantile(unc.dof)
    det = solve.detection
    ambiguous = solve.confidence is not None and solve.confidence.ambiguous
    estimates: dict[str, Estimate] = {}
    for name in PARAMETERS:
        scale = 1.0 / factor if is_length(name) else 1.0
        value = solve.values[name] * scale
        unit = unit_of(name, track.length_unit)
        if name not in names:
            estimates[name] = Estimate(name, value, unit, free=False, identifiable=None)
            continue
        k = names.index(name)
        se = math.sqrt(cov[k, k]) if np.isfinite(cov[k, k]) and cov[k, k] >= 0 else math.nan
        if name in solve.not_determined or not math.isfinite(se):
            estimates[name] = Estimate(name, value, unit, free=True, identifiable=False)
            continue
        se_hac = None
        if cov_hac is not None and np.isfinite(cov_hac[k, k]):
            se_hac = math.sqrt(max(cov_hac[k, k], 0.0))
        ci = _interval(value, se, q, name)
        ci_hac = _interval(value, se_hac, q, name) if se_hac is not None else None
        if name == "alpha" and det is not None and not det.detected and det.alpha_upper95:
            ci = (0.0, det.alpha_upper95)
            ci_hac = (0.0, det.alpha_upper95) if ci_hac is not None else None
        if ambiguous and name in _AMBIGUOUS:
            ci = _AMBIGUOUS[name](ci, solve.confidence)
            ci_hac = _AMBIGUOUS[name](ci_hac, solve.confidence) if ci_hac is not None else None
        estimates[name] = Estimate(name, value, unit, True, True, se, ci, se_hac, ci_hac)

    determined = [n for n in names if estimates[n].identifiable]
    index = [names.index(n) for n in determined]
    sub = cov[np.ix_(index, index)]
    sd = np.sqrt(np.clip(np.diag(sub), 1e-300, None))
    corr = np.clip(sub / np.outer(sd, sd), -1.0, 1.0) if index else np.zeros((0, 0))
    units_axes = tuple(unit_of(n, track.length_unit) for n in determined)
    n = track.t.size
    residual = solve.residual
    rss = float(residual @ residual)
    n_res = residual.size
    if stated_noise_m:
        chisqr, chi_unit = rss / stated_noise_m**2, "1"
    else:
        chisqr, chi_unit = rss / factor**2, f"{track.length_unit}^2"
    p = len(names)
    log_term = n_res * math.log(max(chisqr, 1e-300) / n_res)
    model_xy = residual + np.concatenate([track.x, track.y])
    summary = unbalance_summary(solve, missile, track)
    return FitResult(
        parameters=estimates,
        names=tuple(names),
        covariance=NamedMatrix(tuple(determined), cov[np.ix_(index, index)], units_axes),
        correlation=NamedMatrix(tuple(determined), corr),
        noise_sigma=unc.sigma / factor,
        length_unit=track.length_unit,
        n_samples=n,
        n_dropouts=track.n_dropouts,
        converged=bool(solve.converged),
        missile=missile.name,
        loss=loss,
        units=units,
        rms_residual=math.sqrt(rss / max(n_res, 1)) / factor,
        dof=unc.dof,
        chisqr=chisqr,
        redchi=chisqr / unc.dof,
        aic=log_term + 2 * p,
        bic=log_term + p * math.log(n_res),
        detection=det,
        goodness=solve.goodness,
        n_evaluations=solve.n_evaluations,
        n_starts=solve.n_starts,
        hac_bandwidth=unc.hac_bandwidth if hac else None,
        warnings=tuple(_warnings(solve, estimates, names, track, missile.law, summary)),
        t=track.t.copy(),
        x=track.x / factor,
        y=track.y / factor,
        x_fit=model_xy[:n] / factor,
        y_fit=model_xy[n:] / factor,
        source=track.source,
        message=solve.message,
        estimator=solve.estimator,
        seconds=solve.seconds,
        chisqr_unit=chi_unit,
        metadata=dict(track.metadata),
        thrust=dict(solve.thrust),
        doubts=tuple(_doubts(solve)),
        spin_candidates=_candidates(solve) if ambiguous else (),
        not_a_measurement=tuple(_why_not(solve)),
        start=solve.start,
        unbalance=summary,
    )


STATIC_G_MM = 1e6  # kg m -> g mm
COUPLE_G_MM2 = 1e9  # kg m^2 -> g mm^2
SEPARATION_CORRELATION = 0.9  # static and couple "not separated" above this


def _vector(xy: np.ndarray, cov: np.ndarray, unit: str, scale: float) -> dict:
    """A balancer's vector (x', y' components, SI times ``scale``) as magnitude and
    angle from x' toward y', with standard errors (linearised)."""
    x, y = (float(v) * scale for v in xy)
    c = cov * scale**2
    size = math.hypot(x, y)
    out = {"x": x, "y": y, "magnitude": size, "unit": unit, "angle_deg": None}
    sd = np.sqrt(np.clip(np.diag(c), 0.0, None))
    out.update(x_stderr=float(sd[0]), y_stderr=float(sd[1]))
    if size > 0:
        g = np.array([x, y]) / size
        h = np.array([-y, x]) / size**2
        out["magnitude_stderr"] = math.sqrt(max(float(g @ c @ g), 0.0))
        out["angle_deg"] = math.degrees(math.atan2(y, x))
        out["angle_stderr_deg"] = math.degrees(math.sqrt(max(float(h @ c @ h), 0.0)))
    else:
        out["magnitude_stderr"] = float(np.sqrt(max(np.trace(c) / 2.0, 0.0)))
        out["angle_stderr_deg"] = None
    return out


def unbalance_summary(solve: Solve, missile: Missile, track: Track) -> dict | None:
    """The unbalance in a balancing machine's units (ISO 21940 terms), or None for a
    balanced missile with the unbalance fixed.

    - ``static``: the static unbalance ``U_s = m e`` (g mm; ``m`` the mass at
      ignition, ``e`` the CG offset), as x', y' components and as magnitude and
      angle from x' toward y' (deg), with standard errors;
    - ``couple``: the couple unbalance ``U_c = (I_tc - I_r) sin(2t)/(2t) (t_y, -t_x)``
      (g mm^2; the inverse of the missile file's conversion), likewise;
    - ``separated``: whether the data tell them apart (their largest canonical
      correlation is below ``SEPARATION_CORRELATION``); when they do not, each alone
      is poorly determined, and ``equivalent_static`` is what the data determine:
      the static unbalance that alone acts as the estimated pair does, ``e - A t``
      with ``A = C_et C_tt^-1`` (the CG offset conditional on the tilt), in g mm and
      as a CG offset in the track's length unit, with its standard error.
    Components that were fixed have zero standard errors."""
    names = list(solve.names)
    free = [n for n in UNBALANCE if n in names]
    values = np.array([solve.values[n] for n in UNBALANCE])
    if not free and not np.any(values):
        return None
    mass, _, central, roll = missile.at_ignition()
    cov = np.zeros((4, 4))
    index = [names.index(n) if n in names else -1 for n in UNBALANCE]
    full = solve.uncertainty.covariance
    for i, a in enumerate(index):
        for j, b in enumerate(index):
            if a >= 0 and b >= 0:
                cov[i, j] = full[a, b]
    cov = np.where(np.isfinite(cov), cov, 0.0)
    tilt = math.hypot(values[2], values[3])
    factor = (central - roll) * (math.sin(2 * tilt) / (2 * tilt) if tilt > 0 else 1.0)
    to_couple = factor * np.array([[0.0, 1.0], [-1.0, 0.0]])  # (t_x, t_y) -> U_c
    c_ee, c_tt, c_et = cov[:2, :2], cov[2:, 2:], cov[:2, 2:]
    u_c = to_couple @ values[2:]
    out = {
        "static": _vector(mass * values[:2], mass**2 * c_ee, "g mm", STATIC_G_MM),
        "couple": _vector(u_c, to_couple @ c_tt @ to_couple.T, "g mm^2", COUPLE_G_MM2),
        "free": free,
        "separated": True,
        "canonical_correlation": None,
        "equivalent_static": None,
    }
    both = all(n in free for n in UNBALANCE)
    if both and np.all(np.diag(cov) > 0):
        ie = np.linalg.inv(c_ee)
        it = np.linalg.inv(c_tt)
        rho2 = np.linalg.eigvals(ie @ c_et @ it @ c_et.T).real
        rho = math.sqrt(min(max(float(np.max(rho2)), 0.0), 1.0))
        out["canonical_correlation"] = rho
        if rho >= SEPARATION_CORRELATION:
            gain = c_et @ it
            e_eq = values[:2] - gain @ values[2:]
            c_eq = c_ee - gain @ c_et.T
            eq = _vector(mass * e_eq, mass**2 * c_eq, "g mm", STATIC_G_MM)
            f = track.length_factor
            eq["cg_offset"] = [float(e_eq[0] / f), float(e_eq[1] / f)]
            eq["cg_offset_stderr"] = [float(math.sqrt(max(c_eq[k, k], 0.0)) / f) for k in (0, 1)]
            eq["cg_offset_unit"] = track.length_unit
            out["separated"] = False
            out["equivalent_static"] = eq
    return out


def _hull(ci: tuple[float, float], span: tuple[float, float]) -> tuple[float, float]:
    return (min(ci[0], span[0]), max(ci[1], span[1]))


# With the spin ambiguous, the intervals cover every candidate: alpha and spin over the
# confidence set, the phase (unrelated between spins) the whole circle.
_AMBIGUOUS = {
    "alpha": lambda ci, conf: _hull(ci, conf.alpha),
    "spin": lambda ci, conf: _hull(ci, conf.spin),
    "phase": lambda ci, conf: (-math.pi, math.pi),
}


def _candidates(solve: Solve) -> tuple[SpinCandidate, ...]:
    """The confidence set's candidates, the estimate's own basin (the one nearest its
    spin) given the estimate's values."""
    cands = list(solve.confidence.candidates)
    spin, alpha = solve.values["spin"], solve.values["alpha"]
    mine = min(range(len(cands)), key=lambda i: abs(cands[i].spin - spin))
    others = [c for i, c in enumerate(cands) if i != mine]
    return (SpinCandidate(spin, alpha, 0.0), *sorted(others, key=lambda c: c.delta_chi2))


def _level_text(th: dict) -> str:
    guess = f" (a thrust in {th['unit_mixup']}?)" if th.get("unit_mixup") else ""
    return (
        f"the load cell reads {th['level']:.3g} times the missile's thrust curve{guess}: "
        "check the thrust column's unit and the missile"
    )


def _why_not(solve: Solve) -> list[str]:
    """Why the values are not a measurement, each in words (empty when they are): the
    model does not describe the track (with what the residuals point to), the estimator
    did not converge, and the doubts."""
    out = []
    gof = solve.goodness
    if gof is not None and not gof.ok:
        out.append(
            "the model does not describe this track, so the values are not a measurement: "
            + "; ".join(gof.reasons)
            + (
                ". The residuals point to the cause: " + ", and ".join(solve.advice) + "."
                if solve.advice
                else ". The residuals point to no offset or ignition delay: check the "
                "missile (its mass properties and thrust curve), the units and the track."
            )
        )
    if not solve.converged:
        out.append(f"the estimator did not converge ({solve.message}), so the values are not "
                   "a measurement.")  # fmt: skip
    return out + _doubts(solve)


def _doubts(solve: Solve) -> list[str]:
    """Why the values are not a measurement, besides the goodness of fit."""
    out = [f"{d}, so the values are not a measurement." for d in solve.doubts]
    th = solve.thrust
    if th.get("source") == "measured" and not th["level_ok"] and not th["insisted"]:
        out.append(
            _level_text(th)
            + ", so the values are not a measurement (--thrust measured takes it as it is)."
        )
    return out


def _warnings(
    solve: Solve,
    estimates: dict[str, Estimate],
    names: list[str],
    track: Track,
    law: str,
    summary: dict | None = None,
) -> list[str]:
    out: list[str] = list(_why_not(solve))
    unc, det, values, th = solve.uncertainty, solve.detection, solve.values, solve.thrust
    if th.get("source") == "measured" and not th["shape_ok"]:
        out.append(
            f"the load cell is not the missile's thrust curve scaled and stretched (rms misfit "
            f"{force_in_log_unit(th, th['curve_rms_n'])} against its noise "
            f"{force_in_log_unit(th, th['load_cell_sigma_n'])}, "
            f"p = {th['shape_p']:.2g}): the thrust driving the model is approximate; check the "
            "missile's thrust table."
        )
    if th.get("source") == "measured" and not th["level_ok"] and th["insisted"]:
        out.append(_level_text(th) + "; taken as measured, as --thrust measured insists.")
    if det is not None:
        if det.threshold is None:
            out.append(f"alpha cannot be determined: {det.method}.")
        elif not det.detected:
            limit = det.alpha_upper95
            text = (
                f"no malalignment detected (p = {det.p_value:.2g} over the search): "
                f"alpha < {limit * 1e3:.3g} mrad (95% upper limit)" if limit is not None
                else f"no malalignment detected (p = {det.p_value:.2g} over the search)"
            )  # fmt: skip
            thrust_only = [n for n in THRUST_ONLY if n in names]
            if thrust_only:
                text += f", so {', '.join(thrust_only)} cannot be determined"
            if "spin" in names:
                text += "; a known spin (--fix spin or --spin-range) gives a tighter limit"
            out.append(text + ".")
    conf = solve.confidence
    if conf is not None and conf.ambiguous:
        listed = ", ".join(
            f"{c.spin:.4g} rev/s (alpha {c.alpha * 1e3:.3g} mrad, delta chi-square "
            f"{c.delta_chi2:.3g})"
            for c in _candidates(solve)
        )
        out.append(
            f"the spin is ambiguous: {len(conf.candidates)} spins fit within the detection's "
            f"threshold (chi-square {conf.threshold:.3g}): {listed}; the intervals of alpha, "
            "phase and spin cover them all. A known spin (--fix spin, or the stand's "
            "--spin-range) resolves it."
        )
    for name in unc.no_effect:
        if name != "alpha" or det is None:
            out.append(f"{name} has no visible effect on this track; fix it.")
    if summary is not None and not summary["separated"]:
        eq = summary["equivalent_static"]
        offset = ", ".join(f"{v:.3g}" for v in eq["cg_offset"])
        out.append(
            "the static and the couple unbalance are not separated by these data (canonical "
            f"correlation {summary['canonical_correlation']:.3f}: at a constant spin both act "
            "as body-fixed torques), so each alone is poorly determined; the data determine "
            f"their combination, the equivalent static unbalance {eq['magnitude']:.4g} +/- "
            f"{eq['magnitude_stderr']:.2g} g mm at {eq['angle_deg']:.1f} deg (a CG offset of "
            f"({offset}) {eq['cg_offset_unit']} with no tilt). This is information, not a "
            "failure: alpha is determined. A known couple unbalance (a balancing machine's, in "
            "the missile file's [unbalance]) gives the static one, and the other way round."
        )
    for group in unc.confounded:
        if set(group) <= set(UNBALANCE):
            continue  # said above, as the combination the data determine
        text = (
            f"{' and '.join(group)} are determined only in combination (their correlation is "
            "1 to within the noise); fix all but one of them to estimate the rest."
        )
        if set(group) == {"alpha", "thrust_scale"} and solve.jacobian is not None:
            # Small angles: M ~ L s T alpha_eff, with alpha_eff = alpha (constant law) or
            # alpha s T / T_ref (proportional law): the track fixes alpha s^m.
            se = _conditional_stderr(solve.jacobian, names, unc.sigma, "alpha", {"thrust_scale"})
            power = 2 if law == "proportional" else 1
            scale = values["thrust_scale"] ** power
            combo = "alpha * thrust_scale" + ("^2" if power == 2 else "")
            text += (
                f" The data determine {combo} = {values['alpha'] * scale:.6g} "
                f"+/- {se * scale:.2g} rad."
            )
        out.append(text)
    if values["alpha"] < 0:
        out.append(
            "alpha < 0 with the phase fixed: the malalignment points opposite "
            "to the fixed phase (phase + pi)."
        )
    out.extend(solve.notes)
    if track.n_dropouts:
        out.append(f"{track.n_dropouts} dropout rows were skipped.")
    return out
