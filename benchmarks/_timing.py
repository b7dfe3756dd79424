"""Helpers shared by the benchmarks (not a benchmark: ``run_all.py`` runs only ``bench_*.py``)."""

from __future__ import annotations

import time
from typing import Callable


def best_of(fn: Callable[[], object], repeat: int = 3) -> float:
    """Seconds of the fastest of ``repeat`` calls of ``fn`` (the least disturbed by the host)."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def kernel_args(call: Callable[[], object]) -> list:
    """The arguments :func:`papercd.sim.fast._adrc_kernel` receives while ``call()`` runs (its last call).

    For timing or counting the ADRC kernel alone: call it again with (copies of) these.
    """
    from papercd.sim import fast

    orig, args = fast._adrc_kernel, []

    def capture(*a):
        args[:] = a
        return orig(*a)

    fast._adrc_kernel = capture
    try:
        call()
    finally:
        fast._adrc_kernel = orig
    return args
