"""Every text report of malinv, in one place (in the manner of lmfit's ``fit_report``).

- :func:`fit_report`, :func:`filter_report`: an estimate, readable at a glance: the
  verdict first, then the statistics, the parameters with their units, the
  correlations and the warnings (the filter's report is the fit's with the filter's
  line after the verdict); :func:`follow_line`: the filter's estimate while it
  follows a live log;
- :func:`design_report`, :func:`study_report`: a planned test and its Monte Carlo;
- :func:`batch_report`, :func:`batch_failures`: a batch's summary and its failures.

The results' ``report()`` methods call these. This module reads results by their
documented fields and imports nothing of the estimators or the planning, so that
every layer's result can use it.
"""

from __future__ import annotations

import math

from ..parameters import PARAMETERS, is_length
from ..units import INCH_M, LBF_N

# Text display units: alpha in mrad reads better; the JSON stays in rad.
_DISPLAY = {"alpha": (1e3, "mrad"), "tilt_x": (1e3, "mrad"), "tilt_y": (1e3, "mrad")}
_RELATIVE = ("alpha", "spin", "thrust_scale")


def _fmt(value: float, digits: int = 6) -> str:
    return f"{value:.{digits}g}"


def _p(p: float) -> str:
    return "p < 1e-300" if p == 0 else f"p = {p:.2g}"


def verdict(result) -> str:
    """One line: is this a measurement, and was a malalignment detected?"""
    r = result
    det = r.detection
    if r.goodness is not None and not r.goodness.ok:
        return "NOT A MEASUREMENT: the model does not describe this track (see the warnings)"
    if not r.converged:
        return "NOT A MEASUREMENT: the estimator did not converge"
    if r.doubts:
        return "NOT A MEASUREMENT: " + r.doubts[0].split(", so the values")[0].rstrip(".")
    if det is None:
        return "measurement (alpha fixed: no detection test)"
    if det.threshold is None:
        return "no information on alpha in this track"
    if det.detected:
        ambiguous = (
            f"; spin AMBIGUOUS ({len(r.spin_candidates)} candidates, see the warnings)"
            if r.spin_candidates
            else ""
        )
        return (
            f"malalignment DETECTED ({_p(det.p_value)}, likelihood ratio "
            f"{det.statistic:.4g} > {det.threshold:.3g}){ambiguous}"
        )
    limit = (
        "" if det.alpha_upper95 is None else f": alpha < {det.alpha_upper95 * 1e3:.3g} mrad (95%)"
    )
    return f"NO malalignment detected ({_p(det.p_value)}){limit}"


def _work(r) -> str:
    if r.estimator == "ukf":
        return f"{r.n_starts} filter pass{'es' if r.n_starts != 1 else ''}"
    return (
        f"{r.n_starts} local fit{'s' if r.n_starts != 1 else ''}, {r.n_evaluations} model "
        "evaluations"
    )


# A load cell's units as a log names them (lower case), shown and in N.
_FORCE_UNITS = {"lbf": ("lbf", LBF_N), "lb": ("lb", LBF_N), "n": ("N", 1.0), "kn": ("kN", 1e3)}


def force_in_log_unit(th: dict, newtons: float) -> str:
    """A force of a measured thrust's record (``thrust`` of a result), in the log's
    own thrust unit (N when the record names none): ``"1.23 lbf"``."""
    unit, factor = _FORCE_UNITS.get(str(th.get("unit", "n")).lower(), ("N", 1.0))
    return f"{newtons / factor:.3g} {unit}"


def _thrust_lines(r) -> list[str]:
    th = r.thrust
    lines = []
    if th.get("source") == "measured":
        lines.append(
            f"  thrust: the load cell's (the missile's curve x {th['level']:.4f}, time x "
            f"{th['stretch']:.4f}, onset {th['onset_s']:.4f} s; load-cell noise "
            f"{force_in_log_unit(th, th['load_cell_sigma_n'])} in the stderr)"
        )
    if r.metadata:
        lines.append("  log: " + ", ".join(f"{k} {v}" for k, v in r.metadata.items()))
    return lines


