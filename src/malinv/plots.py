"""Figures of fit results (matplotlib, Agg backend, written atomically)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .fileio import atomic_write


def plot_fit(result, path: str | Path) -> Path:
    """Measured and fitted nozzle tracks in XY, and the residuals against time.

    Parameters
    ----------
    result
        A :class:`~malinv.result.FitResult`.
    path
        Output figure, written atomically; PNG, PDF or SVG by its extension.
    """
    fmt = Path(path).suffix.lower().lstrip(".") or "png"
    return atomic_write(path, fit_figure_writer(result, fmt))


def fit_figure_writer(result, fmt: str = "png"):
    """A function that saves the fit figure (in ``fmt``: png, pdf or svg) to the path
    it is given."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    r = result
    u = r.length_unit
    fig = Figure(figsize=(11, 4.8), layout="constrained")
    FigureCanvasAgg(fig)
    ax_xy, ax_res = fig.subplots(1, 2, width_ratios=[1.0, 1.3])
    ax_xy.plot(r.x, r.y, ".", ms=2, color="0.55", label="measured")
    ax_xy.plot(r.x_fit, r.y_fit, "-", lw=1.2, color="C0", label="fitted model")
    pivot = (r.parameters["offset_x"].value, r.parameters["offset_y"].value)
    ax_xy.plot(*pivot, "k+", ms=10, label="pivot (below the ball joint)")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.set_xlabel(f"X [{u}]")
    ax_xy.set_ylabel(f"Y [{u}]")
    ax_xy.set_title("Nozzle track")
    ax_xy.grid(True, alpha=0.3)
    ax_xy.legend(loc="best", fontsize=8)

    ax_res.plot(r.t, r.residual_x, lw=0.7, color="C1", label="x residual")
    ax_res.plot(r.t, r.residual_y, lw=0.7, color="C2", label="y residual", alpha=0.8)
    band = 2 * r.noise_sigma
    ax_res.axhspan(-band, band, color="0.85", zorder=0, label=f"+/- 2 sigma ({band:.3g} {u})")
    ax_res.set_xlabel("t [s]")
    ax_res.set_ylabel(f"measured - fitted [{u}]")
    ax_res.set_title("Residuals")
    ax_res.grid(True, alpha=0.3)
    ax_res.legend(loc="upper left", fontsize=8)
    alpha = r.parameters["alpha"]
    spin = r.parameters["spin"]
    text = f"alpha = {alpha.value * 1e3:.4g} mrad, spin = {spin.value:.4g} rev/s"
    fig.suptitle(f"malinv fit: {Path(r.source).name if r.source else 'track'} ({text})")
    lim = np.nanmax(np.abs(np.concatenate([r.residual_x, r.residual_y, [band]])))
    ax_res.set_ylim(-1.15 * lim, 1.15 * lim)
    return lambda tmp: fig.savefig(tmp, format=fmt, dpi=110)
