"""Regenerate the report's prediction curves (section V, Figures 6-28) as PNG files.

Figures 6-8 plot the nutation angle, rate and acceleration against time without spin
for alpha = 1-5 mrad; Figures 9-23 the nozzle's XY path at 5, 10 and 15 rps; Figures
24-28 the same paths for the square-wave thrust at 5 rps. Every figure covers the
report's 0-1.0 s (the listing's 500 rows of 20 steps of 1e-4 s).

The plotted data come from :func:`nutation_curves` and :func:`nozzle_path`, which the
tests check, so what is drawn is what is tested. The figures are drawn on
:class:`matplotlib.figure.Figure` objects with the Agg canvas: no pyplot state is made
or left behind.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

from .._progress import bar
from ..dynamics.simulation import UNIT_SYSTEMS, simulate
from ..errors import InputError
from ..io.fileio import atomic_write
from ..units import INCH_M

T_END_S = 1.0
SAMPLE_STEP_S = 1e-3
TIME_MARK_STEP_S = 0.1
ALPHAS_RAD = (0.001, 0.002, 0.003, 0.004, 0.005)
NUTATION_SPIN_REV_S = 0.0
PATH_SPINS_REV_S = (5.0, 10.0, 15.0)
SQUARE_WAVE_SPIN_REV_S = 5.0
THRUST_BREAKPOINTS_S = (0.05, 0.65, 0.90, 0.95)
DPI = 90

_NUTATION = {
    "theta": ("nutation angle", "nutation angle theta [rad]"),
    "theta_dot": ("nutation rate", "nutation rate d(theta)/dt [rad/s]"),
    "theta_ddot": ("nutation acceleration", "nutation acceleration d²(theta)/dt² [rad/s²]"),
}


@dataclass(frozen=True)
class CurveFigure:
    """One of the report's Figures 6-28: what it plots and where it is written.

    Attributes
    ----------
    number
        The report's figure number (6-28).
    quantity
        ``"theta"``, ``"theta_dot"``, ``"theta_ddot"`` (against time, all five alphas)
        or ``"xy"`` (the nozzle path for one alpha).
    missile
        Bundled missile name.
    spin
        Initial spin, rev/s.
    alpha
        Malalignment, rad, for a path figure; ``None`` for the nutation figures.
    """

    number: int
    quantity: str
    missile: str
    spin: float
    alpha: float | None = None

    @property
    def filename(self) -> str:
        """PNG name, e.g. ``fig06_theta.png`` or ``fig11_xy_5rps_a3mrad.png``."""
        if self.alpha is None:
            return f"fig{self.number:02d}_{self.quantity}.png"
        kind = "square" if self.missile == "report-square-wave" else "xy"
        return f"fig{self.number:02d}_{kind}_{self.spin:g}rps_a{self.alpha * 1e3:g}mrad.png"

    def title(self, units: str) -> str:
        """Figure title naming the report's figure, e.g. ``"Report Fig. 11: nozzle path,
        5 rps, alpha = 3 mrad (consistent units)"``."""
        if self.alpha is None:
            what = f"{_NUTATION[self.quantity][0]}, {self.spin:g} rps"
        else:
            thrust = "square wave, " if self.missile == "report-square-wave" else ""
            what = f"nozzle path, {thrust}{self.spin:g} rps, alpha = {self.alpha * 1e3:g} mrad"
        return f"Report Fig. {self.number}: {what} ({units} units)"


def figure_catalogue() -> dict[int, CurveFigure]:
    """The report's Figures 6-28, by number.

    Returns
    -------
    dict
        Figure number -> :class:`CurveFigure`, 23 entries in order.
    """
    specs: list[tuple[str, str, float, float | None]] = [
        (quantity, "report-typical", NUTATION_SPIN_REV_S, None) for quantity in _NUTATION
    ]
    specs += [("xy", "report-typical", s, a) for s in PATH_SPINS_REV_S for a in ALPHAS_RAD]
    specs += [("xy", "report-square-wave", SQUARE_WAVE_SPIN_REV_S, a) for a in ALPHAS_RAD]
    return {number: CurveFigure(number, *spec) for number, spec in enumerate(specs, start=6)}


