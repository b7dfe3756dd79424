"""Buffer reuse (issue 15): what each way of keeping large arrays between runs is worth, in one run.

papercd's one mechanism is the record cache of :mod:`papercd.sim._records`:
``simulate`` takes its records from it, and the pages of a dropped result go
back to it. Against it, in interleaved rounds (best of each), on one core:

* ``simulate()`` at batch 1000 (M-PADRC, 160 s at dt = 0.01 s, a loop that
  drops each result), with the cache, with the cache off (fresh pages every
  call), and with the caller's own arrays passed as ``out=`` (the floor);
* a sweep chunk (:func:`papercd.app.sweep._simulate_chunk`, 2000 runs of
  ``examples/sweep_mpadrc.toml`` in batches of 1000) as shipped, with its
  records from the cache (no ``out=``), and with a consumer-owned pool (the
  same arrays handed to every batch through ``out=``);
* the tuner (:func:`papercd.tune`, M-PADRC, budget 120: generations of
  candidates x 9 plants, 2401 steps), the same three ways;
* the compiled kernels' delay-line scratch (6.4 MB per line at batch 1000):
  as shipped, a per-thread pool kept for the thread's life, the record cache,
  and fresh ``np.empty`` every run.

Each figure is the least over interleaved rounds: wall time, CPU time of the
process (user + system: on a shared host the wall time also counts the wait
for a core, CPU time does not) with its system part, and minor page faults
(the first touch of fresh pages, which is what a buffer kept for reuse saves).
Ratios (CPU) are against the first variant of each block, in the same run.

Run: ``python benchmarks/bench_buffers.py [--rounds 5]``
"""

from __future__ import annotations

import argparse
import resource
import threading
import time
import tomllib
from pathlib import Path

import numpy as np

import papercd as pc
from papercd.control.mpadrc import MPADRC
from papercd.sim import engine, fast, set_record_cache
from papercd.sim import _records

ROOT = Path(__file__).resolve().parents[1]
K, T, L = 1.14, 2.43, 8.0
T_END, DT, B = 160.0, 0.01, 1000
STEPS = int(round(T_END / DT)) + 1


def _loop(out=None):
    ctrl = MPADRC(b0=2 * K / T, wc=np.full(B, 0.3), wo=1.0, model=pc.FOPDT(K, T, L), pm=4.0, tf=8.0, ts=DT)
    plants = pc.FOPDT(np.linspace(0.9, 1.4, B), T, L)
    return pc.simulate(plants, ctrl, T_END, DT, disturbance=pc.Step(80.0, -0.5), backend="numba", out=out)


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


def _records_from(fn, pool: bool):
    # one wrapper (and so one pool) for the whole benchmark: a pool kept for the process's life,
    # as the sweep's per-thread records and the tuner's were
    wrapped = _Simulate(engine.simulate, pool)

    def run():
        engine.simulate = wrapped
        try:
            return fn()
        finally:
            engine.simulate = wrapped.original
    return run


def _scratch_fresh(slot: str, n: int) -> np.ndarray:
    return np.empty(n)


def _scratch_cache(slot: str, n: int) -> np.ndarray:
    return _records.empty_record((n,))


_POOL = threading.local()


def _scratch_thread_pool(slot: str, n: int) -> np.ndarray:
    pool = _POOL.__dict__.setdefault("pool", {})
    a = pool.get(slot)
    if a is None or a.size < n:
        a = pool[slot] = np.empty(n)
    return a[:n]


def _with_scratch(variant):
    def run():
        saved, fast._scratch = fast._scratch, variant
        try:
            _loop(out=OUT)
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


def _rounds(variants: dict, rounds: int) -> dict[str, tuple[float, ...]]:
    """The best (least) of each figure over interleaved rounds."""
    best = {k: (np.inf,) * 4 for k in variants}
    for _ in range(rounds):
        for name, fn in variants.items():
            best[name] = tuple(min(a, b) for a, b in zip(best[name], _timed(fn)))
    return best


def _print(title: str, best: dict[str, tuple[float, ...]], per: float) -> None:
    print(f"\n{title}")
    print(f"  {'':60s} {'wall s':>8s} {'CPU s':>8s} {'sys s':>7s} {'CPU ns/step':>12s} {'faults':>9s} {'CPU x':>6s}")
    ref = next(iter(best.values()))[1]
    for name, (wall, cpu, sys_s, faults) in best.items():
        print(f"  {name:60s} {wall:8.3f} {cpu:8.3f} {sys_s:7.3f} {cpu / per * 1e9:12.2f} {faults:9.0f} "
              f"{cpu / ref:6.2f}")


OUT = (np.empty((STEPS, B)), np.empty((STEPS, B)))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    _loop(out=OUT)  # compile

    def dropped():
        _loop()

    def cache_off():
        old = set_record_cache(0)
        try:
            _loop()
        finally:
            set_record_cache(old)

    best = _rounds({"record cache (result dropped each call)": dropped, "record cache off (fresh pages)": cache_off,
                    "caller's arrays through out=": lambda: _loop(out=OUT)}, args.rounds)
    _print("simulate(), batch 1000, 16001 steps (ns per loop-step)", best, STEPS * B)

    from papercd.app.sweep import _simulate_chunk, sweep_runs

    cfg = tomllib.loads((ROOT / "examples" / "sweep_mpadrc.toml").read_text())
    cfg["sweep"]["runs"] = 2000
    names, values = sweep_runs(cfg)
    base = {k: v for k, v in cfg.items() if k != "sweep"}
    ids = np.arange(2000)

    def chunk():
        _simulate_chunk(base, ids, values)

    chunk()
    best = _rounds({"sweep chunk as shipped": chunk,
                    "sweep chunk, records from the record cache": _records_from(chunk, pool=False),
                    "sweep chunk, a consumer-owned pool through out=": _records_from(chunk, pool=True)}, args.rounds)
    _print("sweep chunk, 2000 runs (2 batches of 1000; ns per loop-step)", best, STEPS * 2000)

    def tuner():
        pc.tune("mpadrc", pc.FOPDT(K, T, L), budget=120, seed=1)

    tuner()
    best = _rounds({"tune() as shipped": tuner, "tune(), records from the record cache": _records_from(tuner, False),
                    "tune(), a consumer-owned pool through out=": _records_from(tuner, True)},
                   max(2, args.rounds // 2))
    _print("tune('mpadrc', budget=120) (ns column: the whole call)", best, 1.0)

    best = _rounds({"kernel scratch from fast._scratch (as shipped)": _with_scratch(fast._scratch),
                    "kernel scratch: a per-thread pool kept for the thread's life": _with_scratch(_scratch_thread_pool),
                    "kernel scratch: from the record cache": _with_scratch(_scratch_cache),
                    "kernel scratch: fresh np.empty every run": _with_scratch(_scratch_fresh)}, args.rounds)
    _print("kernel delay-line scratch, simulate(out=) at batch 1000 (ns per loop-step)", best, STEPS * B)
    print(f"\nrecord cache: {_records.record_cache_info()}")


if __name__ == "__main__":
    main()
