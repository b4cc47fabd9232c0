"""Simulate a firing: the nozzle track and the state at sample times, with sensitivities.

The numerical work is in :mod:`malinv.dynamics.integrator`; this module sets up a run (the
missile's constants and segments, the initial state, the parameters), picks the
compiled variant and turns the driver's output into tracks, states and Jacobians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .. import units
from ..errors import InputError, finite
from ..parameters import unit_of
from . import _compiled, integrator, model
from .integrator import DEFAULT_CONTROL, StepControl, nozzle_xy
from .missile import Missile, load_missile

if TYPE_CHECKING:
    from ..io.track import Track

UNIT_SYSTEMS = ("consistent", "report")
REPORT_MOMENT_FACTOR = units.INCH_M / units.FOOT_M  # in-lb / slug-in^2 taken as rad/s^2
TWO_PI = 2.0 * math.pi


def default_times(t_end_s: float = 1.2, rate_hz: float = 1000.0) -> np.ndarray:
    """Sample times 0, 1/rate, ..., t_end (s)."""
    n = math.floor(t_end_s * rate_hz + 1e-9)
    return np.arange(n + 1) / rate_hz


@dataclass(frozen=True)
class Setup:
    """Everything about a run that is not a differentiated parameter."""

    missile: Missile
    units: str = "consistent"
    inertia_rate_terms: bool = False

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
                m.cg_offset_m[0],
                m.cg_offset_m[1],
                m.gravity_m_s2,
            ]
        )

    def segments(self) -> tuple[np.ndarray, np.ndarray]:
        """The missile's knots and per-interval coefficients (:meth:`Missile.segments`)."""
        return self.missile.segments()

    @property
    def ideal(self) -> bool:
        """No pivot damping or friction and no CG offset (the smaller compiled model)."""
        return model.is_ideal(self.constants())

    def variant(self, directions: tuple[str, ...] = ()) -> tuple[str, tuple[str, ...]]:
        """The compiled step for these sensitivity ``directions``, and the directions
        it integrates (the rest follow from symmetry, see :func:`nozzle_track`)."""
        suffix = "_ideal" if self.ideal else ""
        if not directions:
            return "step" + suffix, ()
        if self.ideal and set(directions) <= {"alpha", "phase", "spin"}:
            return "sens2_ideal", model.SENS_VARIANTS["sens2"]
        return "sens5" + suffix, model.SENS_VARIANTS["sens5"]


def step_params(
    alpha: float, phase: float, ignition_time: float, thrust_scale: float
) -> np.ndarray:
    """The model's differentiated parameters ``p`` (rad, rad, s, 1)."""
    return np.array([alpha, phase, ignition_time, thrust_scale], dtype=float)


def initial_state(spin_rev_s: float) -> np.ndarray:
    """Hanging straight down, at rest but for the spin (rev/s)."""
    return np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, TWO_PI * spin_rev_s])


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
        alpha (rad), phase (rad), spin (rev/s), ignition_time (s), thrust_scale.
    units
        ``"consistent"`` or ``"report"``.
    inertia_rate_terms
        Whether the report's dI/dt terms were on.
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

    def nutation_rates(self) -> tuple[np.ndarray, np.ndarray]:
        """Nutation rate (rad/s) and acceleration (rad/s^2) at the samples.

        From the model's state derivative (right-continuous at thrust jumps). Where
        the axis is exactly vertical (the rest state), the limits for motion starting
        from rest are returned.
        """
        setup = Setup(self.missile, self.units, self.inertia_rate_terms)
        pr = self.params
        p = step_params(pr["alpha"], pr["phase"], pr["ignition_time"], pr["thrust_scale"])
        x_dot = state_derivative(setup, self.state, self.t, p)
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
            if not (math.isfinite(noise) and noise > 0):
                raise InputError("simulate", "noise", f"must be a positive number, got {noise!r}")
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
        with their units, the model's arithmetic, the samples, and the largest nozzle
        radius, the final nozzle position (``length_unit``) and the largest nutation
        (rad)."""
        factor = units.length_factor(length_unit)
        radius = float(np.hypot(self.x, self.y).max() / factor)
        x, y = float(self.x[-1] / factor), float(self.y[-1] / factor)
        return {
            "missile": self.missile.name,
            "parameters": {
                k: {"value": v, "unit": unit_of(k, length_unit)} for k, v in self.params.items()
            },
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
        Initial spin rate, rev/s.
    t
        Sample times, s (strictly increasing); default 0 to 1.2 s at 1 kHz.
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

    Returns
    -------
    SimulationResult

    Raises
    ------
    ComputationError
        If the motion cannot be integrated (a state becomes non-finite, or it would
        need more steps than the step control allows).
    """
    m = load_missile(missile)
    setup = Setup(m, units, inertia_rate_terms)
    names = ("alpha", "phase", "spin", "ignition_time", "thrust_scale")
    values = [
        finite("simulate", n, v)
        for n, v in zip(names, (alpha, phase, spin, ignition_time, thrust_scale), strict=True)
    ]
    t_s = default_times() if t is None else np.asarray(t, float)
    if t_s.ndim != 1 or t_s.size == 0 or np.any(np.diff(t_s) <= 0) or not np.all(np.isfinite(t_s)):
        raise InputError("simulate", "t", "sample times must be finite and strictly increasing")
    x0 = initial_state(values[2])
    p = step_params(values[0], values[1], values[3], values[4])
    states, _ = run(setup, x0, p, t_s, control)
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
        params=dict(zip(names, values, strict=True)),
        units=units,
        inertia_rate_terms=inertia_rate_terms,
    )


