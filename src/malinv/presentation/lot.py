"""The lot report: one self-contained HTML page of a lot of motors (``malinv lot``).

:func:`lot_html` draws a :class:`malinv.lot.Lot` (read by its documented fields) as a
page with nothing outside it (the figures are inlined PNGs, the style inline): the
verdict counts, the lot's tolerance bound, every motor's alpha with its one-sided 95%
limits against the spec, the spread of alpha over the measured motors, the motors
that are not measurements with the reason, and every motor's row.
"""

from __future__ import annotations

import base64
import html
import io
import math

import numpy as np

from .plots import DPI, _figure

COLOURS = {"PASS": "#2e7d32", "FAIL": "#c62828", "INCONCLUSIVE": "#ef6c00"}
_STYLE = """
body { font-family: sans-serif; margin: 2em auto; max-width: 1000px; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 1.6em; }
table { border-collapse: collapse; margin: 0.6em 0; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.6em; text-align: left; font-size: 0.9em; }
td.n { text-align: right; font-variant-numeric: tabular-nums; }
.PASS { color: #2e7d32; font-weight: bold; } .FAIL { color: #c62828; font-weight: bold; }
.INCONCLUSIVE { color: #ef6c00; font-weight: bold; }
img { max-width: 100%; } p.note { font-size: 0.9em; color: #555; }
"""


def _mrad(value: float | None, digits: int = 4) -> str:
    return "" if value is None or not math.isfinite(value) else f"{value * 1e3:.{digits}g}"


def _png(fig) -> str:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=DPI)
    return base64.b64encode(buffer.getvalue()).decode("ascii")


def motors_figure(lot):
    """Every motor's alpha (mrad) with its one-sided 95% limits, coloured by its
    verdict, against the spec and the lot's tolerance bound."""
    fig = _figure(figsize=(9.0, 4.0))
    ax = fig.subplots()
    shown = set()
    for k, m in enumerate(lot.motors):
        if m.alpha is None:
            continue
        verdict = m.acceptance.verdict if m.acceptance is not None else None
        colour = COLOURS.get(verdict, "C0") if m.measurement else "0.6"
        label = (verdict or "measured") if m.measurement else "not a measurement"
        low = m.lower95 if m.lower95 is not None else m.alpha
        high = m.upper95 if m.upper95 is not None else m.alpha
        err = [[(m.alpha - low) * 1e3], [(high - m.alpha) * 1e3]]
        ax.errorbar(k + 1, m.alpha * 1e3, yerr=np.clip(err, 0, None), fmt="o", ms=5, capsize=3,
                    color=colour, mfc=colour if m.measurement else "white",
                    label=None if label in shown else label)  # fmt: skip
        shown.add(label)
    if lot.spec is not None:
        ax.axhline(lot.spec * 1e3, color="k", ls="--", lw=1.2, label=f"spec {_mrad(lot.spec)} mrad")
    if math.isfinite(lot.tolerance_upper):
        ax.axhline(lot.tolerance_upper * 1e3, color="C4", ls=":", lw=1.4,
                   label="lot tolerance bound (95% / 95%)")  # fmt: skip
    ax.set_xlabel("motor (row of the results)")
    ax.set_ylabel("alpha [mrad]")
    ax.set_title("Each motor's alpha and its one-sided 95% limits")
    ax.set_xlim(0.3, len(lot.motors) + 0.7)
    ax.set_ylim(bottom=0.0)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return fig


