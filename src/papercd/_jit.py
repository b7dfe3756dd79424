"""The project's numba decorators, or plain Python functions when numba (``papercd[fast]``) is absent.

One place for the compile options every kernel shares:

* a disk cache (compiled once per machine, loaded in about 0.4 s afterwards),
  where one can be written; see "Cache" below;
* ``fastmath=False``: no fused multiply-add or reassociation, so each kernel
  gives the same bits as the numpy code it mirrors;
* ``error_model="numpy"``: a float division by zero gives inf/NaN as numpy
  does, instead of raising (and keeps the loops free of zero checks);
* ``nogil=True``: threads (a Dask worker's) can run kernels side by side.

:data:`inline` is for scalar helpers inside the kernels' loops: numba inlines
them in its IR, whereas a separate (cached) function stays a call, and a call
in a loop body stops SIMD.

Nothing is compiled at import: numba compiles a kernel at its first call.

Cache
-----
numba's own ``cache=True`` has two problems here, both handled by the cache
this module attaches to each kernel (numba's ``FunctionCache`` with its own
locators):

* **read-only installs**: with a read-only package folder and no writable
  ``$HOME`` (a system install, a container), ``cache=True`` raises
  "cannot cache function ...: no locator available" at import. Here a kernel
  without a writable cache location simply compiles in each process (about
  1-30 s per kernel on first use) instead of failing. ``NUMBA_CACHE_DIR``
  names a writable place for the cache, as for numba itself.
* **stale kernels**: numba keys a cached kernel on its own source file only,
  but the kernels inline scalar functions from other modules (the
  controllers' step functions, ``_limit``). A cached kernel would survive an
  edit of those and keep the old arithmetic. The key here also holds a hash
  of every module that kernels are built from (``_jit.py``, ``control/``,
  ``plant/``, ``sim/``), so any edit there recompiles.
"""

from __future__ import annotations

import functools
import hashlib
import os
from pathlib import Path
from typing import Any, Callable

__all__ = ["HAVE_NUMBA", "njit", "inline", "require_numba", "cached", "py_func"]

#: folders (relative to the package) whose modules kernels are compiled from
_KERNEL_SOURCES = ("control", "plant", "sim")
_PACKAGE = Path(__file__).resolve().parent


@functools.lru_cache(maxsize=8)
def _sources_hash(key: tuple) -> bytes:
    h = hashlib.sha256()
    for path, _, _ in key:
        h.update(path.encode())
        h.update(Path(path).read_bytes())
    return h.digest()


def _package_stamp() -> bytes:
    """Hash of every module kernels are built from (re-read when one's mtime or size changes)."""
    files = [_PACKAGE / "_jit.py"] + sorted(p for d in _KERNEL_SOURCES for p in (_PACKAGE / d).glob("*.py"))
    key = []
    for p in files:
        st = p.stat()
        key.append((str(p), st.st_mtime_ns, st.st_size))
    return _sources_hash(tuple(key))


try:
    import numba
    from numba.core import caching as _caching

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only without numba
    HAVE_NUMBA = False

if HAVE_NUMBA:
    class _PackageStamp:
        """Locator mixin: the source stamp also covers the modules the kernel inlines from."""

        def get_source_stamp(self) -> Any:
            return (super().get_source_stamp(), _package_stamp())  # type: ignore[misc]

    class _UserProvided(_PackageStamp, _caching.UserProvidedCacheLocator):
        pass

    class _InTree(_PackageStamp, _caching.InTreeCacheLocator):
        pass

    class _UserWide(_PackageStamp, _caching.UserWideCacheLocator):
        pass

    class _Impl(_caching.CompileResultCacheImpl):
        # NUMBA_CACHE_DIR, then the package's __pycache__, then the user's cache folder
        _locator_classes = [_UserProvided, _InTree, _UserWide]

    class _Cache(_caching.FunctionCache):
        _impl_class = _Impl

    _OPTIONS = dict(fastmath=False, nogil=True, error_model="numpy")

    def cached(f: Callable, **options: Any) -> Any:
        """``numba.njit`` of ``f`` with the project's options and cache (module docstring)."""
        d = numba.njit(**_OPTIONS, **options)(f)
        try:
            # the dispatcher's cache slot (numba's own cache=True sets it the same way)
            d._cache = _Cache(f)
        except Exception:  # noqa: BLE001 - no writable cache location: compile in each process
            pass
        return d

    def njit(f: Callable) -> Any:
        """A compiled kernel (see the module docstring)."""
        return cached(f)

    def inline(f: Callable) -> Any:
        """A scalar helper inlined into the kernels that call it."""
        return cached(f, inline="always")

else:  # pragma: no cover - exercised only without numba
    def cached(f: Callable, **options: Any) -> Callable:
        """Without numba: the function itself."""
        return f

    def njit(f: Callable) -> Callable:
        """Without numba: the function itself (the numpy paths never call the kernels)."""
        return f

    inline = njit


def py_func(f: Any) -> Callable:
    """The Python function behind an :func:`inline` / :func:`njit` function (itself without numba).

    The controllers' scalar step functions are written once, as arithmetic that
    works on scalars and on numpy arrays alike: the compiled kernels inline the
    compiled function, the numpy classes call this Python function on ``(B,)``
    arrays, and both give the same bits (IEEE operations in the same order).
    """
    return getattr(f, "py_func", f)


def cache_location(kernel: Any) -> str | None:
    """Folder a compiled kernel is cached in, or ``None`` (no cache: compiled in each process)."""
    cache = getattr(kernel, "_cache", None)
    impl = getattr(cache, "_impl", None)
    return None if impl is None else os.fspath(impl.locator.get_cache_path())


def require_numba(have: bool | None = None) -> None:
    """Raise a clear :class:`ImportError` if numba is missing.

    ``have`` overrides :data:`HAVE_NUMBA` (a module's own flag, which tests set to
    ``False`` to exercise the path without numba).
    """
    if not (HAVE_NUMBA if have is None else have):
        raise ImportError("backend='numba' needs numba, which is not installed: "
                          "pip install \".[fast]\" in the source folder (or pip install \"papercd[fast]\")")
