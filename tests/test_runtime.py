"""The twin and the runtime over real OPC UA sockets on 127.0.0.1.

Every test starts a :class:`papercd.runtime.Twin` (papercd's process behind an
asyncua server) and a :class:`papercd.runtime.Runtime` (the OPC UA client
running a papercd controller) in one process, on free loopback ports, in
accelerated time. The twin runs in lockstep: it waits, after each sample,
for the command that answers it, so the loop computes what the engines
compute. Tolerance of the trajectory comparisons: **zero** -- OPC UA carries
IEEE doubles unchanged, the twin is the library's stepping simulator and the
controller is the same object type, so any difference is a bug.
"""

from __future__ import annotations

import asyncio
import json
import math
import time

import numpy as np
import pytest

import papercd as pc
from papercd.runtime import Runtime, Twin, load_history
from papercd.runtime.security import SecretError
from papercd.app.cd import build_cd
from papercd.sim.cd_sim import simulate_cd
from runtime_support import (CD_CONTROL, CD_DISTURBANCE, CD_PROCESS, OPERATOR_ENV, OPERATOR_PASSWORD, PASSWORD,
                             PASSWORD_ENV, CuttableProxy, free_port, run_config, twin_config)


@pytest.fixture(autouse=True)
def _passwords(monkeypatch):
    monkeypatch.setenv(PASSWORD_ENV, PASSWORD)
    monkeypatch.setenv(OPERATOR_ENV, OPERATOR_PASSWORD)


def _endpoint() -> str:
    return f"opc.tcp://127.0.0.1:{free_port()}/papercd/twin"


async def _closed_loop(twin_cfg: dict, run_cfg: dict, n: int, tmp_path) -> tuple[Twin, Runtime]:
    twin = Twin(twin_cfg, base_dir=tmp_path)
    twin.keep_records = True
    await twin.start()
    rt = Runtime(run_cfg, base_dir=tmp_path)
    try:
        await rt.start()
        await asyncio.wait_for(rt.run(max_intervals=n), timeout=120)
    finally:
        await rt.stop()
        await twin.stop()
    return twin, rt


def _loop_reference(t_end: float):
    return pc.simulate(pc.FOPDT(1.14, 2.43, 8.0), pc.PI(0.133, 0.0547, ts=0.1), t_end=t_end, dt=0.01, setpoint=1.0,
                       noise=pc.WhiteNoise(0.01, seed=3), disturbance=pc.Step(10.0, -0.5))


def test_loop_over_opcua_equals_simulate(tmp_path):
    # over Basic256Sha256 SignAndEncrypt, certificates generated on this first run
    ep = _endpoint()
    pol = ("Basic256Sha256_SignAndEncrypt", "Basic256Sha256_Sign")
    twin_cfg = twin_config(ep, policies=pol, anonymous_read=False, certificate_dir=str(tmp_path / "pki-twin"))
    run_cfg = run_config(ep, security="Basic256Sha256_SignAndEncrypt", tmp=tmp_path)
    twin, rt = asyncio.run(_closed_loop(twin_cfg, run_cfg, 200, tmp_path))
    ref = _loop_reference(19.9)
    y = np.array([r["y"][0] for r in twin.records[:200]])
    # the position published with sample k is the command applied over the previous interval
    u = np.array([r["u"][0] for r in twin.records[1:201]])
    np.testing.assert_array_equal(y, ref.y[::10])
    np.testing.assert_array_equal(u, ref.u[::10][:u.size])
    assert twin.lockstep_timeouts == 0
    hist = load_history(tmp_path / "history.csv")
    np.testing.assert_array_equal(hist["y"].to_numpy(), ref.y[::10])
    assert set(hist["mode"]) == {"auto"} and set(hist["status"]) == {"good"}
    for f in ("pki-twin/server.der", "pki-twin/server.pem", "pki-run/runtime.der", "pki-run/runtime.pem"):
        assert (tmp_path / f).stat().st_size > 500
    assert (tmp_path / "pki-twin/server.pem").stat().st_mode & 0o077 == 0  # the key is the owner's only


