"""Simulate a firing on the stand, add camera noise, fit it, print truth against estimate.

Run: ``python examples/simulate_and_fit.py`` (after ``pip install .``).
"""

from __future__ import annotations

import numpy as np

import malinv
from malinv.io.track import Track
from malinv.units import INCH_M


def main() -> None:
    truth = {"alpha": 2.5e-3, "phase": -0.6, "spin": 7.5}  # rad, rad, rev/s
    noise_in = 0.03  # camera noise, inches
    run = malinv.simulate("report-typical", **truth)  # 0-1.2 s at 1 kHz, SI units
    rng = np.random.default_rng(2024)
    track = Track(
        run.t,
        run.x + rng.normal(0.0, noise_in * INCH_M, run.t.size),
        run.y + rng.normal(0.0, noise_in * INCH_M, run.t.size),
        length_unit="in",
        source="simulated firing",
    )
    result = malinv.fit(track, missile="report-typical")
    print(result.report())
    print()
    print(f"{'parameter':<10} {'truth':>10} {'estimate':>12} {'stderr':>10} {'error/stderr':>13}")
    for name, value in truth.items():
        est = result.parameters[name]
        print(
            f"{name:<10} {value:>10.6g} {est.value:>12.6g} {est.stderr:>10.2g} "
            f"{(est.value - value) / est.stderr:>13.2f}"
        )


if __name__ == "__main__":
    main()
