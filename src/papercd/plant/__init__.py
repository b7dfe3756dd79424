"""Process models: FOPDT with exact transport delay, disturbances, the CD array and scanner."""

from .disturbances import Constant, FilteredNoise, Ramp, Samples, Signal, Sine, Step, WhiteNoise, as_signal
from .fopdt import FOPDT, DiscreteFOPDT, TransportDelay

__all__ = ["FOPDT", "DiscreteFOPDT", "TransportDelay", "Signal", "Constant", "Step", "Ramp", "Sine",
           "WhiteNoise", "FilteredNoise", "Samples", "as_signal"]