def test_cd_over_opcua_equals_simulate_cd(tmp_path):
    ep = _endpoint()
    n = 20
    twin, rt = asyncio.run(_closed_loop(twin_config(ep, "cd"), run_config(ep, "cd", tmp=tmp_path,
                                                                          runtime={"repeat_limit": 1}), n, tmp_path))
    setup = build_cd({**CD_PROCESS, "disturbance": CD_DISTURBANCE, "control": CD_CONTROL,
                      "limits": {"u_min": -20, "u_max": 20, "max_move": 2.0, "max_diff1": 4.0, "max_diff2": 4.0},
                      "run": {"dt": 0.1, "n_scans": n}})
    ref = simulate_cd(setup.process, setup.controller, n, gauge=setup.gauge, separator=setup.separator,
                      disturbance=setup.disturbance, dt=0.1, control_start=3)
    scans = np.array([r["y"] for r in twin.records[:n]])
    pos = np.array([r["u"] for r in twin.records[:n]])  # published at the end of the scan it was held over
    np.testing.assert_array_equal(scans, ref.scan)
    np.testing.assert_array_equal(pos, ref.u)
    np.testing.assert_array_equal(rt.loop.u, ref.u_next)
    assert np.ptp(ref.u) > 0.1  # the controller really moved the beam


def test_cd_qp_controller_over_opcua_equals_simulate_cd(tmp_path):
    ep = _endpoint()
    n = 12
    small = {"machine": {"n_zones": 12, "n_bins": 48, "zone_width_mm": 70.0}, "dynamics": CD_PROCESS["dynamics"],
             "scanner": CD_PROCESS["scanner"]}
    ctl = {"control": {"kind": "qp", "start_scan": 2},
           "limits": {"u_min": -5, "u_max": 5, "max_move": 1.0, "max_diff1": 1.0, "max_diff2": 0.5}}
    # over Basic256Sha256 Sign (signed, not encrypted)
    twin_cfg = twin_config(ep, "cd", policies=("Basic256Sha256_Sign",), anonymous_read=False,
                           certificate_dir=str(tmp_path / "pki-twin"), **small)
    run_cfg = run_config(ep, "cd", security="Basic256Sha256_Sign", tmp=tmp_path, **small, **ctl)
    twin, rt = asyncio.run(_closed_loop(twin_cfg, run_cfg, n, tmp_path))
    setup = build_cd({**small, "disturbance": CD_DISTURBANCE, **ctl, "run": {"dt": 0.1, "n_scans": n}})
    ref = simulate_cd(setup.process, setup.controller, n, gauge=setup.gauge, separator=setup.separator,
                      disturbance=setup.disturbance, dt=0.1, control_start=2)
    np.testing.assert_array_equal(np.array([r["u"] for r in twin.records[:n]]), ref.u)
    assert rt.loop.controller.counts["solved"] == n - 2


def test_cd_mpc_controller_over_opcua_equals_simulate_cd(tmp_path):
    """The dynamic CD-MPC (kind "mpc") through the CD protocol of the runtime, against the twin (no security)."""
    ep = _endpoint()
    n = 10
    small = {"machine": {"n_zones": 10, "n_bins": 40, "zone_width_mm": 70.0}, "dynamics": CD_PROCESS["dynamics"],
             "scanner": CD_PROCESS["scanner"]}
    ctl = {"control": {"kind": "mpc", "start_scan": 2, "control_horizon": 2},
           "limits": {"u_min": -5, "u_max": 5, "max_move": 1.0, "max_diff2": 0.5}}
    twin, rt = asyncio.run(_closed_loop(twin_config(ep, "cd", **small), run_config(ep, "cd", tmp=tmp_path, **small, **ctl),
                                        n, tmp_path))
    setup = build_cd({**small, "disturbance": CD_DISTURBANCE, **ctl, "run": {"dt": 0.1, "n_scans": n}})
    ref = simulate_cd(setup.process, setup.controller, n, gauge=setup.gauge, separator=setup.separator,
                      disturbance=setup.disturbance, dt=0.1, control_start=2)
    np.testing.assert_array_equal(np.array([r["u"] for r in twin.records[:n]]), ref.u)
    assert rt.loop.controller.counts["solved"] + rt.loop.controller.counts["inaccurate"] == n - 2
    assert np.ptp(ref.u) > 0.05


