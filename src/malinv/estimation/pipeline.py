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
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .. import limits
from ..dynamics.integrator import StepControl
from ..dynamics.missile import Missile, load_missile
from ..dynamics.simulation import UNIT_SYSTEMS, Setup
from ..errors import ComputationError, InputError
from ..io.columns import ColumnMap
from ..io.samples import MAX_LENGTH_M
from ..io.track import Track, as_track
from ..parameters import DEFAULT_FREE, MAX_ALPHA_RAD, THRUST_ONLY, UNBALANCE
from . import detection as det
from . import goodness, logs, outliers
from .problem import TrackProblem, check_clock, check_spin_range, resolve_parameters
from .result import FitResult, Solve, build_result
from .search import Search, unbalance_significant
from .uncertainty import Uncertainty, information_inverse, noise_from_differences

if TYPE_CHECKING:
    import pandas

_FORCE_NAMES = {"n": "N", "kn": "kN"}  # a load cell's unit as written, not lower case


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
    notes
        What was done to the track before the estimate (gross outliers left out).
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
    notes: tuple[str, ...] = ()


def prepare(
    track: Track | str | Path | pandas.DataFrame,
    missile: Missile | str | None,
    free: tuple[str, ...] | list[str],
    fixed: dict[str, float] | None,
    units: str,
    inertia_rate_terms: bool,
    noise: float | None,
    spin_range: tuple[float, float] | None,
    thrust: str,
    control: StepControl,
    columns: ColumnMap | Mapping[str, str] | str | None = None,
    length_unit: str | None = None,
    time_unit: str | None = None,
    caller: str = "fit",
    default_free: tuple[str, ...] = DEFAULT_FREE,
) -> Prepared:
    """Read and check a track or log (a Track, a path, ``-``, a DataFrame: see
    :func:`malinv.io.track.as_track`), resolve its missile, thrust, ignition, spin range
    and parameters, and set up the residuals and the search (arguments as for
    :func:`malinv.fit`, checked here for both estimators; ``caller``, ``"fit"`` or
    ``"filter"``, names the source of an argument's error; ``default_free`` as for
    :func:`.problem.resolve_parameters`)."""
    free = limits.names(free, caller, "free")
    fixed = limits.fixed_values(fixed, caller, "fixed")
    if spin_range is not None:
        spin_range = limits.pair(spin_range, caller, "spin_range")
    limits.choice(thrust, logs.THRUST_MODES, caller, "thrust")
    limits.choice(units, UNIT_SYSTEMS, caller, "units")
    limits.flag(inertia_rate_terms, caller, "inertia_rate_terms")
    check_control(control, caller, "control")
    tr = as_track(track, columns=columns, length_unit=length_unit, time_unit=time_unit)
    tr = check_track(tr, caller)
    if noise is not None:
        noise = limits.NOISE.check(noise, caller, "noise", tr.length_factor, tr.length_unit)
    tr, notes = _without_outliers(tr)
    m = load_missile(logs.log_missile(tr, missile))
    free_names, values = resolve_parameters(tr, free, fixed, m.unbalance, default_free, caller)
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
                caller, "free", "the measured thrust gives the ignition time: it cannot be free "
                "(use thrust='nominal' to fit it)",
            )  # fmt: skip
        known = trigger is not None or "ignition_time" in (fixed or {})
        start = values["ignition_time"] if known else None
        curve = logs.fit_curve(tr.channels["thrust"], m, start, tr.source)
        m = curve.missile(m)
        values["ignition_time"] = curve.onset
    logs.check_channels(tr, nominal, values["ignition_time"])
    stated_noise = None if noise is None else noise * tr.length_factor
    spins = check_spin_range(spin_range, caller)
    doubts = tuple(d for d in [logs.spin_mixup(tr)] if d)
    if spin_range is None and not doubts:
        spins = logs.spin_range_from(tr, spins)
    if "spin" not in free_names and not spins[0] <= values["spin"] <= spins[1]:
        spins = (min(spins[0], values["spin"]), max(spins[1], values["spin"]))
    check_clock(tr, m, values["ignition_time"], "ignition_time" in free_names)
    check_span(tr)
    setup = Setup(m, units, inertia_rate_terms)
    problem = TrackProblem(setup, tr.t, tr.x, tr.y, free_names, values, control)

    sigma_d = noise_from_differences(np.stack([tr.x, tr.y], axis=1))
    f_scale = 2.0 * max(sigma_d, 1e-12)
    s = Search(problem, m, sigma_d, spins, stated_noise, tr.length_factor, tr.length_unit)
    return Prepared(
        tr, m, nominal, curve, problem, s, f_scale, stated_noise, units, sigma_d, thrust, doubts,
        notes,
    )  # fmt: skip


