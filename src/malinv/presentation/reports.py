"""Plain-text reports of fit results, readable at a glance (in the manner of lmfit's
``fit_report``): the verdict first, then the statistics, the parameters with their
units, the correlations and the warnings."""

from __future__ import annotations

import math

from ..parameters import PARAMETERS

# Text display units: alpha in mrad reads better; the JSON stays in rad.
_DISPLAY = {"alpha": (1e3, "mrad")}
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
        return (
            f"malalignment DETECTED ({_p(det.p_value)}, likelihood ratio "
            f"{det.statistic:.4g} > {det.threshold:.3g})"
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


def _thrust_lines(r) -> list[str]:
    th = r.thrust
    lines = []
    if th.get("source") == "measured":
        lines.append(
            f"  thrust: the load cell's (the missile's curve x {th['level']:.4f}, time x "
            f"{th['stretch']:.4f}, onset {th['onset_s']:.4f} s; load-cell noise "
            f"{th['load_cell_sigma_n']:.3g} N in the stderr)"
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
    r = result
    hac_column = any(e.ci95_hac is not None for e in r.parameters.values())
    lines = [
        f"malinv {'filter' if r.estimator == 'ukf' else 'fit'} of {r.source or 'a track'}: "
        f"missile {r.missile}, {r.units} units, {r.loss} loss",
        f"  {verdict(r)}",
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
    return "\n".join(line.rstrip() for line in lines)
