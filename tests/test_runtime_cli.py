"""`papercd twin` / `papercd run` / `papercd browse` as a user runs them: subprocesses, kill -9, the README."""

from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from papercd._toml import dump_toml
from typer.testing import CliRunner

import papercd as pc
from papercd.cli import app
from papercd.runtime import Runtime, Twin, load_history
from papercd.app.cd import build_cd
from papercd.sim.cd_sim import simulate_cd
from runtime_support import (CD_DISTURBANCE, CD_PROCESS, OPERATOR_ENV, OPERATOR_PASSWORD, PASSWORD, PASSWORD_ENV,
                             free_port, run_config, twin_config)

ROOT = Path(__file__).resolve().parents[1]
# the package this process tests (an installed one in CI), not necessarily the checkout's src/: the commands
# run what the suite tests, and its compiled kernels are in that package's cache (tests/conftest.py)
SRC = Path(pc.__file__).resolve().parents[1]


def _env(**extra) -> dict:
    env = dict(os.environ, PYTHONPATH=str(SRC), **{PASSWORD_ENV: PASSWORD, OPERATOR_ENV: OPERATOR_PASSWORD})
    env.update(extra)
    return env


def _start(args: list[str], cwd: Path, log: Path, env: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "papercd.cli", *args], cwd=cwd, env=env or _env(),
                            stdout=open(log, "ab"), stderr=subprocess.STDOUT)


SMALL_QP = {"machine": {"n_zones": 12, "n_bins": 48, "zone_width_mm": 70.0}, "dynamics": CD_PROCESS["dynamics"],
            "scanner": CD_PROCESS["scanner"]}
QP_CONTROL = {"control": {"kind": "qp", "start_scan": 2},
              "limits": {"u_min": -5, "u_max": 5, "max_move": 1.0, "max_diff1": 1.0, "max_diff2": 0.5}}


@pytest.mark.parametrize("kind", ["loop", "cd"])
def test_kill9_and_restart_from_the_checkpoint_continues_exactly(tmp_path, monkeypatch, kind):
    """A runtime killed with SIGKILL and started again gives the uninterrupted trajectory bit for bit.

    The loop case runs a PI; the CD case the steady-state CD-MPC, whose OSQP warm start is part of
    its checkpointed state. Each run is killed twice, at different points of its cycle.
    """
    monkeypatch.setenv(PASSWORD_ENV, PASSWORD)
    ep = f"opc.tcp://127.0.0.1:{free_port()}/papercd/twin"
    n, kills = (150, (40, 95)) if kind == "loop" else (14, (4, 9))
    extra = {} if kind == "loop" else SMALL_QP
    tw_cfg = twin_config(ep, kind, sync_timeout=120.0, **extra)
    rc = run_config(ep, kind, tmp=tmp_path, runtime={"durability": "immediate"}, **extra,
                    **({} if kind == "loop" else QP_CONTROL))
    cfg_path = _write(tmp_path / "run.toml", rc)
    log = tmp_path / "runtime.log"

    async def main():
        twin = Twin(tw_cfg, base_dir=tmp_path)
        twin.keep_records = True
        await twin.start()
        procs = []
        try:
            for stop_at in (*kills, n):
                p = _start(["run", str(cfg_path)], tmp_path, log)
                procs.append(p)
                while twin.seq < stop_at:
                    await asyncio.sleep(0.002 if kind == "loop" else 0.01)
                    if p.poll() is not None:
                        raise AssertionError(f"runtime exited with {p.returncode}: {log.read_text()[-2000:]}")
                os.kill(p.pid, signal.SIGKILL)
                await asyncio.to_thread(p.wait)
            assert twin.lockstep_timeouts == 0  # no sample was answered late: the process never ran on alone
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.wait()
            await twin.stop()
        return twin

    twin = asyncio.run(main())
    audit = [json.loads(x) for x in (tmp_path / "audit.jsonl").read_text().splitlines()]
    assert sum(e["event"] == "restored" for e in audit) == 2
    if kind == "loop":
        ref = pc.simulate(pc.FOPDT(1.14, 2.43, 8.0), pc.PI(0.133, 0.0547, ts=0.1), t_end=(n - 1) * 0.1, dt=0.01,
                          setpoint=1.0, noise=pc.WhiteNoise(0.01, seed=3), disturbance=pc.Step(10.0, -0.5))
        np.testing.assert_array_equal(np.array([r["y"][0] for r in twin.records[:n]]), ref.y[::10])
        np.testing.assert_array_equal(np.array([r["u"][0] for r in twin.records[1:n]]), ref.u[::10][:n - 1])
    else:
        setup = build_cd({**SMALL_QP, "disturbance": CD_DISTURBANCE, **QP_CONTROL, "run": {"dt": 0.1, "n_scans": n}})
        ref = simulate_cd(setup.process, setup.controller, n, gauge=setup.gauge, separator=setup.separator,
                          disturbance=setup.disturbance, dt=0.1, control_start=2)
        np.testing.assert_array_equal(np.array([r["u"] for r in twin.records[:n]]), ref.u)
        assert np.ptp(ref.u) > 0.05


