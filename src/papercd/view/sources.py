"""Live sources of the view: a running runtime's own OPC UA server, or a twin, read every ``poll_interval``.

:class:`RuntimeSource` reads the ``urn:papercd:runtime`` nodes of ``papercd
run``'s ``[control_server]`` (mode, NE 107 status, faults, audit, the
measured and separated profiles, target, output, limits) and sends operator
commands through the runtime's methods (``SetMode``, ``ReleaseHold``,
``SetSetpoint``, ``SetManualOutput``), naming the logged-in operator in their
``Operator`` argument: the runtime runs them through the one command path
(:meth:`papercd.runtime.ControlLoop.command`: validated, bumpless, audited,
checkpointed). :class:`TwinSource` reads a twin's own nodes (the process only;
read-only). Each source reconnects by itself after a lost connection and says
so in the page.
"""

from __future__ import annotations

import asyncio
import json
from abc import ABC, abstractmethod
import logging
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from .config import SourceTable
from .store import Store, state_header

__all__ = ["CommandRefused", "RuntimeSource", "TwinSource", "make_source", "TWIN_FAULT_STATUS"]

_log = logging.getLogger("papercd.view")

#: a twin's fault -> the NE 107 status the runtime gives what it sees of it (papercd.runtime.loop.FAULT_STATUS)
TWIN_FAULT_STATUS = {"gauge_dropout": "failure", "heartbeat_stop": "failure", "frozen_scan": "function_check",
                     "repeat_scan": "function_check", "nan_bins": "out_of_specification",
                     "speed_change": "out_of_specification", "actuator_stuck": "maintenance_required"}
_PRECEDENCE = ["failure", "function_check", "out_of_specification", "maintenance_required", "good"]


class CommandRefused(ValueError):
    """The runtime (or the view) refused an operator command; the message says why."""


def _errors() -> tuple[type[BaseException], ...]:
    from asyncua import ua

    return (OSError, asyncio.TimeoutError, ConnectionError, ua.UaError, RuntimeError)


class _OpcSource(ABC):
    """Connection handling shared by the two sources."""

    namespace = ""
    prefix = ""  # of the string node ids

    def __init__(self, cfg: SourceTable, store: Store, *, poll_interval: float = 0.1,
                 base_dir: Path | None = None) -> None:
        from ..runtime.security import resolve_password

        self.cfg = cfg
        self.store = store
        self.poll_interval = poll_interval
        self.base_dir = Path.cwd() if base_dir is None else Path(base_dir)
        self.password = resolve_password(cfg.password_env, cfg.password_file, base=self.base_dir,
                                         what="source") if cfg.user else None
        self.client: Any = None
        self.ns = 2
        self._stop = asyncio.Event()
        self._polling = asyncio.Lock()  # a command's read after it and the periodic read take turns
        self.reads = 0

    @property
    def can_write(self) -> bool:
        return False

    def describe(self) -> str:
        return self.cfg.endpoint

    async def _connect(self) -> None:
        from asyncua import Client

        from ..runtime.security import apply_client_security

        c = Client(self.cfg.endpoint, timeout=self.cfg.timeout)
        if self.cfg.user:
            c.set_user(self.cfg.user)
            c.set_password(self.password)
        cdir = Path(self.cfg.certificate_dir)
        await apply_client_security(c, self.cfg.security, cdir if cdir.is_absolute() else self.base_dir / cdir,
                                    "view", "urn:papercd:view:client")
        await c.connect()
        self.client = c
        try:
            self.ns = await c.get_namespace_index(self.namespace)
        except ValueError:
            await self._disconnect()
            raise RuntimeError(f"{self.cfg.endpoint} has no namespace {self.namespace}: is it a papercd "
                               f"{'runtime control server' if 'runtime' in self.namespace else 'twin'}?") from None
        await self._setup()

    async def _disconnect(self) -> None:
        c, self.client = self.client, None
        if c is not None:
            try:
                await asyncio.wait_for(c.disconnect(), timeout=1.0)
            except Exception:  # noqa: BLE001 - the connection is already gone
                pass

    def node(self, name: str) -> Any:
        from asyncua import ua

        return self.client.get_node(ua.NodeId(self.prefix + name, self.ns))

    async def read(self, names: list[str]) -> dict[str, Any]:
        dvs = await self.client.read_attributes([self.node(n) for n in names])
        self.reads += 1
        return {n: (None if dv.Value is None else dv.Value.Value) for n, dv in zip(names, dvs)}

    async def run(self) -> None:
        """Read until :meth:`stop`; reconnect after an error."""
        errors = _errors()
        while not self._stop.is_set():
            if self.client is None:
                try:
                    await self._connect()
                    self.store.set_connection(True)
                except errors as exc:
                    await self._disconnect()
                    self.store.set_connection(False, f"cannot connect to {self.cfg.endpoint}: "
                                                     f"{type(exc).__name__}: {exc}"[:300])
                    await self._sleep(1.0)
                    continue
            try:
                async with self._polling:
                    await self._poll()
            except errors as exc:
                await self._disconnect()
                self.store.set_connection(False, f"lost {self.cfg.endpoint}: {type(exc).__name__}"[:300])
                await self._sleep(0.5)
                continue
            await self._sleep(self.poll_interval)
        await self._disconnect()

    async def _sleep(self, s: float) -> None:
        try:
            await asyncio.wait_for(self._stop.wait(), s)
        except asyncio.TimeoutError:
            pass

    def stop(self) -> None:
        self._stop.set()

    @abstractmethod
    async def _setup(self) -> None:
        """After connecting: what the server serves (``Store.configure``)."""

    @abstractmethod
    async def _poll(self) -> None:
        """One read of the server into the store."""

    async def command(self, action: str, value: Any, *, operator: str, zones: list[int] | None = None) -> Any:
        raise CommandRefused("this source takes no operator actions")


