"""The figure checks of the other tests can fail: a line that is not drawn, or drawn
only in the legend, is caught."""

from __future__ import annotations

import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from conftest import assert_drawn


def _figure():
    fig = Figure(figsize=(4, 3))
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    ax.plot([0, 1, 2], [0, 1, 0], color="C0", label="drawn")
    hidden = ax.plot([0, 1, 2], [1, 0, 1], color="C3", label="hidden")[0]
    ax.legend()
    return fig, hidden


def test_a_line_missing_from_the_image_fails(tmp_path):
    fig, hidden = _figure()
    fig.savefig(tmp_path / "all.png", dpi=80)
    assert_drawn(tmp_path / "all.png", fig, 80)
    hidden.set_visible(False)  # drawn in the legend only
    fig.savefig(tmp_path / "legend_only.png", dpi=80)
    hidden.set_visible(True)
    with pytest.raises(AssertionError, match="hidden"):
        assert_drawn(tmp_path / "legend_only.png", fig, 80)


def test_an_image_of_another_size_fails(tmp_path):
    fig, _ = _figure()
    fig.savefig(tmp_path / "f.png", dpi=80)
    with pytest.raises(AssertionError):
        assert_drawn(tmp_path / "f.png", fig, 100)
