"""A small Levenberg-Marquardt solver for malinv's least-squares problems.

malinv's fits have at most seven parameters and an expensive model, whose residuals
alone (one plain integration) cost a fraction of residuals with the Jacobian (one
integration with sensitivities). The solver asks for the Jacobian only at accepted
points, handles box bounds by an active set, and robust losses by the
residual/Jacobian rescaling of Triggs et al. (as scipy's ``least_squares`` does).

The step solves ``(J^T J + mu D^2) dx = -J^T r`` in the eigenbasis of the
column-scaled normal matrix (no copy of a tall Jacobian), with the damping updated by
Nielsen's rule.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

LOSSES = ("linear", "soft_l1", "huber")


@dataclass(frozen=True)
class Solution:
    """The result of :func:`solve`.

    Attributes
    ----------
    x
        The solution.
    cost
        Half the (robust) sum of squares at ``x``.
    residual, jacobian
        Residuals and their Jacobian at ``x`` (unscaled by the loss).
    status
        1: the scaled gradient fell below ``gtol`` times the residual norm, or every
        parameter is held at a bound; 2: the last step lowered the cost by less than
        ``ftol`` relative; 3: the last step was smaller than ``xtol`` relative, or no
        step lowers the cost any further; 0: the iteration limit was reached.
    message
        The reason it stopped.
    n_residual, n_jacobian
        Evaluations of the residuals alone, and of the residuals with the Jacobian.
    """

    x: np.ndarray
    cost: float
    residual: np.ndarray
    jacobian: np.ndarray
    status: int
    message: str
    n_residual: int
    n_jacobian: int

    @property
    def converged(self) -> bool:
        """Whether the solver stopped on a criterion (``status > 0``), not at its
        iteration limit."""
        return self.status > 0


def loss_terms(r: np.ndarray, loss: str, f_scale: float) -> tuple[np.ndarray, ...]:
    """rho(z), rho'(z), rho''(z) at ``z = (r / f_scale)^2`` (scipy's convention)."""
    z = (r / f_scale) ** 2
    if loss == "linear":
        one = np.ones_like(z)
        return z, one, np.zeros_like(z)
    if loss == "soft_l1":
        t = 1.0 + z
        return 2.0 * (np.sqrt(t) - 1.0), t**-0.5, -0.5 * t**-1.5
    if loss == "huber":
        small = z <= 1.0
        zs = np.where(small, 1.0, z)
        rho = np.where(small, z, 2.0 * np.sqrt(zs) - 1.0)
        return rho, np.where(small, 1.0, zs**-0.5), np.where(small, 0.0, -0.5 * zs**-1.5)
    raise ValueError(f"unknown loss {loss!r}")


def cost_of(r: np.ndarray, loss: str, f_scale: float) -> float:
    """Half the robust sum of squares, ``0.5 f^2 sum rho((r/f)^2)``."""
    return 0.5 * f_scale**2 * float(loss_terms(r, loss, f_scale)[0].sum())


def _scaled(r: np.ndarray, jac: np.ndarray, loss: str, f_scale: float):
    """Residuals and Jacobian rescaled so that Gauss-Newton on them follows the loss."""
    if loss == "linear":
        return r, jac
    _, d1, d2 = loss_terms(r, loss, f_scale)
    z = (r / f_scale) ** 2
    w = np.sqrt(np.maximum(d1 + 2.0 * d2 * z, 1e-10))
    return r * (d1 / w), jac * w[:, None]


def solve(
    residual: Callable[[np.ndarray], np.ndarray],
    residual_and_jacobian: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    x0: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    loss: str = "linear",
    f_scale: float = 1.0,
    xtol: float = 1e-10,
    ftol: float = 1e-10,
    gtol: float = 1e-10,
    max_iterations: int = 100,
) -> Solution:
    """Minimise the (robust) sum of squares of ``residual(x)`` within bounds.

    ``residual_and_jacobian(x)`` returns both at once. Either may raise
    ``FloatingPointError`` (a non-finite model): the step is then rejected.
    """
    x = np.clip(np.asarray(x0, float), lower, upper)
    r, jac = residual_and_jacobian(x)
    n_res, n_jac = 0, 1
    cost = cost_of(r, loss, f_scale)
    scale = np.linalg.norm(jac, axis=0)
    scale[~(scale > 0)] = 1.0  # a column with no effect: any scale (its step is zero)
    mu, nu = None, 2.0
    status, message = 0, "the iteration limit was reached"
    for _ in range(max_iterations):
        rs, js = _scaled(r, jac, loss, f_scale)
        gram = js.T @ js
        if not np.all(np.isfinite(gram)):
            if n_jac == 1:  # at the start: no solution to give
                raise FloatingPointError("the normal equations overflow at the start")
            message = "the normal equations overflowed"
            break
        scale = np.maximum(scale, np.sqrt(np.clip(np.diag(gram), 0.0, None)))
        g = js.T @ rs
        # Active set: a parameter on a bound whose gradient pushes outward stays.
        free = ~(((x <= lower) & (g > 0)) | ((x >= upper) & (g < 0)))
        if not free.any() or np.max(np.abs(g[free]) / scale[free]) <= gtol * max(
            math.sqrt(2 * cost), 1e-300
        ):
            status, message = 1, "the gradient vanished"
            break
        # (a^T a + mu) dx = -a^T rs, a = J D^-1 on the free columns, in the eigenbasis
        # of a^T a (the normal equations: no copy of the tall J is made).
        sub = np.ix_(free, free)
        eigval, eigvec = np.linalg.eigh(gram[sub] / np.outer(scale[free], scale[free]))
        s, vt = np.sqrt(np.clip(eigval, 0.0, None)), eigvec.T
        if mu is None:
            mu = 1e-3 * float(s.max() ** 2)
        along = vt @ (g[free] / scale[free])
        step_ok = False
        while True:
            dx_scaled = -(vt.T @ (along / (s**2 + mu)))
            dx = np.zeros_like(x)
            dx[free] = dx_scaled / scale[free]
            x_new = np.clip(x + dx, lower, upper)
            dx = x_new - x
            predicted = float(-(g @ dx) - 0.5 * (dx @ gram @ dx))
            try:
                r_new = residual(x_new)
                n_res += 1
                cost_new = cost_of(r_new, loss, f_scale)
            except FloatingPointError:
                cost_new = math.inf
            if cost_new < cost:
                rho = (cost - cost_new) / max(predicted, 1e-300)
                mu *= max(1.0 / 3.0, 1.0 - (2.0 * min(rho, 1.0) - 1.0) ** 3)
                nu = 2.0
                step_ok = True
                break
            mu *= nu
            nu *= 2.0
            if not np.isfinite(mu) or mu > 1e30 * max(float(s.max() ** 2), 1e-300):
                break
        if not step_ok:
            status, message = 3, "no step lowers the cost any further"
            break
        small_step = np.linalg.norm(dx * scale) <= xtol * (np.linalg.norm(x * scale) + xtol)
        small_cost = cost - cost_new <= ftol * cost
        x, cost = x_new, cost_new
        r = jac = rs = js = None  # free the old iterate's arrays before the new ones
        r, jac = residual_and_jacobian(x)
        n_jac += 1
        cost = cost_of(r, loss, f_scale)
        if small_cost:
            status, message = 2, "the cost changed by less than ftol"
            break
        if small_step:
            status, message = 3, "the step was smaller than xtol"
            break
    return Solution(x, cost, r, jac, status, message, n_res, n_jac)
