"""Shared set-up of the OPC UA tests: free loopback ports, twin and runtime configurations, a cuttable TCP proxy."""

from __future__ import annotations

import asyncio
import socket

PASSWORD_ENV = "PAPERCD_TEST_TWIN_PASSWORD"
OPERATOR_ENV = "PAPERCD_TEST_OPERATOR_PASSWORD"
PASSWORD = "twin-test-secret-7"
OPERATOR_PASSWORD = "operator-test-secret-3"

LOOP_NODES = {"measurement": "ns=2;s=Measurement.Value", "sequence": "ns=2;s=Measurement.Sequence",
              "time": "ns=2;s=Measurement.Time",
              "actuator": "ns=2;s=Actuator.Setpoint", "command_sequence": "ns=2;s=Actuator.CommandSequence",
              "actuator_readback": "ns=2;s=Actuator.Position", "speed": "ns=2;s=Machine.Speed",
              "heartbeat": "ns=2;s=Twin.Heartbeat", "runtime_heartbeat": "ns=2;s=Twin.RuntimeHeartbeat"}
CD_NODES = dict(LOOP_NODES, measurement="ns=2;s=Measurement.Profile")

PLANT = {"gain": 1.14, "time_constant": 2.43, "delay": 8.0}
CD_PROCESS = {"machine": {"n_zones": 16, "n_bins": 64, "zone_width_mm": 70.0, "edge_shrinkage_ratio": 2.0},
              "dynamics": dict(PLANT),
              "scanner": {"scan_time": 20.0, "noise_std": 0.1, "seed": 1, "separation": "trend",
                          "filter_factor": 0.6}}
# The CD loop's M-PADRC with an explicit tuning: the equality tests compare the runtime with simulate_cd and
# do not depend on the setting, while the robust tuning grid costs about 1 s of CPU per controller built (the
# runtime builds one, the reference another); `papercd run` with the tuning is the README test's
# (tests/test_runtime_cli.py). The setting is the one the tuning picks for 10 of the 16 zones of CD_PROCESS
# (wc ts 0.7, wo / wc 3, pm 2, Tf / ts 2); over 60 scans it takes 2-sigma from 0.88 to 0.27 (tuned: 0.26).
CD_CONTROL = {"kind": "mpadrc", "start_scan": 3, "wc_ts": 0.7, "wo_wc": 3.0, "pm": 2.0, "tf_ts": 2.0, "b0_factor": 1.0}
CD_DISTURBANCE = {"seed": 3, "smooth_std": 0.5, "streaks": 1, "streak_amplitude": 0.2, "drift_std": 0.2,
                  "md_amplitude": 0.3, "md_noise_std": 0.1}


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def twin_config(endpoint: str, kind: str = "loop", *, factor: float = 1e9, sync: str = "lockstep",
                sync_timeout: float = 20.0, faults: list | None = None, min_speed: float | None = None,
                policies: tuple = ("None",), anonymous_read: bool = True, heartbeat: float = 0.05,
                certificate_dir: str = "pki", **extra) -> dict:
    twin = {"kind": kind, "endpoint": endpoint, "dt": 0.01 if kind == "loop" else 0.1, "time_factor": factor,
            "sync": sync, "sync_timeout": sync_timeout, "min_speed": min_speed, "heartbeat_period": heartbeat}
    cfg = {"twin": twin, "faults": faults or [],
           "security": {"policies": list(policies), "anonymous_read": anonymous_read, "certificate_dir": certificate_dir,
                        "users": [{"name": "operator", "password_env": PASSWORD_ENV}]}}
    if kind == "loop":
        twin["sample_time"] = 0.1
        cfg.update(plant=dict(PLANT), noise={"std": 0.01, "seed": 3},
                   disturbance=[{"type": "step", "time": 10.0, "size": -0.5}])
    else:
        cfg.update(CD_PROCESS, disturbance=dict(CD_DISTURBANCE))
    cfg.update(extra)
    return cfg


def run_config(endpoint: str, kind: str = "loop", *, factor: float = 1e9, security: str = "None", tmp=None,
               control_server: str | None = None, runtime: dict | None = None, **extra) -> dict:
    # no wall-clock watchdogs by default: a loaded machine must not fake a stale sample in an exact comparison
    # and no fsync: a killed process keeps what it renamed into place (the page cache survives it)
    rt = {"kind": kind, "time_factor": factor, "heartbeat_timeout": None, "stale_min_wall": 30.0,
          "speed_range": [0.9, 1.1], "durability": "none"}
    if tmp is not None:
        rt.update(checkpoint=str(tmp / "state.json"), audit_log=str(tmp / "audit.jsonl"),
                  history=str(tmp / "history.csv"), history_flush=1)
    rt.update(runtime or {})
    cfg = {"runtime": rt, "server": {"endpoint": endpoint, "security": security, "user": "operator",
                                     "password_env": PASSWORD_ENV,
                                     "certificate_dir": str(tmp / "pki-run") if tmp is not None else "pki"},
           "nodes": dict(LOOP_NODES if kind == "loop" else CD_NODES)}
    if kind == "loop":
        cfg.update(controller={"kind": "pi", "ts": 0.1, "kp": 0.133, "ki": 0.0547}, setpoint=1.0)
    else:
        cfg.update({k: v for k, v in CD_PROCESS.items()},
                   control=dict(CD_CONTROL),
                   limits={"u_min": -20, "u_max": 20, "max_move": 2.0, "max_diff1": 4.0, "max_diff2": 4.0})
    if control_server is not None:
        cfg["control_server"] = {"endpoint": control_server, "security": {
            "policies": ["None"], "anonymous_read": True,
            "users": [{"name": "shift-lead", "password_env": OPERATOR_ENV}]}}
    cfg.update(extra)
    return cfg


class CuttableProxy:
    """A TCP forwarder on 127.0.0.1 whose connections can be cut and refused for a while (a lost network)."""

    def __init__(self, target_port: int) -> None:
        self.target_port = target_port
        self.port = free_port()
        self._server = None
        self._conns: list = []
        self.cut_count = 0

    async def start(self) -> None:
        self._server = await asyncio.start_server(self._handle, "127.0.0.1", self.port)

    async def _handle(self, reader, writer) -> None:
        try:
            r2, w2 = await asyncio.open_connection("127.0.0.1", self.target_port)
        except OSError:
            writer.close()
            return
        self._conns += [writer, w2]

        async def pipe(src, dst):
            try:
                while data := await src.read(65536):
                    dst.write(data)
                    await dst.drain()
            except (OSError, asyncio.CancelledError):
                pass
            finally:
                dst.close()

        await asyncio.gather(pipe(reader, w2), pipe(r2, writer))

    async def cut(self) -> None:
        """Drop every connection and refuse new ones."""
        self.cut_count += 1
        self._server.close()
        for w in self._conns:
            w.transport.abort()
        self._conns = []
        await self._server.wait_closed()

    async def restore(self) -> None:
        """Accept connections again."""
        await self.start()

    async def stop(self) -> None:
        if self._server is not None:
            self._server.close()
        for w in self._conns:
            w.transport.abort()
