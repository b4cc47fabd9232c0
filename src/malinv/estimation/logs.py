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


def thrust_noise(channel: Channel) -> float:
    """The load cell's white noise, N: robust sigma of second differences / sqrt(6)."""
    if len(channel.values) < 5:
        return 0.0
    return robust_sigma(np.diff(channel.values, n=2)) / math.sqrt(6.0)


def burn_window(channel: Channel, source: str = "log") -> tuple[int, int]:
    """Indices (first, last) of the measured burn (see the module docstring)."""
    v = channel.values
    peak = float(np.max(v)) if len(v) else 0.0
    if not peak > 0:
        raise InputError(source, "column thrust", "the thrust never rises above zero")
    floor = FLOOR_SIGMAS * thrust_noise(channel)
    above = np.flatnonzero(v > ONSET_FRACTION * peak)
    first, last = int(above[0]), int(above[-1])
    while first > 0 and v[first - 1] > floor:
        first -= 1
    first = max(first - 1, 0)
    while last < len(v) - 1 and v[last + 1] > floor:
        last += 1
    return first, min(last + 1, len(v) - 1)


def log_ignition(track: Track) -> float | None:
    """The log's trigger, ``# ignition_time: T`` (s), or None."""
    text = track.metadata.get("ignition_time")
    if text is None:
        return None
    try:
        value = float(text)
    except ValueError:
        raise InputError(
            track.source, "metadata ignition_time", f"{text!r} is not a number"
        ) from None
    if not math.isfinite(value):
        raise InputError(track.source, "metadata ignition_time", f"{text!r} is not finite")
    return value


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
                f"line {int(thrust.lines[k])}, column thrust",
                f"thrust {thrust.values[k] / factor:.6g} {thrust.unit} during the burn is below "
                "zero (a load cell's offset is near zero: check its sign and calibration)",
            )
    spin = track.channels.get("spin")
    if spin is not None:
        bad = np.flatnonzero(np.abs(spin.values) > MAX_SPIN_REV_S)
        if bad.size:
            k = int(bad[0])
            raise InputError(
                track.source,
                f"line {int(spin.lines[k])}, column spin",
                f"spin {spin.values[k]:.4g} rev/s is outside +-{MAX_SPIN_REV_S:g} rev/s",
            )


SHAPE_TOLERANCE = 1.3
CURVE_NAMES = ("thrust_level", "thrust_stretch", "thrust_onset")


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
    rms, noise
        The curve's rms misfit to the load cell over the burn, and the load cell's
        noise (:func:`thrust_noise`), N: a misfit well above the noise means the motor's
        curve is not a scaled, stretched copy of the missile's.
    """

    level: float
    stretch: float
    onset: float
    covariance: np.ndarray
    rms: float = 0.0
    noise: float = 0.0

    @property
    def shape_ok(self) -> bool:
        """Whether the curve describes the load cell to within its noise (+30%)."""
        return self.rms <= SHAPE_TOLERANCE * self.noise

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


def fit_curve(
    channel: Channel, nominal: Missile, ignition_time: float | None, source: str = "log"
) -> CurveFit:
    """The missile's curve fitted to the load cell around its burn, by least squares
    (``t0`` held at ``ignition_time`` when given)."""
    from . import lsq

    first, last = burn_window(channel, source)
    table = nominal.thrust_n
    t, v = channel.t, channel.values
    span = float(t[last] - t[first])
    keep = (t >= t[first] - 0.2 * span) & (t <= t[last] + 0.2 * span)
    t, v = t[keep], v[keep]
    peak = float(np.max(table.value))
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
        return curve(x)[0] - v

    def residual_and_jacobian(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        model, value, slope, t0 = curve(x)
        k, stretch = x[0], x[1]
        columns = [value, -k * slope * (t - t0) / stretch**2]
        if onset_free:
            columns.append(-k * slope / stretch)
        return model - v, np.stack(columns, axis=1)

    start = float(channel.t[first]) if onset_free else ignition_time
    x0 = np.array([float(np.max(v)) / peak, 1.0, start][: 3 if onset_free else 2])
    lower = np.array([0.05, 0.5, -np.inf][: len(x0)])
    upper = np.array([20.0, 2.0, np.inf][: len(x0)])
    sol = lsq.solve(residual, residual_and_jacobian, x0, lower, upper, max_iterations=60)
    dof = max(len(v) - len(x0), 1)
    noise = thrust_noise(channel)
    sigma2 = float(sol.residual @ sol.residual) / dof  # the scatter about the curve
    covariance = sigma2 * np.linalg.pinv(sol.jacobian.T @ sol.jacobian)
    k, stretch = float(sol.x[0]), float(sol.x[1])
    onset = float(sol.x[2]) if onset_free else float(ignition_time)
    burn = (t >= channel.t[first]) & (t <= channel.t[last])
    rms = float(np.sqrt(np.mean(sol.residual[burn] ** 2)))
    return CurveFit(k, stretch, onset, covariance, rms, noise)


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
