"""``malinv.filter``: replay a track or test-stand log through the unscented Kalman
filter.

The filter (:mod:`malinv.estimation.ukf`) estimates the same parameters as the fit, sample by
sample. Its start comes from the data, never from the user:

1. The fit's fast scan around the track's spectral lines (narrowed by a tachometer;
   the trigger sets the ignition time) proposes starts: spin, and alpha and phase from
   the scan's linear templates.
2. A first pass, on every other sample, under wide priors: spin +-max(0.1 rev/s,
   0.5%) (three steps of the scan's grid), alpha 10 mrad in each of alpha cos phase
   and alpha sin phase, ignition 3 ms, thrust scale 0.1, offsets 1 cm, and for a free
   unbalance 0.02 in of CG offset and 0.2 mrad of tilt about the missile file's
   ``[unbalance]`` (the one prior the final estimate keeps). The next
   start (then those of a scan of the whole spin range) only if its mean NIS is above
   the 95% band of a consistent filter; a first pass that followed the log but not
   from its start is run again from its own end (at most three times).
3. A second pass, re-centred on the first: its prior is ``RECENTRE`` (3) first-pass
   standard deviations. Wide priors cost accuracy (the sigma points sample the
   nozzle's path over a wide spread of spins, so the statistical linearisation loses
   information); a prior three first-pass deviations wide is narrow enough for the
   filter to be linear over it. That prior came from the same data, so its
   information is removed from the final estimate (information form, exact for a
   linear model): the second pass reaches the batch fit's estimate and its
   uncertainty (``benchmarks/study_filter.py``).
4. The camera's noise is the stated one, else the track's difference estimate for
   the first pass and, for the second, the residuals' at the first pass's estimate,
   iterated (at most three second passes) until the pass assumes the noise its
   estimate leaves.

The result is a :class:`FilterResult`: a :class:`~malinv.estimation.result.FitResult` (the same
parameters, covariance, goodness of fit and detection, computed at the filter's final
estimate) with the histories of the final and first passes.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .. import limits
from .._threads import one_thread
from ..dynamics.integrator import StepControl
from ..dynamics.missile import Missile
from ..errors import ComputationError, IncompleteTrack, InputError
from ..io.columns import ColumnMap, as_column_map
from ..io.sources import is_stdin
from ..io.track import Track, read_track
from ..parameters import (
    BALANCED_FREE,
    MAX_CG_OFFSET_M,
    MAX_TILT_RAD,
    TWO_PI,
    canonical,
    is_length,
)
from ..presentation.reports import filter_report
from . import logs, lsq, ukf
from .pipeline import Outcome, Prepared, check_control, finish, prepare
from .result import FitResult
from .search import STAGES
from .uncertainty import analyse

if TYPE_CHECKING:
    import pandas

RECENTRE = 3.0
SPIN_PRIOR_REV_S = 0.1  # three steps of the scan's grid
SPIN_PRIOR_FRACTION = 0.005
ALPHA_PRIOR_RAD = 0.01
IGNITION_PRIOR_S = 0.003  # the scan's grid is 5 ms
SCALE_PRIOR = 0.1
OFFSET_PRIOR_M = 0.01
# The unbalance's prior (zero mean, or the missile file's [unbalance]): what a balancing
# machine leaves, widely: 0.02 in of CG offset and 0.2 mrad of principal-axis tilt. It
# stays in the final estimate (the only prior that does): where the track cannot tell
# static from dynamic unbalance apart, it holds the combination the data leave open.
CG_OFFSET_PRIOR_M = 0.02 * 0.0254
TILT_PRIOR_RAD = 2e-4
ATTITUDE_PRIOR_RAD = 1e-9  # the stand starts at rest: these are known
RATE_PRIOR_RAD_S = 1e-8
FIXED_PRIOR = 1e-9  # relative sd of a fixed parameter's state
SPIN_STATE_SLACK = 1e-7  # omega_z(0) about 2 pi spin, relative to the spin's sd
N_STARTS = 3
MAX_STARTS = limits.Range("starts", 1, 20, "1")
NOISE_ITERATIONS = 3  # second passes at most, until the noise they assume is the one left
NOISE_TOLERANCE = 0.02
MAX_REPEATS = 3  # first passes re-run from their own end while inconsistent
FIRST_PASS_STRIDE = 2  # the first pass only finds the neighbourhood: every other sample
TRUST_ITERATIONS = 6  # local-fit steps before a pass's estimate is judged again
NOISE_SLACK = 1.1  # the noise from a track's differences is within 10% of its residuals'
# The filter's integration: up to 0.3 rad of body turn a substep (the fit's 0.15 keeps a
# track within 1e-9 in; this keeps it within 2e-8 in, a millionth of a 0.02 in camera's
# noise, over the fit's bounds), so that a sample is one substep up to 48 rev/s at 1 kHz.
FILTER_CONTROL = StepControl(max_turn_rad=0.3)


@dataclass(frozen=True)
class FilterOptions:
    """How the filter runs.

    Attributes
    ----------
    passes
        1 (the first pass only) or 2 (re-centred, the default).
    starts
        Starts the first pass tries (the scan's best).
    recentre
        The second pass's prior, in first-pass standard deviations.
    tuning
        :class:`malinv.estimation.ukf.Tuning`: sigma-point spread and process-noise floor.
    implementation
        ``"compiled"`` (the driver's loop) or ``"filterpy"`` (stock filterpy, one
        model call per sigma point: the reference, 170-180 times slower on the
        bundled logs, ``benchmarks/bench_filter.py``).
    control
        The integrator's step control (``FILTER_CONTROL``: coarser than the fit's, and
        still a millionth of the camera noise).
    cg_offset_prior_m, tilt_prior_rad
        The prior standard deviations of the free unbalance (m of CG offset, rad of
        tilt), about the missile file's ``[unbalance]`` (zero when it has none).
    """

    passes: int = 2
    starts: int = N_STARTS
    recentre: float = RECENTRE
    tuning: ukf.Tuning = field(default_factory=ukf.Tuning)
    implementation: str = "compiled"
    control: StepControl = FILTER_CONTROL
    cg_offset_prior_m: float = CG_OFFSET_PRIOR_M
    tilt_prior_rad: float = TILT_PRIOR_RAD

    def unbalance_sd(self) -> dict[str, float]:
        """The unbalance's prior standard deviations by name (SI)."""
        cg, tilt = self.cg_offset_prior_m, self.tilt_prior_rad
        return {"cg_offset_x": cg, "cg_offset_y": cg, "tilt_x": tilt, "tilt_y": tilt}


