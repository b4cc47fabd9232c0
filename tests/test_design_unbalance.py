"""``malinv design`` with unbalance (issue 16 item 5): alpha's bound with the unbalance
estimated and fixed, checked against an independent finite-difference Jacobian of
simulated tracks; what spin before the ignition buys; the verdict on balancing."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import malinv
from malinv.planning.design import BALANCE_RATIO, PRE_IGNITION_S, design

INCH = 0.0254
RATE = 250.0  # frames per second: a quarter of the default, to keep the tests short
NOISE_IN = 0.02


@pytest.fixture(scope="module")
def plan():
    return design(spins=[2.0, 10.0], rates_hz=[RATE], alphas=[2e-3], noise_in=NOISE_IN,
                  budget_spins=[10.0])  # fmt: skip


def _fd_bound(spin: float, before_s: float, unbalance: bool) -> float:
    """Alpha's Cramér-Rao bound from central differences of simulated tracks (not
    from malinv's sensitivities): sigma^2 (J^T J)^-1."""
    t = np.arange(round((1.2 + before_s) * RATE) + 1) / RATE
    truth = {"alpha": 2e-3, "phase": 0.0, "spin": spin}
    steps = {"alpha": 1e-6, "phase": 1e-4, "spin": 1e-4}
    if unbalance:
        truth |= {"cg_offset_x": 0.0, "cg_offset_y": 0.0, "tilt_x": 0.0, "tilt_y": 0.0}
        steps |= {"cg_offset_x": 1e-5, "cg_offset_y": 1e-5, "tilt_x": 1e-6, "tilt_y": 1e-6}

    def track(values):
        run = malinv.simulate("report-typical", t=t, ignition_time=before_s, **values)
        return np.concatenate([run.x, run.y])

    columns = []
    for name, h in steps.items():
        up, down = dict(truth), dict(truth)
        up[name] += h
        down[name] -= h
        columns.append((track(up) - track(down)) / (2 * h))
    jac = np.column_stack(columns)
    cov = (NOISE_IN * INCH) ** 2 * np.linalg.inv(jac.T @ jac)
    return float(np.sqrt(cov[0, 0]))


@pytest.mark.parametrize("spin", [2.0, 10.0])
def test_both_bounds_are_the_finite_difference_jacobians(plan, spin):
    p = next(p for p in plan.precision if p["spin"] == spin)
    for key, unbalance in (("unbalance_free", True), ("unbalance_fixed", False)):
        fd = _fd_bound(spin, 0.0, unbalance)
        assert p["alpha_bound"][key] == pytest.approx(fd, rel=2e-5), key


def test_spin_before_the_ignition_is_the_finite_difference_bound_and_helps(plan):
    """At 10 rev/s: with the unbalance estimated, each longer spin before the ignition
    narrows alpha's bound; with it fixed, the bound does not change (the spin alone
    carries no alpha)."""
    rows = plan.pre_ignition[10.0]
    assert [r["before_s"] for r in rows] == list(PRE_IGNITION_S)
    free = [r["unbalance_free"] for r in rows]
    fixed = [r["unbalance_fixed"] for r in rows]
    assert all(a > b for a, b in itertools.pairwise(free))
    assert np.ptp(fixed) < 1e-9 * fixed[0]
    assert all(f > x for f, x in zip(free, fixed, strict=True))
    assert rows[2]["unbalance_free"] == pytest.approx(_fd_bound(10.0, 0.5, True), rel=2e-5)


def test_the_budget_has_the_tilt_and_the_bias_an_estimated_unbalance_leaves(plan):
    """The CG offset (0.01 in) and the tilt (0.05 mrad) bias the balanced fit by far
    more than the bound; estimated, they leave none (to the local fit's tolerance)."""
    lines = {b.term: b for b in plan.budget[10.0]}
    bound = next(p["crb"]["alpha"] for p in plan.precision if p["spin"] == 10.0)
    for term in ("cg_offset", "tilt"):
        b = lines[term]
        assert abs(b.bias["alpha"]) > 5 * bound
        assert abs(b.bias_estimated["alpha"]) < 1e-3 * bound


def test_at_10_rev_s_the_verdict_says_estimate_the_unbalance(plan):
    """Estimating the unbalance costs alpha's bound about 2 times (under
    BALANCE_RATIO): the verdict says to estimate it, not to balance the missile."""
    b = next(p["alpha_bound"] for p in plan.precision if p["spin"] == 10.0)
    assert b["unbalance_free"] / b["unbalance_fixed"] < BALANCE_RATIO
    v = plan.verdict[10.0]
    assert not v["balance"] and "balance the missile" not in v["text"]
    assert "estimate the unbalance" in v["text"]


@pytest.mark.slow
def test_at_2_rev_s_the_verdict_says_balance_the_missile():
    """At 2 rev/s the CG offset and the tilt are nearly confounded with the
    malalignment over the burn: estimating them costs over BALANCE_RATIO times."""
    plan = design(spins=[2.0], rates_hz=[RATE], alphas=[2e-3], noise_in=NOISE_IN)
    b = plan.precision[0]["alpha_bound"]
    assert b["unbalance_free"] / b["unbalance_fixed"] > BALANCE_RATIO
    v = plan.verdict[2.0]
    assert v["balance"] and "balance the missile: estimating the unbalance widens" in v["text"]


def test_the_text_json_and_plot_show_both_bounds(plan, tmp_path):
    data = plan.to_dict()
    text = plan.report()
    bound = data["precision"][1]["alpha_bound"]
    assert bound["unbalance_free"] > bound["unbalance_fixed"]
    assert f"{bound['unbalance_free'] * 1e6:.3g}" in text
    assert "with the unbalance estimated and with it fixed" in text
    assert "Spin before the ignition at 10 rev/s" in text
    rows = data["pre_ignition"][0]["rows"]
    assert [r["before_s"] for r in rows] == list(PRE_IGNITION_S)
    assert plan.plot(tmp_path / "d.png").stat().st_size > 10_000
