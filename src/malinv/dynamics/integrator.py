"""The integrator: advance the model, for one parameter set or many, and sample it.

The time axis is cut into **panels**: every thrust or mass-property knot (shifted by
the ignition time) is a panel boundary, so the scheme never steps across a jump or a
kink, and no panel is longer than ``StepControl.h_max_s``. Each panel is split into
equal substeps so that the body turns at most ``StepControl.max_turn_rad`` in one
(the rate is read from the state at the panel's start and checked at its end: if the
body sped up, the panel is redone finer). Samples fall between substeps and come
from the scheme's 7th-order dense output.

Panel boundaries tied to a knot move with the ignition time (a node at
``u + v t_ign``), which makes the discrete solution, and the interpolated samples,
differentiable in it too: the sensitivities are the exact derivatives of the
discrete solution (the substep counts, integers, held fixed).

A step is a :class:`Variant`: a monolithic compiled step (the balanced stand's
sensitivities along alpha and spin, or also the ignition time and thrust scale; the
plain steps), or the driver's loop over the scheme's stages along any directions.

The loop runs in C (``_driver.c``) when a compiler is available, else in
:func:`_run_python`, its twin on CasADi's virtual machine. Every compiled call is
bounded (:class:`StepControl`) and stops on Ctrl-C or SIGTERM (:func:`call`).
"""

from __future__ import annotations

import ctypes
import math
import threading
from dataclasses import dataclass

import numpy as np

from ..errors import ComputationError
from . import _abi, _compiled, model

N_X = model.N_STATE
N_DATA = model.N_STEP_DATA
N_DENSE = 7


@dataclass(frozen=True)
class StepControl:
    """How finely to integrate, and how much work one call may do.

    Attributes
    ----------
    h_max_s
        Longest panel, s.
    max_turn_rad
        Largest rotation of the body in one substep, rad.
    max_steps
        Substeps allowed in one call (all parameter sets, all samples of a filter's
        pass together); more is a :class:`ComputationError`.
    max_rate_rad_s
        A body turning faster than this (rad/s) has diverged: a
        :class:`ComputationError`. The fit's most violent motion (alpha 0.2 rad, spin
        50 rev/s) stays below 1500 rad/s; the bound keeps every panel to at most
        ``h_max_s max_rate_rad_s / max_turn_rad`` substeps, so a wild input cannot
        run for minutes.
    """

    h_max_s: float = 0.01
    max_turn_rad: float = 0.15
    max_steps: int = 50_000_000
    max_rate_rad_s: float = 2e4


DEFAULT_CONTROL = StepControl()


@dataclass(frozen=True)
class Panels:
    """Panels from a start time to an end time for one ignition time.

    Attributes
    ----------
    data
        (n, N_STEP_DATA) per-panel data for the model (``t_u, t_v, h_u, h_v`` and the
        segment's coefficients; see :mod:`malinv.dynamics.model`).
    start_s, length_s
        Each panel's start time and length, s, at this ignition time.
    """

    data: np.ndarray
    start_s: np.ndarray
    length_s: np.ndarray


