"""How much memory a run will take, estimated before it is allocated, and the limit it must fit in.

:func:`papercd.simulate` calls :func:`check_memory` before it samples a signal
or sizes a delay line, so that a run too large for the machine fails at once
with one line naming the parameters that make it large, instead of being
killed by the operating system halfway (a Linux OOM kill gives no Python
error at all).

What is counted (float64 unless said): the ``y`` and ``u`` records, ``N x B``
each (``N`` steps including both ends, ``B`` loops), unless the caller passes
its own ``out`` records; each sampled signal, ``N x 1`` or ``N x B``; the
plant's delay line, ``(max l / (v_min dt) + 4) x B`` at constant speed and
five arrays of that size for a time-varying speed (positions, integrals,
inputs and their set-up); the controller's arrays as constructed, plus its
state (``state()``: what grows with the batch) per loop times ``B``, once
more for the copy in the result's final state (as is the delay line); and
the compiled kernel's table of five int64 per step. Python objects and numpy temporaries of one row
are not counted.

The limit is, in this order: the value given to :func:`set_memory_limit`;
else the environment variable ``PAPERCD_MEMORY_LIMIT`` (bytes with an
optional unit, ``"8GiB"``, ``"500MB"``, or a percentage of the available
memory, ``"50%"``, or ``"off"``); else :data:`DEFAULT_FRACTION` of the memory
available when the run starts (Linux ``MemAvailable``, or the cgroup's
remaining allowance when that is smaller).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from .._memory import (_ENV, DEFAULT_FRACTION, RunTooLargeError, _fmt_bytes, _parse_limit,  # noqa: F401
                       available_memory, memory_limit, set_memory_limit)

__all__ = ["MemoryEstimate", "RunTooLargeError", "estimate_memory", "estimate_cd_memory", "check_memory",
           "set_memory_limit", "memory_limit", "available_memory", "steps_of", "DEFAULT_FRACTION"]

class MemoryEstimate(NamedTuple):
    """Bytes a run will allocate, by part.

    Attributes
    ----------
    total : float
        Sum of the parts, bytes (a float: an absurd run may exceed any integer type).
    parts : tuple of (str, float, str, tuple of str)
        ``(what, bytes, how it is sized, parameters that drive it)``, largest first.
    """

    total: float
    parts: tuple[tuple[str, float, str, tuple[str, ...]], ...]


def _count(x: float) -> str:
    return f"{x:,.0f}" if x < 1e9 else f"{x:.3g}"


def _loops(b: int) -> str:
    return "1 loop" if b == 1 else f"{_count(b)} loops"


def _nbytes(obj: Any, seen: set[int], depth: int = 0) -> int:
    """Bytes of the numpy arrays an object holds in its attributes (and their containers)."""
    if id(obj) in seen or depth > 4:
        return 0
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        root = obj
        while isinstance(root.base, np.ndarray):  # a view: the memory is its root array's, counted once
            root = root.base
        if root is not obj and id(root) in seen:
            return 0
        seen.add(id(root))
        return int(root.nbytes)
    if isinstance(obj, dict):
        return sum(_nbytes(v, seen, depth + 1) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return sum(_nbytes(v, seen, depth + 1) for v in obj)
    d = getattr(obj, "__dict__", None)
    if d is not None and depth < 4 and not isinstance(obj, type):
        return sum(_nbytes(v, seen, depth + 1) for v in d.values())
    return 0


def _state_bytes(controller: Any) -> float:
    """Bytes of a controller's per-loop state: its ``state()``, arrays and lists of numbers alike.

    A controller's shared data (a fuzzy controller's precomputed table, megabytes) is not in its
    state and does not grow with the batch; counting every array it holds per loop would
    multiply that table by the batch.
    """
    state = getattr(controller, "state", None)
    if state is None:
        return 0.0
    try:
        try:
            root = state(arrays=True)  # numpy arrays, not their JSON lists (a large delay line costs)
        except TypeError:  # a controller without the keyword (a user's class)
            root = state()
    except Exception:  # noqa: BLE001 - an estimate: a state that cannot be taken counts as empty
        return 0.0
    total, stack = 0.0, [root]
    while stack:
        x = stack.pop()
        if isinstance(x, np.ndarray):
            total += x.nbytes
        elif isinstance(x, dict):
            stack.extend(x.values())
        elif isinstance(x, (list, tuple)):
            if x and all(isinstance(v, (int, float)) for v in x):
                total += 8.0 * len(x)
            else:
                stack.extend(x)
    return total


def _signal_columns(sig: Any, batch: int) -> int | None:
    """Columns a sampled signal will have (1: shared by the loops), or ``None`` when there is none.

    A callable's shape is known only once it is called: it is counted as one
    shared column, its most common form.
    """
    if sig is None:
        return None
    from ..plant.disturbances import Signal

    if isinstance(sig, Signal):
        parts = [getattr(sig, k) for k in ("a", "b") if isinstance(getattr(sig, k, None), Signal)]
        if parts:  # a sum or a scaled signal
            return max(_signal_columns(p, batch) or 1 for p in parts)
        values = getattr(sig, "values", None)
        if isinstance(values, np.ndarray):
            return int(values.shape[1]) if values.ndim == 2 else 1
        for attr in ("size", "value"):
            v = getattr(sig, attr, None)
            if isinstance(v, np.ndarray) and v.size > 1:
                return batch
        bs = getattr(sig, "batch_size", 1)
        return int(bs) if isinstance(bs, int) else 1
    if callable(sig):
        return 1
    arr = np.asarray(sig)
    return int(arr.shape[1]) if arr.ndim == 2 else 1


def _speed_info(speed: Any) -> tuple[float | None, bool]:
    """``(lowest relative speed or None if only sampling tells, varies in time or across loops)``."""
    if speed is None:
        return 1.0, False
    if isinstance(speed, (int, float, np.floating, np.integer)) and not isinstance(speed, bool):
        return float(speed), False
    from ..plant.disturbances import Constant, Signal

    if isinstance(speed, Constant):
        return float(np.min(speed.value)), speed.value.size > 1
    if isinstance(speed, Signal) or callable(speed):
        return None, True
    arr = np.asarray(speed, dtype=float)
    if arr.size == 0:
        return None, True
    return float(arr.min()), bool(np.any(arr != arr.flat[0]))


def estimate_memory(plant: Any, controller: Any, n_steps: int | float, batch: int, *, dt: float,
                    signals: dict[str, Any] | None = None, speed: Any = None, records: bool = True,
                    compiled: bool = True, observer: int = 0) -> MemoryEstimate:
    """Estimate the bytes a run of :func:`papercd.simulate` allocates.

    Parameters
    ----------
    plant : FOPDT
        The process (its delays size the delay line).
    controller : Controller
        The constructed controller (its arrays per loop, times ``batch``).
    n_steps : int or float
        Steps of the run, both ends included (a float for a run too long to count).
    batch : int
        Loops.
    dt : float
        Simulation step, seconds.
    signals : dict of str to signal, optional
        ``{"setpoint": ..., "disturbance": ..., ...}`` as given to ``simulate``.
    speed : None, number, array, callable or Signal
        Relative machine speed. A time-varying one sizes the delay line for
        its minimum; a callable's minimum is known only once sampled, so it
        is counted at the nominal speed (``simulate`` checks again after
        sampling it).
    records : bool
        Count the two records (``False`` when the caller passes ``out``).
    compiled : bool
        Count the compiled kernel's per-step table.
    observer : int
        Values per loop-step of the observer record (``simulate(..., observer=True)``; 0: none).

    Returns
    -------
    MemoryEstimate
    """
    n, b = float(n_steps), int(batch)
    parts: list[tuple[str, float, str, tuple[str, ...]]] = []
    if records:
        parts.append(("records y and u", 2 * 8 * n * b, f"2 x {_count(n)} steps x {_loops(b)}",
                      ("t_end", "dt", "batch")))
    for name, sig in (signals or {}).items():
        cols = _signal_columns(sig, b)
        if cols is not None:
            parts.append((f"signal {name}", 8 * n * cols, f"{_count(n)} steps x {cols} column(s)",
                          ("t_end", "dt", name)))
    if speed is not None and not isinstance(speed, (int, float, np.floating, np.integer)):
        cols = _signal_columns(speed, b)
        parts.append(("signal speed", 8 * n * (cols or 1), f"{_count(n)} steps x {cols or 1} column(s)",
                      ("t_end", "dt", "speed")))
    delays = np.asarray(plant.delay, dtype=float).reshape(-1)
    vmin, varying = _speed_info(speed)
    v = vmin if vmin is not None and vmin > 0 else 1.0  # unknown until sampled: the nominal speed
    rows = (float(delays.max()) if delays.size else 0.0) / (v * dt)
    # x 2: the live line and its copy in the result's final state; a transport delay line keeps
    # positions, integrals and inputs (and its set-up temporaries)
    copies = 2 * (5 if varying else 1)
    per = "(speed x dt)" if speed is not None else "dt"
    parts.append(("plant delay line", copies * 8 * (rows + 4) * b,
                  f"{f'{copies} x ' if copies > 1 else ''}{_count(rows)} steps (plant.delay / {per}) x "
                  f"{_loops(b)}", ("plant.delay", "dt", *(("speed",) if speed is not None else ()), "batch")))
    cb = max(1, int(getattr(controller, "batch_size", 1) or 1))
    held = _nbytes(controller, set())  # what the constructed controller holds, shared tables included
    per_loop = _state_bytes(controller) / cb  # its state (what reset() sizes per loop, and state() copies)
    ctrl = held + per_loop * (b - cb) + per_loop * b  # resized to b loops, and the copy in the final state
    parts.append(("controller", float(max(ctrl, 0.0)),
                  f"{type(controller).__name__}: 2 x {_fmt_bytes(per_loop)} of state per loop x {_loops(b)}"
                  f" + {_fmt_bytes(max(held - per_loop * cb, 0.0))} shared", ("controller", "batch")))
    if compiled:
        parts.append(("compiled step table", 5 * 8 * n, f"5 x {_count(n)} steps", ("t_end", "dt")))
        if not varying:
            # the fixed-delay kernels (sim/fast.py) work on copies of the plant's and the controller's
            # delay lines in a blocked layout of 64 lanes (a batch padded to a multiple of 64), beside
            # the live ones (the state is handed back without a second copy, load_state(copy=False))
            lanes = -(-b // 64) * 64
            parts.append(("plant delay line, compiled copy", (8 * (rows + 4) + per_loop) * lanes,
                          f"{_count(rows)} steps (plant.delay / {per}) x {lanes} lanes (the batch padded to 64), "
                          "with the controller's state", ("plant.delay", "dt", "batch")))
    if observer:
        parts.append(("observer record", 8 * n * b * observer, f"{observer} x {_count(n)} steps x {_loops(b)}",
                      ("t_end", "dt", "batch", "observer")))
    parts.sort(key=lambda p: -p[1])
    return MemoryEstimate(float(sum(p[1] for p in parts)), tuple(parts))


def estimate_cd_memory(process: Any, n_scans: int | float, *, dt: float, scan_time: float, speed: Any = None,
                       md: bool = True) -> MemoryEstimate:
    """Estimate the bytes a run of :func:`papercd.sim.simulate_cd` allocates.

    Parameters
    ----------
    process : CDProcess
        The process: ``n_zones``, ``n_bins`` and its zone dynamics' delay.
    n_scans : int or float
        Scans of the run.
    dt : float
        Simulation step, seconds.
    scan_time : float
        The gauge's scan time, seconds (a whole number of ``dt``).
    speed : None, number, array, callable or Signal
        Relative machine speed (as for :func:`estimate_memory`).
    md : bool
        The disturbance has an MD variation (sampled on the simulation grid).

    Returns
    -------
    MemoryEstimate
        Parts: the per-step arrays (time grid, MD variation and its sampling
        temporaries, speed; ``K S / dt`` samples), the per-scan records (five profiles of ``n_bins``, the
        actuators and zone measurements of ``n_zones``, the drift profiles),
        the zones' delay line (twice: live and the result's copy) and the
        one-scan buffer of the zones' outputs. Parameters are named
        ``n_scans``, ``scan_time``, ``dt``, ``n_bins``, ``n_zones``,
        ``dynamics.delay`` and ``speed``.
    """
    k, m, z = float(n_scans), int(process.n_bins), int(process.n_zones)
    ns = float(scan_time) / float(dt)
    steps = k * ns + 1.0
    # the time grid; the MD variation with two sampling temporaries of its size (a sum of signals);
    # a varying speed's samples
    per_step = 1 + 3 * int(md) + int(speed is not None and not isinstance(speed, (int, float, np.floating,
                                                                                      np.integer)))
    parts: list[tuple[str, float, str, tuple[str, ...]]] = [
        ("per-step arrays", 8.0 * per_step * steps,
         f"{per_step} x {_count(steps)} steps (n_scans x scan_time / dt)", ("n_scans", "scan_time", "dt")),
        ("scan records", 8.0 * k * (6 * m + 2 * z),
         f"{_count(k)} scans x (6 x {m:,} bins + 2 x {z:,} zones)", ("n_scans", "n_bins", "n_zones")),
        ("scan buffer", 8.0 * (ns + 1.0) * z, f"{_count(ns + 1.0)} steps (scan_time / dt) x {z:,} zones",
         ("scan_time", "dt", "n_zones")),
    ]
    delays = np.asarray(process.dynamics.delay, dtype=float).reshape(-1)
    vmin, varying = _speed_info(speed)
    v = vmin if vmin is not None and vmin > 0 else 1.0
    rows = (float(delays.max()) if delays.size else 0.0) / (v * float(dt))
    copies = 2 * (5 if varying else 1)
    parts.append(("zone delay line", copies * 8.0 * (rows + 4.0) * z,
                  f"{copies} x {_count(rows)} steps (dynamics.delay / dt) x {z:,} zones",
                  ("dynamics.delay", "dt", *(("speed",) if speed is not None else ()), "n_zones")))
    parts.sort(key=lambda p: -p[1])
    return MemoryEstimate(float(sum(p[1] for p in parts)), tuple(parts))


# ---------------------------------------------------------------------------- the limit
def check_memory(estimate: MemoryEstimate, where: str = "simulate()", subject: str = "the run needs") -> None:
    """Raise :class:`RunTooLargeError` if ``estimate`` exceeds :func:`memory_limit`.

    The message is one line: the estimate, the limit and how to change it,
    and the largest parts with the parameters that size them.

    Parameters
    ----------
    estimate : MemoryEstimate
        What the run will allocate (:func:`estimate_memory`).
    where : str
        The call the message starts with.
    subject : str
        What needs the memory, as the message says it (``"the run needs"``).

    Raises
    ------
    RunTooLargeError
        The estimate is over the limit; ``parameters`` names what sizes it.
    """
    limit, source = memory_limit()
    if limit is None or estimate.total <= limit:
        return
    top = [p for p in estimate.parts if p[1] > 0.05 * estimate.total][:3] or list(estimate.parts[:1])
    detail = "; ".join(f"{what} {_fmt_bytes(nb)} = {how}" for what, nb, how, _ in top)
    params = tuple(dict.fromkeys(p for part in top for p in part[3]))
    raise RunTooLargeError(
        f"{where}: {subject} about {_fmt_bytes(estimate.total)}, more than the limit of "
        f"{_fmt_bytes(limit)} ({source}; papercd.sim.set_memory_limit() or {_ENV} changes it): {detail} "
        f"(sized by {', '.join(params)})", params)


def steps_of(t_end: float, dt: float, t_start: float = 0.0) -> float:
    """Steps of the grid ``t_start .. t_end`` by ``dt``, both ends, without allocating it.

    Parameters
    ----------
    t_end, dt, t_start : float
        The grid of :func:`papercd.sim.time_grid`.

    Returns
    -------
    float
        The number of grid points (a float: it may be beyond any integer type).
    """
    span = float(t_end) - float(t_start)
    return math.floor(span / float(dt) + 0.5) + 1.0
