"""Alpha's Cramér-Rao bound with the unbalance free, against the balanced missile's,
compared with the independent engine's ratios that issue 16 quotes.

Run ``python benchmarks/design_unbalance.py [--no-doc]``. For report-typical (2 mrad,
1.2 s of burn at 1 kHz, 0.02 in of camera noise) it prints alpha's bound with alpha,
phase and spin free (balanced: the unbalance fixed) and with the four unbalance
parameters free too, their ratio, and the ratio the issue's independent rigid-body
engine gives. The table goes into ``docs/design-a-test.md`` (block
``design_unbalance``) unless ``--no-doc``.
"""

from __future__ import annotations

import sys
from pathlib import Path

from docblock import replace_block
from malinv.parameters import DEFAULT_VALUES, UNBALANCE
from malinv.planning.bounds import cramer_rao
from malinv.planning.design import Setting

ROOT = Path(__file__).parents[1]
DOC = ROOT / "docs" / "design-a-test.md"
INCH = 0.0254
# (spin rev/s, spin before the ignition s, the ratio)
CASES = ((5.0, 0.0, 1.5), (10.0, 0.0, 2.0), (15.0, 0.0, 1.2), (10.0, 0.4, 1.45))


def main(argv: list[str] | None = None) -> int:
    write_doc = "--no-doc" not in (argv if argv is not None else sys.argv[1:])
    rows = [
        "| spin [rev/s] | spin before ignition [s] | balanced [urad] | unbalance free [urad] "
        "| ratio | the issue's engine |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    core = ["alpha", "phase", "spin"]
    for spin, before, theirs in CASES:
        s = Setting(spin, 1000.0, 1.2 + before, 2e-3, 0.0, ignition_time=before)
        values = dict(DEFAULT_VALUES, **s.values())
        balanced = cramer_rao(s.times(), values, 0.02 * INCH, free=core)["alpha"]
        free = cramer_rao(s.times(), values, 0.02 * INCH, free=[*core, *UNBALANCE])["alpha"]
        rows.append(
            f"| {spin:g} | {before:g} | {balanced * 1e6:.3g} | {free * 1e6:.3g} | "
            f"{free / balanced:.2f} | {theirs:g} |"
        )
    text = "\n".join(rows)
    print(text)
    if write_doc:
        replace_block(DOC, "design_unbalance", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
