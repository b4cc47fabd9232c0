"""The precision a test can reach: the Cramér-Rao bound, and the least-squares fit's own
covariance, for white or AR(1) camera noise.

Both come from the track's exact sensitivities at the true parameters
(:class:`malinv.estimation.problem.TrackProblem`); with correlated noise the bound
``(J^T Sigma^-1 J)^-1`` is below the unweighted least-squares covariance
``B J^T Sigma J B`` (``B = (J^T J)^-1``), which is what the fit actually attains.
"""

from __future__ import annotations

import math

import numpy as np

from .._threads import one_thread
from ..dynamics.missile import Missile, load_missile
from ..dynamics.simulation import Setup
from ..errors import InputError
from ..estimation.problem import TrackProblem
from ..estimation.uncertainty import information_inverse
from ..parameters import BALANCED_FREE, DEFAULT_VALUES, expand_names


def _ar1_filter(jac: np.ndarray, rho: float, inverse: bool) -> np.ndarray:
    """Per half (x rows, then y rows) of ``jac``: ``R^-1/2 J`` (``inverse``) or ``R J``,
    for the AR(1) correlation ``R[i, j] = rho^|i - j|`` along the samples."""
    from scipy.signal import lfilter

    n = jac.shape[0] // 2
    out = np.empty_like(jac)
    for half in (slice(0, n), slice(n, 2 * n)):
        block = jac[half]
        if inverse:  # whitening: w_0 = J_0, w_k = (J_k - rho J_(k-1)) / sqrt(1 - rho^2)
            w = np.empty_like(block)
            w[0] = block[0]
            w[1:] = (block[1:] - rho * block[:-1]) / math.sqrt(1.0 - rho**2)
            out[half] = w
        else:  # R J = (forward AR sum) + (backward AR sum) - J
            forward = lfilter([1.0], [1.0, -rho], block, axis=0)
            backward = lfilter([1.0], [1.0, -rho], block[::-1], axis=0)[::-1]
            out[half] = forward + backward - block
    return out


@one_thread
def noise_covariances(
    t_s: np.ndarray,
    values: dict[str, float],
    noise_m: float,
    missile: Missile | str = "report-typical",
    free: tuple[str, ...] | list[str] = BALANCED_FREE,
    units: str = "consistent",
    noise_rho: float = 0.0,
    inertia_rate_terms: bool = False,
) -> tuple[list[str], np.ndarray, np.ndarray]:
    """The Cramér-Rao bound and the least-squares fit's own covariance at ``values``.

    Parameters
    ----------
    t_s
        Sample times, s.
    values
        Parameter values (SI; spin rev/s); defaults for the rest.
    noise_m
        Marginal standard deviation of the camera noise on x and on y, m.
    missile, free, units, inertia_rate_terms
        As for :func:`malinv.fit`.
    noise_rho
        Lag-one correlation of the noise along the samples (stationary AR(1), the same
        on x and y, independent between them); 0 is white noise.

    Returns
    -------
    names
        The free parameters, in malinv's order.
    crb
        ``(J^T Sigma^-1 J)^-1``: the Cramér-Rao bound (SI; spin rev/s, squared).
    least_squares
        ``B J^T Sigma J B`` with ``B = (J^T J)^-1``: the linearised covariance of the
        unweighted least-squares estimate, which equals ``crb`` for white noise and
        exceeds it for correlated noise.
    """
    if not -1.0 < noise_rho < 1.0:
        raise InputError("noise_covariances", "noise_rho", f"{noise_rho!r} is not in (-1, 1)")
    full = dict(DEFAULT_VALUES, **values)
    names = expand_names(list(free), "cramer_rao", "free")
    setup = Setup(load_missile(missile), units, inertia_rate_terms)
    zeros = np.zeros(len(t_s))
    problem = TrackProblem(setup, np.asarray(t_s, float), zeros, zeros, names, full)
    _, jac = problem.residual_and_jacobian(problem.vector(full))
    bread = information_inverse(jac)
    if noise_rho == 0.0:
        crb = noise_m**2 * bread
        return names, crb, crb
    crb = noise_m**2 * information_inverse(_ar1_filter(jac, noise_rho, inverse=True))
    meat = noise_m**2 * (jac.T @ _ar1_filter(jac, noise_rho, inverse=False))
    return names, crb, bread @ (0.5 * (meat + meat.T)) @ bread


def cramer_rao(
    t_s: np.ndarray,
    values: dict[str, float],
    noise_m: float,
    missile: Missile | str = "report-typical",
    free: tuple[str, ...] | list[str] = BALANCED_FREE,
    units: str = "consistent",
    inertia_rate_terms: bool = False,
    noise_rho: float = 0.0,
) -> dict[str, float]:
    """Cramér-Rao bounds (standard deviations, SI; spin in rev/s) of the free
    parameters for noise of ``noise_m`` (m) on x and y at times ``t_s`` (s), at the
    parameter ``values`` (defaults for the rest): ``sigma^2 (J^T J)^-1`` for white
    noise, ``(J^T Sigma^-1 J)^-1`` for AR(1) noise of lag-one correlation
    ``noise_rho`` (see :func:`noise_covariances`)."""
    names, cov, _ = noise_covariances(
        t_s, values, noise_m, missile, free, units, noise_rho, inertia_rate_terms
    )
    return {n: float(math.sqrt(max(cov[k, k], 0.0))) for k, n in enumerate(names)}
