"""``malinv study``: a Monte Carlo of the estimators at design points.

At each design point (a spin of a planned test), :func:`study` simulates ``runs``
noisy tracks of the missile (optionally with a budget term perturbed in the truth, as
:func:`malinv.planning.design.perturbed` does, while the fit assumes the nominal missile),
estimates them through the batch layer (:func:`malinv.fit_many`: ``workers``, or any
``executor`` such as Dask's), and reports per parameter

- the bias (mean error) and its standard error;
- the scatter (standard deviation of the estimates) against the Cramér-Rao bound at
  the truth, and against the least-squares fit's own linearised scatter (the same as
  the bound for white noise, larger for correlated noise);
- the mean reported standard error over the scatter (1 when the reported
  uncertainties are honest), plain and Newey-West;
- the coverage of the 95% intervals (estimate +- t(0.975, dof) stderr), plain and
  Newey-West;
- the detection rate (the fraction of runs that found a malalignment);

for the fit, the filter, or both. The truth may be an unbalanced missile
(``unbalance``: CG offsets in inches and tilts in rad; or ``unbalance_spread``: drawn
per design point from normal distributions of those standard deviations, seeded): the
estimators then estimate the unbalance when it is free (as the fit's default free set
says, or ``free``), and take the nominal missile's otherwise. The camera noise is
white, or stationary AR(1) (``noise_rho``) with the same marginal standard deviation.
Every track's noise comes from ``numpy.random.default_rng([seed, point, run])``: the
same seed, the same study, however the work is scheduled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import limits
from .._special import t_quantile
from ..dynamics.missile import Missile, load_missile
from ..dynamics.simulation import UNIT_SYSTEMS, default_times, sample_count
from ..errors import InputError
from ..io.track import MIN_SAMPLES, Track
from ..parameters import (
    BALANCED_FREE,
    MAX_CG_OFFSET_M,
    MAX_TILT_RAD,
    UNBALANCE,
    check_value,
    expand_names,
    is_length,
    unit_of,
)
from ..units import INCH_M
from .design import Setting, check_sizes, true_track

SEED = 20261216
FAR = 10.0  # an error beyond this many bounds is off the optimum, not noise
ESTIMATORS = ("fit", "filter", "both")


@dataclass(frozen=True)
class Line:
    """One parameter at one design point, for one estimator.

    Attributes
    ----------
    spin, estimator, parameter
        The design point's spin (rev/s), ``fit`` or ``filter``, the parameter.
    truth
        Its true value (SI; spin rev/s).
    bias, bias_se
        Mean error and its standard error.
    sd, crb, ls_sd
        Standard deviation of the estimates, the Cramér-Rao bound at the truth, and
        the least-squares estimate's linearised standard deviation (``crb`` for white
        noise).
    robust_sd
        1.4826 times the median absolute deviation of the estimates (insensitive to a
        few runs off the global optimum).
    far
        Runs whose error exceeds ``FAR`` bounds.
    mean_stderr, mean_stderr_hac
        Mean reported standard error, plain and Newey-West (nan where not reported).
    coverage, coverage_hac
        Fraction of the runs whose 95% interval (plain, Newey-West) holds the truth.
    detected
        Fraction of the runs that detected a malalignment.
    runs, failed
        Runs estimated, and runs that failed (an error row).
    """

    spin: float
    estimator: str
    parameter: str
    truth: float
    bias: float
    bias_se: float
    sd: float
    crb: float
    robust_sd: float
    far: int
    coverage: float
    detected: float
    runs: int
    failed: int
    ls_sd: float = math.nan
    mean_stderr: float = math.nan
    mean_stderr_hac: float = math.nan
    coverage_hac: float = math.nan

    @property
    def ratio(self) -> float:
        """Scatter over the bound."""
        return self.sd / self.crb if self.crb > 0 else math.nan

    @property
    def honesty(self) -> float:
        """Mean reported standard error over the scatter (1: honest)."""
        return self.mean_stderr / self.sd if self.sd > 0 else math.nan


@dataclass
class StudyResult:
    """The lines of a study, its settings, every run's errors (``errors[spin,
    estimator]``: (runs, parameters), in ``settings["free"]`` order, SI) and every
    run's batch record (``records[spin, estimator]``, as
    :meth:`malinv.BatchResult.to_records`)."""

    missile: str
    settings: dict
    lines: list[Line] = field(default_factory=list)
    errors: dict = field(default_factory=dict)
    records: dict = field(default_factory=dict)

    def line(self, spin: float, parameter: str, estimator: str = "fit") -> Line:
        """The line of one design point, parameter and estimator."""
        return next(x for x in self.lines if x.spin == spin and x.parameter == parameter
                    and x.estimator == estimator)  # fmt: skip

    def to_dict(self) -> dict:
        """The JSON of ``malinv study --json``."""
        return {
            "missile": self.missile,
            "settings": self.settings,
            "lines": [
                dict(vars(x), ratio=x.ratio, honesty=x.honesty, unit=unit_of(x.parameter, "m"))
                for x in self.lines
            ],
        }

    def report(self) -> str:
        """A text table (:func:`malinv.presentation.reports.study_report`)."""
        from ..presentation.reports import study_report

        return study_report(self)


def tracks_for(
    missile: Missile, setting: Setting, noise_in: float, runs: int, seed: int, point: int,
    perturb: dict[str, float], units: str = "consistent", noise_rho: float = 0.0,
) -> list[Track]:  # fmt: skip
    """The noisy tracks of one design point (the truth perturbed by ``perturb``; the
    noise white, or AR(1) of lag-one correlation ``noise_rho`` and the same marginal
    standard deviation ``noise_in``, in)."""
    from scipy.signal import lfilter

    t, x0, y0 = true_track(missile, setting, perturb, units)
    sigma = noise_in * INCH_M
    out = []
    for k in range(runs):
        rng = np.random.default_rng([seed, point, k])
        noise = sigma * rng.standard_normal((2, len(t)))
        if noise_rho:  # stationary from the first sample
            start = sigma * rng.standard_normal(2)
            gain = [math.sqrt(1.0 - noise_rho**2)]
            for j in range(2):
                noise[j], _ = lfilter(gain, [1.0, -noise_rho], noise[j], zi=[noise_rho * start[j]])
        out.append(Track(t, x0 + noise[0], y0 + noise[1], "in",
                         source=f"<study spin {setting.spin:g} run {k}>"))  # fmt: skip
    return out


def study(
    missile: Missile | str = "report-typical",
    spins=(5.3,),
    alpha: float = 3e-3,
    phase: float = 0.7,
    rate_hz: float = 1000.0,
    duration_s: float = 1.2,
    noise_in: float = 0.02,
    runs: int = 200,
    seed: int = SEED,
    estimator: str = "fit",
    free: tuple[str, ...] | list[str] = (),
    perturb: dict[str, float] | None = None,
    workers: int = 1,
    executor=None,
    progress=None,
    units: str = "consistent",
    ignition_time: float = 0.0,
    offset_in: tuple[float, float] = (0.0, 0.0),
    noise_rho: float = 0.0,
    unbalance: dict[str, float] | None = None,
    unbalance_spread: tuple[float, float] | None = None,
) -> StudyResult:
    """A Monte Carlo at each spin (see the module docstring).

    Parameters
    ----------
    missile
        The missile (the fit's model; the truth too unless ``perturb``).
    spins, alpha, phase, rate_hz, duration_s, noise_in
        The design points' spins (rev/s), the truth (rad), the camera (Hz, s, in).
    runs, seed
        Tracks per point, and the seed of their noise.
    estimator
        ``"fit"``, ``"filter"`` or ``"both"``.
    free
        Parameters freed besides alpha, phase and spin.
    perturb
        Budget terms (name to size, in the term's unit) applied to the truth only.
    workers, executor, progress
        As for :func:`malinv.fit_many`; ``progress=True`` draws one bar per design point
        and estimator, labelled with them.
    units
        The model's arithmetic, for the truth and the fit.
    ignition_time, offset_in
        The true ignition time (s) and track offset (x, y; in); free them (``free``)
        to estimate them.
    noise_rho
        Lag-one correlation of the camera noise (stationary AR(1)); 0 is white.
    unbalance
        The true unbalance: ``cg_offset_x``, ``cg_offset_y`` (in), ``tilt_x``,
        ``tilt_y`` (rad); the rest zero. The estimators' missile stays the nominal one.
    unbalance_spread
        (CG offset in, tilt rad): instead, each design point's true unbalance drawn
        from zero-mean normal distributions of these standard deviations, from
        ``numpy.random.default_rng([seed, point, 2**31])``.

    Raises
    ------
    InputError
        A value outside its range (:mod:`malinv.limits`), or more samples to estimate
        than ``MAX_STUDY_SAMPLES``.
    """
    from ..batch import fit_many
    from .bounds import noise_covariances

    src = "study"
    estimator = limits.choice(estimator, ESTIMATORS, src, "estimator")
    runs = limits.whole(runs, src, "runs", limits.RUNS)
    seed = limits.whole(seed, src, "seed", limits.SEED)
    spins = limits.values(spins, src, "spins", limits.SPIN)
    alpha = limits.ALPHA.check(alpha, src, "alpha")
    phase = limits.PHASE.check(phase, src, "phase")
    rate_hz = limits.RATE.check(rate_hz, src, "rate_hz")
    duration_s = limits.DURATION.check(duration_s, src, "duration_s")
    noise_in = limits.NOISE.check(noise_in, src, "noise_in", INCH_M, "in")
    noise_rho = limits.NOISE_RHO.check(noise_rho, src, "noise_rho")
    units = limits.choice(units, UNIT_SYSTEMS, src, "units")
    count = sample_count(duration_s, rate_hz)
    where = f"{duration_s:g} s at {rate_hz:g} Hz"
    if count < MIN_SAMPLES:
        raise InputError(src, "rate_hz", f"{where} is {count} samples: a fit needs "
                         f"{MIN_SAMPLES}")  # fmt: skip
    limits.samples(count, src, "rate_hz", what=f"the track of {where}")
    t = default_times(duration_s, rate_hz)
    ignition_time = limits.ignition(ignition_time, 0.0, float(t[-1]), src, "ignition_time")
    offset_in = tuple(limits.OFFSET.check(v, src, "offset_in", INCH_M, "in")
                      for v in limits.pair(offset_in, src, "offset_in"))  # fmt: skip
    perturb = check_sizes(perturb, src, "perturb")
    free = limits.names(free, src, "free")
    names = expand_names(list(BALANCED_FREE) + free, src, "free")
    kinds = ("fit", "filter") if estimator == "both" else (estimator,)
    total = runs * len(spins) * len(kinds) * len(t)
    limits.samples(total, src, "runs", limits.MAX_STUDY_SAMPLES,
                   f"the {runs * len(spins) * len(kinds)} tracks to estimate (fewer runs, "
                   "spins or samples)")  # fmt: skip
    jobs = workers if isinstance(workers, int) and not isinstance(workers, bool) else 1
    cpu_s = sum(limits.work_seconds(k, len(t), runs, s) for k in kinds for s in spins)
    n_tracks = runs * len(spins) * len(kinds)
    limits.announce(cpu_s, f"study of {n_tracks} tracks of {len(t)} samples", jobs)
    m = load_missile(missile)
    true_unbalance = _unbalance_in(unbalance)
    if unbalance_spread is not None:
        spread = tuple(float(v) for v in unbalance_spread)
        most = (MAX_CG_OFFSET_M / INCH_M, MAX_TILT_RAD)
        if (
            unbalance
            or len(spread) != 2
            or not all(
                math.isfinite(v) and 0 <= v <= top for v, top in zip(spread, most, strict=False)
            )
        ):
            raise InputError("study", "unbalance_spread", f"expected two sizes >= 0 (CG offset "
                             f"in, at most {most[0]:.3g}; tilt rad, at most {most[1]:g}), and no "
                             "unbalance values with it")  # fmt: skip
    # The study fits a balanced missile (its unbalance at the missile file's values)
    # unless ``free`` names the unbalance: the bound it compares with is the same.
    held = {
        name: value / (INCH_M if is_length(name) else 1.0)
        for name, value in m.unbalance.items()
        if name not in names
    }
    result = StudyResult(m.name, {
        "spins": spins, "alpha": alpha, "phase": phase, "rate_hz": rate_hz,
        "duration_s": duration_s, "noise_in": noise_in, "runs": runs, "seed": seed,
        "estimator": estimator, "free": names, "perturb": perturb, "units": units,
        "ignition_time": ignition_time, "offset_in": list(offset_in), "noise_rho": noise_rho,
        "unbalance": dict(true_unbalance), "unbalance_spread": (
            None if unbalance_spread is None else list(unbalance_spread)),
        "unbalance_truth": [],
    })  # fmt: skip
    offset_m = (offset_in[0] * INCH_M, offset_in[1] * INCH_M)
    for point, spin in enumerate(spins):
        setting = Setting(spin, rate_hz, duration_s, alpha, phase, ignition_time, offset_m)
        point_unbalance = dict(true_unbalance)
        if unbalance_spread is not None:
            point_unbalance = draw_unbalance(unbalance_spread, seed, point)
        result.settings["unbalance_truth"].append(point_unbalance)
        si = {k: v * (INCH_M if is_length(k) else 1.0) for k, v in point_unbalance.items()}
        cg = (si.get("cg_offset_x", 0.0), si.get("cg_offset_y", 0.0))
        true_m = m.with_options(
            cg_offset_m=cg, tilt_rad=(si.get("tilt_x", 0.0), si.get("tilt_y", 0.0))
        )
        tracks = tracks_for(true_m, setting, noise_in, runs, seed, point, perturb, units,
                            noise_rho)  # fmt: skip
        truth = dict(setting.values(), **{k: si.get(k, 0.0) for k in UNBALANCE})
        _, crb, ls = noise_covariances(setting.times(), truth, noise_in * INCH_M, m, names,
                                       units, noise_rho)  # fmt: skip
        q = t_quantile(2 * len(setting.times()) - len(names))
        for kind in kinds:
            label = f"malinv study: {spin:g} rev/s, {kind}" if progress is True else progress
            batch = fit_many(tracks, missile=m, free=free, fixed=held, estimator=kind,
                             workers=workers, executor=executor, progress=label,
                             units=units)  # fmt: skip
            rows = batch.to_records()
            ok = [r for r in rows if r["status"] == "ok"]
            table = []
            for j, name in enumerate(names):
                bound = math.sqrt(max(crb[j, j], 0.0))
                stats = _statistics(ok, name, truth[name], bound, q)
                table.append(stats.pop("errors"))
                result.lines.append(Line(spin, kind, name, truth[name], crb=bound,
                                         ls_sd=math.sqrt(max(ls[j, j], 0.0)), runs=len(ok),
                                         failed=len(rows) - len(ok), **stats))  # fmt: skip
            result.errors[spin, kind] = np.stack(table, axis=1)
            result.records[spin, kind] = rows
    return result


def draw_unbalance(spread: tuple[float, float], seed: int, point: int) -> dict[str, float]:
    """A design point's true unbalance drawn from zero-mean normal distributions of
    standard deviations ``spread`` (CG offset in, tilt rad), from
    ``numpy.random.default_rng([seed, point, 2**31])`` (apart from the tracks' noise)."""
    cg, tilt = spread
    draws = np.random.default_rng([seed, point, 2**31]).standard_normal(4)
    draws *= np.array([cg, cg, tilt, tilt])
    return dict(zip(UNBALANCE, (float(v) for v in draws), strict=True))


def _unbalance_in(values: dict[str, float] | None) -> dict[str, float]:
    """The study's true unbalance, checked (CG offsets in inches, tilts in rad)."""
    out = {}
    for name, value in (values or {}).items():
        if name not in UNBALANCE:
            raise InputError("study", "unbalance", f"{name} is not an unbalance parameter")
        out[name] = check_value(name, value, "study", f"unbalance {name}", INCH_M)
    return out


def _statistics(ok: list[dict], name: str, truth: float, bound: float, q: float) -> dict:
    """The statistics of one parameter over the runs that succeeded (records in the
    track's units: offsets and CG offsets in inches, converted to m here)."""
    scale = INCH_M if is_length(name) else 1.0

    def column(key: str) -> np.ndarray:
        return np.array([np.nan if r[key] is None else r[key] for r in ok], dtype=float) * scale

    err = column(name) - truth
    if name == "phase":
        err = (err + math.pi) % (2 * math.pi) - math.pi
    se, se_hac = column(f"{name}_stderr"), column(f"{name}_stderr_hac")
    n = len(err)
    if n == 0:
        nan = math.nan
        return dict(errors=err, bias=nan, bias_se=nan, sd=nan, robust_sd=nan, far=0,
                    coverage=nan, detected=nan, mean_stderr=nan, mean_stderr_hac=nan,
                    coverage_hac=nan)  # fmt: skip
    sd = float(np.std(err, ddof=1)) if n > 1 else math.nan

    def mean(values: np.ndarray) -> float:
        return float(np.mean(values)) if np.all(np.isfinite(values)) else math.nan

    covered_hac = np.abs(err) <= q * se_hac
    return dict(
        errors=err,
        bias=float(np.mean(err)),
        bias_se=sd / math.sqrt(n),
        sd=sd,
        robust_sd=1.4826 * float(np.median(np.abs(err - np.median(err)))),
        far=int(np.sum(np.abs(err) > FAR * bound)),
        coverage=float(np.mean(np.abs(err) <= q * se)),
        detected=float(np.mean([bool(r["detected"]) for r in ok])),
        mean_stderr=mean(se),
        mean_stderr_hac=mean(se_hac),
        coverage_hac=float(np.mean(covered_hac)) if np.any(np.isfinite(se_hac)) else math.nan,
    )
