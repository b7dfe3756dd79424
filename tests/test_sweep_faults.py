"""Sweeps under faults: nothing destroyed before validation, every chunk verified on resume, one writer
per folder, no orphaned workers; each damaged dataset is repaired to the uninterrupted one bit for bit."""

from __future__ import annotations

import copy
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

import papercd
from papercd.app.config import ConfigError, dump_toml
from papercd.app.sweep import load_sweep, run_sweep
from papercd.cli import app

BASE = {
    "simulation": {"t_end": 24.0, "dt": 0.05},
    "plant": {"gain": 1.14, "time_constant": 2.43, "delay": 8.0},
    "controller": {"kind": "mpadrc", "ts": 0.05, "b0": 0.9382716049382716, "wc": 0.3, "wo": 1.0, "pm": 4.0,
                   "tf": 8.0, "model": {"gain": 1.14, "time_constant": 2.43, "delay": 8.0}},
    "disturbance": [{"type": "step", "time": 12.0, "size": -0.5}],
    "metrics": {"windows": [[0.0, 12.0], [12.0, 24.0]], "names": ["tracking", "disturbance"]},
}


def _config(runs: int = 200, chunk: int = 4, **params) -> dict:
    cfg = copy.deepcopy(BASE)
    cfg["sweep"] = {"mode": "random", "runs": runs, "seed": 3, "chunk_size": chunk,
                    "params": params or {"plant.gain": {"low": 0.9, "high": 1.4},
                                         "plant.delay": {"low": 6.4, "high": 9.6},
                                         "speed": {"low": 0.9, "high": 1.1}}}
    return cfg


def _write(path: Path, cfg: dict) -> Path:
    path.write_text(dump_toml(cfg))
    return path


