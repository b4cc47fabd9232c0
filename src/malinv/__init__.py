"""malinv: thrust malalignment from the nozzle track of a tethered, spinning missile.

The public API:

- :func:`load_missile`, :class:`Missile`: missile definitions (bundled:
  ``report-typical``, ``report-square-wave``);
- :func:`simulate`, :class:`SimulationResult`: the forward model;
- :class:`InputError`: bad input, with the file and field or line named.
"""

from .errors import ComputationError, InputError
from .missile import Missile, load_missile, read_eng
from .simulate import SimulationResult, simulate

__all__ = [
    "ComputationError",
    "InputError",
    "Missile",
    "SimulationResult",
    "load_missile",
    "read_eng",
    "simulate",
]
__version__ = "0.1.0"
