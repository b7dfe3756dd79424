"""Control-cycle latency of ``papercd run`` over OPC UA on loopback, and the twin's real-time factor.

A twin (``papercd twin``, its own process) runs in lockstep, paced at
``--loop-factor`` / ``--cd-factor`` times real time (a sample every 1 ms, a
scan every 0.1 s by default) so that, like a plant, it is idle when the
runtime reads; the runtime (this process) answers every sample. Per control interval the
runtime records the time to read (one OPC UA Read of measurement, sequence,
time, speed, heartbeat, readback), to compute (separation + controller), to
journal the sample (the small atomic write before the command) and to write
(one OPC UA Write of the command and its sequence number); the cycle is read
start to write end. Off the cycle it records the checkpoint: the state copied
after the write ("snap"), its encoding and atomic write in the checkpoint
thread ("ckpt", durability as shipped: ``deferred``; a newer state waiting
replaces an older one, so there may be fewer writes than intervals) and the
time an interval spent checkpointing a fault or command seen before it
("wait", normally zero). Both processes freeze
their start-up heap (``gc.freeze``) as ``papercd run`` / ``papercd twin`` do.
Over ``--cycles`` intervals (default 1000) it prints p50 / p99 of each, for

* the single loop (PI, 0.1 s interval), plain and SignAndEncrypt;
* the 300-zone, 2000-bin CD loop of ``examples/cd_wide_300.toml`` with the
  decentralised M-PADRC, plain and SignAndEncrypt;

then the CD controllers' compute alone (decentralised M-PADRC and the
steady-state CD-MPC QP, 300 zones x 2000 bins, no network) and the twins'
real-time factor running free (loop and 300 x 2000 CD). Targets: cycle p99 <
50 ms for the CD loop, CD controller compute < 20 ms per scan.

Run::

    python3 benchmarks/bench_runtime.py [--cycles 1000] [--cd-dt 0.1]

A benchmark, not a test: nothing is asserted.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import asyncio  # noqa: E402
import logging  # noqa: E402
import signal  # noqa: E402
import socket  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import tomllib  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from papercd._toml import dump_toml  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from papercd.runtime import Runtime, Twin  # noqa: E402
from papercd.runtime.twin import freeze_heap  # noqa: E402

PW_ENV = "PAPERCD_BENCH_PASSWORD"
os.environ.setdefault(PW_ENV, "bench-" + os.urandom(6).hex())
logging.getLogger("asyncua").setLevel(logging.ERROR)

NODES = {"measurement": "ns=2;s=Measurement.Value", "sequence": "ns=2;s=Measurement.Sequence",
         "time": "ns=2;s=Measurement.Time", "speed": "ns=2;s=Machine.Speed", "heartbeat": "ns=2;s=Twin.Heartbeat",
         "actuator": "ns=2;s=Actuator.Setpoint", "command_sequence": "ns=2;s=Actuator.CommandSequence",
         "actuator_readback": "ns=2;s=Actuator.Position", "runtime_heartbeat": "ns=2;s=Twin.RuntimeHeartbeat"}


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wide() -> dict:
    return tomllib.loads((ROOT / "examples/cd_wide_300.toml").read_text())


def _configs(kind: str, security: str, tmp: Path, cd_dt: float, factor: float = 1e9) -> tuple[dict, dict]:
    ep = f"opc.tcp://127.0.0.1:{_port()}/papercd/twin"
    sec = {"policies": ["None", "Basic256Sha256_SignAndEncrypt"], "anonymous_read": True,
           "certificate_dir": str(tmp / "pki-twin"), "users": [{"name": "operator", "password_env": PW_ENV}]}
    twin = {"twin": {"kind": kind, "endpoint": ep, "dt": 0.01 if kind == "loop" else cd_dt, "time_factor": factor,
                     "sync": "lockstep", "sync_timeout": 30.0, "heartbeat_period": 0.5}, "security": sec}
    run = {"runtime": {"kind": kind, "time_factor": factor, "stale_min_wall": 30.0, "heartbeat_timeout": 30.0,
                       "checkpoint": str(tmp / f"{kind}-{security}.json"), "poll_interval": 0.002},
           "server": {"endpoint": ep, "security": security, "user": "operator", "password_env": PW_ENV,
                      "certificate_dir": str(tmp / "pki-run")},
           "nodes": dict(NODES, measurement="ns=2;s=Measurement.Profile") if kind == "cd" else dict(NODES)}
    if kind == "loop":
        twin["twin"]["sample_time"] = 0.1
        twin.update(plant={"gain": 1.14, "time_constant": 2.43, "delay": 8.0}, noise={"std": 0.01, "seed": 1})
        run.update(controller={"kind": "pi", "ts": 0.1, "kp": 0.133, "ki": 0.0547}, setpoint=1.0)
    else:
        w = _wide()
        for k in ("machine", "response", "dynamics", "scanner", "disturbance"):
            twin[k] = w[k]
        for k in ("machine", "response", "dynamics", "control", "limits"):
            run[k] = w[k]
        run["scanner"] = {k: v for k, v in w["scanner"].items() if k in ("scan_time", "separation", "filter_factor")}
    return twin, run


def _pct(a: list[float]) -> str:
    x = 1e3 * np.asarray(a)
    return f"{np.percentile(x, 50):7.2f} {np.percentile(x, 99):7.2f}"


async def _latency(kind: str, security: str, cycles: int, tmp: Path, cd_dt: float, factor: float) -> dict:
    twin_cfg, run_cfg = _configs(kind, security, tmp, cd_dt, factor)
    tpath = tmp / f"twin-{kind}.toml"
    tpath.write_text(dump_toml(twin_cfg))
    log = open(tmp / f"twin-{kind}.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "papercd.cli", "twin", str(tpath)], cwd=tmp, stdout=log,
                            stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONPATH=str(ROOT / "src")))
    try:
        rt = Runtime(run_cfg, base_dir=tmp)
        await rt.start()
        freeze_heap()  # as papercd run does after its start
        warm = 20
        await rt.run(max_intervals=cycles + warm)  # the first intervals connect and warm the caches
        loop = rt.loop
        n = slice(warm, None)
        out = {"cycle": rt.cycle_times[n], "read": rt.read_times[n], "write": rt.write_times[n],
               "snap": rt.snapshot_times[n]}
        await rt.stop()
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
    for k in ("compute", "journal", "wait"):
        out[k] = loop.__dict__[f"_bench_{k}"][n]
    # the checkpoint thread's writes: one per interval (and one per fault or command: none here)
    out["ckpt"] = loop._writer.__dict__["_bench_ckpt"][n]
    return out


def _instrument() -> None:
    """Record every interval's compute, journal and checkpoint times (the loop keeps only the last)."""
    from papercd.runtime.loop import CheckpointWriter, ControlLoop

    orig = ControlLoop.step

    def step(self, sample):
        u = orig(self, sample)
        for k, v in (("compute", self.compute_time), ("journal", self.journal_time), ("wait", self.checkpoint_wait)):
            self.__dict__.setdefault(f"_bench_{k}", []).append(v)
        return u

    ControlLoop.step = step
    orig_write = CheckpointWriter._write

    def write(self, snapshot):
        orig_write(self, snapshot)
        self.__dict__.setdefault("_bench_ckpt", []).append(self.write_time)

    CheckpointWriter._write = write


