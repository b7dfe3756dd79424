"""Controllers, one module each, sharing one discrete-time ``step(r, y)`` interface."""

from .base import Controller, LinearForm
from .pi import PI

__all__ = ["Controller", "LinearForm", "PI"]
