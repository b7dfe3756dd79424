"""Sweeps: the dataset, its resumption, the local pool and a real Dask cluster agreeing run for run."""

from __future__ import annotations

import copy
import json
import shutil

import numpy as np
import pandas as pd
import pytest

import papercd as pc
from papercd.app.config import ConfigError, build_simulation, metrics_kwargs
from papercd.sim.metrics import METRIC_NAMES
from papercd.app.sweep import load_sweep, run_sweep, sweep_runs

BASE = {
    "simulation": {"t_end": 24.0, "dt": 0.05},
    "plant": {"gain": 1.14, "time_constant": 2.43, "delay": 8.0},
    "controller": {"kind": "mpadrc", "ts": 0.05, "b0": 0.9382716049382716, "wc": 0.3, "wo": 1.0, "pm": 4.0,
                   "tf": 8.0, "model": {"gain": 1.14, "time_constant": 2.43, "delay": 8.0}},
    "disturbance": [{"type": "step", "time": 12.0, "size": -0.5}],
    "metrics": {"windows": [[0.0, 12.0], [12.0, 24.0]], "names": ["tracking", "disturbance"]},
}


def _config(runs: int = 23, chunk: int = 5, **params) -> dict:
    cfg = copy.deepcopy(BASE)
    cfg["sweep"] = {"mode": "random", "runs": runs, "seed": 7, "chunk_size": chunk,
                    "params": params or {"plant.gain": {"low": 0.9, "high": 1.4},
                                         "plant.delay": {"low": 6.4, "high": 9.6},
                                         "speed": {"low": 0.9, "high": 1.1},
                                         "controller.wc": {"low": 0.2, "high": 0.4, "log": True},
                                         "disturbance.0.size": {"values": [-1.0, -0.5, 0.25]}}}
    return cfg


def _single_run(cfg: dict, values: dict, i: int) -> dict:
    """Run ``i`` simulated on its own from scalar configuration values (the independent reference)."""
    one = copy.deepcopy({k: v for k, v in cfg.items() if k != "sweep"})
    speed = None
    for path, v in values.items():
        if path == "speed":
            speed = float(v[i])
            continue
        node = one
        parts = path.split(".")
        for p in parts[:-1]:
            node = node[int(p)] if isinstance(node, list) else node[p]
        node[parts[-1]] = float(v[i])
    sim = build_simulation(one)
    if speed is not None:
        sim["speed"] = speed  # the engine's own constant-speed handling
    res = pc.simulate(sim.pop("plant"), sim.pop("controller"), backend="numpy", **sim)
    m = res.metrics(**metrics_kwargs(one))
    out = {f"{row['window']}.{k}": row[k] for _, row in m.iterrows() for k in (*METRIC_NAMES, "unstable")}
    out["unstable"] = bool(res.unstable[0])
    return out


def _chunks(out) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(out.glob("chunk-*.parquet"))}


def _assert_frames_equal(a: pd.DataFrame, b: pd.DataFrame) -> None:
    assert list(a.columns) == list(b.columns)
    assert len(a) == len(b)
    pd.testing.assert_frame_equal(a.reset_index(drop=True), b.reset_index(drop=True), check_exact=True)


@pytest.fixture(scope="module")
def pool_sweep(tmp_path_factory):
    """One sweep (14 runs, chunks of 4, the last of 2) computed on a local pool of two workers, shared by the tests
    below (each pool worker costs about 1.5 s of CPU to start)."""
    cfg = _config(runs=14, chunk=4)
    out = tmp_path_factory.mktemp("pool") / "s"
    run_sweep(cfg, out, workers=2, progress=False)
    return cfg, load_sweep(out), out


def test_rows_match_single_runs(pool_sweep):
    cfg, df, out = pool_sweep
    names, values = sweep_runs(cfg)
    assert list(df["run_id"]) == list(range(14))
    assert len(list(out.glob("chunk-*.parquet"))) == 4  # ceil(14 / 4)
    for p in names:
        assert np.array_equal(df[p].to_numpy(), values[p])
    # every run agrees with the same run simulated alone, with the speed given to the engine
    for i in (0, 7, 13):
        ref = _single_run(cfg, values, i)
        row = df.iloc[i]
        for col, v in ref.items():
            if isinstance(v, (bool, np.bool_)):
                assert bool(row[col]) == bool(v), col
            elif np.isnan(v):
                assert np.isnan(row[col]), col
            else:
                assert abs(row[col] - v) <= 1e-9 * max(1.0, abs(v)), (col, row[col], v)


def test_local_pool_equals_dask_local_cluster(tmp_path, pool_sweep):
    from distributed import LocalCluster

    cfg, pool, _ = pool_sweep
    # worker processes, as on a real cluster (Dask's nanny gives them single-threaded BLAS, like the pool)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        run_sweep(cfg, tmp_path / "dask", scheduler=cluster.scheduler_address, progress=False)
    _assert_frames_equal(pool, load_sweep(tmp_path / "dask"))


