"""Regenerate the example tracks and test-stand logs in this folder (seeded,
deterministic).

Run from the repository root: ``python data/generate.py``. The true parameters of
each track are written to ``data/truth.json`` and into the tracks' comment lines.
The logs add a load cell, a tachometer, metadata, jittered sample times, a gap and
per-channel dropouts (CONVENTIONS.md, "Test-stand log").
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from malinv import simulate
from malinv.dynamics.simulation import default_times
from malinv.io.fileio import atomic_write_text
from malinv.io.track import Channel, format_track_csv, write_log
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


LOGS = [
    {
        "file": "log_hot_motor.csv",
        "missile": "report-typical",
        "alpha": 0.003,
        "phase": 0.7,
        "spin": 5.3,
        "ignition_time": 0.05,
        "thrust_scale": 1.05,
        "noise": 0.02,
        "unit": "in",
        "thrust_noise": 0.015,
        "thrust_unit": "lbf",
        "spin_noise": 0.05,
        "spin_unit": "rev/s",
        "seed": 11,
        "serial": "SN-0042",
        "note": "a motor 5% hot, load cell 1.5% in lbf, tachometer, trigger at 0.05 s",
    },
    {
        "file": "log_cold_motor.csv",
        "missile": "report-typical",
        "alpha": 0.002,
        "phase": -2.2,
        "spin": 12.0,
        "ignition_time": 0.03,
        "thrust_scale": 0.96,
        "noise": 0.5,
        "unit": "mm",
        "thrust_noise": 0.02,
        "thrust_unit": "kN",
        "spin_noise": 3.0,
        "spin_unit": "rpm",
        "seed": 12,
        "serial": "SN-0107",
        "note": "a motor 4% cold, load cell 2% in kN, tachometer in rpm, trigger at 0.03 s",
    },
]
LOG_JITTER_S = 1e-4  # camera timestamp jitter, s (sd)
LOG_GAP_S = (0.40, 0.43)  # the camera loses 30 ms
LOG_DROPOUTS = 15  # empty cells per channel


def make_log(example: dict) -> object:
    """A test-stand log: a Track with its channels and metadata."""
    rng = np.random.default_rng(example["seed"])
    t = default_times(1.2, 1000.0)
    t = t + np.clip(rng.normal(0.0, LOG_JITTER_S, t.size), -4e-4, 4e-4)
    t[0] = 0.0
    t = t[(t < LOG_GAP_S[0]) | (t > LOG_GAP_S[1])]
    run = simulate(
        example["missile"],
        example["alpha"],
        example["phase"],
        example["spin"],
        t=t,
        ignition_time=example["ignition_time"],
        thrust_scale=example["thrust_scale"],
    )
    metadata = {
        "missile": example["missile"],
        "ignition_time": f"{example['ignition_time']}",
        "serial": example["serial"],
    }
    log = run.to_track(
        example["noise"],
        rng,
        example["unit"],
        thrust_noise=example["thrust_noise"],
        spin_noise=example["spin_noise"],
        metadata=metadata,
    )
    channels = {}
    for name, unit in (("thrust", example["thrust_unit"]), ("spin", example["spin_unit"])):
        ch = log.channels[name]
        keep = np.ones(ch.t.size, bool)
        keep[rng.choice(np.arange(1, ch.t.size - 1), LOG_DROPOUTS, replace=False)] = False
        channels[name] = Channel(ch.t[keep], ch.values[keep], unit, LOG_DROPOUTS)
    return replace(log, channels=channels)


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
        f"true values: missile={example['missile']} alpha={example['alpha']} rad "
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
    for example in LOGS:
        comments = [f"malinv example log: {example['note']}"]
        write_log(HERE / example["file"], make_log(example), comments)
    truth = {e["file"]: {k: v for k, v in e.items() if k != "file"} for e in EXAMPLES + LOGS}
    atomic_write_text(HERE / "truth.json", json.dumps(truth, indent=1) + "\n")


if __name__ == "__main__":
    main()
