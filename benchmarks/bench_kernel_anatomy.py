"""Where the compiled M-PADRC kernel's time goes (issue 7): the kernel against copies that skip its memory traffic.

The M-PADRC loop of ``bench_fast.py`` (the paper's plant, 160 s at dt = 0.01 s,
batch 1000, one core). The kernel of :mod:`papercd.sim.fast` is timed alone
with its records in place, next to two variants compiled here from its own
source with one change each:

* "records to one row": every step writes its records over the same row, so
  the 256 MB of records stay in L1/L2 (their memory traffic removed);
* "no record or ring traffic": the delay lines are also written at one fixed
  row (reads still happen).

The variants compute wrong answers on purpose; they only bound what the
memory traffic costs, and so how much of the kernel is its own arithmetic and
L1 traffic. Rounds are interleaved (each kernel once per round) and the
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

from bench_fast import N_STEPS, run

#: variant name -> source replacements in ``_adrc_kernel`` (each must occur)
VARIANTS = {
    "as in papercd": (),
    "records to one row": (("orec = _u(k * B + b0)", "orec = _u(b0)"),),
    "no record or ring traffic": (("orec = _u(k * B + b0)", "orec = _u(b0)"),
                                  ("obuf = _u((bi * size + row) * BLK)", "obuf = _u(bi * size * BLK)"),
                                  ("obufM = _u((bi * sizeM + rowM) * BLK)", "obufM = _u(bi * sizeM * BLK)")),
}


def variant(changes: tuple) -> object:
    """``fast._adrc_kernel`` recompiled from its source with ``changes`` applied."""
    src = textwrap.dedent(inspect.getsource(fast._adrc_kernel.py_func))
    src = "\n".join(line for line in src.splitlines() if not line.startswith("@"))
    for old, new in changes:
        if old not in src:
            raise RuntimeError(f"the kernel no longer contains {old!r}: update this benchmark")
        src = src.replace(old, new)
    ns = dict(vars(fast))
    exec(compile(src, "<variant>", "exec"), ns)  # noqa: S102 - the project's own source
    return numba.njit(fastmath=False, nogil=True, error_model="numpy")(ns["_adrc_kernel"])


def captured_args() -> list:
    """The arguments ``simulate`` passes to the kernel for the benchmark loop."""
    orig, args = fast._adrc_kernel, []

    def capture(*a):
        args[:] = a
        return orig(*a)

    fast._adrc_kernel = capture
    try:
        run(1000, "numba")
    finally:
        fast._adrc_kernel = orig
    return args


def main(rounds: int = 7) -> None:
    args = captured_args()
    kernels = {"as in papercd": fast._adrc_kernel}
    kernels.update({name: variant(ch) for name, ch in VARIANTS.items() if ch})
    records = [a.copy() if isinstance(a, np.ndarray) else a for a in args]  # written once: in place afterwards
    for k in kernels.values():  # compile, and touch the records
        k(*records)
    times: dict[str, list[float]] = {name: [] for name in kernels}
    for _ in range(rounds):
        for name, k in kernels.items():
            a = [x.copy() if isinstance(x, np.ndarray) else x for x in args]
            a[-3], a[-2] = records[-3], records[-2]
            t0 = time.perf_counter()
            k(*a)
            times[name].append(time.perf_counter() - t0)
    n = N_STEPS * 1000
    print(f"M-PADRC kernel at batch 1000, records in place, {rounds} interleaved rounds (ns per loop-step)")
    print(f"{'kernel':28s} {'min':>7s} {'median':>7s}")
    for name, t in times.items():
        t = np.array(t) / n * 1e9
        print(f"{name:28s} {t.min():7.2f} {np.median(t):7.2f}")


if __name__ == "__main__":
    main()
