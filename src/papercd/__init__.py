"""papercd: cross-direction basis weight control for paper machines.

The core is the modified predictive active disturbance rejection controller
(M-PADRC) of the paper "Design of Modified Predictive Active Disturbance
Rejection Controller for Cross Direction Basis Weight Control Process of Paper
Machine", with an exact dead-time process simulator, the paper's rival
controllers and classic baselines, analysis, tuning and the paper's
reproduction. docs/controllers.md cites the paper and states every
controller's equations.

>>> import papercd as pc
>>> plant = pc.FOPDT(1.14, 2.43, 8.0)
"""

from . import analysis, control, ident, plant, sim, tuning
from .control import LADRC, MPADRC, PADRC, PI, Controller, DelayedInputADRC, LinearForm
from .control import LADRC2, NLADRC, PNLADRC, FilteredSmithPI, FuzzyPIDSmith
from .plant import FOPDT, Constant, FilteredNoise, Ramp, Sine, Step, WhiteNoise
from .sim import SimResult, simulate
from .control.cd import ActuatorLimits, DecentralisedCD, SteadyStateCDMPC, ZoneMapper
from .plant.cd import CDDisturbance, CDProcess, SpatialResponse
from .plant.scanner import MDCDSeparator, ScanningGauge
from .sim.cd_sim import CDResult, simulate_cd
from .tuning import tune
from .ident import identify

__version__ = "0.1.0"


def __getattr__(name: str):
    # The application layer (configuration files, runners, code export) is imported on first use
    # only: the library never needs it, and `import papercd` stays light.
    if name == "run_cd_config":
        from .app.cd import run_cd_config

        return run_cd_config
    if name == "export":
        import importlib

        return importlib.import_module(".export", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["FOPDT", "Step", "Ramp", "Sine", "Constant", "WhiteNoise", "FilteredNoise", "Controller",
           "LinearForm", "PI", "LADRC", "DelayedInputADRC", "PADRC", "MPADRC",
           "FuzzyPIDSmith", "FilteredSmithPI", "LADRC2", "NLADRC", "PNLADRC", "tuning", "analysis", "tune",
           "CDProcess", "CDDisturbance", "SpatialResponse", "ScanningGauge", "MDCDSeparator", "ActuatorLimits",
           "ZoneMapper", "DecentralisedCD", "SteadyStateCDMPC", "simulate_cd", "CDResult", "run_cd_config",
           "simulate", "SimResult", "control", "plant", "sim", "ident", "identify", "__version__"]
