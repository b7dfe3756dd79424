"""Configuration of the twin (``papercd twin``) and the runtime (``papercd run``): strict pydantic models.

They live here, with the other configuration models, so that the configuration reference
(:mod:`papercd.app.docs`) reads them without the application layer importing the runtime;
:mod:`papercd.runtime.config` gives them under the runtime's names.

Each file has a ``[twin]`` or ``[runtime]`` table whose ``kind`` is ``"loop"``
(one FOPDT loop) or ``"cd"`` (the CD array with its scanning gauge). The
process and controller tables are those of ``papercd simulate`` (``[plant]``,
``[controller]``, ``[[disturbance]]`` ...) and ``papercd cd`` (``[machine]``,
``[response]``, ``[dynamics]``, ``[scanner]``, ``[control]``, ``[limits]`` ...),
validated by the same models. Unknown keys are errors. Endpoints must be on
the loopback interface unless ``allow_remote = true``.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal
from urllib.parse import urlparse

from pydantic import BeforeValidator, Field, field_validator, model_validator

from . import _schema
from .cd import (ControlConfig, DisturbanceConfig, DynamicsConfig, LimitsConfig, MachineConfig, MisalignmentConfig,
                 ResponseConfig, ScannerConfig)
from .config import ControllerTable, NoiseTable, PlantTable, Signal as SignalTable, _signal_list_in

__all__ = ["UserTable", "ServerSecurity", "TwinTable", "ActuatorTable", "FaultTable", "LoopTwinConfig",
           "CDTwinConfig", "NodeRef", "NodesTable", "ClientTable", "ControlServerTable", "RuntimeTable",
           "LoopRunConfig", "CDRunConfig", "load_twin_config", "load_run_config", "FAULT_KINDS", "check_endpoint"]

#: faults the twin can inject
FAULT_KINDS = ("gauge_dropout", "frozen_scan", "repeat_scan", "nan_bins", "speed_change", "actuator_stuck",
               "heartbeat_stop")

#: the security policies an endpoint may offer (papercd.runtime.security checks it names its own)
_Policy = Literal["None", "Basic256Sha256_Sign", "Basic256Sha256_SignAndEncrypt"]


# One configuration mechanism (papercd.app._schema): strict types, no inf/nan, unknown keys listed.
_Section = _schema.Table


def check_endpoint(url: str, allow_remote: bool) -> str:
    """Validate an endpoint ``opc.tcp://HOST:PORT[/path]``.

    Parameters
    ----------
    url : str
        The endpoint.
    allow_remote : bool
        Whether HOST may be other than loopback (127.0.0.0/8, ``localhost``, ``::1``).

    Returns
    -------
    str
        ``url``, unchanged.
    """
    u = urlparse(url)
    if u.scheme != "opc.tcp" or not u.hostname or u.port is None:
        raise ValueError(f"endpoint must look like opc.tcp://127.0.0.1:PORT/path, got {url!r}")
    if not allow_remote and not (u.hostname in ("localhost", "::1") or u.hostname.startswith("127.")):
        raise ValueError(f"endpoint host {u.hostname!r} is not loopback; set allow_remote = true to listen on "
                         "or connect to another interface")
    return url


class UserTable(_Section):
    """``[[security.users]]``: a user who may write, with the password from an env variable or a file."""

    name: str = Field(min_length=1)
    """User name an OPC UA client logs in with."""
    password_env: str | None = Field(None, min_length=1)
    """Environment variable holding the password (give this or `password_file`)."""
    password_file: str | None = Field(None, min_length=1)
    """File holding the password (its first line; give this or `password_env`)."""

    @model_validator(mode="after")
    def _one_source(self) -> "UserTable":
        if (self.password_env is None) == (self.password_file is None):
            raise ValueError(f"user {self.name!r}: give exactly one of password_env or password_file "
                             "(there is no default password)")
        return self


class ServerSecurity(_Section):
    """``[security]``: endpoint security, certificates and users of a server."""

    policies: list[_Policy] = Field(default_factory=lambda: ["Basic256Sha256_SignAndEncrypt"], min_length=1)
    """Security policies the endpoint offers."""
    anonymous_read: bool = False
    """Whether anonymous sessions may browse, read and subscribe (never write or call methods)."""
    users: list[UserTable] = Field(default_factory=list)
    """Users who may write and call methods (the `[[...users]]` tables below); a server that accepts writes
    needs one."""
    certificate_dir: str = "pki"
    """Directory of the server's key and self-signed certificate (generated on first run)."""


