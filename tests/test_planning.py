"""malinv design and malinv study: the bound, the budget against exact answers and the
Monte Carlo, the verdict, the excursion, bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import malinv
from conftest import BALANCED, assert_drawn, legend_labels
from malinv.cli import main
from malinv.planning.bounds import cramer_rao
from malinv.planning.design import BUDGET, Setting, design
from malinv.planning.study import study
from malinv.units import INCH_M

# The default fit estimates the unbalance; these checks are of the balanced fit.

MISSILES = Path(__file__).parents[1] / "src" / "malinv" / "missiles"
DATA = Path(__file__).parents[1] / "data"


SPINS = [0, 2, 5, 10, 15]


READ = ("thrust_level", "camera_rotation", "camera_scale", "roll_inertia")


@pytest.fixture(scope="module")
def plan():
    """The bound at five spins; the budget (the terms the tests read, the others
    sized 0) at three."""
    others = {t.name: 0.0 for t in BUDGET if t.name not in READ}
    return design("report-typical", spins=SPINS, alphas=[1e-3], noise_in=0.02,
                  budget_spins=[0, 5, 15], sizes=others)  # fmt: skip


def finite_difference_bound(spin: float, alpha: float = 1e-3, rel: float = 1e-5) -> dict:
    """The Cramér-Rao bound of alpha, phase and spin from a central-difference
    Jacobian of tracks simulated through the public API (steps ``rel`` of alpha, 1e-5
    rad of phase, ``rel`` of the spin or 1e-5 rev/s): sigma^2 (J^T J)^-1, 0.02 in
    noise. Independent of the sensitivities malinv integrates for the fit."""
    t = Setting(spin, 1000.0, 1.2, alpha).times()
    m = malinv.load_missile("report-typical")
    base = {"alpha": alpha, "phase": 0.0, "spin": spin}
    steps = {"alpha": rel * alpha, "phase": rel, "spin": rel * max(1.0, abs(spin))}
    columns = []
    for name, h in steps.items():
        up = malinv.simulate(m, t=t, **dict(base, **{name: base[name] + h}))
        down = malinv.simulate(m, t=t, **dict(base, **{name: base[name] - h}))
        columns.append(np.concatenate([up.x - down.x, up.y - down.y]) / (2 * h))
    jac = np.column_stack(columns)
    cov = (0.02 * INCH_M) ** 2 * np.linalg.inv(jac.T @ jac)
    return dict(zip(steps, np.sqrt(np.diag(cov)), strict=True))


@pytest.fixture(scope="module")
def fd_bounds():
    return {spin: finite_difference_bound(spin) for spin in SPINS}


def test_no_spin_is_most_precise_as_the_report_concluded(plan, fd_bounds):
    bound = {p["spin"]: p["crb"]["alpha"] for p in plan.precision}
    assert min(bound, key=bound.get) == 0
    assert all(bound[a] < bound[b] for a, b in zip([0, 2, 5, 10], [2, 5, 10, 15], strict=True))
    # The scale: about 2e-8 rad at 0 rev/s and 4e-6 rad at 15 rev/s.
    assert fd_bounds[0]["alpha"] == pytest.approx(2.3042e-8, rel=1e-4)
    assert fd_bounds[15]["alpha"] == pytest.approx(4.2022e-6, rel=1e-4)


def test_the_precision_is_the_bound_of_finite_difference_tracks(plan, fd_bounds):
    """At every spin of the plan, each parameter's bound equals the finite-difference
    one to 5e-7 (measured: at most 1.3e-7, the differences' truncation at 15 rev/s;
    it falls as the step squared)."""
    for p in plan.precision:
        fd = fd_bounds[p["spin"]]
        assert set(p["crb"]) == set(fd)
        for name, value in p["crb"].items():
            assert value == pytest.approx(fd[name], rel=5e-7), (p["spin"], name)
    s = Setting(5.0, 1000.0, 1.2, 1e-3)
    direct = cramer_rao(s.times(), s.values(), 0.02 * INCH_M, "report-typical")
    assert direct == next(p["crb"] for p in plan.precision if p["spin"] == 5)


def _bias(plan, spin, term):
    return next(b for b in plan.budget[spin] if b.term == term).bias


def test_a_one_percent_thrust_error_reads_alpha_two_percent_high(plan):
    for spin in (0, 5, 15):
        b = _bias(plan, spin, "thrust_level")
        # alpha T^2 is what the track sees (the report's law): 1.01^2 - 1 = 2.01%
        # (measured: to 1.7e-7 of it, the law's sine at 1 mrad).
        assert b["alpha"] / 1e-3 == pytest.approx(1.01**2 - 1, rel=1e-6)


def test_a_turned_camera_moves_the_phase_by_its_angle_and_nothing_else(plan):
    for spin in (0, 5):
        b = _bias(plan, spin, "camera_rotation")
        assert b["phase"] == pytest.approx(math.radians(1.0), rel=1e-6)
        assert abs(b["alpha"]) < 1e-12 and abs(b["spin"]) < 1e-9


def test_a_camera_scale_error_scales_alpha(plan):
    """A 0.5% scale reads alpha 0.5% high where the track is linear in alpha (at 5
    and 15 rev/s, to 7e-5 and 2e-6 of it; not without spin, where the nutation is
    large)."""
    for spin in (5, 15):
        assert _bias(plan, spin, "camera_scale")["alpha"] / 1e-3 == pytest.approx(0.005, rel=1e-4)


def test_the_roll_inertia_does_not_matter_without_spin(plan):
    assert _bias(plan, 0, "roll_inertia") == {"alpha": 0.0, "phase": 0.0, "spin": 0.0}


@pytest.mark.slow
def test_the_budget_is_where_a_full_fit_lands():
    """The local fit from the truth is the global optimum of the perturbed track (the
    noise-free track's misfit is flagged, which sends the fit's search over the whole
    spin range: 5 s)."""
    from malinv.planning.design import perturbed

    m = malinv.load_missile("report-typical")
    alone = {t.name: 0.0 for t in BUDGET if t.name != "transverse_inertia"}
    plan = design(m, spins=[5.3], alphas=[3e-3], phase=0.7, sizes=alone)
    true_missile, _, _ = perturbed(m, "transverse_inertia", 0.01)
    run = malinv.simulate(true_missile, 3e-3, 0.7, 5.3)
    full = malinv.fit(run.to_track(), missile=m, fixed=BALANCED)
    bias = _bias(plan, 5.3, "transverse_inertia")
    assert full.value("alpha") - 3e-3 == pytest.approx(bias["alpha"], rel=1e-4, abs=1e-12)
    assert full.value("spin") - 5.3 == pytest.approx(bias["spin"], rel=1e-4, abs=1e-10)


def test_the_verdict_names_the_dominant_term():
    quiet = design(spins=[0], alphas=[1e-3], noise_in=0.02)
    assert quiet.verdict[0]["dominant"] == "thrust_level"
    assert quiet.verdict[0]["text"].startswith("thrust-limited: thrust level gives")
    noisy = design(spins=[15], alphas=[1e-3], noise_in=2.0, sizes={"cg_offset": 0.0})
    assert noisy.verdict[15]["dominant"] == "camera noise"
    assert noisy.verdict[15]["text"].startswith("camera-limited")
    crb = noisy.precision[0]["crb"]["alpha"]
    terms = [crb] + [abs(b.bias["alpha"]) for b in noisy.budget[15]]
    assert noisy.verdict[15]["total_alpha"] == pytest.approx(math.sqrt(sum(v * v for v in terms)))


def test_the_excursion_is_the_simulated_tracks_and_the_ring_is_checked():
    no_budget = {t.name: 0.0 for t in BUDGET}  # the excursion does not depend on it
    plan = design(spins=[3.0, 12.0], alphas=[1e-3, 3e-3], ring_radius_in=6.0, sizes=no_budget)
    for spin in (3.0, 12.0):
        run = malinv.simulate("report-typical", 3e-3, 0.0, spin)
        radius = np.hypot(run.x, run.y) / INCH_M
        e = plan.excursion[spin]
        assert e["max_excursion_in"] == pytest.approx(radius.max(), rel=1e-12)
        assert e["max_nutation_rad"] == pytest.approx(run.theta.max(), rel=1e-12)
        hit = run.t[np.argmax(radius >= 6.0)] if (radius >= 6.0).any() else None
        assert e["hits_ring_at_s"] == hit
    assert plan.excursion[3.0]["hits_ring_at_s"] is not None
    fast = malinv.simulate("report-typical", 3e-3, 0.0, 12.0)
    clearance = 6.0 - np.hypot(fast.x, fast.y).max() / INCH_M
    assert plan.excursion[12.0]["clearance_in"] == pytest.approx(clearance, rel=1e-12)
    assert clearance > 0
    assert "hits the 6 in ring" in plan.verdict[3.0]["text"]


def test_design_runs_on_a_users_missile_file(tmp_path):
    text = (MISSILES / "report-typical.toml").read_text()
    path = tmp_path / "mine.toml"
    path.write_text(text.replace('name = "report-typical"', 'name = "mine"'))
    plan = design(str(path), spins=[5.0])
    assert plan.missile == "mine" and len(plan.budget[5.0]) == len(BUDGET)


def test_the_command_line_writes_json_and_a_plot(tmp_path, capsys, saved_figures):
    out, png = tmp_path / "d.json", tmp_path / "d.png"
    code = main(["design", "--spin", "0:10:5", "--rate", "500,1000", "--alpha", "0.001",
                 "--ring-radius", "6", "--budget-at", "5", "-o", str(out),
                 "--plot", str(png)])  # fmt: skip
    assert code == 0
    text = capsys.readouterr().out
    assert "Error budget at 5 rev/s" in text and "verdict:" in text
    assert "Error budget at 0 rev/s" not in text and "Error budget at 10 rev/s" not in text
    data = json.loads(out.read_text())
    assert len(data["precision"]) == 6 and [b["spin"] for b in data["budget"]] == [5]
    # The figure draws the JSON's numbers: the bound against spin per frame rate, and
    # the first spin's budget as bars (urad), the camera's bound first.
    (fig,) = saved_figures
    assert_drawn(png, fig, 110)
    ax_crb, ax_budget = fig.axes
    assert ax_crb.get_xlabel() == "initial spin [rev/s]"
    assert ax_crb.get_ylabel() == "bound on alpha [urad]"
    # Per frame rate: the design's bound, then dashed and dotted the unbalance
    # estimated and fixed; the markers: spin before the ignition.
    assert [x for x in legend_labels(ax_crb) if "Hz" in x] == ["500 Hz, 1.2 s", "1000 Hz, 1.2 s"]
    lines = {ln.get_label(): ln for ln in ax_crb.get_lines()}
    for rate in (500, 1000):
        rows = [p for p in data["precision"] if p["rate_hz"] == rate]
        dashed = [ln for ln in ax_crb.get_lines() if ln.get_linestyle() == "--"]
        assert any(ln.get_ydata().tolist() == pytest.approx(
            [p["alpha_bound"]["unbalance_free"] * 1e6 for p in rows]) for ln in dashed)  # fmt: skip
    solid = [lines[f"{rate} Hz, 1.2 s"] for rate in (500, 1000)]
    for line, rate in zip(solid, (500, 1000), strict=True):
        rows = [p for p in data["precision"] if p["rate_hz"] == rate]
        assert line.get_xdata().tolist() == [0, 5, 10]
        np.testing.assert_allclose(line.get_ydata(), [p["crb"]["alpha"] * 1e6 for p in rows],
                                   rtol=1e-12)  # fmt: skip
    assert ax_budget.get_xlabel() == "|bias of alpha| [urad] (the camera: its bound)"
    assert legend_labels(ax_budget) == [
        "camera noise (bound)",
        "bias, alpha read high",
        "bias, alpha read low",
        "shows in the goodness of fit",
    ]
    terms = data["budget"][0]["terms"]
    first = next(p for p in data["precision"] if p["spin"] == 5 and p["rate_hz"] == 500)
    values = [first["crb"]["alpha"] * 1e6] + [abs(b["bias"]["alpha"]) * 1e6 for b in terms]
    floor = 1e-4 * max(values)
    widths = [bar.get_width() for bar in ax_budget.patches]
    np.testing.assert_allclose(widths, np.maximum(values, floor), rtol=1e-12)
    labels = [tick.get_text() for tick in ax_budget.get_yticklabels()]
    assert [lab.split(" (<")[0] for lab in labels] == ["camera noise (bound)"] + [
        b["term"].replace("_", " ") for b in terms
    ]
    assert sum(" (< " in lab for lab in labels) == sum(v < floor for v in values)


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["design", "--spin", "a:b"], "--spin: expected V, A,B,C or LO:HI:STEP"),
        (["design", "--budget", "bogus=1"], "--budget: expected NAME=SIZE"),
        (["design", "--budget", "thrust_level=-1"], "-1 fraction is outside the thrust_level size"),
        (["design", "--alpha", "5"], "--alpha: 5 is outside the malalignment range: from 0 to 0.2"),
        (["design", "--rate", "1e9"], "rate: 1e+09 is outside"),
        (["design", "--missile", "nowhere.toml"], "nowhere.toml"),
        (["study", "--runs", "1"], "--runs: 1 is outside the runs range: from 2 to 100000"),
        (["study", "--perturb", "thrust=0.01"], "--perturb: expected NAME=SIZE"),
        (["study", "--noise-rho", "1"], "--noise-rho: 1 is outside the noise correlation range"),
        (["study", "--offset", "0.3"], "--offset: expected X,Y, got '0.3'"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, needle, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err


@pytest.mark.parametrize("command", ["study", "batch"])
def test_a_scheduler_nobody_listens_on_is_one_line_and_exit_2(command, tmp_path, monkeypatch,
                                                              capsys):  # fmt: skip
    """A real Dask connection to a closed local port (refused at once; Dask retries
    until its timeout, which the CLI sets to 10 s and this test to 0.3 s)."""
    distributed = pytest.importorskip("distributed")
    real = distributed.Client
    monkeypatch.setattr(
        distributed, "Client", lambda address, timeout: real(address, timeout="0.3s")
    )
    address, out = "tcp://127.0.0.1:1", tmp_path / "rows.csv"
    inputs = [str(DATA / "track_5rps.csv"), "-o", str(out)] if command == "batch" else []
    assert main([command, *inputs, "--scheduler", address]) == 2 and not out.exists()
    err = capsys.readouterr().err
    assert err.startswith(f"malinv: error: command line: --scheduler: cannot reach {address}: ")
    assert "after 0.3 s" in err and err.count("\n") == 1


def test_a_study_is_reproducible():
    """The seed fixes every run."""
    a, b, c = (study(spins=[5.3], runs=2, seed=seed) for seed in (3, 3, 4))
    assert a.lines == b.lines and a.lines != c.lines
    assert np.array_equal(a.errors[5.3, "fit"], b.errors[5.3, "fit"])
    assert not np.any(a.errors[5.3, "fit"] == c.errors[5.3, "fit"])


def test_the_thrust_budget_agrees_with_the_monte_carlo():
    """The budget's bias (one noise-free fit) is the mean error of 10 noisy fits of
    the perturbed truth, within 4 of its standard errors; the bias (2% of alpha) is
    about 90 standard errors, so no run's interval holds the truth."""
    plan = design(spins=[5.3], alphas=[3e-3], phase=0.7, sizes={"thrust_level": 0.01})
    mc = study(spins=[5.3], alpha=3e-3, phase=0.7, runs=10, perturb={"thrust_level": 0.01})
    budget = _bias(plan, 5.3, "thrust_level")["alpha"]
    line = mc.line(5.3, "alpha")
    assert line.runs == 10 and line.failed == 0
    assert budget == pytest.approx(3e-3 * (1.01**2 - 1), rel=3e-6)  # 1.3e-6: the law's sine
    assert abs(line.bias - budget) < 4 * line.bias_se, (line.bias, budget, line.bias_se)
    assert line.bias > 50 * line.bias_se and line.coverage == 0.0


