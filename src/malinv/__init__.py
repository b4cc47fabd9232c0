"""malinv: thrust malalignment from the nozzle track of a tethered, spinning missile.

The public API:

- :func:`load_missile`, :class:`Missile`, :func:`read_eng`: missile definitions
  (bundled: ``report-typical``, ``report-square-wave``);
- :func:`simulate`, :class:`SimulationResult`: the forward model;
- :func:`read_track`, :class:`Track`: nozzle tracks (CSV);
- :func:`fit`, :class:`FitResult`, :class:`FitOptions`: estimation with uncertainty;
- :class:`InputError`, :class:`ComputationError`: bad input (file and field or line
  named), or no answer.
"""

from .errors import ComputationError, InputError
from .fitting import FitOptions, fit
from .missile import Missile, load_missile, read_eng
from .result import Estimate, FitResult
from .simulate import SimulationResult, simulate
from .track import Track, read_track, write_track

__all__ = [
    "ComputationError",
    "Estimate",
    "FitOptions",
    "FitResult",
    "InputError",
    "Missile",
    "SimulationResult",
    "Track",
    "fit",
    "load_missile",
    "read_eng",
    "read_track",
    "simulate",
    "write_track",
]
__version__ = "0.1.0"
