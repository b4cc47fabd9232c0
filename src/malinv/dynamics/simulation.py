"""Simulate a firing: the nozzle track and the state at sample times, with sensitivities.

The numerical work is in :mod:`malinv.dynamics.integrator`; this module sets up a run (the
missile's constants and segments, the start state, the parameters), picks the
compiled variant and turns the driver's output into tracks, states and Jacobians.

Every run starts at a time ``t0_s`` of the track's clock (the start state of
:mod:`malinv.dynamics.start` is defined there) and is computed on a local clock that
starts at zero, so that a clock offset, even Unix epoch time, changes nothing and
loses no precision.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .. import limits, units
from ..errors import InputError
from ..parameters import TWO_PI, is_length, unit_of
from . import _abi, _compiled, integrator, model
from .integrator import DEFAULT_CONTROL, StepControl, Variant, nozzle_xy
from .missile import Missile, load_missile
from .start import DEFAULT_START, check_start, start_states

if TYPE_CHECKING:
    from ..io.track import Track

UNIT_SYSTEMS = ("consistent", "report")
REPORT_MOMENT_FACTOR = units.INCH_M / units.FOOT_M  # in-lb / slug-in^2 taken as rad/s^2
NAMES = model.SENS_NAMES  # alpha, phase, spin, ignition_time, thrust_scale, unbalance
# The phase symmetry: turning every body-fixed vector (the malalignment, the CG offset,
# the tilt) by beta about z' turns the track by beta, so
#   d(X + iY)/d(phase) = i (X + iY) + e_y d/de_x - e_x d/de_y + t_y d/dt_x - t_x d/dt_y.
# Each unbalance direction of that sum, and the component whose value multiplies it:
PHASE_PARTNERS = (
    ("cg_offset_x", "cg_offset_y", 1.0),
    ("cg_offset_y", "cg_offset_x", -1.0),
    ("tilt_x", "tilt_y", 1.0),
    ("tilt_y", "tilt_x", -1.0),
)


def sample_count(t_end_s: float = 1.2, rate_hz: float = 1000.0) -> int:
    """How many samples :func:`default_times` gives (counted before any is made)."""
    return math.floor(t_end_s * rate_hz + 1e-9) + 1


def default_times(t_end_s: float = 1.2, rate_hz: float = 1000.0) -> np.ndarray:
    """Sample times 0, 1/rate, ..., t_end (s)."""
    return np.arange(sample_count(t_end_s, rate_hz)) / rate_hz


@dataclass(frozen=True)
class Setup:
    """Everything about a run that is not a differentiated parameter.

    Attributes
    ----------
    missile
        The missile (its ``[unbalance]`` gives the unbalance where a caller gives none).
    units
        ``"consistent"`` or ``"report"``.
    inertia_rate_terms
        Whether the report's dI/dt terms are on.
    start
        The start model (:data:`malinv.dynamics.start.START_MODELS`).
    """

    missile: Missile
    units: str = "consistent"
    inertia_rate_terms: bool = False
    start: str = DEFAULT_START

    def __post_init__(self) -> None:
        check_start(self.start, "setup")

    def constants(self) -> np.ndarray:
        """The model's constant vector ``c`` (see :mod:`malinv.dynamics.model`)."""
        m = self.missile
        if self.units not in UNIT_SYSTEMS:
            raise InputError("units", None, f"expected one of {', '.join(UNIT_SYSTEMS)}")
        law0, law1 = (1.0, 0.0) if m.law == "constant" else (0.0, 1.0 / m.reference_thrust_n)
        return np.array(
            [
                m.thrust_arm_m,
                law0,
                law1,
                REPORT_MOMENT_FACTOR if self.units == "report" else 1.0,
                1.0 if self.inertia_rate_terms else 0.0,
                m.transverse_damping_n_m_s,
                m.roll_damping_n_m_s,
                m.friction_torque_n_m,
                m.friction_rate_rad_s,
                m.gravity_m_s2,
            ]
        )

    def segments(self) -> tuple[np.ndarray, np.ndarray]:
        """The missile's knots and per-interval coefficients (:meth:`Missile.segments`)."""
        return self.missile.segments()

    def unbalance(self) -> np.ndarray:
        """The missile's known unbalance: cg_offset_x, cg_offset_y (m), tilt_x, tilt_y
        (rad)."""
        return np.array(list(self.missile.unbalance.values()), float)

    @property
    def undamped(self) -> bool:
        """No pivot damping or friction."""
        return model.undamped(self.constants())

    @property
    def ideal(self) -> bool:
        """Undamped and, by its missile file, balanced: both symmetries of the template
        scan hold (theory.md)."""
        return self.undamped and not np.any(self.unbalance())

    def variant(
        self,
        directions: tuple[str, ...] = (),
        unbalance: np.ndarray | None = None,
        symmetry: bool = True,
    ) -> Variant:
        """The compiled step for these sensitivity ``directions`` at this
        ``unbalance`` ((4,), or (m, 4) for m sets; default the missile's), and the
        directions it integrates.

        With ``symmetry`` the phase is not integrated when the phase symmetry gives it
        (:func:`sensitivity`); a balanced undamped stand uses the monolithic steps
        (alpha and spin, or also the ignition time and thrust scale) where they cover
        the directions.
        """
        unb = np.atleast_2d(self.unbalance() if unbalance is None else unbalance).astype(float)
        wanted = [d for d in NAMES if d in directions]
        unknown = set(directions) - set(NAMES)
        if unknown:
            raise ValueError(f"unknown sensitivity directions {sorted(unknown)}")
        balanced = not np.any(unb) and not any(d in model.UNBALANCE for d in wanted)
        stand = "general"
        if self.undamped:
            stand = "balanced" if balanced else "undamped"
        if symmetry and "phase" in wanted and len(unb) == 1:
            values = dict(zip(model.UNBALANCE, unb[0], strict=True))
            partners = {d for d, other, _ in PHASE_PARTNERS if values[other] != 0.0}
            if partners <= set(wanted):
                wanted.remove("phase")
        if stand == "balanced" and wanted:
            for mono in (("alpha", "spin"), ("alpha", "spin", "ignition_time", "thrust_scale")):
                if set(wanted) <= set(mono):
                    wanted = list(mono)
                    break
        return integrator.variant(stand, tuple(wanted))

    def start_of(
        self, spin_rev_s: np.ndarray, unbalance: np.ndarray, directions: tuple[str, ...] = ()
    ) -> tuple[np.ndarray, np.ndarray]:
        """Start states of sets at spins (rev/s) and unbalance (m, 4), with their
        sensitivities along ``directions``.

        Returns ``z0`` (m, 7 (1 + k)), the state and S column-major, and whether each
        start only turns about the vertical until ignition.
        """
        _, coeffs = self.segments()
        unbalance_dirs = any(d in model.UNBALANCE for d in directions)
        starts = start_states(
            self.start, self.constants(), coeffs[0], spin_rev_s, unbalance, bool(directions),
            unbalance_dirs,
        )  # fmt: skip
        if not directions:
            return starts.x0, starts.rotating
        m = len(starts.x0)
        sens = np.zeros((m, model.N_STATE, len(directions)))
        for j, name in enumerate(directions):
            if name == "spin":
                sens[:, :, j] = starts.sens[:, :, 0]
            elif name in model.UNBALANCE:
                sens[:, :, j] = starts.sens[:, :, 1 + model.UNBALANCE.index(name)]
        z0 = np.concatenate([starts.x0, sens.transpose(0, 2, 1).reshape(m, -1)], axis=1)
        return z0, starts.rotating