# --------------------------------------------------------------------------- faults
# (twin fault, runtime fault, NE 107 status, whether the loop holds); one run injects them one after
# another (process times in seconds), then cuts the network between runtime and twin.
FAULTS = [
    ({"kind": "gauge_dropout", "start": 10.0, "duration": 3.0}, "bad_quality", "failure", True),
    ({"kind": "repeat_scan", "start": 18.0, "duration": 3.0}, "repeated", "function_check", True),
    ({"kind": "nan_bins", "start": 26.0, "duration": 3.0}, "nan", "out_of_specification", True),
    ({"kind": "actuator_stuck", "start": 34.0, "duration": 3.0}, "actuator", "maintenance_required", True),
    ({"kind": "speed_change", "start": 42.0, "duration": 3.0, "value": 0.7}, "speed", "out_of_specification", False),
    # at 100x real time 40 s of process time are 0.4 s of wall time: longer than the wall-clock watchdogs
    ({"kind": "frozen_scan", "start": 50.0, "duration": 40.0}, "stale", "function_check", True),
    ({"kind": "heartbeat_stop", "start": 95.0, "duration": 60.0}, "heartbeat", "failure", True),
]
CUT_AT_SEQ = 1650  # process time 205 s (the frozen scan published no samples for 40 s)
N_FAULT_RUN = 1800


@pytest.fixture(scope="module")
def fault_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("faults")
    mp = pytest.MonkeyPatch()
    mp.setenv(PASSWORD_ENV, PASSWORD)

    async def main():
        tp = free_port()
        twin = Twin(twin_config(f"opc.tcp://127.0.0.1:{tp}/papercd/twin", factor=100.0, sync_timeout=0.3,
                                faults=[f[0] for f in FAULTS], min_speed=0.5), base_dir=tmp)
        await twin.start()
        proxy = CuttableProxy(tp)
        await proxy.start()
        rtcfg = {"repeat_limit": 2, "heartbeat_timeout": 0.25, "stale_min_wall": 0.15, "reconnect_delay": 0.05,
                 "poll_interval": 0.001}
        rt = Runtime(run_config(f"opc.tcp://127.0.0.1:{proxy.port}/papercd/twin", factor=100.0, tmp=tmp,
                                runtime=rtcfg), base_dir=tmp)
        await rt.start()
        task = asyncio.create_task(rt.run(max_intervals=N_FAULT_RUN))
        try:
            while rt.loop.last_seq is None or rt.loop.last_seq < CUT_AT_SEQ:
                await asyncio.sleep(0.005)
                if task.done():
                    task.result()
            # a lost network: connections dropped and new ones refused until the twin, its lockstep wait
            # (0.3 s) timed out, has run on by two samples the runtime never saw -- a condition, not a
            # duration, so a loaded machine that delays this event loop cannot make it too short
            await proxy.cut()
            cut_seq = twin.seq
            while twin.seq < cut_seq + 2:
                await asyncio.sleep(0.01)
            await proxy.restore()
            await asyncio.wait_for(task, timeout=120)
        finally:
            task.cancel()
            await rt.stop()
            await proxy.stop()
            await twin.stop()
        return rt

    try:
        rt = asyncio.run(main())
    finally:
        mp.undo()
    audit = [json.loads(x) for x in (tmp / "audit.jsonl").read_text().splitlines()]
    return rt, load_history(tmp / "history.csv"), audit


