"""Argument checking shared by every public constructor.

Each check names the parameter and the allowed range in its message, so a bad
value fails loudly at construction instead of producing a silent wrong answer.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = [
    "as_param",
    "check_positive",
    "check_nonnegative",
    "check_finite",
    "check_multiple",
    "check_no_kwargs",
    "batch_size_of",
]


def as_param(
    name: str,
    value: Any,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    allow_none: bool = False,
) -> np.ndarray | None:
    """Validate a scalar-or-1-D parameter and return it as a float array.

    Parameters
    ----------
    name : str
        Parameter name used in the error message.
    value : float or array_like
        Scalar or 1-D batch of values.
    lo, hi : float, optional
        Bounds of the allowed range.
    lo_open, hi_open : bool
        Whether the bounds are excluded.
    allow_none : bool
        Return ``None`` for ``None`` instead of raising.

    Returns
    -------
    numpy.ndarray or None
        1-D float array (length 1 for a scalar).

    Raises
    ------
    ValueError
        If the value is not finite, not at most 1-D, or outside the range.
    """
    if value is None:
        if allow_none:
            return None
        raise ValueError(f"{name} is required (got None)")
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real number or 1-D array of them, got {value!r}") from exc
    if arr.ndim > 1:
        raise ValueError(f"{name} must be a scalar or a 1-D batch, got shape {arr.shape}")
    arr = np.atleast_1d(arr).copy()
    if arr.size == 0:
        raise ValueError(f"{name} must not be empty")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    rng = _range_text(lo, hi, lo_open, hi_open)
    if lo is not None:
        bad = arr <= lo if lo_open else arr < lo
        if np.any(bad):
            raise ValueError(f"{name} must be in {rng}, got {_show(arr[bad])}")
    if hi is not None:
        bad = arr >= hi if hi_open else arr > hi
        if np.any(bad):
            raise ValueError(f"{name} must be in {rng}, got {_show(arr[bad])}")
    return arr


def _show(arr: np.ndarray) -> str:
    return repr(float(arr[0])) if arr.size == 1 else f"{arr.tolist()[:5]}"


def _range_text(lo, hi, lo_open, hi_open) -> str:
    left = "(" if (lo is None or lo_open) else "["
    right = ")" if (hi is None or hi_open) else "]"
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    return f"{left}{lo_s}, {hi_s}{right}"


def check_positive(name: str, value: Any) -> np.ndarray:
    """Return ``value`` as a float array, requiring every element > 0 and finite."""
    return as_param(name, value, lo=0.0, lo_open=True)


def check_nonnegative(name: str, value: Any) -> np.ndarray:
    """Return ``value`` as a float array, requiring every element >= 0 and finite."""
    return as_param(name, value, lo=0.0)


def check_finite(name: str, value: Any) -> np.ndarray:
    """Return ``value`` as a float array, requiring every element finite."""
    return as_param(name, value)


def check_scalar_positive(name: str, value: Any) -> float:
    """Return a positive finite Python float, rejecting arrays."""
    arr = np.asarray(value, dtype=float) if value is not None else None
    if arr is None or arr.ndim != 0 or not math.isfinite(float(arr)) or float(arr) <= 0:
        raise ValueError(f"{name} must be a finite scalar in (0, inf), got {value!r}")
    return float(arr)


def check_multiple(name: str, value: float, base_name: str, base: float, rtol: float = 1e-9) -> int:
    """Return the integer ratio ``value / base``, or raise if it is not an integer >= 1."""
    ratio = value / base
    m = int(round(ratio))
    if m < 1 or abs(ratio - m) > rtol * max(1.0, ratio):
        raise ValueError(
            f"{name}={value!r} must be a positive integer multiple of {base_name}={base!r} "
            f"(ratio {ratio:.6g} is not an integer)"
        )
    return m


def check_no_kwargs(where: str, kwargs: dict[str, Any], allowed: tuple[str, ...] = ()) -> None:
    """Reject unknown keyword arguments with a message that lists the accepted ones."""
    if kwargs:
        names = ", ".join(sorted(kwargs))
        extra = f"; accepted: {', '.join(allowed)}" if allowed else ""
        raise TypeError(f"{where} got unexpected keyword argument(s): {names}{extra}")


def batch_size_of(*arrays: np.ndarray | None) -> int:
    """Common batch size of 1-D parameter arrays (length 1 broadcasts)."""
    n = 1
    for a in arrays:
        if a is None:
            continue
        if a.size != 1:
            if n != 1 and a.size != n:
                raise ValueError(f"batch sizes do not match: {n} and {a.size}")
            n = a.size
    return n
