"""The operator view without a browser: what it computes, its configuration, logins, replays, its HTTP
security over a real socket, and the `papercd view` command.

(The page itself, in a real browser against a running twin and runtime: tests/test_view_browser.py.)
"""

from __future__ import annotations

import asyncio
import http.client
import json
import math
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from papercd._toml import dump_toml
from hypothesis import given, strategies as st
from hypothesis.extra import numpy as hnp

from papercd.app._schema import ConfigError
from papercd.control.cd.limits import ActuatorLimits
from papercd.runtime.history import History
from papercd.runtime.loop import Sample
from papercd.runtime.security import SecretError
from papercd.view import ViewServer, load_replay, load_view_config
from papercd.view.auth import Sessions, allowed_hosts, origin_ok
from papercd.view.data import (AT_DIFF1, AT_DIFF2, AT_RANGE, block_edges, block_mean, limit_flags, pack, two_sigma,
                               unpack, variance_partition)
from papercd.runtime.security import Credentials
from runtime_support import free_port
from view_support import VIEW_ENV, VIEW_PASSWORD, VIEW_USER, view_config

ROOT = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------- what the page draws
def test_two_sigma_is_twice_the_std_of_the_deviation_from_target():
    rng = np.random.default_rng(1)
    p, t = rng.standard_normal(500), rng.standard_normal(500)
    assert two_sigma(p, t) == pytest.approx(2 * np.std(p - t), rel=1e-12)
    p[[3, 7]] = np.nan
    assert two_sigma(p) == pytest.approx(2 * np.std(p[np.isfinite(p)]), rel=1e-12)
    assert math.isnan(two_sigma(np.full(4, np.nan)))


def _anova(x):
    """Two-way decomposition, written out independently: x = g + a_k + b_j + e_kj."""
    g = x.mean()
    a = x.mean(axis=1) - g
    b = x.mean(axis=0) - g
    e = x - g - a[:, None] - b[None, :]
    return {"total": x.var(), "md": np.mean(a ** 2), "cd": np.mean(b ** 2), "residual": np.mean(e ** 2)}


@given(hnp.arrays(np.float64, hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=12),
                  elements=st.floats(-1e3, 1e3)))
def test_variance_partition_is_the_two_way_decomposition(x):
    got, ref = variance_partition(x), _anova(x)
    for k in ("total", "md", "cd", "residual"):
        assert got[k] == pytest.approx(ref[k], rel=1e-9, abs=1e-9 * (1 + ref["total"]))
    assert got["md"] + got["cd"] + got["residual"] == pytest.approx(got["total"], rel=1e-9, abs=1e-9)


def test_variance_partition_separates_md_from_cd_and_skips_nan():
    k, m = 30, 200
    md = np.sin(np.arange(k))[:, None] * 0.5     # the same across the sheet: MD
    cd = np.cos(np.linspace(0, 6, m))[None, :]   # the same every scan: CD
    v = variance_partition(md + cd + 3.0)
    assert v["md"] == pytest.approx(np.var(md), rel=1e-12)
    assert v["cd"] == pytest.approx(np.var(cd), rel=1e-12)
    assert v["residual"] == pytest.approx(0.0, abs=1e-12)
    x = md + cd
    x[4, 10:20] = np.nan
    assert variance_partition(x)["cd"] == pytest.approx(np.var(cd), rel=2e-2)
    assert all(math.isnan(v) for v in variance_partition(np.full((3, 4), np.nan)).values())


def test_limit_flags_mark_the_zones_at_each_limit():
    lim = {"u_min": -2.0, "u_max": 2.0, "max_diff1": 1.5, "max_diff2": 1.0}
    u = np.array([-2.0, -1.0, 0.0, 0.2, 0.2, 1.7, 2.0, 2.0])
    f = limit_flags(u, lim)
    assert list(np.flatnonzero(f & AT_RANGE)) == [0, 6, 7]
    assert list(np.flatnonzero(f & AT_DIFF1)) == [4, 5]          # |1.7 - 0.2| = 1.5 at the limit
    d2 = u[2:] - 2 * u[1:-1] + u[:-2]
    assert list(np.flatnonzero(f & AT_DIFF2)) == list(np.flatnonzero(np.abs(d2) >= 1.0 - 4e-3) + 1)
    assert not limit_flags(u, None).any() and not limit_flags(u, {"u_min": None, "u_max": None}).any()
    # a profile honouring the limits with room to spare has no flag; one beyond them is flagged (the library's check)
    inner = np.linspace(-1, 1, 8) * 0.3
    assert not limit_flags(inner, lim).any()
    assert ActuatorLimits(**lim).max_violation(inner) == 0.0
    per_zone = limit_flags(np.zeros(3), {"u_min": [0.0, -1.0, -1.0], "u_max": 1.0})
    assert list(per_zone) == [AT_RANGE, 0, 0]


