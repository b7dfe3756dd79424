"""Configuration of the operator view: the models live in :mod:`papercd.app.view` (with the other commands'
models, documented in the configuration reference); this module names them for the view package."""

from ..app.view import (ReplayTable, SourceTable, ViewConfig, ViewTable, ViewUserTable, is_loopback_host,
                        load_view_config)

__all__ = ["ViewTable", "ViewUserTable", "SourceTable", "ReplayTable", "ViewConfig", "load_view_config",
           "is_loopback_host"]
