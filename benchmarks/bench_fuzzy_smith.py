"""Benchmark: FuzzyPIDSmith and FilteredSmithPI in closed loop on the paper's plant.

160 s at dt = ts = 0.01 s (16 001 steps), nominal plant ``1.14 / (2.43 s + 1)
e^{-8 s}``, unit setpoint step and the paper's -0.5 load step at 80 s, batch
of 1 and of 1000 loops (batched ``kp``, as a sweep would have). Prints wall
time and ns per loop-step (wall time / (steps x loops)).

Every row runs the per-sample engine (``simulate(..., backend="numpy")``), so
the PI row is the engine's own cost with the cheapest controller, like for
like; the engine's whole-loop compiled path (:mod:`papercd.sim.fast`) is a
separate matter with its own benchmark.
FuzzyPIDSmith's own per-sample arithmetic runs either as one compiled loop
(``backend="numba"``) or as numpy array operations (``backend="numpy"``);
``fuzzy="exact"`` evaluates the exact inference every sample.

A second table runs the same Smith-type loops on the whole-loop compiled path
(``simulate(..., backend="numba")``, :mod:`papercd.sim.fast`) and prints its
speed-up over the per-sample numpy rows of the first table (measured in the
same run), the exact inference included.
The project's target: no controller above 50 ns per loop-step at batch 1000.

Run: ``python benchmarks/bench_fuzzy_smith.py``
"""

from __future__ import annotations

import inspect
from typing import Callable

import numpy as np

import papercd as pc
from _timing import best_of

K, T, L = 1.14, 2.43, 8.0
T_END, DT = 160.0, 0.01
KP0, KI0, KD0 = 2.08, 0.55, 0.0  # Table 1
# the per-sample engine for every row (older engines have no backend argument)
ENGINE = {"backend": "numpy"} if "backend" in inspect.signature(pc.simulate).parameters else {}


def controllers(batch: int) -> dict[str, Callable[[], pc.Controller]]:
    model = pc.FOPDT(K, T, L)
    kp = np.full(batch, KP0) if batch > 1 else KP0
    simc = pc.tuning.simc_params(model)
    return {
        "PI (SIMC, reference)": lambda: pc.PI(simc["kp"], simc["ki"], ts=DT),
        "FilteredSmithPI (tf = l/2)": lambda: pc.FilteredSmithPI(kp, KI0, model, ts=DT),
        "FuzzyPIDSmith (table, numba)": lambda: pc.FuzzyPIDSmith(kp, KI0, KD0, model, ts=DT, backend="numba"),
        "FuzzyPIDSmith (table, numpy)": lambda: pc.FuzzyPIDSmith(kp, KI0, KD0, model, ts=DT, backend="numpy"),
        "FuzzyPIDSmith (exact, numba)": lambda: pc.FuzzyPIDSmith(kp, KI0, KD0, model, ts=DT, fuzzy="exact",
                                                                 backend="numba"),
        "FuzzyPIDSmith (exact, numpy)": lambda: pc.FuzzyPIDSmith(kp, KI0, KD0, model, ts=DT, fuzzy="exact",
                                                                 backend="numpy"),
    }


#: whole-loop compiled rows: name -> the first table's row it is compared with
WHOLE_LOOP = {"FilteredSmithPI (tf = l/2)": "FilteredSmithPI (tf = l/2)",
              "FuzzyPIDSmith (table)": "FuzzyPIDSmith (table, numpy)",
              "FuzzyPIDSmith (exact)": "FuzzyPIDSmith (exact, numpy)"}



def _timed(plant: pc.FOPDT, ctrl: pc.Controller, name: str, repeat: int, **engine: str) -> float:
    def run() -> pc.SimResult:
        return pc.simulate(plant, ctrl, T_END, DT, disturbance=pc.Step(80, -0.5), **engine)

    res = run()  # warm-up (numba compilation); also checks the loop is stable
    if np.any(res.unstable):
        raise RuntimeError(f"{name} went unstable in the benchmark loop")
    return best_of(run, repeat)


def main() -> None:
    n_steps = int(round(T_END / DT)) + 1
    per_sample: dict[tuple[str, int], float] = {}
    print(f"{'controller (per-sample engine)':32s} {'batch':>6s} {'wall [s]':>10s} {'ns/loop-step':>14s}")
    for batch in (1, 1000):
        plant = pc.FOPDT(np.full(batch, K) if batch > 1 else K, T, L)
        for name, make in controllers(batch).items():
            slow = "exact, numpy" in name and batch > 1
            sec = per_sample[name, batch] = _timed(plant, make(), name, 1 if slow else 3, **ENGINE)
            print(f"{name:32s} {batch:6d} {sec:10.3f} {sec / (n_steps * batch) * 1e9:14.1f}", flush=True)
    if ENGINE:  # an engine with the whole-loop compiled path
        print(f"\n{'whole loop compiled':32s} {'batch':>6s} {'wall [s]':>10s} {'ns/loop-step':>14s} "
              f"{'vs per-sample numpy':>20s}")
        for batch in (1, 1000):
            plant = pc.FOPDT(np.full(batch, K) if batch > 1 else K, T, L)
            makers = controllers(batch)
            for name, ref in WHOLE_LOOP.items():
                sec = _timed(plant, makers[ref](), name, 3, backend="numba")
                ratio = per_sample[ref, batch] / sec
                print(f"{name:32s} {batch:6d} {sec:10.3f} {sec / (n_steps * batch) * 1e9:14.1f} {ratio:19.1f}x",
                      flush=True)


if __name__ == "__main__":
    main()
