"""Test-stand logs: the measured thrust that drives the model, and the log's checks.

A log's ``thrust`` column is a load cell: the motor's actual thrust, with 1-2% white
noise and an offset near zero outside the burn. With ``--thrust measured`` (or
``auto``, the default, when the column is there) the model's thrust is the missile's
curve **fitted to the load cell**: ``T(t) = k T_nominal((t - t0) / s)``, a level ``k``, a
time stretch ``s`` (a hot motor burns harder and shorter) and an onset ``t0``, by least
squares on the burn. Why not the samples themselves, raw or smoothed:

- the nozzle's swing is excited by the thrust's content at the spin frequency, where a
  smooth curve has almost none and white noise has as much as anywhere: the raw samples
  of a 1.5% load cell move the nozzle by about 0.13 in (six times a camera's noise), and
  a smoother that keeps the ignition ramp keeps that too; only the curve's shape, known
  from the missile, separates the motor's thrust from the load cell's noise;
- the ramp is kept as the missile file gives it (no filter delays it).

The noise is not forgotten: the curve's parameters come with their covariance (from the
load cell's scatter about the curve), and the fit adds their effect to its own
covariance, propagated through the track's sensitivities to them (``malinv.estimation.fitting``).

The ignition time is the log's trigger (``# ignition_time:``) when given, else the
fitted onset ``t0``; the mass-property tables (which the load cell does not measure)
start there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .. import units
from ..dynamics.missile import Missile, Table, load_missile
from ..errors import InputError
from ..io.track import CHANNELS, Channel, Track
from ..parameters import MAX_SPIN_REV_S
from .uncertainty import robust_sigma

THRUST_MODES = ("auto", "measured", "nominal")
ONSET_FRACTION = 0.1

FLOOR_SIGMAS = 3.0
NEGATIVE_FRACTION = 0.1  # below -10% of the peak during the burn is not an offset


def uses_measured(track: Track, mode: str) -> bool:
    """Whether the model is driven by the log's thrust column."""
    if mode not in THRUST_MODES:
        raise InputError(
            "fit", "thrust", f"expected one of {', '.join(THRUST_MODES)}, got {mode!r}"
        )
    if mode == "nominal":
        return False
    if "thrust" not in track.channels:
        if mode == "measured":
            raise InputError(
                track.source, "thrust", "--thrust measured, but the log has no thrust column"
            )
        return False
    return True


LEVEL_HALF_WINDOW = 5
NOISE_ITERATIONS = 6
NOISE_T = 3.0  # the reading-proportional noise is kept when this many standard errors


