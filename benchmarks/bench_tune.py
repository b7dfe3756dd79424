"""Tuner benchmark (issue 4): ``pc.tune("mpadrc", paper_plant)`` with the default uncertainty set.

Prints the wall time, the candidates simulated, the frequency-domain checks,
the simulated loop-steps (candidates x plants x steps) and the result.
Target: under 60 s on 2 cores with the default budget.

Run: ``python benchmarks/bench_tune.py [kind ...]`` (default ``mpadrc``).
"""

from __future__ import annotations

import sys
import time

import numpy as np

import papercd as pc


def main(kinds: list[str]) -> None:
    plant = pc.FOPDT(1.14, 2.43, 8.0)
    # warm-up: imports and the compiled engine's first call are not part of the tuner's cost
    pc.simulate(plant, pc.PI(0.1, 0.05, ts=0.05), t_end=1.0, dt=0.05)
    for kind in kinds:
        t0 = time.perf_counter()
        res = pc.tune(kind, plant)
        wall = time.perf_counter() - t0
        r = res.report
        print(f"tune({kind!r}): {wall:.1f} s wall, {r.evaluations} candidates simulated, "
              f"{r.margin_checks} frequency-domain checks, {r.loop_steps:,} loop-steps "
              f"({r.loop_steps / wall / 1e6:.2f} M loop-steps/s)")
        print(f"  feasible={res.feasible}: {res.message}")
        print(f"  params: { {k: round(v, 4) if isinstance(v, float) else v for k, v in res.params.items()} }")
        print(f"  Ms per plant: {np.round(r.ms, 3).tolist()}  (continuous: {np.round(r.ms_continuous, 3).tolist()})")
        print(f"  DM per plant [s]: {np.round(r.dm, 2).tolist()}")
        print(f"  IAE per plant: {np.round(r.iae, 2).tolist()}; TV max {np.max(r.tv):.3g} "
              f"(bound {res.settings['tv_max']:.3g})")


if __name__ == "__main__":
    main(sys.argv[1:] or ["mpadrc"])
