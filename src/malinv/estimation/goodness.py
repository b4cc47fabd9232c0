"""Goodness of fit: does the model describe the track?

A least-squares fit always returns numbers; they are a measurement only when the
residuals look like the camera's noise. Three checks:

- **Whiteness.** The Ljung-Box portmanteau statistic of the x and y residuals over
  the first ``m`` lags, pooled (chi-square with 2 m degrees of freedom for white
  noise). A model that misses part of the motion leaves a smooth, strongly
  autocorrelated residual. It fails when ``p < WHITENESS_P`` and the largest
  autocorrelation exceeds ``MIN_CORRELATION`` (a practical size, so that a very long
  track does not fail on a negligible correlation).
- **Noise level**, when the camera's noise is stated: the residual sigma against it
  (chi-square with N - p degrees of freedom); fails above ``NOISE_RATIO`` times the
  stated noise at ``p < WHITENESS_P``.
- **Periodic residue**: the largest line of the periodogram of the complex residual
  ``r_x + i r_y`` against white noise (each bin exponential; the largest of M bins).
  A fit in the wrong basin of the spin leaves the true spiral's wobble there. Fails
  at ``p < WHITENESS_P``.
- **Bounds**: a free parameter that ended on a bound of the search.

On an honest track each check fails with probability about ``WHITENESS_P``; together
well under 1% (the tests count it). A residual at the model's numerical precision
(``NUMERICAL_RMS_M``) is not tested for whiteness: it is the integrator's, not the
camera's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._special import chi2_sf

WHITENESS_P = 1e-4
MIN_CORRELATION = 0.03
NOISE_RATIO = 1.2
NUMERICAL_RMS_M = 2.54e-10  # 1e-8 in: ten times the integrator's tolerance
MAX_LAGS = 20
# Lag-1 autocorrelation up to which correlated residuals may be the camera's AR(1)
# noise; beyond, they are smooth: a miss of the model, or a drift.
CAMERA_MAX_CORRELATION = 0.95


@dataclass(frozen=True)
class Goodness:
    """The verdict of :func:`assess`.

    Attributes
    ----------
    ok
        True when no check failed: the parameters are a measurement.
    whiteness_p
        Ljung-Box p-value of the residuals (None when not tested).
    line_p, line_frequency
        p-value and frequency (Hz) of the residuals' strongest periodic line (None
        when not tested).
    lag1_correlation
        Mean lag-1 autocorrelation of the x and y residuals.
    lags
        Lags in the Ljung-Box statistic.
    noise_ratio, noise_p
        Residual sigma over the stated camera noise, and the p-value of so large a
        ratio (None without a stated noise).
    on_bound
        Free parameters that ended on a bound.
    reasons
        Each failed check, in plain words.
    """

    ok: bool
    whiteness_p: float | None
    line_p: float | None
    line_frequency: float | None
    lag1_correlation: float
    lags: int
    noise_ratio: float | None
    noise_p: float | None
    on_bound: tuple[str, ...]
    reasons: tuple[str, ...]

    def to_dict(self) -> dict:
        return {
            "ok": self.ok,
            "whiteness_p": self.whiteness_p,
            "line_p": self.line_p,
            "line_frequency": self.line_frequency,
            "lag1_correlation": self.lag1_correlation,
            "lags": self.lags,
            "noise_ratio": self.noise_ratio,
            "noise_p": self.noise_p,
            "on_bound": list(self.on_bound),
            "reasons": list(self.reasons),
        }


def autocorrelation(r: np.ndarray, lags: int) -> np.ndarray:
    """Sample autocorrelations of ``r`` (demeaned) at lags 1..``lags``."""
    r = r - r.mean()
    denom = float(r @ r)
    if denom <= 0:
        return np.zeros(lags)
    return np.array([float(r[k:] @ r[:-k]) for k in range(1, lags + 1)]) / denom


def prewhitened(
    residual: np.ndarray, n_samples: int, largest: float = CAMERA_MAX_CORRELATION
) -> np.ndarray:
    """The residuals (x rows then y rows) with their AR(1) part taken out:
    ``(r[k] - rho r[k-1]) / sqrt(1 - rho^2)``, ``rho`` their mean lag-1
    autocorrelation (clipped to ``largest``), the first sample of each kept; white
    noise of the same variance when the camera's noise is AR(1), and near the
    residuals themselves when they are white. A periodic residue stays a line of the
    same height against the noise left beside it; a smooth residual (a model's miss)
    stays correlated, and a random walk keeps the part beyond ``largest``."""
    rx, ry = residual[:n_samples], residual[n_samples:]
    if n_samples < 3:
        return residual
    rho = 0.5 * float(autocorrelation(rx, 1)[0] + autocorrelation(ry, 1)[0])
    rho = min(max(rho, -largest), largest)
    gain = 1.0 / math.sqrt(1.0 - rho**2)
    out = np.empty_like(residual)
    for r, w in ((rx, out[:n_samples]), (ry, out[n_samples:])):
        w[0] = r[0]
        np.multiply(np.subtract(r[1:], rho * r[:-1]), gain, out=w[1:])
    return out


def ljung_box(series: tuple[np.ndarray, ...], lags: int) -> tuple[float, float, float]:
    """Pooled Ljung-Box statistic, its p-value, and the largest |autocorrelation|."""
    q, largest = 0.0, 0.0
    for r in series:
        n = len(r)
        rho = autocorrelation(r, lags)
        q += n * (n + 2) * float(np.sum(rho**2 / (n - np.arange(1, lags + 1))))
        largest = max(largest, float(np.abs(rho).max()))
    dof = lags * len(series)
    return q, chi2_sf(q, dof), largest


def residual_line(
    t: np.ndarray, rx: np.ndarray, ry: np.ndarray, oversample: int = 4
) -> tuple[float, float]:
    """The strongest line of the residuals' periodogram: its p-value against white
    noise, and its frequency (Hz, signed: the sense of rotation).

    The periodogram is oversampled ``oversample`` times up to 2^20 points (beyond,
    one point per bin: a smaller maximum, so the p-value errs on the safe side).
    """
    n = len(t)
    if n < 8:
        return 1.0, 0.0
    r = np.empty(n, complex)
    r.real = rx - rx.mean()
    r.imag = ry - ry.mean()
    power = float(np.vdot(r, r).real) / n  # 2 sigma^2: the mean periodogram of noise
    if power <= 0:
        return 1.0, 0.0
    n_fft = max(1 << math.ceil(math.log2(n)), min(1 << 20, oversample * n))
    n_fft = 1 << math.ceil(math.log2(n_fft))
    spectrum = np.fft.fft(r, n_fft)
    del r
    k = int(np.argmax(spectrum.real**2 + spectrum.imag**2))
    peak = float(abs(spectrum[k])) ** 2 / n
    del spectrum
    dt = float(t[-1] - t[0]) / (n - 1)
    frequency = (k if k < n_fft // 2 else k - n_fft) / (n_fft * dt)
    # About 3 n independent bins once oversampled (the peaks between bins count;
    # checked by simulation of white noise, 31 to 10001 samples).
    p = min(1.0, 3.0 * n * math.exp(-peak / power))
    return p, frequency


def assess(
    t: np.ndarray,
    residual: np.ndarray,
    n_samples: int,
    dof: int,
    sigma: float,
    stated_noise: float | None,
    on_bound: tuple[str, ...],
    length_unit_m: float,
    length_unit: str,
) -> Goodness:
    """Check the residuals (x rows then y rows, m) of a fit with ``dof`` degrees of
    freedom and residual sigma ``sigma`` (m); ``stated_noise`` is the camera's (m)."""
    rx, ry = residual[:n_samples], residual[n_samples:]
    lags = int(min(MAX_LAGS, max(1, n_samples // 10)))
    rho1 = 0.5 * float(autocorrelation(rx, 1)[0] + autocorrelation(ry, 1)[0])
    rms = math.sqrt(float(residual @ residual) / max(len(residual), 1))
    reasons: list[str] = []
    whiteness_p = None
    if rms > NUMERICAL_RMS_M and n_samples > 2 * lags:
        _, whiteness_p, largest = ljung_box((rx, ry), lags)
        if whiteness_p < WHITENESS_P and largest > MIN_CORRELATION:
            reasons.append(
                f"the residuals are correlated in time (lag-1 autocorrelation {rho1:.2f}, "
                f"Ljung-Box p = {whiteness_p:.1e}): the model misses part of the motion, "
                "or the camera noise is itself correlated"
            )
    line_p = line_f = None
    if rms > NUMERICAL_RMS_M and n_samples >= 8:
        line_p, line_f = residual_line(t, rx, ry)
        if line_p < WHITENESS_P:
            reasons.append(
                f"the residuals hold a periodic component at {line_f:.4g} Hz "
                f"(p = {line_p:.1e}): the model misses part of the motion"
            )
    ratio = p_noise = None
    if stated_noise is not None and stated_noise > 0:
        ratio = sigma / stated_noise
        chi2 = dof * ratio**2
        p_noise = chi2_sf(chi2, dof)
        if ratio > NOISE_RATIO and p_noise < WHITENESS_P:
            reasons.append(
                f"the residual sigma {sigma / length_unit_m:.3g} {length_unit} is {ratio:.2f} "
                f"times the stated camera noise {stated_noise / length_unit_m:.3g} "
                f"{length_unit}"
            )
    if on_bound:
        reasons.append(f"{', '.join(on_bound)} ended on a bound of the search")
    return Goodness(
        ok=not reasons,
        whiteness_p=whiteness_p,
        line_p=line_p,
        line_frequency=line_f,
        lag1_correlation=rho1,
        lags=lags,
        noise_ratio=ratio,
        noise_p=p_noise,
        on_bound=on_bound,
        reasons=tuple(reasons),
    )
