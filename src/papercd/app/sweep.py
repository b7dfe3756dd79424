"""Parameter sweeps and Monte Carlo batches of closed loops, on local cores or a Dask cluster.

A sweep is a simulation configuration (the TOML schema of :mod:`papercd.app.config`:
``[simulation]``, ``[plant]``, ``[controller]``, disturbances, ``[metrics]``)
plus a ``[sweep]`` table saying which values change from run to run::

    [sweep]
    mode = "random"          # "grid": every combination; "random": seeded draws
    runs = 100000            # random only
    seed = 1                 # random only (numpy default_rng)
    chunk_size = 2000        # runs per chunk: simulated as one batch, written as one file

    [sweep.params]           # dotted paths into the configuration, or "speed"
    "plant.gain" = { low = 0.9, high = 1.4 }            # uniform
    "plant.delay" = { low = 6.4, high = 9.6 }
    "controller.wc" = { low = 0.1, high = 1.0, log = true }   # log-uniform
    "disturbance.0.size" = { values = [-1.0, -0.5] }    # choice
    "speed" = { mean = 1.0, std = 0.05 }                # normal
    # grid mode: a list of values, or { low, high, num } (evenly spaced), or { values = [...] }

Any per-loop (batchable) field of the configuration can be swept: the plant
and internal-model parameters, every numeric controller parameter and limit,
step sizes; a path that cannot take one value per loop is a configuration
error naming it. ``"speed"`` is the constant relative machine speed of a run:
for a controller that does not read the speed it is applied exactly as the
plant delay ``l / speed`` (what the engine does for a constant speed); a
speed-scheduled controller gets it as a measured signal.

Results: one Parquet dataset directory, one row per run (``run_id``, the
swept values under their paths, the metrics of
:func:`papercd.sim.metrics.compute_metrics` as ``<window>.<metric>``, and
``unstable`` for the whole record), written chunk by chunk as
``chunk-NNNNNN.parquet`` (temporary file + rename: a chunk file is complete
or absent). A killed sweep loses at most the chunks in progress; running it
again into the same directory computes only the missing chunks. The
directory's ``_manifest.json`` holds a hash of the configuration, and a
different sweep into the same directory is refused. ``pandas.read_parquet``
(or :func:`load_sweep`) reads the dataset.

Execution: all local cores by default (:class:`concurrent.futures.ProcessPoolExecutor`);
``scheduler="tcp://HOST:PORT"`` runs the chunks on an existing Dask
distributed cluster, ``dask_local=True`` starts a ``LocalCluster``. Workers
return each chunk's table and the calling process writes it, so a remote
cluster needs no shared file system. Every chunk is one batched
:func:`papercd.simulate` call (compiled when numba is installed).
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import os
import pickle
import shutil
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Annotated, Any, Iterator, Literal, Union

import numpy as np
from pydantic import BaseModel, BeforeValidator, Discriminator, Field, Tag, model_validator

from . import sweep_store as store
from ._schema import ConfigError, Count, NonNegReal, Real, Seed, Table, field_error, show, union_labels, validate
from .sweep_store import SweepFolderError, load_sweep

__all__ = ["run_sweep", "load_sweep", "sweep_runs", "sweep_table", "SweepTable", "describe_sweep", "SweepInterrupted",
           "SweepFolderError", "SWEEP_MODES"]

#: How the runs of a sweep are formed.
SWEEP_MODES = ("grid", "random")

_FORMAT = 1  # part of the configuration hash (see _config_hash)
_SPEC_KEYS = {"low", "high", "num", "values", "log", "mean", "std"}
# Runs simulated at once inside a chunk: bounds a worker's memory (records are (N, B) arrays)
# without changing any result.
_SIM_BATCH = 1000


def _error(path: str, message: str) -> Exception:
    return ConfigError(path, message)


# ---------------------------------------------------------------------------- the [sweep] table
def _flatten_params(table: Any, prefix: str = "") -> dict[str, Any]:
    """``[sweep.params]`` as ``{dotted path: spec}`` (nested TOML tables and quoted dotted keys)."""
    if not isinstance(table, dict) or not table:
        raise ValueError("must be a non-empty table of parameter paths" + (f" (got {show(table)})" if table else ""))
    out: dict[str, Any] = {}
    for key, spec in table.items():
        path = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(spec, dict) and spec and not (set(spec) & _SPEC_KEYS):
            out.update(_flatten_params(spec, path))
        else:
            out[path] = {"values": spec} if isinstance(spec, list) else spec  # a list is its values
    return out


_Values = Annotated[list[Real], Field(min_length=1)]


class ValuesSpec(Table):
    """``[v0, v1, ...]`` or ``{values = [...]}``: a grid axis of these values, or a random choice among them."""

    values: _Values
    """[the key's unit] The values (grid: one axis; random: a uniform choice among them)."""


class RangeSpec(Table):
    """``{low, high, num[, log]}`` (grid: evenly spaced) or ``{low, high[, log]}`` (random: uniform)."""

    low: Real
    """[the key's unit] Low end."""
    high: Real
    """[the key's unit] High end."""
    num: Count | None = None
    """[-] Grid only: number of evenly spaced values, both ends included."""
    log: bool = False
    """[-] Spaced (grid) or drawn (random) uniformly in the logarithm (`low`, `high > 0`)."""


class NormalSpec(Table):
    """``{mean, std}`` (random only): normally distributed."""

    mean: Real
    """[the key's unit] Mean (random mode only)."""
    std: NonNegReal
    """[the key's unit] Standard deviation."""


def _spec_kind(v: Any) -> str:
    if isinstance(v, dict) and "values" in v or isinstance(v, ValuesSpec):
        return "sweep_values"
    if isinstance(v, dict) and ({"mean", "std"} & set(v)) or isinstance(v, NormalSpec):
        return "sweep_normal"
    return "sweep_range"


def _spec_in(v: Any) -> Any:
    if not isinstance(v, (dict, BaseModel)):
        raise ValueError("must be a list of values, {values = [...]}, {low, high, num} (grid), "
                         f"{{low, high[, log]}} or {{mean, std}} (random) (got {show(v)})")
    return v


union_labels("sweep_values", "sweep_range", "sweep_normal")
Spec = Annotated[Union[Annotated[ValuesSpec, Tag("sweep_values")], Annotated[RangeSpec, Tag("sweep_range")],
                       Annotated[NormalSpec, Tag("sweep_normal")]], Discriminator(_spec_kind), BeforeValidator(_spec_in)]


class SweepTable(Table):
    """``[sweep]``: which values change from run to run (the module docstring)."""

    mode: Literal["grid", "random"] = "grid"
    """[-] `grid`: every combination of the axes; `random`: seeded draws."""
    runs: Count | None = None
    """[-] Random mode: number of runs (required there; not allowed in grid mode)."""
    seed: Seed | None = None
    """[-] Random mode: seed of the draws; none: 0."""
    chunk_size: Count | None = None
    """[runs] Runs per chunk (simulated as one batch, written as one file); none: 2000."""
    params: Annotated[dict[str, Spec], BeforeValidator(_flatten_params)]
    """Dotted paths into the configuration, or `speed`, each with a spec (below)."""

    @model_validator(mode="after")
    def _mode_rules(self) -> "SweepTable":
        grid = self.mode == "grid"
        if grid and (self.runs is not None or self.seed is not None):
            raise ValueError("runs and seed are for mode = \"random\"; a grid runs every combination")
        if not grid and self.runs is None:
            raise field_error("runs", "is required for mode = \"random\" (number of runs)")
        for name, spec in self.params.items():
            where = f"params.{name}"
            if isinstance(spec, NormalSpec) and grid:
                raise field_error(where, "a grid axis is a list of values, {values = [...]} or {low, high, num} "
                                         "(got {mean, std})")
            if not isinstance(spec, RangeSpec):
                continue
            if grid and spec.num is None:
                raise field_error(where, "a grid axis is a list of values, {values = [...]} or {low, high, num} "
                                         "(got no num)")
            if not grid and spec.num is not None:
                raise field_error(f"{where}.num", "is for grid axes; a random parameter is {low, high[, log]}")
            if not grid and not spec.low < spec.high:
                raise field_error(where, f"needs low < high (got low={spec.low!r}, high={spec.high!r})")
            if spec.log and (spec.low <= 0 or spec.high <= 0):
                raise field_error(where, f"log spacing needs low > 0 and high > 0 (got {spec.low!r}, {spec.high!r})")
        return self


def sweep_table(config: dict[str, Any]) -> SweepTable:
    """The validated ``[sweep]`` table of a sweep configuration.

    Raises
    ------
    ConfigError
        No or a malformed ``[sweep]`` table (the message names the field).
    """
    if not isinstance(config.get("sweep"), dict):
        raise _error("sweep", "a sweep configuration needs a [sweep] table")
    return validate(SweepTable, config["sweep"], prefix="sweep")


def sweep_runs(config: dict[str, Any]) -> tuple[list[str], dict[str, np.ndarray]]:
    """The runs a sweep configuration defines.

    Parameters
    ----------
    config : dict
        Parsed sweep TOML (a simulation configuration with a ``[sweep]`` table).

    Returns
    -------
    names : list of str
        Swept parameter paths, in the order written.
    values : dict of str to numpy.ndarray
        One ``(n_runs,)`` array per path; run ``i`` uses ``values[p][i]``.
        Grid runs enumerate the combinations with the last path varying
        fastest; random runs are drawn per path in order from
        ``numpy.random.default_rng(seed)``.

    Raises
    ------
    ConfigError
        A malformed ``[sweep]`` table (the message names the field).
    """
    table = sweep_table(config)
    names = list(table.params)
    if table.mode == "grid":
        axes = [_grid_axis(table.params[p]) for p in names]
        mesh = np.meshgrid(*axes, indexing="ij")
        return names, {p: m.reshape(-1) for p, m in zip(names, mesh)}
    rng = np.random.default_rng(table.seed or 0)
    return names, {p: _random_draw(table.params[p], rng, table.runs) for p in names}


def _grid_axis(spec: Any) -> np.ndarray:
    if isinstance(spec, ValuesSpec):
        return np.array(spec.values)
    if spec.log:
        return np.geomspace(spec.low, spec.high, spec.num)
    return np.linspace(spec.low, spec.high, spec.num)


def _random_draw(spec: Any, rng: np.random.Generator, n: int) -> np.ndarray:
    if isinstance(spec, ValuesSpec):
        return rng.choice(np.array(spec.values), size=n)
    if isinstance(spec, NormalSpec):
        return rng.normal(spec.mean, spec.std, size=n)
    if spec.log:
        return np.exp(rng.uniform(np.log(spec.low), np.log(spec.high), size=n))
    return rng.uniform(spec.low, spec.high, size=n)


# ---------------------------------------------------------------------------- one chunk
def _set_path(cfg: dict[str, Any], path: str, value: Any) -> None:
    """Set ``cfg[a][b]...`` for ``path = "a.b..."`` (integer parts index lists)."""
    parts = path.split(".")
    node: Any = cfg
    for i, part in enumerate(parts[:-1]):
        nxt = parts[i + 1]
        if isinstance(node, list):
            try:
                node = node[int(part)]
            except (ValueError, IndexError):
                raise _error(f"sweep.params.{path}", f"no list element {part!r} in the configuration") from None
            continue
        if part not in node:
            node[part] = [] if nxt.isdigit() else {}
        elif isinstance(node[part], dict) and nxt.isdigit():
            node[part] = [node[part]]  # a single [disturbance] table is a list of one
        node = node[part]
    last = parts[-1]
    if isinstance(node, list):
        try:
            node[int(last)] = value
        except (ValueError, IndexError):
            raise _error(f"sweep.params.{path}", f"no list element {last!r} in the configuration") from None
    elif isinstance(node, dict):
        node[last] = value
    else:
        raise _error(f"sweep.params.{path}", "does not name a field of the configuration")


def _chunk_config(base: dict[str, Any], values: dict[str, np.ndarray]) -> tuple[dict[str, Any], np.ndarray | None]:
    cfg = copy.deepcopy(base)
    speed = None
    for path, v in values.items():
        if path == "speed":
            speed = np.asarray(v, dtype=float)
            if not np.all(np.isfinite(speed)) or np.any(speed <= 0):
                bad = speed[~(np.isfinite(speed) & (speed > 0))][0]
                raise _error("sweep.params.speed", f"relative speeds must be in (0, inf) (drew {bad!r})")
            continue
        _set_path(cfg, path, [float(x) for x in v])
    return cfg, speed


def _simulate_chunk(base: dict[str, Any], run_ids: np.ndarray, values: dict[str, np.ndarray]) -> Any:
    """Simulate one chunk (a batch per ``_SIM_BATCH`` runs) and return its table (pandas)."""
    import pandas as pd

    from ..plant.disturbances import Constant
    from ..plant.fopdt import FOPDT
    from ..sim.batch import wide_metrics
    from ..sim.engine import simulate
    from .config import build_simulation, metrics_kwargs

    # Runs sorted by their plant dead time: loops with equal delays share a compiled block's
    # delay-line reads (benchmarks/bench_fast.py); each run's result does not depend on its
    # neighbours, and rows are put back in run order below.
    order = np.argsort(_effective_delay(base, values, run_ids.size), kind="stable")
    run_ids = run_ids[order]
    values = {p: np.asarray(v)[order] for p, v in values.items()}
    frames = []
    for s in range(0, run_ids.size, _SIM_BATCH):
        sl = slice(s, s + _SIM_BATCH)
        part = {p: v[sl] for p, v in values.items()}
        cfg, speed = _chunk_config(base, part)
        sim = build_simulation(cfg)
        mk = metrics_kwargs(cfg)
        plant = sim.pop("plant")
        controller = sim.pop("controller")
        if speed is not None:
            if getattr(controller, "uses_speed", False):
                sim["speed"] = Constant(speed)  # a measured signal for a speed-scheduled controller
            else:
                # a constant speed is the delay l / v, exactly as the engine applies it
                plant = FOPDT(plant.gain, plant.time_constant, plant.delay / speed)
        # Each batch is reduced to its metrics and dropped before the next one runs, so the next
        # batch's records reuse its pages through simulate's record cache (sim/_records.py): fresh
        # pages took 1.46x the CPU of a chunk, a pool of the sweep's own 1.04x (bench_buffers.py).
        res = simulate(plant, controller, **sim)
        cols: dict[str, Any] = {"run_id": run_ids[sl].astype(np.int64)}
        cols.update({p: np.asarray(v, dtype=float) for p, v in part.items()})
        cols.update(wide_metrics(res, **mk))
        frames.append(pd.DataFrame(cols))
    return pd.concat(frames, ignore_index=True).sort_values("run_id", ignore_index=True)


def _effective_delay(base: dict[str, Any], values: dict[str, np.ndarray], n: int) -> np.ndarray:
    """Each run's plant dead time ``l / speed`` (for ordering only)."""
    delay = values.get("plant.delay")
    if delay is None:
        d = np.asarray(base.get("plant", {}).get("delay", 0.0), dtype=float).reshape(-1)
        delay = np.broadcast_to(d, (n,)) if d.size in (1, n) else np.zeros(n)
    speed = values.get("speed")
    return np.asarray(delay, dtype=float) / (1.0 if speed is None else np.asarray(speed, dtype=float))


# ---------------------------------------------------------------------------- the dataset
def _config_hash(config: dict[str, Any], chunk_size: int) -> str:
    # "format": 1 is the identity of the configuration's hash, not of the folder layout
    # (sweep_store.FORMAT): folders written before the chunk log keep resuming.
    text = json.dumps({"config": config, "chunk_size": chunk_size, "format": _FORMAT}, sort_keys=True,
                      default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _prepare_dir(out: Path, digest: str, n_runs: int, chunk_size: int, names: list[str],
                 overwrite: bool) -> tuple[list[int], list[Path]]:
    """Make ``out`` this sweep's folder (the caller holds its lock); return the chunks to compute and the
    stray files set aside.

    A folder holding a different sweep's chunks is refused; a manifest without any chunk (a sweep that
    failed before its first chunk) is replaced. Every existing chunk is verified; unsound ones are
    deleted (they are recomputed), stray ``*.parquet`` files are moved to ``_stray/``.
    """
    n_chunks = -(-n_runs // chunk_size)
    info = {"config_sha256": digest, "runs": n_runs, "chunk_size": chunk_size, "chunks": n_chunks,
            "params": names}
    if overwrite:
        for p in out.iterdir():
            if p.name == store.LOCK:
                continue
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
    for t in out.glob(".chunk-*.tmp"):  # left by a killed run (no other sweep writes here: we hold the lock)
        t.unlink(missing_ok=True)
    old = store.read_manifest(out)
    chunk_files = sorted(p.name for p in out.glob("chunk-*.parquet"))
    if old is not None and old["config_sha256"] != digest:
        if chunk_files:
            raise SweepFolderError(f"{out} holds the results of a different sweep (configuration hash "
                             f"{old['config_sha256'][:12]} != {digest[:12]}); use another --out, or --overwrite "
                             "to replace them")
        old = None
    if old is None:
        if chunk_files:
            raise SweepFolderError(f"{out} has chunk files ({chunk_files[0]}, ...) but no {store.MANIFEST}: not "
                             "a sweep folder; use another --out, or --overwrite to replace it")
        store.write_manifest(out, info)
    ver = store.verify_sweep(out, digest, record=True)
    for i in ver.unsound:
        (out / store.chunk_name(i)).unlink(missing_ok=True)
    moved = store.set_aside(out, ver.strays)
    return sorted({*ver.missing, *ver.unsound}), moved


# ---------------------------------------------------------------------------- execution
def _progress(enabled: bool, total: int, done: int, label: str):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    prog = Progress(TextColumn("[bold]sweep[/] " + label), BarColumn(), MofNCompleteColumn(),
                    TextColumn("runs"), TimeRemainingColumn(), disable=not enabled, transient=False)
    task = prog.add_task("runs", total=total, completed=done)
    return prog, task


def _tasks(base: dict, values: dict[str, np.ndarray], n_runs: int, cs: int,
           todo: list[int]) -> Iterator[tuple[int, tuple]]:
    for i in todo:
        lo, hi = store.chunk_runs(i, n_runs, cs)
        yield i, (base, np.arange(lo, hi), {p: v[lo:hi] for p, v in values.items()})


#: Runs whose objects the calling process builds at once to check them (bounds its memory).
_CHECK_BATCH = 20000


def _check_runs(base: dict[str, Any], values: dict[str, np.ndarray], n_runs: int, batch: int,
                parallel: int) -> None:
    """Build every run's plant and controller in the calling process, before any file is touched.

    A value the constructors reject (``wo < 0``, a bad ``feedback``) is then the same one-line
    :class:`~papercd.app.config.ConfigError` on every executor, instead of a failure inside a worker,
    and the memory of ``parallel`` simulations of ``batch`` runs is checked against the limit
    (:mod:`papercd.sim.memory`).
    """
    from ..sim.memory import check_memory, estimate_memory, steps_of
    from .config import build_simulation

    first = None
    for lo in range(0, n_runs, _CHECK_BATCH):
        part = {p: v[lo:lo + _CHECK_BATCH] for p, v in values.items()}
        cfg, _ = _chunk_config(base, part)
        sim = build_simulation(cfg)
        first = first or sim
    if first is None:
        return
    est = estimate_memory(first["plant"], first["controller"], steps_of(first["t_end"], first["dt"],
                          first["t_start"]), batch, dt=first["dt"],
                          signals={k: first[k] for k in ("setpoint", "disturbance", "output_disturbance", "noise")},
                          speed=first["speed"])
    if parallel > 1:
        est = est._replace(total=est.total * parallel,
                           parts=tuple((f"{what} x {parallel} workers", nb * parallel, how, (*params, "workers"))
                                       for what, nb, how, params in est.parts))
    check_memory(est, where="sweep", subject=f"{parallel} worker(s) simulating {batch} runs at a time need")


class SweepInterrupted(KeyboardInterrupt):
    """A sweep stopped by Ctrl-C (or SIGINT); its finished chunks are kept and a rerun resumes it.

    Attributes
    ----------
    folder : pathlib.Path
        The sweep folder.
    done, total : int
        Chunks complete in the folder, and chunks of the sweep.
    runs_done, runs : int
        The same in runs.
    """

    def __init__(self, folder: Path, done: int, total: int, runs_done: int, runs: int) -> None:
        super().__init__(f"{done} of {total} chunks complete in {folder}")
        self.folder, self.done, self.total, self.runs_done, self.runs = folder, done, total, runs_done, runs


class _Count:
    """Chunks and runs complete in the folder, updated as chunks are written."""

    def __init__(self, chunks: int, runs: int) -> None:
        self.chunks, self.runs = chunks, runs


def run_sweep(config: dict[str, Any] | str | Path, out_dir: str | Path | None = None, scheduler: str | None = None,
              dask_local: bool = False, workers: int | None = None, chunk_size: int | None = None,
              progress: bool = True, *, max_chunks: int | None = None, out: str | Path | None = None,
              dask: str | None = None, overwrite: bool = False) -> Path:
    """Run a sweep into a Parquet dataset directory (resuming one that was interrupted).

    Everything is checked before the folder is touched: the configuration,
    every run's values through the plant and controller constructors, and
    the memory the workers will need. The folder is then locked against a
    second sweep, its chunks are verified (:mod:`papercd.app.sweep_store`)
    and only the missing or unsound ones are computed.

    Parameters
    ----------
    config : dict, str or pathlib.Path
        Parsed sweep TOML, or the path of the TOML file (module docstring).
    out_dir : str or pathlib.Path
        Dataset directory; created if absent. If it holds part of the same
        sweep, only the missing chunks are computed.
    scheduler : str, optional
        ``tcp://HOST:PORT`` of a running Dask distributed scheduler.
    dask_local : bool
        Start a Dask ``LocalCluster`` (``workers`` processes) for this sweep.
    workers : int, optional
        Worker processes (local pool or ``LocalCluster``); default: all cores.
    chunk_size : int, optional
        Runs per chunk; default ``sweep.chunk_size`` or 2000. Part of the
        sweep's identity (a resumed sweep must use the same).
    progress : bool
        Show a progress bar (rich).
    max_chunks : int, optional
        Stop after computing this many new chunks (incremental runs; a later
        call continues).
    out, dask : optional
        Aliases used by the command line: ``out`` for ``out_dir``,
        ``dask="local"`` for ``dask_local=True``.
    overwrite : bool
        Empty the folder first (after every check passed), whatever it holds.

    Returns
    -------
    pathlib.Path
        The dataset directory.

    Raises
    ------
    ConfigError
        Invalid configuration, or a run value a constructor rejects (the
        message names the field).
    RunTooLargeError
        The workers' simulations would not fit in the memory limit.
    ValueError
        Bad arguments, or ``out_dir`` holding a different sweep, or locked
        by another sweep (:class:`~papercd.app.sweep_store.SweepFolderError`).
    SweepInterrupted
        Ctrl-C: the finished chunks are kept.
    """
    from .config import load_config, validate_config

    if out is not None:
        if out_dir is not None:
            raise ValueError("give out_dir or out, not both")
        out_dir = out
    if out_dir is None:
        raise ValueError("out_dir is required (the dataset directory)")
    if dask is not None:
        if dask != "local":
            raise ValueError(f"dask must be 'local' (start a LocalCluster), got {dask!r}")
        dask_local = True
    if scheduler is not None and dask_local:
        raise ValueError("scheduler and dask_local are exclusive: connect to a cluster or start a local one")
    if scheduler is not None and (not isinstance(scheduler, str) or "://" not in scheduler):
        raise ValueError(f"scheduler must be an address like tcp://HOST:PORT, got {scheduler!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    if max_chunks is not None and (isinstance(max_chunks, bool) or not isinstance(max_chunks, int)
                                   or max_chunks < 0):
        raise ValueError(f"max_chunks must be an integer >= 0, got {max_chunks!r}")
    if not isinstance(config, dict):
        config = load_config(config)
    names, values = sweep_runs(config)
    n_runs = next(iter(values.values())).size
    table_cs = sweep_table(config).chunk_size
    cs = chunk_size if chunk_size is not None else table_cs if table_cs is not None else 2000
    if isinstance(cs, bool) or not isinstance(cs, int) or cs < 1:
        raise ValueError(f"chunk_size must be an integer >= 1, got {cs!r}")
    base = {k: v for k, v in config.items() if k != "sweep"}
    # validate the base scenario and every run's values before any work or any file
    validate_config(base)
    validate_config(_chunk_config(base, values)[0])
    mode = "dask" if (scheduler or dask_local) else "local"
    n_local = workers or os.cpu_count() or 1
    _check_runs(base, values, n_runs, min(cs, _SIM_BATCH), n_local if mode == "local" or dask_local else 1)
    if mode == "dask":
        _import_distributed()

    outp = Path(out_dir)
    n_chunks = -(-n_runs // cs)
    digest = _config_hash(config, cs)
    created = not outp.exists()
    failed_empty = False
    try:
        with store.SweepLock(outp):
            todo, _ = _prepare_dir(outp, digest, n_runs, cs, names, overwrite)
            missing_runs = sum(hi - lo for lo, hi in (store.chunk_runs(i, n_runs, cs) for i in todo))
            done = _Count(n_chunks - len(todo), n_runs - missing_runs)
            if max_chunks is not None:
                todo = todo[:max_chunks]
            prog, task = _progress(progress, n_runs, done.runs, f"({mode})")
            try:
                with prog:
                    if todo and mode == "local":
                        _run_local(outp, digest, base, values, n_runs, cs, todo, workers, prog, task, done)
                    elif todo:
                        _run_dask(outp, digest, base, values, n_runs, cs, todo, workers, scheduler, prog, task,
                                  done)
            except KeyboardInterrupt:
                # counted from the folder: Ctrl-C may have come between a chunk's rename and its log line
                ver = store.verify_sweep(outp, digest, record=True)
                raise SweepInterrupted(outp, len(ver.sound), n_chunks, n_runs - len(ver.missing_runs()),
                                       n_runs) from None
            except BaseException:
                if done.chunks == 0:  # nothing to resume: no manifest left to refuse a corrected config
                    failed_empty = True
                    for name in (store.MANIFEST, store.LOG):
                        (outp / name).unlink(missing_ok=True)
                raise
    except BaseException:
        if created and (failed_empty or not (outp / store.MANIFEST).exists()):
            shutil.rmtree(outp, ignore_errors=True)  # the folder this call made, holding nothing of value
        raise
    return outp


def describe_sweep(out_dir: str | Path) -> str:
    """One line on a finished sweep folder: runs, chunks, unstable runs, and how to load it.

    Parameters
    ----------
    out_dir : str or pathlib.Path
        A sweep folder.

    Returns
    -------
    str
    """
    import pyarrow.parquet as pq

    folder = Path(out_dir)
    ver = store.verify_sweep(folder)
    man = ver.manifest
    unstable = 0
    for i in ver.sound:
        col = pq.read_table(folder / store.chunk_name(i), columns=["unstable"]).column("unstable")
        unstable += int(col.to_numpy(zero_copy_only=False).sum())
    runs = man["runs"] - len(ver.missing_runs())
    state = "complete" if ver.complete else f"incomplete ({ver.problems(folder)})"
    return (f"sweep {state}: {runs:,} of {man['runs']:,} runs in {len(ver.sound)} of {man['chunks']} chunks, "
            f"{unstable:,} unstable; load it with papercd.app.sweep.load_sweep({str(folder)!r}) "
            "(a pandas DataFrame, one row per run)")


def _import_distributed() -> Any:
    try:
        import distributed
    except ImportError as exc:
        raise ImportError(f"a Dask sweep needs dask.distributed ({_one_line(exc)}): pip install \".[dist]\" "
                          "(or pip install \"papercd[dist]\")") from None
    return distributed


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


#: Environment of every worker process: single-threaded BLAS, as Dask's nanny sets for its
#: workers. The metrics use BLAS reductions whose rounding depends on the thread count, so
#: this is what makes a dataset bitwise the same whichever way it was computed.
_WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
#: glibc malloc of the workers this module starts: no mmap, no trimming. A chunk's metrics
#: allocate and free temporaries of the records' size; mmapped, each is zero-filled page by page
#: anew, from the heap it is reused as is: with glibc's defaults a chunk took 1.06-1.17x the CPU
#: and 2379-2864 page faults against none (benchmarks/bench_buffers.py, malloc block).
_MALLOC_ENV = {"MALLOC_MMAP_MAX_": "0", "MALLOC_TRIM_THRESHOLD_": str(1 << 40)}

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def _worker_init(parent: int) -> None:
    """Start-up of a local pool worker: end with the parent, leave Ctrl-C to it.

    A worker holds a chunk's records (hundreds of MB) and nothing worth
    saving (the parent writes every chunk), so when the parent dies, even by
    ``kill -9``, the worker must go at once. On Linux the kernel does it:
    ``prctl(PR_SET_PDEATHSIG, SIGKILL)`` delivers SIGKILL when the parent
    ends, even while the worker is inside a compiled kernel that never
    returns to Python. The signal belongs to the parent *thread* that started
    the worker: the pool starts its workers from ``submit``, in the thread
    running the sweep, which lives until the sweep ends. Elsewhere, and as a
    second line on Linux, a daemon thread compares ``os.getppid()`` with the
    parent's pid once a second (it runs whenever the worker's main thread
    releases the GIL, at the latest between two batches). A parent that died
    before either was in place is caught by the first comparison.
    """
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and ends the pool
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):  # pragma: no cover - no libc prctl: the watchdog remains
            pass
    if os.getppid() != parent:
        os._exit(1)

    def watchdog() -> None:
        while True:
            time.sleep(1.0)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watchdog, name="papercd-parent-watchdog", daemon=True).start()


def _chunk_task(base: dict[str, Any], run_ids: np.ndarray, values: dict[str, np.ndarray]) -> Any:
    """:func:`_simulate_chunk` whose failure always reaches the parent as a one-line exception."""
    try:
        return _simulate_chunk(base, run_ids, values)
    except Exception as exc:
        try:
            pickle.loads(pickle.dumps(exc))
        except Exception:  # noqa: BLE001 - an exception that cannot cross processes becomes one that can
            raise RuntimeError(f"{type(exc).__name__}: {_one_line(exc)}") from None
        raise


def _stop_pool(pool: ProcessPoolExecutor) -> None:
    """End a pool at once: cancel what is queued and terminate the workers (Ctrl-C, a failure)."""
    procs = list(getattr(pool, "_processes", {}).values())  # the executor's worker processes
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        p.terminate()
    for p in procs:
        p.join(5)


def _run_local(outp, digest, base, values, n_runs, cs, todo, workers, prog, task, done) -> None:
    import multiprocessing

    n_workers = min(workers or os.cpu_count() or 1, len(todo))
    env = {**_WORKER_ENV, **_MALLOC_ENV}
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)  # inherited by the spawned workers, which import numpy afresh
    try:
        # "spawn": a fresh interpreter per worker (a forked one keeps this process's BLAS threads)
        pool = ProcessPoolExecutor(max_workers=n_workers, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_worker_init, initargs=(os.getpid(),))
        try:
            # keep at most 2 chunks per worker in flight: the queue does not hold every chunk's inputs
            it = iter(_tasks(base, values, n_runs, cs, todo))
            running: dict[Any, int] = {}
            for i, args in itertools.islice(it, 2 * n_workers):
                running[pool.submit(_chunk_task, *args)] = i
            while running:
                finished, _ = wait(running, return_when=FIRST_COMPLETED)
                for fut in finished:
                    i = running.pop(fut)
                    frame = fut.result()
                    _store_chunk(outp, i, frame, digest, n_runs, cs, prog, task, done)
                    nxt = next(it, None)
                    if nxt is not None:
                        running[pool.submit(_chunk_task, *nxt[1])] = nxt[0]
        except BaseException:
            _stop_pool(pool)
            raise
        pool.shutdown(wait=True)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _store_chunk(outp, i, frame, digest, n_runs, cs, prog, task, done) -> None:
    lo, _ = store.chunk_runs(i, n_runs, cs)
    store.write_chunk(outp, i, frame, digest, lo)
    done.chunks += 1
    done.runs += len(frame)
    prog.advance(task, len(frame))


def _run_dask(outp, digest, base, values, n_runs, cs, todo, workers, scheduler, prog, task, done) -> None:
    dist = _import_distributed()
    cluster = None
    try:
        if scheduler is None:
            cluster = dist.LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                                        processes=True, dashboard_address=None, env={**_WORKER_ENV, **_MALLOC_ENV})
            client = dist.Client(cluster)
        else:
            client = dist.Client(scheduler)
        try:
            base_f = client.scatter(base, broadcast=True)
            futures = {}
            for i, (b, ids, vals) in _tasks(base, values, n_runs, cs, todo):
                futures[client.submit(_chunk_task, base_f, ids, vals, pure=False, key=f"papercd-chunk-{i}-"
                                      f"{os.getpid()}-{id(outp)}")] = i
            for fut in dist.as_completed(futures):
                frame = fut.result()
                i = futures[fut]
                _store_chunk(outp, i, frame, digest, n_runs, cs, prog, task, done)
                fut.release()
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()