def spread_figure(lot):
    """The measured motors' alphas (mrad): a histogram, the normal of their mean and
    standard deviation, the tolerance bound and the spec."""
    fig = _figure(figsize=(9.0, 3.6))
    ax = fig.subplots()
    values = np.array(lot.measured) * 1e3
    if values.size:
        ax.hist(values, bins=max(5, min(30, values.size // 2)), color="C0", alpha=0.6,
                label=f"measured motors ({values.size})")  # fmt: skip
    if math.isfinite(lot.sd) and lot.sd > 0:
        x = np.linspace(max(0.0, values.min() - 3 * lot.sd * 1e3), values.max() + 4 * lot.sd * 1e3)
        width = np.ptp(values) / max(5, min(30, values.size // 2)) if np.ptp(values) else 1.0
        pdf = np.exp(-0.5 * ((x - lot.mean * 1e3) / (lot.sd * 1e3)) ** 2) / (
            lot.sd * 1e3 * math.sqrt(2 * math.pi)
        )
        ax.plot(x, pdf * values.size * width, color="C0", lw=1.2, label="normal fit")
        ax.axvline(lot.mean * 1e3, color="C1", lw=1.2, label=f"mean {_mrad(lot.mean)} mrad")
        ax.axvline(lot.tolerance_upper * 1e3, color="C4", ls=":", lw=1.6,
                   label=f"tolerance bound {_mrad(lot.tolerance_upper)} mrad")  # fmt: skip
    if lot.spec is not None:
        ax.axvline(lot.spec * 1e3, color="k", ls="--", lw=1.2, label=f"spec {_mrad(lot.spec)} mrad")
    ax.set_xlabel("alpha [mrad]")
    ax.set_ylabel("motors")
    ax.set_title("The lot's spread of alpha (measured motors)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return fig


def _table(head: list[str], rows: list[list[str]], numeric: set[int] = frozenset()) -> str:
    out = ["<table>", "<tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in head) + "</tr>"]
    for row in rows:
        cells = []
        for j, cell in enumerate(row):
            cls = ' class="n"' if j in numeric else ""
            if cell in COLOURS:
                cls = f' class="{cell}"'
            cells.append(f"<td{cls}>{html.escape(cell)}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    return "\n".join([*out, "</table>"])


def lot_html(lot) -> str:
    """The lot's page (see the module docstring) as HTML text."""
    n, measured = len(lot.motors), len(lot.measured)
    spec = "no spec" if lot.spec is None else f"spec alpha &lt; {_mrad(lot.spec)} mrad"
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>malinv lot report: {html.escape(lot.source)}</title>",
        f"<style>{_STYLE}</style></head><body>",
        f"<h1>Lot report: {html.escape(lot.source)}</h1>",
        f"<p>{n} motors, {measured} measured; {spec}.</p>",
        "<h2>Verdicts</h2>",
    ]
    if lot.spec is None:
        parts.append("<p>No spec was given (<code>--spec</code>) and the batch had none: "
                     "no verdicts.</p>")  # fmt: skip
    else:
        parts.append(_table(["verdict", "motors"],
                            [[v, str(c)] for v, c in lot.counts.items()], {1}))  # fmt: skip
        parts.append(
            '<p class="note">PASS: the one-sided 95% upper limit on alpha is below the spec; '
            "FAIL: the 95% lower limit is above it; INCONCLUSIVE otherwise, and for every motor "
            "that is not a measurement.</p>"
        )
    parts.append("<h2>Tolerance bound for the lot</h2>")
    if measured > 1:
        parts.append(
            f"<p>From the {measured} measured motors (of {n}): mean alpha {_mrad(lot.mean)} mrad, "
            f"standard deviation {_mrad(lot.sd)} mrad; one-sided normal tolerance bound "
            f"<b>{_mrad(lot.tolerance_upper)} mrad</b> = mean + k s with k = {lot.k:.4f}: above "
            f"{lot.content:.0%} of the lot's motors with {lot.confidence:.0%} confidence (k from "
            "the noncentral t distribution; the alphas taken as normal).</p>"
        )
    else:
        parts.append(f"<p>Not computed: {measured} measured motor{'s' if measured != 1 else ''}, "
                     "and a tolerance bound needs two or more.</p>")  # fmt: skip
    parts += [
        "<h2>Every motor</h2>",
        f'<img alt="each motor\'s alpha against the spec" src="data:image/png;base64,'
        f'{_png(motors_figure(lot))}">',
        "<h2>The spread of alpha</h2>",
        f'<img alt="the spread of alpha over the lot" src="data:image/png;base64,'
        f'{_png(spread_figure(lot))}">',
        "<h2>Not measurements</h2>",
    ]
    missing = lot.not_measurements
    if missing:
        parts.append(_table(["row", "track", "reason"],
                            [[str(k), m.track, m.why_not] for k, m in _numbered(lot, missing)],
                            {0}))  # fmt: skip
    else:
        parts.append("<p>None: every motor's values are a measurement.</p>")
    parts.append("<h2>Rows</h2>")
    rows = []
    for k, m in enumerate(lot.motors, 1):
        verdict = m.acceptance.verdict if m.acceptance is not None else ""
        rows.append([str(k), m.track, _mrad(m.alpha, 6), _mrad(m.lower95), _mrad(m.upper95),
                     "yes" if m.measurement else "no", verdict])  # fmt: skip
    head = ["row", "track", "alpha [mrad]", "lower 95% [mrad]", "upper 95% [mrad]",
            "measurement", "verdict"]  # fmt: skip
    parts.append(_table(head, rows, {0, 2, 3, 4}))
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def _numbered(lot, motors) -> list[tuple[int, object]]:
    index = {id(m): k for k, m in enumerate(lot.motors, 1)}
    return [(index[id(m)], m) for m in motors]