@dataclass(frozen=True)
class FilterHistory:
    """The final pass, sample by sample.

    Attributes
    ----------
    t
        Sample times, s.
    values, sd
        Per free parameter, its estimate and standard deviation after each sample, in
        the result's units (rad, rev/s, s, the track's length unit, 1).
    innovation
        Measured minus predicted nozzle X, Y (n, 2), the track's length unit; NaN at
        dropouts.
    innovation_sd
        Their predicted standard deviations (n, 2).
    nis
        Normalised innovation squared (chi-square with 2 degrees of freedom when the
        filter is consistent); NaN at dropouts.
    """

    t: np.ndarray
    values: dict[str, np.ndarray]
    sd: dict[str, np.ndarray]
    innovation: np.ndarray
    innovation_sd: np.ndarray
    nis: np.ndarray


@dataclass(frozen=True, repr=False)
class FilterResult(FitResult):
    """A :class:`~malinv.estimation.result.FitResult` from the filter, with its history.

    Attributes
    ----------
    history
        :class:`FilterHistory` of the final pass.
    first_pass
        :class:`FilterHistory` of the first pass (from the scan's start, on every
        other sample), or None with one pass.
    mean_nis, nis_band
        The final pass's mean NIS and its 95% band for a consistent filter.
    pass_summaries
        Per pass: its start spin (rev/s), mean NIS, log-likelihood and estimates.
    """

    history: FilterHistory | None = field(default=None, repr=False)
    first_pass: FilterHistory | None = field(default=None, repr=False)
    mean_nis: float = math.nan
    nis_band: tuple[float, float] = (math.nan, math.nan)
    pass_summaries: tuple[dict, ...] = ()

    def to_dict(self) -> dict:
        out = super().to_dict()
        out["mean_nis"] = self.mean_nis
        out["nis_band95"] = list(self.nis_band)
        out["passes"] = [dict(p) for p in self.pass_summaries]
        return out

    def report(self, correlation_threshold: float = 0.5) -> str:
        """A plain-text report (:func:`malinv.presentation.reports.filter_report`)."""
        return filter_report(self, correlation_threshold)

    def plot(self, path: str | Path) -> Path:
        """Write the filter's figure to ``path`` (PNG, PDF or SVG by its extension):
        the track and the model at the final estimate, each free parameter's history
        and the innovations (:func:`malinv.presentation.plots.filter_figure`)."""
        from ..presentation.plots import filter_figure, save_figure

        return save_figure(filter_figure(self), path)


def format_history(result: FilterResult) -> str:
    """The history CSV text of a :class:`FilterResult`."""
    h = result.history
    names = [n for n in result.names if n in h.values]
    header = ["t [s]"]
    for name in names:
        unit = result.parameters[name].unit
        header += [f"{name} [{unit}]", f"{name}_sd [{unit}]"]
    header.append("nis")
    columns = [h.t]
    for name in names:
        columns += [h.values[name], h.sd[name]]
    columns.append(h.nis)
    lines = [",".join(header)]
    for row in np.column_stack(columns):
        cells = [f"{row[0]:.9f}"] + ["" if math.isnan(v) else f"{v:.10g}" for v in row[1:]]
        lines.append(",".join(cells))
    return "\n".join(lines) + "\n"


def nis_band(n_updates: int, dim: int = 2, level: float = 0.95) -> tuple[float, float]:
    """The ``level`` band of the mean NIS over ``n_updates`` updates of a consistent
    filter: chi-square(dim n) / n quantiles (Wilson-Hilferty)."""
    if n_updates < 1:
        return (math.nan, math.nan)
    k = dim * n_updates
    z = {0.95: 1.959963984540054, 0.99: 2.5758293035489004}[level]
    c = 2.0 / (9.0 * k)
    lo, hi = (k * (1 - c + s * z * math.sqrt(c)) ** 3 / n_updates for s in (-1.0, 1.0))
    return lo, hi