def check_track(track: Track, source: str = "fit") -> Track:
    """A :class:`Track` within an estimator's work, or an :class:`InputError` saying
    why not. The Track checked its arrays when it was made (one length, finite, ``t``
    strictly increasing, a known unit); here: at most ``MAX_SAMPLES`` samples
    (:mod:`malinv.limits`) and positions within the reader's range. Its span is
    :func:`check_span`'s (after the clock's own checks, whose hints are better).
    ``source`` names the caller in the error for what is not a Track."""
    if not isinstance(track, Track):
        raise InputError(source, "track", f"expected a Track, got {type(track).__name__}")
    src = track.source
    limits.samples(len(track.t), src, None)
    for name in ("x", "y"):
        v = getattr(track, name)
        bad = np.flatnonzero(np.abs(v) > MAX_LENGTH_M)
        if bad.size:
            raise InputError(src, f"{name}[{bad[0]}]", f"{v[bad[0]]:g} m is out of range "
                             f"(at most {MAX_LENGTH_M:g} m from the pivot)")  # fmt: skip
    return track


def check_span(track: Track) -> None:
    """An :class:`InputError` when ``track`` spans more than the longest duration
    (:data:`malinv.limits.DURATION`): the integration's work grows with it."""
    span = float(track.t[-1] - track.t[0])
    if span > limits.DURATION.hi:
        raise InputError(track.source, "t", f"the track spans {span:.6g} s: more than "
                         f"{limits.DURATION.hi:g} s (cut it to the firing)")  # fmt: skip


def check_control(control: object, source: str, where: str) -> None:
    """None, or a :class:`StepControl` of positive finite sizes."""
    if control is None:
        return
    if not isinstance(control, StepControl):
        raise InputError(source, where, f"expected a StepControl, got {control!r:.40}")
    for name in ("h_max_s", "max_turn_rad"):
        value = limits.real(getattr(control, name), source, f"{where}.{name}")
        if not value > 0:
            raise InputError(source, f"{where}.{name}", f"must be positive, got {value:g}")
    limits.whole(control.max_steps, source, f"{where}.max_steps",
                 limits.Range("substeps", 1, 10**12, "1"))  # fmt: skip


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
    goodness: goodness.Goodness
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
    null = _null_search(prep)
    statistic = _likelihood_ratio(problem, residual)
    if null.profiled:
        statistic = _wald(free_names, values_hat, unc.covariance)
    thrust_info: dict = {"source": "nominal"}
    if curve is not None:
        unit = prep.track.channels["thrust"].unit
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
            "unit": _FORCE_NAMES.get(unit, unit),  # the log's, for the reports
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
    if null.profiled:  # the unbalance moves the track even with no malalignment
        sigma0 = math.sqrt(float(residual @ residual) / max(2 * problem.n - len(free_names), 1))
    detection, confidence = _detection(null, statistic, no_alpha_info, sigma0)
    fit_ok = o.goodness
    # An unbalance component the data do not determine (no effect, or only in a
    # combination) on a bound of its search is no sign that the model fails either.
    loose = {n for n in unc.no_effect if n in UNBALANCE}
    for group in unc.confounded:
        loose.update(n for n in group if n in UNBALANCE)
    ignore = tuple(sorted(loose))
    if detection is not None and not detection.detected:
        # With nothing detected alpha is an upper limit and the thrust-only parameters
        # are not determined: one on a bound of its search is no sign that the model
        # fails.
        ignore = ("alpha", *THRUST_ONLY, *ignore)
    if fit_ok.on_bound and ignore:
        fit_ok = s.verdict(residual, problem.vector(values_hat), ignore)
    advice = ()
    if not fit_ok.ok:
        advice = _noise_advice(prep, residual, fit_ok) or _advice(prep, residual, values_hat)
    not_determined = set(unc.no_effect)
    for group in unc.confounded:
        not_determined.update(group)
    if detection is not None and not detection.detected:
        # The spin also sets the unbalance's torques: with the unbalance free it stays.
        keep_spin = problem.unbalanced and unbalance_significant(
            problem, problem.vector(values_hat), residual, jac
        )
        thrust_only = [n for n in THRUST_ONLY if not (n == "spin" and keep_spin)]
        not_determined.update(n for n in thrust_only if n in free_names)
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
        goodness=fit_ok,
        estimator=o.estimator,
        seconds=time.perf_counter() - started,
        thrust=thrust_info,
        doubts=prep.doubts,
        confidence=confidence,
        notes=prep.notes,
        advice=advice,
        start=problem.setup.start,
    )
    return build_result(
        solve, prep.track, prep.missile, o.loss, prep.units, o.hac, prep.stated_noise
    )


