"""Shared fixtures. The tests read nothing outside the repository."""

from __future__ import annotations

import json
import os
import signal
import threading
import warnings
from pathlib import Path

# One BLAS thread in the tests and in the processes they start (set before numpy
# loads OpenBLAS): on 2 shared cores OpenBLAS's threads cost far more than they give,
# e.g. the SVD of the scan's 1151 x 301 calibration rows takes 2.2 s of CPU on two
# threads and 0.24 s on one, and a fit of a pure-noise track 2.8 s against 0.6 s.
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

_ONE_BLAS_THREAD = threadpool_limits(1)  # in case numpy was loaded before this file

DATA = Path(__file__).parent / "data"
REFERENCE = DATA / "reference"


def reference_cases() -> list[dict]:
    """The manifest of the independent reference tracks."""
    return json.loads((REFERENCE / "manifest.json").read_text())


def load_reference(name: str) -> np.ndarray:
    """Columns t [s], x [in], y [in], theta [rad], spin [rev/s]."""
    return np.loadtxt(REFERENCE / name, delimiter=",", skiprows=1)


# The default fit estimates the unbalance; a check of the balanced fit passes this.
BALANCED = {"unbalance": 0}
# A check run balanced by default and with the unbalance free (the default fit, several
# times the CPU) in the slow run.
BALANCED_AND_FREE = [
    pytest.param(BALANCED, id="balanced"),
    pytest.param(None, id="unbalance free", marks=pytest.mark.slow),
]


_DEFAULT_HANDLERS = (
    (signal.SIGINT, "SIGINT", signal.default_int_handler),
    (signal.SIGTERM, "SIGTERM", signal.SIG_DFL),
)


def _default_handlers() -> None:
    for sig, _, handler in _DEFAULT_HANDLERS:
        signal.signal(sig, handler)


@pytest.fixture(autouse=True)
def _interrupts_as_python_sets_them(request):
    """Every test starts and ends with Python's own SIGINT handler and the default
    SIGTERM, as a program started from a terminal has them. A test run started in the
    background (``pytest ... &`` in a script) inherits SIGINT ignored, and so would the
    child processes to which the interrupt tests send real signals: they would ignore
    Ctrl-C (five such tests failed so). A test that leaves a handler changed is named
    in a warning."""
    main = threading.current_thread() is threading.main_thread()
    if main:
        _default_handlers()
    yield
    if not main:
        return
    changed = [
        name for sig, name, default in _DEFAULT_HANDLERS if signal.getsignal(sig) is not default
    ]
    _default_handlers()
    if changed:
        warnings.warn(f"{request.node.nodeid} left {', '.join(changed)} changed", stacklevel=1)


@pytest.fixture
def typical():
    from malinv import load_missile

    return load_missile("report-typical")


def noisy_track(
    alpha: float,
    phase: float,
    spin: float,
    seed: int,
    *,
    t_end: float = 1.2,
    rate: float = 1000.0,
    noise: float = 0.02,
    ignition_time: float = 0.0,
    missile: str = "report-typical",
    units: str = "consistent",
):
    """A simulated track with seeded white noise (in), through the public API."""
    from malinv import simulate
    from malinv.dynamics.simulation import default_times

    run = simulate(
        missile, alpha, phase, spin, t=default_times(t_end, rate),
        ignition_time=ignition_time, units=units,
    )  # fmt: skip
    return run.to_track(noise=noise, seed=seed)


def assert_global(track, result, truth: dict, tolerance: float = 1e-6, **fit_args) -> None:
    """No local fit started at the truth reaches a lower cost than ``result``."""
    from malinv.estimation.fitting import local_fit

    inch = 0.0254
    residual = np.concatenate([result.x - result.x_fit, result.y - result.y_fit])
    cost = 0.5 * float(residual @ residual) * inch**2
    at_truth = local_fit(track, truth, **fit_args)
    assert cost <= at_truth.cost * (1 + tolerance), (truth, result, cost, at_truth.cost)