def fit_report(result, correlation_threshold: float = 0.5) -> str:
    """Text report of a :class:`~malinv.estimation.result.FitResult`.

    The verdict (measurement or not, detection), fit statistics (chi-square,
    reduced chi-square, AIC, BIC), each parameter +/- its standard error with its unit
    and (for alpha, spin and thrust_scale) the relative error in percent, the 95%
    interval (and the one corrected for correlated residuals), correlations above
    ``correlation_threshold``, and the warnings.
    """
    return _join([*_header(result), *_body(result, correlation_threshold)])


def filter_report(result, correlation_threshold: float = 0.5) -> str:
    """Text report of a :class:`~malinv.estimation.filtering.FilterResult`: the fit's
    report of the filter's final estimate, with the filter's passes and its mean
    normalised innovation squared (NIS) against the band of a consistent filter after
    the verdict."""
    r = result
    lo, hi = r.nis_band
    passes = f"{r.n_starts} pass{'es' if r.n_starts != 1 else ''}"
    last = " (the last re-centred on the one before)" if len(r.pass_summaries) > 1 else ""
    line = (
        f"  unscented Kalman filter, {passes}{last}; mean NIS {r.mean_nis:.3f} (95% band for a "
        f"consistent filter {lo:.3f} to {hi:.3f})"
    )
    return _join([*_header(r), line, *_body(r, correlation_threshold)])


def follow_line(result) -> str:
    """One line of a filter's estimate while it follows a log: the last sample's time,
    the samples so far, and each free parameter +/- its standard error (alpha's 95%
    upper limit when no malalignment is detected yet, and ``--`` for what the data do
    not determine), then ``NOT A MEASUREMENT`` when it is not one."""
    parts = []
    det = result.detection
    for name in result.history.values:
        est = result.parameters[name]
        factor, unit = _DISPLAY.get(name, (1.0, est.unit))
        if name == "alpha" and det is not None and not det.detected and det.alpha_upper95:
            parts.append(f"alpha < {det.alpha_upper95 * factor:.3g} {unit} (not detected)")
        elif est.identifiable is False:
            parts.append(f"{name} --")
        else:
            se = "" if est.stderr is None else f" +/- {est.stderr * factor:.3g}"
            parts.append(f"{name} {est.value * factor:.6g}{se} {unit}")
    flag = "" if result.measurement else "; NOT A MEASUREMENT"
    return f"t = {result.t[-1]:.4f} s, {result.n_samples} samples: " + ", ".join(parts) + flag


def _balancer(name: str, v: dict) -> str:
    angle = (
        f" at {v['angle_deg']:.1f} +/- {v['angle_stderr_deg']:.2g} deg"
        if v["angle_deg"] is not None
        else ""
    )
    return (
        f"    {name:<18} {_fmt(v['magnitude'], 4):>10} +/- {_fmt(v['magnitude_stderr'], 2):<8} "
        f"{v['unit']:<7}{angle}"
    )


def _unbalance_lines(r) -> list[str]:
    """The start model and the unbalance in a balancing machine's units (ISO 21940:
    static and couple unbalance, magnitude and angle from x' toward y')."""
    u = getattr(r, "unbalance", None)
    if u is None:
        return []
    start = getattr(r, "start", "straight")
    lines = [
        f"  start of the track: {start} (the most likely start model)",
        "  unbalance, as a balancing machine states it (angle from x' toward y'):",
        _balancer("static unbalance", u["static"]),
        _balancer("couple unbalance", u["couple"]),
    ]
    eq = u.get("equivalent_static")
    if eq is not None:
        lines.append(_balancer("equivalent static", eq) + "  (what the data determine)")
    return lines


def _join(lines: list[str]) -> str:
    return "\n".join(line.rstrip() for line in lines)


def _header(r) -> list[str]:
    """The estimator, the track, the verdict and, against a spec, the acceptance."""
    lines = [
        f"malinv {'filter' if r.estimator == 'ukf' else 'fit'} of {r.source or 'a track'}: "
        f"missile {r.missile}, {r.units} units, {r.loss} loss",
        f"  {verdict(r)}",
    ]
    a = r.acceptance
    if a is not None:
        lines.append(f"  acceptance: {a.verdict} against the spec alpha < {a.spec * 1e3:.4g} mrad "
                     f"({a.reason})")  # fmt: skip
    return lines