def test_block_mean_is_the_mean_of_each_block_and_keeps_nan_apart():
    x = np.arange(2 * 2000, dtype=float).reshape(2, 2000)
    e = block_edges(2000, 1000)
    np.testing.assert_array_equal(block_mean(x, e), x.reshape(2, 1000, 2).mean(axis=2))
    e = block_edges(1001, 500)  # 3 bins a block, the last one shorter
    assert list(e[:3]) == [0, 3, 6] and e[-1] == 1001
    y = np.arange(1001, dtype=float)
    y[3:6] = np.nan
    y[7] = np.nan
    b = block_mean(y, e)
    assert math.isnan(b[1]) and b[2] == pytest.approx((6 + 8) / 2) and b[-1] == pytest.approx((999 + 1000) / 2)
    assert block_mean(y, block_edges(1001, 4000)) is not y and block_edges(64, 1000).size == 65


@given(st.lists(hnp.arrays(np.float32, hnp.array_shapes(max_dims=2, max_side=9),
                           elements=st.floats(-1e6, 1e6, width=32) | st.just(np.float32(np.nan))), max_size=4),
       st.integers(0, 9))
def test_pack_round_trips_float32_and_bytes(arrays, extra):
    named = {f"a{i}": a for i, a in enumerate(arrays)}
    named["flags"] = np.arange(extra, dtype=np.uint8)
    head, back = unpack(pack({"x": 1.5, "nan": math.nan, "s": "é" * extra}, named))
    assert head["x"] == 1.5 and head["nan"] is None and head["s"] == "é" * extra
    for k, a in named.items():
        assert back[k].dtype == a.dtype and back[k].shape == a.shape
        assert back[k].tobytes() == a.tobytes()  # NaN stays NaN, every bit
    with pytest.raises(ValueError, match="PCDV"):
        unpack(b"JUNK0000")


def test_store_ignores_a_second_read_of_a_sample_and_forgets_a_restarted_source():
    from papercd.view.store import Store, state_header

    async def run():
        s = Store(heatmap_scans=5, variance_window=3)
        s.configure({"kind": "cd", "n_bins": 40, "n_zones": 8, "limits": {"u_min": -1.0, "u_max": 1.0}})
        st = state_header("auto", "auto", "good", [], None, None)
        for k in range(7):
            s.add_cd(k, 20.0 * k, np.sin(np.arange(40) + k), np.sin(np.arange(40) + k) + 1, np.zeros(8), st)
        layout = s.meta["layout"]
        s.add_cd(6, 120.0, np.zeros(40), np.zeros(40), np.zeros(8), dict(st, mode="manual"))  # read again
        assert [r.seq for r in s.rows] == [2, 3, 4, 5, 6] and len(s.trend) == 7 and s.state["mode"] == "manual"
        head, arrays = unpack(s.body(4))
        assert head["heat_seq"] == [5, 6] and arrays["heat"].shape == (2, 40) and s.meta["layout"] == layout
        np.testing.assert_array_equal(arrays["cd"], np.sin(np.arange(40) + 6).astype(np.float32))
        assert head["trend"][-1]["var_md"] == pytest.approx(variance_partition(
            np.vstack([np.sin(np.arange(40) + k) + 1 for k in (4, 5, 6)]))["md"], rel=1e-12)
        s.add_cd(0, 0.0, np.zeros(40), np.zeros(40), np.zeros(8), st)  # the twin started again
        assert [r.seq for r in s.rows] == [0] and s.meta["layout"] == layout + 1

    asyncio.run(run())


# --------------------------------------------------------------------------- configuration
def _cfg(**view):
    return view_config(port=8600, source={"kind": "runtime", "endpoint": "opc.tcp://127.0.0.1:48401/x",
                                          "user": "operator", "password_env": "X"}, **view)


