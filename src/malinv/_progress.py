"""Progress bars for long work, on a terminal only.

:func:`bar` is a tqdm bar on standard error, labelled, when standard error is a
terminal (or when asked for), and a silent one otherwise: a log file or a pipe gets
no bar, and nothing else either. It is malinv's one progress bar: the compile,
curves, design, study and batch draw theirs with it.
"""

from __future__ import annotations

import sys


def on_terminal() -> bool:
    """Whether standard error is a terminal."""
    try:
        return bool(sys.stderr.isatty())
    except (AttributeError, ValueError):  # replaced by an object without it, or closed
        return False


def bar(
    total: int | None, label: str, unit: str = "it", show: bool | None = None, leave: bool = False
):
    """A tqdm bar of ``total`` steps labelled ``label`` on standard error; drawn when
    ``show`` is True, or (None) when standard error is a terminal; else silent (it
    still counts, and prints nothing). ``leave``: keep the finished bar on screen.
    Close it, or use it as a context manager."""
    from tqdm import tqdm

    visible = on_terminal() if show is None else bool(show)
    return tqdm(total=total, desc=label, unit=unit, file=sys.stderr, disable=not visible,
                leave=leave, dynamic_ncols=True)  # fmt: skip