def _spin_forward(
    z: np.ndarray, dt: np.ndarray, n_dir: int, ign_col: int, moves_with_ignition: bool
) -> np.ndarray:
    """A body spinning about the vertical, and nothing else, ``dt`` later (s).

    ``z`` (7 (1 + k),) is the state and its sensitivities (column-major); returns
    (len(dt), 7 (1 + k)). On an ideal stand before ignition this is the exact motion:
    the quaternion turns about z by ``omega dt / 2``. With ``moves_with_ignition`` the
    end time is the ignition time, so d(dt)/d(ignition time) = 1.
    """
    n_x = model.N_STATE
    dt = np.atleast_1d(np.asarray(dt, float))
    phi0 = math.atan2(z[3], z[0])
    omega = z[6]
    phi = phi0 + 0.5 * omega * dt
    out = np.tile(z, (len(dt), 1))
    out[:, 0], out[:, 3] = np.cos(phi), np.sin(phi)
    if n_dir:
        sens = z[n_x:].reshape(n_dir, n_x)  # direction-major rows of S^T
        d_phi0 = -math.sin(phi0) * sens[:, 0] + math.cos(phi0) * sens[:, 3]
        d_phi = d_phi0[None, :] + 0.5 * dt[:, None] * sens[None, :, 6]
        if moves_with_ignition and ign_col >= 0:
            d_phi[:, ign_col] += 0.5 * omega
        block = np.tile(sens, (len(dt), 1, 1))  # (k_t, n_dir, 7)
        block[:, :, 0] = -np.sin(phi)[:, None] * d_phi
        block[:, :, 3] = np.cos(phi)[:, None] * d_phi
        out[:, n_x:] = block.reshape(len(dt), -1)
    return out


def _pure_spin(z: np.ndarray) -> bool:
    """Whether the state hangs straight with only its spin (q_x = q_y = w_x = w_y = 0)."""
    return bool(z[1] == 0.0 and z[2] == 0.0 and z[4] == 0.0 and z[5] == 0.0)


