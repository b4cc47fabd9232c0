"""The unscented Kalman filter's mechanics: state layout, one pass over a track.

The state is the attitude as an error rotation about a reference quaternion (a
rotation vector in the body frame, so no 4-vector sits in the covariance), the body
rates, the malalignment as ``a = alpha cos(phase)``, ``b = alpha sin(phase)`` (no phase
wrap, no singularity at alpha = 0) and the optional free parameters (ignition time,
thrust scale, offsets, the four unbalance parameters). Each step is filterpy's
``UnscentedKalmanFilter`` with ``MerweScaledSigmaPoints``: predict (every sigma point
advanced by the stepping model across any thrust and mass knots, the errors taken
about the propagated central point), update with the nozzle X, Y, then the mean
attitude error folded into the reference and zeroed. P is symmetrised every step and
a process-noise floor keeps it positive definite.

Two implementations, held equal by the tests: :func:`run_fast`, the whole loop in the
compiled driver (``malinv_ukf`` in ``_driver.c``), and :func:`run_filterpy`, stock
filterpy calling the model once per sigma point (the reference, and the fallback
without a C compiler).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..dynamics import _abi, _compiled, integrator
from ..dynamics.integrator import DEFAULT_CONTROL, StepControl
from ..dynamics.simulation import Setup, advance
from ..errors import ComputationError

ATTITUDE = ("e_x", "e_y", "e_z")
RATES = ("w_x", "w_y", "w_z")
EXTRAS = _abi.UKF_EXTRAS  # ignition_time, thrust_scale, offset_x, offset_y, unbalance
UNBALANCE = EXTRAS[4:]
N_CORE = 8  # attitude error, rates, a, b
# Panels the filter may need between two samples: a gap of more (a clock that jumps by
# hours) is refused rather than integrated.
MAX_PANELS_PER_GAP = 10_000_000


@dataclass(frozen=True)
class Layout:
    """Which optional parameters are states, and the values of the others.

    Attributes
    ----------
    extras
        The optional free parameters in the state, in :data:`EXTRAS` order, then
        ``"spin"`` (the initial spin, rev/s: a constant the dynamics do not use, for a
        stand whose roll rate changes, so that the filter still estimates where it
        started).
    fixed
        Values (SI) of the :data:`EXTRAS` (``ignition_time, thrust_scale, offset_x,
        offset_y, cg_offset_x, cg_offset_y, tilt_x, tilt_y``) when not states; four
        values (no unbalance) are taken as a balanced missile.
    """

    extras: tuple[str, ...]
    fixed: tuple[float, ...]

    def __post_init__(self) -> None:
        fixed = tuple(float(v) for v in self.fixed)
        if len(fixed) == 4:
            fixed += (0.0,) * len(UNBALANCE)
        if len(fixed) != len(EXTRAS):
            raise ValueError(f"ukf.Layout: fixed needs {len(EXTRAS)} values")
        object.__setattr__(self, "fixed", fixed)

    @property
    def names(self) -> tuple[str, ...]:
        """State names, in order."""
        return (*ATTITUDE, *RATES, "a", "b", *self.extras)

    @property
    def n(self) -> int:
        """State dimension."""
        return N_CORE + len(self.extras)

    def index(self, name: str) -> int:
        """State index of ``name``."""
        return self.names.index(name)

    def codes(self) -> np.ndarray:
        """The driver's layout: state indices of a, b and each of :data:`EXTRAS` (-1 if
        fixed)."""
        idx = [6, 7] + [self.index(e) if e in self.extras else -1 for e in EXTRAS]
        return np.array(idx, dtype=np.int32)

    def value(self, s: np.ndarray, name: str) -> float:
        """The value (SI) of extra ``name`` in state ``s``: a state, or fixed."""
        if name in self.extras:
            return float(s[self.index(name)])
        return self.fixed[EXTRAS.index(name)]

    def params(self, s: np.ndarray) -> np.ndarray:
        """Step parameters (alpha, phase, ignition time, thrust scale, unbalance) of
        state ``s``."""
        a, b = s[6], s[7]
        rest = [self.value(s, n) for n in ("ignition_time", "thrust_scale", *UNBALANCE)]
        return np.array([math.hypot(a, b), math.atan2(b, a), *rest])

    def unbalanced(self) -> bool:
        """Whether the unbalance is in the state or fixed at a nonzero value."""
        fixed = dict(zip(EXTRAS, self.fixed, strict=True))
        return any(n in self.extras or fixed[n] != 0.0 for n in UNBALANCE)

    def offsets(self, s: np.ndarray) -> tuple[float, float]:
        """Track offsets (m) of state ``s``."""
        return self.value(s, "offset_x"), self.value(s, "offset_y")


@dataclass(frozen=True)
class Tuning:
    """The filter's constants.

    Attributes
    ----------
    alpha, beta, kappa
        Merwe's sigma-point spread and weights (kappa = 3 - n when None).
    floor
        Process-noise floor per step, as a fraction of each prior variance.
    """

    alpha: float = 0.5
    beta: float = 2.0
    kappa: float | None = None
    floor: float = 1e-12

    def ut(self, n: int) -> tuple[float, float, float]:
        """(alpha, beta, kappa) for a state of dimension ``n``."""
        return self.alpha, self.beta, 3.0 - n if self.kappa is None else self.kappa


def history_kept(n: int) -> np.ndarray:
    """The covariance elements a filter history reads (row-major indices ``r n + c``
    into an ``n``-state P): every variance, and the covariance of ``a`` and ``b``
    (alpha's and the phase's standard deviations need it). ``n + 1`` doubles a sample,
    against ``n n`` for the whole matrix."""
    return np.array([*(i * n + i for i in range(n)), 6 * n + 7], dtype=np.int32)


@dataclass(frozen=True)
class Pass:
    """One pass of the filter over a track.

    Attributes
    ----------
    x
        State after each sample (N, n), SI units.
    P_kept, kept
        The covariance elements kept after each sample (N, k), and their row-major
        indices ``r n + c`` (k); all ``n n`` of them unless the pass was asked for
        fewer (:func:`history_kept`): :attr:`P` and :meth:`cov` read them.
    innovation, S3
        Measured minus predicted nozzle X, Y (N, 2), m, and the innovation covariance's
        elements (N, 3: Sxx, Sxy, Syy), m^2 (:attr:`S` the matrices); NaN at dropouts.
    nis
        Normalised innovation squared per sample (NaN at dropouts).
    x_end, P_end, q_end
        The final state, covariance and reference quaternion.
    n_steps
        Model substeps taken.
    """

    x: np.ndarray
    P_kept: np.ndarray
    kept: np.ndarray
    innovation: np.ndarray
    S3: np.ndarray
    nis: np.ndarray
    x_end: np.ndarray
    P_end: np.ndarray
    q_end: np.ndarray
    n_steps: int

    @property
    def P(self) -> np.ndarray:
        """The covariance after each sample (N, n, n), m and rad as the state; only
        when the pass kept every element (a :class:`ValueError` otherwise)."""
        n = self.x.shape[1]
        if not np.array_equal(self.kept, np.arange(n * n)):
            raise ValueError("ukf.Pass: this pass kept only some covariance elements")
        return self.P_kept.reshape(len(self.x), n, n)

    def cov(self, r: int, c: int) -> np.ndarray:
        """Element (r, c) of the covariance after each sample (N,): one the pass kept
        (or its transpose: P is symmetric), else a :class:`ValueError`."""
        n = self.x.shape[1]
        for index in (r * n + c, c * n + r):
            hit = np.flatnonzero(self.kept == index)
            if hit.size:
                return self.P_kept[:, hit[0]]
        raise ValueError(f"ukf.Pass: covariance element ({r}, {c}) was not kept")

    @property
    def S(self) -> np.ndarray:
        """The innovation covariance after each sample (N, 2, 2), m^2."""
        s3 = self.S3
        return np.stack([s3[:, :2], s3[:, 1:]], axis=1)

    @property
    def log_likelihood(self) -> float:
        """Sum over updates of log N(innovation; 0, S): the data's likelihood under
        this pass's model and start."""
        ok = ~np.isnan(self.nis)
        det = self.S3[ok, 0] * self.S3[ok, 2] - self.S3[ok, 1] ** 2
        return float(-0.5 * np.sum(self.nis[ok] + np.log(det) + 2 * math.log(2 * math.pi)))


