"""Progress on a terminal only: labelled bars for curves, design (its bar is
malinv.limits') and each of study's bars (the compile's notice is dynamics._notice's);
nothing on a standard error that is not a terminal."""

from __future__ import annotations

import io
import sys

import pytest

from malinv import _progress
from malinv.cli import main
from malinv.planning.design import TERMS, design
from malinv.planning.study import study
from malinv.reproduction.curves import make_curves

NO_BUDGET = {name: 0.0 for name in TERMS}  # the precision and the excursion alone: quick


class Terminal(io.StringIO):
    """A standard error that says it is a terminal."""

    def isatty(self) -> bool:
        return True


def _stderr(monkeypatch, terminal: bool) -> io.StringIO:
    """Standard error replaced by a terminal or a pipe (in the test's body: pytest's
    capture sets its own standard error after the fixtures)."""
    stream = Terminal() if terminal else io.StringIO()
    monkeypatch.setattr(sys, "stderr", stream)
    return stream


def test_a_bar_draws_on_a_terminal(monkeypatch):
    terminal = _stderr(monkeypatch, True)
    with _progress.bar(3, "counting", "thing") as bar:
        bar.update(3)
    assert "counting" in terminal.getvalue() and "/3 " in terminal.getvalue()


def test_a_bar_is_silent_on_a_pipe(monkeypatch):
    pipe = _stderr(monkeypatch, False)
    with _progress.bar(3, "counting", "thing") as bar:
        bar.update(3)
    with _progress.bar(3, "asked for", show=False) as bar:
        bar.update(3)
    assert pipe.getvalue() == ""


@pytest.mark.parametrize("on_terminal", [True, False], ids=["terminal", "pipe"])
def test_curves_show_their_figures_on_a_terminal_only(on_terminal, monkeypatch, tmp_path):
    err = _stderr(monkeypatch, on_terminal)
    make_curves(tmp_path, figures=[9])
    assert ("malinv curves" in err.getvalue() and "/1 " in err.getvalue()) == on_terminal
    assert on_terminal or err.getvalue() == ""


@pytest.mark.parametrize("progress", [True, None], ids=["asked", "default"])
def test_design_shows_its_steps_when_asked(progress, monkeypatch):
    err = _stderr(monkeypatch, True)
    result = design(spins=[5.0, 10.0], alphas=[1e-3], sizes=NO_BUDGET, progress=progress)
    assert len(result.precision) == 2
    if progress:  # per spin one step, and one per budget term (14 a spin)
        assert "design" in err.getvalue() and "/30 " in err.getvalue()
    else:
        assert err.getvalue() == ""


def test_each_of_studys_bars_has_its_label(monkeypatch):
    terminal = _stderr(monkeypatch, True)
    study(spins=[5.3], runs=2, seed=1, estimator="fit", progress=True)
    assert "malinv study: 5.3 rev/s, fit" in terminal.getvalue()


def test_the_command_line_draws_bars_on_a_terminal_only(monkeypatch, capsys):
    terminal = _stderr(monkeypatch, True)
    assert main(["design", "--spin", "5", "--budget", ",".join(f"{k}=0" for k in TERMS)]) == 0
    assert "design" in terminal.getvalue() and "/" in terminal.getvalue()
    assert "malinv design:" in capsys.readouterr().out  # the report on stdout, no bar in it