def _one_line(text: str) -> str:
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert len(lines) == 1, lines
    return lines[0]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted sweep (200 runs, chunks of 4: 50 chunks, enough for the sweeps below to be interrupted),
    shared by the damaged, finished and interrupted sweeps."""
    out = tmp_path_factory.mktemp("ref") / "s"
    # one pool worker: each costs ~1.5 s of CPU to start, and the datasets are the same for any number (the
    # interrupted sweeps below run on two, and the datasets must be equal bit for bit)
    run_sweep(_config(), out, workers=1, progress=False)
    return load_sweep(out), out


def _chunks(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(out.glob("chunk-*.parquet"))}


# ------------------------------------------------------------------ validation before any file
def test_overwrite_with_a_bad_config_touches_nothing(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("precious")
    bad = _config(runs=18)
    bad["controller"]["wo"] = -1.0  # rejected by the constructor, not by the schema
    res = CliRunner().invoke(app, ["sweep", str(_write(tmp_path / "bad.toml", bad)), "--out", str(out),
                                   "--overwrite"])
    assert res.exit_code == 2
    assert "controller.wo" in _one_line(res.stderr)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    assert (out / "notes.txt").read_text() == "precious"


@pytest.mark.parametrize("param, values", [("controller.wo", [1.0, -1.0]), ("controller.b0", [0.9, -0.5]),
                                           ("controller.wc", [0.3, 0.0])])
def test_a_run_value_the_constructor_rejects_is_one_config_error_and_leaves_no_manifest(tmp_path, param, values):
    # was: BrokenProcessPool (the worker's ConfigError could not be unpickled) and a _manifest.json
    # that then refused the corrected configuration
    cfg = _config(runs=6, chunk=2, **{param: {"values": values}})
    with pytest.raises(ConfigError, match=param.replace(".", r"\.")) as info:
        run_sweep(cfg, tmp_path / "s", workers=2, progress=False)
    assert "\n" not in str(info.value)
    assert not (tmp_path / "s").exists()
    # the corrected sweep is accepted into the same folder (max_chunks=0: the folder is set up, nothing run)
    good = _config(runs=6, chunk=2, **{param: {"values": [values[0], values[0] * 1.1]}})
    run_sweep(good, tmp_path / "s", workers=1, progress=False, max_chunks=0)
    assert (tmp_path / "s" / "_manifest.json").exists()


def test_the_dask_path_gives_the_same_error_before_connecting(tmp_path):
    # the checks run in the calling process, before any executor: no scheduler listens on port 1
    cfg = _config(runs=6, chunk=2, **{"controller.wo": {"values": [1.0, -1.0]}})
    with pytest.raises(ConfigError) as local:
        run_sweep(cfg, tmp_path / "a", workers=2, progress=False)
    with pytest.raises(ConfigError) as dask:
        run_sweep(cfg, tmp_path / "b", scheduler="tcp://127.0.0.1:1", progress=False)
    assert str(dask.value) == str(local.value)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_workers_too_large_for_the_memory_are_refused_before_the_folder(tmp_path, monkeypatch):
    monkeypatch.setenv("PAPERCD_MEMORY_LIMIT", "20MB")  # two workers need about 2 x 13 MB for 1000 runs
    cfg = _config(runs=2000, chunk=1000)
    res = CliRunner().invoke(app, ["sweep", str(_write(tmp_path / "s.toml", cfg)), "--out", str(tmp_path / "o"),
                                   "--workers", "2"])
    assert res.exit_code == 2
    line = _one_line(res.stderr)
    assert line.startswith("error: sweep: 2 worker(s) simulating 1000 runs at a time need about")
    assert "records y and u x 2 workers" in line
    assert "PAPERCD_MEMORY_LIMIT=20MB" in line
    assert not (tmp_path / "o").exists()


def test_a_bad_feedback_value_is_a_config_error_naming_it(tmp_path):
    cfg = _config(runs=2, chunk=2)
    cfg["controller"]["feedback"] = "sideways"
    with pytest.raises(ConfigError, match="controller.feedback"):
        run_sweep(cfg, tmp_path / "s", workers=2, progress=False)
    assert not (tmp_path / "s").exists()


def test_config_error_survives_a_process_pool():
    err = ConfigError("controller.wo", "must be > 0 (got -1.0)", more=2)
    back = pickle.loads(pickle.dumps(err))
    assert type(back) is ConfigError and str(back) == str(err)
    assert (back.path, back.message, back.more) == ("controller.wo", "must be > 0 (got -1.0)", 2)


def test_a_manifest_without_chunks_does_not_block_another_config(tmp_path):
    run_sweep(_config(runs=2, chunk=2), tmp_path / "s", workers=1, progress=False, max_chunks=0)
    other = _config(runs=4, chunk=2)
    other["sweep"]["seed"] = 11
    run_sweep(other, tmp_path / "s", workers=1, progress=False, max_chunks=0)
    manifest = (tmp_path / "s" / "_manifest.json").read_text()
    assert '"runs": 4' in manifest and '"chunks": 2' in manifest


def test_a_corrupted_manifest_is_named(tmp_path):
    out = tmp_path / "s"
    run_sweep(_config(runs=2, chunk=2), out, workers=1, progress=False, max_chunks=0)
    (out / "_manifest.json").write_text("{not json")
    for call in (lambda: run_sweep(_config(runs=2, chunk=2), out, workers=1, progress=False),
                 lambda: load_sweep(out)):
        with pytest.raises(ValueError) as info:
            call()
        assert str(out / "_manifest.json") in str(info.value) and "\n" not in str(info.value)


# ------------------------------------------------------------------ resume verifies every chunk
def test_resume_repairs_every_kind_of_damaged_chunk(tmp_path, reference):
    # was: all accepted with exit 0 (an unreadable dataset, or duplicate and missing runs, load_sweep silent)
    ref, ref_dir = reference
    out = tmp_path / "s"
    shutil.copytree(ref_dir, out)
    good = _chunks(out)
    names = sorted(good)
    c0, c1, c2, c3, c4 = names[0], names[1], names[2], names[3], names[-1]
    (out / c1).write_bytes(good[c0])                              # a valid chunk copied over another
    garbled = bytearray(good[c2])
    garbled[len(garbled) // 3] ^= 0xFF
    (out / c2).write_bytes(bytes(garbled))                        # one byte garbled
    (out / c3).write_bytes(good[c3][: len(good[c3]) // 2])        # truncated
    (out / c4).write_bytes(b"")                                   # empty last chunk
    (out / "chunk-000050.parquet").write_bytes(good[c0])          # a stray extra chunk (beyond the last)
    (out / "chunk-000000 (copy).parquet").write_bytes(good[c0])   # a duplicate

    with pytest.raises(ValueError) as info:
        load_sweep(out)
    msg = str(info.value)
    assert "\n" not in msg and str(out) in msg
    for name in (c1, c2, c3, c4, "chunk-000050.parquet", "chunk-000000 (copy).parquet"):
        assert name in msg
    part = load_sweep(out, allow_incomplete=True)
    assert part["run_id"].tolist() == list(range(4)) + list(range(16, 196))  # chunks 0 and 4-48 are sound
    assert part.attrs["missing_runs"] == list(range(4, 16)) + list(range(196, 200))

    run_sweep(_config(), out, workers=1, progress=False)
    assert _chunks(out) == good
    pd.testing.assert_frame_equal(load_sweep(out), ref, check_exact=True)
    assert sorted(p.name for p in (out / "_stray").iterdir()) == ["chunk-000000 (copy).parquet",
                                                                  "chunk-000050.parquet"]


def test_a_finished_sweep_ends_with_a_summary_and_how_to_load_it(tmp_path, reference):
    ref, ref_dir = reference
    out = tmp_path / "s"
    shutil.copytree(ref_dir, out)  # complete: the command verifies it and computes nothing
    res = CliRunner().invoke(app, ["sweep", str(_write(tmp_path / "s.toml", _config())), "--out", str(out)])
    assert res.exit_code == 0, res.stderr
    text = " ".join(res.stdout.split())
    assert f"sweep complete: 200 of 200 runs in 50 of 50 chunks, {int(ref['unstable'].sum())} unstable" in text
    assert f"load it with papercd.app.sweep.load_sweep({str(out)!r})" in text


def test_an_unwritable_sweep_folder_is_named(tmp_path):
    res = CliRunner().invoke(app, ["sweep", str(_write(tmp_path / "s.toml", _config(runs=2, chunk=2))), "--out",
                                   "/sys/papercd-test-sweep"])
    assert res.exit_code == 2
    assert _one_line(res.stderr).startswith("error: /sys/papercd-test-sweep: cannot write a sweep here (")


def test_a_chunk_renamed_but_not_yet_logged_is_kept(tmp_path, reference):
    # killed between a chunk's rename and its log line: the chunk is sound (its content says so)
    ref, ref_dir = reference
    out = tmp_path / "s"
    shutil.copytree(ref_dir, out)
    log = (out / "_chunks.jsonl").read_text().splitlines()
    assert len(log) == 50
    (out / "_chunks.jsonl").write_text("\n".join(log[:-1]) + "\n" + log[-1][:17])  # a torn last line
    pd.testing.assert_frame_equal(load_sweep(out), ref, check_exact=True)
    run_sweep(_config(), out, workers=1, progress=False)  # nothing to compute: no pool is started
    assert _chunks(out) == _chunks(ref_dir)
    assert len([ln for ln in (out / "_chunks.jsonl").read_text().splitlines() if ln.endswith("}")]) == 50


# ------------------------------------------------------------------ processes: lock, Ctrl-C, kill -9
def _sweep_cmd(config: Path, out: Path, workers: int = 2) -> list[str]:
    return [sys.executable, "-m", "papercd.cli", "sweep", str(config), "--out", str(out), "--workers", str(workers)]


def _env() -> dict[str, str]:
    # the package this process tests (an installed one in CI), whose kernels the suite compiled into its cache
    # before the tests started (tests/conftest.py): `src/` of the checkout would be another copy, compiled anew
    here = str(Path(papercd.__file__).resolve().parents[1])
    return {**os.environ, "PYTHONPATH": here + os.pathsep + os.environ.get("PYTHONPATH", "")}


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _wait_gone(pids: list[int], timeout: float = 15.0) -> list[int]:
    """Wait for processes to end; kill and return those still alive after ``timeout`` (no orphans left)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.05)
    alive = [p for p in pids if _alive(p)]
    for p in alive:
        os.kill(p, signal.SIGKILL)
    return alive