def _body(r, correlation_threshold: float) -> list[str]:
    """The statistics, the parameters, the correlations and the warnings."""
    hac_column = any(e.ci95_hac is not None for e in r.parameters.values())
    lines = [
        f"  {r.n_samples} samples, t = {r.t[0]:.4g} to {r.t[-1]:.4g} s, "
        f"{r.n_dropouts} dropout{'s' if r.n_dropouts != 1 else ''} skipped",
        f"  {'converged' if r.converged else 'NOT CONVERGED'} ({_work(r)}); rms residual "
        f"{_fmt(r.rms_residual, 4)} {r.length_unit}; noise sigma {_fmt(r.noise_sigma, 4)} "
        f"{r.length_unit}",
        f"  chi-square {_fmt(r.chisqr, 5)} {r.chisqr_unit}, reduced {_fmt(r.redchi, 5)} "
        f"{r.chisqr_unit}, dof {r.dof}, AIC {r.aic:.1f}, BIC {r.bic:.1f}",
        *_thrust_lines(r),
        "",
        f"  {'parameter':<14} {'value':>12} {'stderr':>12}  {'unit':<6} {'rel.':>8}   "
        f"{'95% interval':<27} {'95%, correlated residuals' if hac_column else '':<27}",
    ]
    for name in PARAMETERS:
        est = r.parameters[name]
        factor, unit = _DISPLAY.get(name, (1.0, est.unit))
        value = est.value * factor
        if not est.free:
            lines.append(f"  {name:<14} {_fmt(value):>12} {'(fixed)':>12}  {unit:<6}")
            continue
        if not est.identifiable:
            lines.append(
                f"  {name:<14} {_fmt(value):>12} {'--':>12}  {unit:<6} {'':>8}   "
                "not determined by these data"
            )
            continue
        se = est.stderr * factor
        # Relative errors mean something for magnitudes, not for angles or positions.
        relative = name in _RELATIVE and est.value != 0
        rel = f"{100 * est.stderr / abs(est.value):.3g} %" if relative else ""
        lo, hi = (v * factor for v in est.ci95)
        interval = f"[{_fmt(lo)}, {_fmt(hi)}]"
        hac = ""
        if est.ci95_hac is not None:
            hlo, hhi = (v * factor for v in est.ci95_hac)
            hac = f"[{_fmt(hlo)}, {_fmt(hhi)}]"
        lines.append(
            f"  {name:<14} {_fmt(value):>12} {'+/- ' + _fmt(se, 3):>12}  {unit:<6} {rel:>8}   "
            f"{interval:<27} {hac:<27}"
        )
    phase = r.parameters["phase"]
    if phase.free and phase.identifiable:
        lines.append(f"  (phase = {math.degrees(phase.value):.2f} deg)")
    lines.extend(_unbalance_lines(r))
    corr = []
    names = list(r.correlation.names)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            c = r.correlation[a, b]
            if abs(c) >= correlation_threshold:
                corr.append(f"{a}-{b} {c:+.3f}")
    lines.append("")
    lines.append(
        f"  correlations above {correlation_threshold:g}: " + (", ".join(corr) if corr else "none")
    )
    if r.hac_bandwidth is not None:
        lines.append(f"  correlated-residual intervals: Newey-West, {r.hac_bandwidth} lags")
    if r.detection is not None and r.detection.threshold is not None:
        d = r.detection
        extent = (
            ""
            if "Monte Carlo" in d.method
            else (f"; L1 {d.search_length:.4g}, L2 {d.search_area:.4g}")
        )
        lines.append(f"  detection: {d.method}{extent}")
    for text in r.warnings:
        lines.append(f"  warning: {text}")
    return lines


