"""A longer fuzz run than the test suite's: ``python benchmarks/fuzz.py [EXAMPLES]``.

Runs ``tests/test_fuzz.py`` with ``MALINV_FUZZ_EXAMPLES`` (default 20000 per test):
random and mutated track texts, missile files and option values must never raise
anything but malinv's own errors.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

if __name__ == "__main__":
    examples = sys.argv[1] if len(sys.argv) > 1 else "20000"
    test = Path(__file__).parents[1] / "tests" / "test_fuzz.py"
    env = dict(os.environ, MALINV_FUZZ_EXAMPLES=examples)
    sys.exit(subprocess.call([sys.executable, "-m", "pytest", "-q", str(test)], env=env))
