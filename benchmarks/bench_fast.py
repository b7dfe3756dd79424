"""Compiled closed loop (issue 7): M-PADRC on the paper's plant, 160 s at dt = 0.01 s.

Measures in one run, and prints as tables with ratios:

* papercd's compiled path (``backend="numba"``) at batch 1000 (ns per
  loop-step: the whole ``simulate`` call as a loop calls it, each result
  dropped before the next, so its records come from the record cache; the
  same with the cache off, so every record is fresh pages; with its records
  reused through ``out=``; and the kernel alone), at batch 1,
  and the other batch layout ("batch outside, time inside": 16 calls of 64
  loops, each running the whole horizon);
* the numpy path at batch 1 and 1000;
* python-control's ``input_output_response`` on the same loop built from
  interconnected LTI systems (plant and M-PADRC's continuous linear form,
  both dead times as ``control.pade(8, 10)``);
* the floor: the loop's arithmetic (flops counted from the kernel source)
  and the memory traffic it cannot avoid (the two records and the two delay
  lines), measured here by kernels that only move that data.

Targets (issue 7): <= 10 ns per loop-step at batch 1000 on one core, and
>= 10,000x faster per loop-step than ``input_output_response``. The last
block repeats papercd and python-control in interleaved rounds and counts how
often each target is met (the host's speed moves within minutes).

Run: ``python benchmarks/bench_fast.py``
"""

from __future__ import annotations

import resource
import time
import warnings

import control as ct
import numba
import numpy as np

import papercd as pc
from papercd.control.mpadrc import MPADRC
from papercd.sim import fast
from _timing import best_of, kernel_args

K, T, L = 1.14, 2.43, 8.0
T_END, DT = 160.0, 0.01
N_STEPS = int(round(T_END / DT))
# A stable, illustrative M-PADRC (the paper's Table 1 values are unstable, docs/controllers.md;
# a diverging loop would time NaN arithmetic).
B0, WC, WO, PM, TF = 2 * K / T, 0.3, 1.0, 4.0, 8.0


def controller(batch: int) -> MPADRC:
    wc = WC if batch == 1 else np.full(batch, WC)
    return MPADRC(b0=B0, wc=wc, wo=WO, model=pc.FOPDT(K, T, L), pm=PM, tf=TF, ts=DT)


def run(batch: int, backend: str, out=None) -> pc.SimResult:
    return pc.simulate(pc.FOPDT(K, T, L), controller(batch), T_END, DT, disturbance=pc.Step(80.0, -0.5),
                       backend=backend, out=out)



def kernel_time(batch: int, repeat: int = 3) -> tuple[float, float]:
    """(fresh records, pre-faulted records) seconds of the ADRC kernel alone."""
    orig = fast._adrc_kernel
    args = kernel_args(lambda: run(batch, "numba"))
    fresh = []
    warm = []
    for _ in range(repeat):
        a = [x.copy() if isinstance(x, np.ndarray) else x for x in args]
        t0 = time.perf_counter()
        orig(*a)
        warm.append(time.perf_counter() - t0)
        a = [x.copy() if isinstance(x, np.ndarray) else x for x in args]
        a[-3], a[-2] = np.empty_like(args[-3]), np.empty_like(args[-2])  # the records (yf, uf), not yet touched
        t0 = time.perf_counter()
        orig(*a)
        fresh.append(time.perf_counter() - t0)
    return min(fresh), min(warm)


def batch_outside(batch: int, block: int) -> float:
    """The other layout: blocks of `block` loops, each block's whole horizon in one call."""
    def go():
        y = np.empty((N_STEPS + 1, batch))
        u = np.empty((N_STEPS + 1, batch))
        for b0 in range(0, batch, block):
            res = run(min(block, batch - b0), "numba")
            y[:, b0:b0 + block] = res.y if res.y.ndim == 2 else res.y[:, None]
            u[:, b0:b0 + block] = res.u if res.u.ndim == 2 else res.u[:, None]
    return best_of(go, 2)


def python_control_loop():
    """Plant and M-PADRC's continuous linear form as interconnected LTI systems, dead times as Pade 10."""
    lf = controller(1).linear_form()
    c = lf.continuous  # inputs r, y, w1 -> outputs u, z1 (w1 = z1 delayed by l_m)
    ctrl = ct.ss(c.A, c.B, c.C, c.D, inputs=["r", "y", "w1"], outputs=["u", "z1"], name="mpadrc")
    num, den = ct.pade(L, 10)
    dly_model = ct.ss(ct.tf(num, den), inputs=["z1"], outputs=["w1"], name="model_delay")
    plant = ct.ss(ct.tf([K], [T, 1]) * ct.tf(num, den), inputs=["ud"], outputs=["y"], name="plant")
    load = ct.summing_junction(["u", "d"], "ud", name="load")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ct.interconnect([ctrl, dly_model, plant, load], inputs=["r", "d"], outputs=["y", "u"])


@numba.njit(cache=True, fastmath=False)
def _records_only(yf, uf, n, B):  # pragma: no cover - benchmark kernel
    for k in range(n):
        for b in range(B):
            yf[k * B + b] = 1.0
            uf[k * B + b] = 2.0