def _faults(text: Any) -> list[str]:
    try:
        v = json.loads(text) if isinstance(text, str) else []
    except ValueError:
        return []
    return [str(x) for x in v] if isinstance(v, list) else []


class RuntimeSource(_OpcSource):
    """The runtime's own OPC UA server (``[control_server]`` of ``papercd run``)."""

    namespace = "urn:papercd:runtime"
    prefix = "Runtime."
    _SMALL = ["Sequence", "Mode", "PreviousMode", "Status", "Faults", "Time"]

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._seq: int | None = None
        self._audit_due = 0.0

    @property
    def can_write(self) -> bool:
        return self.cfg.user is not None

    async def _setup(self) -> None:
        v = await self.read(["Kind", "Limits", "Output"])
        kind = v["Kind"]
        if kind not in ("cd", "loop"):
            raise RuntimeError(f"the runtime's Kind is {kind!r}")
        try:
            limits = json.loads(v["Limits"] or "{}")
        except ValueError:
            limits = {}
        meta: dict[str, Any] = {"kind": kind, "limits": limits, "source": "runtime", "endpoint": self.cfg.endpoint,
                                "can_write": self.can_write}
        if kind == "cd":
            t = await self.read(["Target"])
            meta.update(n_bins=len(t["Target"]), n_zones=len(v["Output"]))
        else:
            meta.update(n_bins=1, n_zones=1)
        self.kind = kind
        self._seq = None
        self.store.configure(meta)

    def _state(self, v: dict[str, Any]) -> dict[str, Any]:
        seq = v.get("Sequence")
        t = v.get("Time")
        return state_header(v.get("Mode") or "", v.get("PreviousMode") or "", v.get("Status") or "",
                            _faults(v.get("Faults")), None if seq is None or seq < 0 else int(seq),
                            None if t is None or not math.isfinite(t) else float(t))

    async def _poll(self) -> None:
        small = await self.read(self._SMALL)
        seq = small["Sequence"]
        now = time.monotonic()
        if seq is not None and seq >= 0 and seq != self._seq:
            if self.kind == "cd":
                names = self._SMALL + ["Measurement", "CDProfile", "Output", "ManualOutput", "Target"]
                v = await self.read(names)  # one read: the arrays belong to the sequence number read with them
                cd = np.asarray(v["CDProfile"], dtype=float)
                scan = np.asarray(v["Measurement"], dtype=float)
                if cd.size != scan.size:  # nothing separated yet
                    cd = scan - np.nanmean(scan) if np.isfinite(scan).any() else scan
                st = self._state(v)
                self.store.add_cd(v["Sequence"], st["t"] if st["t"] is not None else math.nan, cd, scan,
                                  v["Output"], st, target=v["Target"], u_manual=v["ManualOutput"])
            else:
                names = self._SMALL + ["Measurement", "Setpoint", "Output", "ManualOutput"]
                v = await self.read(names)
                st = self._state(v)
                self.store.add_loop(v["Sequence"], st["t"] if st["t"] is not None else math.nan,
                                    _num(v["Measurement"]), _num(v["Setpoint"]), _num(v["Output"]), st,
                                    u_manual=_num(v["ManualOutput"]))
            self._seq = int(v["Sequence"])
        else:
            self.store.set_state(self._state(small))
        if now >= self._audit_due:
            await self.read_audit()

    async def read_audit(self) -> list[dict[str, Any]]:
        """Read the runtime's last audit events into the store (every second, and after a command)."""
        self._audit_due = time.monotonic() + 1.0
        v = await self.read(["Audit"])
        try:
            events = json.loads(v["Audit"] or "[]")
        except ValueError:
            events = []
        self.store.merge_events(events)
        return events

    async def command(self, action: str, value: Any, *, operator: str, zones: list[int] | None = None) -> Any:
        """Send one operator command through the runtime's method, naming ``operator``.

        Parameters
        ----------
        action : {"mode", "release_hold", "setpoint", "manual_output"}
            What to do; ``value`` is the mode name, the setpoint (a number; CD: a flat target), or the
            output (a number; CD: the value of ``zones``, the other zones keep their manual output).
        operator : str
            The logged-in user (the runtime's audit log records it).
        zones : list of int, optional
            CD manual output: first and last zone (0-based, inclusive); default all.

        Raises
        ------
        CommandRefused
            The runtime refused it (its reason, from its audit log) or it could not be sent.
        """
        from asyncua import ua

        if self.client is None:
            raise CommandRefused("not connected to the runtime")
        vt = ua.VariantType
        if action == "mode":
            method, args = "SetMode", [ua.Variant(str(value), vt.String)]
        elif action == "release_hold":
            method, args = "ReleaseHold", []
        elif action == "setpoint":
            method, args = "SetSetpoint", [ua.Variant(json.dumps(float(value)), vt.String)]
        elif action == "manual_output":
            if self.kind == "cd":
                cur = np.asarray((await self.read(["ManualOutput"]))["ManualOutput"], dtype=float)
                lo, hi = (0, cur.size - 1) if zones is None else zones
                new = cur.copy()
                new[lo:hi + 1] = float(value)
                payload: Any = new.tolist()
            else:
                payload = float(value)
            method, args = "SetManualOutput", [ua.Variant(json.dumps(payload), vt.String)]
        else:
            raise CommandRefused(f"unknown action {action!r}")
        obj = self.client.get_node(ua.NodeId("Runtime", self.ns))
        try:
            await obj.call_method(f"{self.ns}:{method}", *args, ua.Variant(operator, vt.String))
        except ua.UaStatusCodeError as exc:
            reason = ""
            try:
                events = await self.read_audit()
                refused = [e for e in events if e.get("event") == "refused"]
                if refused and exc.code == ua.StatusCodes.BadInvalidArgument:
                    reason = str(refused[-1].get("error", ""))
            except _errors():
                pass
            raise CommandRefused(reason or f"the runtime refused {method}: {type(exc).__name__}") from None
        await self.read_audit()
        async with self._polling:
            await self._poll()
        return True


