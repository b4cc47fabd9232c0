"""The global search both estimators start from: staged scans of the spin, and trust.

Built on the template scan (:mod:`malinv.estimation.scan`), a :class:`Search` proposes
starting points in stages, cheapest first:

- stage 0: trial spins around zero and the strongest line of the track's spectrum
  (and its aliases), on the burn window;
- stage 1: around the spectrum's other lines;
- stage 2: the whole spin range, on the full track, keeping the null field that the
  detection calibrates against (:mod:`malinv.estimation.detection`).

With the spin fixed, stage 0 is the full-track scan at that spin (with its field)
and the other stages are empty. An estimator moves to the next stage until its
estimate can be trusted (:meth:`Search.trusted`): it describes the track
(:mod:`malinv.estimation.goodness`) and leaves no wobble of another basin.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from .._special import chi2_sf
from ..dynamics.integrator import StepControl
from ..dynamics.missile import Missile
from ..dynamics.start import START_MODELS
from ..errors import ComputationError
from ..parameters import MAX_SPIN_REV_S, UNBALANCE
from . import goodness, lsq, scan
from .problem import TrackProblem
from .uncertainty import information_inverse, start_score

STAGES = (0, 1, 2)
TRUST_LINE_P = 0.01
WOBBLE_TRUST = 200.0
N_LOCAL = 3
COARSE_CONTROL = StepControl(h_max_s=0.02, max_turn_rad=0.6)  # about 1e-7 of the track
COARSE_TOLERANCES = {"xtol": 1e-6, "ftol": 1e-7, "max_iterations": 40}
LOCAL_COST_FACTOR = 2.0


class Search:
    """The staged search over one track problem (see the module docstring).

    Parameters
    ----------
    problem
        The track problem.
    missile
        The missile driving the model (its burn sets the scan's windows).
    sigma_d
        The camera noise estimated from the track's differences, m.
    spin_range
        (low, high) rev/s to search.
    stated_noise
        The camera noise the user stated, m, or None.
    length_m, length_unit
        The track's length unit, in metres and by name (for the verdicts' text).

    Attributes
    ----------
    ignitions
        Trial ignition times, s (one value when the ignition is known).
    ignition_free
        Whether the ignition time is free.
    fast_index
        The samples of the fast stages' scans.
    field, field_scanner, field_spins
        The null field of the stage-2 scan, the scanner that made it and its trial
        spins (rev/s); None before that scan.
    lower, upper
        Bounds of the free parameters.
    """

    def __init__(
        self,
        problem: TrackProblem,
        missile: Missile,
        sigma_d: float,
        spin_range: tuple[float, float],
        stated_noise: float | None = None,
        length_m: float = 1.0,
        length_unit: str = "m",
    ) -> None:
        self.problem = problem
        self.spin_range = spin_range
        self.stated_noise = stated_noise
        self.length_m, self.length_unit = length_m, length_unit
        self.lower, self.upper = problem.bounds(spin_range)
        t, n = problem.t, problem.n
        self.z = problem.data[:n] + 1j * problem.data[n:]
        self.ignition_free = "ignition_time" in problem.free
        self.ignitions = scan.ignition_grid(
            t, self.z, sigma_d, problem.values["ignition_time"], self.ignition_free
        )
        self.burn = missile.burn_s[1] - missile.burn_s[0]
        if self.ignition_free and problem.setup.ideal:  # the ignition may be anywhere
            window = np.arange(n)
        else:
            end = min(float(t[-1]), float(self.ignitions.max()) + self.burn + 0.25)
            window = np.flatnonzero(t <= end)
        self.fast_index = window[scan.subsample(len(window), scan.SCAN_SAMPLES)]
        self.field: scan.Field | None = None
        self.field_scanner: scan.Scanner | None = None
        self.field_spins: np.ndarray | None = None
        self._fast: scan.Scanner | None = None
        self._centres: list[float] = []
        # Each start model :meth:`choose_start` compared: its estimate (free parameters)
        # and its score (uncertainty.start_score), for the uncertainty of the choice.
        self.start_fits: dict[str, tuple[np.ndarray, float]] = {}
        # The scans fit the unbalance too (and detection profiles it) where it is free
        # and the ignition known (scan.Scanner.profiled).
        self.profiled = scan.unbalance_free(problem.free) and not (
            self.ignition_free and problem.setup.ideal
        )

    def scanner(self, index: np.ndarray, grid_cap: int, profiled: bool = True) -> scan.Scanner:
        """A template scanner over the samples ``index``; ``profiled``: with the
        unbalance fitted at each trial where :attr:`profiled`."""
        p = self.problem
        return scan.Scanner(
            p.setup, p.t[index], self.z[index], p.free, p.values, self.ignitions, self.burn,
            self.ignition_free, grid_cap, p.t0, profiled,
        )  # fmt: skip

    def burn_window(self) -> tuple[float, float]:
        """The track's time span where the thrust can act (s)."""
        start = float(self.ignitions.min())
        return (start, start + self.burn + 0.25 + float(np.ptp(self.ignitions)))

    def candidates(
        self, stage: int, count: int = scan.N_BASINS, refine: bool = True
    ) -> list[scan.Candidate]:
        """Starting points of ``stage`` (0, 1 or 2; see the module docstring), best
        first, one per basin of the spin, at most ``count``; each refined on finer
        spin grids when ``refine``. Empty when the stage has nothing to try."""
        p = self.problem
        if "spin" not in p.free:
            return self._full_scan(count) if stage == 0 else []
        if stage == 2:
            return self._full_scan(count, refine)
        if self._fast is None:
            # The fast path's scans are the balanced ones (cheap); the trust test sends
            # a track they do not describe to the whole range, where the unbalance is
            # profiled.
            self._fast = self.scanner(self.fast_index, scan.FAST_GRID, profiled=False)
            self._centres = self._fast.centres(MAX_SPIN_REV_S, self.burn_window())
        centres = self._centres[:2] if stage == 0 else self._centres[2:]
        spins = self._fast.window_spins(centres, self.spin_range)
        if len(spins) == 0:
            return []
        return self._fast.basins(self._fast.profile(spins), self.spin_range, count, refine)

    def _full_scan(self, count: int, refine: bool = True) -> list[scan.Candidate]:
        """The whole spin range (or the fixed spin) on the full track; keeps the field."""
        p = self.problem
        index = scan.subsample(p.n, scan.EXHAUSTIVE_SAMPLES)
        scanner = self.scanner(index, scan.EXHAUSTIVE_GRID)
        if "spin" in p.free:
            spins = scanner.spin_grid(*self.spin_range)
        else:
            spins = np.array([p.values["spin"]])
        found = scanner.profile(spins, field=True)
        self.field, self.field_scanner, self.field_spins = found.field, scanner, found.spins
        if "spin" in p.free:
            return scanner.basins(found, self.spin_range, count, refine)
        return [found.candidates[int(np.argmin(found.cost))]]

    def solve(
        self,
        loss: str = "linear",
        f_scale: float = 1.0,
        exhaustive: bool = False,
        stages: tuple[int, ...] = STAGES,
    ) -> tuple[lsq.Solution, goodness.Goodness, int]:
        """The global least-squares optimum: local fits from each of ``stages``'
        candidates in turn until the best can be trusted (the whole range, stage 2, is
        always taken); ``exhaustive`` goes to the whole range at once. Returns the
        solution, its goodness of fit and the local fits started.

        Raises
        ------
        ComputationError
            If no start gives a finite model track.
        """
        fits = LocalFits(self, loss, f_scale)
        sol = fit_ok = None
        for stage in STAGES[-1:] if exhaustive else stages:
            fits.run(self.candidates(stage))
            sol = fits.solution
            if sol is None:
                continue
            fit_ok = self.verdict(sol.residual, sol.x)
            if self.field is not None or self.trusted(sol.residual, fit_ok):
                break
        if sol is None:
            raise ComputationError("no starting point gave a finite model track")
        return sol, fit_ok, fits.n_starts

    def ensure_field(self) -> None:
        """Make the stage-2 scan's null field, if no stage has yet (the candidates are
        not needed: the detection and the confidence set are)."""
        if self.field is None:
            self._full_scan(1, refine=False)

    def ignition_window(self) -> tuple[float, float]:
        """The ignition times the scans actually tried (s): the field's, else the fast
        scans' (every delay on an ideal stand), else the trial grid."""
        scanner = self.field_scanner or self._fast
        times = scanner.ignition_times if scanner is not None else self.ignitions
        return float(np.min(times)), float(np.max(times))

    def verdict(
        self, residual: np.ndarray, x: np.ndarray, ignore: tuple[str, ...] = ()
    ) -> goodness.Goodness:
        """Goodness of fit of the residuals (m) at the free parameters ``x``; a bound
        reached by a parameter in ``ignore`` (one the data do not determine) is no
        failure."""
        p = self.problem
        dof = max(2 * p.n - len(p.free), 1)
        sigma = math.sqrt(float(residual @ residual) / dof)
        bounds = tuple(n for n in p.on_bound(x, self.lower, self.upper) if n not in ignore)
        return goodness.assess(
            p.t, residual, p.n, dof, sigma, self.stated_noise, bounds, self.length_m,
            self.length_unit,
        )  # fmt: skip

    def prewhitened_verdict(self, residual: np.ndarray) -> goodness.Goodness:
        """Goodness of fit of the residuals (m) with their AR(1) part taken out
        (:func:`goodness.prewhitened`): it passes when they are correlated camera noise,
        and fails as the raw residuals do when the model misses part of the motion (a
        smooth residual prewhitened is still correlated, a line still a line)."""
        p = self.problem
        white = goodness.prewhitened(residual, p.n)
        dof = max(2 * p.n - len(p.free), 1)
        sigma = math.sqrt(float(white @ white) / dof)
        return goodness.assess(p.t, white, p.n, dof, sigma, self.stated_noise, (),
                               self.length_m, self.length_unit)  # fmt: skip

    def trusted(self, residual: np.ndarray, verdict: goodness.Goodness) -> bool:
        """Whether an estimate (its ``residual``, m) can be taken for the global optimum.

        A fit in the wrong basin of the spin leaves the true spiral's wobble in the
        residual, where the periodic-residue test finds it once it holds about 50
        noise variances. So the estimate is trusted when it describes the track, its
        residual shows no line even at the loose ``TRUST_LINE_P``, and its own wobble
        (which a wrong basin would leave behind) holds at least ``WOBBLE_TRUST``
        noise variances. Residuals that fail only for being correlated are judged
        again prewhitened (:func:`goodness.prewhitened`): correlated camera noise
        (AR(1)) is no wrong basin.
        """
        if not verdict.ok and not verdict.on_bound and verdict.whiteness_p is not None:
            verdict = self.prewhitened_verdict(residual)
        if not verdict.ok or (verdict.line_p is not None and verdict.line_p < TRUST_LINE_P):
            return False
        p = self.problem
        n = p.n
        model = residual + p.data
        lo, hi = self.burn_window()
        inside = (p.t >= lo) & (p.t <= hi)
        z = model[:n][inside] + 1j * model[n:][inside]
        rss0, _ = p.null_rss()
        rss1 = float(residual @ residual)
        snr = (rss0 - rss1) / max(rss1 / max(2 * n - len(p.free), 1), 1e-300)
        return snr * scan.wobble_fraction(p.t[inside], z) >= WOBBLE_TRUST

    def choose_start(self, sol: lsq.Solution, loss: str, f_scale: float) -> lsq.Solution:
        """The estimate under the start model (:data:`~malinv.dynamics.start.START_MODELS`)
        the track makes most likely, and the problem's setup set to its start.

        ``sol`` is under the problem's start; each other start is polished from it at
        the scan's coarser accuracy (``COARSE_CONTROL``) and compared with ``sol`` at
        that accuracy by its marginal likelihood
        (:func:`~malinv.estimation.uncertainty.start_score`: the fit, and the posterior
        volume); a start that scores better is polished at full accuracy and kept if it
        still does. A balanced missile's starts coincide: ``sol`` is returned as it is.
        A start that does not exist at the estimate (no whirl near the pendulum
        resonance) is skipped. Each start compared is kept in :attr:`start_fits` (its
        estimate, the chosen one's at full accuracy, and its score)."""
        p = self.problem
        self.start_fits = {}
        if not p.unbalanced or not self._unbalance_significant(sol):
            return sol

        def polish(start: str, control: StepControl, x0: np.ndarray, **tolerances):
            trial = TrackProblem.sharing(p, control)
            trial.setup = replace(p.setup, start=start)
            try:
                return trial, lsq.solve(
                    trial.residual, trial.residual_and_jacobian, x0, self.lower, self.upper,
                    loss, f_scale, **tolerances,
                )  # fmt: skip
            except FloatingPointError:
                return trial, None
            finally:
                p.n_residual += trial.n_residual
                p.n_jacobian += trial.n_jacobian

        sigma = math.sqrt(float(sol.residual @ sol.residual) / max(2 * p.n - len(p.free), 1))
        here = TrackProblem.sharing(p, COARSE_CONTROL)
        r = here.residual(sol.x)
        p.n_residual += 1
        best_score = start_score(lsq.cost_of(r, loss, f_scale), sol.jacobian, sigma)
        best_start, best_x = p.setup.start, sol.x
        self.start_fits[best_start] = (sol.x, best_score)
        for start in START_MODELS:
            if start == p.setup.start:
                continue
            _, rough = polish(start, COARSE_CONTROL, sol.x, **COARSE_TOLERANCES)
            if rough is None:
                continue
            score = start_score(rough.cost, rough.jacobian, sigma)
            self.start_fits[start] = (rough.x, score)
            if score < best_score:
                best_score, best_start, best_x = score, start, rough.x
        if best_start == p.setup.start:
            return sol
        trial, polished = polish(best_start, p.control, best_x)
        if polished is None:
            return sol
        if start_score(polished.cost, polished.jacobian, sigma) >= start_score(
            sol.cost, sol.jacobian, sigma
        ):
            return sol
        self.start_fits[best_start] = (polished.x, best_score)
        p.setup = trial.setup
        return polished

    def _unbalance_significant(self, sol: lsq.Solution) -> bool:
        """Whether the estimate's unbalance is known and nonzero, or free and
        significant (:func:`unbalance_significant`): only then do the start models
        differ by more than the noise."""
        return unbalance_significant(self.problem, sol.x, sol.residual, sol.jacobian)

    def before_ignition(self, residual: np.ndarray, ignition_time: float) -> str | None:
        """A warning when the part of the track before the ignition (at least
        ``MIN_BEFORE`` samples) contradicts the start model of an unbalanced missile:
        its residuals (m) fail the goodness-of-fit tests there (the estimate chose the
        start that fits best, so every start fails). None when they pass, the missile
        is balanced or there is no such part."""
        p = self.problem
        before = np.flatnonzero(p.t < ignition_time)
        if not p.unbalanced or len(before) < MIN_BEFORE:
            return None
        part = np.concatenate([residual[before], residual[p.n + before]])
        sigma = math.sqrt(float(part @ part) / len(part))
        verdict = goodness.assess(
            p.t[before], part, len(before), len(part), sigma, self.stated_noise, (),
            self.length_m, self.length_unit,
        )  # fmt: skip
        if verdict.ok:
            return None
        return (
            f"before the ignition ({len(before)} samples) the track contradicts every start "
            f"model ({'; '.join(verdict.reasons)}): the stand did not leave the missile "
            "hanging straight, at its equilibrium or in its steady whirl; check the track's "
            "start and the ignition time."
        )


