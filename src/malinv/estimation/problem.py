"""The track problem both estimators share: residuals, Jacobian, bounds, parameters.

A :class:`TrackProblem` holds a track (SI: seconds and metres) and the model run it is
compared with, and gives the residual vector ``[x_model - x; y_model - y]`` and its
Jacobian in the free parameters. :func:`resolve_parameters` turns a user's ``free``
and ``fixed`` into the free names and every parameter's value; :func:`check_clock`
and :func:`check_spin_range` refuse what cannot be right, with a hint.
"""

from __future__ import annotations

import math

import numpy as np

from ..dynamics import model
from ..dynamics.integrator import DEFAULT_CONTROL, StepControl
from ..dynamics.missile import Missile
from ..dynamics.simulation import Setup, nozzle_rows, sensitivity
from ..errors import ComputationError, InputError
from ..io.track import Track
from ..parameters import (
    COUPLE,
    DEFAULT_FREE,
    DEFAULT_VALUES,
    IGNITION_MARGIN_S,
    MAX_ALPHA_RAD,
    MAX_CG_OFFSET_M,
    MAX_SPIN_REV_S,
    MAX_TILT_RAD,
    STATIC,
    THRUST_SCALE_RANGE,
    UNBALANCE,
    check_value,
    expand_names,
    is_length,
)


