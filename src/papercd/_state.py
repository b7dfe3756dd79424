"""The encoding of a controller's saved state: plain JSON data that round-trips bit for bit.

:meth:`Controller.state` returns a dict that :func:`json.dumps` writes as it
is (strict JSON: ``allow_nan=False`` works), and :meth:`Controller.load_state`
restores it after :func:`json.loads` exactly, so a runtime can checkpoint a
running controller to a file and continue it later as if never stopped.

Encoding of one entry:

* a float array: ``{"dtype": "float64", "shape": [..], "data": [..]}``,
  ``data`` the values in C order as JSON numbers. Python writes a float as
  its shortest repr, which reads back as the same double (``-0.0`` too);
  the non-finite values, which strict JSON has no numbers for, are the
  strings ``"nan"``, ``"inf"`` and ``"-inf"`` (a NaN reads back as numpy's
  NaN, whatever its payload was);
* an integer array: the same with ``"dtype": "int64"`` and integers;
* a float scalar: a JSON number (or one of the three strings); an int, a
  bool, ``None`` and a string: themselves; a tuple: a list of encodings;
  a dict: a dict of encodings.

``state(arrays=True)`` gives the same entries with numpy arrays in place of
the array encodings (copies; for in-process use, where converting a large
delay line to a list would cost more than the run). :func:`decode` accepts
both forms.
"""

from __future__ import annotations

import contextlib
import contextvars
import math
from collections.abc import Iterator
from typing import Any

import numpy as np

__all__ = ["encode", "decode_array", "decode_float", "StateError"]

_NONFINITE = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}

# set only by engine_hand_back(): the compiled engines' own hand-back of a loop they ran
_ENGINE_HAND_BACK: contextvars.ContextVar[bool] = contextvars.ContextVar("papercd_engine_hand_back", default=False)


@contextlib.contextmanager
def engine_hand_back() -> Iterator[None]:
    """Internal to the compiled engines: inside, ``load_state`` takes non-finite values as they are.

    A compiled runner hands the states of the loops it ran back through the
    controller's and simulator's ``load_state`` (every entry's name, type and
    shape still checked), so that the numpy engine continues from them. A loop
    that diverged left NaN or inf in them, exactly as the numpy steps would
    have: the result must show the divergence (the tuner scores such a
    candidate as diverged), not fail on it. Outside this context (any state a
    user loads) the finiteness check stays. A context variable, so a thread
    or task running beside the engine is not affected.
    """
    token = _ENGINE_HAND_BACK.set(True)
    try:
        yield
    finally:
        _ENGINE_HAND_BACK.reset(token)


class StateError(ValueError):
    """A saved state that does not fit the controller: the message names the entry."""


def _number(x: float) -> float | str:
    if math.isfinite(x):
        return x
    return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")


def encode(value: Any, arrays: bool = False) -> Any:
    """One state entry as JSON data (or, with ``arrays``, arrays copied and everything else as JSON data)."""
    if isinstance(value, np.ndarray):
        if arrays:
            return value.copy()
        if value.dtype.kind == "f":
            flat = value.astype(np.float64, copy=False).ravel().tolist()
            if not np.isfinite(value).all():
                flat = [_number(v) for v in flat]
            return {"dtype": "float64", "shape": list(value.shape), "data": flat}
        if value.dtype.kind in "iu":
            return {"dtype": "int64", "shape": list(value.shape), "data": value.astype(np.int64).ravel().tolist()}
        if value.dtype.kind == "b":
            return {"dtype": "bool", "shape": list(value.shape), "data": value.ravel().tolist()}
        raise TypeError(f"cannot encode an array of {value.dtype}")
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return _number(float(value))
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, (tuple, list)):
        out = [encode(v, arrays) for v in value]
        return tuple(out) if arrays and isinstance(value, tuple) else out
    if isinstance(value, dict):
        return {k: encode(v, arrays) for k, v in value.items()}
    raise TypeError(f"cannot encode a {type(value).__name__} in a controller state")


