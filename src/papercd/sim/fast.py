"""Compiled closed-loop kernels (numba): the same arithmetic as the numpy engine, faster.

:func:`papercd.simulate` calls :func:`run_prefix` when ``backend`` is
``"auto"`` (numba importable and the loop supported) or ``"numba"``. The
kernel runs steps ``0 .. N-2`` of the loop; the numpy engine then takes the
final-state snapshot and does the last sample itself, so
:attr:`SimResult.final_state` and the controller object's state after the
run are exactly what the numpy path leaves (a compiled run can be continued
by either backend).

Why hand-written kernels rather than compiling the controller classes: the
classes are numpy code over a ``(B,)`` batch, one Python call per sample;
the kernels fuse the plant, the controller, the limits and the recording
into one loop over time and batch with every state in registers or L1.
Each kernel mirrors its controller's numpy code operation by operation
(same discretisation, same order of floating-point operations, no fused
multiply-add: ``fastmath=False``), so the two backends agree to rounding
(in practice bit for bit). ``tests/test_fast.py`` checks every family
against the numpy path.

Supported: constant-speed :class:`~papercd.plant.fopdt.FOPDT` (exact lag,
delay line, fractional delay), every signal the engine takes (setpoint,
input and output disturbance, noise as per-step arrays), output and rate
limits, non-finite measurement handling, ``state=`` continuation, and the
controller families registered in :data:`KERNELS`. Not supported (the
engine falls back to numpy under ``backend="auto"``): a time-varying
machine speed, speed-reading controllers, a controller in manual mode, and
controller classes not registered here (subclasses included, since they may
change the arithmetic).

Batch layout: the batch is cut into blocks of :data:`BLOCK` loops; each
block runs the whole horizon with the time loop outside and the block's
loops inside (SIMD over loops, states in L1; see
``benchmarks/bench_fast.py`` for the measured choice).
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

__all__ = ["available", "KERNELS", "unsupported_reason", "run_prefix", "BLOCK", "require_numba"]

try:  # numba is optional: papercd[fast]
    import numba as _numba

    _njit = _numba.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
    _HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only without numba
    _numba = None
    _HAVE_NUMBA = False

    def _njit(f: Callable) -> Callable:
        return f

#: Loops per block of the compiled kernels (time inside each block).
BLOCK = 64


def available() -> bool:
    """Whether numba is importable (the compiled backend can run)."""
    return _HAVE_NUMBA


def require_numba() -> None:
    """Raise a clear :class:`ImportError` if numba is missing."""
    if not _HAVE_NUMBA:
        raise ImportError("backend='numba' needs numba, which is not installed: pip install papercd[fast]")


# ---------------------------------------------------------------------------
# shared pieces of every kernel
# ---------------------------------------------------------------------------
# The plant, the signals and the measurement hold are written out in each kernel
# (marked "plant" / "measure" / "hold"): numba passes arrays to an out-of-line helper
# with reference-count updates (~20 ns a call, and no SIMD), and its IR inlining did
# not remove that cost here. Helpers below take and return scalars only.
@_njit
def _limit(u_raw, u_last, du, lo, hi):
    # Controller._limit: non-finite -> last command, rate clip, range clip (min(max(.)))
    u = u_raw if np.isfinite(u_raw) else u_last
    u = min(max(u, u_last - du), u_last + du)
    return min(max(u, lo), hi)


@_njit
def _wrap(j, size):
    # Ring index j mod size for j in (-size, size): a select, not an integer division.
    return j + size if j < 0 else j


# ---------------------------------------------------------------------------
# PI (control/pi.py)
# ---------------------------------------------------------------------------
@_njit
def _pi_kernel(n_run, m, phase0, blk,
               x, phi, c_new, c_old, nd, buf, k0, fractional,
               r, d_in, d_out, nz, has_din, has_dout, has_nz,
               u, u_last, y_last, r_last, nan_count, du, lo, hi,
               kp, c_track, integral, e_st,
               y_rec, u_rec):
    B = x.shape[0]
    size = buf.shape[0]
    for b0 in range(0, B, blk):
        b1 = min(b0 + blk, B)
        for k in range(n_run):
            row = (k0 + k) % size
            tick = (k + phase0) % m == 0
            for b in range(b0, b1):
                # measure: y = x + d_out + noise (engine order)
                y = x[b]
                if has_dout:
                    y = y + d_out[k, b]
                if has_nz:
                    y = y + nz[k, b]
                y_rec[k, b] = y
                if tick:
                    # hold: non-finite y -> last valid one, counted (branch-free: SIMD)
                    bad = not np.isfinite(y)
                    nan_count[b] += bad
                    yc = y_last[b] if bad else y
                    rc = r[k, b]
                    # PI._control
                    e = rc - yc
                    u_raw = kp[b] * e + integral[b]
                    ub = _limit(u_raw, u_last[b], du[b], lo[b], hi[b])
                    # PI._commit: integral = u + c_track e, c_track = ki ts - kp
                    integral[b] = ub + c_track[b] * e
                    e_st[b] = e
                    u_last[b] = ub
                    y_last[b] = yc
                    r_last[b] = rc
                    u[b] = ub
                ub = u[b]
                u_rec[k, b] = ub
                # plant: DiscreteFOPDT.advance at constant speed
                buf[row, b] = ub + d_in[k, b] if has_din else ub
                j = _wrap(row - nd[b], size)
                xv = phi[b] * x[b] + c_new[b] * buf[j, b]
                if fractional:
                    xv = xv + c_old[b] * buf[_wrap(j - 1, size), b]
                x[b] = xv


def _bc(a: Any, batch: int) -> np.ndarray:
    """Parameter or state as a fresh contiguous ``(B,)`` float array."""
    return np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype=float), (batch,))).copy()


def _pi_run(ctrl: Any, common: dict[str, Any]) -> None:
    b = common["batch"]
    kp, c_track = _bc(ctrl.kp, b), _bc(ctrl._c_track, b)
    integral, e_st = _bc(ctrl.integral, b), _bc(ctrl._e, b)
    _pi_kernel(*common["head"], *common["plant"], *common["signals"], *common["base"],
               kp, c_track, integral, e_st, *common["rec"])
    ctrl.integral, ctrl._e = integral, e_st


# ---------------------------------------------------------------------------
# registry and driver
# ---------------------------------------------------------------------------
#: Compiled controller families: exact class name -> runner(controller, common arrays).
KERNELS: dict[str, Callable[[Any, dict[str, Any]], None]] = {"PI": _pi_run}


def _kernel_for(controller: Any) -> Callable | None:
    cls = type(controller)
    run = KERNELS.get(cls.__name__)
    # Only the library's own class: a subclass may change the arithmetic.
    if run is None or not cls.__module__.startswith("papercd.control"):
        return None
    return run


def unsupported_reason(sim: Any, controller: Any) -> str | None:
    """Why a loop cannot run compiled (``None`` if it can).

    Parameters
    ----------
    sim : DiscreteFOPDT
        The discretised plant the engine built.
    controller : Controller
        The controller, already reset or loaded with its state.

    Returns
    -------
    str or None
        A short reason, or ``None`` when the compiled path supports the loop.
    """
    if not _HAVE_NUMBA:
        return "numba is not installed (pip install papercd[fast])"
    if _kernel_for(controller) is None:
        return f"no compiled kernel for controller {type(controller).__name__}"
    if getattr(sim, "transport", None) is not None:
        return "time-varying machine speed (transport delay) runs on numpy"
    if getattr(controller, "uses_speed", False):
        return f"{type(controller).__name__} reads the machine speed"
    if controller.manual:
        return "controller is in manual mode"
    return None


def _as_2d(a: np.ndarray | None, n: int, batch: int) -> np.ndarray:
    """Engine signal (None, (N,), (N,1) or (N,B)) as an (N,B) view (stride 0 where shared)."""
    if a is None:
        return np.broadcast_to(np.zeros((1, 1)), (n, batch))
    a = np.asarray(a, dtype=float)
    if a.ndim == 1:
        a = a[:, None]
    return np.broadcast_to(a, (n, batch))


def run_prefix(sim: Any, controller: Any, *, r: np.ndarray | None, d_in: np.ndarray | None,
               d_out: np.ndarray | None, noise: np.ndarray | None, u: np.ndarray, phase0: int, m: int,
               n_run: int, y_rec: np.ndarray, u_rec: np.ndarray) -> np.ndarray:
    """Run the first ``n_run`` engine steps compiled, updating ``sim`` and ``controller`` in place.

    Parameters
    ----------
    sim : DiscreteFOPDT
        Constant-speed plant simulator (state advanced in place).
    controller : Controller
        Supported controller (see :func:`unsupported_reason`); its states are
        written back so the numpy engine can continue from step ``n_run``.
    r, d_in, d_out, noise : numpy.ndarray or None
        The engine's sampled signals, shape ``(N,)`` or ``(N, B)``.
    u : numpy.ndarray, shape (B,)
        Command held before step 0.
    phase0, m : int
        Controller phase offset and sample-time ratio ``ts / dt``.
    n_run : int
        Steps to run (the engine does the remaining one).
    y_rec, u_rec : numpy.ndarray, shape (N, B)
        Records; rows ``0 .. n_run-1`` are filled.

    Returns
    -------
    numpy.ndarray, shape (B,)
        The held command after step ``n_run - 1``.
    """
    run = _kernel_for(controller)
    if run is None:
        raise ValueError(unsupported_reason(sim, controller) or "unsupported loop")
    n_total, batch = y_rec.shape
    u = _bc(u, batch)
    x = _bc(sim.x, batch)
    lag = sim._lag
    buf = np.ascontiguousarray(sim.buffer, dtype=float)
    inf = np.full(batch, np.inf)
    du = inf if controller.rate_limit is None else _bc(controller.rate_limit * controller.ts, batch)
    lo = -inf if controller.u_min is None else _bc(controller.u_min, batch)
    hi = inf if controller.u_max is None else _bc(controller.u_max, batch)
    u_last, y_last, r_last = (_bc(getattr(controller, a), batch) for a in ("_u_last", "_y_last", "_r_last"))
    nan_count = np.ascontiguousarray(np.broadcast_to(controller.nan_count, (batch,)), dtype=np.int64).copy()
    yr = y_rec if y_rec.flags.c_contiguous else np.empty_like(y_rec)
    ur = u_rec if u_rec.flags.c_contiguous else np.empty_like(u_rec)
    sig = lambda a: _as_2d(a, n_total, batch)  # noqa: E731
    common = {
        "batch": batch,
        "head": (int(n_run), int(m), int(phase0), int(BLOCK)),
        "plant": (x, _bc(lag.phi, batch), _bc(lag.c_new, batch), _bc(lag.c_old, batch),
                  np.ascontiguousarray(np.broadcast_to(sim.n, (batch,)), dtype=np.int64), buf, int(sim.k),
                  bool(sim._fractional)),
        "signals": (sig(r), sig(d_in), sig(d_out), sig(noise), d_in is not None, d_out is not None,
                    noise is not None),
        "base": (u, u_last, y_last, r_last, nan_count, du, lo, hi),
        "rec": (yr, ur),
    }
    run(controller, common)
    if yr is not y_rec:
        y_rec[:n_run] = yr[:n_run]
        u_rec[:n_run] = ur[:n_run]
    sim.x = x
    sim.buffer = buf
    sim.k = int(sim.k) + int(n_run)
    controller._u_last, controller._y_last = u_last, y_last
    if n_run > (-phase0) % m:  # some sample was taken: r_last as step_array leaves it
        # (the engine passes r[k]: a scalar for a shared setpoint, 0.0 for none)
        controller._r_last = r_last if (r is not None and np.ndim(r) == 2) else \
            (np.float64(r_last[0]) if r is not None else 0.0)
    controller.nan_count = nan_count
    return u
