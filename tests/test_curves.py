"""`malinv curves`: the report's Figures 6-28 as PNGs, and the data they draw."""

from __future__ import annotations

import struct
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import assert_drawn, legend_labels
from malinv.cli import main
from malinv.errors import InputError
from malinv.reproduction.curves import (
    ALPHAS_RAD,
    DPI,
    THRUST_BREAKPOINTS_S,
    CurveFigure,
    figure_catalogue,
    make_curves,
    nozzle_path,
    nutation_curves,
)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def png_size(data: bytes) -> tuple[int, int]:
    """Width and height (px) from a PNG's IHDR chunk."""
    assert data[:8] == PNG_SIGNATURE
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


@pytest.fixture(scope="module")
def catalogue():
    return figure_catalogue()


@pytest.fixture(scope="module", params=["consistent", "report"])
def nutation(request):
    return request.param, nutation_curves(request.param)


def test_catalogue_matches_the_report(catalogue):
    assert list(catalogue) == list(range(6, 29))
    assert len({f.filename for f in catalogue.values()}) == 23
    assert [catalogue[n].quantity for n in (6, 7, 8)] == ["theta", "theta_dot", "theta_ddot"]
    assert all(catalogue[n].spin == 0.0 and catalogue[n].alpha is None for n in (6, 7, 8))
    for first, spin, missile in (
        (9, 5.0, "report-typical"),
        (14, 10.0, "report-typical"),
        (19, 15.0, "report-typical"),
        (24, 5.0, "report-square-wave"),
    ):
        group = [catalogue[first + k] for k in range(5)]
        assert [f.alpha for f in group] == list(ALPHAS_RAD)
        assert {(f.spin, f.missile, f.quantity) for f in group} == {(spin, missile, "xy")}
    assert catalogue[6].filename == "fig06_theta.png"
    assert catalogue[9].filename == "fig09_xy_5rps_a1mrad.png"
    assert catalogue[23].filename == "fig23_xy_15rps_a5mrad.png"
    assert catalogue[24].filename == "fig24_square_5rps_a1mrad.png"
    assert catalogue[11].title("consistent") == (
        "Report Fig. 11: nozzle path, 5 rps, alpha = 3 mrad (consistent units)"
    )
    assert catalogue[7].title("report") == "Report Fig. 7: nutation rate, 0 rps (report units)"


@pytest.fixture
def kept_figures(saved_figures, monkeypatch):
    """The figures saved, kept whole (``make_curves`` clears each after saving it)."""
    from matplotlib.figure import Figure

    clear = Figure.clear
    monkeypatch.setattr(
        Figure, "clear", lambda fig, **kw: None if fig in saved_figures else clear(fig, **kw)
    )
    return saved_figures


def _check_nutation_figure(fig, png, figure, curves, units):
    assert_drawn(png, fig, DPI)
    (ax,) = fig.axes
    assert ax.get_title() == figure.title(units)
    assert ax.get_xlabel() == "time t [s]"
    assert ax.get_ylabel() == "nutation angle theta [rad]"
    labels = legend_labels(ax)
    assert labels[:5] == [f"alpha = {a * 1e3:g} mrad" for a in ALPHAS_RAD]
    assert labels[5] == "thrust breakpoints (0.05, 0.65, 0.90, 0.95 s)"
    for line, row in zip(ax.get_lines()[:5], curves.theta, strict=True):
        np.testing.assert_array_equal(line.get_xydata(), np.column_stack([curves.t, row]))
    breaks = [line.get_xdata()[0] for line in ax.get_lines()[5:9]]
    assert breaks == list(THRUST_BREAKPOINTS_S)