def design_report(result) -> str:
    """Text report of a :class:`~malinv.planning.design.DesignResult`: the precision
    table, each budget spin's error budget and verdict, and the excursion."""
    r = result
    show = {"alpha": (1e6, "urad"), "phase": (1e3, "mrad"), "spin": (1.0, "rev/s")}
    lines = [
        f"malinv design: missile {r.missile}, camera noise {r.noise_in:g} in, free "
        f"{', '.join(r.free)}",
        "",
        "Precision (Cramér-Rao bound, one standard deviation):",
        "",
    ]
    head = ["spin [rev/s]", "rate [Hz]", "duration [s]", "alpha [mrad]"]
    for n in r.free:
        factor, unit = show.get(n, (1.0, "SI"))
        head.append(f"sd {n} [{unit}]")
    lines.append("  " + "  ".join(f"{h:>14}" for h in head))
    for p in r.precision:
        cells = [
            f"{p['spin']:g}",
            f"{p['rate_hz']:g}",
            f"{p['duration_s']:g}",
            f"{p['alpha'] * 1e3:g}",
        ]
        for n in r.free:
            factor, _ = show.get(n, (1.0, ""))
            cells.append(f"{p['crb'][n] * factor:.3g}")
        lines.append("  " + "  ".join(f"{c:>14}" for c in cells))
    lines += ["", "Alpha's bound with the unbalance estimated and with it fixed (known):", ""]
    bound_head = [*head[:4], "estimated [urad]", "fixed [urad]", "ratio"]
    lines.append("  " + "  ".join(f"{h:>14}" for h in bound_head))
    for p in r.precision:
        b = p["alpha_bound"]
        cells = [f"{p['spin']:g}", f"{p['rate_hz']:g}", f"{p['duration_s']:g}",
                 f"{p['alpha'] * 1e3:g}", f"{b['unbalance_free'] * 1e6:.3g}",
                 f"{b['unbalance_fixed'] * 1e6:.3g}",
                 f"{b['unbalance_free'] / b['unbalance_fixed']:.3g}"]  # fmt: skip
        lines.append("  " + "  ".join(f"{c:>14}" for c in cells))
    for spin, budget in r.budget.items():
        v = r.verdict[spin]
        lines += [
            "",
            f"Error budget at {spin:g} rev/s (bias when the fit assumes the nominal value):",
            "",
        ]
        lines.append(
            f"  {'term':<20} {'size':>14}  {'alpha [urad]':>13} {'phase [mrad]':>13} "
            f"{'spin [rev/s]':>13} {'misfit [in]':>12}"
        )
        crb = next(p["crb"] for p in r.precision if p["spin"] == spin)
        lines.append(
            f"  {'camera noise (bound)':<20} {r.noise_in:>11g} in  "
            f"{crb['alpha'] * 1e6:>13.3g} {crb['phase'] * 1e3:>13.3g} "
            f"{crb['spin']:>13.3g}"
        )
        for b in budget:
            size = f"{b.size:g} {b.unit}" if b.unit != "fraction" else f"{100 * b.size:g} %"
            mark = " shows" if b.shows else ""
            lines.append(
                f"  {b.term:<20} {size:>14}  {b.bias['alpha'] * 1e6:>+13.3g} "
                f"{b.bias['phase'] * 1e3:>+13.3g} {b.bias['spin']:>+13.3g} "
                f"{b.misfit_in:>12.2g}{mark}"
            )
            if b.bias_estimated is not None:
                e = b.bias_estimated
                lines.append(
                    f"  {'  unbalance estimated':<20} {'':>14}  {e['alpha'] * 1e6:>+13.3g} "
                    f"{e['phase'] * 1e3:>+13.3g} {e['spin']:>+13.3g}"
                )
        lines += [
            "",
            f"  ('shows': the misfit is above {r.shows:g} of the camera noise, and the fit's "
            "goodness of fit flags the track)",
            f"  verdict: {v['text']}",
        ]
        rows = r.pre_ignition.get(spin, [])
        if rows:
            lines += ["", f"  Spin before the ignition at {spin:g} rev/s (the track starts "
                      "that long before it): alpha's bound [urad]", ""]  # fmt: skip
            lines.append(f"  {'before [s]':>12} {'estimated':>12} {'fixed':>12} {'ratio':>8}")
            for row in rows:
                free, fixed = row["unbalance_free"], row["unbalance_fixed"]
                lines.append(f"  {row['before_s']:>12g} {free * 1e6:>12.3g} {fixed * 1e6:>12.3g} "
                             f"{free / fixed:>8.3g}")  # fmt: skip
    lines += ["", "Excursion at the largest alpha:", ""]
    for spin, e in r.excursion.items():
        text = (
            f"  {spin:g} rev/s, alpha {e['alpha'] * 1e3:g} mrad: nozzle up to "
            f"{e['max_excursion_in']:.3g} in from the pivot's line (at {e['at_s']:.3g} s), "
            f"nutation up to {e['max_nutation_rad']:.3g} rad"
        )
        if r.ring_radius_in is not None:
            if e["hits_ring_at_s"] is None:
                text += f"; clears the {r.ring_radius_in:g} in ring by {e['clearance_in']:.3g} in"
            else:
                text += f"; HITS the {r.ring_radius_in:g} in ring at {e['hits_ring_at_s']:.3g} s"
        lines.append(text)
    return "\n".join(lines)


