"""A longer fuzz run than the test suite's: ``python benchmarks/fuzz.py [SECONDS [EXAMPLES]]``.

First, for SECONDS (default 300), random command lines of ``filter``, ``batch``,
``design`` and ``study`` (options from a list of hostile values and random text; one
in ten on a real log, track or missile, so that some run to a result) are run through
``malinv.cli.main`` in this process. Every one must end with exit status 0, 1 or 2 and,
unless 0, one line on stderr, never a traceback. It prints what it tried (per command
and exit status) and every command line that broke the rule.

Then it runs ``tests/test_fuzz.py`` with ``MALINV_FUZZ_EXAMPLES`` (default 20000 per
test): random and mutated track texts, missile files and option values must never
raise anything but malinv's own errors. Seeded: the same run every time.
"""

from __future__ import annotations

import contextlib
import io
import os
import random
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).parents[1]
SEED = 20261216
sys.path.insert(0, str(ROOT / "tests"))
from fuzz_options import COMMAND_OPTIONS as OPTIONS  # noqa: E402  (one list with the suite's)
from fuzz_options import HOSTILE_VALUES as VALUES  # noqa: E402


def _value(rng: random.Random) -> str:
    if rng.random() < 0.8:
        return rng.choice(VALUES)
    return "".join(chr(rng.randint(32, 0x2FF)) for _ in range(rng.randint(0, 10)))


def _command_line(rng: random.Random, out: Path) -> list[str]:
    command = rng.choice(sorted(OPTIONS))
    real = rng.random() < 0.1
    argv = {
        "filter": ["filter", str(ROOT / "data" / ("log_hot_motor.csv" if real else "nosuch.csv"))],
        "batch": ["batch", str(ROOT / "data" / ("track_5rps.csv" if real else "nosuch.csv")),
                  "-o", str(out / f"r{rng.random()}.csv")],
        "design": ["design", "--missile", "report-typical" if real else "nosuch"],
        "study": ["study", "--missile", "report-typical" if real else "nosuch", "--runs", "2",
                  "--rate", "200", "--duration", "0.3"],
    }[command]  # fmt: skip
    for _ in range(rng.randint(1, 4)):
        argv += [rng.choice(OPTIONS[command]), _value(rng)]
    return argv


def fuzz_commands(seconds: float) -> int:
    """Run random command lines for ``seconds``; print the tally; return the failures."""
    from malinv.cli import main

    rng = random.Random(SEED)
    tally: Counter = Counter()
    broken = []
    end = time.monotonic() + seconds
    with tempfile.TemporaryDirectory() as tmp:
        while time.monotonic() < end:
            argv = _command_line(rng, Path(tmp))
            err = io.StringIO()
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
                try:
                    status = main(argv)
                except BaseException as exc:  # what is found is reported
                    status = f"raised {type(exc).__name__}"
            text = err.getvalue()
            tally[argv[0], status] += 1
            one_line = status == 0 or (text.count("\n") == 1 and text.startswith("malinv: "))
            if status not in (0, 1, 2) or "Traceback" in text or not one_line:
                broken.append((argv, status, text.strip()[:300]))
    print(f"tried {sum(tally.values())} command lines in {seconds:g} s (seed {SEED}):")
    for (command, status), count in sorted(tally.items(), key=str):
        print(f"  {command:<8} exit {status}: {count}")
    print(f"found {len(broken)} that broke the rule (exit 0/1/2, one line, no traceback)")
    for argv, status, text in broken:
        print(f"  {' '.join(argv)!r}: exit {status}: {text}")
    return len(broken)


if __name__ == "__main__":
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 300.0
    examples = sys.argv[2] if len(sys.argv) > 2 else "20000"
    failures = fuzz_commands(seconds)
    test = ROOT / "tests" / "test_fuzz.py"
    env = dict(os.environ, MALINV_FUZZ_EXAMPLES=examples)
    code = subprocess.call([sys.executable, "-m", "pytest", "-q", "-p", "no:xdist", str(test)],
                           env=env)  # fmt: skip
    sys.exit(1 if failures or code else 0)