def make_panels(
    t0_s: float,
    t_end_s: float,
    ignition_time_s: float,
    knots_s: np.ndarray,
    coeffs: np.ndarray,
    h_max_s: float,
    start_moves: bool = False,
) -> Panels:
    """Panels covering ``[t0_s, t_end_s]``: split at every knot, at most ``h_max_s``.

    With ``start_moves`` the start is the ignition itself (``t0_s`` must equal it) and
    moves with it, like the knots.
    """
    knot_t = knots_s + ignition_time_s
    inside = (knot_t > t0_s) & (knot_t < t_end_s)
    # Fixed points (u, v) at time u + v * t_ign: the start, the knots, the end.
    first = (0.0, 1.0) if start_moves else (t0_s, 0.0)
    u = np.concatenate([[first[0]], knots_s[inside], [t_end_s]])
    v = np.concatenate([[first[1]], np.ones(int(inside.sum())), [0.0]])
    if t_end_s <= t0_s:
        empty = np.zeros((0, N_DATA))
        return Panels(empty, np.zeros(0), np.zeros(0))
    order = np.argsort(u + v * ignition_time_s, kind="stable")
    u, v = u[order], v[order]
    gaps = np.diff(u + v * ignition_time_s)
    n_sub = np.maximum(1, np.ceil(gaps / h_max_s - 1e-9)).astype(np.int64)
    total = int(n_sub.sum())
    if total > DEFAULT_CONTROL.max_steps:
        raise ComputationError(
            f"integrating {t_end_s - t0_s:.6g} s in panels of {h_max_s:.3g} s needs "
            f"{total} panels (more than {DEFAULT_CONTROL.max_steps})"
        )
    first = np.repeat(np.arange(len(gaps)), n_sub)
    offset = np.arange(total) - np.repeat(np.cumsum(n_sub) - n_sub, n_sub)
    frac = offset / n_sub[first]
    du, dv = np.diff(u), np.diff(v)
    t_u = u[first] + frac * du[first]
    t_v = v[first] + frac * dv[first]
    h_u = du[first] / n_sub[first]
    h_v = dv[first] / n_sub[first]
    start = t_u + t_v * ignition_time_s
    h = h_u + h_v * ignition_time_s
    mid_tau = start + 0.5 * h - ignition_time_s
    segment = coeffs[np.searchsorted(knots_s, mid_tau, side="right")]
    data = np.column_stack([t_u, t_v, h_u, h_v, segment])
    return Panels(np.ascontiguousarray(data), start, h)