def _checked(options: object) -> FilterOptions:
    """The filter's options (default: :class:`FilterOptions`), every field checked."""
    if options is None:
        return FilterOptions()
    src = "filter"
    if not isinstance(options, FilterOptions):
        raise InputError(src, "options", f"expected FilterOptions, got {options!r:.40}")
    if options.passes not in (1, 2) or isinstance(options.passes, bool):
        raise InputError(src, "options.passes", f"expected 1 or 2, got {options.passes!r:.40}")
    limits.whole(options.starts, src, "options.starts", MAX_STARTS)
    limits.Range("recentring", 0.0, 100.0, "sd", lo_open=True).check(
        options.recentre, src, "options.recentre"
    )
    limits.choice(options.implementation, ("compiled", "filterpy"), src,
                  "options.implementation")  # fmt: skip
    tuning = options.tuning
    if not isinstance(tuning, ukf.Tuning):
        raise InputError(src, "options.tuning", f"expected a Tuning, got {tuning!r:.40}")
    limits.Range("sigma-point spread", 0.0, 1.0, "1", lo_open=True).check(
        tuning.alpha, src, "options.tuning.alpha"
    )
    limits.Range("sigma-point weight", 0.0, 10.0, "1").check(tuning.beta, src,
                                                             "options.tuning.beta")  # fmt: skip
    if tuning.kappa is not None:
        limits.Range("sigma-point kappa", -100.0, 100.0, "1").check(
            tuning.kappa, src, "options.tuning.kappa"
        )
    limits.Range("process-noise floor", 0.0, 1.0, "1").check(tuning.floor, src,
                                                             "options.tuning.floor")  # fmt: skip
    limits.Range("CG offset prior", 0.0, MAX_CG_OFFSET_M, "m", lo_open=True).check(
        options.cg_offset_prior_m, src, "options.cg_offset_prior_m"
    )
    limits.Range("tilt prior", 0.0, MAX_TILT_RAD, "rad", lo_open=True).check(
        options.tilt_prior_rad, src, "options.tilt_prior_rad"
    )
    check_control(options.control, src, "options.control")
    if options.control is None:
        raise InputError(src, "options.control", "expected a StepControl, got None")
    return options


def _check_free(problem) -> None:
    free = set(problem.free)
    if ("alpha" in free) != ("phase" in free):
        raise InputError(
            "filter", "free", "the filter estimates alpha and phase together (as alpha cos "
            "phase and alpha sin phase): fix both or neither",
        )  # fmt: skip


def _starts(prep: Prepared, count: int, stage: int) -> list[dict[str, float]]:
    """Starting values from the search's ``stage`` (:meth:`Search.candidates`), best
    first, one per basin of the spin."""
    p = prep.problem
    cands = prep.search.candidates(stage, max(count, 1), refine=False)
    return [dict(p.values, **c.values) for c in cands]


def _judged(
    prep: Prepared, values: dict[str, float]
) -> tuple[float, bool, dict[str, float], float]:
    """The model's residual sum of squares at ``values`` (m^2); whether the fit's
    search would take it for the global optimum (:meth:`Search.trusted`:
    it describes the track and leaves no wobble of another basin); the values the test
    was passed at (``values``, or the local fit's from there) and their residual sum of
    squares. A pass in a wrong basin of the spin can keep its innovations in band: its
    residuals are only a few percent larger, but they hold the true motion's wobble.

    The trust test is the fit's, made at a least-squares optimum: when the pass's own
    estimate fails it, it is judged again after ``TRUST_ITERATIONS`` steps of the local
    fit from there (which stay in the basin). At low spin the first pass ends a few of
    its standard deviations from the optimum, and the missile's wide swing then leaves a
    line in the residuals that failed the test in half the tracks at 0 rev/s (each
    failure cost the filter six more passes); with the unbalance free and 0.4 s of spin
    before the ignition at 10 rev/s the right first pass needed four steps (with three
    the filter ran seven more first passes, 6.4 s instead of 0.5 s): six leave a margin,
    and are taken only by a pass that fails at its own estimate. Where the local fit's
    estimate passes, it is the one the second pass is centred on: the pass's own may
    lie more than the second pass's prior (``RECENTRE`` of its standard deviations) from
    the optimum (on an alpha = 0 track with unbalance the second pass from there ended
    in a wrong place, not a measurement)."""
    problem, s = prep.problem, prep.search
    x = problem.vector(values)
    r = problem.residual(x)
    rss = float(r @ r)
    if s.trusted(r, s.verdict(r, x)):
        return rss, True, values, rss
    try:
        sol = lsq.solve(problem.residual, problem.residual_and_jacobian, x, s.lower, s.upper,
                        max_iterations=TRUST_ITERATIONS)  # fmt: skip
    except FloatingPointError:
        return rss, False, values, rss
    if not s.trusted(sol.residual, s.verdict(sol.residual, sol.x)):
        return rss, False, values, rss
    at = canonical(problem.full(sol.x), "phase" in problem.free)
    return rss, True, at, float(sol.residual @ sol.residual)


@dataclass(frozen=True)
class _Prior:
    x0: np.ndarray
    P0: np.ndarray