def _chi_band(runs: int, level: float = 0.999) -> tuple[float, float]:
    """The ``level`` band of a sample sd over the true sd from ``runs`` normal draws."""
    from scipy.stats import chi2

    dof = runs - 1
    lo, hi = chi2.ppf([(1 - level) / 2, (1 + level) / 2], dof)
    return math.sqrt(lo / dof), math.sqrt(hi / dof)


@pytest.mark.slow
def test_the_bound_matches_the_monte_carlo_scatter():
    mc = study(spins=[0.0, 5.3], alpha=3e-3, phase=0.7, runs=300, workers=2)
    for spin in (0.0, 5.3):
        for name in ("alpha", "phase", "spin"):
            line = mc.line(spin, name)
            assert 0.9 < line.ratio < 1.1, (spin, name, line.ratio)
            assert abs(line.bias) < 4 * line.bias_se
            assert 0.92 < line.coverage < 0.98, (spin, name, line.coverage)
        assert mc.line(spin, "alpha").detected == 1.0


@pytest.mark.slow
def test_the_filter_in_a_study_matches_the_fit():
    mc = study(spins=[5.3], runs=60, estimator="both", workers=2)
    for name in ("alpha", "phase", "spin"):
        f, k = mc.line(5.3, name, "fit"), mc.line(5.3, name, "filter")
        assert abs(k.bias - f.bias) < 0.1 * f.sd and abs(k.sd / f.sd - 1) < 0.05


