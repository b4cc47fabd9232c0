"""What estimating the unbalance costs a balanced missile's alpha: the bound and the fit.

Run ``python benchmarks/crb_unbalance.py [--no-doc]``. For ``report-typical`` at 2 mrad,
phase 0.4 rad, 1 kHz and 0.02 in noise, at 2, 5, 10 and 15 rev/s, on tracks that start at
the ignition and 0.4 s before it (the ignition known), it prints:

- the Cramér-Rao bound on alpha with alpha, phase and spin free (balanced), and with the
  four unbalance parameters free too, and their ratio;
- the default fit's alpha standard error (the unbalance free) on one seeded track of the
  balanced missile, against the balanced fit's (``fixed={"unbalance": 0}``), and their
  ratio: the claim is that the fit's ratio is no more than the bound's.

The table is written into ``docs/uncertainty.md`` between its ``crb_unbalance`` markers.
"""

from __future__ import annotations

import sys
from pathlib import Path

from docblock import replace_block
from malinv import fit, simulate
from malinv.dynamics.simulation import default_times
from malinv.parameters import BALANCED_FREE, DEFAULT_FREE
from malinv.planning.bounds import cramer_rao
from malinv.units import INCH_M

SPINS = (2.0, 5.0, 10.0, 15.0)
BEFORE_S = (0.0, 0.4)
ALPHA, PHASE, NOISE_IN = 2e-3, 0.4, 0.02
DOC = Path(__file__).parents[1] / "docs" / "uncertainty.md"


def main(argv: list[str]) -> int:
    lines = [
        f"{'spin':>5} {'before':>6}  {'CRB balanced':>12} {'CRB unbalance':>13} {'ratio':>6}  "
        f"{'fit balanced':>12} {'fit default':>11} {'ratio':>6}",
        f"{'rev/s':>5} {'s':>6}  {'urad':>12} {'urad':>13} {'':>6}  {'urad':>12} {'urad':>11}",
    ]
    for spin in SPINS:
        for before in BEFORE_S:
            t = default_times(1.2 + before)
            truth = {"alpha": ALPHA, "phase": PHASE, "spin": spin, "ignition_time": before}
            bounds = [
                cramer_rao(t, truth, NOISE_IN * INCH_M, free=free)["alpha"]
                for free in (BALANCED_FREE, DEFAULT_FREE)
            ]
            track = simulate("report-typical", ALPHA, PHASE, spin, t=t, ignition_time=before)
            track = track.to_track(noise=NOISE_IN, seed=int(10 * spin + 100 * before))
            known = {"ignition_time": before}
            fits = [
                fit(track, fixed={**known, "unbalance": 0}).parameters["alpha"].stderr,
                fit(track, fixed=known).parameters["alpha"].stderr,
            ]
            lines.append(
                f"{spin:>5g} {before:>6g}  {bounds[0] * 1e6:>12.3f} {bounds[1] * 1e6:>13.3f} "
                f"{bounds[1] / bounds[0]:>6.2f}  {fits[0] * 1e6:>12.3f} {fits[1] * 1e6:>11.3f} "
                f"{fits[1] / fits[0]:>6.2f}"
            )
    text = "\n".join(lines)
    print(text)
    if "--no-doc" not in argv:
        replace_block(DOC, "crb_unbalance", f"```text\n{text}\n```")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
