"""Fit a simulated production lot of motors in a batch and plot the spread of alpha.

Run: ``python examples/fit_a_lot.py [FIGURE.png]`` (after ``pip install .``). It
simulates 24 test-stand logs (each motor with its own malalignment, thrust phase, spin
and a thrust within +-5% of nominal, a 1.5% load cell), fits them on 2 worker processes
with :func:`malinv.fit_many`, prints the lot's statistics and draws each motor's alpha
with its 95% interval against the truth: to ``FIGURE.png`` when given, else to
``examples/output/lot_alpha.png`` beside this script (never the caller's folder). Each
motor is judged against a 4 mrad spec, and the lot's page (``malinv lot``) is written
beside the figure, ``lot.html``.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

import malinv
from malinv.io.track import write_log
from malinv.lot import write_lot_report


def simulate_lot(folder: Path, n: int, seed: int = 7) -> tuple[list[Path], np.ndarray]:
    """n logs of a lot whose malalignments scatter about 2.5 mrad; the true alphas."""
    rng = np.random.default_rng(seed)
    paths, truth = [], []
    for i in range(n):
        alpha = abs(rng.normal(2.5e-3, 0.8e-3))
        phase, spin, scale = rng.uniform(-np.pi, np.pi), rng.uniform(4, 7), rng.uniform(0.95, 1.05)
        run = malinv.simulate("report-typical", alpha, phase, spin, thrust_scale=scale)
        log = run.to_track(0.02, rng, thrust_noise=0.015, metadata={"serial": f"M{i:03d}"})
        paths.append(write_log(folder / f"motor_{i:03d}.csv", log))
        truth.append(alpha)
    return paths, np.array(truth)


OUTPUT = Path(__file__).resolve().parent / "output"
SPEC = "4mrad"


def main(figure: str | None = None) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if figure is None:
        OUTPUT.mkdir(exist_ok=True)
        figure = str(OUTPUT / "lot_alpha.png")
    page = Path(figure).with_name("lot.html")
    with tempfile.TemporaryDirectory() as tmp:
        paths, truth = simulate_lot(Path(tmp), 24)
        result = malinv.fit_many(paths, workers=2, spec=SPEC)
        results = Path(tmp) / "results.csv"
        result.to_csv(results)
        lot = write_lot_report(results, page)
    records = result.to_records()
    alpha = np.array([r["alpha"] for r in records])
    se = np.array([r["alpha_stderr"] for r in records])
    z = (alpha - truth) / se
    print(f"{len(result.ok)} of {len(records)} motors fitted")
    print(f"lot alpha: mean {alpha.mean() * 1e3:.3f} mrad, sd {alpha.std(ddof=1) * 1e3:.3f} mrad")
    print(f"(estimate - truth) / stderr: mean {z.mean():+.2f}, sd {z.std(ddof=1):.2f}")

    fig = Figure(figsize=(11, 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    ax_spread, ax_error = fig.subplots(1, 2)
    bins = np.linspace(0.0, max(alpha.max(), truth.max()) * 1e3 * 1.05, 12)
    ax_spread.hist(alpha * 1e3, bins, color="C0", alpha=0.6, label="fitted")
    ax_spread.hist(truth * 1e3, bins, histtype="step", color="k", lw=1.2, label="truth")
    ax_spread.axvline(alpha.mean() * 1e3, color="C1", ls="--", label="lot mean (fitted)")
    ax_spread.set_xlabel("alpha [mrad]")
    ax_spread.set_ylabel("motors")
    ax_spread.set_title("The lot's spread of alpha")
    ax_spread.legend()
    k = np.arange(len(alpha))
    ax_error.errorbar(k, (alpha - truth) * 1e6, yerr=1.96 * se * 1e6, fmt="o", ms=4, capsize=3,
                      label="fit - truth, 95% interval")  # fmt: skip
    ax_error.axhline(0.0, color="k", lw=0.8, label="truth")
    ax_error.set_xlabel("motor")
    ax_error.set_ylabel("alpha error [urad]")
    ax_error.set_title("Each motor's error and its interval")
    ax_error.grid(True, alpha=0.3)
    ax_error.legend()
    fig.savefig(figure, dpi=110)
    print(f"figure: {figure}")
    counts = ", ".join(f"{c} {v}" for v, c in lot.counts.items())
    print(
        f"against the spec {SPEC}: {counts}; lot tolerance bound (95%/95%) "
        f"{lot.tolerance_upper * 1e3:.3f} mrad; page: {page}"
    )


if __name__ == "__main__":
    main(*sys.argv[1:])
