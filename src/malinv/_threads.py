"""One BLAS thread in malinv's hot paths.

The estimators solve many small linear systems (a few parameters, a few hundred
templates). OpenBLAS spreads even those over its threads, and on a machine whose other
core is busy the hand-offs cost more than the arithmetic: a fit ran 2-3 times slower, and
one calibration took 47 s instead of 1 s. :func:`one_thread` runs a function with every
loaded BLAS limited to one thread and restores the caller's setting afterwards; the
controller is made once (a limit then costs about 0.1 ms, against 3 ms for a fresh
``threadpool_limits``) and made again when SciPy's own BLAS has been loaded since.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from functools import wraps
from typing import TypeVar

F = TypeVar("F", bound=Callable)
_STATE: dict = {"controller": None, "with_scipy": False}


def _controller():
    """The thread-pool controller of the BLAS libraries loaded now."""
    scipy_loaded = "scipy.linalg" in sys.modules
    if _STATE["controller"] is None or (scipy_loaded and not _STATE["with_scipy"]):
        from threadpoolctl import ThreadpoolController

        _STATE["controller"] = ThreadpoolController()
        _STATE["with_scipy"] = scipy_loaded
    return _STATE["controller"]


def one_thread(fn: F) -> F:
    """``fn`` with every loaded BLAS at one thread while it runs."""

    @wraps(fn)
    def limited(*args, **kwargs):
        with _controller().limit(limits=1, user_api="blas"):
            return fn(*args, **kwargs)

    return limited  # type: ignore[return-value]
