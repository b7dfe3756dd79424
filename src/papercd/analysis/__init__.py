"""LTI forms of the controllers, margins with the exact delay, robustness maps, the paper's claims.

>>> import papercd as pc
>>> from papercd.analysis import margins
>>> m = margins(pc.FOPDT(1.14, 2.43, 8.0), pc.PI(0.133, 0.0547, ts=0.01))
>>> bool(m.stable), round(m.dm, 1)
(True, 17.2)
"""

from . import claims
from .loop import (LoopResponse, PadeAccuracyWarning, loop, loop_response, pade_controller, pade_delay, pade_loop,
                   setpoint_path)
from .margins import Margins, margins
from .plots import bode_plot, nyquist_plot, robustness_heatmap
from .robustness import RobustnessMap, grid_plants, robustness_map, robustness_map_simulated
from .simulated import SimulatedMargins, simulated_margins
from .stability import Stability, closed_loop_stable, stability

__all__ = ["loop", "loop_response", "setpoint_path", "LoopResponse", "pade_loop", "pade_controller", "pade_delay",
           "PadeAccuracyWarning", "margins", "Margins", "stability", "Stability", "closed_loop_stable",
           "robustness_map", "robustness_map_simulated", "RobustnessMap", "grid_plants", "simulated_margins",
           "SimulatedMargins", "bode_plot",
           "nyquist_plot", "robustness_heatmap", "claims"]
