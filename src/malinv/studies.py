"""``malinv study``: a Monte Carlo of the estimators at design points.

At each design point (a spin of a planned test), :func:`study` simulates ``runs``
noisy tracks of the missile (optionally with a budget term perturbed in the truth, as
:func:`malinv.planning.perturbed` does, while the fit assumes the nominal missile),
estimates them through the batch layer (:func:`malinv.fit_many`: ``workers``, or any
``executor`` such as Dask's), and reports per parameter

- the bias (mean error) and its standard error;
- the scatter (standard deviation of the estimates) against the Cramér-Rao bound at
  the truth;
- the coverage of the 95% intervals (estimate +- t(0.975, dof) stderr);
- the detection rate (the fraction of runs that found a malalignment);

for the fit, the filter, or both. Every track's noise comes from
``numpy.random.default_rng([seed, point, run])``: the same seed, the same study,
however the work is scheduled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ._special import t_quantile
from .errors import InputError
from .missile import Missile, load_missile
from .parameters import DEFAULT_FREE, expand_names
from .planning import TERMS, Setting, perturbed
from .simulation import simulate
from .track import Track
from .units import INCH_M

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
    sd, crb
        Standard deviation of the estimates, and the Cramér-Rao bound at the truth.
    robust_sd
        1.4826 times the median absolute deviation of the estimates (insensitive to a
        few runs off the global optimum).
    far
        Runs whose error exceeds ``FAR`` bounds.
    coverage
        Fraction of the runs whose 95% interval holds the truth.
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

    @property
    def ratio(self) -> float:
        """Scatter over the bound."""
        return self.sd / self.crb if self.crb > 0 else math.nan


@dataclass
class StudyResult:
    """The lines of a study, its settings, and every run's errors
    (``errors[spin, estimator]``: (runs, parameters), in ``settings["free"]`` order)."""

    missile: str
    settings: dict
    lines: list[Line] = field(default_factory=list)
    errors: dict = field(default_factory=dict)

    def line(self, spin: float, parameter: str, estimator: str = "fit") -> Line:
        """The line of one design point, parameter and estimator."""
        return next(x for x in self.lines if x.spin == spin and x.parameter == parameter
                    and x.estimator == estimator)  # fmt: skip

    def to_dict(self) -> dict:
        """The JSON of ``malinv study --json``."""
        return {
            "missile": self.missile,
            "settings": self.settings,
            "lines": [dict(vars(x), ratio=x.ratio) for x in self.lines],
        }

    def report(self) -> str:
        """A text table."""
        s = self.settings
        perturb = ", ".join(f"{k} {v:g}" for k, v in s["perturb"].items()) or "none"
        out = [
            f"malinv study: missile {self.missile}, alpha {s['alpha'] * 1e3:g} mrad, phase "
            f"{s['phase']:g} rad, {s['rate_hz']:g} Hz for {s['duration_s']:g} s, noise "
            f"{s['noise_in']:g} in, {s['runs']} runs per point, seed {s['seed']}; truth "
            f"perturbed: {perturb}",
            "",
            f"  {'spin':>6} {'estimator':<9} {'parameter':<10} {'bias':>11} {'+/-':>10} "
            f"{'sd':>10} {'bound':>10} {'sd/bound':>8} {'cover95':>7} {'detect':>6} {'failed':>6}",
        ]
        for x in self.lines:
            out.append(
                f"  {x.spin:>6g} {x.estimator:<9} {x.parameter:<10} {x.bias:>11.3g} "
                f"{x.bias_se:>10.2g} {x.sd:>10.3g} {x.crb:>10.3g} {x.ratio:>8.3f} "
                f"{100 * x.coverage:>6.1f}% {100 * x.detected:>5.0f}% {x.failed:>6d}"
            )
        out.append("")
        out.append("  (alpha and phase in rad, spin in rev/s, offsets in m, times in s)")
        return "\n".join(out)


def tracks_for(
    missile: Missile, setting: Setting, noise_in: float, runs: int, seed: int, point: int,
    perturb: dict[str, float], units: str = "consistent",
) -> list[Track]:  # fmt: skip
    """The noisy tracks of one design point (the truth perturbed by ``perturb``)."""
    truth_missile, changes = missile, {}
    scale, rotation = 1.0, 0.0
    for term, size in perturb.items():
        truth_missile, more, (s, r) = perturbed(truth_missile, term, size)
        changes.update(more)
        scale, rotation = scale * s, rotation + r
    t = setting.times()
    run = simulate(truth_missile, setting.alpha, setting.phase, setting.spin, t=t,
                   ignition_time=changes.get("ignition_time", 0.0), units=units)  # fmt: skip
    c, s_ = math.cos(rotation), math.sin(rotation)
    x0 = scale * (c * run.x - s_ * run.y)
    y0 = scale * (s_ * run.x + c * run.y)
    sigma = noise_in * INCH_M
    out = []
    for k in range(runs):
        rng = np.random.default_rng([seed, point, k])
        noise = rng.normal(0.0, sigma, size=(2, len(t)))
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
        As for :func:`malinv.fit_many`.
    units
        The model's arithmetic, for the truth and the fit.
    """
    from .batch import fit_many
    from .fitting import cramer_rao

    m = load_missile(missile)
    if estimator not in ESTIMATORS:
        raise InputError("study", "estimator", f"expected one of {', '.join(ESTIMATORS)}")
    if not (isinstance(runs, int) and 2 <= runs <= 1_000_000):
        raise InputError("study", "runs", f"expected a whole number from 2, got {runs!r}")
    if not (math.isfinite(noise_in) and noise_in > 0):
        raise InputError("study", "noise", f"must be a positive number, got {noise_in!r}")
    if not 0 <= alpha <= 0.2:
        raise InputError("study", "alpha", f"{alpha:g} is outside 0 to 0.2 rad")
    perturb = dict(perturb or {})
    for term in perturb:
        if term not in TERMS:
            raise InputError("study", "perturb", f"unknown term {term!r}")
    names = expand_names(list(DEFAULT_FREE) + list(free), "study", "free")
    spins = [float(s) for s in np.atleast_1d(spins)]
    result = StudyResult(m.name, {
        "spins": spins, "alpha": alpha, "phase": phase, "rate_hz": rate_hz,
        "duration_s": duration_s, "noise_in": noise_in, "runs": runs, "seed": seed,
        "estimator": estimator, "free": names, "perturb": perturb, "units": units,
    })  # fmt: skip
    kinds = ("fit", "filter") if estimator == "both" else (estimator,)
    for point, spin in enumerate(spins):
        setting = Setting(spin, rate_hz, duration_s, alpha, phase)
        tracks = tracks_for(m, setting, noise_in, runs, seed, point, perturb, units)
        truth = setting.values()
        crb = cramer_rao(setting.times(), truth, noise_in * INCH_M, m, names, units)
        for kind in kinds:
            batch = fit_many(tracks, missile=m, free=free, estimator=kind, workers=workers,
                             executor=executor, progress=progress, units=units)  # fmt: skip
            rows = batch.to_records()
            ok = [r for r in rows if r["status"] == "ok"]
            dof = 2 * len(setting.times()) - len(names)
            q = t_quantile(dof)
            table = []
            for name in names:
                err = np.array([r[name] - truth[name] for r in ok], dtype=float)
                if name == "phase":
                    err = (err + math.pi) % (2 * math.pi) - math.pi
                se = np.array([np.nan if r[f"{name}_stderr"] is None else r[f"{name}_stderr"]
                               for r in ok], dtype=float)  # fmt: skip
                n = len(err)
                table.append(err)
                mad = float(np.median(np.abs(err - np.median(err)))) if n else math.nan
                result.lines.append(Line(
                    spin, kind, name, truth[name],
                    float(np.mean(err)) if n else math.nan,
                    float(np.std(err, ddof=1) / math.sqrt(n)) if n > 1 else math.nan,
                    float(np.std(err, ddof=1)) if n > 1 else math.nan,
                    crb[name], 1.4826 * mad, int(np.sum(np.abs(err) > FAR * crb[name])),
                    float(np.mean(np.abs(err) <= q * se)) if n else math.nan,
                    float(np.mean([bool(r["detected"]) for r in ok])) if n else math.nan,
                    n, len(rows) - n,
                ))  # fmt: skip
            result.errors[spin, kind] = np.stack(table, axis=1)
    return result