def _layout(prep: Prepared) -> ukf.Layout:
    p = prep.problem
    extras = tuple(e for e in ukf.EXTRAS if e in p.free)
    fixed = tuple(float(p.values[e]) for e in ukf.EXTRAS)
    layout = ukf.Layout(extras, fixed)  # type: ignore[arg-type]
    if (not p.setup.ideal or layout.unbalanced()) and "spin" in p.free:
        # Roll damping, friction or unbalance: omega_z is not the initial spin.
        layout = ukf.Layout((*extras, "spin"), fixed)
    return layout


def _prior(
    layout: ukf.Layout, free: tuple[str, ...], centre: dict[str, float], sd: dict[str, float]
) -> _Prior:
    """The prior at the track's first sample (the start state's time): hanging at
    rest, spinning."""
    n = layout.n
    x0 = np.zeros(n)
    var = np.zeros(n)
    var[0:3] = ATTITUDE_PRIOR_RAD**2
    var[3:5] = RATE_PRIOR_RAD_S**2
    x0[5] = TWO_PI * centre["spin"]
    x0[6] = centre["alpha"] * math.cos(centre["phase"])
    x0[7] = centre["alpha"] * math.sin(centre["phase"])
    var[5] = (TWO_PI * sd["spin"]) ** 2 if "spin" in free else (FIXED_PRIOR * x0[5]) ** 2
    var[6] = var[7] = sd["alpha"] ** 2 if "alpha" in free else 0.0
    if "alpha" not in free:
        var[6] = var[7] = (FIXED_PRIOR * max(centre["alpha"], 1e-6)) ** 2
    for name in layout.extras:
        i = layout.index(name)
        x0[i] = centre[name]
        var[i] = sd[name] ** 2
    var[5] = max(var[5], 1e-30)
    P0 = np.diag(var)
    if "spin" in layout.extras:  # omega_z(0) = 2 pi spin, to 1e-7 of its spread
        i = layout.index("spin")
        P0[5, i] = P0[i, 5] = TWO_PI * var[i]
        P0[5, 5] = TWO_PI**2 * var[i] * (1.0 + SPIN_STATE_SLACK**2)
    return _Prior(x0, P0)


def _first_sd(centre: dict[str, float], unbalance: dict[str, float]) -> dict[str, float]:
    """The first pass's prior standard deviations (SI) about ``centre``; ``unbalance``
    those of the unbalance (:meth:`FilterOptions.unbalance_sd`)."""
    return {
        **unbalance,
        "spin": max(SPIN_PRIOR_REV_S, SPIN_PRIOR_FRACTION * abs(centre["spin"])),
        "alpha": ALPHA_PRIOR_RAD,
        "ignition_time": IGNITION_PRIOR_S,
        "thrust_scale": SCALE_PRIOR,
        "offset_x": OFFSET_PRIOR_M,
        "offset_y": OFFSET_PRIOR_M,
    }


def _estimates(
    layout: ukf.Layout, x: np.ndarray, P: np.ndarray, fixed: dict[str, float]
) -> tuple[dict[str, float], np.ndarray, list[str]]:
    """Parameter values (SI) from a filter state, and the covariance of the free ones
    (alpha, phase, spin, extras, in that order) by the delta method."""
    a, b = x[6], x[7]
    alpha = math.hypot(a, b)
    values = dict(fixed)
    values["alpha"], values["phase"] = alpha, math.atan2(b, a)
    others = [e for e in layout.extras if e != "spin"]
    names = ["alpha", "phase", "spin", *others]
    G = np.zeros((len(names), layout.n))
    if alpha > 0:
        G[0, 6], G[0, 7] = a / alpha, b / alpha
        G[1, 6], G[1, 7] = -b / alpha**2, a / alpha**2
    if "spin" in layout.extras:  # the carried initial spin
        values["spin"] = float(x[layout.index("spin")])
        G[2, layout.index("spin")] = 1.0
    else:  # an ideal stand: omega_z is constant
        values["spin"] = x[5] / TWO_PI
        G[2, 5] = 1.0 / TWO_PI
    for k, name in enumerate(others):
        values[name] = float(x[layout.index(name)])
        G[3 + k, layout.index(name)] = 1.0
    return values, G @ P @ G.T, names


def _history(prep: Prepared, layout: ukf.Layout, result_pass: ukf.Pass,
             free: tuple[str, ...], stride: int = 1) -> FilterHistory:  # fmt: skip
    x, cov = result_pass.x, result_pass.cov
    a, b = x[:, 6], x[:, 7]
    alpha = np.hypot(a, b)
    safe = np.where(alpha > 0, alpha, 1.0)
    var_a = (a**2 * cov(6, 6) + 2 * a * b * cov(6, 7) + b**2 * cov(7, 7)) / safe**2
    var_p = (b**2 * cov(6, 6) - 2 * a * b * cov(6, 7) + a**2 * cov(7, 7)) / safe**4
    length = prep.track.length_factor
    values = {"alpha": alpha, "phase": np.arctan2(b, a), "spin": x[:, 5] / TWO_PI}
    sd = {"alpha": np.sqrt(var_a), "phase": np.sqrt(var_p), "spin": np.sqrt(cov(5, 5)) / TWO_PI}
    for name in layout.extras:
        i = layout.index(name)
        scale = 1.0 / length if is_length(name) else 1.0
        values[name], sd[name] = x[:, i] * scale, np.sqrt(cov(i, i)) * scale
    keep = [n for n in free if n in values]
    S3 = result_pass.S3
    return FilterHistory(
        t=prep.track.t[::stride].copy(),
        values={n: values[n] for n in keep},
        sd={n: sd[n] for n in keep},
        innovation=result_pass.innovation / length,
        innovation_sd=np.sqrt(S3[:, ::2]) / length,
        nis=result_pass.nis.copy(),
    )