@pytest.mark.parametrize("change, message", [
    (lambda c: c["view"].update(users=[]), "view.writes = true needs at least one [[view.users]]"),
    (lambda c: c["view"].update(host="0.0.0.0"), "is not loopback"),
    (lambda c: c["view"].update(port=0), "view.port: must be an integer in [1, 65535]"),
    (lambda c: c["source"].update(kind="twin"), "needs a [source] of kind \"runtime\""),
    (lambda c: c["source"].pop("user"), "source: a password without a user"),
    (lambda c: (c["source"].pop("user"), c["source"].pop("password_env")), "view.writes = true needs source.user"),
    (lambda c: c["source"].update(endpoint="opc.tcp://10.0.0.1:4840/x"), "not loopback"),
    (lambda c: c.update(replay={"history": "h.csv"}), "exactly one of [source] (live) or [replay]"),
    (lambda c: c["view"]["users"][0].pop("password_env"), "exactly one of password_env or password_file"),
    (lambda c: c["view"].update(heatmap_scans=1), "view.heatmap_scans: must be an integer in [2, 5000]"),
    (lambda c: c["view"].update(colour="red"), "view.colour: unknown key (allowed in [view]: host"),
])
def test_bad_view_configurations_are_one_line_naming_the_key(change, message):
    cfg = _cfg()
    change(cfg)
    with pytest.raises((ConfigError, ValueError)) as err:
        load_view_config(cfg)
    assert message in str(err.value) and "\n" not in str(err.value)


def test_every_view_example_validates_and_replay_turns_writes_off():
    live = load_view_config(ROOT / "examples/view_cd_64.toml")
    assert live.view.writes and live.view.host == "127.0.0.1" and live.source.kind == "runtime"
    assert load_view_config(ROOT / "examples/view_twin_cd_64.toml").source.kind == "twin"
    rep = load_view_config(ROOT / "examples/view_cd_64.toml", replay="some/history.csv")
    assert rep.source is None and rep.replay.history == "some/history.csv" and not rep.view.writes


def test_a_view_with_writes_and_no_password_does_not_start(tmp_path, monkeypatch):
    monkeypatch.delenv(VIEW_ENV, raising=False)
    monkeypatch.setenv("X", "runtime-secret")
    with pytest.raises(SecretError, match=VIEW_ENV):
        ViewServer(_cfg(), base_dir=tmp_path)
    monkeypatch.setenv(VIEW_ENV, VIEW_PASSWORD)
    monkeypatch.delenv("X")
    with pytest.raises(SecretError, match="environment variable X"):
        ViewServer(_cfg(), base_dir=tmp_path)
    monkeypatch.setenv("X", "runtime-secret")
    (tmp_path / "pw.txt").write_text("")
    cfg = _cfg()
    cfg["view"]["users"] = [{"name": "a", "password_file": "pw.txt"}]
    with pytest.raises(SecretError, match="is empty"):
        ViewServer(cfg, base_dir=tmp_path)
    (tmp_path / "pw.txt").write_text("from-a-file\n")
    v = ViewServer(cfg, base_dir=tmp_path)
    assert v.writes and v.sessions.login("a", "from-a-file") is not None


# --------------------------------------------------------------------------- logins and origins
def test_sessions_log_in_expire_and_lock_out_a_guesser(monkeypatch):
    clock = [1000.0]
    monkeypatch.setattr("papercd.view.auth.time.monotonic", lambda: clock[0])
    s = Sessions([Credentials("ann", "right")], idle_s=60, max_failures=3, lockout_s=30)
    assert s.login("ann", "wrong") is None and s.login("bob", "right") is None
    sid, sess = s.login("ann", "right")
    assert s.get(sid) is sess and s.csrf_ok(sess, sess.csrf) and not s.csrf_ok(sess, "x") and not s.csrf_ok(sess, None)
    clock[0] += 59
    assert s.get(sid) is sess  # a request refreshes the idle time
    clock[0] += 61
    assert s.get(sid) is None and s.get("made-up") is None
    for _ in range(3):
        assert s.login("ann", "guess") is None
    assert s.login("ann", "right") is None  # locked out, even with the right password
    clock[0] += 31
    assert s.login("ann", "right") is not None
    assert s.rejected == 6


def test_hosts_and_origins():
    h = allowed_hosts("127.0.0.1", 8600, [])
    assert {"127.0.0.1:8600", "localhost:8600", "[::1]:8600"} <= h and "evil.example:8600" not in h
    assert allowed_hosts("127.0.0.1", 8600, ["view.mill", "a:1"]) >= {"view.mill:8600", "a:1"}
    assert origin_ok({"origin": "http://127.0.0.1:8600"}, h)
    assert not origin_ok({"origin": "http://127.0.0.1:8601"}, h)  # another port of the same site
    assert not origin_ok({"origin": "null"}, h)
    assert not origin_ok({"sec-fetch-site": "same-site"}, h) and origin_ok({"sec-fetch-site": "same-origin"}, h)
    assert origin_ok({}, h)  # no browser: the session and the CSRF token decide


