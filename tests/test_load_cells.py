"""Load cells as test stands have them: noise that grows with the reading, a curve fit
that is global in onset, stretch and level, a shape check that fires on a wrong curve
and not on an honest noisy one, and channels in the wrong unit named."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import malinv
from malinv.estimation import logs
from malinv.io.track import Channel
from malinv.units import LBF_N

DATA = Path(__file__).parents[1] / "data"
TYPICAL = malinv.load_missile("report-typical")
SQUARE = malinv.load_missile("report-square-wave")


def _cell(true_n: np.ndarray, t: np.ndarray, offset_n: float, fraction: float, seed: int):
    rng = np.random.default_rng(seed)
    sigma = np.sqrt(offset_n**2 + (fraction * true_n) ** 2)
    return Channel(t, true_n + sigma * rng.normal(size=len(t)), "N", 0, np.arange(len(t)) + 2)


def _motor(seed: int) -> tuple[float, float, float, np.ndarray, np.ndarray]:
    """A motor within 10% of its curve, a load cell from 0.2 s before to 1.3 s after."""
    rng = np.random.default_rng(1000 + seed)
    level = rng.uniform(0.9, 1.1)
    stretch = rng.uniform(0.95, 1.05) / math.sqrt(level)
    onset = rng.uniform(-0.01, 0.05)
    t = np.arange(-0.2, 1.3, 1e-3)
    return level, stretch, onset, t, level * TYPICAL.thrust_n((t - onset) / stretch)


@pytest.mark.parametrize(
    ("offset_n", "fraction"), [(1800.0, 0.0), (50.0, 0.01), (0.0, 0.015)], ids=str
)
def test_the_noise_model_recovers_offset_and_reading_proportional_noise(offset_n, fraction):
    estimates = []
    for seed in range(16):
        _, _, _, t, true = _motor(seed)
        estimates.append(logs.noise_model(_cell(true, t, offset_n, fraction, seed)))
    a, r = np.mean(estimates, axis=0)
    # Measured over these 16 logs: the means within 4% (offset) and 3% (fraction);
    # a part that is not there is found only rarely, and small.
    if offset_n:
        assert a == pytest.approx(offset_n, rel=0.04)
    else:
        assert a < 0.02 * fraction * float(np.max(TYPICAL.thrust_n.value))
    if fraction:
        assert r == pytest.approx(fraction, rel=0.03)
    else:
        assert r < 0.002


def test_the_noise_at_the_peak_is_the_load_cell_s_whatever_its_model():
    ratios = []
    for seed in range(16):
        level, _, _, t, true = _motor(seed)
        cell = _cell(true, t, 50.0, 0.01, seed)
        peak = level * float(np.max(TYPICAL.thrust_n.value))
        ratios.append(logs.noise_at(cell, peak) / math.hypot(50.0, 0.01 * peak))
    assert np.mean(ratios) == pytest.approx(1.0, abs=0.03)


def _cost(cell: Channel, missile, level: float, stretch: float, onset: float) -> float:
    a, r = logs.noise_model(cell)
    sigma = np.maximum(np.sqrt(a**2 + (r * cell.values) ** 2), 1e-300)
    model = level * missile.thrust_n((cell.t - onset) / stretch)
    return float(np.sum(((model - cell.values) / sigma) ** 2))


@pytest.mark.parametrize("seed", range(12))
def test_the_curve_fit_is_global_in_onset_stretch_and_level(seed):
    level, stretch, onset, t, true = _motor(seed)
    cell = _cell(true, t, 50.0, 0.01, seed)
    curve = logs.fit_curve(cell, TYPICAL, None)
    assert curve.onset == pytest.approx(onset, abs=2e-4)
    assert curve.level == pytest.approx(level, rel=0.004)
    assert curve.stretch == pytest.approx(stretch, rel=0.004)
    best = _cost(cell, TYPICAL, curve.level, curve.stretch, curve.onset)
    # No point of a fine grid around the answer (a twentieth of a sample in onset, a
    # tenth of a percent in stretch, the level solved for exactly) does better.
    a, r = logs.noise_model(cell)
    w = 1.0 / np.maximum(a**2 + (r * cell.values) ** 2, 1e-300)
    shifts = np.linspace(-2e-3, 2e-3, 81)
    for ds in np.linspace(-0.01, 0.01, 21):
        u = (t[None, :] - curve.onset - shifts[:, None]) / (curve.stretch * (1 + ds))
        f = TYPICAL.thrust_n(u.ravel()).reshape(u.shape)
        k = (f * w) @ cell.values / ((f * f) @ w)
        cost = ((k[:, None] * f - cell.values) ** 2) @ w
        assert np.all(cost >= best * (1 - 1e-9)), ds


def test_a_cold_motor_whose_onset_a_local_fit_misses_is_fitted_globally():
    # A 3% cold motor with the onset part of a sample after the first reading above
    # the floor: the fit started there used to settle a sample or more off, at a
    # higher cost than a fit started at the truth.
    t = np.arange(-0.2, 1.3, 1e-3)
    truth = (0.97, 1.015, 0.0004)
    true = truth[0] * TYPICAL.thrust_n((t - truth[2]) / truth[1])
    for seed in range(6):
        cell = _cell(true, t, 1700.0, 0.0, seed)
        curve = logs.fit_curve(cell, TYPICAL, None)
        se = float(np.sqrt(curve.covariance[2, 2]))
        assert abs(curve.onset - truth[2]) < 3 * se and se < 3e-4
        at_truth = _cost(cell, TYPICAL, *truth)
        assert _cost(cell, TYPICAL, curve.level, curve.stretch, curve.onset) <= at_truth


def test_an_honest_load_cell_passes_the_shape_check_and_a_noise_free_one_too():
    alarms = 0
    for seed in range(40):
        _, _, _, t, true = _motor(seed)
        alarms += not logs.fit_curve(_cell(true, t, 50.0, 0.01, seed), TYPICAL, None).shape_ok
    # The check's false alarm is 0.1% a log: more than one in 40 would say it is not.
    assert alarms <= 1
    t = np.arange(-0.2, 1.3, 1e-3)
    exact = Channel(t, 1.03 * TYPICAL.thrust_n((t - 0.02) / 0.99), "N", 0, np.arange(len(t)))
    curve = logs.fit_curve(exact, TYPICAL, None)
    assert curve.shape_ok and curve.level == pytest.approx(1.03, rel=1e-12)


@pytest.mark.slow
def test_the_shape_check_s_false_alarms_are_at_most_one_percent():
    alarms = 0
    for seed in range(400):
        _, _, _, t, true = _motor(seed)
        fraction = (0.0, 0.005, 0.01, 0.02)[seed % 4]
        cell = _cell(true, t, 30.0 + 1500.0 * (fraction == 0.0), fraction, seed)
        alarms += not logs.fit_curve(cell, TYPICAL, None).shape_ok
    assert alarms <= 4


@pytest.mark.parametrize("bump", [0.01, 0.03])
def test_a_curve_of_another_shape_is_said(bump):
    t = np.arange(-0.2, 1.3, 1e-3)
    true = TYPICAL.thrust_n(t) * (1 + bump * ((t > 0.3) & (t < 0.5)))
    for seed in range(4):
        assert not logs.fit_curve(_cell(true, t, 50.0, 0.01, seed), TYPICAL, None).shape_ok
    square = logs.fit_curve(_cell(SQUARE.thrust_n(t), t, 50.0, 0.01, 0), TYPICAL, None)
    assert not square.shape_ok and square.shape_p < 1e-10


@pytest.mark.parametrize(
    ("factor", "named"),
    [(1 / LBF_N, "lbf labelled N"), (LBF_N, "N labelled lbf"), (1e-3, "kN labelled N")],
)
def test_a_level_far_from_the_curve_names_the_unit(factor, named):
    _, _, _, t, true = _motor(3)
    curve = logs.fit_curve(_cell(true * factor, t, 50.0 * factor, 0.01, 3), TYPICAL, None)
    assert not curve.level_ok and curve.unit_mixup() == named


def _relabelled(tmp_path: Path, column: int, unit: str, factor: float = 1.0) -> Path:
    """``data/log_hot_motor.csv`` with one column's unit label changed (and its values
    multiplied by ``factor``)."""
    lines = (DATA / "log_hot_motor.csv").read_text().splitlines()
    out = []
    for line in lines:
        if line.startswith("#"):
            out.append(line)
        elif line.startswith("t ["):
            cells = line.split(",")
            cells[column] = f"{cells[column].split('[')[0]}[{unit}]"
            out.append(",".join(cells))
        else:
            cells = line.split(",")
            if cells[column] and factor != 1.0:
                cells[column] = repr(float(cells[column]) * factor)
            out.append(",".join(cells))
    path = tmp_path / "log.csv"
    path.write_text("\n".join(out) + "\n")
    return path


@pytest.fixture(scope="module")
def hot_truth():
    return malinv.fit(DATA / "log_hot_motor.csv")


@pytest.mark.parametrize("estimator", [malinv.fit, malinv.filter], ids=["fit", "filter"])
def test_a_thrust_column_in_the_wrong_unit_is_not_a_measurement(tmp_path, estimator, hot_truth):
    path = _relabelled(tmp_path, 3, "N")  # lbf values labelled N
    result = estimator(path)
    assert hot_truth.measurement
    assert not result.measurement
    assert result.thrust["level"] == pytest.approx(hot_truth.thrust["level"] / LBF_N, rel=1e-3)
    assert any("lbf labelled N" in d for d in result.doubts)
    assert any("lbf labelled N" in w for w in result.warnings)
    insisted = estimator(path, thrust="measured")
    assert insisted.measurement and not insisted.doubts
    assert any("as --thrust measured insists" in w for w in insisted.warnings)


def test_a_tachometer_in_the_wrong_unit_is_not_used_and_said(tmp_path, hot_truth):
    result = malinv.fit(_relabelled(tmp_path, 4, "rev/s", factor=2 * math.pi))
    assert not result.measurement
    assert any("rad/s labelled rev/s" in d for d in result.doubts)
    # The search did not trust it, so the spin is still the log's.
    assert result.parameters["spin"].value == pytest.approx(
        hot_truth.parameters["spin"].value, abs=3 * hot_truth.parameters["spin"].stderr
    )
    assert malinv.fit(DATA / "log_hot_motor.csv").doubts == ()


def test_an_rpm_reading_labelled_rev_s_is_refused_with_the_hint(tmp_path):
    path = _relabelled(tmp_path, 4, "rev/s", factor=60.0)
    with pytest.raises(malinv.InputError, match=r"column spin: spin 3\d\d\.?\d* rev/s is outside"):
        malinv.fit(path)
    with pytest.raises(malinv.InputError, match=r"an rpm reading labelled rev/s\?"):
        malinv.fit(path)
