"""The runtime's loop logic without the network: modes, latching, commands, NaN tolerance, checkpoints, history."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from papercd.runtime.codec import (RecordFile, atomic_write_text, decode_state, dumps_state, encode_state,
                                  loads_state, read_record)
from papercd.runtime.config import load_run_config
from papercd.runtime.history import History, load_history, to_cd_result, to_sim_result
from papercd.runtime.loop import CheckpointError, Sample
from papercd.runtime.runtime import build_loop
from runtime_support import PASSWORD, PASSWORD_ENV, run_config


# --------------------------------------------------------------------------- codec
def test_codec_round_trips_every_bit():
    rng = np.random.default_rng(7)
    rng.standard_normal(3)
    state = {"f": [math.nan, math.inf, -math.inf, -0.0, 5e-324, 0.1 + 0.2], "np": np.float64(1 / 3),
             "a": rng.standard_normal((3, 4)), "i": np.arange(5, dtype=np.int64), "b": np.array([True, False]),
             "c": np.array([1 + 2j, math.nan]), "t": (1, "x", None), "__odd__": {"n": np.int64(2 ** 62)},
             "rng": rng.bit_generator.state, "empty": np.zeros((0, 3))}
    text = dumps_state(state)
    json.loads(text)  # strict JSON: no NaN or Infinity literals
    assert "NaN" not in text and "Infinity" not in text
    back = loads_state(text)
    for k in ("a", "i", "b", "c", "empty"):
        assert back[k].dtype == state[k].dtype and back[k].shape == state[k].shape
        assert back[k].tobytes() == state[k].tobytes()
    assert [x.hex() for x in back["f"]] == [x.hex() for x in state["f"]]
    assert back["t"] == (1, "x", None) and back["__odd__"]["n"] == 2 ** 62 and type(back["np"]) is np.float64
    r2 = np.random.default_rng()
    r2.bit_generator.state = back["rng"]
    np.testing.assert_array_equal(r2.standard_normal(4), rng.standard_normal(4))
    with pytest.raises(TypeError, match="cannot encode a set"):
        encode_state({"s": {1, 2}})
    with pytest.raises(TypeError, match="keys must be strings"):
        encode_state({1: 2})
    assert decode_state(encode_state([np.float64(2.5)]))[0] == 2.5


def test_atomic_write_replaces_whole_or_leaves_the_old_file(tmp_path):
    p = tmp_path / "sub" / "state.json"
    atomic_write_text(p, "old")
    atomic_write_text(p, "new", fsync=False)
    assert p.read_text() == "new"
    with pytest.raises(TypeError):
        atomic_write_text(p, 12345)  # the write fails half-way: the old file stays, no temporary remains
    assert p.read_text() == "new"
    assert sorted(x.name for x in p.parent.iterdir()) == ["state.json"]


def test_record_file_gives_the_newest_whole_record_or_none(tmp_path):
    p = tmp_path / "j" / "rec"
    assert read_record(p) is None
    f = RecordFile(p)
    f.write(b"first record, the longer one")
    f.write(b"second", fsync=True)  # in place over a longer one: the length in front bounds it
    assert read_record(p) == b"second"
    f.close()
    data = bytearray(p.read_bytes())
    data[-1] ^= 1  # the old record's tail, beyond the new one: not read
    p.write_bytes(bytes(data))
    assert read_record(p) == b"second"
    data[22] ^= 1  # a torn write: old and new bytes mixed in the record (its payload starts at byte 20)
    p.write_bytes(bytes(data))
    assert read_record(p) is None
    p.write_bytes(bytes(data[:10]))
    assert read_record(p) is None


# --------------------------------------------------------------------------- loop logic
def _loop(tmp_path, kind="loop", **runtime):
    cfg = load_run_config(run_config("opc.tcp://127.0.0.1:4840/x", kind, tmp=tmp_path, runtime=runtime))
    return build_loop(cfg)


def _y(k):
    return np.array([0.5 + 0.01 * math.sin(k)])


def test_latched_hold_and_operator_commands(tmp_path):
    loop = _loop(tmp_path, auto_recover=False)
    for k in range(20):
        loop.step(Sample(k, _y(k)))
    u_held = loop.u.copy()
    loop.step(Sample(20, _y(20), good=False))
    assert loop.mode.value == "hold" and loop.status.value == "failure"
    with pytest.raises(ValueError, match="holds for bad_quality"):
        loop.command("mode", "auto", user="op")
    loop.step(Sample(21, _y(21)))  # the fault cleared, but the hold is latched
    assert loop.mode.value == "hold" and set(loop.faults) == {"latched"}
    np.testing.assert_array_equal(loop.u, u_held)
    loop.command("release_hold", user="op")
    u = loop.step(Sample(22, _y(22)))
    assert loop.mode.value == "auto" and not loop.faults
    np.testing.assert_array_equal(u, u_held)  # back bumplessly: the held output first
    with pytest.raises(ValueError, match="not in hold"):
        loop.command("release_hold", user="op")
    with pytest.raises(ValueError, match="allowed: mode, release_hold"):
        loop.command("reboot", user="op")
    with pytest.raises(ValueError, match="finite"):
        loop.command("setpoint", math.nan, user="op")
    with pytest.raises(TypeError, match="unexpected keyword|unknown"):
        loop.command("params", {"kd": 1.0}, user="op")
    events = [e["event"] for e in loop.audit.events]
    assert events.count("mode") == 2 and "release_hold" in events
    assert [json.loads(x)["event"] for x in (tmp_path / "audit.jsonl").read_text().splitlines()] == events


def test_setpoint_ramp_and_manual_output(tmp_path):
    loop = _loop(tmp_path, setpoint_rate=0.5)
    for k in range(5):
        loop.step(Sample(k, _y(k)))
    loop.command("setpoint", 2.0, user="op")
    rs = []
    for k in range(5, 30):
        loop.step(Sample(k, _y(k)))
        rs.append(loop.r)
    np.testing.assert_allclose(np.diff(rs[:19]), 0.05)  # 0.5 per second at ts = 0.1 s
    assert rs[-1] == 2.0
    loop.command("mode", "manual", user="op")
    loop.command("manual_output", 0.75, user="op")
    assert loop.step(Sample(30, _y(30)))[0] == 0.75


def test_cd_tolerates_a_few_nan_bins_and_holds_on_more(tmp_path):
    loop = _loop(tmp_path, "cd", max_nan_fraction=0.1)
    rng = np.random.default_rng(1)
    for k in range(6):
        loop.step(Sample(k, 66 + 0.3 * rng.standard_normal(64)))
    prof = 66 + 0.3 * rng.standard_normal(64)
    prof[:4] = np.nan  # 6 %: tolerated, those bins held by the separator's filter
    u = loop.step(Sample(6, prof))
    assert loop.mode.value == "auto" and np.all(np.isfinite(u))
    # no zone lost its measurement, then or later (one NaN bin used to make every zone's NaN for good)
    u_clean = loop.step(Sample(7, 66 + 0.3 * rng.standard_normal(64)))
    assert int(loop.nan_count.sum()) == 0 and not any(e["event"] == "nan_hold" for e in loop.audit.events)
    assert np.all(np.isfinite(u_clean)) and np.isfinite(loop.separator._filtered).all()
    prof[:16] = np.nan  # 25 %
    u2 = loop.step(Sample(8, prof))
    assert loop.mode.value == "hold" and loop.status.value == "out_of_specification"
    np.testing.assert_array_equal(u2, u_clean)


def test_checkpoint_restores_exactly_and_refuses_another_config(tmp_path):
    a = _loop(tmp_path)
    for k in range(30):
        a.step(Sample(k, _y(k)))
    b = _loop(tmp_path)
    assert b.restore_checkpoint()
    for k in range(30, 60):
        np.testing.assert_array_equal(a.step(Sample(k, _y(k))), b.step(Sample(k, _y(k))))
    cfg = run_config("opc.tcp://127.0.0.1:4840/x", tmp=tmp_path)
    cfg["controller"]["kp"] = 0.2
    other = build_loop(load_run_config(cfg))
    with pytest.raises(CheckpointError, match="another runtime configuration"):
        other.restore_checkpoint()


@pytest.mark.parametrize("kind", ["loop", "cd"])
def test_killed_before_its_checkpoints_landed_the_journal_replays_exactly(tmp_path, monkeypatch, kind):
    """An interval's checkpoint is written after its command, in a thread; a kill before it lands loses nothing.

    ``a`` runs as the runtime does (step, command out, checkpoint queued without waiting) while its
    checkpoint thread is held up from interval 20 on (a slow disk), and is "killed" after the
    command of interval 24: the disk holds the checkpoint of 19 and the journal of samples 20 to 24.
    ``b``, restored from those two files, replays the five intervals and continues bit for bit;
    ``c``, given the checkpoint alone, does not (the journal is what makes the restart exact).
    """
    import shutil
    import threading

    import papercd.runtime.loop as loop_mod

    rng = np.random.default_rng(4)
    meas = (lambda k: _y(k)) if kind == "loop" else (lambda k: 66 + 0.3 * rng.standard_normal(64))
    samples = [Sample(k, meas(k)) for k in range(45)]
    a = _loop(tmp_path / "a", kind)
    for s in samples[:20]:
        a.step(s)
        a.save_checkpoint(wait=s.seq == 19)  # the checkpoint of 19 in place
    gate = threading.Event()
    write = loop_mod.atomic_write_text
    monkeypatch.setattr(loop_mod, "atomic_write_text", lambda *x, **k: (gate.wait(30), write(*x, **k)))
    for s in samples[20:25]:
        a.step(s)
        a.save_checkpoint(wait=False)
    copies = {}
    for name, files in (("b", ("state.json", "state.json.journal")), ("c", ("state.json",))):
        (tmp_path / name).mkdir()
        for f in files:
            shutil.copy(tmp_path / "a" / f, tmp_path / name / f)
        copies[name] = _loop(tmp_path / name, kind)
    gate.set()
    b, c = copies["b"], copies["c"]
    assert b.restore_checkpoint() and c.restore_checkpoint()
    assert b.last_seq == 24 and c.last_seq == 19
    np.testing.assert_array_equal(b.pending["u"], a.pending["u"])
    restored = [e for e in b.audit.events if e["event"] == "restored"]
    assert restored[-1]["replayed"] == [20, 21, 22, 23, 24]
    ua = []
    for s in samples[25:]:
        ua.append(a.step(s))
        a.save_checkpoint(wait=False)
        np.testing.assert_array_equal(b.step(s), ua[-1])
    uc = [c.step(s) for s in samples[25:]]  # samples 20 to 24 missed: another trajectory
    assert np.max(np.abs(np.array(uc) - np.array(ua))) > 1e-9
    a.close()  # the held-up thread wrote the newest state: a restart from it needs no journal
    d = _loop(tmp_path / "a", kind)
    assert d.restore_checkpoint() and d.last_seq == 44
    assert [e for e in d.audit.events if e["event"] == "restored"][-1]["replayed"] == []


# --------------------------------------------------------------------------- history replay
def test_histories_replay_into_papercd_plots(tmp_path):
    from papercd.sim import cd_plots as fig

    loop = _loop(tmp_path, "cd")
    hist = History(tmp_path / "cd.parquet", "cd", flush_every=4)
    rng = np.random.default_rng(2)
    for k in range(10):
        s = Sample(k, 66 + 0.3 * rng.standard_normal(64), t=20.0 * (k + 1))
        loop.step(s)
        hist.append(loop, s)
    hist.flush()
    df = load_history(tmp_path / "cd.parquet")
    assert len(df) == 10 and len(list((tmp_path / "cd.parquet").glob("part-*.parquet"))) == 3
    res = to_cd_result(df, scan_time=20.0, bin_width_mm=10.75, zone_spacing_mm=70.0)
    assert res.scan.shape == (10, 64) and res.u.shape == (10, 16)
    f = fig.plot_profile_heatmaps(res, res)
    assert len(f.axes) >= 2
    fig.close(f)
    lp = _loop(tmp_path)
    lh = History(tmp_path / "loop.csv", "loop", flush_every=3)
    for k in range(20):
        s = Sample(k, _y(k), t=0.1 * k)
        lp.step(s)
        lh.append(lp, s)
    lh.flush()
    sim = to_sim_result(load_history(tmp_path / "loop.csv"), 0.1)
    assert sim.y.shape == (20,) and np.isfinite(np.asarray(sim.metrics()["iae"])).all()
    assert len(sim.plot().axes) >= 2
