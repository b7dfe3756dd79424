"""Closed-loop cost of the ADRC family (and PI for reference) with ``pc.simulate``.

Each controller runs on the paper's plant ``1.14 / (2.43 s + 1) e^{-8 s}`` for
160 s at ``dt = ts = 0.01`` (16 001 steps), with batch 1 and 1000, and the
wall time is reported as nanoseconds per loop-step (one loop advanced by one
step, plant simulation and engine included). The speed-scheduled M-PADRC
runs on a plant whose speed varies (+-10 %), so its plant and its internal
model both use the position-indexed transport delay line; "PI, varying
speed" is the same plant with PI, to separate the plant's cost. The rows
"observer recorded" run ``simulate(..., observer=True)``: the cost of
recording the ESO beside the same controller without it. Run::

    python3 benchmarks/bench_controllers.py [--batch 1 1000] [--repeat 3] [--backend numpy]

This is a benchmark, not a test: nothing is asserted. The target is under
50 ns per loop-step at batch 1000.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import papercd as pc

K, T, L = 1.14, 2.43, 8.0
TS = 0.01
T_END = 160.0


def controllers(batch: int) -> dict[str, pc.Controller]:
    """Stable, detuned settings (the speed does not depend on the values); batched parameters."""
    model = pc.FOPDT(K, T, L)
    b0 = np.full(batch, 2 * K / T)
    return {
        "PI (reference)": pc.PI(np.full(batch, 0.133), 0.0547, TS, u_min=-5, u_max=5),
        "LADRC": pc.LADRC(b0, 0.3, 0.96, TS, u_min=-5, u_max=5),
        "DelayedInputADRC": pc.DelayedInputADRC(b0, 0.3, 0.96, L, TS, u_min=-5, u_max=5),
        "PADRC": pc.PADRC(b0, 0.5, 1.6, model, TS, u_min=-5, u_max=5),
        "MPADRC filtered": pc.MPADRC(b0, 0.3, 0.96, model, 6.58, 8.0, TS, u_min=-5, u_max=5),
        "MPADRC weighted": pc.MPADRC(b0, 0.3, 0.96, model, 6.58, 8.0, TS, feedback="weighted", u_min=-5, u_max=5),
        "PI, varying speed": pc.PI(np.full(batch, 0.133), 0.0547, TS, u_min=-5, u_max=5),
        "MPADRC speed-scheduled": pc.MPADRC(b0, 0.3, 0.96, model, 6.58, 8.0, TS, speed_scheduled=True,
                                            u_min=-5, u_max=5),
        # the order-n family (issue 22): b0 of LADRC2 as its tests' 30 K / (T L)
        "LADRC2": pc.LADRC2(np.full(batch, 30 * K / (T * L)), 0.3, 2.4, TS, u_min=-5, u_max=5),
        "LADRC2, observer recorded": pc.LADRC2(np.full(batch, 30 * K / (T * L)), 0.3, 2.4, TS, u_min=-5, u_max=5),
        "NLADRC": pc.NLADRC(np.full(batch, 0.94), 0.3, 1.0, TS, delta=0.1, u_min=-5, u_max=5),
        "NLADRC, observer recorded": pc.NLADRC(np.full(batch, 0.94), 0.3, 1.0, TS, delta=0.1, u_min=-5, u_max=5),
        "NLADRC order 2 + TD": pc.NLADRC(np.full(batch, 30 * K / (T * L)), 0.3, 2.4, TS, order=2, delta=0.1,
                                         td=True, u_min=-5, u_max=5),
        "PNLADRC": pc.PNLADRC(np.full(batch, 0.94), 0.3, 1.0, model, TS, delta=0.2, u_min=-5, u_max=5),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 1000])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--backend", default="numpy", help="engine backend (numpy: the controllers' own step code)")
    args = ap.parse_args()
    import inspect

    # older engines have no backend switch: they always run the numpy path
    backend = {"backend": args.backend} if "backend" in inspect.signature(pc.simulate).parameters else {}
    plant = pc.FOPDT(K, T, L)
    n = int(round(T_END / TS)) + 1
    speed = 1.0 + 0.1 * np.sin(2 * np.pi * np.arange(n) * TS / 80.0)  # only for the scheduled one
    a, b = np.random.rand(1000), np.random.rand(1000)
    t0 = time.perf_counter()
    for _ in range(20000):
        a * b
    mul = (time.perf_counter() - t0) / 20000 * 1e6
    # the machine's speed for numpy dispatch: the numpy path costs a few dozen such operations per step
    print(f"backend: {args.backend}; best of {args.repeat}; 160 s at dt = ts = 0.01 ({n} steps); "
          f"one 1000-element multiply: {mul:.2f} us")
    print(f"{'controller':28s} {'batch':>6s} {'ns/loop-step':>13s} {'us/step':>9s}")
    for batch in args.batch:
        for name, c in controllers(batch).items():
            kw = {"speed": speed} if "speed" in name else {}
            if "observer" in name:
                kw["observer"] = True
            kw.update(backend)
            best = np.inf
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                res = pc.simulate(plant, c, T_END, TS, **kw)
                best = min(best, time.perf_counter() - t0)
            assert not np.any(res.unstable), name  # a diverging loop would time overflow handling
            print(f"{name:28s} {batch:6d} {best / (n * batch) * 1e9:13.1f} {best / n * 1e6:9.2f}")


if __name__ == "__main__":
    main()
