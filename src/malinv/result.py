"""The result of a fit: a documented bag of fields, a stable repr, ``to_dict()``.

Text reports live in :mod:`malinv.report`, figures in :mod:`malinv.plots`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .missile import Missile
from .parameters import PARAMETERS, unit_of
from .report import fit_report
from .track import Track
from .uncertainty import Uncertainty, analyse, gauss_newton_decrement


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
        Standard error and 95% interval (None if fixed or not identifiable).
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


@dataclass(frozen=True, repr=False)
class FitResult:
    """A fitted track.

    Attributes
    ----------
    parameters
        Every model parameter, by name (alpha, phase, spin, ignition_time, offset_x,
        offset_y, thrust_scale), as :class:`Estimate`.
    correlation
        Correlation matrix of the free, identifiable parameters; ``names`` orders it.
    names
        The free parameters, in solver order.
    noise_sigma
        Noise standard deviation estimated from the residuals, track length unit.
    length_unit
        The track's length unit.
    n_samples, n_dropouts
        Samples used, and rows skipped as dropouts.
    converged
        Whether the solver met its tolerances, or a Gauss-Newton step would lower
        the residual sum of squares by less than 1e-4 sigma^2 (the fit sits at the
        optimum, if need be anywhere along a flat valley of confounded parameters).
    missile
        Missile name.
    loss, units
        Loss function and model arithmetic used.
    rms_residual
        Root-mean-square residual, track length unit.
    dof
        Residual degrees of freedom (2 n - number of free parameters).
    n_evaluations
        Model integrations (with sensitivities) in the final fit.
    n_starts
        Local fits started by the global search.
    hac_bandwidth
        Lags of the Newey-West correction (None if not computed).
    warnings
        Plain-language caveats (unidentifiable parameters, poor fit, ...).
    t, x, y, x_fit, y_fit
        Sample times (s), measured and fitted nozzle positions (track length unit).
    message
        The solver's message.
    """

    parameters: dict[str, Estimate]
    correlation: np.ndarray
    names: tuple[str, ...]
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

    def __repr__(self) -> str:
        parts = []
        for name in PARAMETERS:
            est = self.parameters[name]
            if est.free:
                se = f" +/- {est.stderr:.3g}" if est.stderr is not None else " (not identifiable)"
                parts.append(f"{name}={est.value:.6g}{se}")
        return (
            f"FitResult({', '.join(parts)}, noise_sigma={self.noise_sigma:.3g} "
            f"{self.length_unit}, n_samples={self.n_samples}, converged={self.converged})"
        )

    @property
    def residual_x(self) -> np.ndarray:
        """Measured minus fitted x, track length unit."""
        return self.x - self.x_fit

    @property
    def residual_y(self) -> np.ndarray:
        """Measured minus fitted y, track length unit."""
        return self.y - self.y_fit

    def value(self, name: str) -> float:
        """Estimated (or fixed) value of parameter ``name``."""
        return self.parameters[name].value

    def to_dict(self) -> dict:
        """The JSON object of CONVENTIONS.md (plus extra keys)."""
        names = [n for n in self.names if self.parameters[n].identifiable]
        index = [self.names.index(n) for n in names]
        corr = self.correlation[np.ix_(index, index)] if names else np.zeros((0, 0))
        return {
            "parameters": {name: self.parameters[name].to_dict() for name in PARAMETERS},
            "noise_sigma": {"value": self.noise_sigma, "unit": self.length_unit},
            "n_samples": self.n_samples,
            "n_dropouts": self.n_dropouts,
            "converged": self.converged,
            "missile": self.missile,
            "track": self.source,
            "loss": self.loss,
            "units": self.units,
            "rms_residual": {"value": self.rms_residual, "unit": self.length_unit},
            "dof": self.dof,
            "correlation": {"names": names, "matrix": np.round(corr, 6).tolist()},
            "hac_bandwidth": self.hac_bandwidth,
            "n_evaluations": self.n_evaluations,
            "n_starts": self.n_starts,
            "warnings": list(self.warnings),
        }

    def report(self, correlation_threshold: float = 0.5) -> str:
        """A plain-text report (see :func:`malinv.report.fit_report`)."""
        return fit_report(self, correlation_threshold)

    def plot(self, path: str | Path) -> Path:
        """Write a figure of the fit to ``path`` (PNG); see :func:`malinv.plots.plot_fit`."""
        from .plots import plot_fit

        return plot_fit(self, path)


def _interval(value: float, se: float, q: float, name: str) -> tuple[float, float]:
    lo, hi = value - q * se, value + q * se
    if name == "alpha":
        lo = max(lo, 0.0)  # alpha >= 0 by convention
    return (lo, hi)


def build_result(
    problem,
    solution,
    values: dict[str, float],
    track: Track,
    missile: Missile,
    loss: str,
    hac: bool,
    n_starts: int,
    units: str,
) -> FitResult:
    """Assemble a :class:`FitResult` from the solver's output (internal)."""
    names = list(problem.free)
    residual, jac = problem.evaluate(np.array([values[n] for n in names]))
    n = len(problem.t)
    unc: Uncertainty = analyse(names, values, jac, residual, n, loss != "linear", hac)
    factor = track.length_factor
    se = unc.stderr()
    se_hac = unc.stderr(hac=True) if hac else None
    q = unc.t_quantile
    estimates: dict[str, Estimate] = {}
    for name in PARAMETERS:
        scale = 1.0 / factor if name.startswith("offset") else 1.0
        value = values[name] * scale
        unit = unit_of(name, track.length_unit)
        if name not in names:
            estimates[name] = Estimate(name, value, unit, free=False, identifiable=None)
            continue
        k = names.index(name)
        ok = unc.identifiable[name] and math.isfinite(se[k])
        if not ok:
            estimates[name] = Estimate(name, value, unit, free=True, identifiable=False)
            continue
        s = float(se[k] * scale)
        s_hac = float(se_hac[k] * scale) if se_hac is not None else None
        estimates[name] = Estimate(
            name,
            value,
            unit,
            free=True,
            identifiable=True,
            stderr=s,
            ci95=_interval(value, s, q, name),
            stderr_hac=s_hac,
            ci95_hac=_interval(value, s_hac, q, name) if s_hac is not None else None,
        )
    model_xy = residual + problem.data
    warnings = _warnings(estimates, unc, values, track, missile.law)
    rms = math.sqrt(float(residual @ residual) / len(residual)) / factor
    return FitResult(
        parameters=estimates,
        correlation=unc.correlation(),
        names=tuple(names),
        noise_sigma=unc.sigma / factor,
        length_unit=track.length_unit,
        n_samples=n,
        n_dropouts=track.n_dropouts,
        converged=bool(
            solution.status > 0 or gauss_newton_decrement(jac, residual) < 1e-4 * unc.sigma**2
        ),
        missile=missile.name,
        loss=loss,
        units=units,
        rms_residual=rms,
        dof=unc.dof,
        n_evaluations=int(solution.nfev),
        n_starts=n_starts,
        hac_bandwidth=unc.hac_bandwidth,
        warnings=tuple(warnings),
        t=problem.t.copy(),
        x=problem.data[:n] / factor,
        y=problem.data[n:] / factor,
        x_fit=model_xy[:n] / factor,
        y_fit=model_xy[n:] / factor,
        source=track.source,
        message=str(solution.message),
    )


