"""Replay a bundled test-stand log through the Kalman filter and watch it converge.

Run: ``python examples/replay_log.py`` (after ``pip install .``). Prints the estimate of
alpha every 0.1 s of the log with its uncertainty, then the final estimate against the
batch fit and the truth (``data/truth.json``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

import malinv

DATA = Path(__file__).parents[1] / "data"


def main() -> None:
    name = "log_hot_motor.csv"
    truth = json.loads((DATA / "truth.json").read_text())[name]
    result = malinv.filter(DATA / name)
    h = result.history
    print(f"{'t [s]':>6} {'alpha [mrad]':>13} {'+/- [mrad]':>11} {'spin [rev/s]':>13}")
    for t_mark in np.arange(0.1, 1.21, 0.1):
        k = int(np.searchsorted(h.t, t_mark - 1e-9))
        k = min(k, len(h.t) - 1)
        a, sd, spin = h.values["alpha"][k], h.sd["alpha"][k], h.values["spin"][k]
        print(f"{h.t[k]:6.3f} {a * 1e3:13.4f} {sd * 1e3:11.4f} {spin:13.4f}")
    # the filter holds the unbalance at the missile file's values: the fit alike
    fit = malinv.fit(DATA / name, fixed={"unbalance": 0})
    print()
    print(f"{'':8} {'truth':>10} {'filter':>10} {'fit':>10}  [mrad]")
    print(
        f"{'alpha':8} {truth['alpha'] * 1e3:10.4f} {result.value('alpha') * 1e3:10.4f} "
        f"{fit.value('alpha') * 1e3:10.4f}"
    )
    lo, hi = result.nis_band
    print(f"mean NIS {result.mean_nis:.3f} (95% band {lo:.3f}-{hi:.3f})")


if __name__ == "__main__":
    main()