def test_readme_machine_in_a_box(tmp_path):
    """The README's two commands, run as written (from another directory, the files by path)."""
    readme = (ROOT / "README.md").read_text()
    assert "papercd twin examples/twin_cd_64.toml" in readme and "papercd run examples/run_cd_64.toml" in readme
    twin_log = tmp_path / "twin.log"
    env = _env(PAPERCD_TWIN_PASSWORD=PASSWORD, PAPERCD_OPERATOR_PASSWORD=OPERATOR_PASSWORD)  # the examples' names
    twin = _start(["twin", str(ROOT / "examples/twin_cd_64.toml"), "--duration", "240"], tmp_path, twin_log, env)
    try:
        run = subprocess.run([sys.executable, "-m", "papercd.cli", "run", str(ROOT / "examples/run_cd_64.toml"),
                              "--max-intervals", "2"], cwd=tmp_path, env=env, capture_output=True, text=True,
                             timeout=240)
        assert run.returncode == 0, run.stdout + run.stderr
    finally:
        twin.send_signal(signal.SIGINT)
        try:
            twin.wait(timeout=20)
        except subprocess.TimeoutExpired:
            twin.kill()
            twin.wait()
    assert "papercd run (cd, DecentralisedCD)" in run.stdout
    hist = load_history(tmp_path / "machine-in-a-box/logs/run_cd_64.history.parquet")
    assert len(hist) == 2 and set(hist["mode"]) == {"auto"} and set(hist["status"]) == {"good"}
    assert len(hist["scan"][0]) == 400 and len(hist["u"][0]) == 64
    audit = [json.loads(x) for x in (tmp_path / "machine-in-a-box/logs/run_cd_64.audit.jsonl").read_text()
             .splitlines()]
    conn = [e for e in audit if e["event"] == "connected"]
    assert conn and conn[-1]["security"] == "Basic256Sha256_SignAndEncrypt"
    assert (tmp_path / "machine-in-a-box/pki/twin/server.der").exists()
    assert "serving opc.tcp://127.0.0.1:48400/papercd/twin" in twin_log.read_text()


def test_single_loop_examples_run_together(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("PAPERCD_TWIN_PASSWORD", PASSWORD)  # the examples' own variable

    async def main():
        twin = Twin(ROOT / "examples/twin_loop.toml")
        await twin.start()
        rt = Runtime(ROOT / "examples/run_loop.toml")
        await rt.start()
        try:
            await asyncio.wait_for(rt.run(max_intervals=15), timeout=120)
        finally:
            await rt.stop()
            await twin.stop()
        return rt

    rt = asyncio.run(main())
    hist = load_history(tmp_path / "machine-in-a-box/logs/run_loop.history.csv")
    assert len(hist) == 15 and set(hist["mode"]) == {"auto"}
    assert np.all(np.diff(hist["t"].to_numpy()) > 0)  # process time read from Measurement.Time
    # real time: the samples came 0.1 s apart on the wall clock, as the example says
    assert rt.loop.intervals == 15


def test_commands_report_bad_input_in_one_line(tmp_path, monkeypatch):
    runner = CliRunner()
    monkeypatch.delenv("PAPERCD_TWIN_PASSWORD", raising=False)
    res = runner.invoke(app, ["twin", str(ROOT / "examples/twin_cd_64.toml")])
    assert res.exit_code == 2 and "PAPERCD_TWIN_PASSWORD is not set" in res.output
    bad = tmp_path / "bad.toml"
    cfg = run_config("opc.tcp://127.0.0.1:4840/x")
    cfg["runtime"]["stale_intervals"] = 0.5
    _write(bad, cfg)
    monkeypatch.setenv(PASSWORD_ENV, PASSWORD)
    res = runner.invoke(app, ["run", str(bad)])
    assert res.exit_code == 2 and "runtime.stale_intervals" in res.output and len(res.output.splitlines()) == 1
    res = runner.invoke(app, ["browse", "http://127.0.0.1:80"])
    assert res.exit_code == 2 and "opc.tcp://" in res.output
    res = runner.invoke(app, ["run", str(tmp_path / "missing.toml")])
    assert res.exit_code == 2 and "file not found" in res.output


def test_browse_command_lists_a_twin(tmp_path, monkeypatch):
    # the twin runs in this process (`papercd twin` as a command is the README test's): the command under test
    # is `papercd browse`, a process of its own against a real server on a loopback port
    monkeypatch.setenv(PASSWORD_ENV, PASSWORD)
    ep = f"opc.tcp://127.0.0.1:{free_port()}/papercd/twin"

    async def main():
        twin = Twin(twin_config(ep, factor=10.0, sync="free"), base_dir=tmp_path)
        await twin.start()
        try:
            return await asyncio.to_thread(subprocess.run, [sys.executable, "-m", "papercd.cli", "browse", ep],
                                           cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=60)
        finally:
            await twin.stop()

    res = asyncio.run(main())
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert re.search(r"ns=2;s=Measurement\.Value\s+Measurement\.Value\s+Variable\s+Double", res.stdout)
    assert any("ns=2;s=Actuator.Setpoint" in x and "writable" in x for x in lines)


def _drop_none(x):
    if isinstance(x, dict):
        return {k: _drop_none(v) for k, v in x.items() if v is not None}
    if isinstance(x, list):
        return [_drop_none(v) for v in x]
    return x


def _write(path: Path, cfg: dict) -> Path:
    """TOML has no null: an unset key takes its default."""
    path.write_text(dump_toml(_drop_none(cfg)))
    return path
