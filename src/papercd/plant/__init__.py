"""Process models: FOPDT with exact transport delay, disturbances, the CD array and scanner."""

from .disturbances import Constant, FilteredNoise, Ramp, Samples, Signal, Sine, Step, WhiteNoise, as_signal
from .fopdt import FOPDT, DiscreteFOPDT, TransportDelay
from .cd import CDDisturbance, CDProcess, SpatialResponse, ZoneMap, interaction_matrix, pad_profile
from .scanner import MDCDSeparator, ScanningGauge, zone_average_matrix

__all__ = ["FOPDT", "DiscreteFOPDT", "TransportDelay", "Signal", "Constant", "Step", "Ramp", "Sine",
           "WhiteNoise", "FilteredNoise", "Samples", "as_signal",
           "CDProcess", "CDDisturbance", "SpatialResponse", "ZoneMap", "interaction_matrix", "pad_profile",
           "ScanningGauge", "MDCDSeparator", "zone_average_matrix"]