def _kept(n: int, kept: np.ndarray | None) -> np.ndarray:
    """The row-major indices of P to keep: ``kept`` checked, or all of them."""
    if kept is None:
        return np.arange(n * n, dtype=np.int32)
    out = np.ascontiguousarray(kept, dtype=np.int32)
    if out.ndim != 1 or np.any(out < 0) or np.any(out >= n * n):
        raise ValueError(f"ukf: kept must be indices into an {n} x {n} covariance")
    return out


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w0, x0, y0, z0 = a
    w1, x1, y1, z1 = b
    return np.array([
        w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1,
        w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1,
        w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1,
        w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1,
    ])  # fmt: skip


def qexp(e: np.ndarray) -> np.ndarray:
    """The quaternion (w, x, y, z) of rotation vector ``e`` (rad)."""
    th = math.sqrt(float(e[0] ** 2 + e[1] ** 2 + e[2] ** 2))
    k = 0.5 - th * th / 48.0 if th < 1e-8 else math.sin(0.5 * th) / th
    return np.array([math.cos(0.5 * th), k * e[0], k * e[1], k * e[2]])


def qlog(q: np.ndarray) -> np.ndarray:
    """The rotation vector (rad) of quaternion ``q``, the shorter way round."""
    sgn = -1.0 if q[0] < 0 else 1.0
    w, s = sgn * q[0], math.sqrt(float(q[1] ** 2 + q[2] ** 2 + q[3] ** 2))
    k = 2.0 / w if s < 1e-8 else 2.0 * math.atan2(s, w) / s
    return sgn * k * np.asarray(q[1:], float)


