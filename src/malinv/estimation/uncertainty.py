"""Uncertainty of a least-squares fit: covariance, intervals, identifiability.

- Noise sigma from the residuals: ``sqrt(RSS / (N - p))`` for the least-squares loss,
  a median-absolute-deviation estimate for the robust losses.
- Covariance from the Gauss-Newton information matrix, ``sigma^2 (J^T J)^-1``; for a
  robust loss Huber's sandwich with the loss weights, ``A^-1 B A^-1`` with
  ``A = J^T diag(rho' + 2 z rho'') J`` and ``B = J^T diag((rho' r)^2) J``.
- An interval corrected for correlated residuals: the sandwich ``B S B``,
  ``B = (J^T J)^-1``, ``S`` the long-run covariance of the per-sample scores
  ``g_i = J_i^T r_i`` by a prewhitened Newey-West (Bartlett kernel) estimate, the
  bandwidth by Andrews' AR(1) plug-in rule.
- The choice of the start model of an unbalanced missile (:func:`start_score`, the
  marginal likelihood) and the spread it adds to the covariance
  (:func:`start_choice_covariance`).
- Identifiability from the information matrix: a free parameter with no effect on
  the track (a zero column), or on a flat direction (a variance inflation beyond
  ``MAX_VIF``: determined only in combination with others, see
  :func:`flat_directions`), cannot be determined. Whether alpha is distinguishable
  from zero is the detection's question (:mod:`malinv.estimation.detection`), not a t-test here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .lsq import loss_terms

MAX_VIF = 1e8
MAD_SIGMA = 1.4826  # sigma of a normal distribution per median absolute deviation


def robust_sigma(values: np.ndarray) -> float:
    """``1.4826 * MAD``: the noise sigma of ``values``, robust to outliers."""
    return float(MAD_SIGMA * np.median(np.abs(values - np.median(values))))


def noise_from_differences(track_xy: np.ndarray) -> float:
    """Noise sigma (m) from second differences, robustly.

    For white noise of sigma s, the second difference has sigma s sqrt(6); a smooth
    track sampled fast contributes little. Used for starting values, the robust
    loss scale and the search's decisions, not for the reported uncertainty.
    """
    return robust_sigma(np.diff(track_xy, n=2, axis=0).ravel()) / math.sqrt(6.0)


def scaled_svd(jac: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """SVD of the column-scaled Jacobian: ``(scale, s, vt)`` with
    ``jac / scale = u diag(s) vt`` (zero columns get scale 1), by :func:`gram_svd`:
    a tall Jacobian (millions of rows, a handful of columns) is never copied."""
    scale, s, vt = gram_svd(jac.T @ jac)
    return scale, s, vt


def gram_svd(gram: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(scale, s, vt)`` of the column-scaled J from its Gram matrix ``J^T J``.

    The eigen-decomposition of the scaled Gram matrix gives the squared singular
    values, decreasing: exact to about 1e-8 of the largest singular value, below
    every threshold malinv applies (a variance inflation of 1e8 is 1e-4), and no
    copy of a tall Jacobian is made.
    """
    scale = np.sqrt(np.clip(np.diag(gram), 0.0, None))
    scale = np.where(scale > 0, scale, 1.0)
    eigval, eigvec = np.linalg.eigh(gram / np.outer(scale, scale))
    order = np.argsort(eigval)[::-1]
    return scale, np.sqrt(np.clip(eigval[order], 0.0, None)), eigvec[:, order].T


def information_inverse(jac: np.ndarray, rcond: float = 1e-13) -> np.ndarray:
    """(J^T J)^-1 through the SVD of the column-scaled J (a pseudo-inverse: singular
    values below ``rcond`` times the largest are dropped)."""
    scale, s, vt = scaled_svd(jac)
    keep = s > s[0] * rcond if s.size and s[0] > 0 else np.zeros(len(s), bool)
    inv = (vt[keep].T / s[keep] ** 2) @ vt[keep]
    inv = inv / np.outer(scale, scale)
    return 0.5 * (inv + inv.T)


