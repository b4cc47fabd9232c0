"""Estimate the malalignment from a nozzle track: nonlinear least squares, no guess needed.

The pipeline:

1. **Start from the data** (:func:`initial_guesses`). Two exact symmetries of the
   axisymmetric, vertically hanging missile make a cheap global search possible:
   the thrust phase only rotates the whole track about the vertical, and a later
   ignition only delays it (the body has rolled ``2 pi spin t_ign`` by then). For a
   trial spin one simulation gives, through a complex linear least-squares fit, the
   best alpha, phase (and offset) at once, and interpolation gives every ignition
   time. Trial spins come from the spectrum of the track's velocity and a window
   around zero, or, if that explains the data poorly, from a scan over +-20 rev/s.
2. **Multi-start** a Gauss-Newton / Levenberg-Marquardt fit (scipy ``least_squares``
   with the exact CasADi Jacobian) from the best few trial spins on a decimated track,
   then polish on the full track every fit within 10% of the best, and keep the best.
3. **Uncertainty** (:mod:`malinv.uncertainty`): noise sigma from the residuals,
   covariance from the Gauss-Newton information matrix, 95% intervals, correlations,
   an interval corrected for correlated residuals (Newey-West), and identifiability.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import model
from .errors import ComputationError, InputError
from .integrator import StepControl
from .missile import Missile, load_missile
from .parameters import ALIASES, DEFAULT_FREE, DEFAULT_VALUES, PARAMETERS
from .result import FitResult, build_result
from .simulate import TWO_PI, Setup, nozzle_track
from .track import Track, read_track

LOSSES = ("linear", "soft_l1", "huber")
SCAN_WINDOW_REV_S = 1.5
SCAN_STEP_REV_S = 0.2
FULL_SCAN_REV_S = 20.0
MAX_SPIN_REV_S = 50.0
POOR_FIT_CHI2 = 1.2
POLISH_MARGIN = 0.1
WEAK_SIGNAL_RATIO = 10.0
N_STARTS = 3
SCAN_SAMPLES = 300


def expand_names(names: list[str] | tuple[str, ...], where: str) -> list[str]:
    """Parameter names with ``offset`` expanded to ``offset_x``, ``offset_y``.

    Raises
    ------
    InputError
        For an unknown name (``where`` names the flag or argument).
    """
    out: list[str] = []
    for name in names:
        name = name.strip()
        if not name:
            continue
        for item in ALIASES.get(name, (name,)):
            if item not in PARAMETERS:
                raise InputError(
                    "command line" if where.startswith("--") else "fit",
                    where,
                    f"unknown parameter {name!r} (parameters: {', '.join(PARAMETERS)}, offset)",
                )
            if item not in out:
                out.append(item)
    return out


def parse_fix(text: str) -> dict[str, float]:
    """Parse ``NAME=VALUE,...`` (``--fix``); ``offset=V`` fixes both offsets."""
    fixed: dict[str, float] = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        name, sep, value = item.partition("=")
        if not sep:
            raise InputError("command line", "--fix", f"expected NAME=VALUE, got {item!r}")
        try:
            number = float(value)
        except ValueError:
            raise InputError(
                "command line", "--fix", f"{name.strip()}: {value!r} is not a number"
            ) from None
        if not math.isfinite(number):
            raise InputError("command line", "--fix", f"{name.strip()}: {value!r} is not finite")
        for key in expand_names([name], "--fix"):
            fixed[key] = number
    return fixed


class _Problem:
    """Residuals and Jacobian of the track fit in the free parameters.

    Lengths are in metres inside; the residual vector is ``[x_model - x; y_model - y]``.
    Each evaluation computes residuals and the Jacobian together (one integration
    with sensitivities) and caches them, since the solver asks for both at a point.

    ``engine`` is :func:`malinv.simulate.nozzle_track` or a stand-in with its
    signature. With ``exact_jacobian=False`` (an engine without sensitivities, as the
    benchmarks' baseline) only plain integrations are made and the solver
    differentiates by finite differences.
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
        engine=nozzle_track,
        coarse: bool = False,
        exact_jacobian: bool = True,
    ) -> None:
        self.setup = setup
        self.engine = engine
        self.coarse = coarse
        self.exact_jacobian = exact_jacobian
        self.t = t_s
        self.data = np.concatenate([x_m, y_m])
        self.free = free
        self.values = dict(values)
        self.control = control
        self.directions = tuple(n for n in free if n in model.SENS_NAMES)
        self._key: bytes | None = None
        self._cache: tuple[np.ndarray, np.ndarray] | None = None

    def _run(
        self, values: dict[str, float], t_s: np.ndarray, jacobian: bool
    ) -> tuple[np.ndarray, np.ndarray | None]:
        v = values
        try:
            return self._engine_call(v, t_s, jacobian)
        except ComputationError as exc:
            raise FloatingPointError(str(exc)) from None

    def _engine_call(self, v, t_s, jacobian):
        return self.engine(
            self.setup,
            v["alpha"],
            v["phase"],
            v["spin"],
            t_s,
            v["ignition_time"],
            v["thrust_scale"],
            jacobian=self.directions if jacobian else False,
            control=self.control,
        )

    def track(self, values: dict[str, float], t_s: np.ndarray | None = None) -> np.ndarray:
        """Model nozzle X, Y (m, without offsets) for parameter ``values``."""
        return self._run(values, self.t if t_s is None else t_s, jacobian=False)[0]

    def _residual(self, values: dict[str, float], xy: np.ndarray) -> np.ndarray:
        """Model track plus offsets, minus the data."""
        offset = (values["offset_x"], values["offset_y"])
        return np.concatenate([xy[:, 0] + offset[0], xy[:, 1] + offset[1]]) - self.data

    def subset(self, index: np.ndarray, coarse: bool = True) -> _Problem:
        """The same problem on the samples ``index`` (solved to looser tolerances)."""
        n = len(self.t)
        return _Problem(
            self.setup,
            self.t[index],
            self.data[:n][index],
            self.data[n:][index],
            self.free,
            self.values,
            self.control,
            self.engine,
            coarse,
            self.exact_jacobian,
        )

    def full(self, vector: np.ndarray) -> dict[str, float]:
        values = dict(self.values)
        values.update(zip(self.free, (float(v) for v in vector), strict=True))
        return values

    def evaluate(self, vector: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = np.asarray(vector, float).tobytes()
        if key == self._key and self._cache is not None:
            return self._cache
        v = self.full(vector)
        xy, jac5 = self._run(v, self.t, jacobian=True)
        n = len(self.t)
        residual = self._residual(v, xy)
        jac = np.zeros((2 * n, len(self.free)))
        for k, name in enumerate(self.free):
            if name == "offset_x":
                jac[:n, k] = 1.0
            elif name == "offset_y":
                jac[n:, k] = 1.0
            else:
                column = self.directions.index(name)
                jac[:n, k] = jac5[:, 0, column]
                jac[n:, k] = jac5[:, 1, column]
        if not np.all(np.isfinite(residual)) or not np.all(np.isfinite(jac)):
            raise FloatingPointError("model evaluation is not finite")
        self._key, self._cache = key, (residual, jac)
        return residual, jac

    def residual_only(self, vector: np.ndarray) -> np.ndarray:
        """Residuals from one plain integration (no sensitivities)."""
        v = self.full(vector)
        return self._residual(v, self.track(v))

    def residual(self, vector: np.ndarray) -> np.ndarray:
        if not self.exact_jacobian:
            return self.residual_only(vector)
        return self.evaluate(vector)[0]

    def jacobian(self, vector: np.ndarray) -> np.ndarray:
        return self.evaluate(vector)[1]


def canonical(values: dict[str, float], phase_free: bool = True) -> dict[str, float]:
    """alpha >= 0 and phase in (-pi, pi]: (alpha, phase) ~ (-alpha, phase + pi).

    With the phase fixed, a negative alpha is kept (the fixed phase is not moved).
    """
    out = dict(values)
    if out["alpha"] < 0 and phase_free:
        out["alpha"] = -out["alpha"]
        out["phase"] += math.pi
    phase = math.remainder(out["phase"], TWO_PI)
    out["phase"] = math.pi if phase == -math.pi else phase
    return out


def noise_from_differences(track_xy: np.ndarray) -> float:
    """Noise sigma (m) from second differences, robustly (median absolute deviation).

    For white noise of sigma s, the second difference has sigma s sqrt(6); a smooth
    track sampled fast contributes little. Used for starting values and the robust
    loss scale, not for the reported uncertainty.
    """
    d2 = np.diff(track_xy, n=2, axis=0).ravel()
    mad = np.median(np.abs(d2 - np.median(d2)))
    return float(1.4826 * mad / math.sqrt(6.0))


def _spectral_spins(t: np.ndarray, z: np.ndarray, count: int = 2) -> list[float]:
    """Signed frequencies (rev/s) of the strongest lines of the track's spiral.

    The track z = x + i y is resampled uniformly, its drift (a degree-5 polynomial)
    removed, and the strongest lines between 0.5 and ``MAX_SPIN_REV_S`` found in its
    (zero-padded, Hann-windowed) spectrum. The sign tells the sense of rotation.
    """
    grid = np.linspace(t[0], t[-1], len(t))
    zi = np.interp(grid, t, z.real) + 1j * np.interp(grid, t, z.imag)
    dt = grid[1] - grid[0]
    basis = np.vander(grid - grid.mean(), 6)
    coef, *_ = np.linalg.lstsq(basis, zi, rcond=None)
    wobble = zi - basis @ coef
    n_fft = 16 * len(wobble)
    spectrum = np.abs(np.fft.fft(wobble * np.hanning(len(wobble)), n_fft))
    freq = np.fft.fftfreq(n_fft, dt)
    spectrum[(np.abs(freq) < 0.5) | (np.abs(freq) > MAX_SPIN_REV_S)] = 0.0
    peaks: list[float] = []
    for _ in range(count):
        k = int(np.argmax(spectrum))
        if spectrum[k] <= 0:
            break
        peaks.append(float(freq[k]))
        spectrum[np.abs(freq - freq[k]) < 1.0] = 0.0
    return peaks


@dataclass
class _Candidate:
    cost: float
    values: dict[str, float]


def _linear_fit(
    zm: np.ndarray, target: np.ndarray, free_offset: bool, phase: float | None
) -> tuple[complex, complex, float]:
    """Least squares of ``target ~ gain * zm + offset`` in complex numbers.

    ``gain`` is free in the complex plane, or real times ``exp(i phase)`` when the
    phase is fixed; ``offset`` is fitted when ``free_offset``. Returns gain, offset
    and the residual sum of squares.
    """
    base = [zm] if phase is None else [zm * np.exp(1j * phase)]
    columns = [base[0], 1j * base[0]] if phase is None else base
    if free_offset:
        columns += [np.ones_like(zm), 1j * np.ones_like(zm)]
    design = np.concatenate(
        [np.stack([c.real for c in columns], 1), np.stack([c.imag for c in columns], 1)]
    )
    rhs = np.concatenate([target.real, target.imag])
    coef, *_ = np.linalg.lstsq(design, rhs, rcond=None)
    residual = rhs - design @ coef
    if phase is None:
        gain, rest = complex(coef[0], coef[1]), coef[2:]
    else:
        gain, rest = complex(coef[0]) * np.exp(1j * phase), coef[1:]
    offset = complex(rest[0], rest[1]) if free_offset else 0j
    return gain, offset, float(residual @ residual)


def _profile_scan(
    problem: _Problem,
    spins: np.ndarray,
    ignition_grid: np.ndarray,
    base_alpha: float = 1e-3,
) -> list[_Candidate]:
    """Best alpha, phase (and offset) for each trial spin and ignition time.

    Uses the two symmetries described in the module docstring (ignition times
    >= 0); returns one candidate per trial spin, with its best ignition time.
    """
    v0 = problem.values
    t = problem.t
    n = len(t)
    free_offset = "offset_x" in problem.free or "offset_y" in problem.free
    target = problem.data[:n] + 1j * problem.data[n:]
    if not free_offset:
        target = target - (v0["offset_x"] + 1j * v0["offset_y"])
    phase = None if "phase" in problem.free else v0["phase"]
    one_ignition = len(ignition_grid) == 1
    if one_ignition:
        grid = t
    else:
        dtau = 0.002
        grid = np.arange(0, int((t[-1] - ignition_grid.min()) / dtau) + 3) * dtau
    out: list[_Candidate] = []
    for spin in spins:
        trial = dict(v0, alpha=base_alpha, phase=0.0, spin=float(spin))
        trial["ignition_time"] = float(ignition_grid[0]) if one_ignition else 0.0
        xy = problem.track(trial, grid)
        z_base = xy[:, 0] + 1j * xy[:, 1]
        best: _Candidate | None = None
        for t_ign in ignition_grid:
            if one_ignition:
                zm = z_base
            else:
                shifted = t - t_ign
                zm = np.interp(shifted, grid, z_base.real, left=0.0) + 1j * np.interp(
                    shifted, grid, z_base.imag, left=0.0
                )
                zm = zm * np.exp(1j * TWO_PI * spin * t_ign)
            gain, offset, cost = _linear_fit(zm, target, free_offset, phase)
            if best is None or cost < best.cost:
                values = dict(v0, spin=float(spin), ignition_time=float(t_ign))
                if phase is None:
                    values.update(alpha=abs(gain) * base_alpha, phase=float(np.angle(gain)))
                else:
                    values.update(alpha=(gain * np.exp(-1j * phase)).real * base_alpha)
                if free_offset:
                    values.update(offset_x=offset.real, offset_y=offset.imag)
                if "alpha" not in problem.free:
                    values["alpha"] = v0["alpha"]
                best = _Candidate(cost, values)
        assert best is not None
        out.append(best)
    return out


def _ignition_grid(problem: _Problem, sigma: float) -> np.ndarray:
    """Trial ignition times: a window before the first clear motion of the nozzle."""
    if "ignition_time" not in problem.free:
        return np.array([problem.values["ignition_time"]])
    t = problem.t
    n = len(t)
    z = problem.data[:n] + 1j * problem.data[n:]
    start = z[: max(3, n // 50)].mean()
    moved = np.flatnonzero(np.abs(z - start) > 8.0 * max(sigma, 1e-12))
    onset = float(t[moved[0]]) if moved.size else float(t[-1])
    lo = max(0.0, onset - 0.3)
    return np.arange(lo, max(lo, onset) + 1e-9, 0.005)


def _local_minima(cands: list[_Candidate], k: int) -> list[_Candidate]:
    costs = np.array([c.cost for c in cands])
    idx = [
        i
        for i in range(len(costs))
        if (i == 0 or costs[i] <= costs[i - 1])
        and (i == len(costs) - 1 or costs[i] <= costs[i + 1])
    ]
    idx.sort(key=lambda i: costs[i])
    return [cands[i] for i in idx[:k]]


def trial_spins(problem: _Problem, wide: bool = False) -> np.ndarray:
    """Trial spins (rev/s): windows around 0 and the spectral lines, or +-20 rev/s."""
    if "spin" not in problem.free:
        return np.array([problem.values["spin"]])
    if wide:
        return np.arange(-FULL_SCAN_REV_S, FULL_SCAN_REV_S + 1e-9, SCAN_STEP_REV_S)
    n = len(problem.t)
    peaks = _spectral_spins(problem.t, problem.data[:n] + 1j * problem.data[n:])
    windows = [
        np.arange(c - SCAN_WINDOW_REV_S, c + SCAN_WINDOW_REV_S + 1e-9, SCAN_STEP_REV_S)
        for c in (0.0, *peaks)
    ]
    return np.unique(np.round(np.concatenate(windows) / SCAN_STEP_REV_S) * SCAN_STEP_REV_S)


def initial_guesses(
    problem: _Problem, spins: np.ndarray, sigma: float, n_starts: int = N_STARTS
) -> list[dict[str, float]]:
    """Starting points from the data alone (see the module docstring).

    Parameters
    ----------
    problem
        The fit problem (a decimated track is enough for the scan).
    spins
        Trial spins, rev/s (:func:`trial_spins` of the full track).
    sigma
        Noise level of the track, m (for the onset of motion).
    n_starts
        How many of the best local minima of the spin profile to return.
    """
    cands = _profile_scan(problem, spins, _ignition_grid(problem, sigma))
    return [c.values for c in _local_minima(cands, n_starts)]


def _bounds(problem: _Problem) -> tuple[np.ndarray, np.ndarray]:
    """Physical bounds that keep the solver out of nonsense along flat directions.

    |alpha| <= 0.2 rad, |spin| <= MAX_SPIN_REV_S, thrust_scale in [0.05, 20], the
    ignition within a second of the track; phase and offsets are unbounded.
    """
    t = problem.t
    limits = {
        "alpha": (-0.2, 0.2),
        "spin": (-MAX_SPIN_REV_S, MAX_SPIN_REV_S),
        "thrust_scale": (0.05, 20.0),
        "ignition_time": (float(t[0]) - 1.0, float(t[-1])),
    }
    lo = np.array([limits.get(n, (-np.inf, np.inf))[0] for n in problem.free])
    hi = np.array([limits.get(n, (-np.inf, np.inf))[1] for n in problem.free])
    return lo, hi


def _solve(problem: _Problem, start: dict[str, float], loss: str, f_scale: float):
    """Least squares from ``start``.

    Levenberg-Marquardt (MINPACK) for the plain loss; if it leaves the physical
    bounds (see :func:`_bounds`) or the model, or for a robust loss, the bounded
    trust-region reflective method.
    """
    from scipy.optimize import least_squares

    lo, hi = _bounds(problem)
    x0 = np.clip(np.array([start[name] for name in problem.free]), lo, hi)
    tol = 1e-8 if problem.coarse else 1e-12
    jac = problem.jacobian if problem.exact_jacobian else "2-point"
    common = {"jac": jac, "x_scale": "jac", "xtol": tol, "ftol": tol, "gtol": tol, "max_nfev": 100}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        if loss == "linear":
            try:
                sol = least_squares(problem.residual, x0, method="lm", **common)
                if np.all(sol.x >= lo) and np.all(sol.x <= hi):
                    return sol
            except FloatingPointError:
                pass
        kwargs = {} if loss == "linear" else {"loss": loss, "f_scale": f_scale}
        return least_squares(
            problem.residual,
            x0,
            bounds=(lo, hi),
            method="trf",
            **common,
            **kwargs,
        )


@dataclass
class FitOptions:
    """Options of :func:`fit` that rarely need changing.

    Attributes
    ----------
    n_starts
        Local fits started from the best trial spins.
    hac
        Also compute intervals corrected for correlated residuals (Newey-West).
    control
        Step control of the integrator (default: the model's choice).
    """

    n_starts: int = N_STARTS
    hac: bool = True
    control: StepControl | None = None


def _decimated(problem: _Problem, target: int) -> _Problem:
    step = max(1, len(problem.t) // target)
    return problem.subset(np.arange(0, len(problem.t), step))


def _local_fits(coarse: _Problem, starts: list[dict[str, float]], loss: str, f_scale: float):
    """Local fits from each start that stays finite, best first."""
    out = []
    for start in starts:
        try:
            out.append(_solve(coarse, start, loss, f_scale))
        except FloatingPointError:
            continue
    return sorted(out, key=lambda sol: sol.cost)


def _signal_energy(problem: _Problem) -> float:
    """Sum of squares of the track about the rest position (the offsets), m^2."""
    n = len(problem.t)
    x, y = problem.data[:n], problem.data[n:]
    if "offset_x" in problem.free or "offset_y" in problem.free:
        x, y = x - x.mean(), y - y.mean()
    else:
        x, y = x - problem.values["offset_x"], y - problem.values["offset_y"]
    return float(x @ x + y @ y)


def search(problem: _Problem, loss: str, f_scale: float, n_starts: int, sigma_d: float):
    """Global search: profile scan, then local fits on a decimated track.

    If the best local fit leaves residuals well above the noise (mean square
    residual over ``POOR_FIT_CHI2`` times the difference-based noise variance), or the
    track barely rises above the noise (its energy about the rest position less than
    ``WEAK_SIGNAL_RATIO`` times the residual sum of squares: noise lines then compete
    with the spiral's in the spectrum), the scan is widened to +-20 rev/s.

    Returns the local fits (best first), the decimated problem they were solved on,
    and the number of starts tried.
    """
    coarse = _decimated(problem, SCAN_SAMPLES)
    # The spectrum of the full track: decimation would fold noise onto the spiral.
    starts = initial_guesses(coarse, trial_spins(problem), sigma_d, n_starts)
    fits = _local_fits(coarse, starts, loss, f_scale)
    n_tried = len(starts)
    if not fits:
        poor = weak = True
    else:
        rss = 2 * fits[0].cost
        poor = rss / len(coarse.data) > POOR_FIT_CHI2 * max(sigma_d, 1e-12) ** 2
        weak = _signal_energy(coarse) < WEAK_SIGNAL_RATIO * rss
    if (poor or weak) and "spin" in problem.free:
        # A weak spiral needs the whole track to stand out of the noise in the scan.
        scan = problem if weak else coarse
        wide = initial_guesses(
            scan, trial_spins(problem, wide=True), sigma_d, 2 * n_starts if weak else n_starts
        )
        fits = sorted(fits + _local_fits(coarse, wide, loss, f_scale), key=lambda f: f.cost)
        n_tried += len(wide)
    if not fits:
        raise ComputationError("no starting point gave a finite model track")
    return fits, coarse, n_tried


def polish(problem: _Problem, coarse: _Problem, fits: list, loss: str, f_scale: float):
    """Refit on the full track every decimated fit within ``POLISH_MARGIN`` of the best.

    On a short, noisy track two spiral phasings can be nearly as good; the full
    track decides between them. Returns the best full-track solver result.
    """
    close = [f for f in fits if f.cost <= fits[0].cost * (1 + POLISH_MARGIN)]
    best = None
    for candidate in close:
        try:
            sol = _solve(problem, coarse.full(candidate.x), loss, f_scale)
        except FloatingPointError:
            continue
        if best is None or sol.cost < best.cost:
            best = sol
    if best is None:
        raise ComputationError("the fit diverged on the full track")
    return best


def fit(
    track: Track | str | Path,
    missile: Missile | str = "report-typical",
    free: tuple[str, ...] | list[str] = (),
    fixed: dict[str, float] | None = None,
    loss: str = "linear",
    units: str = "consistent",
    inertia_rate_terms: bool = False,
    options: FitOptions | None = None,
) -> FitResult:
    """Fit the forward model to a nozzle track.

    Parameters
    ----------
    track
        A :class:`~malinv.track.Track` or a path to a track CSV.
    missile
        Missile (or bundled name / TOML path) that was fired.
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
    options
        :class:`FitOptions`.

    Returns
    -------
    FitResult
        See :class:`malinv.result.FitResult`.

    Raises
    ------
    InputError
        Unknown parameter names, a bad loss, or a bad track.
    ComputationError
        If no start gives a finite fit.
    """
    opts = options or FitOptions()
    tr = track if isinstance(track, Track) else read_track(track)
    m = load_missile(missile)
    if loss not in LOSSES:
        raise InputError("fit", "loss", f"expected one of {', '.join(LOSSES)}, got {loss!r}")
    fixed_si = {}
    for key, value in (fixed or {}).items():
        for name in expand_names([key], "fixed"):
            fixed_si[name] = value * (tr.length_factor if name.startswith("offset") else 1.0)
    free_names = [
        n for n in expand_names(list(DEFAULT_FREE) + list(free), "free") if n not in fixed_si
    ]
    values = dict(DEFAULT_VALUES)
    values.update(fixed_si)
    setup = Setup(m, units, inertia_rate_terms)
    problem = _Problem(setup, tr.t, tr.x, tr.y, free_names, values, opts.control)
    if not free_names:
        raise InputError("fit", "--fix", "every parameter is fixed: nothing to estimate")

    sigma_d = noise_from_differences(np.stack([tr.x, tr.y], axis=1))
    f_scale = 2.0 * max(sigma_d, 1e-12)
    fits, coarse, n_tried = search(problem, loss, f_scale, opts.n_starts, sigma_d)
    final = polish(problem, coarse, fits, loss, f_scale)
    values_hat = canonical(problem.full(final.x), "phase" in free_names)
    return build_result(
        problem=problem,
        solution=final,
        values=values_hat,
        track=tr,
        missile=m,
        loss=loss,
        hac=opts.hac,
        n_starts=n_tried,
        units=units,
    )