def _noise_variance(channel: Channel) -> tuple[np.ndarray, np.ndarray]:
    """The coefficients ``(a^2, r^2)`` of the load cell's noise variance
    ``a^2 + r^2 T^2``: as estimated (unbiased), and each held >= 0 (a model).

    Each second difference ``d`` of the readings has variance ``6 sigma^2`` where the
    curve is locally straight, so ``d^2 / 6`` is ``sigma^2`` times a chi-square with
    one degree of freedom: regressed on ``(1, T^2)``, ``T`` the reading's level beside
    it, by weighted least squares (weights ``1 / sigma^4``, iterated), without the
    differences beyond ``TRIM_SIGMAS`` (the curve's kinks). A proportional part that
    the data do not show at ``NOISE_T`` standard errors (or cannot show: readings all
    alike) is left out, so that a noise that does not grow with the reading is not
    given a spurious one.
    """
    v = channel.values
    if len(v) < 5:
        return np.zeros(2), np.zeros(2)
    d2 = v[2:] - 2.0 * v[1:-1] + v[:-2]
    # The reading's level beside each difference, from samples it does not use (a level
    # from the same samples would tie the level to the difference's own noise).
    half = LEVEL_HALF_WINDOW
    padded = np.pad(v, half + 1, mode="edge")
    sums = np.concatenate([[0.0], np.cumsum(padded)])
    centre = np.arange(1, len(v) - 1) + half + 1  # v[1:-1] in padded
    before = sums[centre - 1] - sums[centre - 1 - half]
    after = sums[centre + 2 + half] - sums[centre + 2]
    level2 = ((before + after) / (2 * half)) ** 2
    e = d2**2 / 6.0
    design = np.column_stack([np.ones_like(e), level2])
    start = robust_sigma(d2) ** 2 / 6.0
    floor = 1e-12 * max(float(np.max(e)), 1e-300)
    free = held = np.array([start, 0.0])
    for _ in range(NOISE_ITERATIONS):
        predicted = np.maximum(design @ held, floor)
        keep = e <= TRIM_SIGMAS**2 * predicted
        w = 1.0 / predicted[keep]
        a, b = design[keep] * w[:, None], e[keep] * w
        free, held = _fits(a, b)
    # Var(e) = 2 sigma^4; neighbouring differences share samples (their squares are
    # correlated): the information of the independent case over 1 + 2 (4/6)^2 + 2 (1/6)^2.
    cov = 2.0 * (1.0 + 2.0 * (4.0 / 6.0) ** 2 + 2.0 * (1.0 / 6.0) ** 2) * np.linalg.pinv(a.T @ a)
    spread = float(np.ptp(level2[keep])) > 0.5 * float(np.max(level2[keep]))
    if not spread or free[1] < NOISE_T * math.sqrt(max(cov[1, 1], 0.0)):
        constant = float(np.sum(b * w) / np.sum(w * w))
        free = held = np.array([constant, 0.0])
    return free, held


TRIM_SIGMAS = 5.0


