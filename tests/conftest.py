"""Test-session settings.

The matrices in these tests are small; with BLAS spreading them over threads on a
2-core machine that runs other work, a small SVD was seen to take ~100x longer.
One BLAS thread per process keeps the suite's time predictable. Set before numpy
is first imported (pytest imports conftest files before the test modules).

Property tests (Hypothesis) run under a fixed profile, ``ci``, unless the
environment variable ``HYPOTHESIS_PROFILE`` names another: ``ci`` derives every
example from the test's own name (``derandomize``), so a run on any machine
draws the same examples and a failure is reproduced by running the suite
again; ``dev`` draws fresh random examples on every run (and remembers failing
ones in ``.hypothesis/``), which is how new failures are found. A random run is
repeated exactly with ``--hypothesis-seed=N``. ``ci`` times nothing (no per-example deadline, no
too-slow health check), so its outcome does not depend on the machine's load.
"""

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

os.environ.setdefault("MPLBACKEND", "Agg")

from hypothesis import HealthCheck, settings  # noqa: E402  (after the thread settings, which must precede numpy)

# No example database in CI: derandomized runs neither read nor need one, and no machine's memory of
# past failures changes what the suite runs. Nothing timed either: the per-example deadline (200 ms by
# default) and the too-slow health check measure the machine, not the code, and a loaded machine failed
# a property that holds (the examples are the same; only their wall time differs).
settings.register_profile("ci", derandomize=True, database=None, print_blob=True, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("dev", derandomize=False, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))



def _warm_numba_cache(group: int) -> None:
    """Compile one half (``group`` 0 or 1) of the compiled loops, so that the workers find them cached.

    numba caches compiled kernels on disk (``cache=True``), but on a fresh
    checkout the cache is empty and every xdist worker that needs a kernel
    compiles it itself: the suite measured 172 s of CPU from an empty cache
    against 98 s from a full one, the difference being each of the two workers
    compiling about the same 37 s of kernels. Compiled once here, before the
    workers start, every worker loads them from the cache (about 0.4 s each).
    The halves are split by what each kernel costs to compile from an empty
    cache, each half in a process of its own (CPU seconds, December 2026): the
    kernel LADRC and M-PADRC share (36.3, numba's start-up included) and PI's (2.9);
    the Smith kernel that FuzzyPID-Smith (both inferences) and the filtered
    Smith PI share (11.6, compiled once: it was in both halves, 9.5 s twice),
    the ESO family's (6.3), the varying-speed loop's (14.0) and the metrics
    kernel (4.1). Nothing is asserted: the tests check these loops.
    """
    from papercd.control.fuzzy_pid_smith import HAVE_NUMBA

    if not HAVE_NUMBA:
        return
    import numpy as np

    import papercd as pc

    plant = pc.FOPDT(1.14, 2.43, 8.0)
    if group == 0:
        for ctrl in (pc.LADRC(0.9, 0.3, 1.0, 0.1), pc.MPADRC(0.9, 0.3, 1.0, plant, 4.0, 8.0, 0.1),
                     pc.PI(0.13, 0.05, 0.1)):
            pc.simulate(plant, ctrl, 10.0, 0.1, backend="numba")
        return
    for ctrl in (pc.FuzzyPIDSmith(1.0, 0.4, 0.0, plant, 0.1),
                 pc.FuzzyPIDSmith(1.0, 0.4, 0.0, plant, 0.1, fuzzy="exact"), pc.FilteredSmithPI(1.0, 0.4, plant, 0.1)):
        pc.simulate(plant, ctrl, 10.0, 0.1, backend="numba")
    # the ESO family's one kernel (sim/fast_eso.py, every variant) and the fal power loop
    for backend in ("numba", "numpy"):
        pc.simulate(plant, pc.NLADRC(0.94, 0.3, 1.0, 0.1, delta=0.1), 10.0, 0.1, observer=True, backend=backend)
    pc.simulate(plant, pc.PI(0.13, 0.05, 0.1), 10.0, 0.1, speed=lambda t: 1.0 + 0.01 * t, backend="numba")
    batch = pc.simulate(pc.FOPDT(np.linspace(1.0, 1.2, 4), 2.43, 8.0), pc.PI(0.13, 0.05, 0.1), 10.0, 0.1,
                        backend="numpy")
    batch.metrics(windows=[(0.0, 5.0), (5.0, 10.0)], backend="numba")


def pytest_collection_finish(session):
    """Move everything alive after collection out of the cyclic garbage collector's reach (``gc.freeze``).

    After collection a process holds every test module and the libraries they
    import (over 200 000 objects), and each full collection walked them all:
    on three test files the collector took 2.6 s of CPU, 1.0 s with them
    frozen. What the tests allocate is collected as before (``gc.collect()``
    in a test still frees its cycles); only objects created before the tests
    ran, which live for the whole session anyway, are no longer scanned.
    """
    import gc

    gc.collect()
    gc.freeze()


def pytest_configure(config):
    # Only in the process that hands the tests to two or more xdist workers (see _warm_numba_cache),
    # one half in a helper process while this one compiles the other.
    workers = len(getattr(config.option, "tx", None) or [])
    if hasattr(config, "workerinput") or workers < 2 or config.option.collectonly:
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
        other = pool.submit(_warm_numba_cache, 1)
        _warm_numba_cache(0)
        other.result()
