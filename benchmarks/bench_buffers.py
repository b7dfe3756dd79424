"""Buffer reuse (issue 15): what each way of keeping large arrays between runs is worth, in one run.

papercd's one mechanism is the record cache of :mod:`papercd.sim._records`:
``simulate`` takes its records from it, and the pages of a dropped result go
back to it. Each block compares, in interleaved rounds on one core, the code
as shipped (records from the cache) with fresh pages for every call (what
``set_record_cache(0)`` gives, without emptying the cache the other variants
reuse) and with a consumer-owned pool (the same arrays handed to every call
through ``out=``, as the sweep's per-thread records and the tuner's were):

* ``simulate()`` at batch 1000 (M-PADRC, 160 s at dt = 0.01 s, a loop that
  drops each result); the pool here is the caller's own arrays (the floor);
* a sweep chunk (:func:`papercd.app.sweep._simulate_chunk`, 2000 runs of
  ``examples/sweep_mpadrc.toml`` in batches of 1000);
* the tuner (:func:`papercd.tune`, M-PADRC, budget 120: generations of
  candidates x 9 plants, 2401 steps);
* the compiled kernels' delay-line scratch (``fast._scratch``), with the
  records passed as ``out=``: at batch 1000 (6.4 MB per line) and at batch
  8000 (51 MB per line, 20 s), each as shipped (the record cache), a
  per-thread pool kept for the thread's life, and fresh ``np.empty``;
* the sweep workers' glibc settings (``papercd.app.sweep._MALLOC_ENV``: no
  mmap, no trimming): a sweep chunk in a child process with them and with
  glibc's defaults (both single-threaded BLAS, as the workers are).

Each figure is the least over interleaved rounds: wall time, CPU time of the
process (user + system: on a shared host the wall time also counts the wait
for a core, CPU time does not) with its system part, and minor page faults
(the first touch of fresh pages, which is what a buffer kept for reuse saves).
Ratios (CPU) are against the first variant of each block, in the same run.

Run: ``python benchmarks/bench_buffers.py [--rounds 5] [--blocks simulate,sweep,tune,scratch,malloc]``
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import numpy as np

import papercd as pc
from papercd.control.mpadrc import MPADRC
from papercd.sim import _records, engine, fast

ROOT = Path(__file__).resolve().parents[1]
K, T, L = 1.14, 2.43, 8.0
T_END, DT, B = 160.0, 0.01, 1000
STEPS = int(round(T_END / DT)) + 1
# the large-batch scratch case: a delay line of 800 x 8000 samples (51 MB) is above glibc's
# largest mmap threshold (32 MiB), so a fresh one is mapped and first touched every run
B_BIG, T_BIG = 8000, 20.0
STEPS_BIG = int(round(T_BIG / DT)) + 1


def _loop(out=None, batch: int = B, t_end: float = T_END):
    ctrl = MPADRC(b0=2 * K / T, wc=np.full(batch, 0.3), wo=1.0, model=pc.FOPDT(K, T, L), pm=4.0, tf=8.0, ts=DT)
    plants = pc.FOPDT(np.linspace(0.9, 1.4, batch), T, L)
    return pc.simulate(plants, ctrl, t_end, DT, disturbance=pc.Step(min(80.0, t_end / 2), -0.5), backend="numba",
                       out=out)


class _Simulate:
    """``simulate`` with its records from a consumer-owned pool (``pool=True``: the same ``out=``
    arrays for every call of one shape) or from the record cache (``pool=False``: no ``out=``)."""

    def __init__(self, original, pool: bool):
        self.original, self.use_pool, self.pool = original, pool, threading.local()

    def __call__(self, plant, controller, t_end, dt, **kw):
        kw.pop("out", None)
        if not self.use_pool:
            return self.original(plant, controller, t_end, dt, **kw)
        n = engine.time_grid(t_end, dt, kw.get("t_start", 0.0)).size
        b = max(np.size(plant.gain), controller.batch_size)
        pool = self.pool.__dict__.setdefault("arrays", {})
        if (n, b) not in pool:
            pool.clear()  # one shape at a time, as the sweep's and the tuner's pools were
            pool[(n, b)] = (np.empty((n, b)), np.empty((n, b)))
        return self.original(plant, controller, t_end, dt, out=pool[(n, b)], **kw)


def _pooled(fn):
    # one wrapper (and so one pool) for the whole benchmark: a pool kept for the process's life,
    # as the sweep's per-thread records and the tuner's were
    wrapped = _Simulate(engine.simulate, pool=True)

    def run():
        engine.simulate = wrapped
        try:
            return fn()
        finally:
            engine.simulate = wrapped.original
    return run


def _fresh(fn):
    # fresh pages (np.empty) for the records, as with set_record_cache(0), but without emptying
    # the cache that the other variants reuse in the next round
    def run():
        saved, engine.empty_record = engine.empty_record, lambda shape: np.empty(shape)
        try:
            return fn()
        finally:
            engine.empty_record = saved
    return run


def _scratch_fresh(slot: str, n: int) -> np.ndarray:
    return np.empty(n)


_POOL = threading.local()


def _scratch_thread_pool(slot: str, n: int) -> np.ndarray:
    pool = _POOL.__dict__.setdefault("pool", {})
    a = pool.get(slot)
    if a is None or a.size < n:
        a = pool[slot] = np.empty(n)
    return a[:n]


def _with_scratch(variant, **loop):
    def run():
        saved, fast._scratch = fast._scratch, variant
        try:
            _loop(**loop)
        finally:
            fast._scratch = saved
    return run


def _timed(fn) -> tuple[float, float, float, float]:
    """Wall seconds, CPU seconds (user + system) and its system part, and minor page faults of one call.

    On a shared host the wall time waits for the CPU; CPU time and page faults do not.
    """
    r0 = resource.getrusage(resource.RUSAGE_SELF)
    t0 = time.perf_counter()
    fn()
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    sys_s = r1.ru_stime - r0.ru_stime
    return wall, (r1.ru_utime - r0.ru_utime) + sys_s, sys_s, float(r1.ru_minflt - r0.ru_minflt)


def _best(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, ...]:
    return tuple(min(x, y) for x, y in zip(a, b))


def _rounds(variants: dict, rounds: int) -> dict[str, tuple[float, ...]]:
    """The best (least) of each figure over interleaved rounds."""
    best = {k: (np.inf,) * 4 for k in variants}
    for _ in range(rounds):
        for name, fn in variants.items():
            best[name] = _best(best[name], _timed(fn))
    return best


def _print(title: str, best: dict[str, tuple[float, ...]], per: float | None) -> None:
    print(f"\n{title}")
    unit = "CPU ns/step" if per else ""
    print(f"  {'':62s} {'wall s':>8s} {'CPU s':>8s} {'sys s':>7s} {unit:>12s} {'faults':>9s} {'CPU x':>6s}")
    ref = next(iter(best.values()))[1]
    for name, (wall, cpu, sys_s, faults) in best.items():
        per_step = f"{cpu / per * 1e9:12.2f}" if per else " " * 12
        print(f"  {name:62s} {wall:8.3f} {cpu:8.3f} {sys_s:7.3f} {per_step} {faults:9.0f} {cpu / ref:6.2f}")


def _simulate_block(rounds: int) -> None:
    out = (np.empty((STEPS, B)), np.empty((STEPS, B)))
    best = _rounds({"as shipped: records from the record cache (result dropped)": _loop,
                    "fresh pages for every call (cache bypassed)": _fresh(_loop),
                    "the caller's own arrays through out= (the floor)": lambda: _loop(out=out)}, rounds)
    _print("simulate(), batch 1000, 16001 steps (ns per loop-step)", best, STEPS * B)


def _sweep_setup():
    from papercd.app.sweep import _simulate_chunk, sweep_runs

    cfg = tomllib.loads((ROOT / "examples" / "sweep_mpadrc.toml").read_text())
    cfg["sweep"]["runs"] = 2000
    _, values = sweep_runs(cfg)
    base = {k: v for k, v in cfg.items() if k != "sweep"}
    ids = np.arange(2000)

    def chunk():
        _simulate_chunk(base, ids, values)
    return chunk


def _sweep_block(rounds: int) -> None:
    chunk = _sweep_setup()
    chunk()
    best = _rounds({"as shipped: records from the record cache": chunk,
                    "fresh pages for every batch (cache bypassed)": _fresh(chunk),
                    "a consumer-owned pool through out=": _pooled(chunk)}, rounds)
    _print("sweep chunk, 2000 runs (2 batches of 1000; ns per loop-step)", best, STEPS * 2000)


def _tune_block(rounds: int) -> None:
    def tuner():
        pc.tune("mpadrc", pc.FOPDT(K, T, L), budget=120, seed=1)

    tuner()
    best = _rounds({"as shipped: records from the record cache": tuner,
                    "fresh pages for every generation (cache bypassed)": _fresh(tuner),
                    "a consumer-owned pool through out=": _pooled(tuner)}, max(2, rounds // 2))
    _print("tune('mpadrc', budget=120) (the whole call)", best, None)


def _scratch_block(rounds: int) -> None:
    for batch, t_end, steps, size in ((B, T_END, STEPS, "6.4 MB"), (B_BIG, T_BIG, STEPS_BIG, "51 MB")):
        loop = {"out": (np.empty((steps, batch)), np.empty((steps, batch))), "batch": batch, "t_end": t_end}
        _loop(**loop)  # compile / first touch
        best = _rounds({"as shipped: fast._scratch from the record cache": _with_scratch(fast._scratch, **loop),
                        "a per-thread pool kept for the thread's life": _with_scratch(_scratch_thread_pool, **loop),
                        "fresh np.empty every run": _with_scratch(_scratch_fresh, **loop)}, rounds)
        _print(f"kernel delay-line scratch ({size} per line), simulate(out=) at batch {batch}, {steps} steps "
               "(ns per loop-step)", best, steps * batch)
        del loop


def _child_chunk(calls: int) -> None:
    """In a child process: the best figures of ``calls`` sweep chunks after a first one, as JSON."""
    chunk = _sweep_setup()
    chunk()
    best = (np.inf,) * 4
    for _ in range(calls):
        best = _best(best, _timed(chunk))
    print(json.dumps(best))


def _malloc_block(rounds: int) -> None:
    from papercd.app.sweep import _MALLOC_ENV, _WORKER_ENV

    base = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    variants = {"the sweep workers' malloc settings (no mmap, no trimming)": {**base, **_WORKER_ENV, **_MALLOC_ENV},
                "glibc's defaults": {**base, **_WORKER_ENV}}
    best = {k: (np.inf,) * 4 for k in variants}
    for _ in range(max(2, rounds // 2)):
        for name, env in variants.items():
            proc = subprocess.run([sys.executable, __file__, "--child-chunk", "3"], env=env, capture_output=True,
                                  text=True, check=True)
            best[name] = _best(best[name], tuple(json.loads(proc.stdout.strip().splitlines()[-1])))
    _print("sweep chunk, 2000 runs, in a child process (ns per loop-step)", best, STEPS * 2000)


BLOCKS = {"simulate": _simulate_block, "sweep": _sweep_block, "tune": _tune_block, "scratch": _scratch_block,
          "malloc": _malloc_block}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--blocks", default=",".join(BLOCKS), help="comma-separated subset of: " + ", ".join(BLOCKS))
    ap.add_argument("--child-chunk", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child_chunk:
        _child_chunk(args.child_chunk)
        return
    unknown = set(args.blocks.split(",")) - set(BLOCKS)
    if unknown:
        ap.error(f"--blocks: unknown {', '.join(sorted(unknown))}; choose from {', '.join(BLOCKS)}")
    _loop(out=(np.empty((STEPS, B)), np.empty((STEPS, B))))  # compile
    for name, block in BLOCKS.items():
        if name in args.blocks.split(","):
            block(args.rounds)
    print(f"\nrecord cache: {_records.record_cache_info()}")


if __name__ == "__main__":
    main()
