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
