"""The state at the start of a track, and its sensitivities (docs/theory.md).

For a balanced missile the start is CONVENTIONS': hanging straight down, at rest but
for its spin. An unbalanced one cannot hang straight; three start models
(:data:`START_MODELS`):

- ``"whirl"``: the steady whirl a spinning unbalanced missile settles
  into on a stand with no thrust. The body turns uniformly about the vertical at
  ``Omega = 2 pi spin``; in body axes ``w = Omega u``, ``u`` the upward vertical, and
  Euler's equations with the mass properties held before ignition give
  ``u x (Omega^2 J u - f_u W r) = 0``, solved by Newton from ``u = z`` (the hanging
  equilibrium at spin 0). The attitude is the smallest rotation taking ``u`` to the
  vertical. An exact solution of the model: on an undamped stand it only turns about
  the vertical until ignition.
- ``"equilibrium"``: hanging at its static equilibrium (the CG straight below the
  pivot), spinning about the body axis at ``Omega``.
- ``"straight"`` (the default, CONVENTIONS' and malinv's before the unbalance): the body
  frame is the inertial frame, spinning about z'.

All three coincide for a balanced missile. The sensitivities of the start state to the
spin and the four unbalance parameters are exact (the whirl's by the implicit-function
theorem), from the model's own algebra (``model.start_function``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ComputationError, InputError
from ..parameters import TWO_PI
from . import _abi, _compiled, model

START_MODELS = ("whirl", "equilibrium", "straight")
DEFAULT_START = "straight"  # CONVENTIONS' start; the estimators may choose another
MAX_WHIRL_RAD = 0.1  # a whirl farther from hanging straight is refused (near resonance)
NEWTON_ITERATIONS = 40
N_THETA = 5  # spin, cg_offset_x, cg_offset_y, tilt_x, tilt_y


def check_start(name: str, source: str = "simulate") -> str:
    """``name`` if it is a start model, else an :class:`InputError`."""
    if name not in START_MODELS:
        raise InputError(
            source, "start", f"expected one of {', '.join(START_MODELS)}, got {name!r}"
        )
    return name


@dataclass(frozen=True)
class Starts:
    """Start states of several sets.

    Attributes
    ----------
    x0
        (m, 7) quaternion and body rates (rad/s).
    sens
        (m, 7, 5): d x0 / d(spin [rev/s], cg_offset_x, cg_offset_y [m], tilt_x,
        tilt_y [rad]), or None.
    rotating
        (m,) whether each start only turns about the vertical (with no thrust, on an
        undamped stand), also along its sensitivities: the whirl, or a balanced
        missile's straight start when no unbalance direction is asked for.
    """

    x0: np.ndarray
    sens: np.ndarray | None
    rotating: np.ndarray


def resonance_rev_s(constants: np.ndarray, before_ignition: np.ndarray) -> float:
    """The balanced missile's pendulum resonance, rev/s: ``Omega^2 (I_t - I_r) = -f_u
    W z_cg`` with the mass properties ``before_ignition`` (a row of
    ``Missile.segments()``); NaN when the CG is not below the pivot."""
    static = before_ignition[4]
    gap = before_ignition[9] - before_ignition[7]
    value = -constants[3] * static / gap if gap > 0 else math.nan
    return math.sqrt(value) / TWO_PI if value > 0 else math.nan


def _mapped(m: int):
    return _compiled.load().functions[_abi.START].map(m)


def start_states(
    name: str,
    constants: np.ndarray,
    before_ignition: np.ndarray,
    spin_rev_s: np.ndarray,
    unbalance: np.ndarray,
    sensitivities: bool = False,
    unbalance_directions: bool = False,
) -> Starts:
    """The start states of ``m`` sets.

    Parameters
    ----------
    name
        A start model (:data:`START_MODELS`).
    constants, before_ignition
        The model's constants and the missile's mass-property coefficients before
        ignition (row 0 of ``Missile.segments()[1]``).
    spin_rev_s
        (m,) the spin, rev/s (the whirl's rate about the vertical; the others' about
        the body axis).
    unbalance
        (m, 4): cg_offset_x, cg_offset_y (m), tilt_x, tilt_y (rad).
    sensitivities
        Whether to return d x0 / d(spin, unbalance).
    unbalance_directions
        Whether sensitivities along the unbalance will be propagated (then only the
        whirl keeps the start a rotation about the vertical).

    Raises
    ------
    ComputationError
        The whirl does not exist near hanging straight (near the pendulum resonance).
    """
    spin = np.atleast_1d(np.asarray(spin_rev_s, float))
    unb = np.atleast_2d(np.asarray(unbalance, float))
    m = len(spin)
    omega = TWO_PI * spin
    balanced = ~np.any(unb != 0.0, axis=1)
    x0 = np.zeros((m, model.N_STATE))
    x0[:, 0] = 1.0
    x0[:, 6] = omega
    sens = None
    if sensitivities:
        sens = np.zeros((m, model.N_STATE, N_THETA))
        sens[:, 6, 0] = TWO_PI
    rotating = np.full(m, name == "whirl") | (balanced & (not unbalance_directions))
    work = ~balanced | (sensitivities and unbalance_directions and name != "straight")
    if name == "straight" or not work.any():
        return Starts(x0, sens, rotating)
    idx = np.flatnonzero(work)
    p = np.zeros((len(idx), model.N_PARAM))
    p[:, 4:8] = unb[idx]
    fn = _mapped(len(idx))
    args = (constants, before_ignition)
    if name == "equilibrium":
        out = fn(np.zeros((2, len(idx))), omega[idx][None, :], p.T, *args)
        x0[idx] = np.asarray(out[6]).T
        if sens is not None:
            sens[idx] = _blocks(out[7], len(idx), model.N_STATE, N_THETA)
            sens[idx, :, 0] *= TWO_PI
        return Starts(x0, sens, rotating)
    y = np.zeros((2, len(idx)))
    converged = False
    with np.errstate(invalid="ignore", divide="ignore"):
        for _ in range(NEWTON_ITERATIONS):
            out = fn(y, omega[idx][None, :], p.T, *args)
            step = -_solve(_blocks(out[1], len(idx), 2, 2), np.asarray(out[0]).T)
            y = y + step.T
            if not np.all(np.isfinite(y)) or np.any(np.hypot(y[0], y[1]) >= 1.0):
                break
            if np.all(np.abs(step) <= 1e-15 + 1e-12 * np.abs(y.T)):
                converged = True
                break
    tilt = np.arcsin(np.clip(np.hypot(y[0], y[1]), 0.0, 1.0))
    bad = ~np.isfinite(tilt) | (tilt > MAX_WHIRL_RAD) | (not converged)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        where = resonance_rev_s(constants, before_ignition)
        raise ComputationError(
            f"no steady whirl near hanging straight at spin {spin[idx[k]]:.6g} rev/s with this "
            f"unbalance (the pendulum resonance is at {where:.4g} rev/s; within "
            f"{math.degrees(MAX_WHIRL_RAD):.3g} deg of the vertical there is none): start "
            "from 'equilibrium' or 'straight'"
        )
    out = fn(y, omega[idx][None, :], p.T, *args)
    jac = _blocks(out[1], len(idx), 2, 2)
    x0[idx] = np.asarray(out[3]).T
    if sens is not None:
        x_y = _blocks(out[4], len(idx), model.N_STATE, 2)
        x_theta = _blocks(out[5], len(idx), model.N_STATE, N_THETA)
        res_theta = _blocks(out[2], len(idx), 2, N_THETA)
        y_theta = -_solve(jac, res_theta)
        block = x_theta + x_y @ y_theta
        block[:, :, 0] *= TWO_PI  # per rev/s
        sens[idx] = block
    return Starts(x0, sens, rotating)


def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve the 2 x 2 systems a (m, 2, 2) x = b (m, 2) or (m, 2, k); NaN where singular."""
    det = a[:, 0, 0] * a[:, 1, 1] - a[:, 0, 1] * a[:, 1, 0]
    inv = np.stack([np.stack([a[:, 1, 1], -a[:, 0, 1]], -1),
                    np.stack([-a[:, 1, 0], a[:, 0, 0]], -1)], 1) / det[:, None, None]  # fmt: skip
    if b.ndim == 2:
        return np.einsum("mij,mj->mi", inv, b)
    return inv @ b


def _blocks(value, m: int, rows: int, cols: int) -> np.ndarray:
    """A mapped Jacobian output (rows, m cols) as (m, rows, cols)."""
    return np.asarray(value).reshape(rows, m, cols).transpose(1, 0, 2)