def sample_times() -> np.ndarray:
    """The figures' sample times: 0 to 1.0 s every 1 ms (s)."""
    return np.arange(round(T_END_S / SAMPLE_STEP_S) + 1) * SAMPLE_STEP_S


@dataclass(frozen=True)
class NutationCurves:
    """Nutation against time without spin, one row per alpha (Figs. 6-8).

    Attributes
    ----------
    t
        Sample times, s, shape (n,).
    alpha
        Malalignments, rad, shape (k,).
    theta, theta_dot, theta_ddot
        Nutation angle (rad), rate (rad/s) and acceleration (rad/s^2), shape (k, n).
    """

    t: np.ndarray
    alpha: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray
    theta_ddot: np.ndarray


def nutation_curves(units: str = "consistent") -> NutationCurves:
    """Simulate the report-typical missile at 0 rps for alpha = 1-5 mrad.

    Parameters
    ----------
    units
        ``"consistent"`` or ``"report"``.

    Returns
    -------
    NutationCurves
        The data of Figs. 6-8 (the five runs they share).
    """
    t = sample_times()
    runs = [
        simulate("report-typical", a, spin=NUTATION_SPIN_REV_S, t=t, units=units)
        for a in ALPHAS_RAD
    ]
    rates = [r.nutation_rates() for r in runs]
    return NutationCurves(
        t=t,
        alpha=np.array(ALPHAS_RAD),
        theta=np.array([r.theta for r in runs]),
        theta_dot=np.array([d for d, _ in rates]),
        theta_ddot=np.array([dd for _, dd in rates]),
    )