class TrackProblem:
    """Residuals and Jacobian of the track fit in the free parameters.

    Lengths are in metres inside; the residual vector is ``[x_model - x; y_model - y]``
    (offsets included). The start state is at the track's first sample (``t0``): for a
    track whose clock starts at 0 that is CONVENTIONS' t = 0, and a clock that starts
    anywhere else (a camera's, Unix epoch time) gives the same answers; ``setup.start`` is
    the start model.

    Parameters
    ----------
    setup
        The run.
    t_s, x_m, y_m
        Sample times (s) and the measured nozzle track (m).
    free
        Free parameter names, in solver order.
    values
        All parameter values (SI); the fixed ones are used as they are.
    control
        Step control of the integrator.
    """

    def __init__(
        self,
        setup: Setup,
        t_s: np.ndarray,
        x_m: np.ndarray,
        y_m: np.ndarray,
        free: list[str],
        values: dict[str, float],
        control: StepControl | None = None,
    ) -> None:
        self.setup = setup
        self.t = t_s
        self.t0 = float(t_s[0]) if len(t_s) else 0.0
        self.n = len(t_s)
        self.data = np.concatenate([x_m, y_m])
        self.free = list(free)
        self.values = dict(values)
        self.control = control or DEFAULT_CONTROL
        self.directions = tuple(n for n in free if n in model.SENS_NAMES)
        self.n_residual = 0
        self.n_jacobian = 0

    @classmethod
    def sharing(cls, other: TrackProblem, control: StepControl) -> TrackProblem:
        """The same problem, its arrays shared, at another step control."""
        new = cls.__new__(cls)
        new.__dict__.update(other.__dict__)
        new.control = control
        new.n_residual = new.n_jacobian = 0
        return new

    @property
    def unbalanced(self) -> bool:
        """Whether the unbalance is free or fixed at a nonzero value (the start models
        then differ)."""
        return any(n in self.free or self.values[n] != 0.0 for n in UNBALANCE)

    def full(self, vector: np.ndarray) -> dict[str, float]:
        """All parameter values with the free ones from ``vector``."""
        values = dict(self.values)
        values.update(zip(self.free, (float(v) for v in vector), strict=True))
        return values

    def vector(self, values: dict[str, float]) -> np.ndarray:
        """The free parameters of ``values``, in solver order."""
        return np.array([values[name] for name in self.free], dtype=float)

    def _rows(self, v: dict[str, float], jacobian: bool):
        try:
            return nozzle_rows(
                self.setup, v, self.t, self.directions if jacobian else (), self.control,
                self.t0,
            )  # fmt: skip
        except ComputationError as exc:
            raise FloatingPointError(str(exc)) from None

    def _residual(self, v: dict[str, float], rows: np.ndarray) -> np.ndarray:
        n = self.n
        r = np.empty(2 * n)
        np.subtract(rows[:, 0] + v["offset_x"], self.data[:n], out=r[:n])
        np.subtract(rows[:, 1] + v["offset_y"], self.data[n:], out=r[n:])
        if not np.all(np.isfinite(r)):
            raise FloatingPointError("model evaluation is not finite")
        return r

    def residual(self, vector: np.ndarray) -> np.ndarray:
        """Residuals (m) from one plain integration."""
        v = self.full(vector)
        self.n_residual += 1
        return self._residual(v, self._rows(v, jacobian=False)[0])

    def residual_and_jacobian(self, vector: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Residuals (m) and their Jacobian (m per parameter unit), one integration."""
        v = self.full(vector)
        self.n_jacobian += 1
        rows, integrated = self._rows(v, jacobian=True)
        r = self._residual(v, rows)
        n = self.n
        jac = np.zeros((2 * n, len(self.free)), order="F")  # columns contiguous
        for j, name in enumerate(self.free):
            if name == "offset_x":
                jac[:n, j] = 1.0
            elif name == "offset_y":
                jac[n:, j] = 1.0
            else:  # the phase, if not integrated, from the phase symmetry
                column = sensitivity(rows, integrated, name, v)
                jac[:n, j] = column[:, 0]
                jac[n:, j] = column[:, 1]
        del rows
        if not np.all(np.isfinite(jac)):
            raise FloatingPointError("model sensitivities are not finite")
        return r, jac

    def bounds(self, spin_range: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the free parameters: |alpha| <= 0.2 rad, the spin range, the
        thrust scale range, the ignition within a second before the track to its end,
        CG offsets within 5 cm and tilts within 0.05 rad; phase and offsets are
        unbounded."""
        limits = {
            "cg_offset_x": (-MAX_CG_OFFSET_M, MAX_CG_OFFSET_M),
            "cg_offset_y": (-MAX_CG_OFFSET_M, MAX_CG_OFFSET_M),
            "tilt_x": (-MAX_TILT_RAD, MAX_TILT_RAD),
            "tilt_y": (-MAX_TILT_RAD, MAX_TILT_RAD),
            "alpha": (-MAX_ALPHA_RAD, MAX_ALPHA_RAD),
            "spin": spin_range,
            "thrust_scale": THRUST_SCALE_RANGE,
            "ignition_time": (float(self.t[0]) - IGNITION_MARGIN_S, float(self.t[-1])),
        }
        lo = np.array([limits.get(n, (-np.inf, np.inf))[0] for n in self.free])
        hi = np.array([limits.get(n, (-np.inf, np.inf))[1] for n in self.free])
        return lo, hi

    def null_rss(self) -> tuple[float, int]:
        """RSS (m^2) with no malalignment (free offsets at the data's mean), and the
        number of parameters that fit has."""
        n = self.n
        x, y = self.data[:n], self.data[n:]
        if "offset_x" in self.free:
            x = x - x.mean()
        else:
            x = x - self.values["offset_x"]
        if "offset_y" in self.free:
            y = y - y.mean()
        else:
            y = y - self.values["offset_y"]
        p0 = int("offset_x" in self.free) + int("offset_y" in self.free)
        return float(x @ x + y @ y), p0

    def on_bound(self, x_free: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> tuple[str, ...]:
        """The free parameters at ``x_free`` that sit on a bound (alpha, spin, the
        ignition time or the thrust scale; phase and offsets have none)."""
        out = []
        for name, x, lo, hi in zip(self.free, x_free, lower, upper, strict=True):
            tol = 1e-9 * max(
                1.0, abs(lo) if math.isfinite(lo) else 1.0, abs(hi) if math.isfinite(hi) else 1.0
            )
            if (math.isfinite(lo) and x <= lo + tol) or (math.isfinite(hi) and x >= hi - tol):
                if name == "alpha" or name not in ("phase", "offset_x", "offset_y"):
                    out.append(name)
        return tuple(out)


def resolve_parameters(
    track: Track,
    free: tuple[str, ...] | list[str],
    fixed: dict[str, float] | None,
    known: dict[str, float] | None = None,
    default_free: tuple[str, ...] = DEFAULT_FREE,
    source: str = "fit",
) -> tuple[list[str], dict[str, float]]:
    """The free parameter names (malinv's order) and every parameter's value (SI) from
    a user's extra ``free`` names and ``fixed`` values (reporting units; offsets and CG
    offsets in the track's length unit).

    ``known`` (SI) is the missile file's unbalance: a kind it gives (the static
    unbalance, ``cg_offset_x`` and ``cg_offset_y``, or the couple, ``tilt_x`` and
    ``tilt_y``; given when either component is nonzero) is known, fixed at the file's
    values unless ``free`` names it (it then starts there); a kind it does not give is
    estimated, from zero. ``default_free`` is what is estimated without being named
    (the fit's :data:`~malinv.parameters.DEFAULT_FREE`; the filter, which does not yet
    estimate the unbalance, passes :data:`~malinv.parameters.BALANCED_FREE`). ``source``
    names the caller in errors (``"fit"``, ``"filter"``, ``"design"``).

    Raises
    ------
    InputError
        Unknown names, values out of range, a name both free and fixed, or nothing
        left to estimate.
    """
    fixed_si: dict[str, float] = {}
    for key, value in (fixed or {}).items():
        for name in expand_names([key], source, "fixed"):
            number = check_value(name, value, source, f"fixed {name}", track.length_factor)
            fixed_si[name] = number * (track.length_factor if is_length(name) else 1.0)
    extra = expand_names(list(free), source, "free")
    both = [n for n in extra if n in fixed_si]
    if both:
        raise InputError(source, "free", f"{', '.join(both)} cannot be both free and fixed")
    known = dict(known or {})
    given = {
        name for kind in (STATIC, COUPLE) if any(known.get(n, 0.0) for n in kind) for name in kind
    }
    defaults = [n for n in default_free if n not in given]
    names = [n for n in expand_names(defaults + extra, source, "free") if n not in fixed_si]
    # The unbalance last, as in PARAMETERS (the balanced order is unchanged).
    names = [n for n in names if n not in UNBALANCE] + [n for n in names if n in UNBALANCE]
    if not names:
        raise InputError(source, "fixed", "every parameter is fixed: nothing to estimate")
    values = dict(DEFAULT_VALUES)
    values.update(known)
    values.update(fixed_si)
    return names, values


MAX_SAMPLE_INTERVAL_S = 0.1
MAX_WAIT_AFTER_BURN_S = 60.0


def check_clock(track: Track, missile: Missile, ignition_time: float, free: bool) -> None:
    """Refuse a track whose clock cannot be right, with a hint.

    Samples slower than ``MAX_SAMPLE_INTERVAL_S`` mean milliseconds labelled as
    seconds; a track that starts ``MAX_WAIT_AFTER_BURN_S`` after a known burn ends
    means a clock offset (a camera's or the Unix epoch) that the ignition time must
    absorb.
    """
    t = track.t
    step = float(np.median(np.diff(t)))
    if step >= MAX_SAMPLE_INTERVAL_S:
        raise InputError(
            track.source,
            "t",
            f"samples every {step:g} s over {t[-1] - t[0]:g} s: t looks like milliseconds "
            "(label the column `t [ms]`)",
        )
    end = ignition_time + missile.burn_s[1]
    if not free and t[0] > end + MAX_WAIT_AFTER_BURN_S:
        raise InputError(
            track.source,
            "t",
            f"t starts at {t[0]:g} s, {t[0] - end:g} s after the burn ends: shift the clock, "
            "or set the ignition time (--fix ignition_time=T, or --free ignition_time)",
        )


def check_spin_range(
    spin_range: tuple[float, float] | None, source: str = "fit"
) -> tuple[float, float]:
    """The spin range to search (rev/s): ``spin_range`` checked, or the whole +-50 rev/s
    (``source``: the caller, named in errors)."""
    if spin_range is None:
        return (-MAX_SPIN_REV_S, MAX_SPIN_REV_S)
    lo, hi = (float(v) for v in spin_range)
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo >= hi:
        raise InputError(source, "spin_range", f"expected LO < HI, got {lo:g}, {hi:g}")
    if max(abs(lo), abs(hi)) > MAX_SPIN_REV_S:
        raise InputError(source, "spin_range", f"must lie within +-{MAX_SPIN_REV_S:g} rev/s")
    return (lo, hi)
