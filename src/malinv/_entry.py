"""The ``malinv`` command's start (``scripts/malinv``): import the command line, then
hand interrupts back to Python, so that from here on a Ctrl-C is a KeyboardInterrupt
that the command line turns into one line and exit status 130."""

from __future__ import annotations

import signal
import sys


def main() -> int:
    """Run the command line (the script has already made an early Ctrl-C one line)."""
    from .cli import main as run

    signal.signal(signal.SIGINT, signal.default_int_handler)
    return run(sys.argv[1:])
