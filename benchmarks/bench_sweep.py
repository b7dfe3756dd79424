"""Sweeps (issue 7): 100,000 closed-loop M-PADRC runs of the paper's 160 s scenario, and the Dask overhead.

1. ``examples/sweep_mpadrc.toml`` as shipped (100,000 random runs: process gain,
   lag and dead time, machine speed and load step vary; 160 s at dt = 0.01 s,
   chunks of 2000) on the local process pool with 2 workers. Target: <= 60 s
   wall time on 2 cores.
2. A smaller sweep of the same scenario (4,000 runs, chunks of 500) on the
   local pool, on a running Dask ``LocalCluster`` (2 worker processes, one
   thread each, reached through its scheduler address as a remote cluster
   would be) and with ``dask_local=True`` (cluster start-up included); the
   difference per run is the overhead of the Dask path.

Run: ``python benchmarks/bench_sweep.py [--runs N]`` (default 100,000).
"""

from __future__ import annotations

import argparse
import copy
import os
import shutil
import tempfile
import time
import tomllib
from pathlib import Path

from papercd.sim.sweep import load_sweep, run_sweep

HERE = Path(__file__).resolve().parent
CONFIG = HERE.parent / "examples" / "sweep_mpadrc.toml"


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100_000)
    ap.add_argument("--small", type=int, default=4_000)
    args = ap.parse_args()
    cfg = tomllib.loads(CONFIG.read_text())
    tmp = Path(tempfile.mkdtemp(prefix="papercd-bench-sweep-"))
    print(f"cores: {os.cpu_count()}, config: {CONFIG.name} (160 s at dt = 0.01 s, M-PADRC)")
    try:
        # warm the compiled kernels' on-disk cache so no worker pays for compilation
        warm = copy.deepcopy(cfg)
        warm["sweep"].update(runs=4, chunk_size=4)
        run_sweep(warm, tmp / "warm", workers=1, progress=False)

        big = copy.deepcopy(cfg)
        big["sweep"]["runs"] = args.runs
        sec = timed(lambda: run_sweep(big, tmp / "big", workers=2, progress=False))
        n = len(load_sweep(tmp / "big"))
        steps = n * 16_000
        print()
        print(f"{'sweep':44s} {'runs':>8s} {'wall [s]':>9s} {'runs/s':>8s} {'us/run':>8s} {'ns/loop-step':>13s}")
        print(f"{'local pool, 2 workers (target <= 60 s)':44s} {n:8d} {sec:9.1f} {n / sec:8.0f} "
              f"{sec / n * 1e6:8.1f} {sec * 2 / steps * 1e9:13.1f}  (per core)")

        from distributed import LocalCluster

        small = copy.deepcopy(cfg)
        small["sweep"].update(runs=args.small, chunk_size=500)
        rows = []
        t_pool = timed(lambda: run_sweep(small, tmp / "pool", workers=2, progress=False))
        rows.append(("local pool, 2 workers", t_pool))
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
            # warm the workers (imports, kernel cache) outside the timing
            run_sweep(warm, tmp / "dwarm", scheduler=cl.scheduler_address, progress=False)
            t_dask = timed(lambda: run_sweep(small, tmp / "dask", scheduler=cl.scheduler_address, progress=False))
        rows.append(("Dask, running LocalCluster (2 workers)", t_dask))
        t_local = timed(lambda: run_sweep(small, tmp / "dlocal", dask_local=True, workers=2, progress=False))
        rows.append(("Dask, dask_local=True (start-up included)", t_local))
        print()
        print(f"{'path':44s} {'runs':>8s} {'wall [s]':>9s} {'us/run':>8s} {'overhead/run vs pool':>22s}")
        for name, sec in rows:
            print(f"{name:44s} {args.small:8d} {sec:9.2f} {sec / args.small * 1e6:8.1f} "
                  f"{(sec - t_pool) / args.small * 1e6:19.1f} us")
        same = load_sweep(tmp / "pool").equals(load_sweep(tmp / "dask"))
        print(f"pool and Dask datasets identical: {same}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