def locate(
    panels: Panels, t_s: np.ndarray, t0_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where each sample falls: panel index (-1 at or before ``t0_s``), fraction of
    the panel in [0, 1], and d(fraction)/d(ignition time) (1/s)."""
    n = len(panels.start_s)
    index = np.full(len(t_s), -1, dtype=np.int64)
    frac = np.zeros(len(t_s))
    dfrac = np.zeros(len(t_s))
    if n == 0:
        return index, frac, dfrac
    first = int(np.searchsorted(t_s, t0_s, side="right"))  # samples after the start
    later = t_s[first:]
    i = np.clip(np.searchsorted(panels.start_s, later, side="right") - 1, 0, None)
    index[first:] = i
    h = panels.length_s[i]
    f = np.clip((later - panels.start_s[i]) / h, 0.0, 1.0)
    frac[first:] = f
    dfrac[first:] = -(panels.data[i, 1] + f * panels.data[i, 3]) / h
    return index, frac, dfrac


def dense_value(coeffs: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The dense-output polynomial and its derivative at step fractions ``s``.

    ``coeffs`` is (n, 7, ...): F0..F6 of each sample's step; returns the increment
    over the step's start state and its derivative in ``s`` (per unit fraction),
    each (n, ...). The C driver evaluates the same recursion.
    """
    shape = (-1,) + (1,) * (coeffs.ndim - 2)
    s = s.reshape(shape)
    value = np.zeros_like(coeffs[:, 0])
    slope = np.zeros_like(value)
    for k, f in enumerate(coeffs.transpose(1, 0, *range(2, coeffs.ndim))[::-1]):
        value = value + f
        factor, dfactor = (s, 1.0) if k % 2 == 0 else (1.0 - s, -1.0)
        slope = slope * factor + value * dfactor
        value = value * factor
    return value, slope


def nozzle_xy(q: np.ndarray, nozzle_z_m: float) -> np.ndarray:
    """Inertial X, Y (m) of the nozzle exit for quaternions ``q`` (n, 4)."""
    w, x, y, z = q.T
    return nozzle_z_m * np.stack([2 * (x * z + w * y), 2 * (y * z - w * x)], axis=-1)


def nozzle_xy_jacobian(q: np.ndarray, nozzle_z_m: float) -> np.ndarray:
    """d(X, Y)/dq, shape (n, 2, 4)."""
    w, x, y, z = q.T
    jac = np.stack([np.stack([y, z, w, x], axis=-1), np.stack([-x, -w, z, y], axis=-1)], axis=1)
    return 2.0 * nozzle_z_m * jac


def sample_output(
    x: np.ndarray, sens: np.ndarray | None, mode: str, nozzle_z_m: float
) -> np.ndarray:
    """Rows of the driver's output from states (n, 7) and sensitivities (n, 7, k)."""
    if mode == "state":
        if sens is None:
            return x
        return np.concatenate([x, sens.reshape(len(x), -1)], axis=1)
    xy = nozzle_xy(x[:, :4], nozzle_z_m)
    if sens is None:
        return xy
    jac = np.einsum("nij,njk->nik", nozzle_xy_jacobian(x[:, :4], nozzle_z_m), sens[:, :4])
    return np.concatenate([xy, jac.reshape(len(x), -1)], axis=1)


@dataclass(frozen=True)
class Variant:
    """A compiled step: a monolithic function, or the stage loop, and its directions.

    Attributes
    ----------
    stand
        A name of :data:`malinv.dynamics.model.STANDS`.
    directions
        The sensitivity directions it integrates (names of ``model.SENS_NAMES``).
    step
        Index of the monolithic function in :data:`malinv.dynamics._abi.STEPS`, or -1:
        the driver's loop over the stages on ``stand``.
    """

    stand: str
    directions: tuple[str, ...]
    step: int

    @property
    def n_dir(self) -> int:
        """Number of sensitivity directions."""
        return len(self.directions)

    @property
    def ign_col(self) -> int:
        """Index of the ignition time among the directions, or -1."""
        d = self.directions
        return d.index("ignition_time") if "ignition_time" in d else -1

    def step_function(self):
        """The CasADi step ``(z, p, c, d) -> (z_next, F)`` of this variant (for the
        Python twin: the monolithic function, or the stage loop's equal on CasADi's
        virtual machine)."""
        if self.step >= 0:
            return _compiled.load().functions[_abi.STEPS[self.step].name]
        return _compiled.sensitivity_step(self.stand, self.directions)


def variant(stand: str, directions: tuple[str, ...]) -> Variant:
    """The fastest step on ``stand`` (or a stand more general) that integrates exactly
    ``directions``: a monolithic function if there is one, else the stage loop."""
    directions = tuple(directions)
    for k, s in enumerate(_abi.STEPS):
        if s.stand == stand and s.directions == directions:
            return Variant(stand, directions, k)
    if not directions:
        raise ValueError(f"no plain step on stand {stand!r}")
    loop_stand = stand if stand in _abi.LOOP_STANDS else _abi.LOOP_STANDS[0]
    return Variant(loop_stand, directions, -1)


def _run_python(
    fn,
    n_dir: int,
    z0: np.ndarray,
    p: np.ndarray,
    c: np.ndarray,
    panel_offset: np.ndarray,
    panels: np.ndarray,
    sample_offset: np.ndarray,
    sample_f: np.ndarray,
    sample_df: np.ndarray,
    mode: str,
    ign_col: int,
    nozzle_z_m: float,
    control: StepControl,
) -> tuple[np.ndarray, np.ndarray, int]:
    """The driver's loop in Python on a CasADi step function (no C compiler).

    Returns the output rows, each set's final augmented state and the substeps
    taken; raises what the driver's status would.
    """
    n_out = (2 + 2 * n_dir) if mode == "xy" else N_X * (1 + n_dir)
    out = np.zeros((len(sample_f), n_out))
    z_end = np.zeros_like(z0)
    total = 0
    for i in range(len(z0)):
        z = z0[i].copy()
        t_ign = p[i, 2]
        for k in range(panel_offset[i], panel_offset[i + 1]):
            row = panels[k]
            h = row[2] + row[3] * t_ign
            rate = float(np.linalg.norm(z[4:7]))
            if not rate <= control.max_rate_rad_s:
                raise failure(_abi.CODE["TOO_FAST" if math.isfinite(rate) else "NOT_FINITE"],
                              control)  # fmt: skip
            m = max(1, math.ceil(abs(h) * rate / control.max_turn_rad))
            z_panel = z.copy()
            for attempt in range(8):
                if total + m > control.max_steps:
                    raise failure(_abi.CODE["TOO_MANY_STEPS"], control)
                z = z_panel.copy()
                peak = rate
                lo, hi = sample_offset[k], sample_offset[k + 1]
                js = np.clip(np.floor(sample_f[lo:hi] * m), 0, m - 1).astype(np.int64)
                for j in range(m):
                    d = row.copy()
                    d[0] = row[0] + j * row[2] / m
                    d[1] = row[1] + j * row[3] / m
                    d[2], d[3] = row[2] / m, row[3] / m
                    z_next, dense = (np.asarray(v).ravel() for v in fn(z, p[i], c[i], d))
                    if not np.all(np.isfinite(z_next)):
                        raise failure(_abi.CODE["NOT_FINITE"], control)
                    here = np.flatnonzero(js == j) + lo
                    if here.size:
                        _emit(out, here, z, dense, sample_f, sample_df, m, j, n_dir, mode,
                              ign_col, nozzle_z_m)  # fmt: skip
                    z = z_next
                    r = float(np.linalg.norm(z[4:7]))
                    if not r <= control.max_rate_rad_s:
                        raise failure(_abi.CODE["TOO_FAST"], control)
                    peak = max(peak, r)
                need = math.ceil(abs(h) * peak / control.max_turn_rad)
                total += m  # a discarded pass counts against the bound too
                if need <= m or attempt == 7:
                    break
                m = need
        z_end[i] = z
    return out, z_end, total


def _emit(out, here, z, dense, sample_f, sample_df, m, j, n_dir, mode, ign_col, nozzle_z_m):
    """Fill the output rows of the samples ``here`` in substep ``j`` (Python twin)."""
    s = sample_f[here] * m - j
    f_x = np.broadcast_to(dense[: N_X * N_DENSE].reshape(N_DENSE, N_X), (len(here), N_DENSE, N_X))
    dx, slope = dense_value(f_x, s)
    x = z[:N_X] + dx
    sens = None
    if n_dir:
        f_s = dense[N_X * N_DENSE :].reshape(n_dir, N_DENSE, N_X).transpose(1, 2, 0)
        d_s, _ = dense_value(np.broadcast_to(f_s, (len(here), *f_s.shape)), s)
        sens = z[N_X:].reshape(n_dir, N_X).T + d_s
        if ign_col >= 0:
            sens[:, :, ign_col] += slope * (sample_df[here] * m)[:, None]
    out[here] = sample_output(x, sens, mode, nozzle_z_m)


def failure(status: int, control: StepControl) -> ComputationError:
    """The error of a driver status (see :data:`malinv.dynamics._abi.STATUS`)."""
    name = next((n for n, code, _ in _abi.STATUS if code == status), None)
    if name == "NOT_FINITE":
        return ComputationError(
            "the model's state became non-finite (the motion is too violent for the "
            "integrator: check the malalignment and the missile's mass properties)"
        )
    if name == "TOO_MANY_STEPS":
        return ComputationError(
            f"the motion needs more than {control.max_steps} integration steps (the body "
            "turns too fast to integrate in bounded time: check alpha, spin and the missile)"
        )
    if name == "TOO_FAST":
        return ComputationError(
            f"the body turned faster than {control.max_rate_rad_s:g} rad/s (the motion "
            "diverged: check alpha, spin and the missile)"
        )
    if name == "CANCELLED":
        return ComputationError("the computation was interrupted")
    if name == "NO_MEMORY":
        return ComputationError("the compiled model ran out of memory")
    text = dict((code, t) for _, code, t in _abi.STATUS).get(status, "unknown")
    return ComputationError(f"the compiled model failed (status {status}: {text})")


def call(entry, args: ctypes.Structure) -> int:
    """Call a compiled entry point on its argument struct, so that it can be stopped.

    From Python's main thread, Ctrl-C and SIGTERM set the struct's cancel flag for the
    length of the call (the entry point puts its handler on them, then the previous
    one back): the loop stops at its next substep, and Python then raises what the
    signal's own handler raises (``KeyboardInterrupt``, or the program's exception).
    Returns the status.
    """
    cancel = ctypes.c_int(0)
    args.cancel = ctypes.addressof(cancel)
    args.watch = int(threading.current_thread() is threading.main_thread())
    status = int(entry(ctypes.byref(args)))
    if status == _abi.CODE["CANCELLED"]:
        ctypes.pythonapi.PyErr_CheckSignals()  # the signal's own handler raises here
    return status


def execute(
    var: Variant,
    z0: np.ndarray,
    p: np.ndarray,
    c: np.ndarray,
    panel_offset: np.ndarray,
    panels: np.ndarray,
    sample_offset: np.ndarray,
    sample_f: np.ndarray,
    sample_df: np.ndarray,
    mode: str,
    nozzle_z_m: float,
    control: StepControl = DEFAULT_CONTROL,
    out: np.ndarray | None = None,
    twin: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Run the driver over several parameter sets (C, or the Python twin).

    Parameters
    ----------
    var
        The step (:func:`variant`).
    z0, p, c
        Per set: the initial augmented state (n_sets, 7 (1 + k)), parameters
        (n_sets, N_PARAM) and constants (n_sets, N_CONST).
    panel_offset
        (n_sets + 1,) set i owns panels ``panel_offset[i]:panel_offset[i + 1]``.
    panels
        (n_panels, N_STEP_DATA).
    sample_offset
        (n_panels + 1,) panel k holds samples ``sample_offset[k]:sample_offset[k + 1]``.
    sample_f, sample_df
        Each sample's fraction of its panel and d(fraction)/d(ignition time).
    mode
        ``"xy"``: nozzle X, Y (m) and their sensitivities, (n, 2 + 2 k), X block
        first; ``"state"``: the state and its sensitivities, (n, 7 + 7 k), state-major.
    out
        A C-contiguous float array of that shape to write into (default: a new one).
    twin
        Run the Python twin even when the driver is compiled (the tests hold the two
        equal).

    Returns
    -------
    out, z_end
        Per-sample rows, and each set's augmented state after its last panel.
    """
    n_dir = var.n_dir
    loaded = _compiled.load()
    if loaded.run is None or twin:
        rows, z_end, _ = _run_python(
            var.step_function(), n_dir, z0, p, c, panel_offset, panels, sample_offset, sample_f,
            sample_df, mode, var.ign_col, nozzle_z_m, control,
        )  # fmt: skip
        if out is None:
            return rows, z_end
        out[...] = rows
        return out, z_end
    arrays = [np.ascontiguousarray(a, dtype=float) for a in (z0, p, c, panels, sample_f, sample_df)]
    z0c, pc, cc, panc, fc, dfc = arrays
    offsets = [np.ascontiguousarray(a, dtype=np.int64) for a in (panel_offset, sample_offset)]
    n_out = (2 + 2 * n_dir) if mode == "xy" else N_X * (1 + n_dir)
    if out is None:
        out = np.empty((len(fc), n_out))
    elif out.shape != (len(fc), n_out) or not out.flags.c_contiguous or out.dtype != float:
        raise ValueError("execute: out must be a C-contiguous float array of the output's shape")
    if z0c.shape[1:] != (N_X * (1 + n_dir),) or pc.shape[1:] != (model.N_PARAM,):
        raise ValueError("execute: z0 must be (n_sets, 7 (1 + k)) and p (n_sets, N_PARAM)")
    z_end = np.empty_like(z0c)
    seeds = np.array([model.PARAM_NAMES.index(d) if d in model.PARAM_NAMES else -1
                      for d in var.directions] or [-1], dtype=np.int32)  # fmt: skip
    args = _abi.RunArgs(
        step=var.step,
        stand=_abi.LOOP_STANDS.index(var.stand) if var.step < 0 else -1,
        n_dir=n_dir,
        dir_param=seeds.ctypes.data,
        n_sets=len(z0c),
        n_const=cc.shape[1],
        z0=z0c.ctypes.data,
        p=pc.ctypes.data,
        c=cc.ctypes.data,
        panel_offset=offsets[0].ctypes.data,
        panels=panc.ctypes.data,
        sample_offset=offsets[1].ctypes.data,
        sample_f=fc.ctypes.data,
        sample_df=dfc.ctypes.data,
        mode=0 if mode == "xy" else 1,
        ign_col=var.ign_col,
        nozzle_z=float(nozzle_z_m),
        max_turn=float(control.max_turn_rad),
        max_rate=float(control.max_rate_rad_s),
        max_steps=int(control.max_steps),
        out=out.ctypes.data,
        z_end=z_end.ctypes.data,
    )
    status = call(loaded.run, args)
    if status:
        raise failure(status, control)
    return out, z_end