def _check_path_figure(fig, png, figure, path, units):
    image = assert_drawn(png, fig, DPI)
    ax, colorbar = fig.axes
    assert fig.get_suptitle() == figure.title(units)
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("nozzle X [in]", "nozzle Y [in]")
    assert colorbar.get_ylabel() == "time t [s]"
    (drawn,) = ax.collections
    segments = drawn.get_segments()
    points = np.column_stack([path.x, path.y])
    np.testing.assert_array_equal(np.array(segments), np.stack([points[:-1], points[1:]], 1))
    legend = fig.legends[0]
    assert legend.get_title().get_text().startswith(f"{path.loops():.1f} loops; ")
    assert [t.get_text() for t in legend.get_texts()] == [
        "nozzle path (colour: time)", "every 0.1 s (labelled in s)", "pivot (origin)",
        "start, t = 0 s", f"end, t = {path.t[-1]:.1f} s",
    ]  # fmt: skip
    # Where the data says, the PNG is inked (the path's colours are all darker than
    # white in some channel): at the sample points mapped through the axes' transform,
    # but for the few (4%) that the white-faced 0.1 s marks cover.
    h = image.shape[0]
    xy = ax.transData.transform(points) * (DPI / fig.dpi)
    rows, cols = np.round(h - xy[:, 1]).astype(int), np.round(xy[:, 0]).astype(int)
    ink = 1.0 - image[..., :3].min(axis=2)
    around = np.max([ink[rows + i, cols + j] for i in (-1, 0, 1) for j in (-1, 0, 1)], axis=0)
    assert np.mean(around > 0.3) > 0.9, np.mean(around > 0.3)
    # and not everywhere: most of the axes stays white
    box = ax.get_position()
    w = image.shape[1]
    area = ink[
        round(h * (1 - box.y1)) : round(h * (1 - box.y0)), round(w * box.x0) : round(w * box.x1)
    ]
    assert np.mean(area > 0.3) < 0.5


def test_subset_writes_the_figures_of_the_data(tmp_path, catalogue, kept_figures):
    out = tmp_path / "new" / "dir"
    paths = make_curves(out, units="report", figures=[24, 9, 6, 9])
    assert paths == [out / catalogue[n].filename for n in (6, 9, 24)]
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in paths)  # no temp files
    for path in paths:
        assert png_size(path.read_bytes()) == (round(7.0 * DPI), round(5.6 * DPI))
    fig6, fig9, fig24 = kept_figures
    _check_nutation_figure(fig6, paths[0], catalogue[6], nutation_curves("report"), "report")
    for fig, png, n in ((fig9, paths[1], 9), (fig24, paths[2], 24)):
        _check_path_figure(fig, png, catalogue[n], nozzle_path(catalogue[n], "report"), "report")
    if "matplotlib.pyplot" in sys.modules:
        assert not sys.modules["matplotlib.pyplot"].get_fignums()


def test_existing_file_is_replaced(tmp_path, catalogue):
    target = tmp_path / catalogue[7].filename
    target.write_bytes(b"old")
    assert make_curves(tmp_path, figures=[7]) == [target]
    assert png_size(target.read_bytes()) == (round(7.0 * DPI), round(5.6 * DPI))
    assert sorted(p.name for p in tmp_path.iterdir()) == [target.name]


