"""Estimate the malalignment from a nozzle track: nonlinear least squares, no guess needed.

The pipeline (``docs/fitting.md`` tells it with pictures):

1. **Start from the data** (:mod:`malinv.search`). The fast path scans trial spins
   around zero and around the lines of the track's spectrum, on the burn window.
2. **Local fits**: Levenberg-Marquardt with the exact Jacobian (:mod:`malinv.lsq`)
   on the full track from the best basins of that scan.
3. **Trust, or search further.** When the best fit does not describe the track
   (:mod:`malinv.goodness`), or could be in a wrong basin of the spin without it
   showing (see :meth:`_Search.trusted`), the fast path tries the other spectral
   lines, and then the exhaustive path scans the whole spin range on the full
   track; the basins found are fitted too.
4. **Detection** (:mod:`malinv.detection`): the likelihood ratio against alpha = 0,
   calibrated for the search's look-elsewhere effect; an upper limit when there is
   no detection.
5. **Uncertainty** (:mod:`malinv.uncertainty`) and the result
   (:mod:`malinv.result`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from . import detection as det
from . import goodness, logs, lsq, model, search
from .errors import ComputationError, InputError
from .integrator import DEFAULT_CONTROL, StepControl
from .missile import Missile, load_missile
from .parameters import (
    DEFAULT_FREE,
    DEFAULT_VALUES,
    IGNITION_MARGIN_S,
    MAX_ALPHA_RAD,
    MAX_SPIN_REV_S,
    THRUST_ONLY,
    THRUST_SCALE_RANGE,
    canonical,
    check_value,
    expand_names,
)
from .result import FitResult, Solve, build_result
from .simulation import Setup, nozzle_rows
from .track import Track, read_track
from .uncertainty import analyse, information_inverse, noise_from_differences

LOSSES = lsq.LOSSES
TRUST_LINE_P = 0.01
WOBBLE_TRUST = 200.0
N_LOCAL = 3
COARSE_CONTROL = StepControl(h_max_s=0.02, max_turn_rad=0.6)  # about 1e-7 of the track
COARSE_TOLERANCES = {"xtol": 1e-6, "ftol": 1e-7, "max_iterations": 40}
LOCAL_COST_FACTOR = 2.0


class TrackProblem:
    """Residuals and Jacobian of the track fit in the free parameters.

    Lengths are in metres inside; the residual vector is ``[x_model - x; y_model - y]``
    (offsets included).

    Parameters
    ----------
    setup
        The run.
    t_s, x_m, y_m
        Sample times (s) and the measured nozzle track (m).
    free
        Free parameter names, in solver order.
    values
        All parameter values (SI); the fixed ones are used as they are.
    control
        Step control of the integrator.
    """

    def __init__(
        self,
        setup: Setup,
        t_s: np.ndarray,
        x_m: np.ndarray,
        y_m: np.ndarray,
        free: list[str],
        values: dict[str, float],
        control: StepControl | None = None,
    ) -> None:
        self.setup = setup
        self.t = t_s
        self.n = len(t_s)
        self.data = np.concatenate([x_m, y_m])
        self.free = list(free)
        self.values = dict(values)
        self.control = control or DEFAULT_CONTROL
        self.directions = tuple(n for n in free if n in model.SENS_NAMES)
        self.n_residual = 0
        self.n_jacobian = 0

    @classmethod
    def sharing(cls, other: TrackProblem, control: StepControl) -> TrackProblem:
        """The same problem, its arrays shared, at another step control."""
        new = cls.__new__(cls)
        new.__dict__.update(other.__dict__)
        new.control = control
        new.n_residual = new.n_jacobian = 0
        return new

    def full(self, vector: np.ndarray) -> dict[str, float]:
        """All parameter values with the free ones from ``vector``."""
        values = dict(self.values)
        values.update(zip(self.free, (float(v) for v in vector), strict=True))
        return values

    def vector(self, values: dict[str, float]) -> np.ndarray:
        """The free parameters of ``values``, in solver order."""
        return np.array([values[name] for name in self.free], dtype=float)

    def _rows(self, v: dict[str, float], jacobian: bool):
        try:
            return nozzle_rows(
                self.setup, v, self.t, self.directions if jacobian else (), self.control
            )
        except ComputationError as exc:
            raise FloatingPointError(str(exc)) from None

    def _residual(self, v: dict[str, float], rows: np.ndarray) -> np.ndarray:
        n = self.n
        r = np.empty(2 * n)
        np.subtract(rows[:, 0] + v["offset_x"], self.data[:n], out=r[:n])
        np.subtract(rows[:, 1] + v["offset_y"], self.data[n:], out=r[n:])
        if not np.all(np.isfinite(r)):
            raise FloatingPointError("model evaluation is not finite")
        return r

    def residual(self, vector: np.ndarray) -> np.ndarray:
        """Residuals (m) from one plain integration."""
        v = self.full(vector)
        self.n_residual += 1
        return self._residual(v, self._rows(v, jacobian=False)[0])

    def residual_and_jacobian(self, vector: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Residuals (m) and their Jacobian (m per parameter unit), one integration."""
        v = self.full(vector)
        self.n_jacobian += 1
        rows, integrated = self._rows(v, jacobian=True)
        r = self._residual(v, rows)
        n = self.n
        k = len(integrated)
        jac = np.zeros((2 * n, len(self.free)), order="F")  # columns contiguous
        for j, name in enumerate(self.free):
            if name == "offset_x":
                jac[:n, j] = 1.0
            elif name == "offset_y":
                jac[n:, j] = 1.0
            elif name in integrated:
                d = integrated.index(name)
                jac[:n, j] = rows[:, 2 + d]
                jac[n:, j] = rows[:, 2 + k + d]
            else:  # phase on an ideal stand: the track turns about the vertical
                jac[:n, j] = -rows[:, 1]
                jac[n:, j] = rows[:, 0]
        del rows
        if not np.all(np.isfinite(jac)):
            raise FloatingPointError("model sensitivities are not finite")
        return r, jac

    def bounds(self, spin_range: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the free parameters: |alpha| <= 0.2 rad, the spin range, the
        thrust scale range, the ignition within a second before the track to its end;
        phase and offsets are unbounded."""
        limits = {
            "alpha": (-MAX_ALPHA_RAD, MAX_ALPHA_RAD),
            "spin": spin_range,
            "thrust_scale": THRUST_SCALE_RANGE,
            "ignition_time": (float(self.t[0]) - IGNITION_MARGIN_S, float(self.t[-1])),
        }
        lo = np.array([limits.get(n, (-np.inf, np.inf))[0] for n in self.free])
        hi = np.array([limits.get(n, (-np.inf, np.inf))[1] for n in self.free])
        return lo, hi

    def null_rss(self) -> tuple[float, int]:
        """RSS (m^2) with no malalignment (free offsets at the data's mean), and the
        number of parameters that fit has."""
        n = self.n
        x, y = self.data[:n], self.data[n:]
        if "offset_x" in self.free:
            x = x - x.mean()
        else:
            x = x - self.values["offset_x"]
        if "offset_y" in self.free:
            y = y - y.mean()
        else:
            y = y - self.values["offset_y"]
        p0 = int("offset_x" in self.free) + int("offset_y" in self.free)
        return float(x @ x + y @ y), p0


@dataclass
class FitOptions:
    """Options of :func:`fit` that rarely need changing.

    Attributes
    ----------
    hac
        Also compute intervals corrected for correlated residuals (Newey-West).
    control
        Step control of the integrator (default: the model's choice).
    exhaustive
        Always scan the whole spin range (the search does when it must).
    """

    hac: bool = True
    control: StepControl | None = None
    exhaustive: bool = False


def _resolve(
    track: Track, free: tuple[str, ...] | list[str], fixed: dict[str, float] | None
) -> tuple[list[str], dict[str, float]]:
    fixed_si: dict[str, float] = {}
    for key, value in (fixed or {}).items():
        for name in expand_names([key], "fit", "fixed"):
            number = check_value(name, value, "fit", f"fixed {name}")
            fixed_si[name] = number * (track.length_factor if name.startswith("offset") else 1.0)
    extra = expand_names(list(free), "fit", "free")
    both = [n for n in extra if n in fixed_si]
    if both:
        raise InputError("fit", "free", f"{', '.join(both)} cannot be both free and fixed")
    names = [
        n for n in expand_names(list(DEFAULT_FREE) + extra, "fit", "free") if n not in fixed_si
    ]
    if not names:
        raise InputError("fit", "fixed", "every parameter is fixed: nothing to estimate")
    values = dict(DEFAULT_VALUES)
    values.update(fixed_si)
    return names, values


MAX_SAMPLE_INTERVAL_S = 0.1
MAX_WAIT_AFTER_BURN_S = 60.0


def check_clock(track: Track, missile: Missile, ignition_time: float, free: bool) -> None:
    """Refuse a track whose clock cannot be right, with a hint.

    Samples slower than ``MAX_SAMPLE_INTERVAL_S`` mean milliseconds labelled as
    seconds; a track that starts ``MAX_WAIT_AFTER_BURN_S`` after a known burn ends
    means a clock offset (a camera's or the Unix epoch) that the ignition time must
    absorb.
    """
    t = track.t
    step = float(np.median(np.diff(t)))
    if step >= MAX_SAMPLE_INTERVAL_S:
        raise InputError(
            track.source,
            "t",
            f"samples every {step:g} s over {t[-1] - t[0]:g} s: t looks like milliseconds "
            "(label the column `t [ms]`)",
        )
    end = ignition_time + missile.burn_s[1]
    if not free and t[0] > end + MAX_WAIT_AFTER_BURN_S:
        raise InputError(
            track.source,
            "t",
            f"t starts at {t[0]:g} s, {t[0] - end:g} s after the burn ends: shift the clock, "
            "or set the ignition time (--fix ignition_time=T, or --free ignition_time)",
        )


def _check_range(spin_range: tuple[float, float] | None) -> tuple[float, float]:
    if spin_range is None:
        return (-MAX_SPIN_REV_S, MAX_SPIN_REV_S)
    lo, hi = (float(v) for v in spin_range)
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo >= hi:
        raise InputError("fit", "spin_range", f"expected LO < HI, got {lo:g}, {hi:g}")
    if max(abs(lo), abs(hi)) > MAX_SPIN_REV_S:
        raise InputError("fit", "spin_range", f"must lie within +-{MAX_SPIN_REV_S:g} rev/s")
    return (lo, hi)


class _Search:
    """The fit's search state: the problem, its scans, the local fits so far."""

    def __init__(
        self,
        problem: TrackProblem,
        missile: Missile,
        sigma_d: float,
        loss: str,
        f_scale: float,
        spin_range: tuple[float, float],
    ) -> None:
        self.problem = problem
        self.loss = loss
        self.f_scale = f_scale
        self.spin_range = spin_range
        self.lower, self.upper = problem.bounds(spin_range)
        t, n = problem.t, problem.n
        self.z = problem.data[:n] + 1j * problem.data[n:]
        v = problem.values
        self.ignition_free = "ignition_time" in problem.free
        self.ignitions = search.ignition_grid(
            t, self.z, sigma_d, v["ignition_time"], self.ignition_free
        )
        self.delay = self.ignition_free and problem.setup.ideal
        self.burn = missile.burn_s[1] - missile.burn_s[0]
        if self.delay:  # the ignition may be anywhere: the whole track
            window = np.arange(n)
        else:
            end = min(float(t[-1]), float(self.ignitions.max()) + self.burn + 0.25)
            window = np.flatnonzero(t <= end)
        self.fast_index = window[search.subsample(len(window), search.SCAN_SAMPLES)]
        self.solutions: list[lsq.Solution] = []
        self.n_starts = 0
        self.coarse = TrackProblem.sharing(problem, COARSE_CONTROL)
        self.field: search.Field | None = None
        self.field_spins: np.ndarray | None = None
        self._scanner: search.Scanner | None = None
        self._centres: list[float] = []
        self.stated_noise: float | None = None
        self.length_m, self.length_unit = 1.0, "m"

    def scanner(self, index: np.ndarray, grid_cap: int) -> search.Scanner:
        p = self.problem
        return search.Scanner(
            p.setup, p.t[index], self.z[index], p.free, p.values, self.ignitions, self.burn,
            self.ignition_free, grid_cap,
        )  # fmt: skip

    def _solve(self, problem: TrackProblem, x0: np.ndarray, **tolerances) -> lsq.Solution | None:
        try:
            return lsq.solve(
                problem.residual,
                problem.residual_and_jacobian,
                x0,
                self.lower,
                self.upper,
                self.loss,
                self.f_scale,
                **tolerances,
            )
        except FloatingPointError:
            return None

    def local_fits(self, candidates: list[search.Candidate]) -> None:
        """Levenberg-Marquardt on the full track from the best candidates: each at the
        scan's accuracy, then the best of them polished at the full accuracy."""
        if not candidates:
            return
        best = candidates[0].cost
        chosen = [c for c in candidates if c.cost <= LOCAL_COST_FACTOR * best + 1e-300]
        rough = []
        for cand in chosen[:N_LOCAL]:
            self.n_starts += 1
            sol = self._solve(self.coarse, self.problem.vector(cand.values), **COARSE_TOLERANCES)
            if sol is not None:
                rough.append(sol)
        if not rough:
            return
        start = min(rough, key=lambda sol: sol.cost).x.copy()
        del rough, sol  # a solution holds the residuals and the Jacobian: free them
        sol = self._solve(self.problem, start)
        if sol is not None:
            # Keep the best only: a solution holds the residuals and the Jacobian.
            self.solutions = [min([*self.solutions, sol], key=lambda s: s.cost)]

    def burn_window(self) -> tuple[float, float]:
        """The track's time span where the thrust can act (s)."""
        start = float(self.ignitions.min())
        return (start, start + self.burn + 0.25 + float(np.ptp(self.ignitions)))

    def fast(self, stage: int) -> bool:
        """The fast path's stage 0 (zero and the strongest spectral line) or 1 (the
        other lines); False when there is nothing left to try."""
        if "spin" not in self.problem.free:
            if stage == 0:
                self.exhaustive()
            return False
        if self._scanner is None:
            self._scanner = self.scanner(self.fast_index, search.FAST_GRID)
            self._centres = self._scanner.centres(MAX_SPIN_REV_S, self.burn_window())
        centres = self._centres[:2] if stage == 0 else self._centres[2:]
        spins = self._scanner.window_spins(centres, self.spin_range)
        if len(spins) == 0:
            return False
        scan = self._scanner.profile(spins)
        self.local_fits(self._scanner.basins(scan, self.spin_range))
        return True

    def verdict(self, residual: np.ndarray, x: np.ndarray) -> goodness.Goodness:
        """Goodness of fit of the residuals at the free parameters ``x``."""
        p = self.problem
        dof = max(2 * p.n - len(p.free), 1)
        sigma = math.sqrt(float(residual @ residual) / dof)
        return goodness.assess(
            p.t, residual, p.n, dof, sigma, self.stated_noise,
            _on_bound(p, x, self.lower, self.upper), self.length_m, self.length_unit,
        )  # fmt: skip

    def trusted(self, residual: np.ndarray, verdict: goodness.Goodness) -> bool:
        """Whether the fast path's fit (its ``residual``, m) can be taken for the global
        optimum.

        A fit in the wrong basin of the spin leaves the true spiral's wobble in the
        residual, where the periodic-residue test finds it once it holds about 50
        noise variances. So the fit is trusted when it describes the track, its
        residual shows no line even at the loose ``TRUST_LINE_P``, and its own wobble
        (which a wrong basin would leave behind) holds at least ``WOBBLE_TRUST``
        noise variances.
        """
        if not verdict.ok or (verdict.line_p is not None and verdict.line_p < TRUST_LINE_P):
            return False
        p = self.problem
        n = p.n
        r = residual
        model = r + p.data
        inside = (p.t >= self.burn_window()[0]) & (p.t <= self.burn_window()[1])
        z = model[:n][inside] + 1j * model[n:][inside]
        rss0, _ = p.null_rss()
        rss1 = float(r @ r)
        snr = (rss0 - rss1) / max(rss1 / max(2 * n - len(p.free), 1), 1e-300)
        return snr * search.wobble_fraction(p.t[inside], z) >= WOBBLE_TRUST

    def exhaustive(self) -> None:
        """Scan the whole spin range on the full track; keep the null field."""
        index = search.subsample(self.problem.n, search.EXHAUSTIVE_SAMPLES)
        scanner = self.scanner(index, search.EXHAUSTIVE_GRID)
        if "spin" in self.problem.free:
            spins = scanner.spin_grid(*self.spin_range)
        else:
            spins = np.array([self.problem.values["spin"]])
        scan = scanner.profile(spins, field=True)
        self.field, self.field_spins = scan.field, scan.spins
        self.field_scanner = scanner
        if "spin" in self.problem.free:
            self.local_fits(scanner.basins(scan, self.spin_range))
        else:
            order = np.argsort(scan.cost)
            self.local_fits([scan.candidates[i] for i in order[:1]])

    def best(self) -> lsq.Solution:
        if not self.solutions:
            raise ComputationError("no starting point gave a finite model track")
        return min(self.solutions, key=lambda s: s.cost)


def _likelihood_ratio(problem: TrackProblem, residual: np.ndarray) -> float:
    """The deviance ``N ln(RSS_0 / RSS_1)`` against no malalignment (chi-square
    distributed at a known spin under the null; ``(RSS_0 - RSS_1) / sigma^2`` for a
    weak signal)."""
    rss0, _ = problem.null_rss()
    rss1 = max(float(residual @ residual), 1e-300)
    return max(2 * problem.n * math.log(max(rss0, 1e-300) / rss1), 0.0)


def _on_bound(problem: TrackProblem, x_free: np.ndarray, lower, upper) -> tuple[str, ...]:
    out = []
    for name, x, lo, hi in zip(problem.free, x_free, lower, upper, strict=True):
        tol = 1e-9 * max(
            1.0, abs(lo) if math.isfinite(lo) else 1.0, abs(hi) if math.isfinite(hi) else 1.0
        )
        if (math.isfinite(lo) and x <= lo + tol) or (math.isfinite(hi) and x >= hi - tol):
            if name == "alpha" or name not in ("phase", "offset_x", "offset_y"):
                out.append(name)
    return tuple(out)


def _detection(
    s: _Search, statistic: float, no_alpha_info: bool, sigma0: float
) -> det.Detection | None:
    problem = s.problem
    if "alpha" not in problem.free:
        return None
    if no_alpha_info:
        return det.no_information("the track holds no information on alpha (no thrust moment "
                                  "acts during it)")  # fmt: skip
    k = 2 if "phase" in problem.free else 1
    ranges = []
    if "spin" in problem.free:
        ranges.append(f"spin {s.spin_range[0]:g} to {s.spin_range[1]:g} rev/s")
    if s.ignition_free:
        times = s.field_scanner.ignition_times if s.field is not None else s.ignitions
        ranges.append(f"ignition {times[0]:.4g} to {times[-1]:.4g} s")
    where = ", ".join(ranges) if ranges else "known spin and ignition"
    if s.field is None:
        # Strong signal: bound the search's metric by 2 pi (track duration) per rev/s.
        span = s.spin_range[1] - s.spin_range[0] if "spin" in problem.free else 0.0
        length = span * 2.0 * math.pi * float(np.ptp(problem.t))
        method = f"likelihood ratio, chi-square({k}) field over {where} (metric bounded)"
        return det.detect(statistic, k, length, 0.0, None, method)
    f = s.field
    q = f.projection / max(sigma0, 1e-300)
    scale = sigma0 * s.field_scanner.base_alpha

    def upper() -> float:
        limit = det.alpha_upper_limit(q.real if k == 1 else np.abs(q), f.norm, scale, k)
        return min(limit, MAX_ALPHA_RAD)

    grid_statistic = float(np.max(np.abs(q) ** 2 if k == 2 else q.real**2))
    if f.basis is not None:
        method = (
            f"likelihood ratio, maximum over {where}; null distribution by Monte Carlo "
            f"over the scan's templates (rank {f.basis.shape[1]})"
        )
        return det.calibrated(grid_statistic, k, f.basis, upper, method)
    length, area = det.metric_extent(f.overlap_spin, f.overlap_ignition, f.overlap_diagonal)
    method = f"likelihood ratio, chi-square({k}) field over {where} (Euler characteristic)"
    found = det.detect(grid_statistic, k, length, area, None, method)
    if found.detected:
        return found
    return det.detect(grid_statistic, k, length, area, upper(), method)


def _thrust_covariance(
    problem: TrackProblem,
    values: dict[str, float],
    nominal: Missile,
    curve: logs.CurveFit,
    jacobian: np.ndarray,
) -> np.ndarray:
    """The load cell's noise in the estimate (linearised): the thrust curve's covariance
    ``C`` propagated as ``G C G^T``, ``G = -J^+ J_curve``, with ``J_curve`` the track
    residuals' central differences in the curve's parameters (one standard deviation
    each)."""
    x = problem.vector(values)
    centre = curve.vector()
    columns = []
    for i, sd in enumerate(np.sqrt(np.diag(curve.covariance))):
        if not sd > 0:
            columns.append(np.zeros(len(jacobian)))
            continue
        sides = []
        for sign in (1.0, -1.0):
            shifted = centre.copy()
            shifted[i] += sign * sd
            trial = TrackProblem.sharing(problem, problem.control)
            trial.setup = Setup(
                curve.missile(nominal, shifted),
                problem.setup.units,
                problem.setup.inertia_rate_terms,
            )
            onset = float(shifted[2]) if len(shifted) > 2 else curve.onset
            trial.values = dict(problem.values, ignition_time=onset)
            sides.append(trial.residual(x))
        columns.append((sides[0] - sides[1]) / (2 * sd))
    gain = -np.linalg.pinv(jacobian) @ np.stack(columns, axis=1)
    return gain @ curve.covariance @ gain.T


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


def noise_covariances(
    t_s: np.ndarray,
    values: dict[str, float],
    noise_m: float,
    missile: Missile | str = "report-typical",
    free: tuple[str, ...] | list[str] = DEFAULT_FREE,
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
        As for :func:`fit`.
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
    free: tuple[str, ...] | list[str] = DEFAULT_FREE,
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


def local_fit(
    track: Track,
    start: dict[str, float],
    missile: Missile | str = "report-typical",
    free: tuple[str, ...] | list[str] = (),
    fixed: dict[str, float] | None = None,
    loss: str = "linear",
    units: str = "consistent",
    inertia_rate_terms: bool = False,
    control: StepControl | None = None,
) -> lsq.Solution:
    """A local least-squares fit from ``start`` (no search): what a fit started at a
    given point reaches. Arguments as for :func:`fit`; ``start`` gives values (SI,
    spin in rev/s) for the free parameters it names, the rest start at defaults.

    Returns the solver's :class:`~malinv.lsq.Solution` (its ``cost`` is half the sum
    of squared residuals in m^2).
    """
    free_names, values = _resolve(track, free, fixed)
    values.update({k: float(v) for k, v in start.items() if k in free_names})
    setup = Setup(load_missile(missile), units, inertia_rate_terms)
    problem = TrackProblem(setup, track.t, track.x, track.y, free_names, values, control)
    sigma = noise_from_differences(np.stack([track.x, track.y], axis=1))
    lower, upper = problem.bounds((-MAX_SPIN_REV_S, MAX_SPIN_REV_S))
    return lsq.solve(
        problem.residual, problem.residual_and_jacobian, problem.vector(values), lower, upper,
        loss, 2.0 * max(sigma, 1e-12),
    )  # fmt: skip


def fit(
    track: Track | str | Path,
    missile: Missile | str | None = None,
    free: tuple[str, ...] | list[str] = (),
    fixed: dict[str, float] | None = None,
    loss: str = "linear",
    units: str = "consistent",
    inertia_rate_terms: bool = False,
    noise: float | None = None,
    spin_range: tuple[float, float] | None = None,
    thrust: str = "auto",
    options: FitOptions | None = None,
) -> FitResult:
    """Fit the forward model to a nozzle track or a test-stand log.

    Parameters
    ----------
    track
        A :class:`~malinv.track.Track` or a path to a track CSV.
    missile
        Missile (or bundled name / TOML path) that was fired; default: the log's
        ``# missile:`` line, else ``report-typical``.
    free
        Parameters to estimate besides the default alpha, phase and spin:
        ``ignition_time``, ``offset`` (both ``offset_x`` and ``offset_y``),
        ``thrust_scale``.
    fixed
        Parameters held at a value (removed from the free set), e.g.
        ``{"spin": 5.0}``. Units: rad, rev/s, s, the track's length unit, 1.
    loss
        ``"linear"`` (least squares, the default: maximum likelihood for Gaussian
        noise, with the intervals that go with it), ``"soft_l1"`` or ``"huber"``
        (robust against camera glitches; their scale is set from the noise level).
    units
        ``"consistent"`` or ``"report"`` model arithmetic.
    inertia_rate_terms
        Include the report's dI/dt terms.
    noise
        The camera's noise sigma, in the track's length unit, if known: the fit then
        warns when the residuals are much larger.
    spin_range
        (low, high) rev/s to search; default +-50 rev/s, or around a log's
        tachometer. A narrower range (the stand's set spin) makes detection more
        sensitive and the upper limit tighter.
    thrust
        ``"auto"`` (the log's thrust column when it has one), ``"measured"`` or
        ``"nominal"`` (the missile's curve): see :mod:`malinv.logs`. With the measured
        thrust the ignition time is the log's trigger or the measured onset (not
        free), and the load cell's noise is added to the covariance.
    options
        :class:`FitOptions`.

    Returns
    -------
    FitResult
        See :class:`malinv.result.FitResult`.

    Raises
    ------
    InputError
        Unknown parameter names, a bad loss or value, or a bad track.
    ComputationError
        If no start gives a finite fit.
    """
    started = time.perf_counter()
    opts = options or FitOptions()
    if loss not in LOSSES:
        raise InputError("fit", "loss", f"expected one of {', '.join(LOSSES)}, got {loss!r}")
    prep = prepare(
        track, missile, free, fixed, units, inertia_rate_terms, noise, spin_range, thrust,
        opts.control, loss,
    )  # fmt: skip
    problem, s = prep.problem, prep.search
    if opts.exhaustive:
        s.exhaustive()
        sol = s.best()
        fit_ok = s.verdict(sol.residual, sol.x)
    else:
        # The fast path in stages, then everywhere, until a fit can be trusted.
        for stage in (0, 1):
            tried = s.fast(stage)
            if not s.solutions:
                continue
            sol = s.best()
            fit_ok = s.verdict(sol.residual, sol.x)
            if s.field is not None or not tried or s.trusted(sol.residual, fit_ok):
                break
        if s.field is None and (not s.solutions or not s.trusted(sol.residual, fit_ok)):
            s.exhaustive()
            sol = s.best()
            fit_ok = s.verdict(sol.residual, sol.x)
    values_hat = canonical(problem.full(sol.x), "phase" in problem.free)
    residual, jac = sol.residual, sol.jacobian
    if values_hat["alpha"] != problem.full(sol.x)["alpha"]:
        # The Jacobian at the canonical point (alpha >= 0) for the covariance.
        residual, jac = problem.residual_and_jacobian(problem.vector(values_hat))
    scale = max(float(np.max(np.abs(problem.data))), float(np.max(np.abs(residual))), 1e-9)
    unc = analyse(problem.free, jac, residual, problem.n, loss, prep.f_scale, opts.hac, scale)
    return finish(
        prep, values_hat, unc, residual, jac, fit_ok, sol.converged, sol.message,
        "least_squares", started, loss, opts.hac,
    )  # fmt: skip


@dataclass
class Prepared:
    """A track made ready for an estimator (see :func:`prepare`).

    Attributes
    ----------
    track, missile, nominal
        The track, the missile that drives the model (with a log's measured thrust)
        and the one named.
    curve
        The load cell's fitted curve, or None (the nominal thrust).
    problem, search
        The residuals and the search over them (its scans, its detection statistics).
    f_scale, stated_noise
        The robust losses' scale and the camera noise the user stated (m, or None).
    units
        The model's arithmetic.
    sigma_d
        The camera noise estimated from the track's differences, m.
    """

    track: Track
    missile: Missile
    nominal: Missile
    curve: logs.CurveFit | None
    problem: TrackProblem
    search: _Search
    f_scale: float
    stated_noise: float | None
    units: str
    sigma_d: float


def prepare(
    track: Track | str | Path,
    missile: Missile | str | None,
    free: tuple[str, ...] | list[str],
    fixed: dict[str, float] | None,
    units: str,
    inertia_rate_terms: bool,
    noise: float | None,
    spin_range: tuple[float, float] | None,
    thrust: str,
    control: StepControl,
    loss: str = "linear",
) -> Prepared:
    """Read and check a track or log, resolve its missile, thrust, ignition, spin range
    and parameters, and set up the residuals and the search (see :func:`fit`)."""
    tr = track if isinstance(track, Track) else read_track(track)
    m = load_missile(logs.log_missile(tr, missile))
    free_names, values = _resolve(tr, free, fixed)
    trigger = logs.log_ignition(tr)
    if (
        trigger is not None
        and "ignition_time" not in free_names
        and "ignition_time" not in (fixed or {})
    ):
        values["ignition_time"] = trigger
    curve = None
    nominal = m
    if logs.uses_measured(tr, thrust):
        if "ignition_time" in free_names:
            raise InputError(
                "fit", "free", "the measured thrust gives the ignition time: it cannot be free "
                "(use thrust='nominal' to fit it)",
            )  # fmt: skip
        known = trigger is not None or "ignition_time" in (fixed or {})
        start = values["ignition_time"] if known else None
        curve = logs.fit_curve(tr.channels["thrust"], m, start, tr.source)
        m = curve.missile(m)
        values["ignition_time"] = curve.onset
    logs.check_channels(tr, nominal, values["ignition_time"])
    if noise is not None and not (math.isfinite(float(noise)) and float(noise) > 0):
        raise InputError("fit", "noise", f"must be a positive number, got {noise!r}")
    stated_noise = None if noise is None else float(noise) * tr.length_factor
    spins = _check_range(spin_range)
    if spin_range is None:
        spins = logs.spin_range_from(tr, spins)
    if "spin" not in free_names and not spins[0] <= values["spin"] <= spins[1]:
        spins = (min(spins[0], values["spin"]), max(spins[1], values["spin"]))
    check_clock(tr, m, values["ignition_time"], "ignition_time" in free_names)
    setup = Setup(m, units, inertia_rate_terms)
    problem = TrackProblem(setup, tr.t, tr.x, tr.y, free_names, values, control)

    sigma_d = noise_from_differences(np.stack([tr.x, tr.y], axis=1))
    f_scale = 2.0 * max(sigma_d, 1e-12)
    s = _Search(problem, m, sigma_d, loss, f_scale, spins)
    s.stated_noise, s.length_m, s.length_unit = stated_noise, tr.length_factor, tr.length_unit
    return Prepared(tr, m, nominal, curve, problem, s, f_scale, stated_noise, units, sigma_d)


def finish(
    prep: Prepared,
    values_hat: dict[str, float],
    unc,
    residual: np.ndarray,
    jac: np.ndarray,
    fit_ok: goodness.Goodness,
    converged: bool,
    message: str,
    estimator: str,
    started: float,
    loss: str = "linear",
    hac: bool = True,
    work: tuple[int, int] | None = None,
) -> FitResult:
    """The verdicts and the result of an estimate (the fit's or the filter's): the load
    cell's noise added to the covariance, detection, identifiability. ``work`` is the
    estimator's (starts or passes, model evaluations), default the search's."""
    problem, s, curve = prep.problem, prep.search, prep.curve
    free_names = list(problem.free)
    statistic = _likelihood_ratio(problem, residual)
    thrust_info: dict = {"source": "nominal"}
    if curve is not None:
        thrust_info = {
            "source": "measured",
            "level": curve.level,
            "stretch": curve.stretch,
            "onset_s": curve.onset,
            "load_cell_sigma_n": curve.noise,
            "curve_rms_n": curve.rms,
            "shape_ok": curve.shape_ok,
        }
        extra = _thrust_covariance(problem, values_hat, prep.nominal, curve, jac)
        unc = replace(
            unc,
            covariance=unc.covariance + extra,
            covariance_hac=None if unc.covariance_hac is None else unc.covariance_hac + extra,
        )
    no_alpha_info = "alpha" in unc.no_effect
    rss0, p0 = problem.null_rss()
    sigma0 = math.sqrt(rss0 / max(2 * problem.n - p0, 1))
    detection = _detection(s, statistic, no_alpha_info, sigma0)
    not_determined = set(unc.no_effect)
    for group in unc.confounded:
        not_determined.update(group)
    if detection is not None and not detection.detected:
        not_determined.update(n for n in THRUST_ONLY if n in free_names)
    if "alpha" in free_names and no_alpha_info:
        not_determined.add("alpha")
    solve = Solve(
        names=tuple(free_names),
        values=values_hat,
        uncertainty=unc,
        residual=residual,
        jacobian=jac,
        converged=converged,
        message=message,
        n_evaluations=work[1] if work else problem.n_residual + problem.n_jacobian,
        n_starts=work[0] if work else s.n_starts,
        not_determined=frozenset(not_determined),
        detection=detection,
        goodness=fit_ok,
        estimator=estimator,
        seconds=time.perf_counter() - started,
        thrust=thrust_info,
    )
    return build_result(solve, prep.track, prep.missile, loss, prep.units, hac, prep.stated_noise)