def _check_hold_and_recovery(hist, audit, name: str, status: str):
    modes = [e for e in audit if e["event"] == "mode"]
    enter = [i for i, e in enumerate(modes) if e["new"] == "hold" and e.get("reason") == name]
    assert enter, f"the loop never held for {name}: {modes}"
    e_in = modes[enter[0]]
    assert e_in["old"] == "auto"
    leave = [e for e in modes[enter[0] + 1:] if e["old"] == "hold"]
    assert leave and leave[0]["new"] == "auto" and leave[0]["reason"] == "recovered", "no return to auto"
    e_out = leave[0]
    held_u = e_in["u"][0]
    assert held_u != 0.0  # outputs kept, not zeroed
    # bumpless return: the first command after the hold is the held output itself
    assert e_out["u"][0] == held_u
    # a fault seen on a sample holds from that sample on; one seen between samples from the next
    on_sample = name in ("bad_quality", "repeated", "nan", "actuator")
    lo = e_in["seq"] if on_sample else e_in["seq"] + 1
    held = hist[(hist["seq"] >= lo) & (hist["seq"] < e_out["seq"])]
    # every sample answered in hold wrote the held output (a stale hold has no sample to answer)
    assert set(held["mode"]) <= {"hold"}
    np.testing.assert_array_equal(held["u"].to_numpy(), np.full(len(held), held_u))
    if on_sample:
        assert len(held) >= 1 and status in set(held["status"])
    after = hist[hist["seq"] >= e_out["seq"]].iloc[:10]
    assert after.iloc[0]["u"] == held_u and len(after) == 10 and set(after["mode"]) == {"auto"}


@pytest.mark.parametrize("fault,name,status,holds", FAULTS, ids=[f[0]["kind"] for f in FAULTS])
def test_each_fault_holds_and_recovers(fault_run, fault, name, status, holds):
    rt, hist, audit = fault_run
    raised = [e for e in audit if e["event"] == "fault" and e["fault"] == name]
    assert raised and raised[0]["status"] == status, raised
    assert any(e["event"] == "fault_cleared" and e["fault"] == name for e in audit)
    if holds:
        _check_hold_and_recovery(hist, audit, name, status)
    else:
        window = hist[(hist["t"] >= fault["start"]) & (hist["t"] < fault["start"] + fault["duration"])]
        assert set(window["mode"]) == {"auto"} and set(window["status"]) == {status}
    assert np.all(np.isfinite(hist["u"].to_numpy()))


def test_lost_connection_holds_reconnects_and_recovers(fault_run):
    rt, hist, audit = fault_run
    assert any(e["event"] == "fault" and e["fault"] == "connection" and e["status"] == "failure" for e in audit)
    assert sum(e["event"] == "connected" for e in audit) >= 2  # it reconnected
    gap = [e for e in audit if e["event"] == "gap" and e["last"] >= CUT_AT_SEQ]
    assert gap, "the twin ran on while the network was down (its lockstep wait timed out): samples were missed"
    _check_hold_and_recovery(hist, audit, "connection", "failure")
    last = hist.iloc[-1]
    assert last["mode"] == "auto" and last["status"] == "good" and last["faults"] == ""
    # one row per interval; the interval whose write the cut interrupted is not counted as done
    assert N_FAULT_RUN <= len(hist) <= N_FAULT_RUN + 1


