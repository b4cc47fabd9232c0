"""Detection: does the track show a malalignment at all?

The test is the likelihood ratio against alpha = 0,

    LR = (RSS_0 - RSS_1) / sigma_0^2,

RSS_0 the residual sum of squares with no malalignment (only the free offsets
fitted), RSS_1 the fit's, sigma_0^2 = RSS_0 / (N - p_0) the noise variance under the
null. At a known spin (and ignition time) LR is chi-square with k = 2 degrees of
freedom (the complex gain alpha exp(i phase)), or k = 1 with the phase fixed. The fit
maximises LR over the spin (and the ignition time), so under the null LR is the
maximum of a chi-square *field* over the search range: the look-elsewhere effect.

Its tail comes from the Gaussian kinematic formula (Adler and Taylor; Worsley 1994),
the expected Euler characteristic of the excursion set,

    P(max LR > u) ~ rho_0(u) + L_1 rho_1(u) + L_2 rho_2(u),

with the chi-square EC densities rho_j and the Lipschitz-Killing curvatures L_j of the
search region in the metric of the normalised templates: L_1 is the length of the
spin range (half the perimeter for a spin x ignition region), L_2 its area. The metric
is measured, not assumed: the distance between neighbouring templates ``a, b`` is
``arccos |<a, b>|`` (``arccos Re <a, b>`` with the phase fixed), summed over the scan
grid.

When the track shows no malalignment, the 95% upper limit on alpha holds whatever the
spin in the range: for each trial spin (and ignition) the Neyman upper limit on the
template's amplitude (a Rice distribution), floored at its median under the null
(a power-constrained limit), converted to alpha; the largest over the range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._special import chi2_sf

LEVEL = 0.05
CALIBRATION_DRAWS = 2000
CALIBRATION_SEED = 20261214


@dataclass(frozen=True)
class Detection:
    """Whether the track shows a malalignment (CONVENTIONS ``detection`` key).

    Attributes
    ----------
    detected
        True when the null hypothesis alpha = 0 is rejected at the 5% level.
    p_value
        Probability of an LR at least this large from a track with no malalignment,
        over the whole search range.
    alpha_upper95
        95% upper limit on alpha, rad, when not detected (else None; None also when
        the track holds no information on alpha).
    method
        How the test was made.
    statistic, threshold
        LR and its 5% critical value.
    dof
        Degrees of freedom of the chi-square field (2, or 1 with the phase fixed).
    search_length, search_area
        L_1 and L_2 of the search region.
    """

    detected: bool
    p_value: float
    alpha_upper95: float | None
    method: str
    statistic: float
    threshold: float | None
    dof: int
    search_length: float
    search_area: float

    def to_dict(self) -> dict:
        return {
            "detected": self.detected,
            "p_value": self.p_value,
            "alpha_upper95": self.alpha_upper95,
            "method": self.method,
            "statistic": self.statistic,
            "threshold": self.threshold,
            "dof": self.dof,
            "search_length": self.search_length,
            "search_area": self.search_area,
        }


def _ec_densities(u: float, k: int) -> tuple[float, float, float]:
    """EC densities rho_0, rho_1, rho_2 of a chi-square field with k dof at level u."""
    if u <= 0:
        return 1.0, 0.0, 0.0
    norm = math.gamma(k / 2.0) * 2.0 ** ((k - 2) / 2.0)
    e = math.exp(-u / 2.0)
    rho0 = chi2_sf(u, k)
    rho1 = u ** ((k - 1) / 2.0) * e / (math.sqrt(2.0 * math.pi) * norm)
    rho2 = u ** ((k - 2) / 2.0) * e * (u - (k - 1)) / (2.0 * math.pi * norm)
    return rho0, rho1, rho2


def p_value(u: float, k: int, length: float, area: float = 0.0) -> float:
    """P(max of the chi-square field > u) by the expected Euler characteristic."""
    rho0, rho1, rho2 = _ec_densities(u, k)
    return float(min(1.0, max(0.0, rho0 + length * rho1 + area * rho2)))


def threshold(k: int, length: float, area: float = 0.0, level: float = LEVEL) -> float:
    """The LR at which :func:`p_value` falls to ``level`` (bisection on log p)."""
    lo, hi = 0.0, 50.0
    while p_value(hi, k, length, area) > level:
        hi *= 2.0
    while hi - lo > 1e-9 * hi:
        mid = 0.5 * (lo + hi)
        if p_value(mid, k, length, area) > level:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def null_maxima(basis: np.ndarray, k: int, draws: int = CALIBRATION_DRAWS) -> np.ndarray:
    """Monte Carlo maxima of the null field over a scan grid, sorted.

    ``basis`` (m, r) holds the unit templates' coordinates in an orthonormal basis of
    their span (:class:`malinv.estimation.search.Field`): under the null their projections of
    white noise are ``conj(basis) w`` with ``w`` standard complex normal (each part of
    variance 1), so the field is ``|.|^2`` (k = 2) or its real part squared (k = 1).
    The draws come from a fixed seed: the same track, the same p-value.
    """
    rng = np.random.default_rng(CALIBRATION_SEED)
    out = np.empty(draws)
    conj = np.conj(basis)
    for lo in range(0, draws, 500):
        n = min(500, draws - lo)
        w = rng.standard_normal((basis.shape[1], n)) + 1j * rng.standard_normal((basis.shape[1], n))
        proj = conj @ w
        field = np.abs(proj) ** 2 if k == 2 else proj.real**2
        out[lo : lo + n] = field.max(axis=0)
    return np.sort(out)


def calibrated_p(u: float, maxima: np.ndarray) -> float:
    """P(max > u) from sorted null maxima; beyond their 99th percentile the
    chi-square tail ``exp(-u / 2)`` carries the estimate on."""
    m = len(maxima)
    u99 = float(maxima[int(0.99 * m)])
    if u <= u99:
        return float((1 + np.count_nonzero(maxima >= u)) / (m + 1))
    return float(0.01 * math.exp(-(u - u99) / 2.0))


def calibrated(statistic: float, k: int, basis: np.ndarray, upper_limit, method: str) -> Detection:
    """The verdict with the null distribution from :func:`null_maxima`; the search
    extent is reported as the basis rank (in ``search_area``) for information.
    ``upper_limit(threshold)`` gives the 95% upper limit on alpha (rad) from the
    critical value; it is called only when nothing is detected."""
    if basis.shape[0] == 1:  # one template: the chi-square itself
        p = chi2_sf(statistic, k)
        threshold_value = threshold(k, 0.0)
    else:
        draws = int(min(20_000, max(CALIBRATION_DRAWS, 2e8 / basis.size)))
        maxima = null_maxima(basis, k, draws)
        p = calibrated_p(statistic, maxima)
        threshold_value = float(np.quantile(maxima, 1.0 - LEVEL))
    detected = p < LEVEL
    limit = None if detected else upper_limit(threshold_value)
    return Detection(
        detected=bool(detected),
        p_value=p,
        alpha_upper95=limit,
        method=method,
        statistic=float(statistic),
        threshold=threshold_value,
        dof=k,
        search_length=0.0,
        search_area=float(basis.shape[1]),
    )


def metric_extent(
    overlap_spin: np.ndarray | None,
    overlap_ignition: np.ndarray | None,
    overlap_diagonal: np.ndarray | None,
) -> tuple[float, float]:
    """L_1 and L_2 of a scan grid from neighbouring templates' overlaps.

    ``overlap_spin`` (m - 1, k): overlaps between spin neighbours at each of k
    ignition times; ``overlap_ignition`` (m, k - 1); ``overlap_diagonal``
    (m - 1, k - 1). Overlaps are ``|<a, b>|`` (or ``Re <a, b>``) of unit templates.
    """

    def dist(ov: np.ndarray | None) -> np.ndarray:
        if ov is None or ov.size == 0:
            return np.zeros((0, 0))
        return np.arccos(np.clip(ov, -1.0, 1.0))

    ds, dt, dd = dist(overlap_spin), dist(overlap_ignition), dist(overlap_diagonal)
    if dt.size == 0:  # one ignition time: a curve
        return float(ds.sum()) if ds.size else 0.0, 0.0
    if ds.size == 0:  # one spin: a curve along the ignition time
        return float(dt.sum()), 0.0
    perimeter = ds[:, 0].sum() + ds[:, -1].sum() + dt[0].sum() + dt[-1].sum()
    a, b, c = ds[:, :-1], dt[:-1, :], dd
    with np.errstate(invalid="ignore", divide="ignore"):
        cos_t = np.clip((c**2 - a**2 - b**2) / (2 * a * b), -1.0, 1.0)
    cell = np.where((a > 0) & (b > 0), a * b * np.sqrt(1.0 - cos_t**2), 0.0)
    return float(0.5 * perimeter), float(np.nansum(cell))


def amplitude_upper_limit(q: np.ndarray, k: int, level: float = LEVEL) -> np.ndarray:
    """95% upper limits on a template's amplitude (in noise sigmas) from the observed
    normalised projections ``q`` (|c| for k = 2; the real projection for k = 1)."""
    q = np.abs(np.asarray(q, float))
    if k == 1:
        return q + 1.959963984540054
    from scipy.special import chndtr, chndtrinc

    floor = math.sqrt(float(chndtrinc(2.0 * math.log(2.0), 2, level)))  # median q^2 = 2 ln 2
    out = np.full(q.shape, floor)
    live = chndtr(q**2, 2, 0.0) > level
    if live.any():
        out[live] = np.maximum(np.sqrt(chndtrinc(q[live] ** 2, 2, level)), floor)
    return out


def alpha_upper_limit(
    q: np.ndarray, norm: np.ndarray, scale: float, k: int, level: float = LEVEL
) -> float:
    """The largest 95% upper limit on alpha over a scan grid.

    ``q`` are the normalised projections (noise sigmas) at each grid point, ``norm``
    the template norms over ``scale`` (the template's alpha per noise sigma): the
    limit there is ``amplitude_upper_limit(q) * scale / norm``. The Neyman limit lies
    below ``|q| + 3``, so only the points whose bound can beat the best are computed.
    """
    q, norm = np.abs(np.ravel(q)), np.maximum(np.ravel(norm), 1e-300)
    bound = (q + 3.0) / norm
    order = np.argsort(bound)[::-1]
    best, done = 0.0, 0
    while done < len(order):
        block = order[done : done + 4096]
        exact = amplitude_upper_limit(q[block], k, level) / norm[block]
        best = max(best, float(exact.max()))
        done += len(block)
        if done < len(order) and bound[order[done]] <= best:
            break
    return best * scale


def detect(
    statistic: float,
    k: int,
    length: float,
    area: float,
    upper_limit: float | None,
    method: str,
) -> Detection:
    """The detection verdict for a likelihood ratio ``statistic``."""
    p = p_value(statistic, k, length, area)
    u = threshold(k, length, area)
    detected = p < LEVEL
    return Detection(
        detected=bool(detected),
        p_value=p,
        alpha_upper95=None if detected else upper_limit,
        method=method,
        statistic=float(statistic),
        threshold=float(u),
        dof=k,
        search_length=float(length),
        search_area=float(area),
    )


def no_information(method: str) -> Detection:
    """The verdict for a track that holds no information on alpha."""
    return Detection(False, 1.0, None, method, 0.0, None, 0, 0.0, 0.0)


@dataclass(frozen=True)
class SpinCandidate:
    """A spin that fits within the detection's calibrated threshold (CONVENTIONS
    ``spin_candidates``): its spin (rev/s), alpha there (rad), and how much worse it
    fits than the best, in chi-square (``2 ln`` of the likelihood ratio)."""

    spin: float
    alpha: float
    delta_chi2: float

    def to_dict(self) -> dict:
        return {"spin": self.spin, "alpha": self.alpha, "delta_chi2": self.delta_chi2}


@dataclass(frozen=True)
class ConfidenceSet:
    """The profile-likelihood 95% confidence set over a scan grid.

    Every grid point (spin, ignition) whose likelihood ratio is within ``threshold``
    of the best belongs to it, and so does every alpha there within the same
    threshold: ``threshold`` is the detection's calibrated critical value (the 95%
    quantile of the null field's maximum over the search), so the set covers the true
    point when the signal is weak (where the look-elsewhere maximum rules) as when it
    is strong (where the local chi-square does, well inside the threshold).

    Attributes
    ----------
    candidates
        One :class:`SpinCandidate` per connected stretch of spins in the set, best first.
    alpha
        (low, high) of alpha over the set, rad.
    spin
        (low, high) of the spins in the set (half a grid step either side), rev/s.
    threshold
        The chi-square threshold used.
    """

    candidates: tuple[SpinCandidate, ...]
    alpha: tuple[float, float]
    spin: tuple[float, float]
    threshold: float

    @property
    def ambiguous(self) -> bool:
        """Whether spins of more than one basin fit within the threshold."""
        return len(self.candidates) > 1


def confidence_set(
    q: np.ndarray,
    norm: np.ndarray,
    scale: float,
    spins: np.ndarray,
    k: int,
    threshold: float,
    null: np.ndarray | None = None,
) -> ConfidenceSet:
    """The profile-likelihood confidence set (:class:`ConfidenceSet`) of a scan grid.

    ``q`` (m, n) are the normalised projections (noise sigmas; complex for k = 2, the
    real part along the fixed phase for k = 1) at m spins and n ignition times,
    ``norm`` the template norms over ``scale`` (the template's alpha per noise sigma),
    ``spins`` (m,) rev/s. At a grid point the likelihood ratio is ``|q|^2`` (or
    ``q^2``); an alpha there is in the set when ``(|q| - alpha / se)^2`` (``se = scale
    / norm``) keeps it within ``threshold`` of the grid's best.

    With the unbalance profiled, ``null`` (m, n) is the cost of no malalignment at each
    point in noise variances (the unbalance fitted there; ``q`` then projects on the
    malalignment's templates orthogonal to the unbalance's): the likelihood ratio of a
    point against the best fit with no malalignment anywhere is then
    ``|q|^2 - (null - min null)``, and the same rules apply to it.
    """
    q = np.asarray(q)
    amplitude = np.abs(q) if k == 2 else np.real(q)
    stat = amplitude**2
    if null is not None:
        stat = stat - (null - float(np.min(null)))
    best = float(np.max(stat))
    delta = best - stat
    inside = delta <= threshold
    se = scale / np.maximum(np.asarray(norm, float), 1e-300)
    half = np.sqrt(np.clip(threshold - delta, 0.0, None))
    lo = np.where(inside, se * (amplitude - half), np.inf)
    hi = np.where(inside, se * (amplitude + half), -np.inf)
    alpha = (max(float(np.min(lo)), 0.0) if k == 2 else float(np.min(lo)), float(np.max(hi)))
    profile = stat.max(axis=1)
    per_spin = inside.any(axis=1)
    step = float(np.min(np.diff(spins))) if len(spins) > 1 else 0.0
    candidates = []
    i = 0
    while i < len(spins):
        if not per_spin[i]:
            i += 1
            continue
        j = i
        while j + 1 < len(spins) and per_spin[j + 1]:
            j += 1
        top = i + int(np.argmax(profile[i : j + 1]))
        ign = int(np.argmax(stat[top]))
        candidates.append(
            SpinCandidate(float(spins[top]), float(amplitude[top, ign] * se[top, ign]),
                          float(best - profile[top]))
        )  # fmt: skip
        i = j + 1
    candidates.sort(key=lambda c: c.delta_chi2)
    chosen = spins[per_spin]
    span = (float(chosen.min()) - step / 2, float(chosen.max()) + step / 2)
    return ConfidenceSet(tuple(candidates), alpha, span, float(threshold))