MIN_BEFORE = 50


def unbalance_significant(
    p: TrackProblem, x: np.ndarray, residual: np.ndarray, jacobian: np.ndarray
) -> bool:
    """Whether the unbalance at the free parameters ``x`` is known and nonzero, or free
    and significant: its Wald statistic (the free components together, which the data
    may determine only in combination) has a chi-square p-value below ``START_P``."""
    values = p.full(x)
    if any(values[n] != 0.0 for n in UNBALANCE if n not in p.free):
        return True
    index = [p.free.index(n) for n in UNBALANCE if n in p.free]
    if not index:
        return False
    dof = max(2 * p.n - len(p.free), 1)
    sigma2 = float(residual @ residual) / dof
    cov = information_inverse(jacobian)[np.ix_(index, index)] * sigma2
    u = np.asarray(x)[index]
    wald = float(u @ np.linalg.pinv(cov) @ u)
    return not math.isfinite(wald) or chi2_sf(wald, len(index)) < START_P


START_P = 1e-3


class LocalFits:
    """Local least-squares fits from a search's candidates; keeps the best solution."""

    def __init__(self, search: Search, loss: str, f_scale: float) -> None:
        self.problem = search.problem
        self.lower, self.upper = search.lower, search.upper
        self.loss, self.f_scale = loss, f_scale
        self.coarse = TrackProblem.sharing(self.problem, COARSE_CONTROL)
        self.solution: lsq.Solution | None = None
        self.n_starts = 0

    def _solve(self, problem: TrackProblem, x0: np.ndarray, **tolerances) -> lsq.Solution | None:
        try:
            return lsq.solve(
                problem.residual, problem.residual_and_jacobian, x0, self.lower, self.upper,
                self.loss, self.f_scale, **tolerances,
            )  # fmt: skip
        except FloatingPointError:
            return None

    def run(self, candidates: list[scan.Candidate]) -> None:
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
        if sol is not None and (self.solution is None or sol.cost < self.solution.cost):
            self.solution = sol
