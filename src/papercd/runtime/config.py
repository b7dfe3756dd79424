"""Configuration of the twin (``papercd twin``) and the runtime (``papercd run``): strict pydantic models.

The models are :mod:`papercd.app.runtime_config`'s, beside the other configuration models (the
configuration reference reads them there); this module gives them under the runtime's names.
"""

from __future__ import annotations

from ..app.runtime_config import (FAULT_KINDS, ActuatorTable, CDRunConfig, CDTwinConfig, ClientTable,
                                  ControlServerTable, FaultTable, LoopRunConfig, LoopTwinConfig, NodeRef, NodesTable,
                                  RuntimeTable, ServerSecurity, TwinTable, UserTable, _Policy, check_endpoint,
                                  load_run_config, load_twin_config)
from .security import SECURITY_POLICIES

__all__ = ["UserTable", "ServerSecurity", "TwinTable", "ActuatorTable", "FaultTable", "LoopTwinConfig",
           "CDTwinConfig", "NodeRef", "NodesTable", "ClientTable", "ControlServerTable", "RuntimeTable",
           "LoopRunConfig", "CDRunConfig", "load_twin_config", "load_run_config", "FAULT_KINDS", "check_endpoint"]

assert set(_Policy.__args__) == set(SECURITY_POLICIES)  # noqa: S101 - one list of policy names
