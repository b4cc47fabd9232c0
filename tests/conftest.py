"""Shared fixtures. The tests read nothing outside the repository."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).parent / "data"
REFERENCE = DATA / "reference"


def reference_cases() -> list[dict]:
    """The manifest of the independent reference tracks."""
    return json.loads((REFERENCE / "manifest.json").read_text())


def load_reference(name: str) -> np.ndarray:
    """Columns t [s], x [in], y [in], theta [rad], spin [rev/s]."""
    return np.loadtxt(REFERENCE / name, delimiter=",", skiprows=1)


@pytest.fixture
def typical():
    from malinv import load_missile

    return load_missile("report-typical")