def _pass_summary(start: float, p: ukf.Pass, values: dict[str, float]) -> dict:
    return {
        "start_spin": start,
        "mean_nis": float(np.nanmean(p.nis)),
        "log_likelihood": p.log_likelihood,
        "alpha": values["alpha"],
        "phase": values["phase"],
        "spin": values["spin"],
    }


@one_thread
def filter(
    log: Track | str | Path | pandas.DataFrame,
    missile: Missile | str | None = None,
    free: tuple[str, ...] | list[str] = (),
    fixed: dict[str, float] | None = None,
    thrust: str = "auto",
    noise: float | None = None,
    spin_range: tuple[float, float] | None = None,
    options: FilterOptions | None = None,
    *,
    columns: ColumnMap | Mapping[str, str] | str | None = None,
    length_unit: str | None = None,
    time_unit: str | None = None,
) -> FilterResult:
    """Replay a track or test-stand log through the unscented Kalman filter.

    Parameters
    ----------
    log
        A :class:`~malinv.io.track.Track`, the path of a track or log (CSV or TDMS;
        ``-`` for standard input), or a pandas DataFrame (as for :func:`malinv.fit`).
    missile, free, fixed, thrust, noise, spin_range
        As for :func:`malinv.fit` (the filter estimates alpha and phase together: fix
        both or neither).
    options
        :class:`FilterOptions`.
    columns, length_unit, time_unit
        As for :func:`malinv.fit`: other column names, and the units where the
        source gives none.

    Returns
    -------
    FilterResult
        The final estimate (the fit's parameter interface, ``"estimator": "ukf"``),
        and the final pass's history.

    Raises
    ------
    InputError
        Bad input (as :func:`malinv.fit`).
    ComputationError
        The filter cannot follow the log (its covariance lost positive definiteness,
        or the model diverged).
    """
    started = time.perf_counter()
    opts = _checked(options)
    prep = prepare(
        log, missile, free, fixed, "consistent", False, noise, spin_range, thrust, opts.control,
        columns, length_unit, time_unit, "filter", BALANCED_FREE,
    )  # fmt: skip
    problem = prep.problem
    _check_free(problem)
    layout = _layout(prep)
    tr = prep.track
    limits.announce(limits.work_seconds("filter", len(tr.t)),
                    f"filter of {tr.source} ({len(tr.t)} samples)")  # fmt: skip
    meas = np.stack([tr.x, tr.y], axis=1)
    runner = ukf.run_fast if opts.implementation == "compiled" else ukf.run_filterpy
    elements = ukf.history_kept(layout.n)
    q0 = np.array([1.0, 0.0, 0.0, 0.0])
    sigma = prep.stated_noise or prep.sigma_d

    def one_pass(
        centre: dict[str, float], sd: dict[str, float], sigma_m: float, stride: int = 1
    ) -> ukf.Pass:
        prior = _prior(layout, problem.free, centre, sd)
        R = np.eye(2) * sigma_m**2
        t, z = tr.t[::stride], meas[::stride]
        # Of each sample's covariance only what the history reads (n + 1 of n n).
        done = runner(problem.setup, layout, t, z, prior.x0, prior.P0, q0, R, opts.tuning,
                      problem.t0, opts.control, kept=elements)  # fmt: skip
        priors[id(done)] = prior
        return done

    priors: dict[int, _Prior] = {}
    unbalance_sd = opts.unbalance_sd()
    # The unbalance's prior, kept in the final estimate: mean the missile file's.
    kept = {n: (problem.values[n], unbalance_sd[n]) for n in layout.extras if n in ukf.UNBALANCE}

    fixed_values = dict(problem.values)
    stride = FIRST_PASS_STRIDE if opts.passes == 2 else 1
    summaries = []
    # The first pass from the scan's best start near the strongest spectral line; the
    # other starts, then those near the other lines, then those of a scan of the whole
    # spin range, until a pass is accepted: its innovations in their 95% band for the
    # noise its estimate leaves, and its estimate one the fit's search would trust as the
    # global optimum.
    tried: list[tuple[float, ukf.Pass, dict[str, float], dict[str, float], float]] = []
    stopped = None
    failure: ComputationError | None = None
    n_passes = n_steps = 0
    for stage in STAGES:
        for centre in _starts(prep, max(1, opts.starts), stage):
            n_passes += 1
            try:
                p1 = one_pass(centre, _first_sd(centre, unbalance_sd), sigma, stride)
            except ComputationError as exc:  # this start cannot follow the log: the next
                failure = failure or exc
                continue
            n_steps += p1.n_steps
            values, _, _ = _estimates(layout, p1.x_end, p1.P_end, fixed_values)
            rss, trusted, at, rss_at = _judged(prep, values)
            tried.append((rss, p1, centre, at, rss_at))
            # Only the last pass and the best so far can be chosen below: the others'
            # histories are let go (memory for one or two passes, not one a start).
            best = min(tried, key=lambda x: x[0])
            tried = [e for e in tried if e is best or e is tried[-1]]
            if _consistent(p1, _nis_scale(prep, sigma, rss)) and (trusted or stage == STAGES[-1]):
                stopped = stage
                break
        if stopped is not None:
            break
    if not tried:
        raise failure or ComputationError("no start of the filter could follow the log")
    # A pass the search trusts; after a scan of the whole range (which the fit's search
    # takes as it finds it), the one whose estimate fits the track best.
    chosen = tried[-1] if stopped in STAGES[:-1] else min(tried, key=lambda x: x[0])
    rss, p_final, centre, at, rss_at = chosen
    v1, C1, names1 = _estimates(layout, p_final.x_end, p_final.P_end, fixed_values)
    for _ in range(MAX_REPEATS):  # it followed the log, not from its start: again
        if _consistent(p_final, _nis_scale(prep, sigma, rss)):
            break
        centre = dict(centre, **{k: v1[k] for k in ("alpha", "phase", "spin", *layout.extras)})
        p_final = one_pass(centre, _first_sd(centre, unbalance_sd), sigma, stride)
        n_passes, n_steps = n_passes + 1, n_steps + p_final.n_steps
        v1, C1, names1 = _estimates(layout, p_final.x_end, p_final.P_end, fixed_values)
        rss = rss_at = _rss(prep, v1)
        at = v1
    p_first = p_final
    summaries.append(_pass_summary(centre["spin"], p_final, v1))
    if opts.passes == 2:
        if prep.stated_noise is None and _consistent(p_final):
            sigma = _left_sigma(prep, rss_at)
        wide = _first_sd(centre, unbalance_sd)
        sd1 = dict(zip(names1, np.sqrt(np.clip(np.diag(C1), 0.0, None)), strict=True))
        sd2 = {k: min(wide[k], opts.recentre * sd1[k]) if k in sd1 else wide[k] for k in wide}
        sd2["alpha"] = min(wide["alpha"], opts.recentre * _ab_sd(p_final))
        for _ in range(NOISE_ITERATIONS):
            del p_final  # the last pass's history freed before the next is made
            p_final = one_pass(at, sd2, sigma)
            n_passes, n_steps = n_passes + 1, n_steps + p_final.n_steps
            if prep.stated_noise is not None:
                break
            # The noise the pass assumed must be the noise its estimate leaves.
            values, _, _ = _estimates(layout, p_final.x_end, p_final.P_end, fixed_values)
            left = _left_sigma(prep, _rss(prep, values))
            if abs(left / sigma - 1.0) <= NOISE_TOLERANCE:
                break
            sigma = left
    x_end, P_end = p_final.x_end, p_final.P_end
    if opts.passes == 2:
        x_end, P_end = _without_prior(layout, problem.free, priors[id(p_final)], x_end, P_end, kept)
    values, cov, names = _estimates(layout, x_end, P_end, fixed_values)
    if opts.passes == 2:
        summaries.append(_pass_summary(at["spin"], p_final, values))
    free_names = list(problem.free)
    order = [names.index(n) for n in free_names]
    cov = cov[np.ix_(order, order)]
    # The estimate stays inside the model's bounds (a short log can send the filter's
    # unconstrained state far beyond them); one held on a bound is said.
    raw = problem.vector(values)
    x_free = np.clip(raw, prep.search.lower, prep.search.upper)
    held = [n for n, a, b in zip(free_names, raw, x_free, strict=True) if a != b]
    values = problem.full(x_free)
    residual, jac = problem.residual_and_jacobian(x_free)
    scale = max(float(np.max(np.abs(problem.data))), float(np.max(np.abs(residual))), 1e-9)
    unc = analyse(free_names, jac, residual, problem.n, "linear", prep.f_scale, False, scale)
    unc = replace(unc, covariance=cov, covariance_hac=None, hac_bandwidth=None)
    fit_ok = prep.search.verdict(residual, x_free)
    band = nis_band(int(np.sum(~np.isnan(p_final.nis))))
    mean = float(np.nanmean(p_final.nis))
    message = f"{len(summaries)} pass{'es' if len(summaries) > 1 else ''}, mean NIS {mean:.3f}"
    if held:
        message += f"; {', '.join(held)} held on the bounds of the search"
    outcome = Outcome(
        values, unc, residual, jac, fit_ok, True, message, "ukf", n_passes, n_steps, "linear",
        False,
    )  # fmt: skip
    base = finish(prep, outcome, started)
    history = _history(prep, layout, p_final, problem.free)
    first = None
    if opts.passes == 2:
        first = _history(prep, layout, p_first, problem.free, stride)
    kwargs = {f.name: getattr(base, f.name) for f in fields(FitResult)}
    kwargs["seconds"] = time.perf_counter() - started
    return FilterResult(
        **kwargs,
        history=history,
        first_pass=first,
        mean_nis=mean,
        nis_band=band,
        pass_summaries=tuple(summaries),
    )