def _start_cli_sweep(config: Path, out: Path, n_chunks: int):
    """A ``papercd sweep`` process with two workers, once its workers run and it wrote a new chunk."""
    before = len(list(out.glob("chunk-*.parquet")))
    main = subprocess.Popen(_sweep_cmd(config, out, workers=2), env=_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 180
    workers: list[int] = []
    while time.monotonic() < deadline and not (len(workers) == 2
                                               and len(list(out.glob("chunk-*.parquet"))) > before):
        workers = [c for c in _children(main.pid) if "spawn_main" in Path(f"/proc/{c}/cmdline").read_text()]
        time.sleep(0.01)
    assert len(workers) == 2, "the pool's workers did not start"
    assert main.poll() is None and len(list(out.glob("chunk-*.parquet"))) < n_chunks, "the sweep ended too soon"
    return main, workers


def test_lock_ctrl_c_and_kill_9_then_the_rerun_gives_the_uninterrupted_dataset(tmp_path, reference):
    config = _write(tmp_path / "s.toml", _config())
    out = tmp_path / "s"

    # 1. a second sweep into a folder in use is refused (was: a race deleting the other's temporary chunk)
    first, workers = _start_cli_sweep(config, out, 50)
    first.send_signal(signal.SIGSTOP)  # frozen while it holds the folder
    try:
        res = CliRunner().invoke(app, ["sweep", str(config), "--out", str(out), "--workers", "1"])
        assert res.exit_code == 2
        line = _one_line(res.stderr)
        assert "another sweep" in line and str(out) in line and str(first.pid) in line
    finally:
        first.send_signal(signal.SIGCONT)

    # 2. Ctrl-C: the finished chunks are kept, the message says how many and that a rerun resumes
    first.send_signal(signal.SIGINT)
    _, stderr = first.communicate(timeout=60)
    assert first.returncode == 130
    kept = len(load_sweep(out, allow_incomplete=True)) // 4
    assert 1 <= kept < 50
    line = _one_line(stderr)
    assert f"interrupted: {kept} of 50 chunks ({4 * kept} of 200 runs)" in line and str(out) in line
    assert "run the same command again to resume" in line
    assert not _wait_gone(workers)  # the pool is ended with its sweep

    # 3. kill -9 of the main process: its workers end too (was: alive indefinitely, ~690 MB each)
    second, workers = _start_cli_sweep(config, out, 50)
    second.send_signal(signal.SIGKILL)
    second.communicate()  # reaps it and closes its pipe
    assert not _wait_gone(workers), "workers outlived their parent"

    # 4. the rerun completes it, equal to the uninterrupted sweep bit for bit
    run_sweep(_config(), out, workers=1, progress=False)
    pd.testing.assert_frame_equal(load_sweep(out), reference[0], check_exact=True)
