"""A cache of large record buffers: ``simulate`` reuses the pages of results that were dropped.

Why: a fresh ``(16001, 1000)`` float64 record is 128 MB that the operating
system maps and zeroes on first write. numpy cannot keep such blocks: glibc
serves anything over 32 MiB with its own ``mmap`` and unmaps it on ``free``,
so a loop that calls ``simulate()`` and drops each result pays the first touch
on every call. What that costs, and that a pool owned by each consumer gains
nothing over this one cache, is measured by ``benchmarks/bench_buffers.py``
(``docs/performance-diary.md``, "Buffer reuse"). Below 4 MiB the heap reuses
freed blocks itself. This is what a caching allocator does; numpy
offers no hook for one short of a C extension (NEP 49 memory handlers are
installed from C), so it is written here.

How it stays safe: each cached record is an ``ndarray`` made on an anonymous
private mapping, and every view of it (slices, reshapes, ``.T``) keeps that
array as its ``.base`` (numpy stops collapsing bases at an array whose base is
not an array). A ``weakref.finalize`` on that array returns the mapping to the
cache only once the array and all its views are gone, so a buffer is never
handed out while any part of an old result can still read it. The mapping is
``MAP_PRIVATE``: after ``fork`` a worker's writes never reach its parent's
pages. The cache only appends to and removes from one list (atomic in
CPython), because a finalizer can run at any allocation, inside this module
too; a lock would deadlock there. The byte budget can be overshot by one
buffer when two threads release at once; nothing is ever shared.
"""

from __future__ import annotations

import math
import mmap
import weakref
from typing import NamedTuple

import numpy as np

#: Below this size ``np.empty`` is served from the heap, whose freed blocks glibc reuses itself
#: (it is also numpy's threshold for asking for huge pages).
MIN_BYTES = 4 << 20
#: Default budget for the pages of dropped records kept for reuse.
DEFAULT_MAX_BYTES = 512 << 20

_MAP_FLAGS = {"flags": mmap.MAP_PRIVATE} if hasattr(mmap, "MAP_PRIVATE") else {}


class RecordCacheInfo(NamedTuple):
    """What the record cache holds and how often it was used (see :func:`record_cache_info`)."""

    max_bytes: int
    free_bytes: int
    free_buffers: int
    hits: int
    misses: int


# Why it pays (benchmarks/bench_buffers.py, CPU time against this cache in the same run, loaded
# 2-core host): a simulate() loop at batch 1000 took 1.12-1.22x with fresh pages (1730-2241 page
# faults a call against 546-1057), a sweep chunk of 2000 runs 1.46x, the kernels' 51 MB delay-line
# scratch at batch 8000 1.09-1.22x, the tuner 1.02x (its time is mostly spent elsewhere); a pool
# owned by the consumer (the sweep's and the tuner's former records, a per-thread scratch pool)
# took 1.00-1.04x, so this is the one mechanism.
class _RecordCache:
    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max_bytes
        self._free: list[mmap.mmap] = []
        self.hits = 0
        self.misses = 0

    def empty(self, shape: tuple[int, int]) -> np.ndarray:
        """An uninitialised C-contiguous float64 array, on cached pages when it is large."""
        nbytes = 8 * math.prod(shape)
        if nbytes < MIN_BYTES or nbytes > self.max_bytes:
            return np.empty(shape)
        raw = self._take(nbytes)
        if raw is None:
            try:
                raw = mmap.mmap(-1, nbytes, **_MAP_FLAGS)
            except OSError:  # no mapping to be had: numpy's own allocator decides (MemoryError if none)
                return np.empty(shape)
            self.misses += 1
            if hasattr(mmap, "MADV_HUGEPAGE"):
                raw.madvise(mmap.MADV_HUGEPAGE)  # fewer faults and TLB misses, as numpy asks for its own
        else:
            self.hits += 1
        a = np.ndarray(shape, dtype=np.float64, buffer=raw)
        weakref.finalize(a, self._release, raw).atexit = False
        return a

    def _take(self, nbytes: int) -> mmap.mmap | None:
        for raw in self._free[:]:
            if len(raw) == nbytes:
                try:
                    self._free.remove(raw)  # another thread may have taken it first
                except ValueError:
                    continue
                return raw
        return None

    def _release(self, raw: mmap.mmap) -> None:
        if len(raw) <= self.max_bytes:
            self._free.append(raw)
        self._trim()

    def _trim(self) -> None:
        # the oldest go first: the newest dropped buffer is the likeliest to fit the next run
        while self._free and self.free_bytes() > self.max_bytes:
            try:
                self._free.pop(0)
            except IndexError:
                break

    def free_bytes(self) -> int:
        return sum(len(raw) for raw in self._free[:])


_cache = _RecordCache(DEFAULT_MAX_BYTES)


def empty_record(shape: tuple[int, int]) -> np.ndarray:
    """An uninitialised ``(n, batch)`` float64 record, reusing a dropped result's pages when it can.

    Parameters
    ----------
    shape : tuple of int
        ``(n_steps + 1, batch)``.

    Returns
    -------
    numpy.ndarray
        C-contiguous, writeable; contents undefined, as with ``np.empty``.
    """
    return _cache.empty(shape)


def set_record_cache(max_bytes: int) -> int:
    """Set how many bytes of dropped results' records ``simulate`` keeps for reuse.

    Records smaller than 4 MiB are never cached (the heap reuses those). The
    pages are kept only while no array or view of the old result is alive.

    Parameters
    ----------
    max_bytes : int
        Budget in bytes, ``>= 0``; 0 turns the cache off (every record is a
        fresh ``np.empty``) and releases what it holds. Default 512 MiB.

    Returns
    -------
    int
        The previous budget.

    Examples
    --------
    >>> from papercd.sim import set_record_cache
    >>> old = set_record_cache(0)      # fresh pages for every result
    >>> _ = set_record_cache(old)
    """
    if isinstance(max_bytes, bool) or not isinstance(max_bytes, (int, np.integer)) or max_bytes < 0:
        raise ValueError(f"max_bytes must be an integer >= 0 (bytes; 0 turns the cache off), got {max_bytes!r}")
    old, _cache.max_bytes = _cache.max_bytes, int(max_bytes)
    _cache._trim()
    return old


def record_cache_info() -> RecordCacheInfo:
    """The record cache's budget, what it holds now, and its hits and misses since start-up.

    Returns
    -------
    RecordCacheInfo
        ``max_bytes``, ``free_bytes`` and ``free_buffers`` (pages kept for
        reuse), ``hits`` and ``misses`` (cached-size requests served from the
        cache, and from new pages).
    """
    return RecordCacheInfo(_cache.max_bytes, _cache.free_bytes(), len(_cache._free), _cache.hits, _cache.misses)
