"""The digital twin: papercd's process behind an OPC UA server (``papercd twin CONFIG.toml``).

The process is the library's own stepping simulator (:class:`papercd.sim.Stepper`
for one loop, :class:`papercd.sim.CDStepper` for the CD array and its gauge),
so the twin gives the trajectories of ``simulate`` / ``simulate_cd`` for the
same inputs. It runs in real time or faster (``time_factor`` process seconds per
wall second). ``sync = "lockstep"`` makes it wait, after publishing each
sample, for the command that answers it (``Actuator.CommandSequence`` equal to
the sample's number, at most ``sync_timeout`` wall seconds): the closed loop
then does exactly what the engine computes, which is what commissioning tests
and the test suite need; ``"free"`` runs like a plant, commands acting when
they arrive.

Address space (namespace ``urn:papercd:twin``, string ids, ``ns=2``):

=============================  ===========================================================
``Measurement.Value``          loop: the measurement (Double), StatusCode = quality
``Measurement.Profile``        CD: the scanned profile (Double[M]), StatusCode = quality
``Measurement.Sequence``       sample (scan) number, Int64
``Measurement.Time``           process time of the sample, s
``Machine.Speed``              relative machine speed (1 = nominal)
``Actuator.Setpoint``          written by the controller (Double or Double[N]), users only
``Actuator.CommandSequence``   the sample number a command answers (lockstep), users only
``Actuator.Position``          what the actuator does: setpoint through the process's limits
``Actuator.Min``/``Max``       the actuator's travel (NaN: none)
``Twin.Heartbeat``             counter, one per ``heartbeat_period`` wall seconds
``Twin.RuntimeHeartbeat``      written by the runtime (users only)
``Twin.ProcessTime``           process time now, s
``Twin.RealTimeFactor``        process seconds per wall second achieved
``Twin.ActiveFaults``          JSON list of the active faults
``Twin.InjectFault(kind, duration, value, bins)`` and ``Twin.ClearFaults()``: methods
=============================  ===========================================================
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import time
from datetime import datetime, timezone
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..sim.stepper import CDStepper, Stepper
from .config import FAULT_KINDS, CDTwinConfig, FaultTable, LoopTwinConfig, load_twin_config
from .security import (Credentials, PasswordUserManager, ReadOnlyAnonymousRuleset, ensure_certificate,
                       resolve_password, server_policies)

__all__ = ["Twin", "TWIN_NAMESPACE", "build_process", "server_credentials", "start_server", "run_twin",
           "freeze_heap"]

#: the twin's namespace URI (index 2 on a twin server)
TWIN_NAMESPACE = "urn:papercd:twin"

_log = logging.getLogger("papercd.twin")


def freeze_heap() -> None:
    """Move everything allocated so far out of the garbage collector's sight (``gc.freeze``).

    A long-running server's heap (asyncua, numpy, scipy, the built controller: some 10^5 objects)
    would otherwise be traversed by every full collection -- a pause of tens to over a hundred
    milliseconds at an arbitrary point of a control cycle (measured: 175 ms at a load average of 7).
    What is allocated later is still collected as usual.
    """
    import gc

    gc.collect()
    gc.freeze()


def server_credentials(security: Any, base: Path, what: str) -> list[Credentials]:
    """The users of a server's ``[security]`` table with their passwords.

    Parameters
    ----------
    security : ServerSecurity
        The table.
    base : Path
        Directory of relative password files.
    what : str
        The server's name (in messages).

    Raises
    ------
    SecretError
        A password cannot be had.
    ValueError
        No user at all: a server that accepts writes needs one.
    """
    out = []
    for u in security.users:
        pw = resolve_password(u.password_env, u.password_file, base=base, what=f"{what} user {u.name!r}")
        out.append(Credentials(u.name, pw))
    if not out:
        raise ValueError(f"{what}: [[security.users]] is empty; a server that accepts writes needs at least one "
                         "user with a password (from password_env or password_file); there is no default")
    return out


async def start_server(server: Any, endpoint: str, name: str, security: Any, users: list[Credentials],
                       base: Path, app_uri: str) -> None:
    """Configure security and users of an asyncua server and start it (the twin's and the runtime's).

    Parameters
    ----------
    server : asyncua.Server
        A new server.
    endpoint, name, app_uri : str
        Its endpoint, name and application URI.
    security : ServerSecurity
        Policies, anonymous access, certificate directory.
    users : list of Credentials
        Who may write.
    base : Path
        Directory of a relative certificate directory.
    """
    from asyncua import ua

    await server.init()
    server.set_endpoint(endpoint)
    server.set_server_name(name)
    await server.set_application_uri(app_uri)
    server.set_security_policy(server_policies(list(security.policies)), permission_ruleset=ReadOnlyAnonymousRuleset())
    tokens = [ua.UserNameIdentityToken]
    if security.anonymous_read:
        tokens.insert(0, ua.AnonymousIdentityToken)
    server.set_identity_tokens(tokens)
    if any(p != "None" for p in security.policies):
        cdir = Path(security.certificate_dir)
        cert, key = await ensure_certificate(cdir if cdir.is_absolute() else base / cdir, "server", app_uri,
                                             server=True)
        await server.load_certificate(str(cert))
        await server.load_private_key(str(key))
    server.iserver.user_manager = PasswordUserManager(users, security.anonymous_read)
    await server.start()


@dataclass
class _Fault:
    kind: str
    start: float
    end: float  # inf: until cleared
    value: float | None = None
    bins: list[int] | None = None

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "start": self.start, "end": None if math.isinf(self.end) else self.end,
                "value": self.value, "bins": self.bins}


def build_process(cfg: LoopTwinConfig | CDTwinConfig) -> tuple[Any, Any]:
    """The library process a twin configuration describes, and (CD) its setup.

    Returns
    -------
    (Stepper or CDStepper, CDSetup or None)
    """
    tw = cfg.twin
    if isinstance(cfg, LoopTwinConfig):
        def signal(items: list[Any]) -> Any:
            if not items:
                return None
            total = items[0].build()
            for s in items[1:]:
                total = total + s.build()
            return total

        st = Stepper(cfg.plant.build(), tw.dt, disturbance=signal(cfg.disturbance),
                     output_disturbance=signal(cfg.output_disturbance),
                     noise=None if cfg.noise is None else cfg.noise.build(), speed=cfg.speed,
                     min_speed=tw.min_speed, u0=tw.u0)
        if st.batch_size != 1:
            raise ValueError("a loop twin runs one loop; [plant] and the signals must not be per-loop lists")
        return st, None
    from ..app.cd import build_cd

    data: dict[str, Any] = {k: getattr(cfg, k) for k in ("machine", "response", "dynamics", "misalignment",
                                                          "scanner", "disturbance")}
    data.update(control={"kind": "none", "start_scan": 0}, run={"dt": tw.dt, "n_scans": 2})
    setup = build_cd(data)
    st = CDStepper(setup.process, gauge=setup.gauge, disturbance=setup.disturbance, dt=tw.dt, speed=setup.speed,
                   min_speed=tw.min_speed, u0=tw.u0)
    return st, setup


class Twin:
    """An OPC UA server running papercd's process (see the module docstring).

    Parameters
    ----------
    config : LoopTwinConfig, CDTwinConfig, dict or path
        The configuration.
    base_dir : Path, optional
        Directory that relative paths (certificates, password files) are
        resolved against (default: the working directory).
    """

    def __init__(self, config: Any, *, base_dir: Path | None = None) -> None:
        self.config = config if isinstance(config, (LoopTwinConfig, CDTwinConfig)) else load_twin_config(config)
        self.base_dir = Path.cwd() if base_dir is None else Path(base_dir)
        self.kind = self.config.twin.kind
        # passwords first: a writable twin without one must not start
        self._users = server_credentials(self.config.security, self.base_dir, "twin")
        self.process, self.setup = build_process(self.config)
        tw = self.config.twin
        if self.kind == "cd":
            self.n_out, self.n_in = self.setup.process.n_bins, self.setup.process.n_zones
            self.sample_steps = self.process.ns
        else:
            self.n_out = self.n_in = 1
            self.sample_steps = round((tw.sample_time or tw.dt) / tw.dt)
        act = self.config.actuator
        self.u_min = -np.inf if act.u_min is None else act.u_min
        self.u_max = np.inf if act.u_max is None else act.u_max
        self.position = np.clip(np.full(self.n_in, float(tw.u0)), self.u_min, self.u_max)
        self.seq = -1
        self.faults: list[_Fault] = [_Fault(f.kind, f.start, f.start + f.duration if f.duration else math.inf,
                                            f.value, f.bins) for f in self.config.faults]
        self._last_published: np.ndarray | None = None
        self._heartbeat = 0
        self._command_seq = -1
        self._command_event = asyncio.Event()
        self._stop = asyncio.Event()
        self._tasks: list[asyncio.Task] = []
        self.server: Any = None
        self.nodes: dict[str, Any] = {}
        self.records: list[dict[str, Any]] = []  # per sample: seq, t, measurement, position (for tests)
        self.keep_records = False
        self.samples_published = 0
        self.wall_start = 0.0
        self.lockstep_timeouts = 0

    # ------------------------------------------------------------ set-up
    async def start(self) -> None:
        """Start the server and the process."""
        from asyncua import Server, ua
        from asyncua.common.callback import CallbackType

        tw = self.config.twin
        self.server = Server()
        await start_server(self.server, tw.endpoint, "papercd twin", self.config.security, self._users,
                           self.base_dir, "urn:papercd:twin:server")
        ns = await self.server.register_namespace(TWIN_NAMESPACE)
        objects = self.server.nodes.objects
        root = await objects.add_object(ua.NodeId("Twin", ns), ua.QualifiedName("Twin", ns))
        vt = ua.VariantType
        arr_out = self.kind == "cd"

        async def var(name: str, value: Any, vtype: Any, writable: bool = False) -> Any:
            node = await root.add_variable(ua.NodeId(name, ns), ua.QualifiedName(name, ns), ua.Variant(value, vtype))
            if writable:
                await node.set_writable()
            self.nodes[name] = node
            return node

        meas = "Measurement.Profile" if arr_out else "Measurement.Value"
        await var(meas, [math.nan] * self.n_out if arr_out else math.nan, vt.Double)
        self._meas_name = meas
        await var("Measurement.Sequence", -1, vt.Int64)
        await var("Measurement.Time", 0.0, vt.Double)
        await var("Machine.Speed", self.process.speed(), vt.Double)
        u0 = self.position.tolist() if arr_out else float(self.position[0])
        await var("Actuator.Setpoint", u0, vt.Double, writable=True)
        await var("Actuator.CommandSequence", -1, vt.Int64, writable=True)
        await var("Actuator.Position", u0, vt.Double)
        await var("Actuator.Min", float(self.u_min) if np.isfinite(self.u_min) else math.nan, vt.Double)
        await var("Actuator.Max", float(self.u_max) if np.isfinite(self.u_max) else math.nan, vt.Double)
        await var("Twin.Heartbeat", 0, vt.Int64)
        await var("Twin.RuntimeHeartbeat", 0, vt.Int64, writable=True)
        await var("Twin.ProcessTime", 0.0, vt.Double)
        await var("Twin.RealTimeFactor", 0.0, vt.Double)
        await var("Twin.ActiveFaults", "[]", vt.String)

        async def inject(parent: Any, *args: Any) -> list[Any]:
            kind, duration, value, bins = (a.Value if isinstance(a, ua.Variant) else a for a in args)
            try:
                self.inject_fault(kind, duration=duration if duration > 0 else None,
                                  value=None if value is None or math.isnan(value) else value,
                                  bins=[int(b) for b in bins.split(",") if b.strip()] if bins else None)
            except ValueError as exc:
                raise ua.UaStatusCodeError(ua.StatusCodes.BadInvalidArgument) from exc
            return [ua.Variant(True, vt.Boolean)]

        async def clear(parent: Any) -> list[Any]:
            self.clear_faults()
            return [ua.Variant(True, vt.Boolean)]

        await root.add_method(ua.NodeId("Twin.InjectFault", ns), ua.QualifiedName("InjectFault", ns), inject,
                              [vt.String, vt.Double, vt.Double, vt.String], [vt.Boolean])
        await root.add_method(ua.NodeId("Twin.ClearFaults", ns), ua.QualifiedName("ClearFaults", ns), clear, [],
                              [vt.Boolean])
        self._seq_nodeid = self.nodes["Actuator.CommandSequence"].nodeid
        self.server.subscribe_server_callback(CallbackType.PostWrite, self._on_write)
        self._stop.clear()
        self.wall_start = time.perf_counter()
        self._tasks = [asyncio.create_task(self._run_process(), name="twin-process"),
                       asyncio.create_task(self._run_heartbeat(), name="twin-heartbeat")]

    async def stop(self) -> None:
        """Stop the process and the server."""
        self._stop.set()
        self._command_event.set()
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            try:
                await t
            except (asyncio.CancelledError, Exception):  # noqa: BLE001 - shutting down
                pass
        self._tasks = []
        if self.server is not None:
            await self.server.stop()
            self.server = None

    async def __aenter__(self) -> "Twin":
        await self.start()
        return self

    async def __aexit__(self, *exc: Any) -> None:
        await self.stop()

    async def _on_write(self, event: Any, dispatcher: Any) -> None:
        for wv in event.request_params.NodesToWrite:
            if wv.NodeId == self._seq_nodeid:
                self._command_event.set()

    # ------------------------------------------------------------ faults
    def inject_fault(self, kind: str, *, duration: float | None = None, value: float | None = None,
                     bins: list[int] | None = None, start: float | None = None) -> None:
        """Start a fault now (or at process time ``start``) for ``duration`` process seconds (None: until cleared).

        Parameters
        ----------
        kind : str
            One of :data:`papercd.runtime.config.FAULT_KINDS`.
        duration : float, optional
            Process seconds.
        value : float, optional
            ``speed_change``: the relative speed.
        bins : list of int, optional
            ``nan_bins``: which bins (default all).
        start : float, optional
            Process time (default now).
        """
        FaultTable(kind=kind, start=0.0 if start is None else start, duration=duration, value=value, bins=bins)
        if kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault {kind!r} (allowed: {', '.join(FAULT_KINDS)})")
        if bins is not None and any(not 0 <= b < self.n_out for b in bins):
            raise ValueError(f"bins must be in [0, {self.n_out - 1}]")
        t0 = self.process.t if start is None else start
        self.faults.append(_Fault(kind, t0, t0 + duration if duration else math.inf, value, bins))
        _log.info("fault %s injected at t=%.3f s for %s", kind, t0, duration)

    def clear_faults(self) -> None:
        """End every fault now."""
        self.faults = []

    def active(self, kind: str) -> _Fault | None:
        """The active fault of this kind, if any."""
        t = self.process.t
        for f in self.faults:
            if f.kind == kind and f.start <= t + 1e-9 < f.end:
                return f
        return None

    # ------------------------------------------------------------ process
    def _setpoint(self) -> np.ndarray:
        v = self.server.read_attribute_value(self.nodes["Actuator.Setpoint"].nodeid).Value.Value
        return np.broadcast_to(np.asarray(v, dtype=float), (self.n_in,))

    def _actuate(self, steps_dt: float) -> np.ndarray:
        """The actuator position for the next step: setpoint, travel limits, rate, stuck."""
        if self.active("actuator_stuck"):
            return self.position
        want = self._setpoint()
        want = np.where(np.isfinite(want), want, self.position)  # a valve ignores a NaN setpoint
        mr = self.config.actuator.max_rate
        if mr is not None:
            want = np.clip(want, self.position - mr * steps_dt, self.position + mr * steps_dt)
        self.position = np.clip(want, self.u_min, self.u_max)
        return self.position

    async def _publish(self, value: np.ndarray, t: float) -> None:
        from asyncua import ua

        vt = ua.VariantType
        w = self.server.write_attribute_value
        if self.active("frozen_scan"):
            return  # the gauge stopped: nothing new is published
        self.seq += 1
        if self.active("repeat_scan") and self._last_published is not None:
            value = self._last_published
        value = np.array(value, dtype=float)
        f = self.active("nan_bins")
        if f is not None:
            value[f.bins if f.bins else slice(None)] = np.nan
        self._last_published = value
        status = ua.StatusCode(ua.StatusCodes.BadSensorFailure if self.active("gauge_dropout") else ua.StatusCodes.Good)
        v = ua.Variant(value.tolist() if self.kind == "cd" else float(value[0]), vt.Double)
        await w(self.nodes[self._meas_name].nodeid, ua.DataValue(v, StatusCode=status,
                                                                 SourceTimestamp=datetime.now(timezone.utc)))
        await w(self.nodes["Measurement.Time"].nodeid, ua.DataValue(ua.Variant(float(t), vt.Double)))
        await w(self.nodes["Machine.Speed"].nodeid, ua.DataValue(ua.Variant(float(self.process.speed()), vt.Double)))
        pos = self.position.tolist() if self.kind == "cd" else float(self.position[0])
        await w(self.nodes["Actuator.Position"].nodeid, ua.DataValue(ua.Variant(pos, vt.Double)))
        await w(self.nodes["Twin.ActiveFaults"].nodeid, ua.DataValue(ua.Variant(json.dumps(
            [x.describe() for x in self.faults if x.start <= t + 1e-9 < x.end]), vt.String)))
        # the sequence last: a reader that sees the new number finds the new value beside it
        await w(self.nodes["Measurement.Sequence"].nodeid, ua.DataValue(ua.Variant(self.seq, vt.Int64)))
        self.samples_published += 1
        if self.keep_records:
            self.records.append({"seq": self.seq, "t": t, "y": value.copy(), "u": self.position.copy()})

    async def _wait_command(self) -> None:
        """Lockstep: wait until the command answering the last sample arrives (or the timeout)."""
        deadline = time.perf_counter() + self.config.twin.sync_timeout
        node = self._seq_nodeid
        while not self._stop.is_set():
            got = self.server.read_attribute_value(node).Value.Value
            if got is not None and got >= self.seq:
                return
            left = deadline - time.perf_counter()
            if left <= 0:
                self.lockstep_timeouts += 1
                return
            self._command_event.clear()
            try:
                await asyncio.wait_for(self._command_event.wait(), timeout=left)
            except asyncio.TimeoutError:
                pass

    def _speed_fault(self) -> None:
        f = self.active("speed_change")
        want = None if f is None else f.value
        cur = (self.process.stepper if self.kind == "cd" else self.process).speed_override
        if want != cur:
            self.process.set_speed(want)

    async def _run_process(self) -> None:
        from asyncua import ua

        tw = self.config.twin
        dt, factor, lock = tw.dt, tw.time_factor, tw.sync == "lockstep"
        st = self.process
        wall0 = time.perf_counter()
        t0 = st.t
        tnode = self.nodes["Twin.ProcessTime"].nodeid
        rtf = self.nodes["Twin.RealTimeFactor"].nodeid
        k_local = 0
        while not self._stop.is_set():
            # a sample (loop) or a scan end (CD) is published at the start of each period
            self._speed_fault()
            if self.kind == "loop" and st.k % self.sample_steps == 0:
                await self._publish(st.measure(), st.t)
                if lock and not self.active("frozen_scan"):
                    await self._wait_command()
                    wall0, t0 = time.perf_counter(), st.t  # pace from here: a wait is not made up for
            u = self._actuate(dt)
            if self.kind == "cd":
                st.advance(u)
                if st.step_in_scan == st.ns:
                    # the gauge's scan (2000 bins x 300 zones: milliseconds) off the event loop: the
                    # server keeps answering reads meanwhile (of the previous scan), as a plant's would
                    rec = await asyncio.to_thread(st.finish_scan)
                    await self._publish(rec.scan, rec.t_end)
                    if lock and not self.active("frozen_scan"):
                        await self._wait_command()
                        wall0, t0 = time.perf_counter(), st.t
            else:
                st.advance(u[0])
            k_local += 1
            # pacing: process time runs factor times faster than the wall clock
            due = wall0 + (st.t - t0) / factor
            now = time.perf_counter()
            if due > now:
                await asyncio.sleep(due - now)
            elif k_local % 8 == 0:
                await asyncio.sleep(0)  # let the server answer clients while running flat out
            if k_local % 64 == 0:
                vt = ua.VariantType
                await self.server.write_attribute_value(tnode, ua.DataValue(ua.Variant(float(st.t), vt.Double)))
                await self.server.write_attribute_value(rtf, ua.DataValue(ua.Variant(self.real_time_factor(),
                                                                                     vt.Double)))

    async def _run_heartbeat(self) -> None:
        from asyncua import ua

        node = self.nodes["Twin.Heartbeat"].nodeid
        while not self._stop.is_set():
            await asyncio.sleep(self.config.twin.heartbeat_period)
            if not self.active("heartbeat_stop"):
                self._heartbeat += 1
                await self.server.write_attribute_value(node, ua.DataValue(ua.Variant(self._heartbeat,
                                                                                      ua.VariantType.Int64)))

    def real_time_factor(self) -> float:
        """Process seconds per wall second since the start."""
        el = time.perf_counter() - self.wall_start
        return self.process.t / el if el > 0 else math.nan


async def _serve(config_path: Path, duration: float | None) -> None:
    twin = Twin(config_path)
    await twin.start()
    freeze_heap()
    print(f"papercd twin ({twin.kind}) serving {twin.config.twin.endpoint} at {twin.config.twin.time_factor:g}x "
          "real time; Ctrl-C stops", flush=True)
    try:
        if duration is None:
            await asyncio.Event().wait()
        else:
            await asyncio.sleep(duration)
    finally:
        await twin.stop()


def run_twin(config_path: str | Path, *, duration: float | None = None) -> None:
    """Serve a twin until interrupted (the ``papercd twin`` command).

    Parameters
    ----------
    config_path : str or Path
        The TOML configuration.
    duration : float, optional
        Stop after this many wall seconds.
    """
    try:
        asyncio.run(_serve(Path(config_path), duration))
    except KeyboardInterrupt:
        pass