FOLLOW_POLL_S = 0.2  # how often a followed log is looked at


@dataclass(frozen=True)
class FollowUpdate:
    """One step of :func:`follow`: the estimate for the data so far, or why there is
    none yet.

    Attributes
    ----------
    result
        The filter's result for every complete line read so far, or None while
        waiting.
    waiting
        Why there is no estimate (no header yet, too few samples, not enough of the
        burn); empty with a result.
    """

    result: FilterResult | None
    waiting: str = ""


class Follow:
    """A log that a running stand is still writing, filtered as it grows (made by
    :func:`follow`).

    Iterating yields a :class:`FollowUpdate` each time the file has grown and the
    filter has run on its complete lines (a last line cut in the middle is read once
    it is finished), and one each time the reason to wait changes. The file is looked
    at every ``poll`` seconds and filtered no more often than twice the time the last
    estimate took. The iteration ends when the file has not changed for ``timeout``
    seconds; Ctrl-C (``KeyboardInterrupt``) reaches the caller, who may still ask for
    :meth:`result`.

    Raises
    ------
    InputError
        On iteration: the file's first read fails for a reason that waiting cannot
        cure (not a track at all).
    """

    def __init__(
        self, log: str | Path, timeout: float, poll: float, options: dict, columns=None
    ) -> None:
        if is_stdin(log):
            raise InputError("follow", "log", "needs a file that grows, not standard input")
        for name, value in (("timeout", timeout), ("poll", poll)):
            if not (math.isfinite(value) and value > 0):
                raise InputError("follow", name, f"must be a positive number of seconds, "
                                 f"got {value!r}")  # fmt: skip
        self.path = Path(log)
        self.timeout = float(timeout)
        self.poll = float(poll)
        self.options = options
        self.columns = as_column_map(columns)
        self._estimated = False  # the filter's time estimate has been said

    def __iter__(self) -> Iterator[FollowUpdate]:
        last_size, last_run, cost = -1, -math.inf, 0.0
        deadline = time.monotonic() + self.timeout
        track = None
        waiting = ""
        while time.monotonic() < deadline:
            size = self.path.stat().st_size if self.path.exists() else -1
            now = time.monotonic()
            if 0 <= size < last_size:  # truncated or replaced: say so, start over
                yield FollowUpdate(
                    None, f"the log shrank from {last_size} to {size} bytes (it was truncated "
                    "or replaced): following it from its start again",
                )  # fmt: skip
                last_size, waiting = -1, ""
            if size != last_size and now - last_run >= max(self.poll, 2 * cost):
                last_size, last_run = size, now
                deadline = now + self.timeout
                result = None
                try:
                    track = self._read() if size >= 0 else None
                    if track is not None:
                        why = _before_ignition(track, self.options)
                        if not why:
                            started = time.perf_counter()
                            result = self._filter(track)
                            cost = time.perf_counter() - started
                except IncompleteTrack as exc:
                    why = exc.problem
                except (InputError, ComputationError) as exc:
                    if track is None:
                        raise
                    why = str(exc)  # not enough of the burn yet: wait for more
                if result is not None:
                    yield FollowUpdate(result)
                elif why and why != waiting:
                    yield FollowUpdate(None, why)
                waiting = "" if result is not None else why
            time.sleep(self.poll)

    def _read(self) -> Track:
        return read_track(self.path, complete_lines=True, columns=self.columns)

    def result(self) -> FilterResult:
        """The filter's result for every complete line of the log as it is now."""
        return self._filter(self._read())

    def _filter(self, track: Track) -> FilterResult:
        """The filter of the log so far; its time estimate is said once, the first time
        (each new line would repeat it)."""
        quiet = limits.quiet_estimates() if self._estimated else contextlib.nullcontext()
        with quiet:
            result = filter(track, **self.options)
        self._estimated = True
        return result


