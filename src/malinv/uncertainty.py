"""Uncertainty of a least-squares fit: covariance, intervals, identifiability.

- Noise sigma from the residuals: ``sqrt(RSS / (N - p))`` for the least-squares loss,
  a median-absolute-deviation estimate for the robust losses.
- Covariance from the Gauss-Newton information matrix: ``sigma^2 (J^T J)^-1``.
- An interval corrected for correlated residuals: the sandwich ``B S B``,
  ``B = (J^T J)^-1``, ``S`` the long-run covariance of the per-sample scores
  ``g_i = J_i^T r_i`` by a prewhitened Newey-West (Bartlett kernel) estimate, the
  bandwidth by Andrews' AR(1) plug-in rule.
- Identifiability: a free parameter is reported as not identifiable when the data
  cannot determine it: it lies on a flat direction of the information matrix (a
  variance inflation beyond ``MAX_VIF``: it is fixed only in combination with other
  parameters, see :func:`flat_directions`), or,
  for the parameters that act only through the thrust moment (phase, spin,
  ignition_time, thrust_scale), when alpha is not distinguishable from zero.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MAX_VIF = 1e8
THRUST_ONLY = ("phase", "spin", "ignition_time", "thrust_scale")


def flat_directions(jac: np.ndarray, names: list[str]) -> tuple[tuple[str, ...], ...]:
    """Groups of parameters the data determine only in combination.

    A direction of the column-scaled Jacobian with a singular value below
    ``1 / sqrt(MAX_VIF)`` of the largest is flat: moving along it changes the track by
    less than the noise for any sensible change of the parameters (a variance
    inflation above ``MAX_VIF``). The parameters with a weight above 0.1 in it form a
    group; a group of one is a parameter with no visible effect.
    """
    scale = np.linalg.norm(jac, axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    _, s, vt = np.linalg.svd(jac / scale, full_matrices=False)
    groups: list[tuple[str, ...]] = []
    for value, direction in zip(s, vt, strict=True):
        if value < s[0] / math.sqrt(MAX_VIF):
            weight = np.abs(direction) / np.abs(direction).max()
            group = tuple(n for n, w in zip(names, weight, strict=True) if w > 0.1)
            if group not in groups:
                groups.append(group)
    return tuple(groups)


def gauss_newton_decrement(jac: np.ndarray, residual: np.ndarray) -> float:
    """RSS reduction a Gauss-Newton step would still give (m^2); ~0 at an optimum.

    Flat (confounded) directions are left out, so a fit that has stopped only
    along a valley of equal cost counts as converged.
    """
    inv, _ = _pinv_scaled(jac, rcond=1.0 / math.sqrt(MAX_VIF))
    g = jac.T @ residual
    return float(g @ inv @ g)


@dataclass(frozen=True)
class Uncertainty:
    """Covariance and friends for the free parameters, in the solver's units.

    ``alpha_stderr_conditional`` is alpha's standard error with the parameters
    confounded with it held at their values (None if alpha is fixed).
    """

    names: tuple[str, ...]
    sigma: float
    dof: int
    covariance: np.ndarray
    covariance_hac: np.ndarray | None
    hac_bandwidth: int | None
    t_quantile: float
    identifiable: dict[str, bool]
    confounded: tuple[tuple[str, ...], ...]
    alpha_stderr_conditional: float | None = None

    def stderr(self, hac: bool = False) -> np.ndarray:
        """Standard errors (NaN where not identifiable)."""
        cov = self.covariance_hac if hac else self.covariance
        if cov is None:
            return np.full(len(self.names), np.nan)
        return np.sqrt(np.clip(np.diag(cov), 0.0, None))

    def correlation(self) -> np.ndarray:
        """Correlation matrix of the free parameters."""
        se = np.sqrt(np.clip(np.diag(self.covariance), 1e-300, None))
        corr = self.covariance / np.outer(se, se)
        return np.clip(corr, -1.0, 1.0)


def robust_sigma(residual: np.ndarray) -> float:
    """1.4826 times the median absolute deviation."""
    return float(1.4826 * np.median(np.abs(residual - np.median(residual))))


def _pinv_scaled(jac: np.ndarray, rcond: float = 1e-13) -> tuple[np.ndarray, np.ndarray]:
    """(J^T J)^-1 through the SVD of the column-scaled J, and the column scales.

    Singular values below ``rcond`` times the largest are dropped (pseudo-inverse).
    """
    scale = np.linalg.norm(jac, axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    _, s, vt = np.linalg.svd(jac / scale, full_matrices=False)
    keep = s > s[0] * rcond
    inv = (vt[keep].T / s[keep] ** 2) @ vt[keep]
    return inv / np.outer(scale, scale), scale


def _lag_one(series: tuple[np.ndarray, ...]) -> float:
    """Pooled lag-1 autocorrelation of residual series, clipped to +-0.97."""
    rho = 0.0
    for r in series:
        denom = float(r[:-1] @ r[:-1])
        if denom > 0:
            rho += float(r[1:] @ r[:-1]) / denom / len(series)
    return min(max(rho, -0.97), 0.97)


def _bartlett(scores: np.ndarray, lags: int) -> np.ndarray:
    meat = scores.T @ scores
    for lag in range(1, lags + 1):
        gamma = scores[lag:].T @ scores[:-lag]
        meat += (1 - lag / (lags + 1)) * (gamma + gamma.T)
    return meat


def newey_west(jac: np.ndarray, residual: np.ndarray, n_samples: int) -> tuple[np.ndarray, int]:
    """Sandwich covariance for residuals correlated in time (prewhitened Newey-West).

    The per-sample scores ``g_i = J_i^T r_i`` are prewhitened with the residuals'
    lag-1 autocorrelation rho (Andrews and Monahan, 1992), their long-run covariance
    estimated with the Bartlett kernel (bandwidth by Andrews' AR(1) rule on the
    whitened residuals) and recoloured by ``1 / (1 - rho)^2``. Without prewhitening
    the Bartlett estimate is biased low when the correlation is strong.

    ``jac`` and ``residual`` stack the x rows then the y rows of ``n_samples``
    samples. Returns the covariance and the bandwidth (lags) used.
    """
    n, p = n_samples, jac.shape[1]
    rx, ry = residual[:n], residual[n:]
    scores = jac[:n] * rx[:, None] + jac[n:] * ry[:, None]
    rho = _lag_one((rx, ry))
    white = scores[1:] - rho * scores[:-1]
    rho_w = _lag_one((rx[1:] - rho * rx[:-1], ry[1:] - rho * ry[:-1]))
    a = 4 * rho_w**2 / ((1 - rho_w) ** 2 * (1 + rho_w) ** 2)
    lags = int(min(n // 4, math.ceil(1.1447 * (a * n) ** (1 / 3))))
    meat = _bartlett(white, lags) / (1 - rho) ** 2
    bread, _ = _pinv_scaled(jac)
    correction = 2 * n / max(2 * n - p, 1)
    return correction * bread @ meat @ bread, lags


def analyse(
    names: list[str],
    values: dict[str, float],
    jac: np.ndarray,
    residual: np.ndarray,
    n_samples: int,
    robust: bool,
    hac: bool,
) -> Uncertainty:
    """Covariance, intervals and identifiability at the solution.

    Parameters
    ----------
    names
        Free parameters (columns of ``jac``).
    values
        All parameter values at the solution (SI).
    jac
        Jacobian of the residuals, (2 n, p), in m per parameter unit.
    residual
        Residuals, m (x rows then y rows).
    n_samples
        n.
    robust
        Use the robust (MAD) noise estimate.
    hac
        Also compute the Newey-West covariance.
    """
    from scipy.special import stdtrit  # Student-t quantile; lighter than scipy.stats

    n_res, p = jac.shape
    dof = max(n_res - p, 1)
    sigma = robust_sigma(residual) if robust else math.sqrt(float(residual @ residual) / dof)
    inv, _ = _pinv_scaled(jac)
    covariance = sigma**2 * inv

    groups = flat_directions(jac, names)
    confounded_mask = np.array([any(n in g for g in groups) for n in names], dtype=bool)
    identifiable = {name: not confounded_mask[k] for k, name in enumerate(names)}
    if "alpha" in names:
        # Is there a malalignment response at all? Test alpha with any parameters
        # confounded with it held fixed (else its own confounding would hide it).
        keep = [j for j, n in enumerate(names) if n == "alpha" or not confounded_mask[j]]
        sub_inv, _ = _pinv_scaled(jac[:, keep])
        k = keep.index(names.index("alpha"))
        se_alpha = sigma * math.sqrt(max(sub_inv[k, k], 0.0))
        quantile = float(stdtrit(dof, 0.975))
        if not (abs(values["alpha"]) > quantile * se_alpha) or values["alpha"] == 0.0:
            for name in THRUST_ONLY:
                if name in identifiable:
                    identifiable[name] = False
    else:
        se_alpha = None
    # With a robust loss, outliers would dominate the scores: clip them at 3 sigma.
    scored = np.clip(residual, -3 * sigma, 3 * sigma) if robust else residual
    cov_hac, lags = newey_west(jac, scored, n_samples) if hac else (None, None)
    return Uncertainty(
        names=tuple(names),
        sigma=sigma,
        dof=dof,
        covariance=covariance,
        covariance_hac=cov_hac,
        hac_bandwidth=lags,
        t_quantile=float(stdtrit(dof, 0.975)),
        identifiable=identifiable,
        confounded=tuple(groups),
        alpha_stderr_conditional=se_alpha,
    )
