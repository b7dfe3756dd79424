"""The runtime: an OPC UA client running a papercd controller on a process (``papercd run CONFIG.toml``).

Every control interval (every scan for CD) it reads the measurement, its
sequence number and quality, the machine speed, the server's heartbeat and
the actuator readback in one request; runs the :class:`~papercd.runtime.loop.ControlLoop`;
and writes the command with the sequence number it answers in one request.
Node ids and scaling come from ``[nodes]``. A lost connection holds the loop
and is retried every ``reconnect_delay`` seconds; after a restart from the
checkpoint a command already computed but perhaps not written is written
first, so a killed runtime continues exactly.

``[control_server]`` gives the runtime its own OPC UA server (namespace
``urn:papercd:runtime``) through which an operator view -- a separate process
-- reads the loop's live values and sends commands:

=========================  ===============================================================
``Runtime.Mode``           ``auto``, ``manual`` or ``hold``; ``Runtime.PreviousMode``
``Runtime.Status``         NE 107 status; ``Runtime.Faults`` (JSON list), ``Runtime.Audit`` (JSON, last events)
``Runtime.Sequence``       last sample number; ``Runtime.Time`` its process time
``Runtime.Measurement``    the last measurement (Double or Double[M]); ``Runtime.CDProfile`` the separated one
``Runtime.Output``         the command; ``Runtime.ManualOutput``; ``Runtime.Setpoint`` (loop) or ``Runtime.Target`` (CD)
``Runtime.Limits``         JSON of the actuator limits
``Runtime.ComputeTime``    controller time of the last interval, s
``Runtime.RecoveryCount``  the controller's diagnostics (NE 107 ``maintenance_required`` on an interval
                           with a recovery): faulted states re-initialised, Int64, total and per loop or
                           zone (``Runtime.RecoveryCounts``, Int64[N]); ``Runtime.NanCount`` /
                           ``Runtime.NanCounts`` the invalid measurements it held
methods                    ``SetMode(mode)``, ``ReleaseHold()``, ``SetSetpoint(json)``, ``SetManualOutput(json)``,
                           ``SetParams(json)`` -- users only, each through :meth:`ControlLoop.command`; each takes
                           an optional last argument ``Operator``, the person the audit log records
                           (default ``opcua``)
=========================  ===============================================================
"""

from __future__ import annotations

import asyncio
import json
from concurrent.futures import ThreadPoolExecutor
import logging
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from .config import CDRunConfig, LoopRunConfig, load_run_config
from .history import History
from .loop import ControlLoop, Sample, config_digest
from .security import Credentials, apply_client_security, resolve_password
from .twin import freeze_heap, server_credentials, start_server

__all__ = ["Runtime", "build_loop", "run_runtime", "RUNTIME_NAMESPACE"]

#: namespace of the runtime's own server
RUNTIME_NAMESPACE = "urn:papercd:runtime"

_log = logging.getLogger("papercd.runtime")


def _build_loop_controller(cfg: LoopRunConfig) -> Any:
    from ..app.config import build_simulation

    ts = cfg.controller.ts
    plant = cfg.plant.model_dump() if cfg.plant is not None else {"gain": 1.0, "time_constant": 1.0, "delay": 0.0}
    built = build_simulation({"simulation": {"t_end": ts, "dt": ts}, "plant": plant,
                              "controller": cfg.controller.flat()})
    return built["controller"]