def _conj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def _check(t: np.ndarray, meas: np.ndarray, x0: np.ndarray, P0: np.ndarray) -> None:
    if len(t) == 0 or meas.shape != (len(t), 2):
        raise ValueError("ukf: t (n,) and measurements (n, 2) are needed")
    if np.any(x0[:3] != 0):
        raise ValueError("ukf: the prior's attitude error must be zero")
    if P0.shape != (len(x0), len(x0)):
        raise ValueError("ukf: P0 must be (n, n)")


def _failure(status: int, t: float) -> ComputationError:
    code = _abi.CODE
    what = {
        code["NOT_FINITE"]: "the state or its covariance is no longer finite",
        code["TOO_MANY_STEPS"]: "the motion needs too many integration steps",
        code["NOT_POSITIVE_DEFINITE"]: "the covariance lost positive definiteness",
        code["SINGULAR_INNOVATION"]: "the innovation covariance is singular",
        code["TOO_FAST"]: "the body turned faster than the step control allows",
        code["TOO_MANY_PANELS"]: "a gap between samples needs too many integration panels",
        code["NO_MEMORY"]: "out of memory",
        code["CANCELLED"]: "interrupted",
    }.get(status, f"the compiled filter failed (status {status})")
    return ComputationError(
        f"the filter failed at t = {t:.6g} s: {what} (the model cannot follow the log "
        "from this start: check the missile and the log)"
    )


