"""Estimate the malalignment from a nozzle track: nonlinear least squares, no guess needed.

The fit (``docs/fitting.md`` tells it with pictures) runs on the shared estimation
layer:

1. **Prepare** the track (:func:`malinv.estimation.pipeline.prepare`).
2. **Search in stages** (:class:`malinv.estimation.search.Search`): the template scan
   proposes starting points, around zero and the strongest spectral line first.
3. **Local fits**: Levenberg-Marquardt with the exact Jacobian
   (:mod:`malinv.estimation.lsq`) on the full track from the best basins, first at the
   scan's coarser accuracy, then the best polished at full accuracy.
4. **Trust, or search further**: when the best fit does not describe the track, or
   could be in a wrong basin of the spin without it showing
   (:meth:`~malinv.estimation.search.Search.trusted`), the next stage: the other
   spectral lines, then the whole spin range on the full track.
5. **Start model**: with unbalance, the estimate polished under each start model,
   the one of the largest marginal likelihood kept
   (:meth:`~malinv.estimation.search.Search.choose_start`), and the spread of the
   starts' estimates added to its covariance.
6. **Finish** (:func:`malinv.estimation.pipeline.finish`): the uncertainty, the
   calibrated detection, identifiability, the result.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .. import limits
from .._threads import one_thread
from ..dynamics.integrator import StepControl
from ..dynamics.missile import Missile, load_missile
from ..dynamics.simulation import Setup
from ..errors import InputError
from ..io.columns import ColumnMap
from ..io.track import Track
from ..parameters import DEFAULT_FREE, MAX_SPIN_REV_S, canonical, wrap_phase
from . import lsq
from .pipeline import Outcome, check_span, check_track, finish, prepare
from .problem import TrackProblem, resolve_parameters
from .result import FitResult
from .uncertainty import Uncertainty, analyse, noise_from_differences, start_choice_covariance

if TYPE_CHECKING:
    import pandas

LOSSES = lsq.LOSSES


@dataclass
class FitOptions:
    """Options of :func:`fit` that rarely need changing.

    Attributes
    ----------
    hac
        Also compute intervals corrected for correlated residuals (Newey-West).
    control
        Step control of the integrator (default: the model's choice).
    exhaustive
        Always scan the whole spin range (the search does when it must).
    """

    hac: bool = True
    control: StepControl | None = None
    exhaustive: bool = False


@one_thread
def local_fit(
    track: Track,
    start: dict[str, float],
    missile: Missile | str = "report-typical",
    free: tuple[str, ...] | list[str] = (),
    fixed: dict[str, float] | None = None,
    loss: str = "linear",
    units: str = "consistent",
    inertia_rate_terms: bool = False,
    control: StepControl | None = None,
    default_free: tuple[str, ...] = DEFAULT_FREE,
    caller: str = "local_fit",
) -> lsq.Solution:
    """A local least-squares fit from ``start`` (no search): what a fit started at a
    given point reaches. Arguments as for :func:`fit`; ``start`` gives values (SI,
    spin in rev/s) for the free parameters it names, the rest start at defaults;
    ``default_free`` is what is free without being named (as for
    :func:`~malinv.estimation.problem.resolve_parameters`); ``caller`` is named in
    errors (``"design"`` for its error budget).

    Returns the solver's :class:`~malinv.estimation.lsq.Solution` (its ``cost`` is half the sum
    of squared residuals in m^2).
    """
    track = check_track(track, caller)
    check_span(track)
    m = load_missile(missile)
    free_names, values = resolve_parameters(
        track, limits.names(free, caller, "free"), limits.fixed_values(fixed, caller, "fixed"),
        m.unbalance, default_free, caller,
    )  # fmt: skip
    start = limits.fixed_values(start, caller, "start")
    values.update({k: v for k, v in start.items() if k in free_names})
    setup = Setup(m, units, inertia_rate_terms)
    problem = TrackProblem(setup, track.t, track.x, track.y, free_names, values, control)
    sigma = noise_from_differences(np.stack([track.x, track.y], axis=1))
    lower, upper = problem.bounds((-MAX_SPIN_REV_S, MAX_SPIN_REV_S))
    return lsq.solve(
        problem.residual, problem.residual_and_jacobian, problem.vector(values), lower, upper,
        loss, 2.0 * max(sigma, 1e-12),
    )  # fmt: skip


@one_thread
def fit(
    track: Track | str | Path | pandas.DataFrame,
    missile: Missile | str | None = None,
    free: tuple[str, ...] | list[str] = (),
    fixed: dict[str, float] | None = None,
    loss: str = "linear",
    units: str = "consistent",
    inertia_rate_terms: bool = False,
    noise: float | None = None,
    spin_range: tuple[float, float] | None = None,
    thrust: str = "auto",
    options: FitOptions | None = None,
    *,
    columns: ColumnMap | Mapping[str, str] | str | None = None,
    length_unit: str | None = None,
    time_unit: str | None = None,
) -> FitResult:
    """Fit the forward model to a nozzle track or a test-stand log.

    Parameters
    ----------
    track
        A :class:`~malinv.io.track.Track`, the path of a track or log (CSV or TDMS;
        ``-`` for standard input), or a pandas DataFrame with columns named as a
        CSV's (``t [s]``, ``x [mm]``, ...).
    missile
        Missile (or bundled name / TOML path) that was fired; default: the log's
        ``# missile:`` line, else ``report-typical``.
    free
        Parameters to estimate besides the defaults (alpha, phase, spin and the
        unbalance: ``cg_offset_x``, ``cg_offset_y``, ``tilt_x``, ``tilt_y``):
        ``ignition_time``, ``offset`` (both ``offset_x`` and ``offset_y``),
        ``thrust_scale``, and a kind of unbalance the missile file gives (known, so
        fixed unless named here; ``unbalance`` names all four).
    fixed
        Parameters held at a value (removed from the free set), e.g.
        ``{"spin": 5.0}``; ``{"unbalance": 0}`` is a balanced missile. Units: rad,
        rev/s, s, the track's length unit, 1.
    loss
        ``"linear"`` (least squares, the default: maximum likelihood for Gaussian
        noise, with the intervals that go with it), ``"soft_l1"`` or ``"huber"``
        (robust against camera glitches; their scale is set from the noise level).
    units
        ``"consistent"`` or ``"report"`` model arithmetic.
    inertia_rate_terms
        Include the report's dI/dt terms.
    noise
        The camera's noise sigma, in the track's length unit, if known: the fit then
        warns when the residuals are much larger.
    spin_range
        (low, high) rev/s to search; default +-50 rev/s, or around a log's
        tachometer. A narrower range (the stand's set spin) makes detection more
        sensitive and the upper limit tighter.
    thrust
        ``"auto"`` (the log's thrust column when it has one), ``"measured"`` or
        ``"nominal"`` (the missile's curve): see :mod:`malinv.estimation.logs`. With the measured
        thrust the ignition time is the log's trigger or the measured onset (not
        free), and the load cell's noise is added to the covariance.
    options
        :class:`FitOptions`.
    columns
        For a file or DataFrame whose columns have other names: which is which, e.g.
        ``{"t": "Time", "x": "Point 1 X [mm]", "y": "Point 1 Y [mm]"}`` (see
        :class:`~malinv.io.columns.ColumnMap`).
    length_unit, time_unit
        The unit of x and y, and of t, where the file or DataFrame gives none
        (defaults in and s). Not to be confused with ``units``, the model's
        arithmetic.

    Returns
    -------
    FitResult
        See :class:`malinv.estimation.result.FitResult`.

    Raises
    ------
    InputError
        Unknown parameter names, a bad loss or value, or a bad track.
    ComputationError
        If no start gives a finite fit.
    """
    started = time.perf_counter()
    if options is not None and not isinstance(options, FitOptions):
        raise InputError("fit", "options", f"expected FitOptions, got {options!r:.40}")
    opts = options or FitOptions()
    limits.flag(opts.hac, "fit", "options.hac")
    limits.flag(opts.exhaustive, "fit", "options.exhaustive")
    limits.choice(loss, LOSSES, "fit", "loss")
    prep = prepare(
        track, missile, free, fixed, units, inertia_rate_terms, noise, spin_range, thrust,
        opts.control, columns, length_unit, time_unit,
    )  # fmt: skip
    n = len(prep.track.t)
    limits.announce(limits.work_seconds("fit", n), f"fit of {prep.track.source} ({n} samples)")
    problem, s = prep.problem, prep.search
    sol, fit_ok, n_starts = s.solve(loss, prep.f_scale, opts.exhaustive)
    chosen = s.choose_start(sol, loss, prep.f_scale)
    if chosen is not sol:
        sol, fit_ok = chosen, s.verdict(chosen.residual, chosen.x)
    start_warning = s.before_ignition(sol.residual, problem.full(sol.x)["ignition_time"])
    if start_warning:
        prep = replace(prep, notes=(*prep.notes, start_warning))
    values_hat = canonical(problem.full(sol.x), "phase" in problem.free)
    residual, jac = sol.residual, sol.jacobian
    if values_hat["alpha"] != problem.full(sol.x)["alpha"]:
        # The Jacobian at the canonical point (alpha >= 0) for the covariance.
        residual, jac = problem.residual_and_jacobian(problem.vector(values_hat))
    scale = max(float(np.max(np.abs(problem.data))), float(np.max(np.abs(residual))), 1e-9)
    unc = analyse(problem.free, jac, residual, problem.n, loss, prep.f_scale, opts.hac, scale)
    unc = _with_start_choice(unc, problem, s.start_fits, values_hat)
    outcome = Outcome(
        values_hat, unc, residual, jac, fit_ok, sol.converged, sol.message, "least_squares",
        n_starts, problem.n_residual + problem.n_jacobian, loss, opts.hac,
    )  # fmt: skip
    return finish(prep, outcome, started)


def _with_start_choice(
    unc: Uncertainty,
    problem: TrackProblem,
    fits: dict[str, tuple[np.ndarray, float]],
    values: dict[str, float],
) -> Uncertainty:
    """``unc`` with the choice of the start model in its covariances
    (:func:`~malinv.estimation.uncertainty.start_choice_covariance`), from the starts
    :meth:`~malinv.estimation.search.Search.choose_start` compared (``fits``: each
    one's free parameters and score) about the chosen estimate ``values``
    (canonical). Unchanged when no start was compared."""
    if len(fits) < 2:
        return unc
    phase_free = "phase" in problem.free
    chosen = problem.vector(values)
    deviations, scores = [], []
    for x, score in fits.values():
        d = problem.vector(canonical(problem.full(x), phase_free)) - chosen
        if phase_free:
            k = problem.free.index("phase")
            d[k] = wrap_phase(d[k])
        deviations.append(d)
        scores.append(score)
    extra = start_choice_covariance(np.array(deviations), np.array(scores))
    hac = None if unc.covariance_hac is None else unc.covariance_hac + extra
    return replace(unc, covariance=unc.covariance + extra, covariance_hac=hac)