MAX_NAMED_OUTLIERS = 5
ADVICE_SIGMAS = 5.0
ADVICE_STAGES = (0, 1)  # an offset or a delay of a clear signal shows on the fast path


def _noise_advice(prep: Prepared, residual: np.ndarray, verdict) -> tuple[str, ...]:
    """Correlated camera noise, when the residuals fail only for being correlated and
    pass every check once prewhitened (:meth:`Search.prewhitened_verdict`): no offset or
    delay mends that, so the search for one is not run. Else empty."""
    if verdict.on_bound or not prep.search.prewhitened_verdict(residual).ok:
        return ()
    return (
        f"camera noise correlated in time (AR(1), lag-1 autocorrelation "
        f"{verdict.lag1_correlation:.2f}: the residuals are white once it is taken out)",
    )


def _advice(prep: Prepared, residual: np.ndarray, values: dict[str, float]) -> tuple[str, ...]:
    """What mends a fit that fails: the track's origin offset from the pivot, an
    ignition elsewhere on the track's clock, or both. They are tried by one search
    with both free as well (its fast stages: a signal clear enough to fail the
    goodness of fit shows there); when its estimate describes the track (its goodness
    of fit passes), each that moved significantly (more than ``ADVICE_SIGMAS`` standard
    errors from its assumed value) is named, with its value and the option that gives
    it. Empty when the search does not mend the fit: then suspect the missile or the
    units."""
    problem, tr = prep.problem, prep.track
    n = problem.n
    extra = {}
    if "offset_x" not in problem.free and "offset_y" not in problem.free:
        extra["offset"] = ("offset_x", "offset_y")
    if "ignition_time" not in problem.free and prep.curve is None:
        extra["ignition_time"] = ("ignition_time",)
    if not extra:
        return ()
    free = [*problem.free, *(name for group in extra.values() for name in group)]
    local = TrackProblem(problem.setup, problem.t, problem.data[:n], problem.data[n:],
                         free, dict(problem.values), problem.control)  # fmt: skip
    search = Search(local, prep.missile, prep.sigma_d, prep.search.spin_range,
                    prep.stated_noise, tr.length_factor, tr.length_unit)  # fmt: skip
    try:
        sol, verdict, _ = search.solve("linear", prep.f_scale, stages=ADVICE_STAGES)
    except ComputationError:
        return ()
    if not verdict.ok:
        return ()
    fitted = local.full(sol.x)
    sigma2 = float(sol.residual @ sol.residual) / max(2 * n - len(free), 1)
    sd = np.sqrt(np.clip(np.diag(information_inverse(sol.jacobian)) * sigma2, 0.0, None))
    moved = [
        option
        for option, group in extra.items()
        if any(
            abs(fitted[name] - problem.values[name]) > ADVICE_SIGMAS * sd[free.index(name)]
            for name in group
        )
    ]
    return tuple(_mended(option, fitted, tr) for option in moved or extra)


def _mended(option: str, fitted: dict[str, float], track: Track) -> str:
    if option == "offset":
        f = track.length_factor
        return (
            f"with the track's origin offset ({fitted['offset_x'] / f:.3g}, "
            f"{fitted['offset_y'] / f:.3g}) {track.length_unit} from the pivot the model "
            "describes it (--free offset)"
        )
    return (
        f"with the ignition at {fitted['ignition_time']:.4g} s on the track's clock the model "
        "describes it (--free ignition_time)"
    )