def run_fast(
    setup: Setup,
    layout: Layout,
    t: np.ndarray,
    meas: np.ndarray,
    x0: np.ndarray,
    P0: np.ndarray,
    q0: np.ndarray,
    R: np.ndarray,
    tuning: Tuning = Tuning(),
    t_start: float = 0.0,
    control: StepControl = DEFAULT_CONTROL,
    floor: np.ndarray | None = None,
    kept: np.ndarray | None = None,
) -> Pass:
    """One pass in the compiled driver.

    Parameters
    ----------
    setup, layout
        The run and the state's layout.
    t, meas
        Sample times (s) and nozzle X, Y (n, 2), m (NaN: a dropout, predict only).
    x0, P0, q0
        The prior at ``t_start``: state (zero attitude error), covariance, reference
        quaternion.
    R
        The camera's noise covariance (2, 2), m^2.
    tuning, control
        The filter's constants and the integrator's step control.
    t_start
        Time of the prior, s.
    floor
        Process-noise floor added to P's diagonal each step (default: ``tuning.floor``
        times the prior's variances; give it when continuing a pass from its end).
    kept
        Row-major indices ``r n + c`` of the covariance elements to keep after each
        sample (:func:`history_kept`: what a filter history reads); default all
        ``n n``, which at a million samples and 11 states is 1 GB.
    """
    loaded = _compiled.load()
    if loaded.ukf is None:
        return run_filterpy(
            setup, layout, t, meas, x0, P0, q0, R, tuning, t_start, control, floor, kept
        )
    n, N = layout.n, len(t)
    kept = _kept(n, kept)
    t = np.ascontiguousarray(t, float)
    meas = np.ascontiguousarray(meas, float)
    x0 = np.array(x0, float)
    P0 = np.ascontiguousarray(P0, float)
    _check(t, meas, x0, P0)
    floor = np.ascontiguousarray(tuning.floor * np.diag(P0) if floor is None else floor, float)
    # The compiled loop runs on a clock that starts at t_start (exact at any clock).
    t_loc = t - t_start
    fixed = np.array(layout.fixed, float)
    fixed[0] -= t_start
    ign = layout.index("ignition_time") if "ignition_time" in layout.extras else -1
    if ign >= 0:
        x0[ign] -= t_start
    knots, coeffs = setup.segments()
    knots = np.ascontiguousarray(knots, float)
    coeffs = np.ascontiguousarray(coeffs, float)
    gap = max(float(t_loc[0]), float(np.max(np.diff(t_loc), initial=0.0)), 0.0)
    max_panels = math.ceil(gap / control.h_max_s) + 2 * len(knots) + 4
    if max_panels > MAX_PANELS_PER_GAP:
        raise ComputationError(
            f"the filter would integrate {gap:.6g} s between two samples "
            f"({max_panels} panels, more than {MAX_PANELS_PER_GAP}): check the log's clock"
        )
    out = {
        "x": np.empty((N, n)), "P": np.empty((N, len(kept))), "innovation": np.empty((N, 2)),
        "S3": np.empty((N, 3)), "nis": np.empty(N),
    }  # fmt: skip
    x_end, P_end, q_end = np.empty(n), np.empty((n, n)), np.empty(4)
    var = setup.variant((), np.full(4, 1.0 if layout.unbalanced() else 0.0))
    inputs = {
        "q_ref0": np.ascontiguousarray(q0, float), "q_rate": np.zeros((n, n)),
        "R": np.ascontiguousarray(R, float), "layout": layout.codes(), "fixed": fixed,
        "c": np.ascontiguousarray(setup.constants()), "ut": np.array(tuning.ut(n), float),
    }  # fmt: skip
    args = _abi.UkfArgs(
        step=var.step, n=n, n_samples=N, n_knots=len(knots), t=t_loc.ctypes.data,
        meas=meas.ctypes.data, t_start=0.0, x0=x0.ctypes.data, P0=P0.ctypes.data,
        q_floor=floor.ctypes.data, knots=knots.ctypes.data, coeffs=coeffs.ctypes.data,
        h_max=float(control.h_max_s), nozzle_z=float(setup.missile.nozzle_z_m),
        max_turn=float(control.max_turn_rad), max_rate=float(control.max_rate_rad_s),
        max_steps=int(control.max_steps), max_panels=max_panels,
        x_hist=out["x"].ctypes.data, n_kept=len(kept), kept=kept.ctypes.data,
        P_kept=out["P"].ctypes.data,
        innov=out["innovation"].ctypes.data, S_hist=out["S3"].ctypes.data,
        nis=out["nis"].ctypes.data, x_end=x_end.ctypes.data, P_end=P_end.ctypes.data,
        q_end=q_end.ctypes.data,
        **{name: a.ctypes.data for name, a in inputs.items()},
    )  # fmt: skip
    status = integrator.call(loaded.ukf, args)
    if status:
        raise _failure(status, float(t[min(args.fail, N - 1)]))
    if ign >= 0:
        out["x"][:, ign] += t_start
        x_end[ign] += t_start
    return Pass(
        out["x"], out["P"], kept, out["innovation"], out["S3"], out["nis"], x_end, P_end, q_end,
        int(args.n_steps),
    )  # fmt: skip


