"""malinv: thrust malalignment from the nozzle track of a tethered, spinning missile.

The public API (imported on first use, so that a command loads only what it needs):

- :func:`load_missile`, :class:`Missile`, :func:`read_eng`: missile definitions
  (bundled: ``report-typical``, ``report-square-wave``);
- :func:`simulate`, :class:`SimulationResult`: the forward model
  (``SimulationResult.to_track`` makes a synthetic track with camera noise);
- :func:`read_track`, :class:`Track`, :func:`write_track`: nozzle tracks (CSV);
- :func:`fit`, :class:`FitResult`, :class:`FitOptions`, :class:`Estimate`: estimation
  with uncertainty, detection and goodness of fit;
- :func:`filter`, :class:`FilterResult`, :class:`FilterOptions`: the unscented Kalman
  filter over a track or test-stand log, with its history;
- :func:`fit_many`, :class:`BatchResult`: many tracks, in input order, serially, on
  local processes or on Dask, resumable;
- :func:`design`, :func:`study`: plan a test (precision, error budget, excursion) and
  check it by Monte Carlo;
- :class:`InputError`, :class:`ComputationError`, :class:`MalinvWarning`: bad input
  (file and field or line named), no answer, and malinv's own caveats.
"""

from __future__ import annotations

from importlib import import_module

__version__ = "0.2.0"

_EXPORTS = {
    "ComputationError": "errors",
    "InputError": "errors",
    "MalinvWarning": "errors",
    "Estimate": "result",
    "FitResult": "result",
    "FitOptions": "fitting",
    "fit": "fitting",
    "FilterOptions": "filtering",
    "FilterResult": "filtering",
    "filter": "filtering",
    "BatchResult": "batch",
    "design": "planning",
    "study": "studies",
    "fit_many": "batch",
    "Missile": "missile",
    "load_missile": "missile",
    "read_eng": "missile",
    "SimulationResult": "simulation",
    "simulate": "simulation",
    "Track": "track",
    "read_track": "track",
    "write_track": "track",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> object:
    if name in _EXPORTS:
        value = getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'malinv' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])
