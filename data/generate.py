"""Regenerate the example tracks in this folder (seeded, deterministic).

Run from the repository root: ``python data/generate.py``. The true parameters of
each track are written to ``data/truth.json`` and into the tracks' comment lines.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from malinv import simulate
from malinv.fileio import atomic_write_text
from malinv.simulation import default_times
from malinv.track import format_track_csv
from malinv.units import INCH_M

HERE = Path(__file__).parent

EXAMPLES = [
    {
        "file": "track_5rps.csv",
        "missile": "report-typical",
        "alpha": 0.003,
        "phase": 0.7,
        "spin": 5.3,
        "ignition_time": 0.0,
        "offset": (0.0, 0.0),
        "noise": 0.02,
        "unit": "in",
        "seed": 1,
        "note": "the main example: 3 mrad at 5.3 rev/s",
    },
    {
        "file": "track_0rps.csv",
        "missile": "report-typical",
        "alpha": 0.001,
        "phase": -1.0,
        "spin": 0.0,
        "ignition_time": 0.0,
        "offset": (0.0, 0.0),
        "noise": 0.02,
        "unit": "in",
        "seed": 2,
        "note": "no spin: the missile swings far (theta ~ 0.3 rad at 1 s)",
    },
    {
        "file": "track_15rps_mm.csv",
        "missile": "report-typical",
        "alpha": 0.002,
        "phase": 2.4,
        "spin": 15.0,
        "ignition_time": 0.0,
        "offset": (0.0, 0.0),
        "noise": 0.5,
        "unit": "mm",
        "seed": 3,
        "note": "millimetres, CRLF line ends, 25 camera dropouts",
    },
    {
        "file": "track_delayed.csv",
        "missile": "report-typical",
        "alpha": 0.0025,
        "phase": -2.0,
        "spin": 8.0,
        "ignition_time": 0.085,
        "offset": (0.3, -0.2),
        "noise": 0.02,
        "unit": "in",
        "seed": 4,
        "note": "ignition at 0.085 s on the camera clock, track offset (0.3, -0.2) in; "
        "fit with --free ignition_time,offset",
    },
]


def make(example: dict) -> str:
    rng = np.random.default_rng(example["seed"])
    t = default_times(1.2, 1000.0)
    run = simulate(
        example["missile"],
        example["alpha"],
        example["phase"],
        example["spin"],
        t=t,
        ignition_time=example["ignition_time"],
    )
    track = run.to_track(noise=example["noise"], seed=rng, length_unit=example["unit"])
    x = track.x + example["offset"][0] * INCH_M
    y = track.y + example["offset"][1] * INCH_M
    comments = [
        f"malinv example track: {example['note']}",
        f"truth: missile={example['missile']} alpha={example['alpha']} rad "
        f"phase={example['phase']} rad spin={example['spin']} rev/s "
        f"ignition_time={example['ignition_time']} s offset={example['offset']} in "
        f"noise={example['noise']} {example['unit']} seed={example['seed']}",
    ]
    text = format_track_csv(t, x, y, example["unit"], comments)
    if example["file"] == "track_15rps_mm.csv":
        lines = text.splitlines()
        header = next(i for i, line in enumerate(lines) if line.startswith("t "))
        drop = rng.choice(np.arange(header + 1, len(lines)), 25, replace=False)
        for i in drop:
            lines[i] = lines[i].split(",")[0] + ",,"
        text = "\r\n".join(lines) + "\r\n"
    return text


def main() -> None:
    for example in EXAMPLES:
        atomic_write_text(HERE / example["file"], make(example))
    truth = {e["file"]: {k: v for k, v in e.items() if k != "file"} for e in EXAMPLES}
    atomic_write_text(HERE / "truth.json", json.dumps(truth, indent=1) + "\n")


if __name__ == "__main__":
    main()