def _floats(name: str, data: list) -> np.ndarray:
    out = np.empty(len(data))
    for i, v in enumerate(data):
        if isinstance(v, bool) or not isinstance(v, (int, float, str)):
            raise StateError(f"state entry {name!r}: data[{i}] must be a number, got {v!r}")
        if isinstance(v, str):
            if v not in _NONFINITE:
                raise StateError(f"state entry {name!r}: data[{i}] must be a number or 'nan', 'inf', '-inf', "
                                 f"got {v!r}")
            v = _NONFINITE[v]
        out[i] = v
    return out


def decode_array(name: str, value: Any, shape: tuple[int, ...], dtype: str = "float64", *,
                 finite: bool = True, shapes: tuple[tuple[int, ...], ...] = (), copy: bool = True) -> np.ndarray:
    """A state entry holding an array, checked: the array (a fresh copy) or :class:`StateError` naming ``name``.

    ``shape`` is the expected shape (``shapes``: further accepted shapes);
    ``finite`` refuses NaN and inf; ``copy=False`` takes a numpy array of the
    right dtype over as it is (its caller gives it up).
    """
    ok_shapes = (tuple(shape), *(tuple(s) for s in shapes))
    if isinstance(value, np.ndarray):
        arr = value
        kind = arr.dtype.kind
        if (dtype == "float64" and kind not in "f") or (dtype == "int64" and kind not in "iu") or \
                (dtype == "bool" and kind != "b"):
            raise StateError(f"state entry {name!r} must be an array of {dtype}, got {arr.dtype}")
        arr = np.array(arr, dtype=dtype, copy=True if copy else None)
    elif isinstance(value, dict):
        if set(value) != {"dtype", "shape", "data"}:
            raise StateError(f"state entry {name!r} must be an array encoding with keys dtype, shape, data, got "
                             f"keys {sorted(value)}")
        if value["dtype"] != dtype:
            raise StateError(f"state entry {name!r} must have dtype {dtype!r}, got {value['dtype']!r}")
        shp = value["shape"]
        if not isinstance(shp, list) or not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0
                                                for n in shp):
            raise StateError(f"state entry {name!r}: shape must be a list of sizes, got {shp!r}")
        data = value["data"]
        if not isinstance(data, list) or len(data) != math.prod(shp):
            raise StateError(f"state entry {name!r}: data must be a list of {math.prod(shp)} values for shape {shp}")
        if dtype == "float64":
            arr = _floats(name, data).reshape(shp)
        elif dtype == "int64":
            if not all(isinstance(v, int) and not isinstance(v, bool) for v in data):
                raise StateError(f"state entry {name!r}: data must hold integers")
            arr = np.array(data, dtype=np.int64).reshape(shp)
        else:
            if not all(isinstance(v, bool) for v in data):
                raise StateError(f"state entry {name!r}: data must hold true/false")
            arr = np.array(data, dtype=bool).reshape(shp)
    else:
        raise StateError(f"state entry {name!r} must be an array (or its encoding), got {type(value).__name__}")
    if arr.shape not in ok_shapes:
        raise StateError(f"state entry {name!r} must have shape {' or '.join(str(s) for s in ok_shapes)}, "
                         f"got {arr.shape}")
    if finite and dtype == "float64" and not np.isfinite(arr).all() and not _ENGINE_HAND_BACK.get():
        raise StateError(f"state entry {name!r} must be finite (a controller's states are)")
    return arr


def decode_float(name: str, value: Any, *, finite: bool = True) -> float:
    """A state entry holding a float scalar (a JSON number, or a numpy/Python float), checked."""
    if isinstance(value, str) and value in _NONFINITE:
        v = _NONFINITE[value]
    elif isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise StateError(f"state entry {name!r} must be a number, got {value!r}")
    else:
        v = float(value)
    if finite and not math.isfinite(v) and not _ENGINE_HAND_BACK.get():
        raise StateError(f"state entry {name!r} must be finite, got {value!r}")
    return v
