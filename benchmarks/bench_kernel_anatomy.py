"""Where the compiled M-PADRC kernel's time goes (issue 7): the kernel against copies that skip its memory traffic.

The M-PADRC loop of ``bench_fast.py`` (the paper's plant, 160 s at dt = 0.01 s,
batch 1000, one core). The kernel of :mod:`papercd.sim.fast` is timed alone
with its records in place, next to variants compiled here from its own
source with one change each:

* "generic body": the filtered M-PADRC run through the body shared by the
  whole ADRC family (the mode a run-time value, every variant's selects
  kept) instead of its own copy with the mode a constant;
* "records to one row": every step writes its records over the same row, so
  the 256 MB of records stay in L1/L2 (their memory traffic removed);
* "no record or ring traffic": the delay lines are also written at one fixed
  row (reads still happen).

The generic body gives the same bits (checked here); the two traffic
variants compute wrong answers on purpose: they only bound what the memory
traffic costs, and so how much of the kernel is its own arithmetic and L1
traffic. Rounds are interleaved (each kernel once per round) and the
minimum and median are printed, because this host's speed moves within
minutes.

Run: ``python benchmarks/bench_kernel_anatomy.py``
"""

from __future__ import annotations

import inspect
import textwrap
import time

import numba
import numpy as np

from papercd.sim import fast

from _timing import kernel_args
from bench_fast import N_STEPS, run

#: variant name -> source replacements in ``_adrc_kernel`` (each must occur)
VARIANTS = {
    "as in papercd": (),
    "generic body (mode not constant)": (("if mode == _MPADRC_FILTERED:", "if False:"),),
    "records to one row": (("orec = _u(k * B + b0)", "orec = _u(b0)"),),
    "no record or ring traffic": (("orec = _u(k * B + b0)", "orec = _u(b0)"),
                                  ("obuf = _u((bi * size + row) * BLK)", "obuf = _u(bi * size * BLK)"),
                                  ("obufM = _u((bi * sizeM + rowM) * BLK)", "obufM = _u(bi * sizeM * BLK)")),
}


def _source(fn: object) -> str:
    src = textwrap.dedent(inspect.getsource(fn.py_func))
    return "\n".join(line for line in src.splitlines() if not line.startswith("@"))


def variant(changes: tuple) -> object:
    """``fast._adrc_kernel`` recompiled from its source, its body with ``changes`` applied."""
    body, kernel = _source(fast._adrc_body), _source(fast._adrc_kernel)
    for old, new in changes:  # each change applies to the body or to the dispatching kernel
        if old in body:
            body = body.replace(old, new)
        elif old in kernel:
            kernel = kernel.replace(old, new)
        else:
            raise RuntimeError(f"the kernel no longer contains {old!r}: update this benchmark")
    ns = dict(vars(fast))
    opts = {"fastmath": False, "nogil": True, "error_model": "numpy"}
    exec(compile(body, "<variant body>", "exec"), ns)  # noqa: S102 - the project's own source
    ns["_adrc_body"] = numba.njit(inline="always", **opts)(ns["_adrc_body"])
    exec(compile(kernel, "<variant>", "exec"), ns)  # noqa: S102
    return numba.njit(**opts)(ns["_adrc_kernel"])


def captured_args() -> list:
    """The arguments ``simulate`` passes to the kernel for the benchmark loop."""
    return kernel_args(lambda: run(1000, "numba"))


def main(rounds: int = 7) -> None:
    args = captured_args()
    kernels = {"as in papercd": fast._adrc_kernel}
    kernels.update({name: variant(ch) for name, ch in VARIANTS.items() if ch})
    outs = {}
    for name, k in kernels.items():  # compile, and keep each kernel's records (from the same start)
        a = [x.copy() if isinstance(x, np.ndarray) else x for x in args]
        k(*a)
        outs[name] = a[-3], a[-2]
    records = outs["as in papercd"]  # written once: the timed runs write them in place
    same = all(np.array_equal(a, b) for a, b in zip(outs["as in papercd"], outs["generic body (mode not constant)"]))
    times: dict[str, list[float]] = {name: [] for name in kernels}
    for _ in range(rounds):
        for name, k in kernels.items():
            a = [x.copy() if isinstance(x, np.ndarray) else x for x in args]
            a[-3], a[-2] = records
            t0 = time.perf_counter()
            k(*a)
            times[name].append(time.perf_counter() - t0)
    n = N_STEPS * 1000
    print(f"M-PADRC kernel at batch 1000, records in place, {rounds} interleaved rounds (ns per loop-step)")
    print(f"{'kernel':34s} {'min':>7s} {'median':>7s}")
    for name, t in times.items():
        t = np.array(t) / n * 1e9
        print(f"{name:34s} {t.min():7.2f} {np.median(t):7.2f}")
    print(f"generic body and papercd's kernel give the same records bit for bit: {'yes' if same else 'NO'}")


if __name__ == "__main__":
    main()