def _compute_only(scans: int) -> dict:
    """The CD controllers' step alone on 300 zones x 2000 bins (profiles from the library's CDStepper)."""
    from papercd.app.cd import build_cd
    from papercd.sim.stepper import CDStepper

    w = _wide()
    out = {}
    for kind in ("mpadrc", "qp"):
        cfg = dict(w, control=dict(w["control"], kind=kind), run={"dt": 0.5, "n_scans": 10})
        t0 = time.perf_counter()
        setup = build_cd(cfg)
        t_setup = time.perf_counter() - t0
        st = CDStepper(setup.process, gauge=setup.gauge, disturbance=setup.disturbance, dt=0.5)
        ctrl, sep = setup.controller, setup.separator
        ctrl.reset(0.0)
        u = np.zeros(setup.process.n_zones)
        times = []
        for k in range(scans):
            rec = st.scan(u)
            t1 = time.perf_counter()
            cd, _ = sep.update(rec.scan, rec.offsets)
            u = ctrl.step(cd)
            times.append(time.perf_counter() - t1)
        out[kind] = (times[3:], t_setup)
    return out


async def _rtf(kind: str, seconds: float, tmp: Path, cd_dt: float) -> float:
    twin_cfg, _ = _configs(kind, "None", tmp, cd_dt)
    twin_cfg["twin"]["sync"] = "free"
    tw = Twin(twin_cfg, base_dir=tmp)
    await tw.start()
    await asyncio.sleep(seconds)
    rtf = tw.real_time_factor()
    await tw.stop()
    return rtf


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cycles", type=int, default=1000)
    ap.add_argument("--compute-scans", type=int, default=60)
    ap.add_argument("--cd-dt", type=float, default=0.1, help="the CD twin's simulation step (s)")
    ap.add_argument("--rtf-seconds", type=float, default=5.0)
    ap.add_argument("--loop-factor", type=float, default=100.0, help="loop twin: process s per wall s")
    ap.add_argument("--cd-factor", type=float, default=200.0, help="CD twin: process s per wall s")
    args = ap.parse_args()
    _instrument()
    print(f"control-cycle latency over OPC UA on 127.0.0.1, {args.cycles} cycles, ms (p50 p99); load average "
          f"{os.getloadavg()[0]:.1f} at the start")
    cols = ("read", "compute", "journal", "write", "cycle", "snap", "ckpt", "wait")
    print(f"{'':<24}" + "".join(f"{c:>15}" for c in cols[:5]) + "   | off the cycle:" +
          "".join(f"{c:>15}" for c in cols[5:]))
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        res = {}
        for kind, sec in (("loop", "None"), ("loop", "Basic256Sha256_SignAndEncrypt"),
                          ("cd", "None"), ("cd", "Basic256Sha256_SignAndEncrypt")):
            r = asyncio.run(_latency(kind, sec, args.cycles, tmp, args.cd_dt,
                                     args.loop_factor if kind == "loop" else args.cd_factor))
            res[(kind, sec)] = r
            name = ("PI" if kind == "loop" else "CD 300x2000 M-PADRC") + (" enc" if sec != "None" else "")
            print(f"{name:<24}" + "".join(f"{_pct(r[k]):>15}" for k in cols[:5]) + "   |               " +
                  "".join(f"{_pct(r[k]):>15}" for k in cols[5:]) + f"   (load {os.getloadavg()[0]:.1f})",
                  flush=True)
        p99 = {key: 1e3 * np.percentile(r["cycle"], 99) for key, r in res.items()}
        enc, plain = p99[("cd", "Basic256Sha256_SignAndEncrypt")], p99[("cd", "None")]
        for what, v in (("plain", plain), ("encrypted", enc)):
            print(f"CD cycle p99 ({what}) {v:.1f} ms: {'meets' if v < 50 else 'MISSES'} the 50 ms target")
        print(f"CD cycle p99: {plain / p99[('loop', 'None')]:.1f}x the single loop's; encryption "
              f"{enc / plain:.2f}x plain; the checkpoint off the cycle takes "
              f"{1e3 * np.percentile(res[('cd', 'None')]['ckpt'], 99):.1f} ms p99 in its thread")
        comp = _compute_only(args.compute_scans)
        print(f"\nCD controller compute alone (separation + step), 300 zones x 2000 bins, ms (p50 p99), set-up s")
        for kind, (times, t_setup) in comp.items():
            p99 = 1e3 * np.percentile(times, 99)
            print(f"  {kind:<8} {_pct(times)}   set-up {t_setup:6.1f}   "
                  f"{'meets' if p99 < 20 else 'MISSES'} the 20 ms target")
        print(f"\ntwin real-time factor running free for {args.rtf_seconds:g} s (process s per wall s)")
        for kind in ("loop", "cd"):
            rtf = asyncio.run(_rtf(kind, args.rtf_seconds, tmp, args.cd_dt))
            what = "single loop, dt 0.01 s" if kind == "loop" else f"CD 300x2000, dt {args.cd_dt:g} s"
            print(f"  {what:<28} {rtf:10.1f}x real time")


if __name__ == "__main__":
    main()
