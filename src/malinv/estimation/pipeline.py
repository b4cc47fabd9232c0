"""The pipeline both estimators share: a track made ready, an estimate made a result.

:func:`prepare` reads and checks a track or log, resolves its missile, thrust,
ignition, spin range and parameters, and sets up the :class:`~.problem.TrackProblem`
and its :class:`~.search.Search`. An estimator (the fit, the filter) then finds its
estimate and hands it to :func:`finish`, which adds the load cell's noise to the
covariance, runs the calibrated detection and the identifiability checks, and builds
the :class:`~.result.FitResult`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..dynamics.integrator import StepControl
from ..dynamics.missile import Missile, load_missile
from ..dynamics.simulation import Setup
from ..errors import InputError
from ..io.track import Track, read_track
from ..parameters import MAX_ALPHA_RAD, THRUST_ONLY
from . import detection as det
from . import logs
from .goodness import Goodness
from .problem import TrackProblem, check_clock, check_spin_range, resolve_parameters
from .result import FitResult, Solve, build_result
from .search import Search
from .uncertainty import Uncertainty, noise_from_differences


@dataclass
class Prepared:
    """A track made ready for an estimator (see :func:`prepare`).

    Attributes
    ----------
    track, missile, nominal
        The track, the missile that drives the model (with a log's measured thrust)
        and the one named.
    curve
        The load cell's fitted curve, or None (the nominal thrust).
    problem, search
        The residuals and the search over them (its scans, its detection statistics).
    f_scale, stated_noise
        The robust losses' scale and the camera noise the user stated (m, or None).
    units
        The model's arithmetic.
    sigma_d
        The camera noise estimated from the track's differences, m.
    thrust
        The thrust mode asked for (``auto``, ``measured``, ``nominal``).
    doubts
        What in the log makes any estimate from it not a measurement (a tachometer
        in the wrong unit).
    """

    track: Track
    missile: Missile
    nominal: Missile
    curve: logs.CurveFit | None
    problem: TrackProblem
    search: Search
    f_scale: float
    stated_noise: float | None
    units: str
    sigma_d: float
    thrust: str = "auto"
    doubts: tuple[str, ...] = ()


def prepare(
    track: Track | str | Path,
    missile: Missile | str | None,
    free: tuple[str, ...] | list[str],
    fixed: dict[str, float] | None,
    units: str,
    inertia_rate_terms: bool,
    noise: float | None,
    spin_range: tuple[float, float] | None,
    thrust: str,
    control: StepControl,
) -> Prepared:
    """Read and check a track or log, resolve its missile, thrust, ignition, spin range
    and parameters, and set up the residuals and the search (arguments as for
    :func:`malinv.fit`)."""
    tr = track if isinstance(track, Track) else read_track(track)
    m = load_missile(logs.log_missile(tr, missile))
    free_names, values = resolve_parameters(tr, free, fixed)
    trigger = logs.log_ignition(tr)
    if (
        trigger is not None
        and "ignition_time" not in free_names
        and "ignition_time" not in (fixed or {})
    ):
        values["ignition_time"] = trigger
    curve = None
    nominal = m
    if logs.uses_measured(tr, thrust):
        if "ignition_time" in free_names:
            raise InputError(
                "fit", "free", "the measured thrust gives the ignition time: it cannot be free "
                "(use thrust='nominal' to fit it)",
            )  # fmt: skip
        known = trigger is not None or "ignition_time" in (fixed or {})
        start = values["ignition_time"] if known else None
        curve = logs.fit_curve(tr.channels["thrust"], m, start, tr.source)
        m = curve.missile(m)
        values["ignition_time"] = curve.onset
    logs.check_channels(tr, nominal, values["ignition_time"])
    if noise is not None and not (math.isfinite(float(noise)) and float(noise) > 0):
        raise InputError("fit", "noise", f"must be a positive number, got {noise!r}")
    stated_noise = None if noise is None else float(noise) * tr.length_factor
    spins = check_spin_range(spin_range)
    doubts = tuple(d for d in [logs.spin_mixup(tr)] if d)
    if spin_range is None and not doubts:
        spins = logs.spin_range_from(tr, spins)
    if "spin" not in free_names and not spins[0] <= values["spin"] <= spins[1]:
        spins = (min(spins[0], values["spin"]), max(spins[1], values["spin"]))
    check_clock(tr, m, values["ignition_time"], "ignition_time" in free_names)
    setup = Setup(m, units, inertia_rate_terms)
    problem = TrackProblem(setup, tr.t, tr.x, tr.y, free_names, values, control)

    sigma_d = noise_from_differences(np.stack([tr.x, tr.y], axis=1))
    f_scale = 2.0 * max(sigma_d, 1e-12)
    s = Search(problem, m, sigma_d, spins, stated_noise, tr.length_factor, tr.length_unit)
    return Prepared(
        tr, m, nominal, curve, problem, s, f_scale, stated_noise, units, sigma_d, thrust, doubts
    )


@dataclass(frozen=True)
class Outcome:
    """What an estimator found, for :func:`finish` (SI units).

    Attributes
    ----------
    values
        Every parameter's value (canonical: alpha >= 0, phase in (-pi, pi]).
    uncertainty
        :class:`~.uncertainty.Uncertainty` of the free parameters.
    residual, jacobian
        Model minus measured (m) at ``values``, and its Jacobian in the free
        parameters.
    goodness
        The goodness of fit at ``values``.
    converged, message
        The estimator's status, in its own words.
    estimator
        ``"least_squares"`` or ``"ukf"``.
    n_starts, n_evaluations
        Local fits (or filter passes) made, and model integrations (or filter steps).
    loss, hac
        The loss function, and whether Newey-West intervals were computed.
    """

    values: dict[str, float]
    uncertainty: Uncertainty
    residual: np.ndarray
    jacobian: np.ndarray
    goodness: Goodness
    converged: bool
    message: str
    estimator: str
    n_starts: int
    n_evaluations: int
    loss: str = "linear"
    hac: bool = True


def finish(prep: Prepared, outcome: Outcome, started: float) -> FitResult:
    """The verdicts and the result of an estimate (the fit's or the filter's): the load
    cell's noise added to the covariance, detection, identifiability; ``started`` is
    the estimator's ``time.perf_counter()`` at its start."""
    o = outcome
    values_hat, unc, residual, jac = o.values, o.uncertainty, o.residual, o.jacobian
    problem, s, curve = prep.problem, prep.search, prep.curve
    free_names = list(problem.free)
    statistic = _likelihood_ratio(problem, residual)
    thrust_info: dict = {"source": "nominal"}
    if curve is not None:
        thrust_info = {
            "source": "measured",
            "level": curve.level,
            "stretch": curve.stretch,
            "onset_s": curve.onset,
            "load_cell_sigma_n": curve.noise,
            "load_cell_offset_sigma_n": curve.noise_offset,
            "load_cell_fraction": curve.noise_fraction,
            "curve_rms_n": curve.rms,
            "shape_p": curve.shape_p,
            "shape_ok": curve.shape_ok,
            "level_ok": curve.level_ok,
            "unit_mixup": curve.unit_mixup(),
            "insisted": prep.thrust == "measured",
        }
        extra = _thrust_covariance(problem, values_hat, prep.nominal, curve, jac)
        unc = replace(
            unc,
            covariance=unc.covariance + extra,
            covariance_hac=None if unc.covariance_hac is None else unc.covariance_hac + extra,
        )
    no_alpha_info = "alpha" in unc.no_effect
    rss0, p0 = problem.null_rss()
    sigma0 = math.sqrt(rss0 / max(2 * problem.n - p0, 1))
    detection = _detection(s, statistic, no_alpha_info, sigma0)
    not_determined = set(unc.no_effect)
    for group in unc.confounded:
        not_determined.update(group)
    if detection is not None and not detection.detected:
        not_determined.update(n for n in THRUST_ONLY if n in free_names)
    if "alpha" in free_names and no_alpha_info:
        not_determined.add("alpha")
    solve = Solve(
        names=tuple(free_names),
        values=values_hat,
        uncertainty=unc,
        residual=residual,
        jacobian=jac,
        converged=o.converged,
        message=o.message,
        n_evaluations=o.n_evaluations,
        n_starts=o.n_starts,
        not_determined=frozenset(not_determined),
        detection=detection,
        goodness=o.goodness,
        estimator=o.estimator,
        seconds=time.perf_counter() - started,
        thrust=thrust_info,
        doubts=prep.doubts,
    )
    return build_result(
        solve, prep.track, prep.missile, o.loss, prep.units, o.hac, prep.stated_noise
    )


def _likelihood_ratio(problem: TrackProblem, residual: np.ndarray) -> float:
    """The deviance ``N ln(RSS_0 / RSS_1)`` against no malalignment (chi-square
    distributed at a known spin under the null; ``(RSS_0 - RSS_1) / sigma^2`` for a
    weak signal)."""
    rss0, _ = problem.null_rss()
    rss1 = max(float(residual @ residual), 1e-300)
    return max(2 * problem.n * math.log(max(rss0, 1e-300) / rss1), 0.0)


def _detection(
    s: Search, statistic: float, no_alpha_info: bool, sigma0: float
) -> det.Detection | None:
    problem = s.problem
    if "alpha" not in problem.free:
        return None
    if no_alpha_info:
        return det.no_information("the track holds no information on alpha (no thrust moment "
                                  "acts during it)")  # fmt: skip
    k = 2 if "phase" in problem.free else 1
    ranges = []
    if "spin" in problem.free:
        ranges.append(f"spin {s.spin_range[0]:g} to {s.spin_range[1]:g} rev/s")
    if s.ignition_free:
        times = s.field_scanner.ignition_times if s.field is not None else s.ignitions
        ranges.append(f"ignition {times[0]:.4g} to {times[-1]:.4g} s")
    where = ", ".join(ranges) if ranges else "known spin and ignition"
    if s.field is None:
        # Strong signal: bound the search's metric by 2 pi (track duration) per rev/s.
        span = s.spin_range[1] - s.spin_range[0] if "spin" in problem.free else 0.0
        length = span * 2.0 * math.pi * float(np.ptp(problem.t))
        method = f"likelihood ratio, chi-square({k}) field over {where} (metric bounded)"
        return det.detect(statistic, k, length, 0.0, None, method)
    f = s.field
    q = f.projection / max(sigma0, 1e-300)
    scale = sigma0 * s.field_scanner.base_alpha

    def upper() -> float:
        limit = det.alpha_upper_limit(q.real if k == 1 else np.abs(q), f.norm, scale, k)
        return min(limit, MAX_ALPHA_RAD)

    grid_statistic = float(np.max(np.abs(q) ** 2 if k == 2 else q.real**2))
    if f.basis is not None:
        method = (
            f"likelihood ratio, maximum over {where}; null distribution by Monte Carlo "
            f"over the scan's templates (rank {f.basis.shape[1]})"
        )
        return det.calibrated(grid_statistic, k, f.basis, upper, method)
    length, area = det.metric_extent(f.overlap_spin, f.overlap_ignition, f.overlap_diagonal)
    method = f"likelihood ratio, chi-square({k}) field over {where} (Euler characteristic)"
    found = det.detect(grid_statistic, k, length, area, None, method)
    if found.detected:
        return found
    return det.detect(grid_statistic, k, length, area, upper(), method)


def _thrust_covariance(
    problem: TrackProblem,
    values: dict[str, float],
    nominal: Missile,
    curve: logs.CurveFit,
    jacobian: np.ndarray,
) -> np.ndarray:
    """The load cell's noise in the estimate (linearised): the thrust curve's covariance
    ``C`` propagated as ``G C G^T``, ``G = -J^+ J_curve``, with ``J_curve`` the track
    residuals' central differences in the curve's parameters (one standard deviation
    each)."""
    x = problem.vector(values)
    centre = curve.vector()
    columns = []
    for i, sd in enumerate(np.sqrt(np.diag(curve.covariance))):
        if not sd > 0:
            columns.append(np.zeros(len(jacobian)))
            continue
        sides = []
        for sign in (1.0, -1.0):
            shifted = centre.copy()
            shifted[i] += sign * sd
            trial = TrackProblem.sharing(problem, problem.control)
            trial.setup = Setup(
                curve.missile(nominal, shifted),
                problem.setup.units,
                problem.setup.inertia_rate_terms,
            )
            onset = float(shifted[2]) if len(shifted) > 2 else curve.onset
            trial.values = dict(problem.values, ignition_time=onset)
            sides.append(trial.residual(x))
        columns.append((sides[0] - sides[1]) / (2 * sd))
    gain = -np.linalg.pinv(jacobian) @ np.stack(columns, axis=1)
    return gain @ curve.covariance @ gain.T