@pytest.mark.parametrize("size, shows", [(0.001, False), (0.002, True)])
def test_a_term_that_shows_is_the_one_the_goodness_of_fit_flags(size, shows):
    """Five noisy tracks of the perturbed truth, fitted with the nominal model: all
    flagged when the budget says the term shows, none when it does not. The spin is
    searched within 1 rev/s of the truth (a tachometer's range): the fit is the full
    search's (``test_a_narrow_spin_range_finds_the_full_searchs_fit``), at a seventh of
    the cost of a search that a flagged fit sends over the whole range."""
    from malinv.planning.design import perturbed

    m = malinv.load_missile("report-typical")
    alone = {t.name: 0.0 for t in BUDGET if t.name != "thrust_timing"}  # the other terms
    plan = design(m, spins=[7.5], sizes=dict(alone, thrust_timing=size))
    line = next(b for b in plan.budget[7.5] if b.term == "thrust_timing")
    assert line.shows is shows
    run = malinv.simulate(perturbed(m, "thrust_timing", size)[0], 1e-3, 0.0, 7.5)
    # The budget is the balanced fit's (the unbalance held at the missile file's values).
    results = [malinv.fit(run.to_track(0.02, seed), missile=m, spin_range=(6.5, 8.5),
                          fixed={"unbalance": 0}) for seed in range(5)]  # fmt: skip
    assert all(r.goodness.on_bound == () for r in results)
    flagged = [not r.measurement for r in results]
    assert all(flagged) if shows else not any(flagged)


