"""The record cache (papercd.sim._records): reuse only what no live array can read."""

from __future__ import annotations

import gc
import os
import sys
import warnings

import numpy as np
import pytest

import papercd as pc
from papercd.control.mpadrc import MPADRC
from papercd.sim import _records, record_cache_info, set_record_cache

SHAPE = (1001, 700)  # 5.6 MB: over the 4 MiB threshold
NBYTES = 8 * SHAPE[0] * SHAPE[1]


@pytest.fixture
def cache(monkeypatch):
    """A private cache with a budget for two records, so tests do not see each other's buffers."""
    c = _records._RecordCache(2 * NBYTES)
    monkeypatch.setattr(_records, "_cache", c)
    return c


def addr(a: np.ndarray) -> int:
    return a.__array_interface__["data"][0]


def test_dropped_record_is_reused(cache):
    a = _records.empty_record(SHAPE)
    where = addr(a)
    del a
    gc.collect()
    b = _records.empty_record(SHAPE)
    assert addr(b) == where
    assert (cache.hits, cache.misses) == (1, 1)
    assert b.shape == SHAPE and b.dtype == np.float64 and b.flags.c_contiguous and b.flags.writeable


VIEWS = {
    "slice": lambda a: a[10:20],
    "flat strided": lambda a: a.reshape(-1)[::3],
    "transpose": lambda a: a.T,
    "memoryview": memoryview,
    "as_strided": lambda a: np.lib.stride_tricks.as_strided(a, shape=(5,), strides=(8,)),
    "squeezed column": lambda a: a[:, 0],
}


@pytest.mark.parametrize("make_view", VIEWS.values(), ids=VIEWS.keys())
def test_a_live_view_keeps_the_pages_out_of_reach(cache, make_view):
    # the hazard: numpy collapses view bases, so a finalizer on the wrong array would
    # hand out pages that a surviving slice still reads
    a = _records.empty_record(SHAPE)
    a[:] = 7.0
    where = addr(a)
    keep = make_view(a)
    del a
    gc.collect()
    b = _records.empty_record(SHAPE)
    b[:] = -1.0
    assert addr(b) != where
    assert np.all(np.asarray(keep) == 7.0)
    del keep
    gc.collect()
    assert len(cache._free) == 1  # the first record's pages once the view is gone (b is live)


def test_budget_is_kept(cache):
    recs = [_records.empty_record(SHAPE) for _ in range(4)]
    del recs
    gc.collect()
    assert cache.free_bytes() <= cache.max_bytes
    assert len(cache._free) == 2


def test_too_small_or_over_budget_is_plain_numpy(cache):
    small = _records.empty_record((10, 10))
    assert small.flags.owndata
    cache.max_bytes = NBYTES - 8
    big = _records.empty_record(SHAPE)
    assert big.flags.owndata
    assert (cache.hits, cache.misses) == (0, 0)


def test_set_record_cache_turns_off_and_releases(cache):
    a = _records.empty_record(SHAPE)
    del a
    gc.collect()
    assert record_cache_info().free_buffers == 1
    old = set_record_cache(0)
    assert old == 2 * NBYTES
    info = record_cache_info()
    assert (info.max_bytes, info.free_bytes, info.free_buffers) == (0, 0, 0)
    assert _records.empty_record(SHAPE).flags.owndata
    assert set_record_cache(old) == 0


@pytest.mark.parametrize("bad", [-1, 1.5, float("nan"), True, "1GB", None])
def test_set_record_cache_rejects(bad):
    with pytest.raises(ValueError, match=r"max_bytes must be an integer >= 0"):
        set_record_cache(bad)


def test_simulate_reuses_pages_and_gives_the_same_records(cache):
    plant = pc.FOPDT(1.14, 2.43, 8.0)

    def run():
        c = MPADRC(b0=2 * 1.14 / 2.43, wc=np.linspace(0.2, 0.4, SHAPE[1]), wo=1.0, model=plant, pm=4.0, tf=8.0,
                   ts=0.1)
        return pc.simulate(plant, c, 100.0, 0.1, disturbance=pc.Step(50.0, -0.5))

    first = run()
    ref_y, ref_u, where = first.y.copy(), first.u.copy(), addr(first.y)
    assert first.y.shape == SHAPE
    del first
    gc.collect()
    second = run()
    assert cache.hits == 2  # y and u
    assert {addr(second.y), addr(second.u)} >= {where}
    np.testing.assert_array_equal(second.y, ref_y)
    np.testing.assert_array_equal(second.u, ref_u)


@pytest.mark.skipif(not hasattr(os, "fork") or sys.platform != "linux", reason="needs fork")
def test_pages_are_private_after_fork(cache):
    # a sweep worker forked from this process must never write into the parent's cached pages
    a = _records.empty_record(SHAPE)
    a[:] = 7.0
    del a
    gc.collect()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # fork with threads: the child only writes and exits
        pid = os.fork()
    if pid == 0:  # pragma: no cover - child
        b = _records.empty_record(SHAPE)
        b[:] = 3.0
        os._exit(0 if cache.hits == 1 else 1)
    _, status = os.waitpid(pid, 0)
    assert os.WEXITSTATUS(status) == 0  # the child did take the cached buffer
    c = _records.empty_record(SHAPE)
    assert cache.hits == 1
    assert np.all(c == 7.0)


def test_a_loop_that_reassigns_its_result_hits_from_the_third_call(cache):
    # `res = simulate(...)` keeps the previous result alive during the call, so the first two
    # calls take new pages; from then on each call takes the pages of the result two calls back.
    # This also checks that a SimResult is freed by reference counting (no cycle waiting for gc).
    plant = pc.FOPDT(1.14, 2.43, 8.0)
    c = MPADRC(b0=2 * 1.14 / 2.43, wc=np.full(SHAPE[1], 0.3), wo=1.0, model=plant, pm=4.0, tf=8.0, ts=0.1)
    gc.disable()
    try:
        for _ in range(4):
            res = pc.simulate(plant, c, 100.0, 0.1)
    finally:
        gc.enable()
    assert res.y.shape == SHAPE
    assert (cache.misses, cache.hits) == (4, 4)


def test_threads_never_share_a_buffer(monkeypatch):
    # Dask workers run simulate() on threads: each must get pages no other live array has
    import threading

    c = _records._RecordCache(3 * NBYTES)
    monkeypatch.setattr(_records, "_cache", c)
    errors = []
    start = threading.Barrier(4)

    def work(tag: float) -> None:
        start.wait()
        for _ in range(40):
            a = _records.empty_record(SHAPE)
            a[::50] = tag  # every 50th row: enough to see a second owner, cheap enough to loop
            for _ in range(3):
                threading.Event().wait(0)  # let the others run
                if not np.all(a[::50] == tag):
                    errors.append(tag)
            del a

    threads = [threading.Thread(target=work, args=(float(i),)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert c.hits > 0  # the pages did go round
    assert c.free_bytes() <= c.max_bytes + NBYTES  # at most one buffer over, from a race of two releases


def test_a_failed_mapping_falls_back_to_numpy(cache, monkeypatch):
    def no_map(*args, **kwargs):
        raise OSError(12, "Cannot allocate memory")

    monkeypatch.setattr(_records.mmap, "mmap", no_map)
    a = _records.empty_record(SHAPE)
    assert a.flags.owndata and a.shape == SHAPE
    assert cache.misses == 0
