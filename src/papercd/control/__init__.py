"""Controllers, one module each, sharing one discrete-time ``step(r, y)`` interface."""

from .base import Controller, LinearForm
from .cd import ActuatorLimits, ConstraintProjector, DecentralisedCD, SteadyStateCDMPC, ZoneMapper
from .delayed_adrc import DelayedInputADRC
from .fuzzy_pid_smith import FuzzyPIDSmith
from .ladrc import LADRC
from .ladrc2 import LADRC2
from .mpadrc import MPADRC
from .nladrc import NLADRC, PNLADRC
from .padrc import PADRC
from .pi import PI
from .smith_pi import FilteredSmithPI

__all__ = ["ActuatorLimits", "ConstraintProjector", "DecentralisedCD", "SteadyStateCDMPC", "ZoneMapper",
           "Controller", "LinearForm", "PI", "LADRC", "DelayedInputADRC", "PADRC", "MPADRC", "FuzzyPIDSmith",
           "FilteredSmithPI", "LADRC2", "NLADRC", "PNLADRC"]