# --------------------------------------------------------------------------- operator commands
def test_manual_auto_bumpless_and_operator_commands_over_opcua(tmp_path):
    from asyncua import Client, ua

    async def main():
        ep = _endpoint()
        cs = f"opc.tcp://127.0.0.1:{free_port()}/papercd/runtime"
        twin = Twin(twin_config(ep, factor=200.0, sync_timeout=1.0), base_dir=tmp_path)
        await twin.start()
        rt = Runtime(run_config(ep, factor=200.0, tmp=tmp_path, control_server=cs), base_dir=tmp_path)
        await rt.start()
        task = asyncio.create_task(rt.run(max_intervals=400))
        seen: dict = {}
        try:
            op = Client(cs)
            op.set_user("shift-lead")
            op.set_password(OPERATOR_PASSWORD)
            async with op:
                obj = op.get_node("ns=2;s=Runtime")
                mode = op.get_node("ns=2;s=Runtime.Mode")

                async def at(seq):
                    while rt.loop.last_seq is None or rt.loop.last_seq < seq:
                        await asyncio.sleep(0.002)

                await at(120)
                await obj.call_method("2:SetMode", "manual")
                seen["mode_after_manual"] = await mode.read_value()
                u_switch = rt.loop.u[0]
                # one sample answered in manual before the move (however slowly a loaded machine runs the
                # runtime): the first manual row is the switch itself
                await at(rt.loop.last_seq + 1)
                await obj.call_method("2:SetManualOutput", json.dumps(u_switch + 0.4))
                await at(200)
                seen["u_manual"] = rt.loop.u[0]
                seen["u_switch"] = u_switch
                await obj.call_method("2:SetMode", "auto")
                await at(rt.loop.last_seq + 1)  # the first automatic command before the setpoint moves
                await obj.call_method("2:SetSetpoint", "1.2")
                await obj.call_method("2:SetParams", json.dumps({"kp": 0.15}))
                with pytest.raises(ua.UaStatusCodeError):
                    await obj.call_method("2:SetMode", "turbo")
                seen["status"] = await op.get_node("ns=2;s=Runtime.Status").read_value()
                # what an overflow leaves in the controller (set directly, as tests/test_controller_faults.py
                # does): the PI re-initialises bumplessly, counts it, and the runtime publishes the count
                await at(300)
                rt.loop.controller.integral[:] = np.inf
                await at(310)
                seen["recoveries"] = [await op.get_node(f"ns=2;s=Runtime.{n}").read_value()
                                      for n in ("RecoveryCount", "RecoveryCounts", "NanCount")]
            anon = Client(cs)  # anonymous: may read, may not command
            async with anon:
                seen["anon_mode"] = await anon.get_node("ns=2;s=Runtime.Mode").read_value()
                with pytest.raises(ua.UaStatusCodeError, match="Denied|denied"):
                    await anon.get_node("ns=2;s=Runtime").call_method("2:SetMode", "manual")
            await asyncio.wait_for(task, timeout=60)
        finally:
            task.cancel()
            await rt.stop()
            await twin.stop()
        return seen

    seen = asyncio.run(main())
    hist = load_history(tmp_path / "history.csv")
    audit = [json.loads(x) for x in (tmp_path / "audit.jsonl").read_text().splitlines()]
    assert seen["mode_after_manual"] == "manual" and seen["status"] == "good"
    assert seen["u_manual"] == pytest.approx(seen["u_switch"] + 0.4, abs=1e-12)
    manual = hist[hist["mode"] == "manual"]
    # auto -> manual: the first manual row carries the last automatic output (no bump)
    first_m = manual.index[0]
    assert hist.loc[first_m, "u"] == hist.loc[first_m - 1, "u"]
    # manual -> auto after a 0.4 move: the first automatic command continues from the manual output
    first_a = hist[(hist.index > manual.index[-1])].index[0]
    du_auto = np.median(np.abs(np.diff(hist.loc[:first_m - 1, "u"].to_numpy()[-50:])))
    jump = abs(hist.loc[first_a, "u"] - hist.loc[first_a - 1, "u"])
    assert jump < 10 * du_auto + 1e-3 < 0.4, (jump, du_auto)
    events = {e["event"] for e in audit}
    assert {"mode", "manual_output", "setpoint", "params", "refused"} <= events
    params = [e for e in audit if e["event"] == "params"][0]
    assert params["new"] == {"kp": 0.15} and params["user"] == "opcua"
    assert hist.iloc[-1]["r"] == 1.2
    assert seen["anon_mode"] in ("auto", "manual")
    # the controller's recovery: on the runtime's server, in the audit log (NE 107 maintenance required,
    # the loop not held) and in the history from the interval it happened on
    assert seen["recoveries"] == [1, [1], 0]
    rec = [e for e in audit if e["event"] == "fault" and e["fault"] == "recovery"]
    assert len(rec) == 1 and rec[0]["status"] == "maintenance_required" and rec[0]["loops"] == [0]
    at = hist[hist["seq"] == rec[0]["seq"]].index[0]
    assert hist.loc[at, "status"] == "maintenance_required" and hist.loc[at, "mode"] == "auto"
    assert list(hist["recovery_count"]) == [0] * at + [1] * (len(hist) - at)
    assert hist.loc[at + 1, "status"] == "good" and np.isfinite(hist["u"]).all()