def _warnings(
    estimates: dict[str, Estimate], unc: Uncertainty, values: dict, track: Track, law: str
) -> list[str]:
    out: list[str] = []
    alpha = estimates["alpha"]
    weak = [n for n, e in estimates.items() if e.free and e.identifiable is False]
    for group in unc.confounded:
        if len(group) == 1:
            out.append(f"{group[0]} has no visible effect on this track; fix it.")
            continue
        text = (
            f"{' and '.join(group)} are determined only in combination (their correlation is "
            "1 to within the noise); fix all but one of them to estimate the rest."
        )
        if set(group) == {"alpha", "thrust_scale"} and unc.alpha_stderr_conditional:
            # Small angles: M ~ L s T alpha_eff, with alpha_eff = alpha (constant law) or
            # alpha s T / T_ref (proportional law): the track fixes alpha s^m.
            power = 2 if law == "proportional" else 1
            scale = values["thrust_scale"] ** power
            combo = "alpha * thrust_scale" + ("^2" if power == 2 else "")
            text += (
                f" The data determine {combo} = {values['alpha'] * scale:.6g} "
                f"+/- {unc.alpha_stderr_conditional * scale:.2g} rad."
            )
        out.append(text)
    thrust_only = [n for n in weak if not any(n in g for g in unc.confounded)]
    if thrust_only and alpha.free:
        out.append(
            f"The track shows no malalignment response distinguishable from noise "
            f"(alpha is consistent with 0), so {', '.join(thrust_only)} cannot be determined."
        )
    if values["alpha"] < 0:
        out.append(
            "alpha < 0 with the phase fixed: the malalignment points opposite "
            "to the fixed phase (phase + pi)."
        )
    if track.n_dropouts:
        out.append(f"{track.n_dropouts} dropout rows were skipped.")
    return out