def test_resume_after_interruption(tmp_path, pool_sweep):
    cfg, full, _ = pool_sweep
    part = tmp_path / "part"
    run_sweep(cfg, part, workers=1, progress=False, max_chunks=2)  # "killed" after 2 chunks
    assert len(load_sweep(part, allow_incomplete=True)) == 8  # an incomplete sweep is read only on request
    (part / ".chunk-000003.12345.tmp").write_bytes(b"half a file from a killed worker")
    # a lost chunk file is recomputed too; nothing is duplicated
    (part / "chunk-000001.parquet").unlink()
    run_sweep(cfg, part, workers=1, progress=False)  # one pool worker (~1.5 s of CPU to start) is enough
    assert not list(part.glob(".chunk-*.tmp"))
    again = load_sweep(part)
    assert again["run_id"].is_unique
    _assert_frames_equal(full, again)


def test_other_config_into_same_dir_is_refused(tmp_path, pool_sweep):
    cfg, _, done = pool_sweep
    shutil.copytree(done, tmp_path / "s")  # a folder holding a sweep's chunks (a bare manifest refuses nothing)
    other = copy.deepcopy(cfg)
    other["sweep"]["seed"] = 8
    with pytest.raises(ValueError, match="different sweep"):
        run_sweep(other, tmp_path / "s", workers=1, progress=False)
    with pytest.raises(ValueError, match="different sweep"):
        run_sweep(cfg, tmp_path / "s", workers=1, progress=False, chunk_size=3)
    manifest = json.loads((tmp_path / "s" / "_manifest.json").read_text())
    assert manifest["runs"] == 14 and manifest["chunks"] == 4
    assert _chunks(tmp_path / "s") == _chunks(done)  # neither refused call changed a chunk


def test_grid_enumerates_combinations_through_a_cli_style_call(tmp_path):
    from papercd.app.config import dump_toml

    cfg = copy.deepcopy(BASE)
    cfg["sweep"] = {"mode": "grid", "chunk_size": 4,
                    "params": {"plant": {"gain": [1.0, 1.2]}, "controller.wc": {"low": 0.2, "high": 0.4, "num": 3}}}
    names, values = sweep_runs(cfg)
    assert names == ["plant.gain", "controller.wc"]
    assert values["plant.gain"].tolist() == [1.0] * 3 + [1.2] * 3
    assert np.allclose(values["controller.wc"], [0.2, 0.3, 0.4] * 2)
    # the way the command line calls it: the TOML path, out= and dask="local" (a LocalCluster of its own)
    path = tmp_path / "sweep.toml"
    path.write_text(dump_toml(cfg))
    out = run_sweep(path, out=tmp_path / "g", dask="local", workers=1, progress=False)
    assert out == tmp_path / "g"
    df = load_sweep(out)
    assert len(df) == 6 and df["run_id"].tolist() == list(range(6))
    assert df["plant.gain"].tolist() == values["plant.gain"].tolist()
    # higher plant gain with the same controller gives a larger initial response: IAE of tracking differs
    assert df["tracking.iae"].nunique() == 6


@pytest.mark.parametrize("sweep, match", [
    ({"mode": "lhs", "params": {"plant.gain": [1.0]}}, "sweep.mode"),
    ({"mode": "random", "params": {"plant.gain": {"low": 1.0, "high": 2.0}}}, "sweep.runs"),
    ({"mode": "grid", "params": {}}, "sweep.params"),
    ({"mode": "grid", "params": {"plant.gain": {"low": 1.0}}}, "sweep.params.plant.gain"),
    ({"mode": "random", "runs": 3, "params": {"plant.gain": {"low": 2.0, "high": 1.0}}}, "low < high"),
    ({"mode": "grid", "repeat": 2, "params": {"plant.gain": [1.0]}}, "unknown key"),
    ({"mode": "grid", "params": {"simulation.dt": [0.05, 0.1]}}, "simulation.dt"),
    ({"mode": "grid", "params": {"speed": [1.0, -1.0]}}, "speed"),
])
def test_bad_sweep_tables(tmp_path, sweep, match):
    cfg = copy.deepcopy(BASE)
    cfg["sweep"] = sweep
    with pytest.raises((ConfigError, ValueError), match=match):
        run_sweep(cfg, tmp_path / "x", workers=1, progress=False)
    assert not (tmp_path / "x" / "_manifest.json").exists()


def test_bad_arguments(tmp_path):
    cfg = _config(runs=2, chunk=1)
    with pytest.raises(ValueError, match="exclusive"):
        run_sweep(cfg, tmp_path / "a", scheduler="tcp://127.0.0.1:1", dask_local=True)
    with pytest.raises(ValueError, match="workers"):
        run_sweep(cfg, tmp_path / "a", workers=0)
    with pytest.raises(ValueError, match="tcp://HOST:PORT"):
        run_sweep(cfg, tmp_path / "a", scheduler="127.0.0.1:8786")
    with pytest.raises(TypeError):
        run_sweep(cfg, tmp_path / "a", chunks=3)  # unknown keyword
