"""Tuning rules, the robust tuner and its Pareto fronts."""

from .front import FRONT_BOUNDS, TuneFront, tune_front
from .robust import TuneConvergence, TuneReport, TuneResult, default_budget, tune, uncertainty_set
from .rules import dahlin, paper_rules, simc, simc_params

__all__ = ["simc", "simc_params", "dahlin", "paper_rules", "tune", "TuneResult", "TuneReport", "TuneConvergence",
           "default_budget", "uncertainty_set", "tune_front", "TuneFront", "FRONT_BOUNDS"]