def build_loop(cfg: LoopRunConfig | CDRunConfig) -> ControlLoop:
    """The :class:`ControlLoop` a runtime configuration describes (controller built as ``simulate``/``cd`` build it).

    Parameters
    ----------
    cfg : LoopRunConfig or CDRunConfig
        Validated configuration.

    Returns
    -------
    ControlLoop
    """
    rt = cfg.runtime
    if isinstance(cfg, LoopRunConfig):
        ctrl = _build_loop_controller(cfg)
        if ctrl.batch_size != 1:
            raise ValueError("a loop runtime runs one loop; the controller's parameters must not be per-loop lists")
        digest = config_digest({"controller": cfg.controller.flat(), "plant": cfg.plant and cfg.plant.model_dump()})
        return ControlLoop(ctrl, "loop", rt, setpoint=cfg.setpoint, config_digest=digest)
    from ..app.cd import build_cd

    # the validated tables themselves (a dump would lose how a kind's own options were given)
    data: dict[str, Any] = {k: getattr(cfg, k) for k in ("machine", "response", "dynamics", "scanner", "control",
                                                          "limits")}
    data["run"] = {"dt": cfg.scanner.scan_time, "n_scans": cfg.control.start_scan + 2}
    setup = build_cd(data)
    digest = config_digest({k: v.model_dump() for k, v in data.items() if k != "run"})
    return ControlLoop(setup.controller, "cd", rt, separator=setup.separator, gauge=setup.gauge,
                       config_digest=digest, start_scan=cfg.control.start_scan)


class _Scaled:
    def __init__(self, ref: Any, client: Any) -> None:
        self.node = client.get_node(ref.id)
        self.scale, self.offset = ref.scale, ref.offset

    def to_eng(self, raw: Any) -> np.ndarray:
        v = np.atleast_1d(np.asarray(raw if raw is not None else math.nan, dtype=float))
        if self.scale == 1.0 and self.offset == 0.0:
            return v.copy()
        return (v - self.offset) / self.scale

    def to_raw(self, eng: np.ndarray) -> np.ndarray:
        if self.scale == 1.0 and self.offset == 0.0:
            return eng
        return eng * self.scale + self.offset