class TwinTable(_Section):
    """``[twin]``: what the twin runs and how fast."""

    kind: Literal["loop", "cd"]
    """A single FOPDT loop or the CD array with its scanning gauge."""
    endpoint: str
    """Where the server listens, `opc.tcp://HOST:PORT/path` (loopback unless `allow_remote`)."""
    allow_remote: bool = False
    """Whether the endpoint may be on another interface than loopback."""
    dt: float = Field(gt=0)
    """[s] Simulation step."""
    time_factor: float = Field(1.0, gt=0)
    """[process s per wall s] Speed of the process time (1 = real time)."""
    sync: Literal["free", "lockstep"] = "free"
    """`"free"`: a command acts from the step after it arrives (a plant); `"lockstep"`: after each sample
    the twin waits for the command answering it (the loop computes exactly what a simulation does)."""
    sync_timeout: float = Field(5.0, gt=0)
    """[wall s] How long a lockstep twin waits for a command."""
    sample_time: float | None = Field(None, gt=0)
    """[s] Loop twin: publishing interval, a whole multiple of `dt`; none: `dt` (a CD twin publishes per scan)."""
    heartbeat_period: float = Field(0.5, gt=0)
    """[wall s] Period of `Twin.Heartbeat`."""
    min_speed: float | None = Field(0.5, gt=0, le=1)
    """[relative to nominal] Slowest speed a speed change may reach; none: constant speed (the engines' exact
    fixed dead time)."""
    u0: float = 0.0
    """[input unit] Actuator setpoint before the first command."""

    @model_validator(mode="after")
    def _check(self) -> "TwinTable":
        check_endpoint(self.endpoint, self.allow_remote)
        if self.sample_time is not None:
            r = self.sample_time / self.dt
            if round(r) < 1 or abs(r - round(r)) > 1e-9 * max(r, 1):
                raise ValueError(f"twin.sample_time={self.sample_time} must be a whole multiple of twin.dt={self.dt}")
        return self


class ActuatorTable(_Section):
    """``[actuator]``: the limits the process itself enforces on written setpoints (a valve's travel)."""

    u_min: float | None = None
    """[input unit] Lower end of the actuator's travel; none: no limit."""
    u_max: float | None = None
    """[input unit] Upper end of the actuator's travel (> `u_min`); none: no limit."""
    max_rate: float | None = Field(None, gt=0)
    """[input unit / s] Stroke speed: the largest change per second; none: no limit."""

    @model_validator(mode="after")
    def _check(self) -> "ActuatorTable":
        if self.u_min is not None and self.u_max is not None and self.u_min >= self.u_max:
            raise ValueError(f"actuator.u_min={self.u_min} must be < actuator.u_max={self.u_max}")
        return self


class FaultTable(_Section):
    """``[[faults]]``: a fault the twin injects at a process time."""

    kind: Literal["gauge_dropout", "frozen_scan", "repeat_scan", "nan_bins", "speed_change", "actuator_stuck",
                  "heartbeat_stop"]
    """What goes wrong: no measurement quality, no new scans, old values with a new number, NaN bins, a
    machine speed change, an actuator that ignores its setpoint, the twin's heartbeat stopped."""
    start: float = Field(ge=0)
    """[s] Process time at which the fault starts."""
    duration: float | None = Field(None, gt=0)
    """[s] How long it lasts; none: until cleared (`Twin.ClearFaults`)."""
    value: float | None = None
    """[relative to nominal] `speed_change`: the new machine speed (> 0)."""
    bins: list[int] | None = None
    """`nan_bins`: which bins (0-based); none: all."""

    @model_validator(mode="after")
    def _check(self) -> "FaultTable":
        if self.kind == "speed_change" and (self.value is None or self.value <= 0):
            raise ValueError("faults: speed_change needs value = the new relative speed (> 0)")
        return self


class _TwinBase(_Section):
    description: str = ""
    """Free text."""
    twin: TwinTable
    security: ServerSecurity = Field(default_factory=ServerSecurity)
    actuator: ActuatorTable = Field(default_factory=ActuatorTable)
    faults: list[FaultTable] = Field(default_factory=list)


