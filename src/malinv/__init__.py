"""malinv: thrust malalignment from the nozzle track of a tethered, spinning missile.

The public API (imported on first use, so that a command loads only what it needs):

- :func:`load_missile`, :class:`Missile`, :func:`read_eng`: missile definitions
  (bundled: ``report-typical``, ``report-square-wave``);
- :func:`simulate`, :class:`SimulationResult`: the forward model
  (``SimulationResult.to_track`` makes a synthetic track with camera noise);
- :func:`read_track`, :class:`Track`, :func:`write_track`: nozzle tracks and logs
  (CSV, TDMS; ``Track.from_arrays``, ``Track.from_dataframe``); :class:`ColumnMap`,
  :func:`read_profile`: the lab's own column names;
- :func:`fit`, :class:`FitResult`, :class:`FitOptions`, :class:`Estimate`: estimation
  with uncertainty, detection and goodness of fit;
- :func:`filter`, :class:`FilterResult`, :class:`FilterOptions`: the unscented Kalman
  filter over a track or test-stand log, with its history;
- :func:`fit_many`, :class:`BatchResult`: many tracks, in input order, serially, on
  local processes or on Dask, resumable;
- :func:`design`, :func:`study`: plan a test (precision, error budget, excursion) and
  check it by Monte Carlo;
- :class:`MalinvError`, the base of :class:`InputError` and :class:`ComputationError`,
  and :class:`MalinvWarning`: bad input (file and field or line named), no answer, and
  malinv's own caveats.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING

from ._version import __version__ as __version__

if TYPE_CHECKING:  # what type checkers and IDEs see; at run time each loads on first use
    from .batch import BatchResult, fit_many
    from .dynamics.missile import Missile, load_missile, read_eng
    from .dynamics.simulation import SimulationResult, simulate
    from .errors import ComputationError, InputError, MalinvError, MalinvWarning
    from .estimation.filtering import FilterOptions, FilterResult, filter  # noqa: F401
    from .estimation.fitting import FitOptions, fit
    from .estimation.result import Estimate, FitResult
    from .io.columns import ColumnMap, read_profile
    from .io.track import Track, read_track, write_track
    from .planning.design import design
    from .planning.study import study

_EXPORTS = {
    "BatchResult": "batch",
    "fit_many": "batch",
    "Missile": "dynamics.missile",
    "load_missile": "dynamics.missile",
    "read_eng": "dynamics.missile",
    "SimulationResult": "dynamics.simulation",
    "simulate": "dynamics.simulation",
    "ComputationError": "errors",
    "InputError": "errors",
    "MalinvError": "errors",
    "MalinvWarning": "errors",
    "FilterOptions": "estimation.filtering",
    "FilterResult": "estimation.filtering",
    "filter": "estimation.filtering",
    "FitOptions": "estimation.fitting",
    "fit": "estimation.fitting",
    "Estimate": "estimation.result",
    "FitResult": "estimation.result",
    "ColumnMap": "io.columns",
    "read_profile": "io.columns",
    "Track": "io.track",
    "read_track": "io.track",
    "write_track": "io.track",
    "design": "planning.design",
    "study": "planning.study",
}
# ``from malinv import *`` leaves the builtin ``filter`` alone: use ``malinv.filter``.
__all__ = [
    "BatchResult",
    "ColumnMap",
    "ComputationError",
    "Estimate",
    "FilterOptions",
    "FilterResult",
    "FitOptions",
    "FitResult",
    "InputError",
    "MalinvError",
    "MalinvWarning",
    "Missile",
    "SimulationResult",
    "Track",
    "design",
    "fit",
    "fit_many",
    "load_missile",
    "read_eng",
    "read_profile",
    "read_track",
    "simulate",
    "study",
    "write_track",
]


def __getattr__(name: str) -> object:
    if name in _EXPORTS:
        value = getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'malinv' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])