@numba.njit(cache=True, fastmath=False)
def _records_and_rings(yf, uf, ring, ringm, size, n, B):  # pragma: no cover - benchmark kernel
    # the kernel's unavoidable memory traffic: write both records, write and read both
    # delay lines (blocked position-major rings, a row of B per step, read 800 steps later)
    s = 0.0
    for k in range(n):
        w = (k % size) * B
        r = ((k + 2) % size) * B
        for b in range(B):
            s += ring[r + b] + ringm[r + b]
            ring[w + b] = 1.0
            ringm[w + b] = 1.0
            yf[k * B + b] = 1.0
            uf[k * B + b] = 2.0
    return s


def memory_floor(batch: int) -> tuple[float, float]:
    n = N_STEPS
    size = int(round(L / DT)) + 2
    yf, uf = np.empty(n * batch), np.empty(n * batch)
    _records_only(yf[:batch], uf[:batch], 1, batch)
    _records_and_rings(yf[:batch], uf[:batch], np.zeros(size * batch), np.zeros(size * batch), size, 1, batch)

    def rec():
        _records_only(np.empty(n * batch), np.empty(n * batch), n, batch)

    def both():
        _records_and_rings(np.empty(n * batch), np.empty(n * batch), np.zeros(size * batch), np.zeros(size * batch),
                           size, n, batch)
    return best_of(rec, 3), best_of(both, 3)


#: Floating-point operations per loop-step of the M-PADRC ("filtered") sample, counted from the
#: kernel's main loop: measurement 2, NaN hold 2, feedback signal 14 (three variants computed
#: and selected), observer and law 9, limits 4, internal models 8, ESO prediction 4, plant 6.
FLOPS_PER_STEP = 49


def first_touch(count: int = 3) -> dict[str, tuple[int, float]]:
    """Minor page faults and system (kernel) seconds per ``simulate()`` call, record cache on and off.

    Why: these barely depend on the host's load, unlike wall time, so they show what the
    record cache saves on any day.
    """
    out = {}
    for key in ("on", "off"):
        old = pc.sim.set_record_cache(0 if key == "off" else pc.sim.record_cache_info().max_bytes)
        run(1000, "numba")  # a loop's previous iteration
        faults, sys_s = [], []
        for _ in range(count):
            r0 = resource.getrusage(resource.RUSAGE_SELF)
            run(1000, "numba")
            r1 = resource.getrusage(resource.RUSAGE_SELF)
            faults.append(r1.ru_minflt - r0.ru_minflt)
            sys_s.append(r1.ru_stime - r0.ru_stime)
        pc.sim.set_record_cache(old)
        out[key] = (int(np.median(faults)), float(np.median(sys_s)))
    return out


def multiply_us() -> float:
    a = np.ones(1000)
    return best_of(lambda: [a * a for _ in range(1000)], 5) * 1e3


