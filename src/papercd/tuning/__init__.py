"""Tuning rules and the robust tuner."""

from .rules import dahlin, paper_rules, simc, simc_params

__all__ = ["simc", "simc_params", "dahlin", "paper_rules"]
