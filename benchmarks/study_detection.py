"""Monte Carlo study of malinv's malalignment detection.

Run ``python benchmarks/study_detection.py [--scale S]`` (S = 1 is the full study,
about 15 minutes on 2 cores). Every track is fitted by the default
:func:`malinv.fit` (global search over +-50 rev/s, no guesses); its noise comes from
``numpy.random.default_rng([SEED, case, track])``.

Three questions, each with its requirement:

1. **False detections.** On pure-noise tracks (alpha = 0) at several sample rates and
   durations, the 5% test must reject in 3-7% of them (at least 1000 tracks).
2. **Power.** At a true alpha of 5 Cramér-Rao bounds (the bound of alpha with phase
   and spin free, at the truth) the detection rate must be at least 95%, at several
   spins.
3. **Upper limits.** At 1.5 bounds (mostly not detected), the 95% upper limit must lie
   above the truth in at least 95% of the undetected tracks.

The table goes to stdout and into ``docs/detection.md`` between its generated-block
markers; the raw counts to ``benchmarks/results/study_detection.json``.
"""

from __future__ import annotations

import os

# One BLAS thread per worker process, set before numpy loads.
os.environ.update({k: "1" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")})

import argparse
import json
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from docblock import replace_block

HERE = Path(__file__).parent
DOC = HERE.parent / "docs" / "detection.md"
RESULT = HERE / "results" / "study_detection.json"
SEED = 20261214
NOISE_IN = 0.02
INCH_M = 0.0254
WORKERS = 2


@dataclass(frozen=True)
class Case:
    """A study case: what is simulated, how many tracks, which question."""

    kind: str  # "false", "power" or "limit"
    rate: float
    t_end: float
    spin: float
    bounds: float  # true alpha in Cramér-Rao bounds (0 for pure noise)
    tracks: int

    @property
    def label(self) -> str:
        what = "pure noise" if self.kind == "false" else f"{self.bounds:g} CRB"
        return f"{what}, {self.rate:g} Hz, {self.t_end:g} s, spin {self.spin:g} rev/s"


def cases(scale: float) -> list[Case]:
    n = lambda k: max(10, round(k * scale))  # noqa: E731
    false = [
        Case("false", rate, t_end, spin, 0.0, n(250))
        for rate, t_end, spin in [
            (250.0, 0.6, 3.0), (500.0, 1.2, 9.0), (1000.0, 1.2, 5.0), (1000.0, 3.0, 14.0),
            (2000.0, 0.6, 0.0),
        ]
    ]  # fmt: skip
    power = [Case("power", 1000.0, 1.2, spin, 5.0, n(200)) for spin in (0.0, 3.0, 8.0, 15.0, 30.0)]
    limit = [Case("limit", 1000.0, 1.2, spin, 1.5, n(200)) for spin in (2.0, 10.0)]
    return false + power + limit


def _alpha_for(case: Case) -> float:
    from malinv.dynamics.simulation import default_times
    from malinv.planning.bounds import cramer_rao

    if case.bounds == 0:
        return 0.0
    t = default_times(case.t_end, case.rate)
    crb = cramer_rao(t, {"alpha": 1e-4, "phase": 0.4, "spin": case.spin}, NOISE_IN * INCH_M)
    return case.bounds * crb["alpha"]


def run_one(args: tuple[int, int, Case, float]) -> tuple[bool, float | None]:
    """Fit one track; return (detected, upper limit in rad or None)."""
    case_index, track_index, case, alpha = args
    import malinv
    from malinv.dynamics.simulation import default_times

    rng = np.random.default_rng([SEED, case_index, track_index])
    phase = float(rng.uniform(-np.pi, np.pi))
    run = malinv.simulate(
        "report-typical", alpha, phase, case.spin, t=default_times(case.t_end, case.rate)
    )
    det = malinv.fit(run.to_track(noise=NOISE_IN, seed=rng)).detection
    return bool(det.detected), det.alpha_upper95


def table(rows: list[dict]) -> str:
    out = [
        "| case | tracks | detected | rate | requirement | verdict |",
        "|---|---:|---:|---:|---|---|",
    ]
    for r in rows:
        out.append(
            f"| {r['label']} | {r['tracks']} | {r['detected']} | {100 * r['rate']:.1f}% | "
            f"{r['requirement']} | {'PASS' if r['ok'] else 'FAIL'} |"
        )
    return "\n".join(out)


def summarise(results: dict[int, list[tuple[bool, float | None]]], all_cases, alphas) -> list[dict]:
    rows = []
    false_total = [0, 0]
    for k, case in enumerate(all_cases):
        got = results[k]
        hits = sum(d for d, _ in got)
        row = {"label": case.label, "tracks": len(got), "detected": hits, "kind": case.kind}
        if case.kind == "false":
            false_total[0] += hits
            false_total[1] += len(got)
            row.update(rate=hits / len(got), requirement="3-7% overall", ok=True)
        elif case.kind == "power":
            row.update(rate=hits / len(got), requirement=">= 95%", ok=hits / len(got) >= 0.95)
        else:
            limits = [u for d, u in got if not d]
            cover = float(np.mean([u >= alphas[k] for u in limits])) if limits else float("nan")
            row.update(
                label=case.label + " (coverage of the undetected)",
                detected=len(limits),
                rate=cover,
                requirement=">= 95%",
                ok=cover >= 0.95,
            )
        rows.append(row)
    overall = false_total[0] / max(false_total[1], 1)
    rows.insert(
        sum(c.kind == "false" for c in all_cases),
        {
            "label": "**pure noise, all**",
            "tracks": false_total[1],
            "detected": false_total[0],
            "rate": overall,
            "requirement": "3-7%",
            "ok": 0.03 <= overall <= 0.07,
            "kind": "false-total",
        },
    )
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", type=float, default=1.0, help="fraction of the tracks")
    parser.add_argument("--no-doc", action="store_true", help="do not rewrite docs/detection.md")
    args = parser.parse_args(argv)
    all_cases = cases(args.scale)
    alphas = [_alpha_for(c) for c in all_cases]
    jobs = [(k, j, c, alphas[k]) for k, c in enumerate(all_cases) for j in range(c.tracks)]
    started = time.perf_counter()
    results: dict[int, list] = {k: [] for k in range(len(all_cases))}
    with ProcessPoolExecutor(WORKERS) as pool:
        for (k, *_), out in zip(jobs, pool.map(run_one, jobs, chunksize=8), strict=True):
            results[k].append(out)
    rows = summarise(results, all_cases, alphas)
    import malinv

    header = (
        f"{sum(c.tracks for c in all_cases)} tracks, report-typical, noise {NOISE_IN} in, "
        f"default fit (spin searched over +-50 rev/s); malinv {malinv.__version__}, Python "
        f"{platform.python_version()}, {WORKERS} workers, "
        f"{time.perf_counter() - started:.0f} s"
    )
    text = f"{header}\n\n{table(rows)}"
    print(text)
    RESULT.parent.mkdir(exist_ok=True)
    RESULT.write_text(
        json.dumps({"cases": [asdict(c) for c in all_cases], "rows": rows}, indent=1) + "\n"
    )
    if not args.no_doc:
        replace_block(DOC, "study_detection", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