class LoopTwinConfig(_TwinBase):
    """A single-loop twin: ``[plant]``, disturbances and noise as in ``papercd simulate``."""

    plant: PlantTable
    disturbance: Annotated[list[SignalTable], BeforeValidator(_signal_list_in)] = Field(default_factory=list)
    """[input unit] Input load disturbances `[[disturbance]]` (signal tables, summed, before the dead time)."""
    output_disturbance: Annotated[list[SignalTable], BeforeValidator(_signal_list_in)] = Field(default_factory=list)
    """[output unit] Output disturbances `[[output_disturbance]]` (signal tables, added to the measurement)."""
    noise: NoiseTable | None = None
    speed: float = Field(1.0, gt=0)
    """[relative to nominal] Loop twin: the machine speed at the start (a `speed_change` fault changes it)."""


class CDTwinConfig(_TwinBase):
    """A CD twin: the process tables of ``papercd cd``."""

    machine: MachineConfig = Field(default_factory=MachineConfig)
    response: ResponseConfig = Field(default_factory=ResponseConfig)
    dynamics: DynamicsConfig = Field(default_factory=DynamicsConfig)
    misalignment: MisalignmentConfig = Field(default_factory=MisalignmentConfig)
    scanner: ScannerConfig = Field(default_factory=ScannerConfig)
    disturbance: DisturbanceConfig = Field(default_factory=DisturbanceConfig)

    @model_validator(mode="after")
    def _grid(self) -> "CDTwinConfig":
        r = self.scanner.scan_time / self.twin.dt
        if round(r) < 1 or abs(r - round(r)) > 1e-9 * max(r, 1):
            raise ValueError(f"scanner.scan_time={self.scanner.scan_time} must be a whole multiple of "
                             f"twin.dt={self.twin.dt}")
        if self.twin.sample_time is not None:
            raise ValueError("twin.sample_time is for a loop twin; a CD twin publishes once per scan")
        return self


# ------------------------------------------------------------------ runtime
class NodeRef(_Section):
    """A node id with the linear scaling ``raw = scale * engineering + offset``."""

    id: str = Field(min_length=1)
    """OPC UA node id, e.g. `"ns=2;s=Measurement.Value"`."""
    scale: float = 1.0
    """[raw unit per engineering unit] `raw = scale * engineering + offset` (non-zero)."""
    offset: float = 0.0
    """[raw unit] See `scale`."""

    @field_validator("scale")
    @classmethod
    def _nonzero(cls, v: float) -> float:
        if v == 0:
            raise ValueError("scale must be non-zero")
        return v


def _node_in(v: Any) -> Any:
    """TOML: string (node id) or table"""
    return {"id": v} if isinstance(v, str) else v


Node = Annotated[NodeRef, BeforeValidator(_node_in)]


class NodesTable(_Section):
    """``[nodes]``: where the runtime reads and writes on the process's server."""

    measurement: Node
    """The measurement (a value, or a CD profile)."""
    sequence: Node
    """The sample (scan) number, written last by the server: a new number means a new sample."""
    actuator: Node
    """Where the command is written (a value, or the CD setpoints)."""
    time: Node | None = None
    """The process time of the sample."""
    speed: Node | None = None
    """The relative machine speed (checked against `runtime.speed_range`)."""
    heartbeat: Node | None = None
    """The server's heartbeat counter (checked against `runtime.heartbeat_timeout`)."""
    command_sequence: Node | None = None
    """Where the number of the sample a command answers is written."""
    actuator_readback: Node | None = None
    """What the actuator does (checked against the command: a stuck actuator)."""
    runtime_heartbeat: Node | None = None
    """Where the runtime writes its own heartbeat."""


class ClientTable(_Section):
    """``[server]``: the process's OPC UA server the runtime connects to."""

    endpoint: str
    """The server's endpoint, `opc.tcp://HOST:PORT/path` (loopback unless `allow_remote`)."""
    allow_remote: bool = False
    """Whether the endpoint may be on another host than this one."""
    security: _Policy = "Basic256Sha256_SignAndEncrypt"
    """Security policy of the connection."""
    user: str | None = Field(None, min_length=1)
    """User to log in as (required: every write needs a user)."""
    password_env: str | None = Field(None, min_length=1)
    """Environment variable holding the password (give this or `password_file`)."""
    password_file: str | None = Field(None, min_length=1)
    """File holding the password (give this or `password_env`)."""
    certificate_dir: str = "pki"
    """Directory of the client's key and self-signed certificate (generated on first run)."""
    timeout: float = Field(4.0, gt=0)
    """[wall s] Request timeout."""

    @model_validator(mode="after")
    def _check(self) -> "ClientTable":
        check_endpoint(self.endpoint, self.allow_remote)
        if self.user is None:
            raise ValueError("server.user is required: the runtime writes actuators, and every write needs a user")
        if (self.password_env is None) == (self.password_file is None):
            raise ValueError("server: give exactly one of password_env or password_file (no default password)")
        return self