def test_cli_writes_all_23(tmp_path, capsys, catalogue, monkeypatch):
    """All 23, in order, each the figure of its number (its title), with every label
    inside the figure (Fig. 19's y label was cut). The drawing is checked above; here
    each figure is saved as its title's text, not rendered."""
    from matplotlib.figure import Figure

    def title_only(fig, path, **kwargs):
        title = fig.get_suptitle() or fig.axes[0].get_title()
        inked = fig.get_tightbbox(fig.canvas.get_renderer())  # inches
        width, height = fig.get_size_inches()
        inside = 0 <= inked.x0 and 0 <= inked.y0 and inked.x1 <= width and inked.y1 <= height
        Path(path).write_text(title if inside else f"cut: {inked}", encoding="utf-8")

    monkeypatch.setattr(Figure, "savefig", title_only)
    assert main(["curves", "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out.split()
    assert printed == [str(tmp_path / f.filename) for f in catalogue.values()]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        f.filename for f in catalogue.values()
    )
    for figure in catalogue.values():
        assert (tmp_path / figure.filename).read_text() == figure.title("consistent")


def test_bad_units(tmp_path):
    with pytest.raises(InputError) as info:
        make_curves(tmp_path / "out", units="imperial")
    assert info.value.where == "--units"
    assert "imperial" in str(info.value)
    assert not (tmp_path / "out").exists()


def test_cli_bad_units_is_usage_error(tmp_path, capsys):
    assert main(["curves", "--out", str(tmp_path), "--units", "imperial"]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_unknown_figure(tmp_path):
    with pytest.raises(InputError, match="figure 5"):
        make_curves(tmp_path, figures=[6, 5])
    assert not list(tmp_path.iterdir())


def test_nutation_at_one_second(nutation):
    """docs/errata.md, 1: theta(1.0 s) at 1 and 5 mrad, no spin."""
    units, curves = nutation
    assert curves.t[0] == 0.0 and curves.t[-1] == pytest.approx(1.0)
    assert np.diff(curves.t).max() <= 1e-3 + 1e-12
    expected = {"consistent": (0.323, 1.658), "report": (0.0347, 0.17340)}[units]
    assert curves.theta[0, -1] == pytest.approx(expected[0], rel=2e-3)
    assert curves.theta[-1, -1] == pytest.approx(expected[1], rel=2e-3)
    assert np.all(np.diff(curves.theta[:, -1]) > 0)  # more malalignment, more nutation


def test_nutation_rates_are_derivatives(nutation):
    """The plotted theta-dot and theta-ddot are the time derivatives of the plotted theta."""
    _, c = nutation
    scale_dot, scale_ddot = np.abs(c.theta_dot).max(), np.abs(c.theta_ddot).max()
    assert np.abs(np.gradient(c.theta, c.t, axis=1) - c.theta_dot).max() < 2e-3 * scale_dot
    away = np.all(np.abs(c.t[:, None] - np.array(THRUST_BREAKPOINTS_S)) > 2.5e-3, axis=1)
    away &= (c.t > 2e-3) & (c.t < c.t[-1] - 2e-3)
    residual = np.gradient(c.theta_dot, c.t, axis=1) - c.theta_ddot
    assert np.abs(residual[:, away]).max() < 1e-3 * scale_ddot


def test_nutation_acceleration_breaks_at_thrust_breakpoints(nutation):
    """Fig. 8: theta-ddot changes its slope abruptly at 0.05, 0.65, 0.90 and 0.95 s."""
    _, c = nutation
    for t_b in THRUST_BREAKPOINTS_S:
        i = int(np.argmin(np.abs(c.t - t_b)))
        before = (c.theta_ddot[:, i] - c.theta_ddot[:, i - 5]) / (c.t[i] - c.t[i - 5])
        after = (c.theta_ddot[:, i + 5] - c.theta_ddot[:, i]) / (c.t[i + 5] - c.t[i])
        assert np.all(np.abs(after - before) > 0.5 * np.maximum(abs(before), abs(after)))


def test_report_units_are_a_twelfth_at_onset():
    """Near t = 0 (theta ~ 0, gravity moment ~ 0) the report's arithmetic gives 1/12."""
    consistent, report = nutation_curves("consistent"), nutation_curves("report")
    ratio = report.theta_ddot[:, 1:10] / consistent.theta_ddot[:, 1:10]
    assert ratio == pytest.approx(1.0 / 12.0, rel=1e-4)


@pytest.mark.parametrize("units", ["report", "consistent"])
def test_spiral_loops_and_drift(units, catalogue):
    """docs/errata.md: about 4, 8-9 and 13 loops at 5, 10 and 15 rps; the drift turns
    counterclockwise as spin rises. Computed from the data the figures draw."""
    bounds = {5.0: (4.0, 5.0), 10.0: (8.0, 9.5), 15.0: (13.0, 14.0)}
    bearings = []
    for first in (9, 14, 19):
        paths = [nozzle_path(catalogue[first + k], units) for k in range(5)]
        low, high = bounds[catalogue[first].spin]
        for path in paths:
            assert low <= path.loops() < high
            assert path.t[-1] == pytest.approx(1.0)
            assert path.x[0] == 0.0 and path.y[0] == 0.0  # hanging straight at t = 0
        # Small angles: the path scales with alpha, so its shape does not change.
        assert paths[4].loops() == pytest.approx(paths[0].loops(), abs=0.05)
        assert paths[4].drift_bearing() == pytest.approx(paths[0].drift_bearing(), abs=2.0)
        bearings.append(paths[2].drift_bearing())
    turns = np.diff(bearings) % 360.0
    assert np.all((turns > 20.0) & (turns < 180.0))


def test_square_wave_drifts_along_minus_x(catalogue):
    """Figs. 24-28: constant moment about x', so the spiral drifts along -X."""
    for number in range(24, 29):
        path = nozzle_path(catalogue[number], "report")
        assert 4.0 <= path.loops() < 5.0
        assert abs(path.drift_bearing()) > 170.0


def test_no_spin_path_has_no_loops(catalogue):
    still = CurveFigure(9, "xy", "report-typical", 0.0, 0.003)
    path = nozzle_path(still, "report")
    assert np.abs(path.x).max() < 1e-9 * np.abs(path.y).max()
    assert path.loops() == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(InputError):
        nozzle_path(catalogue[6])