def zero_columns(jac: np.ndarray, reference: float) -> np.ndarray:
    """Columns with no effect on the track: norm below 1e-12 of ``reference``."""
    return np.linalg.norm(jac, axis=0) <= 1e-12 * max(reference, 1e-300)


def flat_directions(jac: np.ndarray, names: list[str]) -> tuple[tuple[str, ...], ...]:
    """Groups of parameters the data determine only in combination.

    A direction of the column-scaled Jacobian with a singular value below
    ``1 / sqrt(MAX_VIF)`` of the largest is flat: moving along it changes the track by
    less than the noise for any sensible change of the parameters (a variance
    inflation above ``MAX_VIF``). The parameters with a weight above 0.1 in it form a
    group.
    """
    if jac.shape[1] == 0:
        return ()
    _, s, vt = scaled_svd(jac)
    groups: list[tuple[str, ...]] = []
    for value, direction in zip(s, vt, strict=True):
        if value < s[0] / math.sqrt(MAX_VIF):
            weight = np.abs(direction) / np.abs(direction).max()
            group = tuple(n for n, w in zip(names, weight, strict=True) if w > 0.1)
            if len(group) > 1 and group not in groups:
                groups.append(group)
    return tuple(groups)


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
    bread = information_inverse(jac)
    correction = 2 * n / max(2 * n - p, 1)
    return correction * bread @ meat @ bread, lags


@dataclass(frozen=True)
class Uncertainty:
    """Covariance and friends for the free parameters, in the solver's units (SI).

    Attributes
    ----------
    names
        Free parameters, the axes of the matrices.
    sigma
        Noise sigma from the residuals, m.
    dof
        Residual degrees of freedom, N - p.
    covariance, covariance_hac
        Covariance, and the one corrected for correlated residuals (or None).
    hac_bandwidth
        Newey-West lags, or None.
    no_effect
        Free parameters with no effect on the track.
    confounded
        Groups determined only in combination.
    """

    names: tuple[str, ...]
    sigma: float
    dof: int
    covariance: np.ndarray
    covariance_hac: np.ndarray | None
    hac_bandwidth: int | None
    no_effect: tuple[str, ...]
    confounded: tuple[tuple[str, ...], ...]

    def stderr(self, hac: bool = False) -> np.ndarray:
        """Standard errors (NaN where there is no covariance)."""
        cov = self.covariance_hac if hac else self.covariance
        if cov is None:
            return np.full(len(self.names), np.nan)
        return np.sqrt(np.clip(np.diag(cov), 0.0, None))

    def correlation(self) -> np.ndarray:
        """Correlation matrix of the free parameters."""
        se = np.sqrt(np.clip(np.diag(self.covariance), 1e-300, None))
        return np.clip(self.covariance / np.outer(se, se), -1.0, 1.0)


def analyse(
    names: list[str],
    jac: np.ndarray,
    residual: np.ndarray,
    n_samples: int,
    loss: str,
    f_scale: float,
    hac: bool,
    signal_scale: float,
) -> Uncertainty:
    """Covariance, intervals and identifiability at the solution.

    Parameters
    ----------
    names
        Free parameters (columns of ``jac``).
    jac
        Jacobian of the residuals, (2 n, p), in m per parameter unit.
    residual
        Residuals, m (x rows then y rows).
    n_samples
        n.
    loss, f_scale
        The loss function and its scale, m.
    hac
        Also compute the Newey-West covariance.
    signal_scale
        A length (m) a visible effect would reach: the track's size, for the
        zero-column test.
    """
    n_res, p = jac.shape
    dof = max(n_res - p, 1)
    robust = loss != "linear"
    zero = zero_columns(jac, signal_scale * math.sqrt(n_res))
    keep = ~zero
    jk = jac if keep.all() else jac[:, keep]
    cov = np.zeros((p, p))
    if robust:
        sigma = robust_sigma(residual)
        _, d1, d2 = loss_terms(residual, loss, f_scale)
        z = (residual / f_scale) ** 2
        a_inv = information_inverse(jk * np.sqrt(np.maximum(d1 + 2 * d2 * z, 1e-10))[:, None])
        score = jk * (d1 * residual)[:, None]
        sub = a_inv @ (score.T @ score) @ a_inv * (n_res / dof)
    else:
        sigma = math.sqrt(float(residual @ residual) / dof)
        sub = sigma**2 * information_inverse(jk)
    cov[np.ix_(keep, keep)] = 0.5 * (sub + sub.T)
    cov[zero, zero] = np.nan
    groups = flat_directions(jk, [n for n, k in zip(names, keep, strict=True) if k])
    cov_hac, lags = None, None
    if hac and keep.any():
        # With a robust loss, outliers would dominate the scores: clip them at 3 sigma.
        scored = np.clip(residual, -3 * sigma, 3 * sigma) if robust else residual
        sub_hac, lags = newey_west(jk, scored, n_samples)
        cov_hac = np.full((p, p), np.nan)
        cov_hac[np.ix_(keep, keep)] = 0.5 * (sub_hac + sub_hac.T)
    return Uncertainty(
        names=tuple(names),
        sigma=sigma,
        dof=dof,
        covariance=cov,
        covariance_hac=cov_hac,
        hac_bandwidth=lags,
        no_effect=tuple(n for n, z0 in zip(names, zero, strict=True) if z0),
        confounded=groups,
    )