def step_params(
    alpha: float,
    phase: float,
    ignition_time: float,
    thrust_scale: float,
    cg_offset_x: float = 0.0,
    cg_offset_y: float = 0.0,
    tilt_x: float = 0.0,
    tilt_y: float = 0.0,
) -> np.ndarray:
    """The model's differentiated parameters ``p`` (rad, rad, s, 1, m, m, rad, rad)."""
    return np.array(
        [alpha, phase, ignition_time, thrust_scale, cg_offset_x, cg_offset_y, tilt_x, tilt_y],
        dtype=float,
    )


def params_of(values: dict[str, float], setup: Setup | None = None) -> np.ndarray:
    """``p`` from parameter values by name (SI); an unbalance not given is the
    missile's (``setup``), else zero."""
    known = dict(zip(model.UNBALANCE, setup.unbalance() if setup else np.zeros(4), strict=True))
    return np.array([values.get(n, known.get(n)) for n in model.PARAM_NAMES], dtype=float)


def nutation(q: np.ndarray) -> np.ndarray:
    """Angle between the body axis z' and the vertical Z (rad), accurate near 0."""
    w, x, y, z = q.T
    return 2.0 * np.arctan2(np.hypot(x, y), np.hypot(w, z))


@dataclass(frozen=True, repr=False)
class SimulationResult:
    """A simulated firing at the requested sample times.

    Attributes
    ----------
    t
        Sample times, s (track clock).
    x, y
        Inertial X and Y of the nozzle exit, m.
    theta
        Nutation: angle between the missile axis and the vertical, rad.
    spin
        Body rate about the missile axis, rev/s.
    state
        Full state at each sample, (n, 7): quaternion (w, x, y, z) and body rates
        (rad/s).
    missile
        The missile simulated.
    params
        alpha (rad), phase (rad), spin (rev/s), ignition_time (s), thrust_scale,
        cg_offset_x, cg_offset_y (m), tilt_x, tilt_y (rad).
    units
        ``"consistent"`` or ``"report"``.
    inertia_rate_terms
        Whether the report's dI/dt terms were on.
    start
        The start model.
    t0
        The time of the start state, s (track clock).
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    spin: np.ndarray
    state: np.ndarray
    missile: Missile
    params: dict[str, float] = field(default_factory=dict)
    units: str = "consistent"
    inertia_rate_terms: bool = False
    start: str = DEFAULT_START
    t0: float = 0.0

    def nutation_rates(self) -> tuple[np.ndarray, np.ndarray]:
        """Nutation rate (rad/s) and acceleration (rad/s^2) at the samples.

        From the model's state derivative (right-continuous at thrust jumps). Where
        the axis is exactly vertical (the rest state), the limits for motion starting
        from rest are returned.
        """
        setup = Setup(self.missile, self.units, self.inertia_rate_terms, self.start)
        x_dot = state_derivative(setup, self.state, self.t, params_of(self.params))
        return nutation_rates(self.state, x_dot)

    def thrust(self) -> np.ndarray:
        """The thrust acting at the sample times, N (the curve, scaled, from ignition)."""
        tau = self.t - self.params["ignition_time"]
        return self.params["thrust_scale"] * self.missile.thrust_n(tau)

    def to_track(
        self,
        noise: float = 0.0,
        seed: int | np.random.Generator | None = 0,
        length_unit: str = "in",
        source: str = "<simulated>",
        thrust_noise: float | None = None,
        spin_noise: float | None = None,
        metadata: dict[str, str] | None = None,
    ) -> Track:
        """The nozzle track as a :class:`~malinv.io.track.Track` (a test-stand log with
        ``thrust_noise`` or ``spin_noise``), with seeded noise.

        Parameters
        ----------
        noise
            White Gaussian noise sigma on x and y, in ``length_unit``.
        seed
            Seed (or a numpy Generator) of the noise: the same seed, the same track.
        length_unit
            The track's length unit (in, ft, mm, cm, m).
        thrust_noise
            Add a load cell: the thrust acting (:meth:`thrust`) plus white noise of
            this fraction of its peak (0.015 for 1.5%), in lbf.
        spin_noise
            Add a tachometer: the body's roll rate plus white noise of this sigma,
            rev/s.
        metadata
            ``# key: value`` lines of the log (``missile``, ``ignition_time``, ...).
        """
        from ..io.track import Channel, Track

        factor = units.length_factor(length_unit)
        x, y = self.x.copy(), self.y.copy()
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        if noise:
            limits.NOISE.check(noise, "simulate", "noise", factor, length_unit)
            shake = rng.normal(0.0, noise * factor, size=(2, len(self.t)))
            x, y = x + shake[0], y + shake[1]
        channels = {}
        lines = np.arange(len(self.t)) + 2 + len(metadata or {})
        if thrust_noise is not None:
            acting = self.thrust()
            measured = acting + rng.normal(0.0, thrust_noise * float(np.max(acting)), len(acting))
            channels["thrust"] = Channel(self.t.copy(), measured, "lbf", 0, lines)
        if spin_noise is not None:
            rate = self.spin + rng.normal(0.0, spin_noise, len(self.t))
            channels["spin"] = Channel(self.t.copy(), rate, "rev/s", 0, lines)
        return Track(
            self.t.copy(), x, y, length_unit, channels=channels, metadata=dict(metadata or {}),
            source=source,
        )  # fmt: skip

    def summary(self, length_unit: str = "in") -> dict:
        """The run in numbers (``malinv simulate --json``): the missile, the parameters
        with their units (CG offsets in ``length_unit``), the start model, the model's
        arithmetic, the samples, and the largest nozzle
        radius, the final nozzle position (``length_unit``) and the largest nutation
        (rad)."""
        factor = units.length_factor(length_unit)
        radius = float(np.hypot(self.x, self.y).max() / factor)
        x, y = float(self.x[-1] / factor), float(self.y[-1] / factor)
        return {
            "missile": self.missile.name,
            "parameters": {
                k: {"value": v / factor if is_length(k) else v, "unit": unit_of(k, length_unit)}
                for k, v in self.params.items()
            },
            "start": self.start,
            "units": self.units,
            "inertia_rate_terms": self.inertia_rate_terms,
            "n_samples": len(self.t),
            "t_end": float(self.t[-1]),
            "max_radius": {"value": radius, "unit": length_unit},
            "final_position": {"x": x, "y": y, "unit": length_unit},
            "max_theta": {"value": float(self.theta.max()), "unit": "rad"},
        }

    def __repr__(self) -> str:
        p = ", ".join(f"{k}={v:.6g}" for k, v in self.params.items())
        return (
            f"SimulationResult(missile={self.missile.name!r}, {p}, units={self.units!r}, "
            f"n={len(self.t)}, t=[{self.t[0]:.6g}, {self.t[-1]:.6g}] s)"
        )


def simulate(
    missile: Missile | str,
    alpha: float,
    phase: float = 0.0,
    spin: float = 0.0,
    t: np.ndarray | None = None,
    ignition_time: float = 0.0,
    units: str = "consistent",
    thrust_scale: float = 1.0,
    inertia_rate_terms: bool = False,
    control: StepControl | None = None,
    cg_offset_x: float | None = None,
    cg_offset_y: float | None = None,
    tilt_x: float | None = None,
    tilt_y: float | None = None,
    start: str = DEFAULT_START,
    t0: float = 0.0,
) -> SimulationResult:
    """Simulate a firing on the stand.

    Parameters
    ----------
    missile
        A :class:`~malinv.dynamics.missile.Missile` or a name/path for :func:`load_missile`.
    alpha
        Malalignment angle, rad.
    phase
        Thrust phase: body clock angle of the malalignment moment, rad.
    spin
        Spin rate at the start, rev/s (the whirl's rate about the vertical).
    t
        Sample times, s (strictly increasing); default ``t0`` to ``t0 + 1.2`` s at 1 kHz.
    ignition_time
        Ignition on the track clock, s.
    units
        ``"consistent"`` (physical) or ``"report"`` (the report's in-lb over slug-in^2
        arithmetic: angular accelerations 1/12 of the physical ones).
    thrust_scale
        Factor on the thrust curve.
    inertia_rate_terms
        Include the report's dI/dt terms (eqs. 14-16).
    control
        Step control (:class:`malinv.dynamics.integrator.StepControl`; the default keeps the
        track within its stated tolerance).
    cg_offset_x, cg_offset_y
        The CG's offset from the axis along x', y' (static unbalance), m; default the
        missile file's ``[unbalance]``.
    tilt_x, tilt_y
        The rotation vector (tilt_x, tilt_y, 0) in body axes that takes x'y'z' to the
        principal axes of inertia (dynamic unbalance), rad; default the missile file's.
    start
        The start model: ``"straight"`` (CONVENTIONS'), ``"whirl"`` or ``"equilibrium"``
        (:mod:`malinv.dynamics.start`; all three coincide for a balanced missile).
    t0
        Time of the start state on the track clock, s; samples at or before it get the
        start state.

    Returns
    -------
    SimulationResult

    Raises
    ------
    ComputationError
        If the motion cannot be integrated (a state becomes non-finite, or it would
        need more steps than the step control allows), or there is no steady whirl
        at this spin and unbalance.
    """
    m = load_missile(missile)
    setup = Setup(m, units, inertia_rate_terms, check_start(start))
    given = dict(zip(model.UNBALANCE, (cg_offset_x, cg_offset_y, tilt_x, tilt_y), strict=True))
    known = dict(zip(model.UNBALANCE, setup.unbalance(), strict=True))
    named = {
        "alpha": alpha, "phase": phase, "spin": spin, "ignition_time": ignition_time,
        "thrust_scale": thrust_scale,
        **{k: known[k] if v is None else v for k, v in given.items()},
    }  # fmt: skip
    values = {name: limits.real(v, "simulate", name) for name, v in named.items()}
    t0 = limits.real(t0, "simulate", "t0")
    try:
        t_s = t0 + default_times() if t is None else np.asarray(t, float)
    except (TypeError, ValueError):
        raise InputError("simulate", "t", "expected an array of sample times") from None
    if t_s.ndim != 1 or t_s.size == 0 or np.any(np.diff(t_s) <= 0) or not np.all(np.isfinite(t_s)):
        raise InputError("simulate", "t", "sample times must be finite and strictly increasing")
    _check_run(values, t_s, inertia_rate_terms, control)
    p = params_of(values)
    unbalance = p[4:8]
    z0, rotating = setup.start_of(np.array([values["spin"]]), unbalance[None])
    var = setup.variant((), unbalance)
    rows, _ = _sets(setup, var, z0, p[None], rotating, t_s, t0, "state", control or DEFAULT_CONTROL)
    states = rows[0]
    q = states[:, :4]
    xy = nozzle_xy(q, m.nozzle_z_m)
    return SimulationResult(
        t=t_s,
        x=xy[:, 0],
        y=xy[:, 1],
        theta=nutation(q),
        spin=states[:, 6] / TWO_PI,
        state=states,
        missile=m,
        params={name: values[name] for name in NAMES},
        units=units,
        inertia_rate_terms=inertia_rate_terms,
        start=start,
        t0=t0,
    )


def _check_run(values: dict[str, float], t_s: np.ndarray, inertia_rate_terms, control) -> None:
    """A run's arguments in their ranges (:mod:`malinv.limits`): a motion the model is
    made for, sampled at most ``MAX_SAMPLES`` times over at most the longest duration,
    so that its work is bounded before it starts."""
    limits.SIGNED_ALPHA.check(values["alpha"], "simulate", "alpha")
    limits.PHASE.check(values["phase"], "simulate", "phase")
    limits.SPIN.check(values["spin"], "simulate", "spin")
    limits.THRUST_SCALE.check(values["thrust_scale"], "simulate", "thrust_scale")
    limits.samples(len(t_s), "simulate", "t")
    span = float(t_s[-1] - t_s[0])
    if span > limits.DURATION.hi:
        raise InputError("simulate", "t", f"the samples span {span:.6g} s: more than "
                         f"{limits.DURATION.hi:g} s")  # fmt: skip
    limits.ignition(values["ignition_time"], float(t_s[0]), None, "simulate", "ignition_time")
    limits.flag(inertia_rate_terms, "simulate", "inertia_rate_terms")
    if control is not None and not isinstance(control, StepControl):
        raise InputError("simulate", "control", f"expected a StepControl, got {control!r:.40}")


def _turn(
    z: np.ndarray, dt: np.ndarray, n_dir: int, ign_col: int, moves_with_ignition: bool
) -> np.ndarray:
    """A body that only turns about the vertical, ``dt`` later (s).

    ``z`` (7 (1 + k),) is the state and its sensitivities (column-major); returns
    (len(dt), 7 (1 + k)). For a start that is a rotation about the vertical (a whirl,
    or a balanced missile hanging straight) on an undamped stand before ignition this
    is the exact motion: ``q(dt) = q_z(w_Z dt) q``, the rates constant, with ``w_Z``
    the inertial vertical component of the body's rate. With ``moves_with_ignition``
    the end time is the ignition time, so d(dt)/d(ignition time) = 1.
    """
    n_x = model.N_STATE
    dt = np.atleast_1d(np.asarray(dt, float))
    w, x, y, zq = z[:4]
    omega = z[4:7]
    row = np.array([2 * (x * zq - w * y), 2 * (y * zq + w * x), 1 - 2 * (x * x + y * y)])
    w_z = float(row @ omega)
    c, s = np.cos(0.5 * w_z * dt), np.sin(0.5 * w_z * dt)
    out = np.tile(z, (len(dt), 1))
    out[:, 0], out[:, 1] = c * w - s * zq, c * x - s * y
    out[:, 2], out[:, 3] = c * y + s * x, c * zq + s * w
    if n_dir:
        sens = z[n_x:].reshape(n_dir, n_x)  # direction-major rows of S^T
        dq, dw = sens[:, :4], sens[:, 4:7]
        grad = np.array([
            -2 * y * omega[0] + 2 * x * omega[1],
            2 * zq * omega[0] + 2 * w * omega[1] - 4 * x * omega[2],
            -2 * w * omega[0] + 2 * zq * omega[1] - 4 * y * omega[2],
            2 * x * omega[0] + 2 * y * omega[1],
        ])  # fmt: skip
        d_wz = dq @ grad + dw @ row
        d_phi = dt[:, None] * d_wz[None, :]
        if moves_with_ignition and ign_col >= 0:
            d_phi[:, ign_col] += w_z
        cc, ss = c[:, None], s[:, None]
        d_angle = 0.5 * np.stack([-s * w - c * zq, -s * x - c * y, -s * y + c * x,
                                  -s * zq + c * w], axis=-1)  # (k_t, 4)  # fmt: skip
        block = np.tile(sens, (len(dt), 1, 1))  # (k_t, n_dir, 7)
        turned = np.stack([
            cc * dq[None, :, 0] - ss * dq[None, :, 3], cc * dq[None, :, 1] - ss * dq[None, :, 2],
            cc * dq[None, :, 2] + ss * dq[None, :, 1], cc * dq[None, :, 3] + ss * dq[None, :, 0],
        ], axis=-1)  # fmt: skip
        block[:, :, :4] = turned + d_angle[:, None, :] * d_phi[:, :, None]
        out[:, n_x:] = block.reshape(len(dt), -1)
    return out


def _pure_spin(z: np.ndarray) -> bool:
    """Whether the state, and every sensitivity of it, hangs straight with only its
    spin (q_x = q_y = w_x = w_y = 0)."""
    rows = z.reshape(-1, model.N_STATE)
    return bool(np.all(rows[:, [1, 2, 4, 5]] == 0.0))


def _sets(
    setup: Setup,
    var: Variant,
    z0: np.ndarray,
    p: np.ndarray,
    rotating: np.ndarray,
    t_s: np.ndarray,
    t0_s: float,
    mode: str,
    control: StepControl,
    t_end_s: float | None = None,
    twin: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Run several parameter sets from ``t0_s`` over the shared sample times ``t_s``.

    ``z0`` (m, nz) and ``p`` (m, N_PARAM) hold each set's start state (augmented along
    the variant's directions) and parameters. Samples at or before the start get the
    start state. On an undamped stand a set whose start only turns about the vertical
    (``rotating``) until a later ignition starts its integration at the ignition, from
    the exactly turned state (no steps through a long wait). Everything is computed
    on a clock that starts at ``t0_s`` (no precision is lost at large clock values).
    Returns the driver's rows per set, (m, n, width), and each set's state at
    ``t_end_s`` (default: the last sample). With ``twin`` the driver's Python twin runs
    (:func:`malinv.dynamics.integrator.execute`).
    """
    knots, coeffs = setup.segments()
    nozzle = setup.missile.nozzle_z_m
    t_loc = np.asarray(t_s, float) - t0_s
    p = np.array(p, float, copy=True)
    p[:, 2] -= t0_s
    t_end = (float(t_loc[-1]) if len(t_loc) else 0.0) if t_end_s is None else t_end_s - t0_s
    n_dir = var.n_dir
    ign_col = var.ign_col
    still = setup.undamped and float(knots[0]) >= 0.0  # nothing acts before ignition
    skip = np.array([still and bool(rotating[i]) and 0.0 < p[i, 2] < t_end for i in range(len(z0))])
    keys = np.round(p[:, 2], 15) + np.where(skip, 0.0, np.inf)
    groups: dict[float, tuple] = {}
    starts = np.array(z0, float, copy=True)
    for i in range(len(z0)):
        if skip[i]:
            starts[i] = _turn(z0[i], p[i, 2], n_dir, ign_col, True)[0]
        key = float(keys[i])
        if key not in groups:
            t_ign = float(p[i, 2])
            begin = t_ign if skip[i] else 0.0
            panels = integrator.make_panels(
                begin, t_end, t_ign, knots, coeffs, control.h_max_s, start_moves=bool(skip[i])
            )
            index, frac, dfrac = integrator.locate(panels, t_loc, begin)
            later = index >= 0
            counts = np.bincount(index[later], minlength=len(panels.start_s))
            groups[key] = (panels, later, frac[later], dfrac[later], counts)
    parts = [groups[float(k)] for k in keys]
    panel_offset = np.concatenate([[0], np.cumsum([len(q[0].start_s) for q in parts])])
    sample_offset = np.concatenate([[0], np.cumsum(np.concatenate([q[4] for q in parts]))])
    consts = np.tile(setup.constants(), (len(z0), 1))
    width = (2 + 2 * n_dir) if mode == "xy" else model.N_STATE * (1 + n_dir)
    single = len(z0) == 1 and (len(t_loc) == 0 or not parts[0][1][0] or parts[0][1].all())
    # One set whose later samples form the tail of t_s: the driver writes into the result.
    rows = np.empty((len(z0), len(t_loc), width))
    n_early = int((~parts[0][1]).sum()) if single else 0
    out, z_end = integrator.execute(
        var,
        starts,
        p,
        consts,
        panel_offset,
        parts[0][0].data if len(parts) == 1 else np.concatenate([q[0].data for q in parts]),
        sample_offset,
        parts[0][2] if len(parts) == 1 else np.concatenate([q[2] for q in parts]),
        parts[0][3] if len(parts) == 1 else np.concatenate([q[3] for q in parts]),
        mode,
        nozzle,
        control,
        out=rows[0, n_early:] if single else None,
        twin=twin,
    )
    later = np.stack([part[1] for part in parts])
    if not single:
        rows[later] = out  # row-major: set by set, sample by sample, as the driver wrote them
    early = ~later
    if early.any():
        # Samples before the start: the start state, or the exact turn up to ignition.
        pieces = []
        for i in np.flatnonzero(early.any(axis=1)):
            if skip[i]:
                pieces.append(_turn(z0[i], t_loc[early[i]], n_dir, ign_col, False))
            else:
                pieces.append(np.repeat(z0[i][None], int(early[i].sum()), axis=0))
        zs = np.concatenate(pieces)
        sens = None
        if n_dir:
            sens = zs[:, model.N_STATE :].reshape(len(zs), n_dir, model.N_STATE).transpose(0, 2, 1)
        rows[early] = integrator.sample_output(zs[:, : model.N_STATE], sens, mode, nozzle)
    return rows, z_end


def run(
    setup: Setup,
    x0: np.ndarray,
    p: np.ndarray,
    t_s: np.ndarray,
    control: StepControl | None = None,
    sens0: np.ndarray | None = None,
    t0_s: float = 0.0,
    directions: tuple[str, ...] = NAMES,
) -> tuple[np.ndarray, np.ndarray | None]:
    """States at the sample times ``t_s`` from any state ``x0`` at ``t0_s`` and, with
    ``sens0``, their sensitivities.

    Parameters
    ----------
    setup, x0, p
        The run, the state at ``t0_s`` (7,) and the step parameters (N_PARAM,).
    t_s
        Sample times, s, increasing; those at or before ``t0_s`` get ``x0``.
    sens0
        (7, k): d x0 / d(directions).
    directions
        The sensitivity directions (default all of ``model.SENS_NAMES``), every one
        integrated.

    Returns
    -------
    states, sens
        (n, 7), and (n, 7, k) or None: the exact derivatives of the interpolated
        discrete solution (including the motion of the panels with the ignition time).
    """
    control = control or DEFAULT_CONTROL
    p = np.asarray(p, float)
    dirs = tuple(directions) if sens0 is not None else ()
    var = setup.variant(dirs, p[4:8], symmetry=False)
    if var.directions != dirs:  # a monolithic step integrates more: take the loop
        var = integrator.variant("undamped" if var.stand == "balanced" else var.stand, dirs)
    z0 = np.asarray(x0, float) if sens0 is None else np.concatenate([x0, sens0.ravel(order="F")])
    rotating = np.array([not np.any(p[4:8]) and not any(d in model.UNBALANCE for d in dirs)
                         and _pure_spin(z0)])  # fmt: skip
    rows, _ = _sets(setup, var, z0[None], p[None], rotating, t_s, t0_s, "state", control)
    rows = rows[0]
    if sens0 is None:
        return rows, None
    return rows[:, : model.N_STATE], rows[:, model.N_STATE :].reshape(len(t_s), model.N_STATE, -1)


def advance(
    setup: Setup,
    z0: np.ndarray,
    p: np.ndarray,
    t0_s: float,
    t1_s: float,
    directions: tuple[str, ...] = (),
    control: StepControl | None = None,
) -> np.ndarray:
    """Advance many states from ``t0_s`` to ``t1_s`` in one compiled call.

    The stepping model: across any thrust or mass knots (each set at its own
    ignition time), with no padding.

    Parameters
    ----------
    setup
        The run (missile, units, options).
    z0
        (m, 7) states, or (m, 7 (1 + k)) states with their sensitivity matrices
        (column-major, along ``directions``, every one integrated).
    p
        (m, N_PARAM) step parameters: alpha (rad), phase (rad), ignition time (s),
        thrust scale, cg_offset_x, cg_offset_y (m), tilt_x, tilt_y (rad).
    t0_s, t1_s
        Start and end, s, on the track clock (``t1_s >= t0_s``).
    directions
        Sensitivity directions (empty: states only).

    Returns
    -------
    numpy.ndarray
        The states (and sensitivities) at ``t1_s``, shaped like ``z0``.
    """
    control = control or DEFAULT_CONTROL
    z0 = np.atleast_2d(np.asarray(z0, float))
    p = np.atleast_2d(np.asarray(p, float))
    if t1_s <= t0_s:
        return z0.copy()
    dirs = tuple(directions)
    var = setup.variant(dirs, p[:, 4:8], symmetry=False)
    if var.directions != dirs:
        var = integrator.variant("undamped" if var.stand == "balanced" else var.stand, dirs)
    balanced = ~np.any(p[:, 4:8] != 0.0, axis=1)
    unbalance_dirs = any(d in model.UNBALANCE for d in dirs)
    rotating = np.array([bool(b) and not unbalance_dirs and _pure_spin(z) for b, z in
                         zip(balanced, z0, strict=True)])  # fmt: skip
    empty = np.zeros(0)
    _, z_end = _sets(setup, var, z0, p, rotating, empty, t0_s, "state", control, t_end_s=t1_s)
    return z_end


def state_derivative(
    setup: Setup, states: np.ndarray, t_s: np.ndarray, p: np.ndarray
) -> np.ndarray:
    """Model right-hand side at each sample, (n, 7); right-continuous at knots."""
    knots, coeffs = setup.segments()
    p = np.asarray(p, float)
    tau = np.asarray(t_s, float) - p[2]  # table time, exact on any clock
    segment = coeffs[np.searchsorted(knots, tau, side="right")]
    data = np.hstack([np.zeros((len(t_s), 4)), segment]).T
    stand = setup.variant((), p[4:8]).stand
    local = p.copy()
    local[2] = 0.0
    rhs = _compiled.load().functions[dict((s, n) for n, s in _abi.RHS)[stand]].map(len(t_s))
    return rhs(states.T, tau[None, :], local, setup.constants(), data).full().T


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate body vectors ``v`` (n, 3) into the inertial frame by quaternions ``q``."""
    w, u = q[:, :1], q[:, 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def nutation_rates(states: np.ndarray, x_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nutation rate and acceleration from states and their derivatives."""
    q = states[:, :4]
    axis = _rotate(q, np.tile([0.0, 0.0, 1.0], (len(q), 1)))
    w_in = _rotate(q, states[:, 4:7])
    w_dot_in = _rotate(q, x_dot[:, 4:7])
    n_dot = np.cross(w_in, axis)
    n_ddot = np.cross(w_dot_in, axis) + np.cross(w_in, n_dot)
    s = np.hypot(axis[:, 0], axis[:, 1])
    vertical = s < 1e-12
    s_safe = np.where(vertical, 1.0, s)
    s_dot = np.where(
        vertical,
        np.hypot(n_dot[:, 0], n_dot[:, 1]),
        np.einsum("ij,ij->i", axis[:, :2], n_dot[:, :2]) / s_safe,
    )
    s_ddot = np.where(
        vertical,
        np.hypot(n_ddot[:, 0], n_ddot[:, 1]),
        (
            np.einsum("ij,ij->i", n_dot[:, :2], n_dot[:, :2])
            + np.einsum("ij,ij->i", axis[:, :2], n_ddot[:, :2])
            - s_dot**2
        )
        / s_safe,
    )
    theta_dot = s_dot * axis[:, 2] - s * n_dot[:, 2]
    theta_ddot = s_ddot * axis[:, 2] - s * n_ddot[:, 2]
    return theta_dot, theta_ddot


def nozzle_rows(
    setup: Setup,
    values: dict[str, float],
    t_s: np.ndarray,
    directions: tuple[str, ...] = (),
    control: StepControl | None = None,
    t0_s: float = 0.0,
    symmetry: bool = True,
) -> tuple[np.ndarray, tuple[str, ...]]:
    """The driver's rows for one firing: X, Y (m) and their sensitivities.

    Parameters
    ----------
    values
        alpha, phase (rad), spin (rev/s), ignition_time (s), thrust_scale, and
        cg_offset_x, cg_offset_y (m), tilt_x, tilt_y (rad) (each default the
        missile's).
    directions
        Sensitivity directions wanted (names of ``model.SENS_NAMES``).
    t0_s
        Time of the start state (``Setup.start``), s on the track clock.
    symmetry
        Take the phase from the phase symmetry where it can (default), or integrate it.

    Returns
    -------
    rows, integrated
        (n, 2 + 2 k): X, Y, then dX along the ``integrated`` directions, then dY
        along them. ``integrated`` may lack the phase: it follows from the phase
        symmetry (:func:`sensitivity`).
    """
    control = control or DEFAULT_CONTROL
    p = params_of(values, setup)
    var = setup.variant(tuple(directions), p[4:8], symmetry)
    z0, rotating = setup.start_of(np.array([values["spin"]]), p[None, 4:8], var.directions)
    rows, _ = _sets(setup, var, z0, p[None], rotating, np.asarray(t_s, float), t0_s, "xy", control)
    return rows[0], var.directions


def sensitivity(
    rows: np.ndarray,
    integrated: tuple[str, ...],
    name: str,
    values: dict[str, float] | None = None,
) -> np.ndarray:
    """d(X, Y)/d(name), (n, 2), from :func:`nozzle_rows`' output.

    The phase, when not integrated, comes from the phase symmetry (turning the
    malalignment, the CG offset and the tilt together by beta turns the track by
    beta): ``(-Y, X) + e_y d/de_x - e_x d/de_y + t_y d/dt_x - t_x d/dt_y`` at the
    unbalance of ``values`` (SI; missing entries zero).
    """
    k = len(integrated)

    def column(n: str) -> np.ndarray:
        d = integrated.index(n)
        return np.stack([rows[:, 2 + d], rows[:, 2 + k + d]], axis=1)

    if name in integrated:
        return column(name)
    if name != "phase":
        raise ValueError(f"{name!r} was not integrated")
    out = np.stack([-rows[:, 1], rows[:, 0]], axis=1)
    for direction, other, sign in PHASE_PARTNERS:
        coefficient = sign * float((values or {}).get(other, 0.0))
        if coefficient != 0.0:
            out = out + coefficient * column(direction)
    return out


def nozzle_tracks(
    setup: Setup,
    params: np.ndarray,
    t_s: np.ndarray,
    control: StepControl | None = None,
    t0_s: float = 0.0,
) -> np.ndarray:
    """Nozzle tracks for many parameter sets in one compiled call.

    Parameters
    ----------
    params
        (m, 5) or (m, 9): alpha (rad), phase (rad), spin (rev/s), ignition time (s),
        thrust scale per set, then cg_offset_x, cg_offset_y (m), tilt_x, tilt_y (rad)
        (with five columns, the missile's unbalance).
    t_s
        Shared sample times, s.
    t0_s
        Time of the start states, s.

    Returns
    -------
    numpy.ndarray
        (m, n, 2) nozzle X, Y, m.
    """
    control = control or DEFAULT_CONTROL
    params = np.atleast_2d(np.asarray(params, float))
    if params.shape[1] == 5:
        params = np.hstack([params, np.tile(setup.unbalance(), (len(params), 1))])
    p = params[:, [0, 1, 3, 4, 5, 6, 7, 8]]
    unbalance = p[:, 4:8]
    var = setup.variant((), unbalance)
    z0, rotating = setup.start_of(params[:, 2], unbalance)
    rows, _ = _sets(setup, var, z0, p, rotating, np.asarray(t_s, float), t0_s, "xy", control)
    return rows
