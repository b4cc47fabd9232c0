"""The examples run and print what they promise."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).parents[1] / "examples"


@pytest.mark.parametrize(
    "script, needle",
    [
        ("simulate_and_fit.py", "error/stderr"),
        ("replay_log.py", "mean NIS"),
        ("fit_a_lot.py", "24 of 24 motors fitted"),
    ],
)
def test_an_example_runs(script, needle, tmp_path):
    out = subprocess.run([sys.executable, str(EXAMPLES / script)], capture_output=True,
                         text=True, timeout=300, cwd=tmp_path)  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert needle in out.stdout and "Traceback" not in out.stderr
    if script == "fit_a_lot.py":
        assert (tmp_path / "lot_alpha.png").stat().st_size > 20_000