class Runtime:
    """The runtime's OPC UA client loop and its own control server (see the module docstring).

    Parameters
    ----------
    config : LoopRunConfig, CDRunConfig, dict or path
        The configuration.
    base_dir : Path, optional
        Directory for relative paths: checkpoint, logs, certificates, password files (default: the
        working directory).
    """

    def __init__(self, config: Any, *, base_dir: Path | None = None) -> None:
        self.config = config if isinstance(config, (LoopRunConfig, CDRunConfig)) else load_run_config(config)
        self.base_dir = Path.cwd() if base_dir is None else Path(base_dir)
        sv = self.config.server
        self.credentials = Credentials(sv.user, resolve_password(sv.password_env, sv.password_file,
                                                                 base=self.base_dir, what="server"))
        self._server_users = (server_credentials(self.config.control_server.security, self.base_dir,
                                                 "control_server") if self.config.control_server else [])
        rt = self.config.runtime
        paths = {name: str(self.base_dir / getattr(rt, name)) for name in ("checkpoint", "audit_log", "history")
                 if getattr(rt, name) is not None and not Path(getattr(rt, name)).is_absolute()}
        if paths:  # the tables are frozen: a copy with the paths resolved
            rt = rt.model_copy(update=paths)
            self.config = self.config.model_copy(update={"runtime": rt})
        self.loop = build_loop(self.config)
        if rt.history:  # before the restore: an interval replayed from the journal has its row
            self.loop.history = History(rt.history, self.loop.kind, flush_every=rt.history_flush,
                                        fsync=rt.durability != "none", background=True)
        self.restored = self.loop.restore_checkpoint()
        # history parts off the control path (the checkpoint has its own thread: ControlLoop)
        self._io = ThreadPoolExecutor(max_workers=1, thread_name_prefix="papercd-io")
        self._io_pending: list[Any] = []
        self.client: Any = None
        self.server: Any = None
        self._snodes: dict[str, Any] = {}
        self._stop = asyncio.Event()
        self._written_seq: int | None = None
        self.cycle_times: list[float] = []  # read + compute + journal + write, wall s, per interval
        self.read_times: list[float] = []
        self.write_times: list[float] = []
        self.snapshot_times: list[float] = []  # after the write: the state copied for the checkpoint thread
        self.wall_interval = self.loop.ts / rt.time_factor
        self.poll = rt.poll_interval or min(max(self.wall_interval / 50, 2e-4), 0.2)

    # ------------------------------------------------------------ connection
    async def _connect(self) -> None:
        from asyncua import Client

        sv = self.config.server
        client = Client(sv.endpoint, timeout=sv.timeout)
        client.set_user(self.credentials.name)
        client.set_password(self.credentials.password)
        cdir = Path(sv.certificate_dir)
        await apply_client_security(client, sv.security, cdir if cdir.is_absolute() else self.base_dir / cdir,
                                    "runtime", "urn:papercd:runtime:client")
        await client.connect()
        n = self.config.nodes
        self._meas = _Scaled(n.measurement, client)
        self._act = _Scaled(n.actuator, client)
        self._read = [self._meas.node, client.get_node(n.sequence.id)]
        self._opt: dict[str, int] = {}
        for name in ("time", "speed", "heartbeat", "actuator_readback"):
            ref = getattr(n, name)
            if ref is not None:
                sc = _Scaled(ref, client)
                self._opt[name] = len(self._read)
                self._read.append(sc.node)
                if name == "speed":
                    self._speed = sc
                elif name == "time":
                    self._time = sc
                elif name == "actuator_readback":
                    self._readback = sc
        self._cmdseq = None if n.command_sequence is None else client.get_node(n.command_sequence.id)
        self._rt_hb = None if n.runtime_heartbeat is None else client.get_node(n.runtime_heartbeat.id)
        self.client = client
        self.loop.audit.write("connected", endpoint=sv.endpoint, security=sv.security, user=self.credentials.name)

    async def _disconnect(self) -> None:
        c, self.client = self.client, None
        if c is not None:
            try:
                await asyncio.wait_for(c.disconnect(), timeout=1.0)
            except Exception:  # noqa: BLE001 - the connection is already gone
                pass

    async def _write(self, u: np.ndarray, seq: int) -> None:
        from asyncua import ua

        raw = self._act.to_raw(u)
        vt = ua.VariantType
        val = ua.Variant(float(raw[0]), vt.Double) if self.loop.kind == "loop" else ua.Variant(raw.tolist(), vt.Double)
        nodes, values = [self._act.node], [ua.DataValue(val)]
        if self._cmdseq is not None:
            nodes.append(self._cmdseq)
            values.append(ua.DataValue(ua.Variant(int(seq), vt.Int64)))
        await self.client.write_values(nodes, values)
        self._written_seq = seq

    # ------------------------------------------------------------ the loop
    async def run(self, max_intervals: int | None = None) -> None:
        """Run until :meth:`stop` (or ``max_intervals`` control intervals, or ``runtime.max_intervals``).

        Parameters
        ----------
        max_intervals : int, optional
            Stop after this many new samples.
        """
        from asyncua import ua

        rt = self.config.runtime
        limit = max_intervals if max_intervals is not None else rt.max_intervals
        done = 0
        last_new = time.perf_counter()
        last_hb_val, last_hb_wall = None, time.perf_counter()
        next_rt_hb, rt_hb = 0.0, 0
        errors = (OSError, asyncio.TimeoutError, ConnectionError, ua.UaError, RuntimeError)
        while not self._stop.is_set():
            if self.client is None:
                try:
                    await self._connect()
                except errors as exc:
                    self.loop.raise_fault("connection", error=type(exc).__name__)
                    await self._disconnect()
                    await asyncio.sleep(rt.reconnect_delay)
                    continue
            now = time.perf_counter()
            try:
                t0 = time.perf_counter()
                dvs = await self.client.read_attributes(self._read)
                t_read = time.perf_counter() - t0
            except errors as exc:
                self.loop.raise_fault("connection", error=type(exc).__name__)
                self.loop.save_checkpoint(wait=False)
                await self._disconnect()
                await asyncio.sleep(rt.reconnect_delay)
                continue
            now = time.perf_counter()
            if "heartbeat" in self._opt and rt.heartbeat_timeout is not None:
                hb = dvs[self._opt["heartbeat"]].Value.Value
                if hb != last_hb_val:
                    last_hb_val, last_hb_wall = hb, now
                    self.loop.clear_fault("heartbeat")
                elif now - last_hb_wall > rt.heartbeat_timeout:
                    self.loop.raise_fault("heartbeat", waited_s=round(now - last_hb_wall, 3))
            try:
                if self._rt_hb is not None and now >= next_rt_hb:
                    rt_hb += 1
                    next_rt_hb = now + rt.runtime_heartbeat_period
                    await self.client.write_values([self._rt_hb], [ua.DataValue(ua.Variant(rt_hb, ua.VariantType.Int64))])
                seq_raw = dvs[1].Value.Value if dvs[1].Value is not None else None
                seq = -1 if seq_raw is None else int(seq_raw)
                pend = self.loop.pending
                if pend is not None and pend["seq"] == seq and self._written_seq != seq:
                    # restarted (or reconnected) after computing this command: write it, do not recompute
                    await self._write(np.asarray(pend["u"], dtype=float), seq)
                    continue
                if seq >= 0 and (self.loop.last_seq is None or seq > self.loop.last_seq):
                    sample = self._sample(seq, dvs)
                    u = self.loop.step(sample)
                    t1 = time.perf_counter()
                    await self._write(u, seq)
                    t2 = time.perf_counter()
                    # the command is out: now the checkpoint (its encoding and disk write in the loop's
                    # checkpoint thread, overlapping the wait for the next sample)
                    self.loop.save_checkpoint(wait=False)
                    self.cycle_times.append(t2 - t0)
                    self.read_times.append(t_read)
                    self.write_times.append(t2 - t1)
                    self.snapshot_times.append(time.perf_counter() - t2)
                    self._background_io()
                    last_new = time.perf_counter()
                    await self._publish()
                    done += 1
                    if limit is not None and done >= limit:
                        break
                    continue
            except errors as exc:
                self.loop.raise_fault("connection", error=type(exc).__name__)
                self.loop.save_checkpoint(wait=False)
                await self._disconnect()
                await asyncio.sleep(rt.reconnect_delay)
                continue
            before = self.loop.mode
            self.loop.idle(now - last_new, self.wall_interval)
            if self.loop.mode is not before:
                await self._publish()
            await asyncio.sleep(self.poll)
        self._finish_io()

    def _background_io(self, force: bool = False) -> None:
        """After the command is out: the due history rows, in a worker thread."""
        self._io_pending = [f for f in self._io_pending if not f.done()]
        h = self.loop.history
        if h is not None:
            due = h.take_due(force)
            if due is not None:
                self._io_pending.append(self._io.submit(h.write_rows, *due))

    def _finish_io(self) -> None:
        self._background_io(force=True)
        for f in self._io_pending:
            f.result()
        self._io_pending = []
        self.loop.close()

    def _sample(self, seq: int, dvs: list[Any]) -> Sample:
        dv = dvs[0]
        good = dv.StatusCode is None or dv.StatusCode.is_good()
        value = self._meas.to_eng(dv.Value.Value if dv.Value is not None else None)
        speed = math.nan
        if "speed" in self._opt:
            v = dvs[self._opt["speed"]].Value
            speed = float(self._speed.to_eng(v.Value)[0]) if v is not None and v.Value is not None else math.nan
        t = math.nan
        if "time" in self._opt:
            v = dvs[self._opt["time"]].Value
            t = float(self._time.to_eng(v.Value)[0]) if v is not None and v.Value is not None else math.nan
        rb = None
        if "actuator_readback" in self._opt:
            v = dvs[self._opt["actuator_readback"]].Value
            rb = None if v is None or v.Value is None else self._readback.to_eng(v.Value)
        return Sample(seq=seq, value=value, good=bool(good), speed=speed, readback=rb, t=t)

    # ------------------------------------------------------------ operator interface
    def command(self, action: str, value: Any = None, *, user: str) -> dict[str, Any]:
        """An operator command (see :meth:`ControlLoop.command`); the same path as the OPC UA methods."""
        rec = self.loop.command(action, value, user=user)
        if self.server is not None:
            asyncio.get_event_loop().create_task(self._publish())
        return rec

    async def _start_server(self) -> None:
        from asyncua import Server, ua

        cs = self.config.control_server
        self.server = Server()
        await start_server(self.server, cs.endpoint, "papercd runtime", cs.security, self._server_users,
                           self.base_dir, "urn:papercd:runtime:server")
        ns = await self.server.register_namespace(RUNTIME_NAMESPACE)
        root = await self.server.nodes.objects.add_object(ua.NodeId("Runtime", ns), ua.QualifiedName("Runtime", ns))
        vt = ua.VariantType
        cd = self.loop.kind == "cd"
        nout = self.loop.n_out
        init = {"Mode": ("", vt.String), "PreviousMode": ("", vt.String), "Status": ("", vt.String),
                "Faults": ("[]", vt.String), "Audit": ("[]", vt.String), "Sequence": (-1, vt.Int64),
                "Time": (math.nan, vt.Double),
                "Measurement": ([math.nan] if cd else math.nan, vt.Double),
                "Output": ([0.0] * nout if cd else 0.0, vt.Double),
                "ManualOutput": ([0.0] * nout if cd else 0.0, vt.Double), "ComputeTime": (0.0, vt.Double),
                "Limits": (json.dumps(self._limits()), vt.String), "Kind": (self.loop.kind, vt.String),
                "RecoveryCount": (0, vt.Int64), "NanCount": (0, vt.Int64),
                "RecoveryCounts": ([0] * nout, vt.Int64), "NanCounts": ([0] * nout, vt.Int64)}
        if cd:
            init.update(CDProfile=([math.nan], vt.Double), Target=(self.loop.controller.target.tolist(), vt.Double))
        else:
            init.update(Setpoint=(self.loop.r, vt.Double))
        for name, (v, t) in init.items():
            self._snodes[name] = await root.add_variable(ua.NodeId(f"Runtime.{name}", ns),
                                                         ua.QualifiedName(name, ns), ua.Variant(v, t))

        def method(action: str, parse: Any, n_args: int) -> Any:
            async def handler(parent: Any, *args: Any) -> list[Any]:
                args = tuple(a.Value if isinstance(a, ua.Variant) else a for a in args)
                # asyncua does not hand the session's user to a method: a caller that acts for a
                # person (the operator view) names them in the optional last argument
                user = "opcua"
                if len(args) == n_args + 1:
                    user = str(args[-1] or "").strip() or "opcua"
                    args = args[:-1]
                try:
                    self.command(action, parse(*args), user=user)
                except (ValueError, TypeError) as exc:
                    self.loop.audit.write("refused", action=action, error=str(exc), user=user)
                    raise ua.UaStatusCodeError(ua.StatusCodes.BadInvalidArgument) from exc
                return [ua.Variant(True, vt.Boolean)]
            return handler

        operator = ua.Argument(Name="Operator", DataType=ua.NodeId(vt.String.value), ValueRank=-1,
                               Description=ua.LocalizedText("who asks, for the audit log (optional; "
                                                            "default: opcua)"))
        js = lambda s: json.loads(s)  # noqa: E731
        for name, action, parse, args in (("SetMode", "mode", lambda s: s, [vt.String]),
                                          ("ReleaseHold", "release_hold", lambda: None, []),
                                          ("SetSetpoint", "setpoint", js, [vt.String]),
                                          ("SetManualOutput", "manual_output", js, [vt.String]),
                                          ("SetParams", "params", js, [vt.String])):
            await root.add_method(ua.NodeId(f"Runtime.{name}", ns), ua.QualifiedName(name, ns),
                                  method(action, parse, len(args)), args + [operator], [vt.Boolean])
        await self._publish()

    def _limits(self) -> dict[str, Any]:
        c = self.loop.controller
        if self.loop.kind == "cd":
            return c.limits.to_dict()
        f = lambda v: None if v is None else float(np.ravel(v)[0])  # noqa: E731
        return {"u_min": f(c.u_min), "u_max": f(c.u_max), "rate_limit": f(c.rate_limit)}

    async def _publish(self) -> None:
        if self.server is None:
            return
        from asyncua import ua

        vt = ua.VariantType
        snap = self.loop.snapshot()
        cd = self.loop.kind == "cd"
        s = self.loop.last_sample
        vals: dict[str, Any] = {
            "Mode": ua.Variant(snap["mode"], vt.String), "PreviousMode": ua.Variant(snap["prev_mode"], vt.String),
            "Status": ua.Variant(snap["status"], vt.String), "Faults": ua.Variant(json.dumps(snap["faults"]), vt.String),
            "Audit": ua.Variant(json.dumps(self.loop.audit.events[-50:], default=str), vt.String),
            "Sequence": ua.Variant(-1 if snap["seq"] is None else int(snap["seq"]), vt.Int64),
            "Output": ua.Variant(self.loop.u.tolist() if cd else float(self.loop.u[0]), vt.Double),
            "ManualOutput": ua.Variant(self.loop.u_manual.tolist() if cd else float(self.loop.u_manual[0]), vt.Double),
            "ComputeTime": ua.Variant(float(self.loop.compute_time), vt.Double),
            "RecoveryCount": ua.Variant(int(self.loop.recovery_count.sum()), vt.Int64),
            "NanCount": ua.Variant(int(self.loop.nan_count.sum()), vt.Int64),
            "RecoveryCounts": ua.Variant(self.loop.recovery_count.tolist(), vt.Int64),
            "NanCounts": ua.Variant(self.loop.nan_count.tolist(), vt.Int64)}
        if s is not None:
            vals["Measurement"] = ua.Variant(s.value.tolist() if cd else float(s.value[0]), vt.Double)
            vals["Time"] = ua.Variant(float(s.t), vt.Double)
        if cd:
            if self.loop.last_cd is not None:
                vals["CDProfile"] = ua.Variant(np.asarray(self.loop.last_cd, dtype=float).tolist(), vt.Double)
            vals["Target"] = ua.Variant(self.loop.controller.target.tolist(), vt.Double)
        else:
            vals["Setpoint"] = ua.Variant(float(self.loop.r), vt.Double)
        for k, v in vals.items():
            await self.server.write_attribute_value(self._snodes[k].nodeid, ua.DataValue(v))

    # ------------------------------------------------------------ life cycle
    async def start(self) -> None:
        """Start the control server (when configured); :meth:`run` connects to the process."""
        self._stop.clear()
        if self.config.control_server is not None:
            await self._start_server()

    async def stop(self) -> None:
        """Stop the loop, disconnect, stop the control server, flush the history."""
        self._stop.set()
        await self._disconnect()
        if self.server is not None:
            await self.server.stop()
            self.server = None
        self._finish_io()


async def _main(config_path: Path, max_intervals: int | None) -> None:
    rt = Runtime(config_path)
    await rt.start()
    freeze_heap()
    print(f"papercd run ({rt.loop.kind}, {type(rt.loop.controller).__name__}) -> {rt.config.server.endpoint}; mode "
          f"{rt.loop.mode.value}{', restored from the checkpoint' if rt.restored else ''}; Ctrl-C stops", flush=True)
    try:
        await rt.run(max_intervals)
    finally:
        await rt.stop()


def run_runtime(config_path: str | Path, *, max_intervals: int | None = None) -> None:
    """Run the runtime until interrupted (the ``papercd run`` command).

    Parameters
    ----------
    config_path : str or Path
        The TOML configuration.
    max_intervals : int, optional
        Stop after this many control intervals.
    """
    try:
        asyncio.run(_main(Path(config_path), max_intervals))
    except KeyboardInterrupt:
        pass