def start_score(cost: float, jac: np.ndarray, sigma: float) -> float:
    """Minus the log marginal likelihood of a start model's estimate, up to terms the
    start models share: ``c / sigma^2 + log det(J^T J) / 2``.

    The start models (:mod:`malinv.dynamics.start`) have the same parameters, taken
    as equally likely before the track and under one flat prior: Laplace's
    approximation of each model's marginal likelihood is then its maximum likelihood,
    ``exp(-c / sigma^2)`` (``c`` half the sum of squares), times its posterior volume,
    ``det(J^T J)^(-1/2)`` (MacKay 1992; Kass and Raftery 1995). A start whose
    estimate only fits with the parameters pinned much tighter (hanging at
    equilibrium, the CG offset sets the start's tilt) pays for it: it must fit better
    by that much. A direction flatter than the identifiability limit (a singular value
    of the column-scaled Jacobian below ``1 / sqrt(MAX_VIF)`` of the largest) counts as
    at that limit: the prior's bounds, not the data, hold it.

    Parameters
    ----------
    cost
        Half the sum of squares (or the robust loss) at the estimate, m^2.
    jac
        The residuals' Jacobian at the estimate, (2 n, p).
    sigma
        The noise sigma, m, the same for every start compared.

    Returns
    -------
    float
        The score, in natural-log units (lower is more likely).
    """
    scale, s, _ = scaled_svd(jac)
    floor = s[0] / math.sqrt(MAX_VIF) if s.size and s[0] > 0 else 1.0
    volume = float(np.sum(np.log(scale)) + np.sum(np.log(np.maximum(s, floor))))
    return cost / max(sigma, 1e-300) ** 2 + volume


def start_choice_covariance(deviations: np.ndarray, scores: np.ndarray) -> np.ndarray:
    """The covariance the choice of the start model adds to the chosen estimate's.

    Where the data barely tell the start models apart, each describes the track with
    its own estimate. Each has the weight of its marginal likelihood,
    ``w_k = exp(-s_k) / sum_j exp(-s_j)`` (``s_k`` its :func:`start_score`); the
    choice adds the weighted spread of the estimates about the chosen one,
    ``sum_k w_k d_k d_k^T`` (the between-model term of Burnham and Anderson's
    unconditional variance, 2002, sec. 4.3.2). A start the track rules out has no
    weight.

    Parameters
    ----------
    deviations
        (m, p): each compared start's estimate minus the chosen one, in the free
        parameters' units (phase differences wrapped).
    scores
        (m,): each start's :func:`start_score`.

    Returns
    -------
    numpy.ndarray
        (p, p) covariance, in the parameters' units squared.
    """
    d = np.asarray(deviations, float)
    score = np.asarray(scores, float)
    w = np.exp(-(score - np.min(score)))
    w /= w.sum()
    return (d * w[:, None]).T @ d


def t_quantile(dof: int, level: float = 0.975) -> float:
    """Student-t quantile (two-sided 95% by default)."""
    from .._special import t_quantile as quantile

    return quantile(dof, level)
