"""Controllers, one module each, sharing one discrete-time ``step(r, y)`` interface."""

from .base import Controller, LinearForm
from .delayed_adrc import DelayedInputADRC
from .ladrc import LADRC
from .mpadrc import MPADRC
from .padrc import PADRC
from .pi import PI

__all__ = ["Controller", "LinearForm", "PI", "LADRC", "DelayedInputADRC", "PADRC", "MPADRC"]
