"""Cramér-Rao bound of alpha, phase and spin against the initial spin rate.

Run ``python benchmarks/crb_spin.py``. For the report's typical missile with
alpha = 3 mrad, phase 0, fitted over 0-1.2 s at 1 kHz with white noise of 0.02 in on
x and y, the bound ``sigma^2 (J^T J)^-1`` of the default free set (alpha, phase, spin)
is computed from the exact Jacobian of :func:`malinv.dynamics.simulation.nozzle_rows` for
initial spins 0-20 rev/s, in consistent units and in the report's arithmetic
(``Setup(missile, units="report")``). Beside it: the bound on alpha with phase and
spin known, ``sigma / |dxy/dalpha|``, which is the track's sensitivity to alpha, and
the largest nutation and nozzle excursion of the noise-free track.

The bound is a linearisation at the truth. A seeded Monte Carlo (``malinv.study``:
full default :func:`malinv.fit` on noisy tracks, 2 workers) checks it at a few spins, including
0 rev/s, where the missile swings furthest: plain and robust (1.4826 MAD) standard
deviations against the bound, and the number of fits that ended off the global minimum.
The tables are printed in markdown and the figure written to
``docs/figures/crb_vs_spin.png``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from malinv import study
from malinv.dynamics.missile import load_missile
from malinv.dynamics.simulation import Setup, default_times, nozzle_rows, sensitivity, simulate
from malinv.units import INCH_M

SEED = 20240612
MISSILE = "report-typical"
ALPHA = 3e-3
PHASE = 0.0
SIGMA_IN = 0.02
SPINS = np.round(np.arange(0.0, 20.0 + 1e-9, 0.1), 1)
TABLE_SPINS = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 7.5, 10.0, 12.5, 15.0, 17.5, 20.0)
UNIT_SYSTEMS = ("consistent", "report")
CHECK_SPINS = (0.0, 5.0, 15.0)
N_CHECK = 200
OFF_MINIMUM = 10.0
WORKERS = 2
NAMES = ("alpha", "phase", "spin")
UNIT = {"alpha": "rad", "phase": "rad", "spin": "rev/s"}
FIGURE = Path(__file__).resolve().parent.parent / "docs" / "figures" / "crb_vs_spin.png"


@dataclass(frozen=True)
class Bound:
    """The bound and the track at one spin in one unit system.

    Attributes
    ----------
    units, spin
        Model arithmetic and initial spin (rev/s).
    std
        CRB standard deviations of alpha (rad), phase (rad), spin (rev/s).
    alpha_only
        CRB std of alpha with phase and spin known, ``sigma / |dxy/dalpha|``, rad.
    correlation
        Correlation of alpha with (phase, spin) implied by the bound.
    theta_max
        Largest nutation over the track, rad.
    excursion
        Largest distance of the nozzle from the pivot's projection, in.
    """

    units: str
    spin: float
    std: tuple[float, float, float]
    alpha_only: float
    correlation: tuple[float, float]
    theta_max: float
    excursion: float


@cache
def _setup(units: str) -> Setup:
    return Setup(load_missile(MISSILE), units=units)


def bound(units: str, spin: float) -> Bound:
    """Cramér-Rao bound of (alpha, phase, spin) at alpha = ``ALPHA`` and ``spin`` rev/s."""
    t = default_times()
    values = {"alpha": ALPHA, "phase": PHASE, "spin": spin, "ignition_time": 0.0,
              "thrust_scale": 1.0}  # fmt: skip
    names = ("alpha", "phase", "spin")
    rows, integrated = nozzle_rows(_setup(units), values, t, names)
    cols = np.stack([sensitivity(rows, integrated, n, values) for n in names], axis=-1)
    jac = np.concatenate([cols[:, 0, :], cols[:, 1, :]])
    xy = rows[:, :2]
    sigma = SIGMA_IN * INCH_M
    cov = sigma**2 * np.linalg.inv(jac.T @ jac)
    std = np.sqrt(np.diag(cov))
    theta = simulate(MISSILE, ALPHA, PHASE, spin, t, units=units).theta
    return Bound(
        units=units,
        spin=float(spin),
        std=(float(std[0]), float(std[1]), float(std[2])),
        alpha_only=sigma / float(np.linalg.norm(jac[:, 0])),
        correlation=(
            float(cov[0, 1] / (std[0] * std[1])),
            float(cov[0, 2] / (std[0] * std[2])),
        ),
        theta_max=float(theta.max()),
        excursion=float(np.hypot(xy[:, 0], xy[:, 1]).max() / INCH_M),
    )


def monte_carlo() -> dict[tuple[str, float], np.ndarray]:
    """Errors of (alpha, phase, spin) over ``N_CHECK`` fits at each of ``CHECK_SPINS``:
    a call of :func:`malinv.study` per unit system (the same seed, so reproducible).

    Returns
    -------
    dict
        (units, spin) -> (N_CHECK, 3) estimate minus truth (phase wrapped to +-pi).
    """
    out = {}
    for u, units in enumerate(UNIT_SYSTEMS):
        result = study(MISSILE, spins=CHECK_SPINS, alpha=ALPHA, phase=PHASE, noise_in=SIGMA_IN,
                       runs=N_CHECK, seed=SEED + u, workers=WORKERS, units=units)  # fmt: skip
        for spin in CHECK_SPINS:
            out[units, spin] = result.errors[spin, "fit"]
    return out


def robust_std(errors: np.ndarray) -> np.ndarray:
    """1.4826 times the median absolute deviation, per column."""
    return 1.4826 * np.median(np.abs(errors - np.median(errors, axis=0)), axis=0)


def table(bounds: dict[str, list[Bound]]) -> list[str]:
    """Markdown table of the bound at ``TABLE_SPINS`` in both unit systems."""
    lines = [
        "| units | spin [rev/s] | CRB std alpha [rad] | alpha / std | alpha-only std [rad] "
        "| CRB std phase [rad] | CRB std spin [rev/s] | corr(alpha, phase) | corr(alpha, spin) "
        "| max nutation [rad] | max excursion [in] |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for units in UNIT_SYSTEMS:
        for b in bounds[units]:
            if b.spin not in TABLE_SPINS:
                continue
            lines.append(
                f"| {units} | {b.spin:g} | {b.std[0]:.3g} | {ALPHA / b.std[0]:.3g} "
                f"| {b.alpha_only:.3g} | {b.std[1]:.3g} | {b.std[2]:.3g} "
                f"| {b.correlation[0]:+.2f} | {b.correlation[1]:+.2f} | {b.theta_max:.3g} "
                f"| {b.excursion:.3g} |"
            )
    return lines


def verdict(bounds: dict[str, list[Bound]]) -> list[str]:
    """Where each bound is smallest, and how fast the alpha bound grows with spin."""
    lines = []
    for units in UNIT_SYSTEMS:
        rows = bounds[units]
        spins = np.array([b.spin for b in rows])
        std = np.array([b.std for b in rows])
        for j, name in enumerate(NAMES):
            k = int(np.argmin(std[:, j]))
            lines.append(
                f"- {units}: smallest CRB std of {name} at {spins[k]:g} rev/s "
                f"({std[k, j]:.3g} {UNIT[name]}); at 0 rev/s {std[0, j]:.3g}, "
                f"{std[0, j] / std[k, j]:.2f} times the smallest"
            )
        high = spins >= 5.0
        slope = np.polyfit(np.log(spins[high]), np.log(std[high, 0]), 1)[0]
        at5 = std[spins == 5.0, 0][0]
        lines.append(
            f"- {units}: CRB std of alpha at 5 rev/s is {at5 / std[0, 0]:.1f} times that at "
            f"0 rev/s; over 5-20 rev/s it grows as spin^{slope:.2f}"
        )
    return lines


def check_table(
    bounds: dict[str, list[Bound]], mc: dict[tuple[str, float], np.ndarray]
) -> list[str]:
    """Monte Carlo std (plain and robust) against the bound at ``CHECK_SPINS``.

    A fit counts as off the global minimum when its alpha or spin error exceeds
    ``OFF_MINIMUM`` CRB standard deviations.
    """
    lines = [
        "| units | spin [rev/s] | max excursion [in] | std alpha / CRB | std phase / CRB "
        "| std spin / CRB | robust std alpha / CRB | robust std phase / CRB "
        "| robust std spin / CRB | fits off the global minimum |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for units in UNIT_SYSTEMS:
        by_spin = {b.spin: b for b in bounds[units]}
        for spin in CHECK_SPINS:
            b, errors = by_spin[spin], mc[units, spin]
            crb = np.array(b.std)
            plain = " | ".join(f"{v:.3f}" for v in errors.std(axis=0, ddof=1) / crb)
            robust = " | ".join(f"{v:.3f}" for v in robust_std(errors) / crb)
            off = int(np.sum(np.any(np.abs(errors[:, [0, 2]]) > OFF_MINIMUM * crb[[0, 2]], axis=1)))
            lines.append(
                f"| {units} | {spin:g} | {b.excursion:.3g} | {plain} | {robust} "
                f"| {off} of {len(errors)} |"
            )
    return lines


def figure(
    bounds: dict[str, list[Bound]], mc: dict[tuple[str, float], np.ndarray], path: Path
) -> None:
    """Three panels (alpha, phase, spin): CRB std against spin, both unit systems.

    The Monte Carlo points are robust standard deviations (1.4826 MAD), so that fits
    off the global minimum (counted in the check table) do not hide the comparison.
    """
    fig, axes = plt.subplots(3, 1, figsize=(8.0, 10.5), sharex=True, layout="constrained")
    colours = {"consistent": "tab:blue", "report": "tab:orange"}
    labels = {"consistent": "consistent units", "report": "report units"}
    for j, (ax, name) in enumerate(zip(axes, NAMES, strict=True)):
        for units in UNIT_SYSTEMS:
            spins = [b.spin for b in bounds[units]]
            colour = colours[units]
            ax.semilogy(
                spins,
                [b.std[j] for b in bounds[units]],
                color=colour,
                lw=1.8,
                label=f"CRB, {labels[units]} (alpha, phase, spin free)",
            )
            if name == "alpha":
                ax.semilogy(
                    spins,
                    [b.alpha_only for b in bounds[units]],
                    color=colour,
                    lw=1.0,
                    ls="--",
                    label=f"CRB of alpha with phase, spin known, {labels[units]}",
                )
            ax.semilogy(
                CHECK_SPINS,
                [robust_std(mc[units, s])[j] for s in CHECK_SPINS],
                "o",
                color=colour,
                mfc="white",
                mew=1.5,
                ms=8,
                label=f"Monte Carlo robust std, {N_CHECK} fits, {labels[units]}",
            )
        ax.set_ylabel(f"std of {name} [{UNIT[name]}]")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_title(f"alpha (true value {ALPHA * 1e3:g} mrad)", fontsize=10)
    axes[1].set_title("thrust phase", fontsize=10)
    axes[2].set_title("initial spin", fontsize=10)
    axes[-1].set_xlabel("initial spin rate [rev/s]")
    axes[-1].set_xlim(-0.4, SPINS[-1] + 0.4)  # room for the markers at 0 rev/s
    handles, names = axes[0].get_legend_handles_labels()
    fig.legend(handles, names, loc="outside lower center", ncol=2, fontsize=8)
    fig.suptitle(
        f"Cramér-Rao bound against initial spin\n{MISSILE}, alpha = {ALPHA * 1e3:g} mrad, "
        f"white noise {SIGMA_IN} in on x and y, 0-1.2 s at 1 kHz",
        fontsize=11,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    """Compute the bounds, run the Monte Carlo check, print, draw."""
    bounds = {units: [bound(units, float(s)) for s in SPINS] for units in UNIT_SYSTEMS}
    mc = monte_carlo()
    n = len(default_times())
    print("# Cramér-Rao bound against initial spin")
    print(
        f"missile {MISSILE}, alpha {ALPHA} rad, phase {PHASE}, white noise {SIGMA_IN} in on x "
        f"and y, 0-1.2 s at 1 kHz ({n} samples); free alpha, phase, spin; CRB = "
        "sigma^2 (J^T J)^-1 from nozzle_rows' exact Jacobian; alpha-only std = sigma / "
        f"|dxy/dalpha|; spins 0-{SPINS[-1]:g} rev/s in steps of {SPINS[1]:g}"
    )
    print()
    print("\n".join(table(bounds)))
    print()
    print("\n".join(verdict(bounds)))
    print()
    print(
        f"Monte Carlo check of the linearisation (seed {SEED}, {N_CHECK} default fits per row, "
        f"std ratio standard error ~{1 / math.sqrt(2 * (N_CHECK - 1)):.3f}):"
    )
    print()
    print("\n".join(check_table(bounds, mc)))
    figure(bounds, mc, FIGURE)
    print()
    print(f"figure: {FIGURE}")


if __name__ == "__main__":
    main()
