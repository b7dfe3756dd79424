"""Tuning rules and the robust tuner."""
