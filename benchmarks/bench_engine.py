"""Engine benchmark (issue 2): one PI loop on the paper's plant, 160 s at dt = 0.01 s.

Measures, in one run, papercd's cost per step for a batch of 1 and per
loop-step for a batch of 1000, beside python-control's
``input_output_response`` and scipy's ``lsim`` on the same loop (dead time as
a Pade approximation of order 10, since neither has a real dead time), and
prints the ratios.

Run: ``python benchmarks/bench_engine.py``
"""

from __future__ import annotations


import control as ct
import numpy as np
from scipy import signal

import papercd as pc
from _timing import best_of

K, T, L = 1.14, 2.43, 8.0
T_END, DT = 160.0, 0.01
KC = T / (K * (L + L))  # SIMC with tau_c = l
KI = KC / T



def papercd_run(batch: int, backend: str | None = None):
    plant = pc.FOPDT(np.full(batch, K) if batch > 1 else K, T, L)
    ctrl = pc.PI(KC, KI, ts=DT)
    kw = {} if backend is None else {"backend": backend}
    return lambda: pc.simulate(plant, ctrl, T_END, DT, disturbance=pc.Step(80, -0.5), **kw)


def closed_loop_pade():
    num, den = ct.pade(L, 10)
    g = ct.tf([K], [T, 1]) * ct.tf(num, den)
    c = ct.tf([KC, KI], [1, 0])
    return ct.feedback(c * g, 1)


def main() -> None:
    n_steps = int(round(T_END / DT))
    t = np.linspace(0, T_END, n_steps + 1)
    r = np.ones_like(t)
    rows = []
    import importlib.util
    import inspect

    backends = [None]
    if "backend" in inspect.signature(pc.simulate).parameters:
        backends = ["numpy"] + (["numba"] if importlib.util.find_spec("numba") else [])
    for be in backends:
        for batch in (1, 1000):
            fn = papercd_run(batch, be)
            fn()  # warm-up (and numba compilation)
            sec = best_of(fn, 3 if batch == 1 else 2)
            rows.append((f"papercd ({be or 'numpy'}) batch {batch}", sec, sec / (n_steps * batch)))
    cl = closed_loop_pade()
    io_sys = ct.ss(cl)
    sec = best_of(lambda: ct.input_output_response(io_sys, t, r), 1)
    rows.append(("python-control input_output_response (Pade 10)", sec, sec / n_steps))
    ss = ct.ss(cl)
    lti = signal.StateSpace(ss.A, ss.B, ss.C, ss.D)
    sec = best_of(lambda: signal.lsim(lti, r, t), 3)
    rows.append(("scipy lsim (Pade 10)", sec, sec / n_steps))
    ref = {name: per for name, _, per in rows}
    ioref = ref["python-control input_output_response (Pade 10)"]
    lsimref = ref["scipy lsim (Pade 10)"]
    print(f"{'case':52s} {'wall [s]':>10s} {'ns/loop-step':>14s} {'vs io_resp':>12s} {'vs lsim':>10s}")
    for name, sec, per in rows:
        print(f"{name:52s} {sec:10.4f} {per * 1e9:14.1f} {ioref / per:12.0f}x {lsimref / per:9.1f}x")


if __name__ == "__main__":
    main()