def _num(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


class TwinSource(_OpcSource):
    """A twin's own nodes: the process as the gauge and the valves see it (no controller, no commands)."""

    namespace = "urn:papercd:twin"

    async def _setup(self) -> None:
        from asyncua import ua

        try:
            prof = (await self.read(["Measurement.Profile"]))["Measurement.Profile"]
            self.kind = "cd" if isinstance(prof, list) else "loop"
        except ua.UaStatusCodeError:
            self.kind = "loop"
        lim = await self.read(["Actuator.Min", "Actuator.Max", "Actuator.Position"])
        f = lambda v: None if v is None or not math.isfinite(v) else float(v)  # noqa: E731
        meta: dict[str, Any] = {"kind": self.kind, "source": "twin", "endpoint": self.cfg.endpoint,
                                "can_write": False,
                                "limits": {"u_min": f(lim["Actuator.Min"]), "u_max": f(lim["Actuator.Max"])}}
        if self.kind == "cd":
            meta.update(n_bins=len(prof), n_zones=len(lim["Actuator.Position"]))
        else:
            meta.update(n_bins=1, n_zones=1)
        self._seq: int | None = None
        self.store.configure(meta)

    async def _poll(self) -> None:
        meas = "Measurement.Profile" if self.kind == "cd" else "Measurement.Value"
        v = await self.read(["Measurement.Sequence", meas, "Measurement.Time", "Actuator.Position",
                             "Twin.ActiveFaults"])
        kinds = []
        try:
            kinds = [f.get("kind") for f in json.loads(v["Twin.ActiveFaults"] or "[]") if isinstance(f, dict)]
        except ValueError:
            pass
        statuses = [TWIN_FAULT_STATUS.get(k, "failure") for k in kinds] + ["good"]
        status = min(statuses, key=_PRECEDENCE.index)
        seq = v["Measurement.Sequence"]
        st = state_header("twin", "twin", status, sorted(set(kinds)), None if seq is None or seq < 0 else int(seq),
                          _num(v["Measurement.Time"]))
        if seq is None or seq < 0 or seq == self._seq:
            self.store.set_state(st)
            return
        if self.kind == "cd":
            scan = np.asarray(v[meas], dtype=float)
            # the twin has no MD/CD separation: its CD profile is the scan about its mean
            cd = scan - np.nanmean(scan) if np.isfinite(scan).any() else scan
            self.store.add_cd(seq, st["t"], cd, scan, v["Actuator.Position"], st)
        else:
            self.store.add_loop(seq, st["t"], _num(v[meas]), None, _num(v["Actuator.Position"]), st)
        self._seq = int(seq)


def make_source(cfg: SourceTable, store: Store, *, poll_interval: float, base_dir: Path | None = None) -> Any:
    """The live source of a ``[source]`` table.

    Parameters
    ----------
    cfg : SourceTable
        ``[source]``.
    store : Store
        Where the source puts what it reads.
    poll_interval : float
        Wall seconds between reads.
    base_dir : Path, optional
        Directory of relative password files and certificates.

    Returns
    -------
    RuntimeSource or TwinSource
    """
    cls = RuntimeSource if cfg.kind == "runtime" else TwinSource
    return cls(cfg, store, poll_interval=poll_interval, base_dir=base_dir)