@dataclass(frozen=True)
class NozzlePath:
    """The nozzle exit's inertial XY path, as a path figure draws it.

    Attributes
    ----------
    t
        Sample times, s.
    x, y
        Nozzle X and Y, in (viewed from above: X right, Y up, Z out of the page).
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray

    def loops(self) -> float:
        """Loops of the spiral: the total turning of the path's direction of motion / 2 pi.

        Returns
        -------
        float
            Signed number of turns of the velocity direction, positive counterclockwise
            (viewed from above); 0 for a path without motion.
        """
        dx, dy = np.gradient(self.x, self.t), np.gradient(self.y, self.t)
        moving = np.hypot(dx, dy) > 0
        if moving.sum() < 2:
            return 0.0
        heading = np.unwrap(np.arctan2(dy[moving], dx[moving]))
        return float((heading[-1] - heading[0]) / (2.0 * math.pi))

    def drift_bearing(self) -> float:
        """Direction of the path's mean position from the pivot, deg.

        Returns
        -------
        float
            Angle of (mean X, mean Y), counterclockwise from +X, in (-180, 180] deg.
        """
        return math.degrees(math.atan2(float(self.y.mean()), float(self.x.mean())))


def nozzle_path(figure: CurveFigure, units: str = "consistent") -> NozzlePath:
    """Simulate the nozzle path of one path figure (Figs. 9-28).

    Parameters
    ----------
    figure
        A path figure from :func:`figure_catalogue` (``quantity == "xy"``).
    units
        ``"consistent"`` or ``"report"``.

    Returns
    -------
    NozzlePath
        Times (s) and nozzle X, Y (in) over 0-1.0 s.
    """
    if figure.alpha is None:
        raise InputError("make_curves", "figures", f"Fig. {figure.number} is not a path figure")
    t = sample_times()
    run = simulate(figure.missile, figure.alpha, spin=figure.spin, t=t, units=units)
    return NozzlePath(t=t, x=run.x / INCH_M, y=run.y / INCH_M)


# Fixed layouts (figure fractions: left, bottom, width, height); a layout engine would
# take most of the drawing time.
_FIGSIZE_IN = (7.0, 5.6)
_TIME_AXES = (0.11, 0.09, 0.85, 0.84)
_PATH_AXES = (0.11, 0.23, 0.70, 0.70)
_COLORBAR_AXES = (0.85, 0.30, 0.025, 0.56)


def _inside(fig: Figure, ax, pad_in: float = 0.06) -> None:
    """Move the axes' left edge right until its tick and axis labels are inside the
    figure (the widest tick labels, e.g. -0.100, would clip the y label)."""
    renderer = fig.canvas.get_renderer()
    overflow = pad_in * fig.dpi - ax.get_tightbbox(renderer).x0
    if overflow > 0:
        left, bottom, width, height = ax.get_position(original=True).bounds
        shift = overflow / fig.bbox.width
        ax.set_position([left + shift, bottom, width - shift, height])


def _new_figure() -> Figure:
    fig = Figure(figsize=_FIGSIZE_IN)
    FigureCanvasAgg(fig)
    return fig


def _draw_nutation(figure: CurveFigure, curves: NutationCurves, units: str) -> Figure:
    fig = _new_figure()
    ax = fig.add_axes(_TIME_AXES)
    ylabel = _NUTATION[figure.quantity][1]
    values = getattr(curves, figure.quantity)
    for alpha, row in zip(curves.alpha, values, strict=True):
        ax.plot(curves.t, row, lw=1.4, label=f"alpha = {alpha * 1e3:g} mrad")
    for k, t_b in enumerate(THRUST_BREAKPOINTS_S):
        label = "thrust breakpoints (0.05, 0.65, 0.90, 0.95 s)" if k == 0 else None
        ax.axvline(t_b, color="0.55", ls=":", lw=1.0, label=label)
    if figure.quantity == "theta" and values.max() > math.pi / 2:
        ax.axhline(math.pi / 2, color="k", ls="--", lw=0.9, label="horizontal (theta = pi/2)")
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlim(0.0, T_END_S)
    ax.set_xlabel("time t [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(figure.title(units))
    ax.grid(True, alpha=0.4)
    ax.legend(loc="upper left", fontsize=9)
    _inside(fig, ax)
    return fig


def _draw_path(figure: CurveFigure, path: NozzlePath, units: str) -> Figure:
    fig = _new_figure()
    ax = fig.add_axes(_PATH_AXES)
    points = np.column_stack([path.x, path.y])
    segments = np.stack([points[:-1], points[1:]], axis=1)
    line = LineCollection(segments, cmap="viridis", lw=1.5, label="nozzle path (colour: time)")
    line.set_array(0.5 * (path.t[:-1] + path.t[1:]))
    line.set_clim(0.0, T_END_S)
    ax.add_collection(line)
    fig.colorbar(line, cax=fig.add_axes(_COLORBAR_AXES), label="time t [s]")

    step = round(TIME_MARK_STEP_S / SAMPLE_STEP_S)
    marks = np.arange(step, len(path.t) - 1, step)
    ax.plot(
        path.x[marks],
        path.y[marks],
        "o",
        ms=4,
        mfc="white",
        mec="k",
        mew=0.9,
        ls="none",
        label=f"every {TIME_MARK_STEP_S:g} s (labelled in s)",
        zorder=3,
    )
    for i in marks:
        ax.annotate(
            f"{path.t[i]:.1f}",
            (path.x[i], path.y[i]),
            xytext=(4, 3),
            textcoords="offset points",
            fontsize=7,
            color="0.2",
        )
    ax.plot(0.0, 0.0, "+", ms=16, mew=1.5, color="tab:red", label="pivot (origin)", zorder=5)
    ax.plot(
        path.x[0],
        path.y[0],
        "o",
        ms=10,
        mfc="none",
        mec="tab:green",
        mew=2.0,
        label=f"start, t = {path.t[0]:g} s",
        zorder=4,
    )
    ax.plot(
        path.x[-1],
        path.y[-1],
        "s",
        ms=7,
        color="tab:orange",
        mec="k",
        label=f"end, t = {path.t[-1]:.1f} s",
        zorder=4,
    )

    # Equal scales on limits shaped like the axes box, so the box is filled.
    box_ratio = (_PATH_AXES[2] * _FIGSIZE_IN[0]) / (_PATH_AXES[3] * _FIGSIZE_IN[1])
    xs, ys = np.append(path.x, 0.0), np.append(path.y, 0.0)
    half_y = 0.56 * max(np.ptp(ys), np.ptp(xs) / box_ratio, 1e-9)
    cx, cy = 0.5 * (xs.min() + xs.max()), 0.5 * (ys.min() + ys.max())
    ax.set_xlim(cx - box_ratio * half_y, cx + box_ratio * half_y)
    ax.set_ylim(cy - half_y, cy + half_y)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("nozzle X [in]")
    ax.set_ylabel("nozzle Y [in]")
    fig.suptitle(figure.title(units), x=0.5, y=0.985, fontsize=11)
    ax.grid(True, alpha=0.4)
    fig.legend(
        loc="lower center",
        bbox_to_anchor=(0.46, 0.005),
        ncols=3,
        fontsize=8,
        title=f"{path.loops():.1f} loops; mean position bearing {path.drift_bearing():.0f} deg"
        " from +X; viewed from above (Z out of the page)",
        title_fontsize=8,
    )
    _inside(fig, ax)
    return fig


def draw(figure: CurveFigure, units: str = "consistent", shared: list | None = None) -> Figure:
    """The Figure of one report figure (its data simulated; the nutation curves of
    Figs. 6-8 kept in ``shared``, a list, to be drawn once for all three)."""
    if figure.alpha is not None:
        return _draw_path(figure, nozzle_path(figure, units), units)
    shared = [] if shared is None else shared
    if not shared:
        shared.append(nutation_curves(units))
    return _draw_nutation(figure, shared[0], units)


def make_curves(
    out_dir: Path,
    units: str = "consistent",
    figures: Sequence[int] | None = None,
    progress: bool | None = None,
) -> list[Path]:
    """Write the report's Figures 6-28 as PNG files.

    Parameters
    ----------
    out_dir
        Directory for the PNGs; created if needed.
    units
        ``"consistent"`` (physical) or ``"report"`` (the report's arithmetic:
        angular accelerations 1/12 of the physical ones).
    figures
        Report figure numbers to draw (6-28); default all 23. Duplicates are drawn
        once, in ascending order.
    progress
        A bar of the figures drawn on standard error: True, False, or None (default:
        when standard error is a terminal).

    Returns
    -------
    list of Path
        The PNG files written, in figure order.

    Raises
    ------
    InputError
        If ``units`` is not a unit system or a figure number is not one of 6-28.
    """
    if units not in UNIT_SYSTEMS:
        raise InputError("command line", "--units", f"expected consistent or report, got {units!r}")
    catalogue = figure_catalogue()
    numbers = sorted(catalogue) if figures is None else sorted(set(figures))
    unknown = [n for n in numbers if n not in catalogue]
    if unknown:
        raise InputError(
            "make_curves", "figures", f"no report figure {unknown[0]} (the curves are Figs. 6-28)"
        )
    if not str(out_dir).strip():
        raise InputError("make_curves", "out_dir", "the path is empty")
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(
            str(out), None, f"cannot create directory: {exc.strerror or exc}"
        ) from None
    nutation: list[NutationCurves] = []  # Figs. 6-8 share the same five runs
    written = []
    with bar(len(numbers), "malinv curves", "figure", progress) as progress_bar:
        for number in numbers:
            figure = catalogue[number]
            fig = draw(figure, units, nutation)
            target = out / figure.filename
            atomic_write(target, lambda tmp, fig=fig: fig.savefig(tmp, format="png", dpi=DPI))
            fig.clear()
            written.append(target)
            progress_bar.update(1)
    return written