# --------------------------------------------------------------------------- replays
def _cd_loop(tmp_path, history: Path):
    from papercd.runtime.config import load_run_config
    from papercd.runtime.runtime import build_loop
    from runtime_support import run_config

    rc = run_config("opc.tcp://127.0.0.1:4840/x", "cd", tmp=tmp_path)
    loop = build_loop(load_run_config(rc))
    loop.history = History(history, "cd", flush_every=5, fsync=False)
    return loop, rc


def _no_none(d):
    """A configuration dict as TOML can hold it (TOML has no null: a missing key is the default)."""
    return {k: _no_none(v) if isinstance(v, dict) else v for k, v in d.items() if v is not None}


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_replay_of_a_runtime_history_gives_back_its_rows(tmp_path, fmt):
    hist = tmp_path / f"history.{fmt}"
    loop, rc = _cd_loop(tmp_path, hist)
    rng = np.random.default_rng(3)
    scans = 1.0 + 0.1 * rng.standard_normal((12, 64))
    scans[7, 5:9] = np.nan
    for k, s in enumerate(scans):
        loop.step(Sample(k, s, t=20.0 * k))
        if k == 5:
            loop.command("mode", "manual", user="ann")
    loop.history.flush()
    run_file = tmp_path / "run.toml"
    run_file.write_text(dump_toml(_no_none(rc)))
    r = load_replay(hist, run_config=run_file, heatmap_scans=4, variance_window=3)
    assert r.kind == "cd" and list(r.seq) == list(range(12)) and r.limits["max_diff2"] == 4.0
    assert r.mode[5] == "auto" and r.mode[6] == "manual"
    head, arrays = unpack(r.body(9, with_trend=True))
    assert head["state"]["mode"] == "manual" and head["heat_seq"] == [6, 7, 8, 9] and len(head["trend"]) == 12
    from papercd.runtime import load_history

    df = load_history(hist)
    np.testing.assert_array_equal(arrays["cd"], np.asarray(df["cd"][9], dtype=np.float32))
    np.testing.assert_array_equal(arrays["u"], np.asarray(df["u"][9], dtype=np.float32))
    assert head["trend"][9]["two_sigma"] == pytest.approx(two_sigma(df["cd"][9]), rel=1e-12)
    v = variance_partition(np.vstack(df["scan"][7:10]))
    assert head["trend"][9]["var_md"] == pytest.approx(v["md"], rel=1e-12)
    # the NaN bins of scan 7 held the loop (out of specification), and it recovered to manual; the page gets
    # those bins marked (its profile holds them)
    assert (r.mode[7], r.status[7], r.faults[7]) == ("hold", "out_of_specification", "nan") and r.mode[8] == "manual"
    assert list(np.flatnonzero(unpack(r.body(7))[1]["nan"])) == [5, 6, 7, 8] and not arrays["nan"].any()
    # the event history is the audit log that the run configuration names
    events = [(e["event"], e.get("fault"), e.get("user")) for e in head["events"]]
    assert ("mode", None, "ann") in events and ("fault", "nan", None) in events


def test_replay_of_a_papercd_cd_output_folder(tmp_path):
    from papercd.app.cd import run_cd_config

    cfg = {"machine": {"n_zones": 8, "n_bins": 40, "zone_width_mm": 70.0}, "run": {"dt": 0.5, "n_scans": 10},
           "control": {"kind": "pi", "start_scan": 3}, "limits": {"u_min": -1.0, "u_max": 1.0}}
    out = tmp_path / "cd"  # (a PI loop: what is read back does not depend on the kind, whose design takes CPU)
    run_cd_config(cfg, out)
    r = load_replay(out, heatmap_scans=5)
    import pandas as pd

    prof = pd.read_parquet(out / "profiles.parquet")
    closed = prof[prof["run"] == "closed"]
    head, arrays = unpack(r.body(6))
    np.testing.assert_array_equal(arrays["cd"], closed[closed["scan"] == 6]["cd"].to_numpy(dtype=np.float32))
    act = pd.read_parquet(out / "actuators.parquet")
    np.testing.assert_array_equal(arrays["u"], act[act["scan"] == 6]["u"].to_numpy(dtype=np.float32))
    assert r.mode[:4] == ["open", "open", "open", "auto"] and r.limits["u_max"] == 1.0
    assert head["heat_seq"] == [2, 3, 4, 5, 6] and arrays["heat"].shape == (5, 40)
    with pytest.raises(ValueError, match="does not exist"):
        load_replay(tmp_path / "nothing")