@pytest.mark.slow
def test_a_narrow_spin_range_finds_the_full_searchs_fit():
    """The flagged track of the test above, fitted over the whole spin range and
    over 6.5-8.5 rev/s: the same estimate and the same verdict."""
    from malinv.planning.design import perturbed

    m = malinv.load_missile("report-typical")
    run = malinv.simulate(perturbed(m, "thrust_timing", 0.002)[0], 1e-3, 0.0, 7.5)
    track = run.to_track(0.02, 0)
    full = malinv.fit(track, missile=m, fixed=BALANCED)
    narrow = malinv.fit(track, missile=m, spin_range=(6.5, 8.5), fixed=BALANCED)
    for name in ("alpha", "phase", "spin"):
        assert narrow.value(name) == pytest.approx(full.value(name), rel=1e-8)
    assert full.measurement is narrow.measurement is False
    assert full.goodness.reasons == narrow.goodness.reasons


def test_the_bounds_under_correlated_noise_are_the_dense_formulas():
    from scipy.linalg import toeplitz

    from conftest import nozzle
    from malinv.dynamics.simulation import Setup, default_times
    from malinv.planning.bounds import noise_covariances

    t, sigma, rho = default_times(0.4, 250.0), 0.02 * INCH_M, 0.8
    values = {"alpha": 3e-3, "phase": 0.7, "spin": 5.0}
    names, crb, ls = noise_covariances(t, values, sigma, noise_rho=rho)
    _, jac = nozzle(Setup(malinv.load_missile("report-typical")), t, tuple(names), **values)
    blocks = [jac[:, axis, :] for axis in (0, 1)]
    corr = toeplitz(rho ** np.arange(len(t)))
    info = sum(b.T @ np.linalg.solve(corr, b) for b in blocks) / sigma**2
    bread = np.linalg.inv(sum(b.T @ b for b in blocks))
    sandwich = bread @ (sigma**2 * sum(b.T @ corr @ b for b in blocks)) @ bread
    assert np.allclose(crb, np.linalg.inv(info), rtol=1e-12, atol=0)
    assert np.allclose(ls, sandwich, rtol=1e-12, atol=0)
    assert np.all(np.diag(ls) >= np.diag(crb))  # least squares cannot beat the bound
    _, white, white_ls = noise_covariances(t, values, sigma)
    assert np.array_equal(white, white_ls)