def study_report(result) -> str:
    """Text table of a :class:`~malinv.planning.study.StudyResult`: per design point,
    estimator and parameter, the bias, the scatter against the bound, the reported
    standard error over the scatter, the coverage (Newey-West too when the noise is
    correlated), the detection rate and the failures; in the units of the study's
    options (lengths in inches, as its offset and noise; the lines hold SI)."""
    s = result.settings
    perturb = ", ".join(f"{k} {v:g}" for k, v in s["perturb"].items()) or "none"
    rho = s.get("noise_rho", 0.0)
    noise_kind = f" AR(1) rho {rho:g}" if rho else ""
    out = [
        f"malinv study: missile {result.missile}, alpha {s['alpha'] * 1e3:g} mrad, phase "
        f"{s['phase']:g} rad, {s['rate_hz']:g} Hz for {s['duration_s']:g} s, noise "
        f"{s['noise_in']:g} in{noise_kind}, {s['runs']} runs per point, seed {s['seed']}; "
        f"truth perturbed: {perturb}",
        "",
        f"  {'spin':>6} {'estimator':<9} {'parameter':<13} {'bias':>11} {'+/-':>10} "
        f"{'sd':>10} {'bound':>10} {'sd/bound':>8} {'se/sd':>6} {'cover95':>7} "
        + (f"{'HAC se/sd':>9} {'HAC cov':>7} " if rho else "")
        + f"{'detect':>6} {'failed':>6}",
    ]
    for x in result.lines:
        hac = ""
        if rho:  # the Newey-West intervals, made for correlated noise
            hac = f"{x.mean_stderr_hac / x.sd:>9.3f} {100 * x.coverage_hac:>6.1f}% "
        k = 1.0 / INCH_M if is_length(x.parameter) else 1.0  # lengths in the options' inches
        out.append(
            f"  {x.spin:>6g} {x.estimator:<9} {x.parameter:<13} {k * x.bias:>11.3g} "
            f"{k * x.bias_se:>10.2g} {k * x.sd:>10.3g} {k * x.crb:>10.3g} {x.ratio:>8.3f} "
            f"{x.honesty:>6.3f} {100 * x.coverage:>6.1f}% {hac}{100 * x.detected:>5.0f}% "
            f"{x.failed:>6d}"
        )
    out.append("")
    out.append("  (alpha, phase and tilts in rad, spin in rev/s, offsets and CG offsets in in as "
               "--offset and --noise, times in s)")  # fmt: skip
    return "\n".join(out)


def batch_report(result, output: str | None = None) -> str:
    """One line of a :class:`~malinv.batch.BatchResult`: how many tracks, how many
    succeeded and failed, and where the rows are (``output``, when given)."""
    where = "" if output is None else f"; rows in {output}"
    return f"{len(result.rows)} tracks: {len(result.ok)} ok, {len(result.failed)} failed{where}"


def batch_failures(result) -> list[str]:
    """One line per failed track of a :class:`~malinv.batch.BatchResult`: the track
    and its error (the track named once)."""
    lines = []
    for row in result.failed:
        where = "" if row["error"].startswith(row["track"]) else f"{row['track']}: "
        lines.append(f"{where}{row['error']}")
    return lines
