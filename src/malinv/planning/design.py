"""``malinv design``: plan a test before firing.

For a missile and a planned test (spins, frame rates, durations, camera noise,
expected alpha), :func:`design` reports

- **precision**: the Cramér-Rao bound of every free parameter at each setting
  (:func:`malinv.planning.bounds.cramer_rao`, white camera noise on x and y);
- **the error budget**: for each quantity the user may not know exactly, the bias it
  causes in alpha, phase and spin when the fit assumes the nominal value. It is
  computed the honest way: a noise-free track is simulated with the quantity
  perturbed by its stated size, and fitted with the nominal model by a local fit
  started at the truth (:func:`malinv.estimation.fitting.local_fit`): the bias is where the fit
  lands, minus the truth;
- **a verdict**: the total (the bound and the biases added in quadrature, each bias
  taken as a one-sigma uncertainty) and the term that dominates it;
- **the excursion**: the largest nozzle excursion and nutation over the alpha range,
  against the stand's ring radius;
- **the unbalance**: alpha's bound with the four unbalance parameters estimated and
  with them fixed (known), at every setting, and at each budget spin what
  :data:`PRE_IGNITION_S` of spin before the ignition buy (the track then starts that
  long before the ignition). The unbalance terms of the budget (``cg_offset``,
  ``tilt``) are also fitted with the unbalance estimated: the bias an estimated
  unbalance leaves. The verdict says "balance the missile" only when even an
  estimated unbalance dominates: its residual bias is the largest term, or
  estimating it costs more than :data:`BALANCE_RATIO` times the balanced bound.

The budget's terms and their default sizes are in :data:`BUDGET`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .. import _progress, limits
from .._threads import one_thread
from ..dynamics.missile import Missile, Table, load_missile
from ..dynamics.simulation import UNIT_SYSTEMS, default_times, sample_count, simulate
from ..errors import InputError
from ..io.track import MIN_SAMPLES, Track
from ..limits import Range, decimal
from ..parameters import BALANCED_FREE, DEFAULT_VALUES, UNBALANCE, expand_names
from ..units import INCH_M


@dataclass(frozen=True)
class Term:
    """A budget term: what it perturbs, its default size and the size's unit, what a
    test limited by it is called, what to do about it, and the largest size it takes
    (in its unit)."""

    name: str
    size: float
    unit: str
    what: str
    advice: str
    limited: str = ""
    most: float = 1.0


BUDGET = (
    Term("thrust_level", 0.01, "fraction", "the thrust curve x (1 + size)",
         "log the load cell (malinv's measured thrust)", "thrust", 0.5),
    Term("thrust_timing", 0.001, "s", "the thrust curve later by size (the mass tables not)",
         "measure the thrust curve's timing (a load cell)", "thrust-timing", 0.1),
    Term("ignition_time", 0.001, "s", "the ignition later by size",
         "log the trigger, or fit the ignition time (--free ignition_time)", "ignition-time",
         0.1),
    Term("transverse_inertia", 0.01, "fraction", "the transverse inertia x (1 + size)",
         "measure the transverse inertia", "inertia", 0.5),
    Term("roll_inertia", 0.01, "fraction", "the roll inertia x (1 + size)",
         "measure the roll inertia", "roll-inertia", 0.5),
    Term("static_moment", 0.01, "fraction", "the static moment (weight x CG) x (1 + size)",
         "weigh the missile and locate its CG", "static-moment", 0.5),
    Term("thrust_arm", 0.1, "in", "the thrust arm longer by size",
         "measure the nozzle's distance from the pivot", "geometry", 10.0),
    Term("nozzle_distance", 0.1, "in", "the tracked point farther from the pivot by size",
         "measure where the camera's target sits", "geometry", 10.0),
    Term("pivot_damping", math.nan, "N m s",
         "transverse pivot damping added (default: the missile file's level)",
         "measure the pivot's damping, or free it", "damping", 1000.0),
    Term("pivot_friction", math.nan, "N m",
         "pivot friction torque added (default: the missile file's level)",
         "measure the pivot's friction", "friction", 1000.0),
    Term("cg_offset", 0.01, "in", "the CG off the axis by size (static unbalance, along x')",
         "estimate the unbalance (--free unbalance)", "unbalance", 1.0),
    Term("tilt", 0.05, "mrad",
         "the principal axes tilted by size about x' (dynamic unbalance, couple unbalance)",
         "estimate the unbalance (--free unbalance)", "unbalance", 50.0),
    Term("camera_scale", 0.005, "fraction", "the camera's scale x (1 + size)",
         "calibrate the camera's scale", "camera-scale", 0.5),
    Term("camera_rotation", 1.0, "deg", "the camera turned by size about the vertical",
         "align the camera (or free the phase's zero by a reference mark)", "camera-alignment",
         90.0),
)  # fmt: skip
TERMS = {t.name: t for t in BUDGET}
CAMERA = "camera noise"
UNBALANCE_TERMS = ("cg_offset", "tilt")
PRE_IGNITION_S = (0.0, 0.2, 0.5, 1.0)  # spin before the ignition the design compares
# Estimating the unbalance may cost alpha's bound up to this factor before the verdict
# says to balance the missile instead.
BALANCE_RATIO = 3.0


def parse_sizes(text: str, source: str = "command line", where: str = "--budget") -> dict:
    """``NAME=SIZE,...`` overrides of the budget's sizes (in each term's unit)."""
    sizes: dict[str, float] = {}
    for item in (p.strip() for p in text.split(",") if p.strip()):
        name, sep, value = item.partition("=")
        if not sep or name.strip() not in TERMS:
            known = ", ".join(TERMS)
            raise InputError(source, where, f"expected NAME=SIZE with NAME one of {known}")
        name = name.strip()
        number = decimal(value)
        if number is None:
            raise InputError(source, where, f"{name}: {value[:40]!r} is not a number")
        if name in sizes:
            raise InputError(source, where, f"{name} is given twice")
        sizes[name] = check_size(name, number, source, where)
    return sizes


def check_size(name: str, size: object, source: str, where: str) -> float:
    """A budget term's size: a number from 0 to the term's largest, in its unit."""
    term = TERMS[name]
    limits = Range(f"{name} size", 0.0, term.most, term.unit)
    return limits.check(size, source, f"{where} {name}")


def check_sizes(sizes: object, source: str, where: str) -> dict[str, float]:
    """``{term: size}`` checked: known terms, each size in its range."""
    if sizes is None:
        return {}
    if not isinstance(sizes, Mapping):
        raise InputError(source, where, f"expected a dict of term: size, got {sizes!r:.40}")
    out = {}
    for name, size in sizes.items():
        if not isinstance(name, str) or name not in TERMS:
            raise InputError(source, where, f"unknown term {name!r:.40} "
                             f"(terms: {', '.join(TERMS)})")  # fmt: skip
        out[name] = check_size(name, size, source, where)
    return out


def _size(term: Term, missile: Missile, sizes: dict[str, float]) -> float:
    if term.name in sizes:
        return float(sizes[term.name])
    if term.name == "pivot_damping":
        return missile.transverse_damping_n_m_s
    if term.name == "pivot_friction":
        return missile.friction_torque_n_m
    return term.size


def _scaled(table: Table, factor: float) -> Table:
    return Table(table.time_s, table.value * factor, table.hold)


def perturbed(missile: Missile, term: str, size: float) -> tuple[Missile, dict, tuple]:
    """The true missile, the parameter changes and the camera's (scale, rotation) of a
    budget term at ``size`` (in the term's unit)."""
    m, changes, camera = missile, {}, (1.0, 0.0)
    if term == "thrust_level":
        m = replace(m, thrust_n=_scaled(m.thrust_n, 1 + size))
    elif term == "thrust_timing":
        m = replace(m, thrust_n=Table(m.thrust_n.time_s + size, m.thrust_n.value, m.thrust_n.hold))
    elif term == "ignition_time":
        changes["ignition_time"] = size
    elif term == "transverse_inertia":
        m = replace(m, transverse_inertia_kg_m2=_scaled(m.transverse_inertia_kg_m2, 1 + size))
    elif term == "roll_inertia":
        m = replace(m, roll_inertia_kg_m2=_scaled(m.roll_inertia_kg_m2, 1 + size))
    elif term == "static_moment":
        if m.static_moment_poly_n_m is not None:
            poly = tuple(c * (1 + size) for c in m.static_moment_poly_n_m)
            m = replace(m, static_moment_poly_n_m=poly)
        else:
            m = replace(m, cg_z_m=_scaled(m.cg_z_m, 1 + size))
    elif term == "thrust_arm":
        m = replace(m, thrust_arm_m=m.thrust_arm_m + size * INCH_M)
    elif term == "nozzle_distance":
        sign = -1.0 if m.nozzle_z_m < 0 else 1.0
        m = replace(m, nozzle_z_m=m.nozzle_z_m + sign * size * INCH_M)
    elif term == "pivot_damping":
        m = replace(m, transverse_damping_n_m_s=m.transverse_damping_n_m_s + size)
    elif term == "pivot_friction":
        m = replace(m, friction_torque_n_m=m.friction_torque_n_m + size)
    elif term == "cg_offset":
        m = replace(m, cg_offset_m=(m.cg_offset_m[0] + size * INCH_M, m.cg_offset_m[1]))
    elif term == "tilt":
        m = replace(m, tilt_rad=(m.tilt_rad[0] + size * 1e-3, m.tilt_rad[1]))
    elif term == "camera_scale":
        camera = (1 + size, 0.0)
    elif term == "camera_rotation":
        camera = (1.0, math.radians(size))
    else:
        raise InputError("design", "budget", f"unknown term {term!r}")
    return m, changes, camera


@dataclass(frozen=True)
class Setting:
    """A planned test: spin (rev/s), frame rate (Hz), duration (s), expected alpha
    (rad) and phase (rad); the ignition time (s) and the track's offset (x, y; m)."""

    spin: float
    rate_hz: float
    duration_s: float
    alpha: float
    phase: float = 0.0
    ignition_time: float = 0.0
    offset_m: tuple[float, float] = (0.0, 0.0)

    def times(self) -> np.ndarray:
        """The sample times, s."""
        return default_times(self.duration_s, self.rate_hz)

    def values(self) -> dict[str, float]:
        """The truth at this setting (SI)."""
        return dict(DEFAULT_VALUES, alpha=self.alpha, phase=self.phase, spin=self.spin,
                    ignition_time=self.ignition_time, offset_x=self.offset_m[0],
                    offset_y=self.offset_m[1])  # fmt: skip


def true_track(
    missile: Missile, setting: Setting, perturb: dict[str, float], units: str = "consistent"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The noise-free track of ``setting`` with the budget terms ``perturb`` (name to
    size, in the term's unit) applied to the truth.

    Returns
    -------
    t, x, y
        Sample times (s) and the nozzle position the camera sees (m).
    """
    m, ignition, scale, rotation = missile, setting.ignition_time, 1.0, 0.0
    for term, size in perturb.items():
        m, changes, (s, r) = perturbed(m, term, size)
        ignition += changes.get("ignition_time", 0.0)
        scale, rotation = scale * s, rotation + r
    t = setting.times()
    run = simulate(m, setting.alpha, setting.phase, setting.spin, t=t, ignition_time=ignition,
                   units=units)  # fmt: skip
    c, s_ = math.cos(rotation), math.sin(rotation)
    x = scale * (c * run.x - s_ * run.y) + setting.offset_m[0]
    y = scale * (s_ * run.x + c * run.y) + setting.offset_m[1]
    return t, x, y


def _bias(
    missile: Missile, setting: Setting, term: str, size: float, free: list[str], units: str
) -> dict[str, float]:
    """Where the nominal fit of a noise-free perturbed track lands, minus the truth."""
    from ..estimation.fitting import local_fit

    truth = setting.values()
    t, x, y = true_track(missile, setting, {term: size}, units)
    track = Track(t, x, y, "in", source=f"<budget {term}>")
    extra = [n for n in free if n not in BALANCED_FREE]
    sol = local_fit(track, truth, missile, extra, units=units, default_free=BALANCED_FREE,
                    caller="design")  # fmt: skip
    names = expand_names(list(BALANCED_FREE) + free, "design", "free")
    fitted = dict(truth, **dict(zip(names, sol.x, strict=True)))
    if fitted["alpha"] < 0:  # the same track: (alpha, phase) ~ (-alpha, phase + pi)
        fitted["alpha"], fitted["phase"] = -fitted["alpha"], fitted["phase"] + math.pi
    out = {n: fitted[n] - truth[n] for n in names}
    if "phase" in out:
        out["phase"] = math.remainder(out["phase"], 2 * math.pi)
    return out, float(np.sqrt(np.mean(sol.residual**2)))


SHOWS = 0.2  # a misfit above this fraction of the camera noise fails the goodness of fit


@dataclass(frozen=True)
class BudgetLine:
    """One term of the error budget: its size, the biases it causes (SI; spin in
    rev/s), and the rms of the misfit it leaves in the nominal fit (in): above
    ``SHOWS`` times the camera noise the fit's goodness-of-fit tests flag it (the
    error shows); below, it is silent. ``bias_estimated``: for an unbalance term
    when the design's free set holds no unbalance, the biases with the unbalance
    estimated (None otherwise: ``bias`` is then with it estimated)."""

    term: str
    size: float
    unit: str
    bias: dict[str, float]
    misfit_in: float = 0.0
    shows: bool = False
    bias_estimated: dict[str, float] | None = None


@dataclass
class DesignResult:
    """What :func:`design` found.

    Attributes
    ----------
    missile
        The missile's name.
    noise_in
        The camera's noise, in.
    free
        The free parameters.
    precision
        One dict per setting: ``spin``, ``rate_hz``, ``duration_s``, ``alpha``, the
        bound (standard deviation, SI; spin rev/s) of each free parameter (``crb``)
        and alpha's bound with the unbalance estimated and fixed (``alpha_bound``:
        ``unbalance_free``, ``unbalance_fixed``, rad).
    budget
        Per spin of the budget (at the first rate, duration and alpha): its lines.
    verdict
        Per spin of the budget: the total uncertainty of alpha (rad), the dominant term and a
        sentence.
    excursion
        Per spin: the largest nozzle excursion (in) and nutation (rad) at the largest
        alpha, and the ring's clearance (in; negative: it hits).
    ring_radius_in
        The ring radius, in, or None.
    pre_ignition
        Per spin of the budget: one dict per spin time before the ignition
        (:data:`PRE_IGNITION_S`): ``before_s`` and alpha's bound with the unbalance
        estimated and fixed (rad).
    shows
        A budget term's misfit above this fraction of the camera noise fails the fit's
        goodness of fit (:data:`SHOWS`).
    """

    missile: str
    noise_in: float
    free: tuple[str, ...]
    precision: list[dict] = field(default_factory=list)
    budget: dict[float, list[BudgetLine]] = field(default_factory=dict)
    verdict: dict[float, dict] = field(default_factory=dict)
    excursion: dict[float, dict] = field(default_factory=dict)
    ring_radius_in: float | None = None
    pre_ignition: dict[float, list[dict]] = field(default_factory=dict)
    shows: float = SHOWS

    def to_dict(self) -> dict:
        """The JSON object of ``malinv design --json``."""
        return {
            "missile": self.missile,
            "noise": {"value": self.noise_in, "unit": "in"},
            "free": list(self.free),
            "precision": self.precision,
            "budget": [
                {
                    "spin": spin,
                    "terms": [
                        {
                            "term": b.term,
                            "size": b.size,
                            "unit": b.unit,
                            "bias": b.bias,
                            "misfit_in": b.misfit_in,
                            "shows_in_goodness_of_fit": b.shows,
                            "bias_unbalance_estimated": b.bias_estimated,
                        }
                        for b in lines
                    ],
                }
                for spin, lines in self.budget.items()
            ],
            "verdict": [dict(v, spin=spin) for spin, v in self.verdict.items()],
            "excursion": [dict(v, spin=spin) for spin, v in self.excursion.items()],
            "ring_radius_in": self.ring_radius_in,
            "pre_ignition": [
                {"spin": spin, "rows": rows} for spin, rows in self.pre_ignition.items()
            ],
        }

    def report(self) -> str:
        """A text report: the precision table, each spin's budget and verdict, the
        excursion (:func:`malinv.presentation.reports.design_report`)."""
        from ..presentation.reports import design_report

        return design_report(self)

    def plot(self, path: str | Path) -> Path:
        """The bound against spin and the budget as bars (PNG, PDF or SVG)."""
        from ..presentation.plots import design_figure, save_figure

        return save_figure(design_figure(self), path)


@one_thread
def design(
    missile: Missile | str = "report-typical",
    spins=(0.0,),
    rates_hz=(1000.0,),
    durations_s=(1.2,),
    noise_in: float = 0.02,
    alphas=(1e-3,),
    phase: float = 0.0,
    ring_radius_in: float | None = None,
    free: tuple[str, ...] | list[str] = (),
    sizes: dict[str, float] | None = None,
    units: str = "consistent",
    budget_spins=None,
    progress: bool | None = None,
) -> DesignResult:
    """Plan a test: precision, error budget, verdict and excursion (module docstring).

    Parameters
    ----------
    missile
        A :class:`~malinv.dynamics.missile.Missile`, a bundled name or a TOML path.
    spins, rates_hz, durations_s
        The settings to compare: initial spins (rev/s), frame rates (Hz), durations (s).
    noise_in
        The camera's noise, in (sigma on x and on y).
    alphas
        Expected malalignment(s), rad: the first for the budget, the largest for the
        excursion; the precision at each.
    phase
        Thrust phase, rad.
    ring_radius_in
        The stand's constraint ring radius at the nozzle, in.
    free
        Parameters freed besides alpha, phase and spin (as for :func:`malinv.fit`).
    sizes
        Budget sizes to use instead of the defaults (term name to size, in the term's
        unit; :data:`BUDGET`).
    units
        The model's arithmetic.
    budget_spins
        The spins at which to draw up the error budget and the verdict (default: every
        spin of ``spins``).
    progress
        True: a progress bar on stderr (settings bounded, budget terms drawn).

    Raises
    ------
    InputError
        A value outside its range (:mod:`malinv.limits`), or more work than
        ``MAX_GRID_SAMPLES`` (the bounds over the settings) or ``MAX_BUDGET_SAMPLES``
        (the budgets) allow.
    """
    src = "design"
    spins = limits.values(spins, src, "spins", limits.SPIN)
    rates = limits.values(rates_hz, src, "rates_hz", limits.RATE)
    durations = limits.values(durations_s, src, "durations_s", limits.DURATION)
    alphas = limits.values(alphas, src, "alphas", limits.ALPHA)
    noise_in = limits.NOISE.check(noise_in, src, "noise_in", INCH_M, "in")
    phase = limits.PHASE.check(phase, src, "phase")
    if ring_radius_in is not None:
        ring_radius_in = limits.RING.check(ring_radius_in, src, "ring_radius_in", INCH_M, "in")
    units = limits.choice(units, UNIT_SYSTEMS, src, "units")
    extra = expand_names(limits.names(free, src, "free"), src, "free")
    names = expand_names(list(BALANCED_FREE) + extra, src, "free")
    sizes = check_sizes(sizes, src, "sizes")
    at = spins if budget_spins is None else limits.values(budget_spins, src, "budget_spins",
                                                          limits.SPIN)  # fmt: skip
    missing = [v for v in at if v not in spins]
    if missing:
        raise InputError(src, "budget_spins", f"{missing[0]:g} is not one of the spins")
    settings = len(spins) * len(alphas) * len(rates) * len(durations)
    if settings > limits.MAX_SETTINGS:
        raise InputError(src, "settings", f"{settings} settings (spins x rates x durations x "
                         f"alphas): more than {limits.MAX_SETTINGS} (plan fewer)")  # fmt: skip
    counts = {(r, d): sample_count(d, r) for r in rates for d in durations}
    for (rate, duration), count in counts.items():
        where = f"{duration:g} s at {rate:g} Hz"
        if count < MIN_SAMPLES:
            raise InputError(src, "settings", f"{where} is {count} samples: a fit needs "
                             f"{MIN_SAMPLES}")  # fmt: skip
        limits.samples(count, src, "settings", what=f"the track of {where}")
    grid = len(spins) * len(alphas) * sum(counts.values())
    limits.samples(grid, src, "settings", limits.MAX_GRID_SAMPLES,
                   f"the bounds of {len(spins) * len(alphas) * len(counts)} settings "
                   "(plan fewer)")  # fmt: skip
    budget = len(at) * counts[rates[0], durations[0]]
    limits.samples(budget, src, "budget_spins", limits.MAX_BUDGET_SAMPLES,
                   f"the budgets at {len(at)} spin(s) (draw them at fewer spins, "
                   "--budget-at, or on a shorter or slower track)")  # fmt: skip
    per_spin = len(alphas) * sum(counts.values())
    cpu_s = sum(limits.work_seconds("design_bounds", per_spin, spin=s) for s in spins)
    cpu_s += sum(limits.work_seconds("design_budget", budget // len(at), spin=s) for s in at)
    limits.announce(cpu_s, f"design of {settings} settings and {len(at)} budgets")
    m = load_missile(missile)
    out = DesignResult(m.name, float(noise_in), tuple(names), ring_radius_in=ring_radius_in)
    from .bounds import cramer_rao

    show = progress is not None and limits.flag(progress, src, "progress")
    bar = _progress.bar(len(spins) + len(at) * len(BUDGET), "design", "step", show)
    for spin in spins:
        for rate in rates:
            for duration in durations:
                for alpha in alphas:
                    s = Setting(spin, rate, duration, alpha, phase)
                    crb = cramer_rao(s.times(), s.values(), noise_in * INCH_M, m, names, units)
                    out.precision.append(
                        dict(spin=spin, rate_hz=rate, duration_s=duration, alpha=alpha, crb=crb,
                             alpha_bound=_alpha_bounds(s, m, names, noise_in, units, crb))
                    )  # fmt: skip
        out.excursion[spin] = _excursion(m, spin, max(alphas), phase, rates[0], durations[0],
                                         ring_radius_in, units)  # fmt: skip
        bar.update()
        if spin not in at:
            continue
        point = Setting(spin, rates[0], durations[0], alphas[0], phase)
        lines = []
        for term in BUDGET:
            size = _size(term, m, sizes)
            estimated = None
            if size == 0:
                bias, misfit = {n: 0.0 for n in names}, 0.0
            else:
                bias, misfit = _bias(m, point, term.name, size, extra, units)
                if term.name in UNBALANCE_TERMS and not set(UNBALANCE) <= set(names):
                    with_unbalance = [*extra, *(u for u in UNBALANCE if u not in extra)]
                    estimated, _ = _bias(m, point, term.name, size, with_unbalance, units)
            misfit_in = misfit / INCH_M
            shows = misfit_in > SHOWS * noise_in
            lines.append(BudgetLine(term.name, size, term.unit, bias, misfit_in, shows, estimated))
            bar.update()
        out.budget[spin] = lines
        out.pre_ignition[spin] = []
        for before in PRE_IGNITION_S:
            bounds = _alpha_bounds(_before(point, before), m, names, noise_in, units)
            out.pre_ignition[spin].append(dict(before_s=before, **bounds))
        crb = next(
            p["crb"]
            for p in out.precision
            if p["spin"] == spin
            and p["rate_hz"] == rates[0]
            and p["duration_s"] == durations[0]
            and p["alpha"] == alphas[0]
        )
        bound = next(p["alpha_bound"] for p in out.precision if p["crb"] is crb)
        out.verdict[spin] = _verdict(crb["alpha"], lines, point, noise_in, bound)
        hit = out.excursion[spin].get("hits_ring_at_s")
        if hit is not None:
            out.verdict[spin]["text"] += (
                f"; but at alpha {max(alphas) * 1e3:g} mrad the nozzle hits the "
                f"{ring_radius_in:g} in ring at {hit:.3g} s"
            )
    bar.close()
    return out


def _before(point: Setting, before_s: float) -> Setting:
    """``point`` with its track starting ``before_s`` before the ignition."""
    return replace(point, duration_s=point.duration_s + before_s,
                   ignition_time=point.ignition_time + before_s)  # fmt: skip


def _alpha_bounds(
    s: Setting,
    m: Missile,
    names: list[str],
    noise_in: float,
    units: str,
    crb: dict[str, float] | None = None,
) -> dict[str, float]:
    """Alpha's Cramér-Rao bound (rad) at setting ``s`` with the four unbalance
    parameters free besides ``names`` and with them fixed (``crb``: the bound for
    ``names``, reused)."""
    from .bounds import cramer_rao

    with_unb = [*names, *(u for u in UNBALANCE if u not in names)]
    without = [n for n in names if n not in UNBALANCE]
    out = {}
    for key, free in (("unbalance_free", with_unb), ("unbalance_fixed", without)):
        if crb is not None and free == names:
            out[key] = crb["alpha"]
        else:
            out[key] = cramer_rao(s.times(), s.values(), noise_in * INCH_M, m, free, units)["alpha"]
    return out


def _verdict(
    camera: float, lines: list[BudgetLine], point: Setting, noise_in: float, bound: dict
) -> dict:
    """The total, its dominant term and the sentence; ``bound``: alpha's bound with
    the unbalance free and fixed, for the advice on balancing."""
    terms = {CAMERA: camera, **{b.term: abs(b.bias["alpha"]) for b in lines}}
    total = math.sqrt(sum(v * v for v in terms.values()))
    top = max(terms, key=terms.get)
    share = terms[top] ** 2 / total**2 if total > 0 else 1.0
    relative = f"{100 * total / point.alpha:.2g}% of alpha" if point.alpha > 0 else ""
    if top == CAMERA:
        text = (
            f"camera-limited: the camera's noise gives {camera * 1e6:.3g} urad of the "
            f"{total * 1e6:.3g} urad total ({relative}); more frames or a quieter camera "
            "help"
        )
    else:
        term = TERMS[top]
        share_text = f"{terms[top] * 1e6:.3g} urad of the {total * 1e6:.3g} urad total"
        line = next(b for b in lines if b.term == top)
        # An unbalance already estimated (bias_estimated None) has no advice but the verdict's.
        advice = "" if top in UNBALANCE_TERMS and line.bias_estimated is None else term.advice
        text = (
            f"{term.limited}-limited: {top.replace('_', ' ')} gives {share_text} ({relative})"
            + (f"; {advice}" if advice else "")
        )
        if line.shows:
            text += (
                f" (at this size it leaves a misfit of {line.misfit_in:.2g} in, which the fit's "
                "goodness of fit flags: not a silent error)"
            )
    balance, why = _balance(camera, lines, bound)
    if balance:
        text += f"; balance the missile: {why}"
    elif why:
        text += f"; {why}"
    return {"total_alpha": total, "dominant": top, "share": share, "text": text,
            "balance": balance, "unbalance_cost": bound["unbalance_free"] /
            bound["unbalance_fixed"]}  # fmt: skip


def _balance(camera: float, lines: list[BudgetLine], bound: dict) -> tuple[bool, str]:
    """Whether even an estimated unbalance dominates alpha's budget, and why (or what
    estimating it costs, when it is worth saying)."""
    free, fixed = bound["unbalance_free"], bound["unbalance_fixed"]
    cost = free / fixed
    estimated = {b.term: b.bias_estimated or b.bias for b in lines if b.term in UNBALANCE_TERMS}
    after = {CAMERA: free} | {
        b.term: abs(b.bias["alpha"]) for b in lines if b.term not in UNBALANCE_TERMS
    }
    after |= {k: abs(v["alpha"]) for k, v in estimated.items()}
    top = max(after, key=after.get)
    if top in UNBALANCE_TERMS:
        return True, (
            f"even estimated, the {top.replace('_', ' ')} leaves {after[top] * 1e6:.3g} urad "
            "of bias, the largest term"
        )
    if cost > BALANCE_RATIO:
        return True, (
            f"estimating the unbalance widens alpha's bound {cost:.2g} times "
            f"({fixed * 1e6:.3g} to {free * 1e6:.3g} urad)"
        )
    if any(b.bias_estimated is not None and abs(b.bias["alpha"]) > camera for b in lines):
        return False, (
            f"estimated (--free unbalance), the unbalance leaves a bound of {free * 1e6:.3g} "
            f"urad ({cost:.2g} times the balanced {fixed * 1e6:.3g})"
        )
    return False, ""


def _excursion(
    m: Missile,
    spin: float,
    alpha: float,
    phase: float,
    rate: float,
    duration: float,
    ring: float | None,
    units: str,
) -> dict:
    run = simulate(m, alpha, phase, spin, t=default_times(duration, rate), units=units)
    radius = np.hypot(run.x, run.y) / INCH_M
    k = int(np.argmax(radius))
    out = {
        "alpha": alpha,
        "max_excursion_in": float(radius[k]),
        "at_s": float(run.t[k]),
        "max_nutation_rad": float(np.max(run.theta)),
    }
    if ring is not None:
        out["clearance_in"] = float(ring - radius[k])
        hits = np.flatnonzero(radius >= ring)
        out["hits_ring_at_s"] = float(run.t[hits[0]]) if hits.size else None
    return out
