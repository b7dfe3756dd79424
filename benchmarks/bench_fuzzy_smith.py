"""Benchmark: FuzzyPIDSmith and FilteredSmithPI in closed loop on the paper's plant.

160 s at dt = ts = 0.01 s (16 001 steps), nominal plant ``1.14 / (2.43 s + 1)
e^{-8 s}``, unit setpoint step and the paper's -0.5 load step at 80 s, batch
of 1 and of 1000 loops. Prints wall time and ns per loop-step (wall time /
(steps x loops)); the PI baseline is the engine's own reference loop.
The project's target: no controller above 50 ns per loop-step at batch 1000.

Run: ``python benchmarks/bench_fuzzy_smith.py``
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

import papercd as pc

K, T, L = 1.14, 2.43, 8.0
T_END, DT = 160.0, 0.01
KP0, KI0, KD0 = 2.08, 0.55, 0.0  # Table 1


def controllers(batch: int) -> dict[str, Callable[[], pc.Controller]]:
    model = pc.FOPDT(K, T, L)
    kp = np.full(batch, KP0) if batch > 1 else KP0  # batched parameters, as a sweep would have
    simc = pc.tuning.simc_params(model)
    return {
        "PI (SIMC, reference)": lambda: pc.PI(simc["kp"], simc["ki"], ts=DT),
        "FilteredSmithPI (tf = l/2)": lambda: pc.FilteredSmithPI(kp, KI0, model, ts=DT),
        "FuzzyPIDSmith (table)": lambda: pc.FuzzyPIDSmith(kp, KI0, KD0, model, ts=DT),
        "FuzzyPIDSmith (exact)": lambda: pc.FuzzyPIDSmith(kp, KI0, KD0, model, ts=DT, fuzzy="exact"),
    }


def best_of(fn: Callable[[], object], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    n_steps = int(round(T_END / DT)) + 1
    print(f"{'controller':32s} {'batch':>6s} {'wall [s]':>10s} {'ns/loop-step':>14s}")
    for batch in (1, 1000):
        plant = pc.FOPDT(np.full(batch, K) if batch > 1 else K, T, L)
        for name, make in controllers(batch).items():
            if "exact" in name and batch > 1:
                repeat = 1
            else:
                repeat = 3
            ctrl = make()

            def run() -> pc.SimResult:
                return pc.simulate(plant, ctrl, T_END, DT, disturbance=pc.Step(80, -0.5))

            res = run()  # warm-up; also a sanity check that the loop is stable
            if np.any(res.unstable):
                raise RuntimeError(f"{name} went unstable in the benchmark loop")
            sec = best_of(run, repeat)
            print(f"{name:32s} {batch:6d} {sec:10.3f} {sec / (n_steps * batch) * 1e9:14.1f}")


if __name__ == "__main__":
    main()