def _without_outliers(track: Track) -> tuple[Track, tuple[str, ...]]:
    """The track without its gross outliers (:mod:`malinv.estimation.outliers`), and
    a note naming them (they count as dropouts)."""
    bad = outliers.gross_outliers(track.t, track.x, track.y)
    if bad.size == 0:
        return track, ()
    unit, factor = track.length_unit, track.length_factor
    named = []
    for i in bad[:MAX_NAMED_OUTLIERS]:
        where = f"{track.place} {int(track.lines[i])}" if len(track.lines) else f"sample {i + 1}"
        sigmas = outliers.deviation_sigmas(track.t, track.x, track.y, int(i))
        named.append(
            f"{where} (t = {track.t[i]:.6g} s, x, y = {track.x[i] / factor:.6g}, "
            f"{track.y[i] / factor:.6g} {unit}: {sigmas:.3g} typical deviations off its "
            "neighbours)"
        )
    more = f" and {bad.size - MAX_NAMED_OUTLIERS} more" if bad.size > MAX_NAMED_OUTLIERS else ""
    note = (
        f"{bad.size} gross outlier{'s' if bad.size > 1 else ''} left out, as a tracker reports "
        f"when it loses the marker: {'; '.join(named)}{more}."
    )
    keep = np.ones(len(track.t), dtype=bool)
    keep[bad] = False
    lines = track.lines[bad] if len(track.lines) else ()
    cleaned = replace(
        track,
        t=track.t[keep],
        x=track.x[keep],
        y=track.y[keep],
        n_dropouts=track.n_dropouts + int(bad.size),
        dropout_lines=tuple(sorted((*track.dropout_lines, *(int(v) for v in lines)))),
        columns={k: (v[keep], u) for k, (v, u) in track.columns.items()},
        lines=track.lines[keep] if len(track.lines) else track.lines,
    )
    return cleaned, (note,)


def _null_search(prep: Prepared) -> Search:
    """The search whose scans the detection calibrates against: the estimator's own,
    or, for a known unbalance (fixed at nonzero values, none of it free), one with the
    unbalance free. With no malalignment a known unbalance still moves the track (at
    the spin, which stays unknown), so the missile hanging still
    (:meth:`TrackProblem.null_rss`) is no null for it: the null is the profiled one of
    an unbalance free, which holds the known values (conservative at most: the known
    values are one point of it)."""
    s, p = prep.search, prep.problem
    if s.profiled or not p.unbalanced:
        return s
    n, tr = p.n, prep.track
    free = [*p.free, *UNBALANCE]  # none of it is free: the unbalance last, as resolved
    problem = TrackProblem(p.setup, p.t, p.data[:n], p.data[n:], free, p.values, p.control)
    null = Search(problem, prep.missile, prep.sigma_d, s.spin_range, prep.stated_noise,
                  tr.length_factor, tr.length_unit)  # fmt: skip
    return null if null.profiled else s


def _likelihood_ratio(problem: TrackProblem, residual: np.ndarray) -> float:
    """The deviance ``N ln(RSS_0 / RSS_1)`` against no malalignment (chi-square
    distributed at a known spin under the null; ``(RSS_0 - RSS_1) / sigma^2`` for a
    weak signal)."""
    rss0, _ = problem.null_rss()
    rss1 = max(float(residual @ residual), 1e-300)
    return max(2 * problem.n * math.log(max(rss0, 1e-300) / rss1), 0.0)


def _wald(free: list[str], values: dict[str, float], covariance: np.ndarray) -> float:
    """The Wald statistic for the malalignment (alpha and, when free, the phase: the
    complex amplitude), with every other free parameter profiled:
    ``alpha^2 [C_(alpha, phase)^-1]_(alpha, alpha)``. Where the unbalance is profiled
    the likelihood ratio against no malalignment would need the unbalance's own
    global fit; the Wald statistic equals it for a strong signal, and is used only
    where it is overwhelming (the strong-signal path of detection)."""
    if "alpha" not in free:
        return 0.0
    index = [free.index(n) for n in ("alpha", "phase") if n in free]
    block = covariance[np.ix_(index, index)]
    if not np.all(np.isfinite(block)):
        return 0.0
    try:
        info = np.linalg.inv(block)
    except np.linalg.LinAlgError:
        return 0.0
    return max(float(values["alpha"] ** 2 * info[0, 0]), 0.0)


STRONG_P = 1e-8  # a detection this certain on the bounded metric needs no null field