def nozzle(setup, t, names=(), control=None, t0_s=0.0, symmetry=True, **values):
    """Nozzle X, Y (m) at ``t`` and d(X, Y)/d(names), (n, 2, k) or None, through the
    estimators' own calls (``nozzle_rows`` and ``sensitivity``). Parameters default to
    alpha = phase = spin = ignition_time = 0, thrust_scale = 1 and the missile's
    unbalance."""
    from malinv.dynamics import model
    from malinv.dynamics.simulation import nozzle_rows, sensitivity

    full = {"alpha": 0.0, "phase": 0.0, "spin": 0.0, "ignition_time": 0.0, "thrust_scale": 1.0}
    full.update(zip(model.UNBALANCE, setup.unbalance(), strict=True))
    full.update(values)
    t = np.asarray(t, float)
    rows, integrated = nozzle_rows(setup, full, t, tuple(names), control, t0_s, symmetry)
    if not names:
        return rows[:, :2], None
    jac = np.stack([sensitivity(rows, integrated, n, full) for n in names], axis=-1)
    return rows[:, :2], jac


@pytest.fixture
def saved_figures(monkeypatch):
    """Every matplotlib figure saved while the test runs, in order (still saved)."""
    from matplotlib.figure import Figure

    figures = []
    save = Figure.savefig

    def record(self, *args, **kwargs):
        figures.append(self)
        return save(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", record)
    return figures


def legend_labels(ax) -> list[str]:
    """The texts of an axes' legend (empty without one)."""
    legend = ax.get_legend()
    return [t.get_text() for t in legend.get_texts()] if legend else []


def _fraction_box(fig, artist):
    return artist.get_window_extent(fig.canvas.get_renderer()).transformed(
        fig.transFigure.inverted()
    )


def assert_drawn(png, fig, dpi: float, min_pixels: int = 3) -> np.ndarray:
    """The PNG at ``png`` is ``fig`` rendered at ``dpi``, and every line of every axes
    that has data in view shows in it: at least ``min_pixels`` pixels of the line's
    colour (with its alpha, over white, at half coverage or more) inside the axes, away
    from its spines and its legend (which draws each colour too). Returns the image
    (rows from the top, RGBA in 0-1)."""
    from matplotlib.colors import to_rgb
    from matplotlib.image import imread

    image = imread(png)
    width, height = fig.get_size_inches() * dpi
    assert image.shape[:2] == (round(height), round(width)), (image.shape, width, height)
    dark = 1.0 - image[..., :3]  # ink: 0 on white
    for ax in fig.axes:
        box = ax.get_position()
        top, left = round(height * (1 - box.y1)) + 3, round(width * box.x0) + 3
        crop = dark[top : round(height * (1 - box.y0)) - 3, left : round(width * box.x1) - 3]
        inside = np.ones(crop.shape[:2], bool)
        legend = ax.get_legend()
        if legend is not None:
            lb = _fraction_box(fig, legend)
            r0, c0 = round(height * (1 - lb.y1)) - 2 - top, round(width * lb.x0) - 2 - left
            inside[max(r0, 0) : max(round(height * (1 - lb.y0)) + 2 - top, 0),
                   max(c0, 0) : max(round(width * lb.x1) + 2 - left, 0)] = False  # fmt: skip
        counts = {}  # by ink: lines of one colour share the count
        (x0, x1), (y0, y1) = sorted(ax.get_xlim()), sorted(ax.get_ylim())
        for line in ax.get_lines():
            x, y = (np.asarray(v, float) for v in line.get_data())
            if not line.get_visible() or x.size == 0:
                continue
            colour = line.get_color()
            if line.get_linestyle() == "None":  # markers only: their face, or their edge
                face = line.get_markerfacecolor()
                hollow = face == "none" or to_rgb(face) == (1.0, 1.0, 1.0)
                hollow = hollow or line.get_marker() in ("+", "x", "|", "_")
                colour = line.get_markeredgecolor() if hollow else face
            x, y = np.broadcast_arrays(x, y)
            in_view = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
            transform = line.get_transform()
            if transform != ax.transData:  # axhline/axvline: in axes coordinates one way
                in_view = np.ones_like(x, bool)
            if not in_view.any():
                continue
            a = line.get_alpha()
            ink = (1.0 - np.array(to_rgb(colour))) * (1.0 if a is None else a)
            key = tuple(ink)
            if key not in counts:
                # Pixels of this colour over white at half coverage or more (antialiasing).
                share = (crop @ ink) / (ink @ ink)
                off = np.linalg.norm(crop - share[..., None] * ink, axis=2)
                counts[key] = int(np.sum((share > 0.5) & (off < 0.1) & inside))
            assert counts[key] >= min_pixels, (ax.get_title(), line.get_label(), counts[key])
    return image