def _sets(
    setup: Setup,
    variant: str,
    z0: np.ndarray,
    p: np.ndarray,
    t_s: np.ndarray,
    t0_s: float,
    mode: str,
    control: StepControl,
    t_end_s: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Run several parameter sets from ``t0_s`` over the shared sample times ``t_s``.

    ``z0`` (m, nz) and ``p`` (m, 4) hold each set's initial augmented state and
    parameters. Samples at or before the start get the initial state. On an ideal
    stand a set that only spins until a later ignition starts its integration at the
    ignition, from the exact spinning state (no steps through a long wait). Returns
    the driver's rows per set, (m, n, width), and each set's state at ``t_end_s``
    (default: the last sample).
    """
    knots, coeffs = setup.segments()
    nozzle = setup.missile.nozzle_z_m
    t_end = float(t_s[-1]) if t_end_s is None else float(t_end_s)
    n_dir = z0.shape[1] // model.N_STATE - 1
    directions = model.SENS_VARIANTS[_compiled.variant_of(variant)] if n_dir else ()
    ign_col = directions.index("ignition_time") if "ignition_time" in directions else -1
    ideal = setup.ideal
    skip = np.array(
        [ideal and p[i, 2] > t0_s and p[i, 2] < t_end and _pure_spin(z0[i]) for i in range(len(z0))]
    )
    keys = np.round(p[:, 2], 15) + np.where(skip, 0.0, np.inf)
    groups: dict[float, tuple] = {}
    starts = np.array(z0, float, copy=True)
    for i in range(len(z0)):
        if skip[i]:
            starts[i] = _spin_forward(z0[i], p[i, 2] - t0_s, n_dir, ign_col, True)[0]
        key = float(keys[i])
        if key not in groups:
            t_ign = float(p[i, 2])
            begin = t_ign if skip[i] else t0_s
            panels = integrator.make_panels(
                begin, t_end, t_ign, knots, coeffs, control.h_max_s, start_moves=bool(skip[i])
            )
            index, frac, dfrac = integrator.locate(panels, t_s, begin)
            later = index >= 0
            counts = np.bincount(index[later], minlength=len(panels.start_s))
            groups[key] = (panels, later, frac[later], dfrac[later], counts)
    parts = [groups[float(k)] for k in keys]
    panel_offset = np.concatenate([[0], np.cumsum([len(q[0].start_s) for q in parts])])
    sample_offset = np.concatenate([[0], np.cumsum(np.concatenate([q[4] for q in parts]))])
    consts = np.tile(setup.constants(), (len(z0), 1))
    width = (2 + 2 * n_dir) if mode == "xy" else model.N_STATE * (1 + n_dir)
    single = len(z0) == 1 and (len(t_s) == 0 or not parts[0][1][0] or parts[0][1].all())
    # One set whose later samples form the tail of t_s: the driver writes into the result.
    rows = np.empty((len(z0), len(t_s), width))
    n_early = int((~parts[0][1]).sum()) if single else 0
    out, z_end = integrator.execute(
        variant,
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
    )
    later = np.stack([part[1] for part in parts])
    if not single:
        rows[later] = out  # row-major: set by set, sample by sample, as the driver wrote them
    early = ~later
    if early.any():
        # Samples before the start: the initial state, or the exact spin up to ignition.
        pieces = []
        for i in np.flatnonzero(early.any(axis=1)):
            if skip[i]:
                pieces.append(_spin_forward(z0[i], t_s[early[i]] - t0_s, n_dir, ign_col, False))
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
) -> tuple[np.ndarray, np.ndarray | None]:
    """States at the sample times ``t_s`` and, with ``sens0``, their sensitivities.

    Parameters
    ----------
    setup, x0, p
        The run, the state at ``t0_s`` (7,) and the step parameters (4,).
    t_s
        Sample times, s, increasing; those at or before ``t0_s`` get ``x0``.
    sens0
        (7, 5): d x0 / d(alpha, phase, spin, ignition_time, thrust_scale).

    Returns
    -------
    states, sens
        (n, 7), and (n, 7, 5) or None: the exact derivatives of the interpolated
        discrete solution (including the motion of the panels with the ignition time).
    """
    control = control or DEFAULT_CONTROL
    variant, directions = setup.variant(model.SENS_NAMES if sens0 is not None else ())
    if sens0 is not None and len(directions) != model.N_SENS:
        variant = "sens5" + ("_ideal" if setup.ideal else "")
    z0 = np.asarray(x0, float) if sens0 is None else np.concatenate([x0, sens0.ravel(order="F")])
    rows, _ = _sets(
        setup, variant, z0[None], np.asarray(p, float)[None], t_s, t0_s, "state", control
    )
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
        (column-major, along the k directions of :meth:`Setup.variant`).
    p
        (m, 4) step parameters: alpha (rad), phase (rad), ignition time (s),
        thrust scale.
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
    variant, _ = setup.variant(directions)
    z0 = np.atleast_2d(np.asarray(z0, float))
    p = np.atleast_2d(np.asarray(p, float))
    if t1_s <= t0_s:
        return z0.copy()
    empty = np.zeros(0)
    _, z_end = _sets(setup, variant, z0, p, empty, t0_s, "state", control, t_end_s=t1_s)
    return z_end


def state_derivative(
    setup: Setup, states: np.ndarray, t_s: np.ndarray, p: np.ndarray
) -> np.ndarray:
    """Model right-hand side at each sample, (n, 7); right-continuous at knots."""
    knots, coeffs = setup.segments()
    segment = coeffs[np.searchsorted(knots, t_s - p[2], side="right")]
    data = np.hstack([np.zeros((len(t_s), 4)), segment]).T
    c = setup.constants()
    name = "rhs_ideal" if model.is_ideal(c) else "rhs"
    rhs = _compiled.load().functions[name].map(len(t_s))
    return rhs(states.T, t_s[None, :], p, c, data).full().T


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
) -> tuple[np.ndarray, tuple[str, ...]]:
    """The driver's rows for one firing: X, Y (m) and their sensitivities.

    Parameters
    ----------
    values
        alpha, phase (rad), spin (rev/s), ignition_time (s), thrust_scale.
    directions
        Sensitivity directions wanted (names of ``model.SENS_NAMES``).

    Returns
    -------
    rows, integrated
        (n, 2 + 2 k): X, Y, then dX along the ``integrated`` directions, then dY
        along them. ``integrated`` may lack the phase: on an ideal stand it follows
        from symmetry, d(X, Y)/d(phase) = (-Y, X).
    """
    control = control or DEFAULT_CONTROL
    variant, integrated = setup.variant(tuple(directions))
    x0 = initial_state(values["spin"])
    z0 = x0
    if integrated:
        sens0 = np.zeros((model.N_STATE, len(integrated)))
        sens0[6, integrated.index("spin")] = TWO_PI
        z0 = np.concatenate([x0, sens0.ravel(order="F")])
    v = values
    p = step_params(v["alpha"], v["phase"], v["ignition_time"], v["thrust_scale"])
    rows, _ = _sets(setup, variant, z0[None], p[None], np.asarray(t_s, float), 0.0, "xy", control)
    return rows[0], integrated


def nozzle_track(
    setup: Setup,
    alpha: float,
    phase: float,
    spin: float,
    t_s: np.ndarray,
    ignition_time: float = 0.0,
    thrust_scale: float = 1.0,
    jacobian: bool | tuple[str, ...] = False,
    control: StepControl | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Nozzle X, Y (m) at ``t_s`` and, optionally, their exact sensitivities.

    Parameters
    ----------
    setup
        Missile and model options.
    alpha, phase
        Malalignment angle and thrust phase, rad.
    spin
        Initial spin, rev/s.
    t_s
        Sample times, s, increasing.
    ignition_time
        s on the track clock.
    thrust_scale
        Factor on the thrust curve.
    jacobian
        Sensitivity directions, a tuple of names from ``alpha``, ``phase``, ``spin``,
        ``ignition_time``, ``thrust_scale`` (``True``: all five), propagated through
        the integrator as the derivative of the discrete solution (see
        :func:`nozzle_rows` for the phase on an ideal stand).
    control
        Step control (default :data:`malinv.dynamics.integrator.DEFAULT_CONTROL`).

    Returns
    -------
    xy
        (n, 2), m.
    jac
        (n, 2, k) in m per (rad, rad, rev/s, s, 1), columns in the order asked, or
        None.
    """
    wanted = model.SENS_NAMES if jacobian is True else tuple(jacobian or ())
    values = {
        "alpha": alpha, "phase": phase, "spin": spin, "ignition_time": ignition_time,
        "thrust_scale": thrust_scale,
    }  # fmt: skip
    rows, integrated = nozzle_rows(setup, values, t_s, wanted, control)
    xy = rows[:, :2]
    if not wanted:
        return xy, None
    jac = np.empty((len(rows), 2, len(wanted)))
    for j, name in enumerate(wanted):
        jac[:, :, j] = sensitivity(rows, integrated, name)
    return xy, jac


def sensitivity(rows: np.ndarray, integrated: tuple[str, ...], name: str) -> np.ndarray:
    """d(X, Y)/d(name), (n, 2), from :func:`nozzle_rows`' output."""
    k = len(integrated)
    if name in integrated:
        d = integrated.index(name)
        return np.stack([rows[:, 2 + d], rows[:, 2 + k + d]], axis=1)
    return np.stack([-rows[:, 1], rows[:, 0]], axis=1)  # phase on an ideal stand


def nozzle_tracks(
    setup: Setup, params: np.ndarray, t_s: np.ndarray, control: StepControl | None = None
) -> np.ndarray:
    """Nozzle tracks for many parameter sets in one compiled call.

    Parameters
    ----------
    params
        (m, 5): alpha (rad), phase (rad), spin (rev/s), ignition time (s), thrust
        scale per set.
    t_s
        Shared sample times, s.

    Returns
    -------
    numpy.ndarray
        (m, n, 2) nozzle X, Y, m.
    """
    control = control or DEFAULT_CONTROL
    params = np.atleast_2d(np.asarray(params, float))
    variant, _ = setup.variant()
    z0 = np.zeros((len(params), model.N_STATE))
    z0[:, 0] = 1.0
    z0[:, 6] = TWO_PI * params[:, 2]
    p = params[:, [0, 1, 3, 4]]
    rows, _ = _sets(setup, variant, z0, p, np.asarray(t_s, float), 0.0, "xy", control)
    return rows