def _fits(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least squares ``a x = b`` for two coefficients: unconstrained, and each held
    >= 0 (the plain solution, or the better of the two one-coefficient fits)."""
    x, *_ = np.linalg.lstsq(a, b, rcond=None)
    if np.all(x >= 0):
        return x, x
    best, cost = np.zeros(2), float(b @ b)
    for k in (0, 1):
        col = a[:, k]
        xk = max(float(col @ b) / max(float(col @ col), 1e-300), 0.0)
        r = b - xk * col
        if float(r @ r) < cost:
            best, cost = np.eye(2)[k] * xk, float(r @ r)
    return x, best


def noise_model(channel: Channel) -> tuple[float, float]:
    """The load cell's white noise as ``(a, r)``: ``sigma(T)^2 = a^2 + (r T)^2``, with ``a``
    in N and ``r`` a fraction of the reading (see :func:`_noise_variance`)."""
    _, held = _noise_variance(channel)
    return float(math.sqrt(held[0])), float(math.sqrt(held[1]))


def noise_at(channel: Channel, level_n: float) -> float:
    """The load cell's noise at a reading of ``level_n`` N, from the unbiased variance
    coefficients (a noise that does not grow with the reading reads the same at the
    peak as at zero, on average)."""
    free, _ = _noise_variance(channel)
    return float(math.sqrt(max(free[0] + free[1] * level_n**2, 0.0)))


def thrust_noise(channel: Channel) -> float:
    """The load cell's noise at its peak (its 99th percentile reading), N."""
    if len(channel.values) < 5:
        return 0.0
    return noise_at(channel, float(np.percentile(channel.values, 99)))


def burn_window(channel: Channel, source: str = "log") -> tuple[int, int]:
    """Indices (first, last) of the measured burn (see the module docstring)."""
    v = channel.values
    peak = float(np.max(v)) if len(v) else 0.0
    if not peak > 0:
        raise InputError(source, "column thrust", "the thrust never rises above zero")
    floor = FLOOR_SIGMAS * noise_model(channel)[0]
    above = np.flatnonzero(v > ONSET_FRACTION * peak)
    first, last = int(above[0]), int(above[-1])
    while first > 0 and v[first - 1] > floor:
        first -= 1
    first = max(first - 1, 0)
    while last < len(v) - 1 and v[last + 1] > floor:
        last += 1
    return first, min(last + 1, len(v) - 1)


def log_ignition(track: Track) -> float | None:
    """The log's trigger, ``# ignition_time: T`` (s), or None (a Track checks the value
    when it is made: a plain number within +-1e6 s)."""
    text = track.metadata.get("ignition_time")
    return None if text is None else float(text)


def log_missile(track: Track, given: Missile | str | None) -> Missile | str:
    """The missile: the one given, else the log's ``# missile:`` (a bundled name, or a
    path relative to the log's folder), else the default."""
    if given is not None:
        return given
    name = track.metadata.get("missile")
    if name is None:
        return "report-typical"
    if name.endswith(".toml") and track.source not in ("<memory>", "<simulated>"):
        path = Path(track.source).parent / name
        if not path.is_file():
            raise InputError(track.source, "metadata missile", f"no missile file {str(path)!r}")
        return str(path)
    try:
        return load_missile(name)
    except InputError:
        raise InputError(
            track.source,
            "metadata missile",
            f"{name!r} is neither a bundled missile nor a .toml file",
        ) from None


def check_channels(track: Track, missile: Missile, ignition_time: float) -> None:
    """Refuse a log whose thrust is clearly below zero during the burn, or whose spin is
    out of range, naming the line and column."""
    thrust = track.channels.get("thrust")
    if thrust is not None:
        peak = float(np.max(missile.thrust_n.value))
        lo, hi = missile.burn_s
        during = (thrust.t >= ignition_time + lo) & (thrust.t <= ignition_time + hi)
        bad = np.flatnonzero(during & (thrust.values < -NEGATIVE_FRACTION * peak))
        if bad.size:
            k = int(bad[0])
            factor = CHANNELS["thrust"].get(thrust.unit.lower(), 1.0)
            raise InputError(
                track.source,
                thrust.where(k, "thrust"),
                f"thrust {thrust.values[k] / factor:.6g} {thrust.unit} during the burn is below "
                "zero (a load cell's offset is near zero: check its sign and calibration)",
            )
    spin = track.channels.get("spin")
    if spin is not None:
        bad = np.flatnonzero(np.abs(spin.values) > MAX_SPIN_REV_S)
        if bad.size:
            k = int(bad[0])
            hint = ""
            if abs(spin.values[k]) / 60.0 <= MAX_SPIN_REV_S and spin.unit.lower() != "rpm":
                hint = f" (an rpm reading labelled {spin.unit}?)"
            raise InputError(
                track.source,
                spin.where(k, "spin"),
                f"spin {spin.values[k]:.4g} rev/s is outside +-{MAX_SPIN_REV_S:g} rev/s{hint}",
            )


SHAPE_FALSE_ALARM = 0.001  # an honest load cell is called the wrong curve this often
SHAPE_BLOCK = 20  # samples of a block of the shape test
LEVEL_RANGE = (0.5, 2.0)  # a motor within a factor 2 of its curve: otherwise a unit mix-up
CURVE_NAMES = ("thrust_level", "thrust_stretch", "thrust_onset")
GRID_HALF_SAMPLES = 8  # the grid's half-width about each end of the burn, in samples
N_POLISH = 3
GRID_SAMPLES = 600  # the grid's cost on about this many samples
# What a level of k most likely means: a unit read as another (thrust in N = reading
# times the factor a column's unit gives it).
UNIT_MIXUPS = {
    "lbf labelled N": 1.0 / units.LBF_N,
    "N labelled lbf": units.LBF_N,
    "kN labelled N": 1e-3,
    "N labelled kN": 1e3,
    "lbf labelled kN": 1e3 / units.LBF_N,
    "kN labelled lbf": units.LBF_N / 1e3,
    "kgf labelled N": 1.0 / units.STANDARD_GRAVITY_M_S2,
    "N labelled kgf": units.STANDARD_GRAVITY_M_S2,
}


@dataclass(frozen=True)
class CurveFit:
    """The missile's thrust curve fitted to a load cell: ``T(t) = k T_nominal((t - t0) / s)``.

    Attributes
    ----------
    level, stretch
        ``k`` (dimensionless) and ``s`` (dimensionless: > 1 burns longer).
    onset
        ``t0`` (s): the fitted onset, or the given ignition time.
    covariance
        Covariance of ``(k, s)``, or of ``(k, s, t0)`` when the onset was fitted.
    rms
        The curve's rms misfit to the load cell over the burn, N.
    noise
        The load cell's noise at the curve's peak, N (:func:`noise_model`).
    noise_offset, noise_fraction
        The noise model's ``a`` (N) and ``r`` (fraction of the reading).
    shape_p
        The chance that an honest load cell (the curve, scaled, stretched and shifted,
        plus white noise) leaves residuals as structured as these over the burn
        (:func:`_shape_p`).
    """

    level: float
    stretch: float
    onset: float
    covariance: np.ndarray
    rms: float = 0.0
    noise: float = 0.0
    noise_offset: float = 0.0
    noise_fraction: float = 0.0
    shape_p: float = 1.0

    @property
    def shape_ok(self) -> bool:
        """Whether the curve describes the load cell within its noise (``shape_p`` above
        ``SHAPE_FALSE_ALARM``)."""
        return self.shape_p >= SHAPE_FALSE_ALARM

    @property
    def level_ok(self) -> bool:
        """Whether the level is within ``LEVEL_RANGE`` of the missile's curve."""
        return LEVEL_RANGE[0] <= self.level <= LEVEL_RANGE[1]

    def unit_mixup(self) -> str | None:
        """The unit mix-up a level outside ``LEVEL_RANGE`` most likely is (the factor
        nearest the level, within 30%), or None."""
        if self.level_ok:
            return None
        name, factor = min(UNIT_MIXUPS.items(), key=lambda kv: abs(math.log(self.level / kv[1])))
        return name if abs(math.log(self.level / factor)) < math.log(1.3) else None

    @property
    def names(self) -> tuple[str, ...]:
        """Names of the covariance's rows."""
        return CURVE_NAMES[: len(self.covariance)]

    def vector(self) -> np.ndarray:
        """The fitted parameters, in the covariance's order."""
        return np.array([self.level, self.stretch, self.onset][: len(self.covariance)])

    def missile(self, nominal: Missile, vector: np.ndarray | None = None) -> Missile:
        """``nominal`` with this thrust curve (or the one of ``vector``)."""
        k, stretch = (self.level, self.stretch) if vector is None else vector[:2]
        table = nominal.thrust_n
        return replace(nominal, thrust_n=Table(table.time_s * stretch, table.value * k, table.hold))


def _grid_starts(
    table: Table,
    t: np.ndarray,
    v: np.ndarray,
    w: np.ndarray,
    onsets: np.ndarray,
    ends: np.ndarray,
) -> list[tuple[float, float, float]]:
    """The best ``N_POLISH`` local minima of the weighted cost over a grid of onsets
    and burn ends (each pair a stretch: both ends of the burn are where the data put
    them, within a sample), the level solved for exactly at each point: (level,
    stretch, onset).

    The curve is read off a fine uniform sampling of the table (a fortieth of a sample
    step: a scan's accuracy; the polish uses the table itself)."""
    duration = float(table.time_s[-1])
    stretch = np.clip((ends[None, :] - onsets[:, None]) / duration, 0.5, 2.0)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1e-3
    u_lo = float((t[0] - onsets.max()) / stretch.max()) - dt
    u_hi = float((t[-1] - onsets.min()) / stretch.min()) + dt
    h = dt / 40
    values = table(u_lo + h * np.arange(math.ceil((u_hi - u_lo) / h) + 2))
    costs = np.empty(stretch.shape)
    levels = np.empty_like(costs)
    wv = w * v
    for j in range(len(ends)):
        x = ((t[None, :] - onsets[:, None]) / stretch[:, j, None] - u_lo) / h
        i = np.clip(x.astype(np.int64), 0, len(values) - 2)
        frac = x - i
        f = values[i] + frac * (values[i + 1] - values[i])
        fwf = np.maximum((f * f) @ w, 1e-300)
        fwv = f @ wv
        levels[:, j] = fwv / fwf
        costs[:, j] = -(fwv**2) / fwf
    pad = np.pad(costs, 1, constant_values=np.inf)
    centre = pad[1:-1, 1:-1]
    minima = np.ones_like(centre, dtype=bool)
    for di, dj in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        minima &= centre <= pad[1 + di : pad.shape[0] - 1 + di, 1 + dj : pad.shape[1] - 1 + dj]
    idx = np.argwhere(minima)
    idx = idx[np.argsort(costs[minima])][:N_POLISH]
    return [(float(levels[i, j]), float(stretch[i, j]), float(onsets[i])) for i, j in idx]


def _shape_p(z: np.ndarray, peak_over_sigma: float) -> float:
    """The chance that white residuals ``z`` (the misfit over the noise model, over the
    burn) show as much slow structure as these: the means of blocks of ``SHAPE_BLOCK``
    samples, against the residuals' own scatter (chi-square over the blocks). A curve of
    the wrong shape misfits smoothly, over many samples; noise, however large, does
    not. A misfit at the arithmetic's precision is no misfit."""
    n_blocks = len(z) // SHAPE_BLOCK
    if n_blocks < 2:
        return 1.0
    scatter = float(np.mean(z**2))
    if scatter * peak_over_sigma**-2 < 1e-18:
        return 1.0
    means = z[: n_blocks * SHAPE_BLOCK].reshape(n_blocks, SHAPE_BLOCK).mean(axis=1)
    from .._special import chi2_sf

    return chi2_sf(SHAPE_BLOCK * float(means @ means) / max(scatter, 1e-300), n_blocks)


def fit_curve(
    channel: Channel, nominal: Missile, ignition_time: float | None, source: str = "log"
) -> CurveFit:
    """The missile's curve fitted to the load cell around its burn, by weighted least
    squares, globally in onset, stretch and level (``t0`` held at ``ignition_time``
    when given; see the module docstring)."""
    from . import lsq

    first, last = burn_window(channel, source)
    table = nominal.thrust_n
    t, v = channel.t, channel.values
    span = float(t[last] - t[first])
    keep = (t >= t[first] - 0.2 * span) & (t <= t[last] + 0.2 * span)
    t, v = t[keep], v[keep]
    peak = float(np.max(table.value))
    a, r = noise_model(channel)
    sigma = np.maximum(np.sqrt(a**2 + (r * v) ** 2), 1e-9 * max(peak, 1.0))
    w = 1.0 / sigma**2
    onset_free = ignition_time is None

    def curve(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        k, stretch = x[0], x[1]
        t0 = x[2] if onset_free else ignition_time
        u = (t - t0) / stretch
        value = table(u)
        du = 1e-6
        slope = (table(u + du) - table(u - du)) / (2 * du)
        return k * value, value, slope, t0

    def residual(x: np.ndarray) -> np.ndarray:
        return (curve(x)[0] - v) / sigma

    def residual_and_jacobian(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        model, value, slope, t0 = curve(x)
        k, stretch = x[0], x[1]
        columns = [value, -k * slope * (t - t0) / stretch**2]
        if onset_free:
            columns.append(-k * slope / stretch)
        return (model - v) / sigma, np.stack(columns, axis=1) / sigma[:, None]

    dt = float(np.median(np.diff(channel.t))) if len(channel.t) > 1 else 1e-3
    steps = dt * np.arange(-GRID_HALF_SAMPLES, GRID_HALF_SAMPLES + 0.25, 0.5)
    onsets = float(channel.t[first]) + steps if onset_free else np.array([float(ignition_time)])
    ends = float(channel.t[last]) + steps
    every = max(1, len(t) // GRID_SAMPLES)
    starts = _grid_starts(table, t[::every], v[::every], w[::every], onsets, ends)
    lower = np.array([1e-4, 0.5, -np.inf][: 3 if onset_free else 2])
    upper = np.array([1e4, 2.0, np.inf][: len(lower)])
    best = None
    for level, stretch, onset in starts:
        x0 = np.clip(np.array([level, stretch, onset][: len(lower)]), lower, upper)
        sol = lsq.solve(residual, residual_and_jacobian, x0, lower, upper, max_iterations=60)
        if best is None or sol.cost < best.cost:
            best = sol
    sol = best
    dof = max(len(v) - len(lower), 1)
    chi2 = float(sol.residual @ sol.residual)
    # The scatter about the curve sets the covariance's scale (at least the model's).
    covariance = max(chi2 / dof, 1.0) * np.linalg.pinv(sol.jacobian.T @ sol.jacobian)
    k, stretch = float(sol.x[0]), float(sol.x[1])
    onset = float(sol.x[2]) if onset_free else float(ignition_time)
    burn = (t >= channel.t[first]) & (t <= channel.t[last])
    misfit = sol.residual * sigma
    rms = float(np.sqrt(np.mean(misfit[burn] ** 2)))
    shape_p = _shape_p(sol.residual[burn], peak / max(float(np.median(sigma)), 1e-300))
    noise = noise_at(channel, k * peak)
    return CurveFit(k, stretch, onset, covariance, rms, noise, a, r, shape_p)


SPIN_AGREEMENT = 1.3  # a tachometer within 30% of the track's spiral line agrees with it
LINE_POWER = 100.0  # the spiral's line stands this far above the spectrum's median
SPIN_MIXUPS = {
    "rpm labelled rev/s": 60.0,
    "rev/s labelled rpm": 1.0 / 60.0,
    "rad/s labelled rev/s": 2.0 * math.pi,
    "rev/s labelled rad/s": 1.0 / (2.0 * math.pi),
    "rpm labelled rad/s": 60.0 / (2.0 * math.pi),
    "rad/s labelled rpm": 2.0 * math.pi / 60.0,
}


def spin_mixup(track: Track) -> str | None:
    """What is wrong with the tachometer, in words, when its reading is off the track's
    own spiral by one of the factors in ``SPIN_MIXUPS`` (and not near the spiral
    itself); None when it agrees or nothing can be concluded.

    The strongest line of the nozzle's spiral during the burn is within about 10% of
    the spin from 3 rev/s up; below that, or when the spiral has no clear line (no
    malalignment to see), nothing is concluded."""
    spin = track.channels.get("spin")
    if spin is None or len(spin.values) < 3:
        return None
    from .scan import strongest_line

    line, power = strongest_line(track.t, track.x + 1j * track.y)
    reading = abs(float(np.median(spin.values)))
    if power < LINE_POWER or abs(line) < 3.0 or reading <= 0:
        return None
    ratio = reading / abs(line)
    if abs(math.log(ratio)) < math.log(SPIN_AGREEMENT):
        return None
    for name, factor in SPIN_MIXUPS.items():
        if abs(math.log(ratio / factor)) < math.log(SPIN_AGREEMENT):
            return (
                f"the tachometer reads {reading:.4g} rev/s, {ratio:.3g} times the "
                f"{abs(line):.4g} rev/s of the nozzle's spiral (a spin in {name}?): check the "
                "spin column's unit; the search did not use it"
            )
    return None


def spin_range_from(track: Track, spin_range: tuple[float, float]) -> tuple[float, float]:
    """A tachometer narrows the spins to search: its median +- max(1 rev/s, 5 robust
    sigmas), inside ``spin_range``."""
    spin = track.channels.get("spin")
    if spin is None or len(spin.values) < 3:
        return spin_range
    centre = float(np.median(spin.values))
    half = max(1.0, 5.0 * robust_sigma(spin.values))
    lo, hi = max(spin_range[0], centre - half), min(spin_range[1], centre + half)
    return (lo, hi) if lo < hi else spin_range