FOLLOW_BURN_S = 0.02  # the burn a live estimate waits for after the ignition


def _before_ignition(track: Track, options: dict) -> str:
    """Why a live log cannot be estimated yet: it has not reached the ignition (the
    fixed one, the log's trigger, the load cell's rise, or the nozzle's first clear
    motion when the ignition is free) plus ``FOLLOW_BURN_S``; empty when it has."""
    from . import scan
    from .uncertainty import noise_from_differences

    fixed = options.get("fixed") or {}
    ignition = fixed.get("ignition_time", logs.log_ignition(track))
    thrust = track.channels.get("thrust")
    if ignition is None and thrust is not None and options.get("thrust") != "nominal":
        try:
            ignition = float(thrust.t[logs.burn_window(thrust, track.source)[0]])
        except InputError:
            return "waiting for the ignition: the load cell has not risen yet"
    if ignition is None and "ignition_time" in (options.get("free") or ()):
        sigma = noise_from_differences(np.stack([track.x, track.y], axis=1))
        z = track.x + 1j * track.y
        ignition = scan.motion_onset(track.t, z - z[0], sigma)
        if ignition is None:
            return "waiting for the ignition: the nozzle has not moved yet"
    if ignition is None:
        ignition = 0.0  # CONVENTIONS: the ignition is at t = 0 unless said otherwise
    if track.t[-1] < ignition + FOLLOW_BURN_S:
        return f"waiting for the ignition (at {ignition:.4g} s; the log is at {track.t[-1]:.4g} s)"
    return ""