def run_filterpy(
    setup: Setup,
    layout: Layout,
    t: np.ndarray,
    meas: np.ndarray,
    x0: np.ndarray,
    P0: np.ndarray,
    q0: np.ndarray,
    R: np.ndarray,
    tuning: Tuning = Tuning(),
    t_start: float = 0.0,
    control: StepControl = DEFAULT_CONTROL,
    floor: np.ndarray | None = None,
    kept: np.ndarray | None = None,
) -> Pass:
    """One pass with stock filterpy (``UnscentedKalmanFilter``,
    ``MerweScaledSigmaPoints``), the model called once per sigma point: the reference
    for :func:`run_fast` (same arguments)."""
    import scipy.linalg
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    _check(t, meas, np.asarray(x0, float), np.asarray(P0, float))
    n = layout.n
    a, b, k = tuning.ut(n)
    points = MerweScaledSigmaPoints(n, a, b, k, sqrt_method=scipy.linalg.cholesky)
    nozzle = setup.missile.nozzle_z_m
    now = {"q_ref": np.asarray(q0, float), "q_new": None, "t0": t_start, "t1": t_start}

    def propagate(s: np.ndarray) -> np.ndarray:
        z = np.concatenate([_qmul(now["q_ref"], qexp(s[:3])), s[3:6]])
        if now["t1"] > now["t0"]:
            z = advance(setup, z, layout.params(s), now["t0"], now["t1"], control=control)[0]
        z[:4] /= np.linalg.norm(z[:4])
        return z

    def fx(s: np.ndarray, dt: float) -> np.ndarray:
        z = propagate(s)
        out = np.array(s, float, copy=True)
        out[:3] = qlog(_qmul(_conj(now["q_new"]), z[:4]))
        out[3:6] = z[4:7]
        return out

    def hx(s: np.ndarray) -> np.ndarray:
        q = _qmul(now["q_new"], qexp(s[:3]))
        w, x, y, z = q
        ox, oy = layout.offsets(s)
        return np.array([2 * nozzle * (x * z + w * y) + ox, 2 * nozzle * (y * z - w * x) + oy])

    ukf = UnscentedKalmanFilter(n, 2, 1e-3, hx, fx, points)
    ukf.x = np.array(x0, float)
    ukf.P = np.array(P0, float)
    ukf.R = np.array(R, float)
    floor = np.diag(tuning.floor * np.diag(P0) if floor is None else np.asarray(floor, float))
    N = len(t)
    kept = _kept(n, kept)
    hist = {
        "x": np.empty((N, n)), "P": np.empty((N, len(kept))), "innovation": np.full((N, 2), np.nan),
        "S3": np.full((N, 3), np.nan), "nis": np.full(N, np.nan),
    }  # fmt: skip
    for i in range(N):
        now["t1"] = max(float(t[i]), now["t0"])
        ukf.Q = floor
        now["q_new"] = propagate(ukf.x)[:4]  # the central sigma point is the mean
        try:
            ukf.predict(dt=now["t1"] - now["t0"])
            if not np.any(np.isnan(meas[i])):
                ukf.update(meas[i])
                hist["innovation"][i] = ukf.y
                hist["S3"][i] = ukf.S[0, 0], ukf.S[0, 1], ukf.S[1, 1]
                hist["nis"][i] = float(ukf.y @ np.linalg.inv(ukf.S) @ ukf.y)
        except (np.linalg.LinAlgError, ValueError):
            raise _failure(5, float(t[i])) from None
        ukf.P = 0.5 * (ukf.P + ukf.P.T)
        q = _qmul(now["q_new"], qexp(ukf.x[:3]))
        now["q_ref"] = q / np.linalg.norm(q)
        ukf.x[:3] = 0.0
        hist["x"][i], hist["P"][i] = ukf.x, ukf.P.reshape(-1)[kept]
        now["t0"] = now["t1"]
    return Pass(
        hist["x"], hist["P"], kept, hist["innovation"], hist["S3"], hist["nis"], ukf.x.copy(),
        ukf.P.copy(), now["q_ref"].copy(), 0,
    )  # fmt: skip
