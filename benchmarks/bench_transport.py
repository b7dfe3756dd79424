"""Compiled loops on a varying-speed plant (papercd.sim.fast_transport) against the numpy engine.

The paper's plant ``1.14 / (2.43 s + 1) e^{-8 s}``, 160 s at ``dt = ts = 0.01``
(16 001 steps), a unit setpoint step and a -0.5 load step at 80 s; the machine
speed ramps 1.0 -> 0.9 (relative) from 40 s to 60 s, so the process dead time
follows the web (position-indexed transport delay line, shared mode). Loops:

* PI on the varying-speed plant;
* M-PADRC (filtered, fixed model delay) on the varying-speed plant;
* M-PADRC speed-scheduled (its model delay line follows the measured speed too);
* M-PADRC speed-scheduled on a constant-speed plant given a speed signal of 0.9;
* FilteredSmithPI and FuzzyPIDSmith (fuzzy table, and the exact inference;
  Table 1 gains, as in ``bench_fuzzy_smith.py``) on the varying-speed plant
  (their internal models keep the nominal delay). The exact inference's numpy
  path is not run at batch 1000 (about 7 us per loop-step: over 100 s).

Reported: ns per loop-step (one loop advanced by one step, the whole
``pc.simulate`` call), best of a few runs, at batch 1 and 1000, and the ratio
numpy / numba. Target: <= 50 ns per loop-step at batch 1000. Nothing is
asserted. Run: ``python benchmarks/bench_transport.py``
"""

from __future__ import annotations

import time

import numpy as np

import papercd as pc

K, T, L = 1.14, 2.43, 8.0
T_END, DT = 160.0, 0.01
N = int(round(T_END / DT)) + 1


def ramp(t):
    return np.interp(t, [0.0, 40.0, 60.0, 1e9], [1.0, 1.0, 0.9, 0.9])


def cases(batch: int) -> dict:
    model = pc.FOPDT(K, T, L)
    b0 = np.full(batch, 2 * K / T)  # batched parameters, as in bench_controllers.py
    return {
        "PI, varying speed": (lambda: pc.PI(np.full(batch, 0.133), 0.0547, DT, u_min=-5, u_max=5), ramp),
        "M-PADRC filtered, varying speed": (lambda: pc.MPADRC(b0, 0.3, 0.96, model, 6.58, 8.0, DT, u_min=-5,
                                                              u_max=5), ramp),
        "M-PADRC speed-scheduled, varying speed": (lambda: pc.MPADRC(b0, 0.3, 0.96, model, 6.58, 8.0, DT,
                                                                     speed_scheduled=True, u_min=-5, u_max=5), ramp),
        "M-PADRC speed-scheduled, constant 0.9": (lambda: pc.MPADRC(b0, 0.3, 0.96, model, 6.58, 8.0, DT,
                                                                    speed_scheduled=True, u_min=-5, u_max=5), 0.9),
        "FilteredSmithPI, varying speed": (lambda: pc.FilteredSmithPI(np.full(batch, 2.08), 0.55, model, DT, u_min=-5,
                                                                      u_max=5), ramp),
        "FuzzyPIDSmith (table), varying speed": (lambda: pc.FuzzyPIDSmith(np.full(batch, 2.08), 0.55, 0.0, model, DT,
                                                                          u_min=-5, u_max=5), ramp),
        "FuzzyPIDSmith (exact), varying speed": (lambda: pc.FuzzyPIDSmith(np.full(batch, 2.08), 0.55, 0.0, model, DT,
                                                                          u_min=-5, u_max=5, fuzzy="exact"), ramp),
    }


def best(make, speed, backend: str, repeat: int) -> float:
    plant = pc.FOPDT(K, T, L)
    out = np.inf
    for _ in range(repeat):
        c = make()
        t0 = time.perf_counter()
        res = pc.simulate(plant, c, T_END, DT, disturbance=pc.Step(80.0, -0.5), speed=speed, backend=backend)
        out = min(out, time.perf_counter() - t0)
    assert not np.any(res.unstable)  # a diverging loop would time overflow handling
    return out


def main() -> None:
    print(f"160 s at dt = ts = {DT} ({N} steps), speed ramp 1.0 -> 0.9 over 40-60 s; ns per loop-step")
    print(f"{'loop':42s} {'batch':>6s} {'numpy':>10s} {'numba':>10s} {'numpy/numba':>12s}")
    for batch in (1, 1000):
        for name, (make, speed) in cases(batch).items():
            best(make, speed, "numba", 1)  # compile / load the cache
            nb = best(make, speed, "numba", 5)
            scale = 1e9 / (N * batch)
            if "exact" in name and batch == 1000:  # numpy: about 7 us per loop-step, over 100 s; not run
                print(f"{name:42s} {batch:6d} {'not run':>10s} {nb * scale:10.1f} {'':>12s}", flush=True)
                continue
            npy = best(make, speed, "numpy", 1 if batch == 1000 else 2)
            print(f"{name:42s} {batch:6d} {npy * scale:10.1f} {nb * scale:10.1f} {npy / nb:11.1f}x", flush=True)


if __name__ == "__main__":
    main()
