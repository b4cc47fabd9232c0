"""Figures of results (matplotlib, Agg backend, written atomically).

Each ``*_figure`` function draws a result as a :class:`matplotlib.figure.Figure`
(no pyplot, no display); :func:`save_figure` writes one atomically, and
:func:`figure_writer` gives the function that :func:`malinv.io.fileio.write_all`
calls, so that a figure is written with a command's other outputs, all or none.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..io.fileio import atomic_write

DPI = 110


def figure_writer(figure, fmt: str = "png") -> Callable[[Path], None]:
    """A function that saves ``figure`` (in ``fmt``: png, pdf or svg) to the path it
    is given."""
    return lambda tmp: figure.savefig(tmp, format=fmt, dpi=DPI)


def save_figure(figure, path: str | Path) -> Path:
    """Write ``figure`` to ``path`` atomically; PNG, PDF or SVG by its extension."""
    fmt = Path(path).suffix.lower().lstrip(".") or "png"
    return atomic_write(path, figure_writer(figure, fmt))


def _figure(**kwargs):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(layout="constrained", **kwargs)
    FigureCanvasAgg(fig)
    return fig


def _track_panels(r, ax_xy, ax_res, model: str) -> None:
    """The measured track and the model at the estimate in XY (with the pivot), and
    the residuals against time with the +/- 2 sigma band of the noise."""
    u = r.length_unit
    ax_xy.plot(r.x, r.y, ".", ms=2, color="0.55", label="measured")
    ax_xy.plot(r.x_fit, r.y_fit, "-", lw=1.2, color="C0", label=model)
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
    ax_res.set_ylabel(f"measured - {model} [{u}]")
    ax_res.set_title("Residuals")
    ax_res.grid(True, alpha=0.3)
    ax_res.legend(loc="upper left", fontsize=8)
    lim = np.nanmax(np.abs(np.concatenate([r.residual_x, r.residual_y, [band]])))
    ax_res.set_ylim(-1.15 * lim, 1.15 * lim)


def fit_figure(result):
    """The fit: measured and fitted nozzle tracks in XY, and the residuals against
    time.

    Parameters
    ----------
    result
        A :class:`~malinv.estimation.result.FitResult`.

    Returns
    -------
    matplotlib.figure.Figure
    """
    r = result
    fig = _figure(figsize=(11, 4.8))
    ax_xy, ax_res = fig.subplots(1, 2, width_ratios=[1.0, 1.3])
    _track_panels(r, ax_xy, ax_res, "fitted model")
    fig.suptitle(
        f"malinv fit: {Path(r.source).name if r.source else 'track'} ({_headline(r)})",
        color="black" if r.measurement else "darkred",
    )
    return fig


def _headline(r) -> str:
    """What a figure's title says of a result: alpha (or its upper limit) and spin,
    flagged when the spin is ambiguous or the values are not a measurement."""
    alpha, spin, det = r.parameters["alpha"], r.parameters["spin"], r.detection
    if det is not None and not det.detected and det.alpha_upper95:
        text = f"no malalignment detected: alpha < {det.alpha_upper95 * 1e3:.3g} mrad"
    else:
        text = f"alpha = {alpha.value * 1e3:.4g} mrad, spin = {spin.value:.4g} rev/s"
        if r.spin_candidates:
            text += f", spin AMBIGUOUS ({len(r.spin_candidates)} candidates)"
    return text if r.measurement else f"NOT A MEASUREMENT: {text}"


_AXIS = {
    "alpha": (1e3, "alpha [mrad]"),
    "phase": (1.0, "phase [rad]"),
    "spin": (1.0, "spin [rev/s]"),
    "ignition_time": (1.0, "ignition time [s]"),
    "thrust_scale": (1.0, "thrust scale [1]"),
}


def filter_figure(result):
    """The filter, from its own result: the measured track and the model at the
    filter's final estimate (XY, and the residuals against time); each free parameter
    against time, the final pass's estimate with its +/- 2 sigma band, the first pass
    and the final estimate; and the innovations with their predicted +/- 2 sigma
    bounds.

    Parameters
    ----------
    result
        A :class:`~malinv.estimation.filtering.FilterResult`.

    Returns
    -------
    matplotlib.figure.Figure
    """
    r = result
    h = r.history
    u = r.length_unit
    names = list(h.values)
    rows = [["xy", "residual"], *([[n, n] for n in names]), ["X", "X"], ["Y", "Y"]]
    fig = _figure(figsize=(11, 1.9 * (len(rows) - 1) + 4.4 + 0.6))
    axes = fig.subplot_mosaic(rows, height_ratios=[2.3] + [1.0] * (len(rows) - 1))
    _track_panels(r, axes["xy"], axes["residual"], "final estimate")
    series = [axes[n] for n in [*names, "X", "Y"]]
    for ax in series[1:]:
        ax.sharex(series[0])
    for name in names:
        ax = axes[name]
        factor, label = _AXIS.get(name, (1.0, f"{name} [{u}]"))
        v, sd = h.values[name] * factor, h.sd[name] * factor
        ax.fill_between(h.t, v - 2 * sd, v + 2 * sd, color="C0", alpha=0.25, lw=0,
                        label="filter +/- 2 sigma")  # fmt: skip
        ax.plot(h.t, v, color="C0", lw=1.0, label="filter estimate")
        if r.first_pass is not None:
            g = r.first_pass
            ax.plot(g.t, g.values[name] * factor, color="C3", lw=0.8, ls=":",
                    label="first pass (from the scan's start)")  # fmt: skip
        final = r.parameters[name]
        ax.axhline(final.value * factor, color="k", ls="--", lw=1.0,
                   label=f"final estimate: {final.value * factor:.6g}")  # fmt: skip
        if final.stderr is not None:
            lo, hi = final.value - 3 * final.stderr, final.value + 3 * final.stderr
            spread = max(hi - lo, 1e-12) * factor
            centre = final.value * factor
            ax.set_ylim(centre - 12 * spread, centre + 12 * spread)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    for k, axis in enumerate(("X", "Y")):
        ax = axes[axis]
        nu, sd = h.innovation[:, k], h.innovation_sd[:, k]
        ax.plot(h.t, nu, lw=0.6, color=f"C{k + 1}", label=f"{axis} innovation")
        ax.plot(h.t, 2 * sd, color="k", lw=0.8, label="+/- 2 sigma (predicted)")
        ax.plot(h.t, -2 * sd, color="k", lw=0.8)
        lim = 4 * float(np.nanmedian(sd)) if np.any(np.isfinite(sd)) else 1.0
        ax.set_ylim(-lim, lim)
        ax.set_ylabel(f"{axis} innovation [{u}]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    for ax in series[:-1]:
        ax.tick_params(labelbottom=False)
    series[-1].set_xlabel("t [s]")
    fig.suptitle(
        f"malinv filter: {Path(r.source).name if r.source else 'log'} ({_headline(r)}, mean "
        f"NIS {r.mean_nis:.3f})",
        color="black" if r.measurement else "darkred",
    )
    return fig


def design_figure(result):
    """The design: the bound on alpha against spin (one line per frame rate and
    duration, at the first alpha; dashed with the unbalance estimated, dotted with it
    fixed; markers: the unbalance estimated with spin before the ignition) and the
    error budget of the first budget spin as bars, the camera's bound among them.

    Parameters
    ----------
    result
        A :class:`~malinv.planning.design.DesignResult`.

    Returns
    -------
    matplotlib.figure.Figure
    """
    r = result
    fig = _figure(figsize=(11, 4.6))
    ax_crb, ax_budget = fig.subplots(1, 2, width_ratios=[1.0, 1.15])
    first_alpha = r.precision[0]["alpha"]
    groups: dict[tuple[float, float], list] = {}
    for p in r.precision:
        if p["alpha"] == first_alpha:
            groups.setdefault((p["rate_hz"], p["duration_s"]), []).append(p)
    for (rate, duration), rows in groups.items():
        rows = sorted(rows, key=lambda p: p["spin"])
        spins = [p["spin"] for p in rows]
        (line,) = ax_crb.semilogy(spins, [p["crb"]["alpha"] * 1e6 for p in rows], "o-", ms=3,
                                  label=f"{rate:g} Hz, {duration:g} s")  # fmt: skip
        for key, style, what in (("unbalance_free", "--", "estimated"),
                                 ("unbalance_fixed", ":", "fixed")):  # fmt: skip
            ax_crb.semilogy(spins, [p["alpha_bound"][key] * 1e6 for p in rows], style,
                            color=line.get_color(), label=f"  unbalance {what}")  # fmt: skip
    for spin, pre in r.pre_ignition.items():
        for row, marker in zip(pre[1:], "^sD", strict=False):
            ax_crb.semilogy([spin], [row["unbalance_free"] * 1e6], marker, color="k", ms=5,
                            mfc="none",
                            label=f"unbalance estimated, {row['before_s']:g} s of spin before "
                            f"ignition ({spin:g} rev/s)")  # fmt: skip
    ax_crb.set_xlabel("initial spin [rev/s]")
    ax_crb.set_ylabel("bound on alpha [urad]")
    ax_crb.set_title(f"Precision at alpha = {first_alpha * 1e3:g} mrad, noise {r.noise_in:g} in")
    ax_crb.grid(True, which="both", alpha=0.3)
    ax_crb.legend(fontsize=7, loc="lower right")

    spin = next(iter(r.budget))
    lines = r.budget[spin]
    crb = next(p["crb"]["alpha"] for p in r.precision if p["spin"] == spin)
    labels = ["camera noise (bound)"] + [b.term.replace("_", " ") for b in lines]
    values = [crb * 1e6] + [abs(b.bias["alpha"]) * 1e6 for b in lines]
    colors = ["C2"] + ["C0" if b.bias["alpha"] >= 0 else "C3" for b in lines]
    y = np.arange(len(labels))[::-1]
    top = max(values)
    floor = 1e-4 * top  # smaller terms are negligible: drawn at the axis, labelled so
    labels = [
        lab if v >= floor else f"{lab} (< {floor:.2g})"
        for lab, v in zip(labels, values, strict=True)
    ]
    hatches = [""] + ["//" if b.shows else "" for b in lines]
    bars = ax_budget.barh(y, [max(v, floor) for v in values], color=colors)
    for bar, hatch in zip(bars, hatches, strict=True):
        bar.set_hatch(hatch)
    ax_budget.set_yticks(y, labels, fontsize=8)
    ax_budget.set_xscale("log")
    ax_budget.set_xlim(floor, 3 * top)
    ax_budget.set_xlabel("|bias of alpha| [urad] (the camera: its bound)")
    ax_budget.set_title(f"Error budget at {spin:g} rev/s")
    ax_budget.grid(True, axis="x", which="both", alpha=0.3)
    from matplotlib.patches import Patch

    handles = [
        Patch(color="C2", label="camera noise (bound)"),
        Patch(color="C0", label="bias, alpha read high"),
        Patch(color="C3", label="bias, alpha read low"),
        Patch(facecolor="white", edgecolor="0.3", hatch="//", label="shows in the goodness of fit"),
    ]
    ax_budget.legend(handles=handles, fontsize=8, loc="upper center",
                     bbox_to_anchor=(0.5, -0.14), ncol=2)  # fmt: skip
    import textwrap

    title = textwrap.fill(f"malinv design: {r.missile}. {r.verdict[spin]['text']}", 140)
    fig.suptitle(title, fontsize=9)
    return fig
