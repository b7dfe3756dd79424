"""Closed-loop metrics: numpy path against the compiled one-pass path, 1000 loops x 16,001 samples.

The record is a Monte Carlo batch of the paper's 160 s scenario at dt = 0.01 s
(M-PADRC, plant gain varied per loop, -0.5 load step at 80 s), with the
default two windows (tracking [0, 80), disturbance [80, 160]). Measured in
one run, best of a few:

* ``compute_metrics(..., backend="numpy")`` and ``backend="numba"`` (the
  whole call: validation, both windows, the pandas table);
* ``window_metrics`` of each window alone, both paths;
* the peer, for the IAE alone: ``scipy.integrate.trapezoid(np.abs(e), t,
  axis=0)`` over each window (e = r - y formed first, as a user would);
* the floor: a compiled kernel that only reads y and u once (the bytes the
  metrics cannot avoid);
* both paths against the record size (loops x samples), the measurement
  behind ``backend="auto"``'s threshold in ``papercd.sim.metrics``.

The two paths' results are compared in the same run (largest relative
difference per metric).

Run: ``python benchmarks/bench_metrics.py``
"""

from __future__ import annotations


import numba
import numpy as np
from scipy.integrate import trapezoid

import papercd as pc
from papercd.control.mpadrc import MPADRC
from papercd.sim import metrics as M
from papercd.sim.metrics import DEFAULT_WINDOWS, METRIC_NAMES, compute_metrics, window_metrics
from _timing import best_of

K, T, L = 1.14, 2.43, 8.0
T_END, DT = 160.0, 0.01
BATCH = 1000


def record(batch: int = BATCH) -> pc.SimResult:
    # a stable, illustrative M-PADRC (benchmarks/bench_fast.py), plant gain +/-20 % across loops
    gain = K * np.random.default_rng(0).uniform(0.8, 1.2, batch)
    ctrl = MPADRC(b0=2 * K / T, wc=np.full(batch, 0.3), wo=1.0, model=pc.FOPDT(K, T, L), pm=4.0, tf=8.0, ts=DT)
    return pc.simulate(pc.FOPDT(gain, T, L), ctrl, T_END, DT, disturbance=pc.Step(80.0, -0.5))



@numba.njit(cache=True, fastmath=False)
def _read_once(y, u, out):  # pragma: no cover - benchmark kernel
    n, b = y.shape
    for k in range(n):
        for j in range(b):
            out[j] += y[k, j] + u[k, j]


def trapezoid_iae(t, r, y) -> None:
    for t0, t1 in DEFAULT_WINDOWS:
        tol = 1e-6 * DT
        sel = (t >= t0 - tol) & ((t < t1 - tol) | (t1 >= t[-1] - tol))
        i0, i1 = np.flatnonzero(sel)[[0, -1]]
        e = r[i0:i1 + 1] - y[i0:i1 + 1]
        trapezoid(np.abs(e), t[i0:i1 + 1], axis=0)


def main() -> None:
    res = record()
    t, r, y, u = res.t, res.r, res.y, res.u
    n, b = y.shape
    print(f"record: {b} loops x {n} samples (y, u {y.nbytes / 1e6:.0f} MB each; r a shared column)")
    compute_metrics(t, r, y, u, backend="numba")  # compile / load the cache
    ls = n * b
    rows = []
    sec_np = best_of(lambda: compute_metrics(t, r, y, u, backend="numpy"), 3)
    sec_nb = best_of(lambda: compute_metrics(t, r, y, u, backend="numba"), 5)
    rows.append(("compute_metrics, numpy path, two windows", sec_np))
    rows.append(("compute_metrics, compiled path, two windows", sec_nb))
    for name, w in zip(("tracking", "disturbance"), DEFAULT_WINDOWS):
        rows.append((f"window_metrics {name} {w}, numpy",
                     best_of(lambda w=w: window_metrics(t, r, y, u, window=w, backend="numpy"), 3)))
        rows.append((f"window_metrics {name} {w}, compiled",
                     best_of(lambda w=w: window_metrics(t, r, y, u, window=w, backend="numba"), 5)))
    sec_tr = best_of(lambda: trapezoid_iae(t, r, y), 3)
    rows.append(("peer: scipy trapezoid(|r - y|, t), IAE only, two windows", sec_tr))
    acc = np.zeros(b)
    _read_once(y, u, acc)
    sec_floor = best_of(lambda: _read_once(y, u, acc), 5)
    rows.append(("floor: read y and u once (compiled)", sec_floor))

    print(f"{'case':62s} {'wall [ms]':>10s} {'ns/loop-sample':>15s} {'numpy / this':>13s}")
    for name, sec in rows:
        print(f"{name:62s} {sec * 1e3:10.1f} {sec / ls * 1e9:15.2f} {sec_np / sec:12.1f}x")
    print(f"compiled path: {sec_np / sec_nb:.1f}x the numpy path, {sec_tr / sec_nb:.1f}x scipy trapezoid for the "
          f"IAE alone, {sec_nb / sec_floor:.1f}x the read-once floor")

    a = compute_metrics(t, r, y, u, backend="numpy")
    c = compute_metrics(t, r, y, u, backend="numba")
    same_nan = all(np.array_equal(a[m].isna(), c[m].isna()) for m in METRIC_NAMES)
    diffs = {m: float(np.nanmax(np.abs(a[m] - c[m]) / np.maximum(np.abs(a[m]), 1e-300))) for m in METRIC_NAMES}
    print(f"paths agree: unstable flags equal {bool((a['unstable'] == c['unstable']).all())}, NaN patterns equal "
          f"{same_nan}; largest relative difference "
          + ", ".join(f"{m} {d:.1e}" for m, d in diffs.items() if d > 0) + "; every other metric bit for bit")

    # ---- both paths against the record size (backend="auto" switches at M._AUTO_MIN_SIZE)
    print()
    print(f"record size (two windows, compute_metrics); auto threshold {M._AUTO_MIN_SIZE:,} loop-samples")
    print(f"{'loops':>6s} {'samples':>8s} {'loop-samples':>13s} {'numpy [ms]':>11s} {'compiled [ms]':>14s} "
          f"{'ratio':>6s}")
    for bb, nn in ((1, 1001), (1, 16001), (4, 16001), (16, 16001), (64, 16001), (131, 16001), (256, 16001)):
        # contiguous records of that size, as simulate() returns them (r a shared column)
        ts, rs, ys, us = t[:nn], r[:nn, :1], np.ascontiguousarray(y[:nn, :bb]), np.ascontiguousarray(u[:nn, :bb])
        win = ((0.0, ts[nn // 2]), (ts[nn // 2], ts[-1]))
        p = best_of(lambda: compute_metrics(ts, rs, ys, us, windows=win, backend="numpy"), 5)
        q = best_of(lambda: compute_metrics(ts, rs, ys, us, windows=win, backend="numba"), 5)
        print(f"{bb:6d} {nn:8d} {bb * nn:13,d} {p * 1e3:11.2f} {q * 1e3:14.2f} {p / q:5.1f}x")
    mul = np.ones(1000)
    print(f"(one 1000-element numpy multiply: {best_of(lambda: mul * mul, 200) * 1e6:.2f} us)")


if __name__ == "__main__":
    main()
