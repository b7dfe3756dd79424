"""The project's numba decorators, or plain Python functions when numba (``papercd[fast]``) is absent.

One place for the compile options every kernel shares:

* ``cache=True``: compiled once per machine, loaded in about 0.4 s afterwards;
* ``fastmath=False``: no fused multiply-add or reassociation, so each kernel
  gives the same bits as the numpy code it mirrors;
* ``error_model="numpy"``: a float division by zero gives inf/NaN as numpy
  does, instead of raising (and keeps the loops free of zero checks);
* ``nogil=True``: threads (a Dask worker's) can run kernels side by side.

:data:`inline` is for scalar helpers inside the kernels' loops: numba inlines
them in its IR, whereas a separate (cached) function stays a call, and a call
in a loop body stops SIMD.
"""

from __future__ import annotations

from typing import Callable

__all__ = ["HAVE_NUMBA", "njit", "inline", "require_numba"]

try:
    import numba

    njit = numba.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
    inline = numba.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only without numba
    HAVE_NUMBA = False

    def njit(f: Callable) -> Callable:
        """Without numba: the function itself (the numpy paths never call the kernels)."""
        return f

    inline = njit


def require_numba(have: bool | None = None) -> None:
    """Raise a clear :class:`ImportError` if numba is missing.

    ``have`` overrides :data:`HAVE_NUMBA` (a module's own flag, which tests set to
    ``False`` to exercise the path without numba).
    """
    if not (HAVE_NUMBA if have is None else have):
        raise ImportError("backend='numba' needs numba, which is not installed: pip install papercd[fast]")