class ControlServerTable(_Section):
    """``[control_server]``: the runtime's own OPC UA server (operator commands, live values)."""

    endpoint: str
    """Where the runtime's server listens, `opc.tcp://HOST:PORT/path` (loopback unless `allow_remote`)."""
    allow_remote: bool = False
    """Whether the endpoint may be on another interface than loopback."""
    security: ServerSecurity = Field(default_factory=ServerSecurity)

    @model_validator(mode="after")
    def _check(self) -> "ControlServerTable":
        check_endpoint(self.endpoint, self.allow_remote)
        return self


class RuntimeTable(_Section):
    """``[runtime]``: the loop's timing, fault detection, files."""

    kind: Literal["loop", "cd"]
    """A single loop or a CD array (the configuration's other tables follow)."""
    time_factor: float = Field(1.0, gt=0)
    """[process s per wall s] The twin's: the watchdogs count in its time."""
    start_mode: Literal["auto", "manual"] = "auto"
    """Mode at the first start (a restart from a checkpoint continues in the saved mode)."""
    u0: float = 0.0
    """[input unit] Output before the first command (loop)."""
    setpoint_rate: float | None = Field(None, gt=0)
    """[output unit / s] Loop: the largest setpoint change per second (a new setpoint is ramped to); none:
    stepped."""
    stale_intervals: float = Field(3.0, gt=1)
    """[control intervals] Without a new sample for this long the measurement is stale: hold."""
    stale_min_wall: float = Field(0.2, ge=0)
    """[wall s] But never stale sooner than this."""
    repeat_limit: int = Field(0, ge=0)
    """Identical consecutive samples that make a fault (a frozen gauge); 0: off."""
    heartbeat_timeout: float | None = Field(5.0, gt=0)
    """[wall s] Without a change of the server's heartbeat for this long: hold; none: not checked."""
    runtime_heartbeat_period: float = Field(0.5, gt=0)
    """[wall s] Period of the runtime's own heartbeat (`nodes.runtime_heartbeat`)."""
    max_nan_fraction: float = Field(0.0, ge=0, lt=1)
    """Fraction of NaN bins tolerated in a CD profile (the controller holds those bins); beyond it: hold."""
    speed_range: list[float] = Field(default_factory=lambda: [0.5, 1.5])
    """[relative to nominal] `[low, high]`, 0 < low < high: outside, the speed is out of specification."""
    actuator_tolerance: float = Field(1e-6, ge=0)
    """[input unit] Readback farther than this from the command counts towards a stuck actuator."""
    stuck_intervals: int = Field(2, ge=1)
    """[control intervals] Consecutive readbacks off the command that make a stuck actuator: hold."""
    auto_recover: bool = True
    """Whether a cleared fault returns to the previous mode by itself (false: hold until released)."""
    reconnect_delay: float = Field(0.5, gt=0)
    """[wall s] Between reconnection attempts."""
    poll_interval: float | None = Field(None, gt=0)
    """[wall s] Between reads while waiting for a sample; none: a fiftieth of the control interval."""
    checkpoint: str | None = None
    """Checkpoint file (JSON, exact): a restarted runtime continues from it; none: no checkpoint."""
    audit_log: str | None = None
    """Audit log file (JSON lines); none: no audit log."""
    history: str | None = None
    """History, one row per interval: a `.csv` file or a `.parquet` directory; none: no history."""
    history_flush: int = Field(20, ge=1)
    """[control intervals] Between history writes."""
    durability: Literal["immediate", "deferred", "none"] = "deferred"
    """When the journal, checkpoint and history reach the disk. The journal (the samples answered since the
    newest checkpoint) is written before each command, the checkpoint after it in a worker thread; a killed
    process loses nothing either way. `"immediate"` fsyncs the journal before the command and each checkpoint
    before it counts as in place, so a power loss loses nothing either; `"deferred"` fsyncs the checkpoint in
    its thread right after the rename (a power loss may lose the last intervals); `"none"` never fsyncs."""
    max_intervals: int | None = Field(None, ge=1)
    """Stop after this many control intervals; none: run until stopped."""

    @model_validator(mode="after")
    def _check(self) -> "RuntimeTable":
        if len(self.speed_range) != 2:
            raise ValueError(f"runtime.speed_range must be [low, high], got {list(self.speed_range)}")
        lo, hi = self.speed_range
        if not 0 < lo < hi:
            raise ValueError(f"runtime.speed_range must be [low, high] with 0 < low < high, got {list(self.speed_range)}")
        if self.history is not None and not self.history.endswith((".csv", ".parquet")):
            raise ValueError(f"runtime.history must end in .csv or .parquet, got {self.history!r}")
        return self