@pytest.mark.parametrize(
    "runs", [pytest.param(8, id="8 runs"), pytest.param(40, id="40 runs", marks=pytest.mark.slow)]
)
def test_a_study_measures_ignition_and_offsets_against_their_truth_in_si(runs):
    """Unbiased within 4 standard errors, the scatter and the reported errors the
    bound's within the 99.9% band of a sample sd of ``runs`` draws: 8 runs catch an
    error of units (inches against metres is a factor 39), 40 check the calibration."""
    free = ("ignition_time", "offset")
    mc = study(spins=[5.0], alpha=3e-3, phase=0.7, runs=runs, seed=5, workers=2,
               ignition_time=0.1, offset_in=(0.3, -0.2), free=free)  # fmt: skip
    lo, hi = _chi_band(runs)
    for name, truth in [("ignition_time", 0.1), ("offset_x", 0.3 * INCH_M),
                        ("offset_y", -0.2 * INCH_M)]:  # fmt: skip
        line = mc.line(5.0, name)
        assert line.truth == truth and line.failed == 0 and line.runs == runs
        assert abs(line.bias) < 4 * line.bias_se, (name, line.bias, line.bias_se)
        assert lo < line.ratio < hi and 1 / hi < line.honesty < 1 / lo, (name, line)


def test_a_studys_correlated_noise_is_ar1_of_the_stated_sd():
    """20 tracks (48,000 noise values): the lag-one correlation within 0.012 of 0.8
    (4 standard errors) and the sd within 3% of 0.02 in (3 standard errors of an
    AR(1) sample of that size)."""
    from malinv.planning.design import true_track
    from malinv.planning.study import tracks_for

    m, setting = malinv.load_missile("report-typical"), Setting(5.0, 1000.0, 1.2, 3e-3)
    _, x, y = true_track(m, setting, {})
    tracks = tracks_for(m, setting, 0.02, 20, 1, 0, {}, noise_rho=0.8)
    noise = np.concatenate([np.stack([k.x - x, k.y - y]) for k in tracks])
    lag1 = np.mean(noise[:, 1:] * noise[:, :-1]) / np.mean(noise**2)
    assert abs(lag1 - 0.8) < 0.012 and abs(noise.std() / (0.02 * INCH_M) - 1) < 0.03
    lag2 = np.mean(noise[:, 2:] * noise[:, :-2]) / np.mean(noise**2)
    assert abs(lag2 - 0.64) < 0.02  # AR(1): rho^2 at lag two


@pytest.mark.slow
def test_under_correlated_noise_only_the_hac_intervals_cover():
    mc = study(spins=[5.0], alpha=3e-3, phase=0.0, runs=40, seed=2, workers=2, noise_rho=0.8)
    for name in ("alpha", "phase", "spin"):
        line = mc.line(5.0, name)
        assert line.ls_sd > line.crb  # correlated noise: least squares is not efficient
        assert line.honesty < 0.5 and line.coverage < 0.75, (name, line)
        assert 0.7 < line.mean_stderr_hac / line.sd < 1.3, (name, line)
        assert line.coverage_hac > 0.8, (name, line)