def _detection(
    s: Search, statistic: float, no_alpha_info: bool, sigma0: float
) -> tuple[det.Detection | None, det.ConfidenceSet | None]:
    """The calibrated detection, from the stage-2 scan's null field (made here if the
    estimator did not need it, unless the signal is overwhelming), and, for a detected
    malalignment with the spin searched, the profile-likelihood confidence set over
    the spins (:func:`malinv.estimation.detection.confidence_set`)."""
    problem = s.problem
    if "alpha" not in problem.free:
        return None, None
    if no_alpha_info:
        return det.no_information("the track holds no information on alpha (no thrust moment "
                                  "acts during it)"), None  # fmt: skip
    k = 2 if "phase" in problem.free else 1

    def where() -> str:
        ranges = []
        if "spin" in problem.free:
            ranges.append(f"spin {s.spin_range[0]:g} to {s.spin_range[1]:g} rev/s")
        if s.ignition_free:
            lo, hi = s.ignition_window()
            ranges.append(f"ignition {lo:.4g} to {hi:.4g} s")
        return ", ".join(ranges) if ranges else "known spin and ignition"

    if s.field is None:
        # Strong signal: bound the search's metric by 2 pi (track duration) per rev/s.
        span = s.spin_range[1] - s.spin_range[0] if "spin" in problem.free else 0.0
        length = span * 2.0 * math.pi * float(np.ptp(problem.t))
        method = f"likelihood ratio, chi-square({k}) field over {where()} (metric bounded)"
        if s.profiled:
            method = (
                f"Wald statistic of the malalignment with the unbalance profiled, chi-square({k}) "
                f"field over {where()} (metric bounded)"
            )
        quick = det.detect(statistic, k, length, 0.0, None, method)
        if quick.detected and quick.p_value < STRONG_P:
            return quick, None
    s.ensure_field()
    f = s.field
    q = f.projection / max(sigma0, 1e-300)
    scale = sigma0 * s.field_scanner.base_alpha

    amplitude = q.real if k == 1 else np.abs(q)
    power = amplitude**2
    null = None if f.null_cost is None else f.null_cost / max(sigma0, 1e-300) ** 2

    def upper(threshold: float) -> float:
        """The largest per-trial upper limit over the trials the data allow: every
        trial, or, with the unbalance profiled (whose own signal may fix the spin),
        those whose fit with a malalignment (unbalance fitted there) is within the
        detection's ``threshold`` of the best, the set that covers the true spin
        (:func:`malinv.estimation.detection.confidence_set`). The fit with no
        malalignment is no guide to it: where the malalignment is weak its drift is
        absorbed by the unbalance's templates at spins it is not at."""
        allowed = np.ones(q.shape, bool)
        if null is not None:
            stat = power - (null - np.min(null))
            allowed = np.max(stat) - stat <= threshold
        limit = det.alpha_upper_limit(amplitude[allowed], f.norm[allowed], scale, k)
        return min(limit, MAX_ALPHA_RAD)

    if null is not None:
        # The likelihood ratio with the unbalance profiled: the best fit with no
        # malalignment (unbalance and offsets fitted, at any spin) against the best
        # with it, on the scan's samples.
        grid_statistic = float(np.min(null) - np.min(null - power))
        profile = " with the unbalance profiled (its templates projected out)"
    else:
        grid_statistic = float(np.max(power))
        profile = ""
    if f.basis is not None:
        method = (
            f"likelihood ratio, maximum over {where()}{profile}; null distribution by Monte "
            f"Carlo over the scan's templates (rank {f.basis.shape[1]})"
        )
        found = det.calibrated(grid_statistic, k, f.basis, upper, method)
    else:
        length, area = det.metric_extent(f.overlap_spin, f.overlap_ignition, f.overlap_diagonal)
        method = (
            f"likelihood ratio, chi-square({k}) field over {where()}{profile} "
            "(Euler characteristic)"
        )
        found = det.detect(grid_statistic, k, length, area, None, method)
        if not found.detected:
            found = det.detect(grid_statistic, k, length, area, upper(found.threshold), method)
    confidence = None
    if found.detected and "spin" in problem.free and found.threshold is not None:
        confidence = det.confidence_set(q, f.norm, scale, s.field_spins, k, found.threshold, null)
    return found, confidence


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
                problem.setup.start,
            )
            onset = float(shifted[2]) if len(shifted) > 2 else curve.onset
            trial.values = dict(problem.values, ignition_time=onset)
            sides.append(trial.residual(x))
        columns.append((sides[0] - sides[1]) / (2 * sd))
    gain = -np.linalg.pinv(jacobian) @ np.stack(columns, axis=1)
    return gain @ curve.covariance @ gain.T
