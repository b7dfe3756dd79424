"""The closed-loop engine, results and metrics."""

from .engine import simulate, time_grid
from .result import SimResult

__all__ = ["simulate", "time_grid", "SimResult"]
