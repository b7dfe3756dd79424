"""LTI forms of the controllers, margins with the exact delay, robustness maps."""