def main() -> None:
    rows = []
    per = {}
    for batch in (1, 1000):
        run(batch, "numba")  # compile / load the cache
        sec = best_of(lambda: run(batch, "numba"), 3)
        per[f"numba {batch}"] = sec / (N_STEPS * batch)
        rows.append((f"papercd numba, batch {batch}: simulate()", sec, per[f"numba {batch}"]))
    # every record on fresh pages: the first touch that the record cache saves
    old = pc.sim.set_record_cache(0)
    sec = best_of(lambda: run(1000, "numba"), 3)
    pc.sim.set_record_cache(old)
    per["numba 1000 nocache"] = sec / (N_STEPS * 1000)
    rows.append(("papercd numba, batch 1000: simulate(), record cache off", sec, per["numba 1000 nocache"]))
    # records reused across runs (simulate's out=, what the sweep and the tuner do)
    rec = (np.empty((N_STEPS + 1, 1000)), np.empty((N_STEPS + 1, 1000)))
    sec = best_of(lambda: run(1000, "numba", out=rec), 3)
    per["numba 1000 out"] = sec / (N_STEPS * 1000)
    rows.append(("papercd numba, batch 1000: simulate(out=records)", sec, per["numba 1000 out"]))
    fresh, warm = kernel_time(1000)
    rows.append(("papercd numba, batch 1000: kernel, fresh records", fresh, fresh / (N_STEPS * 1000)))
    rows.append(("papercd numba, batch 1000: kernel, records in place", warm, warm / (N_STEPS * 1000)))
    sec = batch_outside(1000, 64)
    rows.append(("batch outside / time inside: 16 x 64 loops", sec, sec / (N_STEPS * 1000)))
    for batch in (1, 1000):
        sec = best_of(lambda: run(batch, "numpy"), 1 if batch == 1000 else 2)
        per[f"numpy {batch}"] = sec / (N_STEPS * batch)
        rows.append((f"papercd numpy, batch {batch}", sec, per[f"numpy {batch}"]))
    # python-control on the LTI loop; the horizon is cut to 40 s (4000 steps) to bound the run time,
    # the cost is per step
    loop = python_control_loop()
    n_pc = 4000
    t = DT * np.arange(n_pc + 1)
    u_in = np.vstack([np.ones_like(t), np.zeros_like(t)])
    # best of 3, like the papercd rows (one run used to be taken: a slow one flattered the ratio)
    sec = best_of(lambda: ct.input_output_response(loop, t, u_in), 3)
    per["io"] = sec / n_pc
    rows.append((f"python-control input_output_response ({loop.nstates} states, 40 s)", sec, per["io"]))

    print(f"{'case':58s} {'wall [s]':>9s} {'ns/loop-step':>13s} {'io_resp / this':>15s}")
    for name, sec, p in rows:
        print(f"{name:58s} {sec:9.3f} {p * 1e9:13.2f} {per['io'] / p:14.0f}x")

    # ---- the floor
    rec, both = memory_floor(1000)
    n_ls = N_STEPS * 1000
    k_ns = warm / n_ls * 1e9
    print()
    print("floor at batch 1000 (same machine, same run):")
    print(f"  arithmetic: {FLOPS_PER_STEP} flops per loop-step, 4-wide (AVX2) SIMD as compiled: "
          f"{FLOPS_PER_STEP / 4:.1f} vector ops per loop-step")
    print(f"  memory, the records alone (16 B written per loop-step):          {rec / n_ls * 1e9:6.2f} ns/loop-step")
    print(f"  memory, records + both delay lines (48 B per loop-step):       {both / n_ls * 1e9:6.2f} ns/loop-step")
    print(f"  kernel (records in place):                                      {k_ns:6.2f} ns/loop-step "
          f"= {k_ns / (both / n_ls * 1e9):.1f}x the memory floor")
    for key, what in (("numba 1000", "simulate()"), ("numba 1000 nocache", "simulate(), record cache off"),
                      ("numba 1000 out", "simulate(out=records)")):
        ns = per[key] * 1e9
        print(f"  target: <= 10 ns/loop-step -> {'met' if ns <= 10 else 'NOT met'} by {what} ({ns:.2f} ns); "
              f">= 10,000x input_output_response -> {per['io'] / per[key]:.0f}x "
              f"({'met' if per['io'] / per[key] >= 1e4 else 'NOT met'})")
    print(f"  machine: one 1000-element numpy multiply takes {multiply_us():.2f} us (0.64 us on a quiet day)")
    ft = first_touch()
    print("  first touch per simulate() call at batch 1000 (median of 3): "
          f"record cache on {ft['on'][0]} page faults, {ft['on'][1] * 1e3:.1f} ms system time; "
          f"off {ft['off'][0]} page faults, {ft['off'][1] * 1e3:.1f} ms")
    rounds(loop, t, u_in, n_pc)


def rounds(loop, t, u_in, n_pc: int, count: int = 5) -> None:
    """The two targets over ``count`` interleaved rounds: how often each is met, and the spread.

    Why: this host's speed moves by 2x within minutes, and python-control's
    with it, so one best-of says little about a ratio of two timings taken
    seconds apart. Each round times papercd (``simulate()`` as a loop calls
    it, the same with the record cache off, and ``out=``) and python-control
    back to back, each once.
    """
    rec = (np.empty((N_STEPS + 1, 1000)), np.empty((N_STEPS + 1, 1000)))
    res: dict[str, list[float]] = {"cached": [], "fresh": [], "out": [], "io": []}
    for _ in range(count):
        old = pc.sim.set_record_cache(0)  # this also empties the cache
        res["fresh"].append(best_of(lambda: run(1000, "numba"), 1) / (N_STEPS * 1000))
        pc.sim.set_record_cache(old)
        run(1000, "numba")  # untimed: leaves what a loop's previous iteration leaves, one dropped result
        res["cached"].append(best_of(lambda: run(1000, "numba"), 1) / (N_STEPS * 1000))
        res["out"].append(best_of(lambda: run(1000, "numba", out=rec), 1) / (N_STEPS * 1000))
        res["io"].append(best_of(lambda: ct.input_output_response(loop, t, u_in), 1) / n_pc)
    io = np.array(res["io"])
    print()
    print(f"{count} interleaved rounds at batch 1000 (each path once per round; min / median / max):")
    print(f"  python-control: {io.min() * 1e6:.0f} / {np.median(io) * 1e6:.0f} / {io.max() * 1e6:.0f} us per step")
    for key, what in (("cached", "simulate()"), ("fresh", "simulate(), cache off"), ("out", "simulate(out=records)")):
        ns = np.array(res[key]) * 1e9
        ratio = io / np.array(res[key])
        print(f"  {what:27s} {ns.min():6.2f} / {np.median(ns):6.2f} / {ns.max():6.2f} ns, <= 10 ns in "
              f"{int(np.sum(ns <= 10))} of {count}; ratio {ratio.min():6.0f} / {np.median(ratio):6.0f} / "
              f"{ratio.max():6.0f}x, >= 10,000x in {int(np.sum(ratio >= 1e4))} of {count}")


if __name__ == "__main__":
    main()