# --------------------------------------------------------------------------- the HTTP server, over a socket
class _Served:
    def __init__(self, view: ViewServer) -> None:
        self.view = view
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)

    def __enter__(self):
        self.thread.start()
        asyncio.run_coroutine_threadsafe(self.view.start(), self.loop).result(30)
        return self

    def __exit__(self, *exc):
        asyncio.run_coroutine_threadsafe(self.view.stop(), self.loop).result(30)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(10)

    def request(self, method, path, body=None, headers=None):
        c = http.client.HTTPConnection("127.0.0.1", self.view.config.view.port, timeout=30)
        c.request(method, path, body=body, headers=headers or {})
        r = c.getresponse()
        data = r.read()
        c.close()
        return r, data


def test_replay_server_headers_hosts_and_refused_writes(tmp_path):
    hist = tmp_path / "history.csv"
    loop, _ = _cd_loop(tmp_path, hist)
    for k in range(6):
        loop.step(Sample(k, np.linspace(0, 1, 64) + k, t=20.0 * k))
    loop.history.flush()
    port = free_port()
    with _Served(ViewServer(view_config(port=port, writes=False, replay={"history": str(hist)}))) as s:
        r, body = s.request("GET", "/")
        assert r.status == 200 and b"/static/plotly.min.js" in body
        csp = r.getheader("Content-Security-Policy")
        assert "default-src 'none'" in csp and "connect-src 'self'" in csp and "frame-ancestors 'none'" in csp
        r, js = s.request("GET", "/static/plotly.min.js")
        assert r.status == 200 and len(js) > 1_000_000 and b"plotly" in js[:2000].lower()
        r, _ = s.request("GET", "/static/../server.py")
        assert r.status == 404
        r, body = s.request("GET", "/api/replay?index=4&trend=1")
        head, arrays = unpack(body)
        assert head["state"]["seq"] == 4 and len(head["trend"]) == 6 and r.getheader("Cache-Control") == "no-store"
        from papercd.runtime import load_history

        np.testing.assert_array_equal(arrays["cd"], np.asarray(load_history(hist)["cd"][4], dtype=np.float32))
        # a page of another host name (DNS rebinding) gets nothing
        r, _ = s.request("GET", "/api/replay", headers={"Host": f"attacker.example:{port}"})
        assert r.status == 403
        # a replay takes no operator actions, with or without a session
        r, _ = s.request("POST", "/api/command", json.dumps({"action": "mode", "value": "manual"}),
                         {"Content-Type": "application/json"})
        assert r.status == 401
        r, _ = s.request("POST", "/api/login", json.dumps({"user": "a", "password": "b"}),
                         {"Content-Type": "application/json", "Origin": f"http://127.0.0.1:{port}"})
        assert r.status == 403
        r, _ = s.request("GET", "/api/live")
        assert r.status == 404


# --------------------------------------------------------------------------- the command
def _env(**extra) -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT / "src"), **extra)


def test_view_command_refuses_without_password_and_serves_a_replay(tmp_path):
    cfg = tmp_path / "view.toml"
    port = free_port()
    cfg.write_text(dump_toml(_cfg() | {"view": {**_cfg()["view"], "port": port}}))
    env = _env()
    env.pop(VIEW_ENV, None)
    # the refusals in-process (the command's own Typer app; the process boundary is tested by the served replay)
    from typer.testing import CliRunner

    from papercd.cli import app

    bad = CliRunner().invoke(app, ["view", str(cfg)], env={VIEW_ENV: None})
    assert bad.exit_code == 2 and VIEW_ENV in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    missing = CliRunner().invoke(app, ["view", str(cfg), "--replay", str(tmp_path / "none.csv")])
    assert missing.exit_code == 2 and "does not exist" in missing.output
    assert len(missing.output.strip().splitlines()) == 1
    hist = tmp_path / "history.csv"
    loop, _ = _cd_loop(tmp_path, hist)
    for k in range(3):
        loop.step(Sample(k, np.full(64, 1.0 + k), t=20.0 * k))
    loop.history.flush()
    p = subprocess.Popen([sys.executable, "-m", "papercd.cli", "view", str(cfg), "--replay", str(hist)], env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        line = p.stdout.readline()
        assert f"on http://127.0.0.1:{port}/" in line and "operator actions off" in line, line
        c = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
        c.request("GET", "/api/info")
        info = json.loads(c.getresponse().read())
        assert info == {"title": "replay of history.csv", "source": "replay", "writes": False, "kind": "cd"}
    finally:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
    assert p.returncode == 0
