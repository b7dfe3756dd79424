"""The closed-loop engine, results and metrics."""

from .engine import simulate, time_grid
from .result import SimResult
from .sweep import load_sweep, run_sweep

__all__ = ["simulate", "time_grid", "SimResult", "run_sweep", "load_sweep"]
