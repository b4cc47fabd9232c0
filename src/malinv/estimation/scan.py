"""The template scan under the global search: starting points from the data alone.

Two exact symmetries of the axisymmetric missile hanging straight make a cheap
search possible: the thrust phase only turns the whole track about the vertical,
and a later ignition only delays it (the body has rolled ``2 pi spin t_ign`` by
then). So for a trial spin one simulation (a *template*, at a base alpha) gives the
best alpha and phase, and the offsets, by a complex linear least-squares fit, and
interpolation gives every ignition time. The templates of many trial spins come from
one compiled call.

The cost against spin is a comb: the thrust curve's events (ignition, burnout)
interfere, making basins about ``1 / burn`` rev/s wide, and within the right basin
the dip can be narrow (a tenth of that). The search therefore

1. scans spins on a grid of ``SPIN_STEP_BURNS / burn`` rev/s (a tenth of a basin),
   around zero and around the lines of the track's spectrum (the *fast* path), or
   over the whole spin range (the *exhaustive* path);
2. takes the best few basins (local minima of the sampled profile) and refines each
   on two finer local grids;
3. returns them as starting points (:mod:`malinv.estimation.search` stages the scans
   and judges the estimates).

The templates need only the accuracy of a scan (``SCAN_CONTROL``, about 1e-4 of
the track); the local fits use the full accuracy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..dynamics.integrator import StepControl
from ..dynamics.simulation import Setup, nozzle_tracks
from ..parameters import TWO_PI

SCAN_CONTROL = StepControl(h_max_s=0.05, max_turn_rad=1.5)
BASE_ALPHA_RAD = 1e-3
BASE_CG_OFFSET_M = 1e-4  # the unbalance templates' sizes: well inside the linear range
BASE_TILT_RAD = 1e-5
SPIN_STEP_BURNS = 0.1  # scan step, in units of 1 / (effective burn) rev/s
FAST_WINDOW_REV_S = 1.2
N_BASINS = 4
REFINE_POINTS = 7
SCAN_SAMPLES = 600
FAST_GRID = 1024
EXHAUSTIVE_GRID = 4096
EXHAUSTIVE_SAMPLES = 20000
CALIBRATION_SAMPLES = 400
IGNITION_STEP_S = 0.005
ONSET_LOOKBACK_S = 0.3
IGNITION_MARGIN_S = 1.0
TEMPLATE_BUDGET = 2_000_000  # template samples held at once


@dataclass(frozen=True)
class Candidate:
    """A starting point: its profile cost (m^2, on the scan's samples) and the full
    parameter values (SI)."""

    cost: float
    values: dict[str, float]


@dataclass(frozen=True)
class Field:
    """The null field of a scan: what detection needs from the templates.

    Attributes
    ----------
    projection
        (m, k) normalised projections of the data on each unit template, in noise
        sigmas times sigma (m): ``<z, d> / |z|`` (complex; with the phase fixed, the
        real part along ``exp(i phase)``).
    norm
        (m, k) template norms, m (at the base alpha).
    overlap_spin, overlap_ignition, overlap_diagonal
        Overlaps of neighbouring unit templates (see
        :func:`malinv.estimation.detection.metric_extent`).
    basis
        (m, r) coordinates of the unit templates (one ignition time) in an
        orthonormal basis of their span, from ``CALIBRATION_SAMPLES`` of the samples:
        the null field's covariance is ``basis basis^H`` (for the Monte Carlo
        calibration of :mod:`malinv.estimation.detection`), or None.
    null_cost
        With the unbalance profiled: (m, k) the cost (m^2) of the best fit with no
        malalignment (the unbalance and the offsets fitted) at each trial, or None.
    """

    projection: np.ndarray
    norm: np.ndarray
    overlap_spin: np.ndarray
    overlap_ignition: np.ndarray
    overlap_diagonal: np.ndarray
    basis: np.ndarray | None = None
    null_cost: np.ndarray | None = None


@dataclass(frozen=True)
class Scan:
    """The profile of a scan over trial spins (each at its best ignition time).

    Attributes
    ----------
    spins
        Trial spins, rev/s, increasing.
    cost
        Profile cost at each, m^2.
    candidates
        The starting point of each trial spin.
    field
        The null field (only when asked for).
    """

    spins: np.ndarray
    cost: np.ndarray
    candidates: list[Candidate]
    field: Field | None = None


def unbalance_free(free: list[str]) -> bool:
    return any(n in free for n in ("cg_offset_x", "cg_offset_y", "tilt_x", "tilt_y"))


def _free_mode(free: list[str]) -> tuple[bool, bool, bool]:
    return (
        "alpha" in free,
        "phase" in free,
        "offset_x" in free or "offset_y" in free,
    )


def _low_rank(rows: np.ndarray, tolerance: float = 1e-10) -> np.ndarray:
    """Coordinates (m, r) of unit vectors ``rows`` in an orthonormal basis of their
    span, dropping directions that hold less than ``tolerance`` of the energy.

    With more rows than columns the basis comes from the eigenvectors ``V`` of the
    small Gram matrix ``rows^H rows`` (coordinates ``rows V``), not from an SVD of the
    tall matrix: the same span, a rotation of the same coordinates (which the null
    field's Monte Carlo does not see), at a fraction of the cost."""
    if rows.shape[0] <= rows.shape[1]:
        u, s, _ = np.linalg.svd(rows, full_matrices=False)
        energy = np.cumsum(s**2) / max(float(np.sum(s**2)), 1e-300)
        r = int(np.searchsorted(energy, 1.0 - tolerance)) + 1
        return u[:, :r] * s[:r]
    values, vectors = np.linalg.eigh(np.conj(rows.T) @ rows)
    values, vectors = np.clip(values[::-1], 0.0, None), vectors[:, ::-1]
    energy = np.cumsum(values) / max(float(np.sum(values)), 1e-300)
    r = int(np.searchsorted(energy, 1.0 - tolerance)) + 1
    return rows @ vectors[:, :r]


def _spectrum(t: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The amplitude spectrum of a track's spiral: ``z = x + i y`` resampled uniformly,
    its drift (a degree-5 polynomial) removed, Hann-windowed and zero-padded; with
    the frequencies (rev/s, signed: the sense of rotation) and the sampling rate."""
    n = len(t)
    grid = np.linspace(t[0], t[-1], n)
    zi = np.interp(grid, t, z.real) + 1j * np.interp(grid, t, z.imag)
    dt = grid[1] - grid[0]
    basis = np.vander((grid - grid.mean()) / max(np.ptp(grid), 1e-300), 6)
    coef, *_ = np.linalg.lstsq(basis, zi, rcond=None)
    wobble = zi - basis @ coef
    n_fft = 1 << math.ceil(math.log2(8 * n))
    spectrum = np.abs(np.fft.fft(wobble * np.hanning(n), n_fft))
    freq = np.fft.fftfreq(n_fft, dt)
    spectrum[np.abs(freq) < 0.5] = 0.0
    return freq, spectrum, 1.0 / dt


def spectral_spins(t: np.ndarray, z: np.ndarray, max_spin: float, count: int = 3) -> list[float]:
    """Signed frequencies (rev/s) of the strongest lines of the track's spiral.

    The strongest lines between 0.5 rev/s and ``max_spin`` (or the Nyquist
    frequency) of the track's spectrum (:func:`_spectrum`). The sign tells the sense
    of rotation. Where the sampling is slower than twice ``max_spin``, each line's
    aliases inside the range are returned too.
    """
    if len(t) < 16:
        return []
    freq, spectrum, fs = _spectrum(t, z)
    peaks: list[float] = []
    for _ in range(count):
        k = int(np.argmax(spectrum))
        if spectrum[k] <= 0:
            break
        f = float(freq[k])
        spectrum[np.abs(freq - f) < 1.0] = 0.0
        for alias in range(-3, 4):
            s = f + alias * fs
            if abs(s) <= max_spin and s not in peaks:
                peaks.append(s)
    return peaks


def strongest_line(t: np.ndarray, z: np.ndarray) -> tuple[float, float]:
    """The strongest line of the track's spectrum (rev/s, signed) and its power over
    the spectrum's median power (about 1 for noise alone; a spiral's line stands
    hundreds of times above it)."""
    if len(t) < 16:
        return 0.0, 0.0
    freq, spectrum, _ = _spectrum(t, z)
    k = int(np.argmax(spectrum))
    floor = float(np.median(spectrum[spectrum > 0] ** 2)) if np.any(spectrum > 0) else 0.0
    return float(freq[k]), float(spectrum[k] ** 2) / max(floor, 1e-300)


def motion_onset(t: np.ndarray, z: np.ndarray, sigma: float) -> float | None:
    """Time (s) of the first clear motion of the nozzle away from its rest position,
    or None if it never clearly moves (8 sigma over a run of samples)."""
    n = len(t)
    rest = np.median(z[: max(5, n // 50)].real) + 1j * np.median(z[: max(5, n // 50)].imag)
    far = np.abs(z - rest) > 8.0 * max(sigma, 1e-300)
    run = max(3, n // 200)
    hits = np.convolve(far.astype(float), np.ones(run), "valid") >= run
    idx = np.flatnonzero(hits)
    return float(t[idx[0]]) if idx.size else None


@dataclass
class _Stats:
    """Inner products of the templates of a chunk of m spins at k ignition times with
    the data, under the sample weights (see :class:`Scanner`). With the field: the
    raw inner products of neighbouring templates (the first spin's with the previous
    chunk's last, when there is one)."""

    zd: np.ndarray  # (m, k) <z, d>
    zz: np.ndarray  # (m, k) <z, z>
    zs: np.ndarray  # (m, k) sum of w z
    spin: np.ndarray | None = None  # (m or m - 1, k) <z_j, z_j+1>
    ignition: np.ndarray | None = None  # (m, k - 1) <z_i, z_i+1>
    diagonal: np.ndarray | None = None  # (m or m - 1, k - 1) <z_j,i, z_j+1,i+1>
    carry: object = None  # templates the next chunk's first spin needs
    calibration: np.ndarray | None = None  # (m, n_cal) unit templates, subsampled
    dd: np.ndarray | None = None  # (m, k) <d, d> of the data with the unbalance profiled
    cd: np.ndarray | None = None  # (m, k, b) the unbalance basis' coefficients of the data
    cz: np.ndarray | None = None  # (m, k, b) ... and of the malalignment's template


class Scanner:
    """Profiles of the cost against trial spins (and ignition times) for one fit.

    With the ignition known, each trial spin's template is computed at the samples.
    With the ignition free on an ideal stand, the delay symmetry turns the profile
    over every ignition time into a cross-correlation: one template per spin (at
    ignition 0, on a uniform grid) is correlated with the data at every delay by FFT.
    Irregular samples and gaps enter as weights on that grid. (A stand with a CG
    offset breaks the symmetry: its templates are computed at each ignition of a
    coarse grid instead.)

    Parameters
    ----------
    setup
        The run.
    t_s, data
        Sample times (s) and the measured track ``x + i y`` (m) used by the scan.
    free
        The fit's free parameters.
    values
        All parameter values (SI): the fixed ones are used as they are.
    ignitions
        Trial ignition times, s, for the direct path (one value: the ignition is
        known, or the coarse grid of a non-ideal stand).
    burn_s
        The missile's burn duration, s.
    ignition_free
        Whether the ignition time is free (on an ideal stand: every delay is tried).
    grid_cap
        Most points of the uniform grid of the delay scan.
    t0_s
        Time of the start state (the track's first sample), s.
    profile_unbalance
        With the unbalance free and the ignition known, fit the unbalance at each trial
        too (:meth:`_profiled`); else the unbalance stays at the missile's values.
    """

    def __init__(
        self,
        setup: Setup,
        t_s: np.ndarray,
        data: np.ndarray,
        free: list[str],
        values: dict[str, float],
        ignitions: np.ndarray,
        burn_s: float,
        ignition_free: bool = False,
        grid_cap: int = 4096,
        t0_s: float = 0.0,
        profile_unbalance: bool = True,
    ) -> None:
        self.setup = setup
        self.t0 = float(t0_s)
        self.t = t_s
        self.free = free
        self.values = dict(values)
        self.alpha_free, self.phase_free, self.offset_free = _free_mode(free)
        self.base_alpha = BASE_ALPHA_RAD if self.alpha_free else self.values["alpha"]
        if not self.offset_free:
            data = data - (self.values["offset_x"] + 1j * self.values["offset_y"])
        self.data = data
        self.delay = ignition_free and setup.ideal
        # With the unbalance free and the ignition known, each trial's profile fits the
        # unbalance too: its templates are projected out of the malalignment's.
        self.profiled = profile_unbalance and unbalance_free(free) and not self.delay
        if self.delay:
            self._grid(grid_cap)
            start = float(self.ignition_times[0])
        else:
            self.ignition_times = np.asarray(ignitions, float)
            start = float(self.ignition_times.min())
            self.weights = np.ones(len(t_s))
        span = float(t_s[-1] - max(float(t_s[0]), start))
        self.effective_burn = max(min(span, burn_s + 0.2), 0.05)
        self.step = SPIN_STEP_BURNS / self.effective_burn
        w = self.weights
        self.dd = float(np.sum(np.abs(data) ** 2))
        self.d_sum = complex(np.sum(data))
        self.w_sum = float(w.sum())

    def _grid(self, cap: int) -> None:
        """The uniform grid of the delay scan: sums of the data per cell, weights."""
        t = self.t
        dt = float(np.median(np.diff(t))) if len(t) > 1 else 1e-3
        span = float(t[-1] - t[0])
        dt = max(dt, span / max(cap // 2 - 1, 1))
        n = round(span / dt) + 1
        cell = np.clip(np.round((t - t[0]) / dt).astype(int), 0, n - 1)
        self.grid_dt = dt
        self.cell_weight = np.bincount(cell, minlength=n).astype(float)
        self.cell_data = np.bincount(cell, self.data.real, n) + 1j * np.bincount(
            cell, self.data.imag, n
        )
        before = math.ceil(IGNITION_MARGIN_S / dt)
        tail = max(3, n // 20)
        self.shifts = np.arange(-before, n - tail)
        self.ignition_times = float(t[0]) + self.shifts * dt
        self.template_len = n + before
        self.fft_len = 1 << math.ceil(math.log2(n + self.template_len))
        self.weights = self.cell_weight
        self._fw = np.fft.fft(self.cell_weight, self.fft_len)
        self._fa = np.fft.fft(self.cell_data, self.fft_len)

    def _params(self, spins: np.ndarray, ignition: float) -> np.ndarray:
        p = np.zeros((len(spins), 5))
        p[:, 0] = self.base_alpha
        p[:, 2] = spins
        p[:, 3] = ignition
        p[:, 4] = self.values["thrust_scale"]
        return p

    def _direct(self, spins: np.ndarray, unbalance: np.ndarray | None = None) -> np.ndarray:
        """Templates (m, k, n) at the samples, one per trial ignition; with
        ``unbalance`` (4,), the template of that unbalance alone (no malalignment)."""
        out = []
        for t_ign in self.ignition_times:
            params = self._params(spins, t_ign)
            if unbalance is not None:
                params[:, 0] = 0.0
                params = np.hstack([params, np.tile(unbalance, (len(spins), 1))])
            xy = nozzle_tracks(self.setup, params, self.t, SCAN_CONTROL, self.t0)
            out.append(xy[..., 0] + 1j * xy[..., 1])
        return np.stack(out, axis=1)

    def _profiled(self, z: np.ndarray, spins: np.ndarray):
        """The malalignment's templates ``z`` (m, k, n) projected orthogonally to the
        templates of the free unbalance (the CG offset's and the tilt's, each with a
        complex gain by the rotational symmetry) and to the offsets when free; with
        ``<d, d>`` of the data so projected at each trial (the cost of no
        malalignment), and the basis' coefficients of the data and of ``z``."""
        known = self.setup.unbalance()
        columns = []
        for kind, base in (
            (("cg_offset_x", "cg_offset_y"), (BASE_CG_OFFSET_M, 0.0, 0.0, 0.0)),
            (("tilt_x", "tilt_y"), (0.0, 0.0, BASE_TILT_RAD, 0.0)),
        ):
            if any(n in self.free for n in kind):
                columns.append(self._direct(spins, known + np.array(base)))
        if np.any(known):  # the known unbalance's own track is part of every model
            rest = self._direct(spins, known)
            columns = [c - rest for c in columns]
        if self.offset_free:
            columns.append(np.ones_like(z))
        basis = np.stack(columns, axis=-1)  # (m, k, n, b)
        gram = np.einsum("mkni,mknj->mkij", np.conj(basis), basis)
        inverse = np.linalg.pinv(gram, hermitian=True)
        cz = (inverse @ np.einsum("mkni,mkn->mki", np.conj(basis), z)[..., None])[..., 0]
        z_perp = z - np.einsum("mkni,mki->mkn", basis, cz)
        bd = np.einsum("mkni,n->mki", np.conj(basis), self.data)
        cd = (inverse @ bd[..., None])[..., 0]
        explained = np.einsum("mki,mki->mk", np.conj(bd), cd).real
        return z_perp, np.maximum(self.dd - explained, 0.0), cd, cz

    def _chunk(self) -> int:
        per = self.fft_len * 8 if self.delay else len(self.t) * len(self.ignition_times)
        if self.profiled:  # three templates and their projections per trial
            per *= 8
        return max(1, TEMPLATE_BUDGET // max(1, per))

    def _stats_direct(self, spins: np.ndarray, field: bool, carry) -> _Stats:
        z = self._direct(spins)  # (m, k, n)
        dd = cd = cz = None
        if self.profiled:
            z, dd, cd, cz = self._profiled(z, spins)
        zd = np.conj(z) @ self.data
        zz = np.einsum("mkn,mkn->mk", z.real, z.real) + np.einsum("mkn,mkn->mk", z.imag, z.imag)
        stats = _Stats(zd, zz, z.sum(axis=2), dd=dd, cd=cd, cz=cz)
        if field:

            def inner(a: np.ndarray, b: np.ndarray) -> np.ndarray:
                return np.einsum("...n,...n->...", np.conj(a), b)

            rows = z if carry is None else np.concatenate([carry[None], z])
            stats.spin = inner(rows[:-1], rows[1:])
            stats.ignition = inner(z[:, :-1], z[:, 1:])
            stats.diagonal = inner(rows[:-1, :-1], rows[1:, 1:])
            stats.carry = z[-1]
            if z.shape[1] == 1:
                cal = z[:, 0, subsample(z.shape[2], CALIBRATION_SAMPLES)]
                if self.offset_free and not self.profiled:
                    cal = cal - cal.mean(axis=1, keepdims=True)
                norm = np.linalg.norm(cal, axis=1, keepdims=True)
                stats.calibration = cal / np.maximum(norm, 1e-300)
        return stats

    def _stats_delay(self, spins: np.ndarray, field: bool, carry) -> _Stats:
        """Every delay at once by FFT cross-correlation (see the class docstring)."""
        size = self.fft_len
        grid = np.arange(self.template_len) * self.grid_dt
        xy = nozzle_tracks(self.setup, self._params(spins, 0.0), grid, SCAN_CONTROL)
        b = xy[..., 0] + 1j * xy[..., 1]  # (m, K): ignition 0
        idx = self.shifts % size
        times = self.ignition_times[None, :] - self.t0  # the body's roll since the start

        def xcorr(f_signal: np.ndarray, seq: np.ndarray) -> np.ndarray:
            """sum_k signal[k + shift] seq[k] at every shift."""
            f_seq = np.fft.fft(np.conj(seq), size, axis=-1)
            return np.fft.ifft(f_signal * np.conj(f_seq), axis=-1)[..., idx]

        rot = np.exp(1j * TWO_PI * spins[:, None] * times)
        stats = _Stats(
            zd=np.conj(rot) * xcorr(self._fa, np.conj(b)),
            zz=xcorr(self._fw, np.abs(b) ** 2).real,
            zs=rot * xcorr(self._fw, b),
        )
        if field:
            step_rot = np.exp(1j * TWO_PI * spins * self.grid_dt)[:, None]
            lag = np.zeros_like(b)
            lag[:, 1:] = np.conj(b[:, 1:]) * b[:, :-1]
            stats.ignition = (step_rot * xcorr(self._fw, lag))[:, :-1]
            if carry is None:
                prev_b, prev_s, nxt_b, nxt_s = b[:-1], spins[:-1], b[1:], spins[1:]
            else:
                prev_b = np.concatenate([carry[0][None], b[:-1]])
                prev_s = np.concatenate([[carry[1]], spins[:-1]])
                nxt_b, nxt_s = b, spins
            d_rot = np.exp(1j * TWO_PI * (nxt_s - prev_s)[:, None] * times)
            stats.spin = d_rot * xcorr(self._fw, np.conj(prev_b) * nxt_b)
            diag = np.zeros_like(nxt_b)
            diag[:, 1:] = np.conj(prev_b[:, 1:]) * nxt_b[:, :-1]
            nxt_rot = np.exp(1j * TWO_PI * nxt_s * self.grid_dt)[:, None]
            stats.diagonal = (d_rot * nxt_rot * xcorr(self._fw, diag))[:, :-1]
            stats.carry = (b[-1], spins[-1])
        return stats

    def profile(self, spins: np.ndarray, field: bool = False) -> Scan:
        """Best alpha, phase, offsets and ignition time at each trial spin; with
        ``field``, also the null field's pieces (:class:`Field`)."""
        spins = np.unique(np.asarray(spins, float))
        costs = np.empty(len(spins))
        cands: list[Candidate] = []
        pieces: dict[str, list[np.ndarray]] = {
            "projection": [], "norm": [], "spin": [], "ignition": [], "diagonal": []
        }  # fmt: skip
        carry = previous = None
        chunk = self._chunk()
        for lo in range(0, len(spins), chunk):
            part = spins[lo : lo + chunk]
            stats = (self._stats_delay if self.delay else self._stats_direct)(part, field, carry)
            cost, gain, offset, proj, norm = self._gains(stats)
            best = np.argmin(cost, axis=1)
            for j, spin in enumerate(part):
                k = best[j]
                cand = self._candidate(spin, k, gain[j, k], offset[j, k])
                if stats.cd is not None:
                    self._unbalance_values(
                        cand.values, stats.cd[j, k] - gain[j, k] * stats.cz[j, k]
                    )
                cands.append(Candidate(float(cost[j, k]), cand.values))
                costs[lo + j] = cost[j, k]
            if field:
                if stats.dd is not None:
                    pieces.setdefault("null_cost", []).append(stats.dd)
                self._field_pieces(stats, proj, norm, previous, pieces)
                previous = (stats.zs[-1], norm[-1])
                if stats.calibration is not None:
                    pieces.setdefault("calibration", []).append(stats.calibration)
            carry = stats.carry
        found = None
        if field:

            def cat(key: str) -> np.ndarray:
                return np.concatenate(pieces[key]) if pieces[key] else np.zeros((0, 0))

            found = Field(
                cat("projection"), cat("norm"), cat("spin"), cat("ignition"), cat("diagonal"),
                _low_rank(cat("calibration")) if "calibration" in pieces else None,
                cat("null_cost") if "null_cost" in pieces else None,
            )  # fmt: skip
        return Scan(spins, costs, cands, found)

    def _centred(self, inner: np.ndarray, sum_a: np.ndarray, sum_b: np.ndarray) -> np.ndarray:
        if not self.offset_free or self.profiled:  # profiled: the offsets are projected out
            return inner
        return inner - np.conj(sum_a) * sum_b / self.w_sum

    def _gains(self, st: _Stats):
        """Cost, gain, offset, normalised projection and norm at every (spin, ignition)."""
        zd = self._centred(st.zd, st.zs, np.full_like(st.zs, self.d_sum))
        zz = np.maximum(self._centred(st.zz, st.zs, st.zs).real, 1e-300)
        dd = self.dd - (abs(self.d_sum) ** 2 / self.w_sum if self.offset_free else 0.0)
        if st.dd is not None:
            dd = st.dd
        u = np.exp(1j * self.values["phase"])
        if self.alpha_free and self.phase_free:
            gain = zd / zz
            cost = dd - np.abs(zd) ** 2 / zz
        elif self.alpha_free:
            proj = (np.conj(u) * zd).real
            gain = u * proj / zz
            cost = dd - proj**2 / zz
        elif self.phase_free:
            gain = np.exp(1j * np.angle(zd))
            cost = dd - 2.0 * np.abs(zd) + zz
        else:
            gain = np.full(zd.shape, u)
            cost = dd - 2.0 * (np.conj(u) * zd).real + zz
        if self.offset_free and not self.profiled:
            offset = (self.d_sum - gain * st.zs) / self.w_sum
        else:
            offset = np.zeros(zd.shape, complex)
        norm = np.sqrt(zz)
        projection = zd / norm if self.phase_free else (np.conj(u) * zd).real / norm
        return np.maximum(cost, 0.0), gain, offset, projection, norm

    def _candidate(self, spin: float, k: int, g: complex, off: complex) -> Candidate:
        values = dict(self.values, spin=float(spin), ignition_time=float(self.ignition_times[k]))
        if self.alpha_free:
            if self.phase_free:
                values["alpha"] = abs(g) * self.base_alpha
            else:
                values["alpha"] = (g * np.exp(-1j * self.values["phase"])).real * self.base_alpha
        if self.phase_free:
            values["phase"] = float(np.angle(g))
        if self.offset_free:
            values.update(offset_x=float(off.real), offset_y=float(off.imag))
        return Candidate(0.0, values)

    def _unbalance_values(self, values: dict[str, float], coef: np.ndarray) -> None:
        """The free unbalance and offsets of a profiled trial from the coefficients of
        its basis (:meth:`_profiled`): a complex gain on each kind's template."""
        known = self.setup.unbalance()
        i = 0
        for (x, y), base, (kx, ky) in (
            (("cg_offset_x", "cg_offset_y"), BASE_CG_OFFSET_M, known[:2]),
            (("tilt_x", "tilt_y"), BASE_TILT_RAD, known[2:]),
        ):
            if x in self.free or y in self.free:
                g = complex(coef[i]) * base
                if x in self.free:
                    values[x] = float(kx + g.real)
                if y in self.free:
                    values[y] = float(ky + g.imag)
                i += 1
        if self.offset_free:
            values.update(offset_x=float(coef[i].real), offset_y=float(coef[i].imag))

    def _field_pieces(self, st: _Stats, proj, norm, previous, pieces) -> None:
        """Normalised overlaps of neighbouring templates: ``|<a, b>|``, or ``Re <a, b>``
        with the phase fixed (the field is then real)."""
        value = np.abs if self.phase_free else np.real
        pieces["projection"].append(proj)
        pieces["norm"].append(norm)
        zs, nm = st.zs, norm
        if previous is not None:
            zs = np.concatenate([previous[0][None], zs])
            nm = np.concatenate([previous[1][None], nm])

        def normalised(inner, sa, sb, na, nb):
            return value(self._centred(inner, sa, sb) / (na * nb))

        if len(zs) > 1:
            pieces["spin"].append(normalised(st.spin, zs[:-1], zs[1:], nm[:-1], nm[1:]))
            if zs.shape[1] > 1:
                pieces["diagonal"].append(
                    normalised(st.diagonal, zs[:-1, :-1], zs[1:, 1:], nm[:-1, :-1], nm[1:, 1:])
                )
        sz = st.zs
        pieces["ignition"].append(
            normalised(st.ignition, sz[:, :-1], sz[:, 1:], norm[:, :-1], norm[:, 1:])
        )

    def basins(
        self,
        scan: Scan,
        spin_range: tuple[float, float],
        count: int = N_BASINS,
        refine: bool = True,
    ) -> list[Candidate]:
        """The best ``count`` local minima of a profile, each refined on two finer grids
        (inside ``spin_range``) when ``refine``."""
        c = scan.cost
        idx = [
            i
            for i in range(len(c))
            if (i == 0 or c[i] <= c[i - 1]) and (i == len(c) - 1 or c[i] <= c[i + 1])
        ]
        idx.sort(key=lambda i: c[i])
        best = [scan.candidates[i] for i in idx[:count]]
        if not best or not refine:
            return best
        step = float(np.min(np.diff(scan.spins))) if len(scan.spins) > 1 else self.step
        for width in (step, step / 4.0):
            offsets = np.linspace(-width, width, REFINE_POINTS)
            trial = np.clip(
                np.array([b.values["spin"] for b in best])[:, None] + offsets, *spin_range
            )
            refined = self.profile(trial.ravel())
            lookup = dict(zip(refined.spins.tolist(), refined.candidates, strict=True))
            best = [
                min([b, *(lookup[v] for v in row.tolist() if v in lookup)], key=lambda c: c.cost)
                for b, row in zip(best, trial, strict=True)
            ]
        return sorted(best, key=lambda cand: cand.cost)

    def spin_grid(self, lo: float, hi: float) -> np.ndarray:
        """Trial spins from ``lo`` to ``hi`` (rev/s) at the scan step."""
        n = max(1, math.ceil((hi - lo) / self.step))
        return np.linspace(lo, hi, n + 1)

    def centres(self, max_spin: float, window: tuple[float, float]) -> list[float]:
        """Zero and the lines of the spectrum of the track within ``window`` (s: the
        burn and a little after), strongest first: where the fast path looks."""
        inside = (self.t >= window[0]) & (self.t <= window[1])
        return [0.0, *spectral_spins(self.t[inside], self.data[inside], max_spin)]

    def window_spins(self, centres: list[float], spin_range: tuple[float, float]) -> np.ndarray:
        """Trial spins within ``FAST_WINDOW_REV_S`` of the ``centres``, inside the range."""
        lo, hi = spin_range
        out = []
        for c in centres:
            a, b = max(lo, c - FAST_WINDOW_REV_S), min(hi, c + FAST_WINDOW_REV_S)
            if a <= b:
                out.append(self.spin_grid(a, b))
        return np.unique(np.concatenate(out)) if out else np.zeros(0)


def wobble_fraction(t: np.ndarray, z: np.ndarray) -> float:
    """The share of a (model) track's energy about its mean that is wobble: what is
    left after its drift, a degree-5 polynomial in time, is removed."""
    if len(t) < 8:
        return 0.0
    basis = np.vander((t - t.mean()) / max(float(np.ptp(t)), 1e-300), 6)
    coef, *_ = np.linalg.lstsq(basis, z, rcond=None)
    wobble = z - basis @ coef
    centred = z - z.mean()
    return float(np.vdot(wobble, wobble).real / max(np.vdot(centred, centred).real, 1e-300))


def ignition_grid(
    t: np.ndarray, z: np.ndarray, sigma: float, known: float | None, free: bool
) -> np.ndarray:
    """Trial ignition times (s): the known one, or a window before the first clear
    motion (the whole track when it never clearly moves)."""
    if not free:
        return np.array([float(known or 0.0)])
    onset = motion_onset(t, z, sigma)
    if onset is None:
        lo, hi = float(t[0]), float(t[-1]) - 0.05 * float(np.ptp(t))
    else:
        lo, hi = max(float(t[0]) - 0.05, onset - ONSET_LOOKBACK_S), onset
    n = max(1, math.ceil((hi - lo) / IGNITION_STEP_S))
    return np.linspace(lo, hi, n + 1)


def subsample(n: int, target: int) -> np.ndarray:
    """Indices of every k-th of ``n`` samples, at most about ``target`` of them."""
    step = max(1, math.ceil(n / target))
    return np.arange(0, n, step)