def follow(
    log: str | Path,
    timeout: float = 10.0,
    poll: float = FOLLOW_POLL_S,
    missile: Missile | str | None = None,
    free: tuple[str, ...] | list[str] = (),
    fixed: dict[str, float] | None = None,
    thrust: str = "auto",
    noise: float | None = None,
    spin_range: tuple[float, float] | None = None,
    options: FilterOptions | None = None,
    columns: ColumnMap | Mapping[str, str] | str | None = None,
) -> Follow:
    """Filter a test-stand log while it is being written (``malinv filter --follow``).

    Parameters
    ----------
    log
        The log's path (it need not exist yet).
    timeout
        Seconds without a change to the file after which the iteration ends.
    poll
        Seconds between looks at the file.
    missile, free, fixed, thrust, noise, spin_range, options, columns
        As for :func:`filter`.

    Returns
    -------
    Follow
        Iterate over it for :class:`FollowUpdate` objects; its :meth:`Follow.result`
        is the filter's result for the data at the end (after the timeout, or Ctrl-C).

    Examples
    --------
    >>> live = follow("stand.csv", timeout=10.0)  # doctest: +SKIP
    >>> for update in live:  # doctest: +SKIP
    ...     print(update.waiting or update.result.value("alpha"))
    >>> final = live.result()  # doctest: +SKIP
    """
    kwargs = {
        "missile": missile, "free": free, "fixed": fixed, "thrust": thrust, "noise": noise,
        "spin_range": spin_range, "options": options,
    }  # fmt: skip
    return Follow(log, timeout, poll, kwargs, columns)


def _theta(layout: ukf.Layout, free: tuple[str, ...]) -> list[int]:
    """State indices of the free constant parameters."""
    idx = []
    if "spin" in free and "spin" not in layout.extras:
        idx.append(5)
    if "alpha" in free:
        idx += [6, 7]
    idx += [layout.index(e) for e in layout.extras]
    return idx


def _without_prior(
    layout: ukf.Layout,
    free: tuple[str, ...],
    prior: _Prior,
    x: np.ndarray,
    P: np.ndarray,
    kept: dict[str, tuple[float, float]] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The free parameters' estimate and covariance from the data alone: the pass's
    prior information on them subtracted (information form, exact for a linear
    model), but for the priors ``kept`` (name: mean, sd; the unbalance's), which
    replace the pass's own on those parameters."""
    k = _theta(layout, free)
    j_post = np.linalg.inv(P[np.ix_(k, k)])
    j_prior = np.linalg.inv(prior.P0[np.ix_(k, k)])
    j_kept = np.zeros((len(k), len(k)))
    m_kept = np.zeros(len(k))
    for name, (mean, sd) in (kept or {}).items():
        i = k.index(layout.index(name))
        j_kept[i, i], m_kept[i] = sd**-2, mean
    j_data = j_post - j_prior + j_kept
    try:
        c = np.linalg.inv(j_data)
        np.linalg.cholesky(c)
    except np.linalg.LinAlgError:
        return x, P  # the data hardly improve on the prior: keep the posterior
    x, P = x.copy(), P.copy()
    x[k] = c @ (j_post @ x[k] - j_prior @ prior.x0[k] + j_kept @ m_kept)
    P[np.ix_(k, k)] = c
    return x, P


def _consistent(p: ukf.Pass, scale: float = 1.0) -> bool:
    """Whether a pass's mean NIS, times ``scale``, is inside the 95% band of a
    consistent filter."""
    ok = ~np.isnan(p.nis)
    if not ok.any():
        return False
    return bool(scale * np.mean(p.nis[ok]) <= nis_band(int(ok.sum()))[1])


def _nis_scale(prep: Prepared, sigma_m: float, rss: float) -> float:
    """The factor that turns a pass's NIS, computed for the camera noise ``sigma_m``,
    into the NIS for the noise its estimate leaves (residual sum of squares ``rss``,
    m^2): the noise from the track's differences is itself uncertain by a few percent,
    more than the band of the mean NIS over a first pass allows; the factor is held
    within ``NOISE_SLACK`` of 1. A noise the user stated is taken as it is."""
    if prep.stated_noise is not None:
        return 1.0
    left = _left_sigma(prep, rss)
    # Within the differences' own uncertainty only: the noise a pass in the wrong place
    # leaves must not excuse its innovations.
    return float(np.clip((sigma_m / max(left, 1e-300)) ** 2, NOISE_SLACK**-2, NOISE_SLACK**2))


def _ab_sd(p: ukf.Pass) -> float:
    """The larger standard deviation of (a, b) at the end of a pass, rad."""
    return float(math.sqrt(max(p.P_end[6, 6], p.P_end[7, 7])))


def _rss(prep: Prepared, values: dict[str, float]) -> float:
    """The residual sum of squares of the model at ``values``, m^2."""
    problem = prep.problem
    r = problem.residual(problem.vector(values))
    return float(r @ r)


def _left_sigma(prep: Prepared, rss: float) -> float:
    """The camera noise (m) that a residual sum of squares ``rss`` (m^2) leaves."""
    problem = prep.problem
    return math.sqrt(rss / max(2 * problem.n - len(problem.free), 1))