# --------------------------------------------------------------------------- security
def test_unauthenticated_writes_are_refused_users_write_and_browse_lists_nodes(tmp_path):
    from asyncua import Client, ua

    from papercd.runtime import browse, format_nodes

    async def main():
        ep = _endpoint()
        twin = Twin(twin_config(ep, "cd", factor=50.0, sync="free"), base_dir=tmp_path)
        await twin.start()
        out = {}
        try:
            anon = Client(ep)
            async with anon:
                out["read"] = await anon.get_node("ns=2;s=Measurement.Sequence").read_value()
                sp = anon.get_node("ns=2;s=Actuator.Setpoint")
                with pytest.raises(ua.UaStatusCodeError, match="Denied|denied"):
                    await sp.write_value(ua.DataValue(ua.Variant([3.0] * 16, ua.VariantType.Double)))
                with pytest.raises(ua.UaStatusCodeError, match="Denied|denied"):
                    await anon.get_node("ns=2;s=Twin").call_method("2:InjectFault", "gauge_dropout", 1.0, 0.0, "")
            bad = Client(ep)
            bad.set_user("operator")
            bad.set_password("guessed")
            with pytest.raises(Exception):  # noqa: B017 - asyncua raises BadUserAccessDenied on activation
                await bad.connect()
            await bad.disconnect()
            good = Client(ep)
            good.set_user("operator")
            good.set_password(PASSWORD)
            async with good:
                ok = await good.get_node("ns=2;s=Twin").call_method("2:InjectFault", "nan_bins", 5.0, math.nan, "3,4")
                out["injected"] = (ok, [(f.kind, f.bins) for f in twin.faults])
                await good.get_node("ns=2;s=Twin").call_method("2:ClearFaults")
                out["cleared"] = list(twin.faults)
                await good.get_node("ns=2;s=Actuator.Setpoint").write_value(
                    ua.DataValue(ua.Variant([3.0] * 16, ua.VariantType.Double)))
                # the position is published with a later scan (20 s at 50x: 0.4 s; the twin computes a scan
                # in a worker thread, so the write shows one or two scans on): wait for it, up to 25 scans
                pos = good.get_node("ns=2;s=Actuator.Position")
                deadline = time.monotonic() + 10.0
                out["position"] = await pos.read_value()
                while out["position"] != [3.0] * 16 and time.monotonic() < deadline:
                    await asyncio.sleep(0.1)
                    out["position"] = await pos.read_value()
            out["rejected"] = twin.server.iserver.user_manager.rejected
            out["nodes"] = await browse(ep)
        finally:
            await twin.stop()
        return out

    out = asyncio.run(main())
    assert out["read"] >= -1
    assert out["position"] == [3.0] * 16  # the user's write reached the process
    assert out["rejected"] == 1
    assert out["injected"] == (True, [("nan_bins", [3, 4])]) and out["cleared"] == []
    ids = {n["node_id"]: n for n in out["nodes"]}
    assert ids["ns=2;s=Measurement.Profile"]["data_type"] == "Double"
    assert ids["ns=2;s=Measurement.Profile"]["value"] == "[64 values]"
    # the node's access level says what may be written at all (who may: the server's user check)
    assert ids["ns=2;s=Actuator.Setpoint"]["writable"] and not ids["ns=2;s=Measurement.Profile"]["writable"]
    assert ids["ns=2;s=Twin.InjectFault"]["node_class"] == "Method"
    text = format_nodes(out["nodes"])
    assert "ns=2;s=Actuator.CommandSequence" in text and "Server" not in text.split("\n")[0]


def test_writable_servers_need_a_password(tmp_path, monkeypatch):
    monkeypatch.delenv(PASSWORD_ENV)
    ep = _endpoint()
    with pytest.raises(SecretError, match=PASSWORD_ENV):
        Twin(twin_config(ep), base_dir=tmp_path)
    cfg = twin_config(ep)
    cfg["security"]["users"] = []
    monkeypatch.setenv(PASSWORD_ENV, PASSWORD)
    with pytest.raises(ValueError, match="needs at least one user"):
        Twin(cfg, base_dir=tmp_path)
    cfg["security"]["users"] = [{"name": "operator"}]
    with pytest.raises(ValueError, match="exactly one of password_env or password_file"):
        Twin(cfg, base_dir=tmp_path)
    rc = run_config(ep)
    del rc["server"]["user"]
    with pytest.raises(ValueError, match="every write needs a user"):
        Runtime(rc, base_dir=tmp_path)
    with pytest.raises(ValueError, match="not loopback"):
        Twin(twin_config("opc.tcp://0.0.0.0:4840/x"), base_dir=tmp_path)