class _RunBase(_Section):
    description: str = ""
    """Free text."""
    runtime: RuntimeTable
    server: ClientTable
    nodes: NodesTable
    control_server: ControlServerTable | None = None


class LoopRunConfig(_RunBase):
    """A single-loop runtime: ``[controller]`` (its ``ts`` is the control interval) and ``[plant]`` (its model)."""

    controller: ControllerTable
    plant: PlantTable | None = None
    """The process model the controller is built with (a predictive controller's internal model); none: a
    controller that takes none."""
    setpoint: float = 1.0
    """[output unit] Loop runtime: the setpoint at the first start (changeable while running)."""

    @model_validator(mode="after")
    def _ts(self) -> "LoopRunConfig":
        if self.controller.ts is None:
            raise ValueError("controller.ts is required: it is the runtime's control interval")
        return self


class CDRunConfig(_RunBase):
    """A CD runtime: the controller's model of the process and the controller, as in ``papercd cd``."""

    machine: MachineConfig = Field(default_factory=MachineConfig)
    response: ResponseConfig = Field(default_factory=ResponseConfig)
    dynamics: DynamicsConfig = Field(default_factory=DynamicsConfig)
    scanner: ScannerConfig = Field(default_factory=ScannerConfig)
    control: ControlConfig = Field(default_factory=ControlConfig)
    limits: LimitsConfig = Field(default_factory=LimitsConfig)

    @model_validator(mode="after")
    def _kind(self) -> "CDRunConfig":
        if self.control.kind == "none":
            raise ValueError("control.kind = 'none' has nothing to run")
        return self


def _read(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"{p}: file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{p}: TOML syntax error: {exc}") from None


def _kind_of(data: dict[str, Any], table: str) -> str:
    t = data.get(table)
    if not isinstance(t, dict) or t.get("kind") not in ("loop", "cd"):
        raise ValueError(f"[{table}] kind must be \"loop\" or \"cd\"")
    return t["kind"]


def _load(source: str | Path | dict[str, Any], table: str, loop_model: Any, cd_model: Any) -> Any:
    """Read ``source`` and validate it with the model its ``[table] kind`` names."""
    data = source if isinstance(source, dict) else _read(source)
    return _schema.validate(cd_model if _kind_of(data, table) == "cd" else loop_model, data)


def load_twin_config(source: str | Path | dict[str, Any]) -> LoopTwinConfig | CDTwinConfig:
    """Read and validate a twin configuration (a TOML path or a parsed dict).

    Parameters
    ----------
    source : str, Path or dict
        The file, or its parsed content.

    Returns
    -------
    LoopTwinConfig or CDTwinConfig

    Raises
    ------
    ConfigError
        One line naming the field (``papercd.app._schema.ConfigError``).
    """
    return _load(source, "twin", LoopTwinConfig, CDTwinConfig)


def load_run_config(source: str | Path | dict[str, Any]) -> LoopRunConfig | CDRunConfig:
    """Read and validate a runtime configuration (a TOML path or a parsed dict).

    Parameters
    ----------
    source : str, Path or dict
        The file, or its parsed content.

    Returns
    -------
    LoopRunConfig or CDRunConfig

    Raises
    ------
    ConfigError
        One line naming the field (``papercd.app._schema.ConfigError``).
    """
    return _load(source, "runtime", LoopRunConfig, CDRunConfig)
