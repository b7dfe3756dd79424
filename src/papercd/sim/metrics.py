"""Closed-loop performance metrics per time window, vectorised over loops.

This module implements the metrics of docs/scenarios.md ("Metrics and windows"):
error integrals, step-response figures, disturbance peak and recovery,
control effort and a stability flag, each computed per loop over a time
window of a simulated record.

Conventions
-----------
* ``t`` has shape ``(N,)`` with a uniform step ``dt``.  ``r``, ``y`` and
  ``u`` have shape ``(N,)`` or ``(N, B)``; a 1-D array (or a single column)
  is broadcast against the others, and a record in which every signal is
  1-D is a batch of ``B = 1`` loop.  Every result has shape ``(B,)``.
* A window ``(t0, t1)`` holds the samples with ``t0 <= t < t1``; the end
  point is included as well when ``t1`` is the record's last time
  (``t1 >= t[-1]``).  Comparisons use a tolerance of ``1e-6 * dt`` so that
  accumulated rounding in ``t`` (``k * dt``) does not move a sample across a
  window edge.  Times inside a window are measured from ``t0``.
* ``e = r - y``.
* The loop starts from rest with ``r = 0`` before ``t[0]``: the step of a
  window that starts at the record's first sample is ``r[0] - 0``.

Metrics
-------
iae, ise, itae
    Trapezoidal integrals over the window of ``|e|``, ``e**2`` and
    ``(t - t0) |e|`` (the same rule as ``scipy.integrate.trapezoid(f, t)``,
    evaluated as a weighted sum ``w @ f`` to avoid full-size temporaries).
overshoot_pct
    ``100 * max(0, max(sign(step) * (y - r_final))) / |step|``; NaN when the
    window's step is zero.
rise_time
    ``t90 - t10``, the first times ``y`` reaches 10 % and 90 % of the step
    from the pre-step level (linear interpolation between samples); NaN when
    a level is never reached or the step is zero.
settling_time
    Time from ``t0`` after which ``|e| <= band * |step|`` for the rest of
    the window (the last exit from the band, linearly interpolated); 0 when
    always inside; NaN when still outside at the window's end or when the
    step is zero.
ss_error
    Mean of the samples of ``e`` in the window's last ``ss_span`` seconds.
peak_dev
    ``max |e|`` over the window.
recovery_time
    As ``settling_time`` but with the band ``band * |ref|`` (``ref`` = ``r``
    at the window's first sample), or ``band * |step|`` if ``ref == 0``, or
    the absolute ``band`` if both are zero; defined for every window.
tv_u, max_abs_u, tv_du, max_abs_du
    ``sum |u[k+1] - u[k]|``, ``max |u|``, and the same for ``du = diff(u)``,
    all over the window's samples only.
unstable
    ``y`` or ``u`` non-finite in the window, or ``|y|`` or ``|u|`` above
    ``bound * max(1, max |r|)`` (``max |r|`` over the whole record of that
    loop).  Every numeric metric of an unstable loop is NaN.

Backends
--------
``backend="numpy"`` computes the metrics with array operations (a dozen
passes over the window);  ``backend="numba"`` with the one-pass compiled
kernel of :mod:`papercd.sim.fast_metrics` (same definitions; the integrals
may differ from the numpy path's BLAS sums in the last bits);
``backend="auto"`` (default) takes the compiled path for records of at least
``2**21`` samples x loops when numba is installed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:  # pragma: no cover - import for annotations only
    import pandas

__all__ = [
    "METRIC_NAMES",
    "window_metrics",
    "compute_metrics",
    "is_unstable",
]

#: Names of the numeric metrics, in the order they are returned.  The
#: boolean ``"unstable"`` flag is returned in addition to these.
METRIC_NAMES: tuple[str, ...] = (
    "iae",
    "ise",
    "itae",
    "overshoot_pct",
    "rise_time",
    "settling_time",
    "ss_error",
    "peak_dev",
    "recovery_time",
    "tv_u",
    "max_abs_u",
    "tv_du",
    "max_abs_du",
)

_UNSTABLE = "unstable"
_RTOL_UNIFORM = 1e-6
_EDGE_TOL = 1e-6  # fraction of dt used when comparing times to window edges
_BACKENDS = ("auto", "numpy", "numba")
#: Smallest record (samples x loops) that backend="auto" sends to the compiled path.
#: Measured (benchmarks/bench_metrics.py, two windows): once loaded, the kernel is faster at
#: every size (1.3-2x for one loop, where the Python around it dominates; 5x and more from
#: 4 loops of 16,001 samples up), but its first call in a process costs numba's start-up,
#: ~0.35 s when no compiled code ran yet in the process (~10 ms to load the cached kernel
#: after a compiled simulate). At 2**21 (131 loops of the 160 s scenario at dt = 0.01 s) the
#: numpy path takes 60-170 ms and the kernel ~11 ms: below, a few calls would not repay that
#: start-up; above, every call saves 50 ms or more. Single loops always take the numpy path.
_AUTO_MIN_SIZE = 2**21

#: The numpy path works on blocks of whole loops of at most this many samples (32 MiB of float64
#: per temporary): its few (window x loops) temporaries then cost a bounded amount whatever the
#: batch, instead of twice the records (a 100,000-loop batch's metrics would need as much memory
#: again as its run). Loops are independent: a block's metrics are those of one pass, to the
#: rounding of the BLAS sums (whose order depends on the matrix's width, as between a batch and
#: one loop).
_NUMPY_BLOCK = 2**22


def _loop_blocks(rows: int, b: int) -> list[slice]:
    """Slices of whole loops (columns) with at most :data:`_NUMPY_BLOCK` samples each (one loop at least)."""
    per = max(1, _NUMPY_BLOCK // max(1, rows))
    return [slice(lo, min(b, lo + per)) for lo in range(0, b, per)]


# ---------------------------------------------------------------------------
# validation helpers
# ---------------------------------------------------------------------------
def _check_time(t: ArrayLike) -> tuple[NDArray[np.float64], float]:
    """Validate ``t`` (1-D, finite, strictly increasing, uniform); return it and dt."""
    t = np.asarray(t, dtype=float)
    if t.ndim != 1:
        raise ValueError(f"t must be 1-D; got shape {t.shape}")
    if t.size < 2:
        raise ValueError(f"t must have at least 2 samples; got {t.size}")
    if not np.isfinite(t).all():
        raise ValueError("t must be finite")
    dts = np.diff(t)
    if not (dts > 0).all():
        raise ValueError("t must be strictly increasing")
    dt = float(t[-1] - t[0]) / (t.size - 1)
    if not np.allclose(dts, dt, rtol=_RTOL_UNIFORM, atol=0.0):
        raise ValueError(
            f"t must have a uniform step (rtol {_RTOL_UNIFORM:g}); "
            f"steps range over [{dts.min():.6g}, {dts.max():.6g}]"
        )
    return t, dt


def _as_columns(name: str, x: ArrayLike, n: int) -> NDArray[np.float64]:
    """Return ``x`` as a float array of shape ``(n, B)``; ValueError naming ``name``."""
    x = np.asarray(x, dtype=float)
    if x.ndim == 1 and x.shape[0] == n:
        return x[:, None]
    if x.ndim == 2 and x.shape[0] == n:
        if x.shape[1] == 0:
            raise ValueError(f"{name} must have at least one column; got shape {x.shape}")
        return x
    raise ValueError(f"{name} must have shape ({n},) or ({n}, B); got shape {x.shape}")


def _broadcast_signals(
    n: int, signals: Sequence[tuple[str, ArrayLike]]
) -> tuple[list[NDArray[np.float64]], int]:
    """Bring named signals to a common ``(n, B)`` shape (1 column broadcasts)."""
    cols = [(name, _as_columns(name, x, n)) for name, x in signals]
    widths = {c.shape[1] for _, c in cols}
    b = max(widths)
    for name, c in cols:
        if c.shape[1] not in (1, b):
            others = ", ".join(f"{nm}: {cc.shape}" for nm, cc in cols)
            raise ValueError(
                f"{name} has {c.shape[1]} columns, which does not match the "
                f"batch size {b} ({others})"
            )
    return [np.broadcast_to(c, (n, b)) for _, c in cols], b


def _check_band(band: float) -> float:
    band = float(band)
    if not (0.0 < band < 1.0):
        raise ValueError(f"band must be in (0, 1); got {band!r}")
    return band


def _check_bound(bound: float) -> float:
    bound = float(bound)
    if not (bound > 0.0):
        raise ValueError(f"bound must be > 0; got {bound!r}")
    return bound


def _threshold(
    r2: NDArray[np.float64], bound: float, b: int, use_numba: bool = False
) -> NDArray[np.float64]:
    """Per-loop instability threshold ``bound * max(1, max |r|)``, shape (b,)."""
    if r2.shape[1] > 1 and r2.strides[1] == 0:
        # a broadcast view of one column (SimResult's shared reference): the column's
        # values are the whole story, and reducing it avoids two (N, B) temporaries
        r2 = r2[:, :1]
    if use_numba:
        rmax, finite = _fast().column_abs_max(r2)  # one pass, no (N, B) temporary
    else:
        blocks = _loop_blocks(r2.shape[0], r2.shape[1])
        finite = all(bool(np.isfinite(r2[:, k]).all()) for k in blocks)
        rmax = np.concatenate([np.abs(r2[:, k]).max(axis=0) for k in blocks]) if finite else None
    if not finite:
        raise ValueError("r must be finite")
    thr = bound * np.maximum(1.0, rmax)
    # An infinite threshold would let +/-inf through the single `<=` test.
    thr = np.minimum(thr, np.finfo(float).max)
    return np.broadcast_to(thr, (b,)).copy()


def _window_slice(
    t: NDArray[np.float64], dt: float, window: object, argname: str
) -> tuple[float, float, int, int]:
    """Validate a window and return ``(t0, t1, i0, i1)`` with samples ``t[i0:i1]``."""
    try:
        t0, t1 = (float(v) for v in window)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise ValueError(f"{argname} must be a pair (t0, t1) of numbers; got {window!r}") from None
    if not (math.isfinite(t0) and math.isfinite(t1)):
        raise ValueError(f"{argname} must have finite ends; got {(t0, t1)!r}")
    if not t0 < t1:
        raise ValueError(f"{argname} must have t0 < t1; got {(t0, t1)!r}")
    tol = _EDGE_TOL * dt
    if t0 < t[0] - tol or t1 > t[-1] + tol:
        raise ValueError(
            f"{argname} {(t0, t1)!r} lies outside the record [{t[0]:g}, {t[-1]:g}]"
        )
    i0 = int(np.searchsorted(t, t0 - tol, side="left"))
    if t1 >= t[-1] - tol:
        i1 = t.size
    else:
        i1 = int(np.searchsorted(t, t1 - tol, side="left"))
    if i1 - i0 < 2:
        raise ValueError(f"{argname} {(t0, t1)!r} holds fewer than 2 samples")
    return t0, t1, i0, i1


# ---------------------------------------------------------------------------
# crossing-time helpers (vectorised over columns)
# ---------------------------------------------------------------------------
def _first_reach(
    y: NDArray[np.float64],
    level: NDArray[np.float64],
    sgn: NDArray[np.float64],
    tau: NDArray[np.float64],
) -> NDArray[np.float64]:
    """First time ``sgn * (y - level) >= 0``, interpolated; NaN if never."""
    n, b = y.shape
    cols = np.arange(b)
    # Fast paths (one boolean temporary) when every step has the same sign.
    if (sgn >= 0.0).all():
        reached = y >= level
    elif (sgn <= 0.0).all():
        reached = y <= level
    else:
        reached = (y - level) * sgn >= 0.0
    k = reached.argmax(axis=0)
    hit = reached[k, cols]
    km1 = np.maximum(k - 1, 0)
    y0 = y[km1, cols]
    y1 = y[k, cols]
    with np.errstate(all="ignore"):
        frac = np.where(k > 0, (level - y0) / (y1 - y0), 0.0)
    frac = np.clip(np.nan_to_num(frac, nan=0.0), 0.0, 1.0)
    out = tau[km1] + frac * (tau[k] - tau[km1])
    return np.where(hit, out, np.nan)


def _last_exit(
    ae: NDArray[np.float64], level: NDArray[np.float64], tau: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Time after which ``ae <= level`` for good (interpolated last exit).

    0 when ``ae`` is always inside, NaN when it is outside at the last sample.
    """
    n, b = ae.shape
    cols = np.arange(b)
    outside = ae > level
    anyout = outside.any(axis=0)
    last = (n - 1) - outside[::-1].argmax(axis=0)
    nxt = np.minimum(last + 1, n - 1)
    a0 = ae[last, cols]
    a1 = ae[nxt, cols]
    with np.errstate(all="ignore"):
        frac = (a0 - level) / (a0 - a1)
    frac = np.clip(np.nan_to_num(frac, nan=0.0), 0.0, 1.0)
    out = tau[last] + frac * (tau[nxt] - tau[last])
    out = np.where(last == n - 1, np.nan, out)
    return np.where(anyout, out, 0.0)


def _trapezoid_weights(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """Weights ``w`` with ``w @ f == scipy.integrate.trapezoid(f, x, axis=0)``."""
    d = np.diff(x)
    w = np.zeros_like(x)
    w[:-1] += 0.5 * d
    w[1:] += 0.5 * d
    return w


# ---------------------------------------------------------------------------
# core computation
# ---------------------------------------------------------------------------
def _core(
    tw: NDArray[np.float64],
    t0: float,
    rw: NDArray[np.float64],
    yw: NDArray[np.float64],
    uw: NDArray[np.float64],
    r_before: NDArray[np.float64],
    ymax: NDArray[np.float64],
    ymin: NDArray[np.float64],
    umax: NDArray[np.float64],
    umin: NDArray[np.float64],
    band: float,
    k_ss: int,
) -> dict[str, NDArray[np.float64]]:
    """All numeric metrics for finite, bounded window data of shape (n, b).

    Written to keep the number of full-size temporaries small: the error
    buffer is reused in place for ``|e|`` and then for ``diff(du)``.
    """
    tau = tw - t0
    w = _trapezoid_weights(tw)
    ref = rw[0]
    r_final = rw[-1]
    step = ref - r_before
    has_step = step != 0.0
    sgn = np.sign(step)
    abs_step = np.abs(step)
    safe_step = np.where(has_step, abs_step, 1.0)
    res: dict[str, NDArray[np.float64]] = {}

    buf = np.subtract(rw, yw)  # e = r - y
    res["ise"] = np.einsum("i,ij,ij->j", w, buf, buf)
    res["ss_error"] = buf[k_ss:].mean(axis=0)
    ae = np.abs(buf, out=buf)  # |e|, in place
    res["iae"] = w @ ae
    res["itae"] = (w * tau) @ ae
    res["peak_dev"] = ae.max(axis=0)

    dev = np.where(sgn > 0, ymax - r_final, r_final - ymin)
    res["overshoot_pct"] = np.where(has_step, 100.0 * np.maximum(dev, 0.0) / safe_step, np.nan)

    t10 = _first_reach(yw, r_before + 0.1 * step, sgn, tau)
    t90 = _first_reach(yw, r_before + 0.9 * step, sgn, tau)
    res["rise_time"] = np.where(has_step, t90 - t10, np.nan)

    settle = _last_exit(ae, band * abs_step, tau)
    res["settling_time"] = np.where(has_step, settle, np.nan)
    rec_band = np.where(ref != 0.0, band * np.abs(ref), np.where(has_step, band * abs_step, band))
    res["recovery_time"] = _last_exit(ae, rec_band, tau)

    du = np.diff(uw, axis=0)
    ddu = np.subtract(du[1:], du[:-1], out=buf[: du.shape[0] - 1])  # reuse buffer
    res["tv_du"] = np.abs(ddu, out=ddu).sum(axis=0)
    adu = np.abs(du, out=du)
    res["tv_u"] = adu.sum(axis=0)
    res["max_abs_du"] = adu.max(axis=0)
    res["max_abs_u"] = np.maximum(np.abs(umax), np.abs(umin))
    # Present the metrics in METRIC_NAMES order.
    return {name: res[name] for name in METRIC_NAMES}


def _metrics_one_window(
    t: NDArray[np.float64],
    dt: float,
    R: NDArray[np.float64],
    Y: NDArray[np.float64],
    U: NDArray[np.float64],
    thr: NDArray[np.float64],
    i0: int,
    i1: int,
    t0: float,
    t1: float,
    band: float,
    ss_span: float,
    use_numba: bool = False,
) -> dict[str, NDArray[np.float64]]:
    """Metrics of one validated window for validated ``(N, B)`` signals."""
    k_ss = _ss_start(t, dt, i0, i1, t1, ss_span)
    if use_numba:
        return _metrics_one_window_numba(t, R, Y, U, thr, i0, i1, t0, band, k_ss)
    b = Y.shape[1]
    blocks = _loop_blocks(i1 - i0, b)
    if len(blocks) > 1:  # bounded temporaries: one block of loops at a time
        parts = [_metrics_one_window(t, dt, R[:, k], Y[:, k], U[:, k], thr[k], i0, i1, t0, t1, band, ss_span)
                 for k in blocks]
        return {name: np.concatenate([p[name] for p in parts]) for name in parts[0]}
    rw, yw, uw = R[i0:i1], Y[i0:i1], U[i0:i1]
    with np.errstate(all="ignore"):
        # max/min propagate NaN, so one comparison each catches NaN, +/-inf
        # and values beyond the bound (thr is finite, see _threshold).
        ymax, ymin = yw.max(axis=0), yw.min(axis=0)
        umax, umin = uw.max(axis=0), uw.min(axis=0)
        good = (ymax <= thr) & (ymin >= -thr) & (umax <= thr) & (umin >= -thr)
    r_before = R[i0 - 1] if i0 > 0 else np.zeros(b)

    out = {name: np.full(b, np.nan) for name in METRIC_NAMES}
    if good.any():
        if good.all():
            sub = (rw, yw, uw, r_before, ymax, ymin, umax, umin)
        else:
            sub = (rw[:, good], yw[:, good], uw[:, good], r_before[good],
                   ymax[good], ymin[good], umax[good], umin[good])
        with np.errstate(all="ignore"):
            res = _core(t[i0:i1], t0, *sub, band=band, k_ss=k_ss)
        for name in METRIC_NAMES:
            out[name][good] = res[name]
    out[_UNSTABLE] = ~good
    return out


def _ss_start(t: NDArray[np.float64], dt: float, i0: int, i1: int, t1: float, ss_span: float) -> int:
    """First sample of the steady-state span ``t >= t1 - ss_span``, relative to ``i0``."""
    tol = _EDGE_TOL * dt
    k_ss = int(np.searchsorted(t, t1 - ss_span - tol, side="left"))
    return min(max(k_ss, i0), i1 - 1) - i0


def _metrics_one_window_numba(
    t: NDArray[np.float64],
    R: NDArray[np.float64],
    Y: NDArray[np.float64],
    U: NDArray[np.float64],
    thr: NDArray[np.float64],
    i0: int,
    i1: int,
    t0: float,
    band: float,
    k_ss: int,
) -> dict[str, NDArray[np.float64]]:
    """The compiled one-pass path of :func:`_metrics_one_window` (``papercd.sim.fast_metrics``)."""
    # tau, the trapezoid weights and w * tau exactly as _core forms them (window-length arrays)
    tw = t[i0:i1]
    tau = tw - t0
    w = _trapezoid_weights(tw)
    out = _fast().window_pass(R, Y, U, thr, i0, i1, k_ss, tau, w, w * tau, band)
    res = {name: out[i] for i, name in enumerate(METRIC_NAMES)}
    res[_UNSTABLE] = out[len(METRIC_NAMES)] != 0.0
    return res


def _fast():  # the compiled kernels, imported on first use (numba's import costs ~0.3 s)
    from . import fast_metrics

    return fast_metrics


def _check_backend(backend: object) -> str:
    if not isinstance(backend, str) or backend not in _BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(map(repr, _BACKENDS))}; got {backend!r}")
    if backend == "numba":
        _fast().require_numba()
    return backend


def _use_numba(backend: str, n: int, b: int) -> bool:
    """Whether a record of ``n`` samples of ``b`` loops goes to the compiled path."""
    if backend == "auto":
        return n * b >= _AUTO_MIN_SIZE and _fast().available()
    return backend == "numba"


def _prepare(
    t: ArrayLike, r: ArrayLike, y: ArrayLike, u: ArrayLike, band: float, bound: float, backend: str = "numpy"
) -> tuple[NDArray[np.float64], float, NDArray[np.float64], NDArray[np.float64],
           NDArray[np.float64], NDArray[np.float64], float, bool]:
    t_arr, dt = _check_time(t)
    band = _check_band(band)
    bound = _check_bound(bound)
    n = t_arr.size
    r2 = _as_columns("r", r, n)
    (R, Y, U), b = _broadcast_signals(n, [("r", r2), ("y", y), ("u", u)])
    use_numba = _use_numba(backend, n, b)
    thr = _threshold(r2, bound, b, use_numba)
    return t_arr, dt, R, Y, U, thr, band, use_numba


def _check_ss_span(ss_span: float) -> float:
    ss_span = float(ss_span)
    if not (ss_span > 0.0):
        raise ValueError(f"ss_span must be > 0; got {ss_span!r}")
    return ss_span


# ---------------------------------------------------------------------------
# public API
# ---------------------------------------------------------------------------
def window_metrics(
    t: ArrayLike,
    r: ArrayLike,
    y: ArrayLike,
    u: ArrayLike,
    *,
    window: tuple[float, float],
    band: float = 0.02,
    bound: float = 1e3,
    ss_span: float = 10.0,
    backend: str = "auto",
) -> dict[str, NDArray[np.float64]]:
    """Compute every metric of one time window, per loop.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times, strictly increasing with a uniform step (rtol 1e-6).
    r, y, u : array_like, shape (N,) or (N, B)
        Reference, measured output and control signal.  A 1-D array (or a
        single column) is broadcast over the ``B`` loops.  ``r`` must be
        finite; ``y`` and ``u`` may hold NaN/inf (the loop is then unstable).
    window : tuple of float
        ``(t0, t1)`` with ``t[0] <= t0 < t1 <= t[-1]``.  The window holds the
        samples with ``t0 <= t < t1``, plus ``t1`` itself when ``t1`` is the
        record's last time.  It must hold at least 2 samples.
    band : float, optional
        Relative settling/recovery band, in (0, 1).  Default 0.02 (2 %).
    bound : float, optional
        A loop is unstable when ``|y|`` or ``|u|`` exceeds
        ``bound * max(1, max |r|)`` (``max |r|`` over the whole record of that
        loop) or when ``y`` or ``u`` is not finite in the window.  Default 1e3.
    ss_span : float, optional
        Length in seconds of the end part of the window over which the
        steady-state error is averaged.  Default 10.  If longer than the
        window, the whole window is used.
    backend : {"auto", "numpy", "numba"}, optional
        ``"numba"``: the compiled one-pass kernel of
        :mod:`papercd.sim.fast_metrics` (ImportError without numba);
        ``"numpy"``: array operations; ``"auto"`` (default): the compiled path
        when numba is importable and the record is large enough to gain by it.
        Both give the same metrics to rounding (see that module).

    Returns
    -------
    dict of str to ndarray, shape (B,)
        The float metrics named in :data:`METRIC_NAMES` and the boolean
        ``"unstable"``.  Every float metric of an unstable loop is NaN.

    Raises
    ------
    ValueError
        If an argument is malformed; the message names the argument.
    ImportError
        If ``backend="numba"`` and numba is not installed.

    Notes
    -----
    With ``e = r - y``, ``tau = t - t0``, ``step = r[i0] - r[i0 - 1]`` (with
    ``r[-1] = 0``: the loop starts from rest), ``ref = r[i0]`` and
    ``r_final = r`` at the window's last sample:

    * ``iae``, ``ise``, ``itae`` are trapezoidal integrals of ``|e|``,
      ``e**2`` and ``tau * |e|`` over the window's sample times (equal to
      ``scipy.integrate.trapezoid(f, t[window])``).
    * ``overshoot_pct = 100 * max(0, max(sign(step) * (y - r_final))) /
      |step|``.
    * ``rise_time = t90 - t10``, the first times ``y`` reaches
      ``r_before + 0.1 * step`` and ``r_before + 0.9 * step``; crossing times
      are linearly interpolated between samples.
    * ``settling_time`` is the (linearly interpolated) last time ``|e|``
      leaves the band ``band * |step|``, measured from ``t0``; 0 if ``|e|`` is
      always inside, NaN if it is outside at the window's last sample.
    * ``overshoot_pct``, ``rise_time`` and ``settling_time`` are NaN when
      ``step == 0``.
    * ``ss_error`` is the mean of the samples of ``e`` with
      ``t >= t1 - ss_span``.
    * ``peak_dev = max |e|``.
    * ``recovery_time`` is computed like ``settling_time`` with the band
      ``band * |ref|``, or ``band * |step|`` if ``ref == 0``, or ``band``
      (absolute) if both are zero.
    * ``tv_u = sum |diff(u)|``, ``max_abs_u = max |u|``, ``tv_du = sum
      |diff(du)|``, ``max_abs_du = max |du|`` with ``du = diff(u)`` taken
      over the window's samples only.

    No floating-point warning is emitted for non-finite inputs.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.linspace(0.0, 40.0, 4001)
    >>> y = 1.0 - np.exp(-t / 2.0)
    >>> m = window_metrics(t, np.ones_like(t), y, y, window=(0.0, 40.0))
    >>> round(float(m["iae"][0]), 3), round(float(m["rise_time"][0]), 3)
    (2.0, 4.394)
    """
    backend = _check_backend(backend)
    t_arr, dt, R, Y, U, thr, band, use_numba = _prepare(t, r, y, u, band, bound, backend)
    ss_span = _check_ss_span(ss_span)
    t0, t1, i0, i1 = _window_slice(t_arr, dt, window, "window")
    return _metrics_one_window(t_arr, dt, R, Y, U, thr, i0, i1, t0, t1, band, ss_span, use_numba)


def _default_name(i: int) -> str:
    return ("tracking", "disturbance")[i] if i < 2 else f"w{i}"


def compute_metrics(
    t: ArrayLike,
    r: ArrayLike,
    y: ArrayLike,
    u: ArrayLike,
    *,
    windows: Sequence[tuple[float, float]] | None = None,
    names: Sequence[str] | None = None,
    band: float = 0.02,
    bound: float = 1e3,
    ss_span: float = 10.0,
    backend: str = "auto",
) -> "pandas.DataFrame":
    """Compute the metrics of several windows as a long-form table.

    Parameters
    ----------
    t, r, y, u : array_like
        As in :func:`window_metrics`.
    windows : sequence of (float, float), optional
        Windows ``(t0, t1)``.  Default: the whole record, ``(t[0], t[-1])``,
        as one window named ``"all"`` (a default that follows the record;
        an experiment's own windows, such as the paper's tracking and
        disturbance halves, are the experiment's to pass).
    names : sequence of str, optional
        One unique name per window.  Default: ``"all"`` for the default
        window; for given windows ``"tracking"`` for the first,
        ``"disturbance"`` for the second, ``f"w{i}"`` for the others.
    band, bound, ss_span : float, optional
        As in :func:`window_metrics`.
    backend : {"auto", "numpy", "numba"}, optional
        As in :func:`window_metrics`.

    Returns
    -------
    pandas.DataFrame
        One row per (loop, window), ordered by loop and then by window, with
        the columns ``loop`` (int), ``window`` (str), ``t0``, ``t1``, the
        metrics of :data:`METRIC_NAMES` (float) and ``unstable`` (bool).

    Raises
    ------
    ValueError
        If an argument is malformed; the message names the argument
        (``windows[i]`` for a bad window).
    ImportError
        If ``backend="numba"`` and numba is not installed.
    """
    import pandas as pd

    backend = _check_backend(backend)
    t_arr, dt, R, Y, U, thr, band, use_numba = _prepare(t, r, y, u, band, bound, backend)
    ss_span = _check_ss_span(ss_span)
    if windows is None:
        windows = [(float(t_arr[0]), float(t_arr[-1]))]
        if names is None:
            names = ["all"]
    windows = list(windows)
    if not windows:
        raise ValueError("windows must hold at least one window")
    if names is None:
        names = [_default_name(i) for i in range(len(windows))]
    else:
        if isinstance(names, str):
            raise ValueError("names must be a sequence of str, not a str")
        names = list(names)
        if len(names) != len(windows):
            raise ValueError(
                f"names has {len(names)} entries but windows has {len(windows)}"
            )
        if not all(isinstance(nm, str) for nm in names):
            raise ValueError("names must hold only str")
        if len(set(names)) != len(names):
            raise ValueError(f"names must be unique; got {names!r}")

    slices = [_window_slice(t_arr, dt, w, f"windows[{i}]") for i, w in enumerate(windows)]
    b = Y.shape[1]
    nw = len(windows)
    per_window = [
        _metrics_one_window(t_arr, dt, R, Y, U, thr, i0, i1, t0, t1, band, ss_span, use_numba)
        for (t0, t1, i0, i1) in slices
    ]

    # Loop-major order: row index = loop * nw + window index.
    data: dict[str, object] = {
        "loop": np.repeat(np.arange(b, dtype=np.int64), nw),
        "window": np.tile(np.asarray(names, dtype=object), b),
        "t0": np.tile(np.array([s[0] for s in slices], dtype=float), b),
        "t1": np.tile(np.array([s[1] for s in slices], dtype=float), b),
    }
    for name in (*METRIC_NAMES, _UNSTABLE):
        data[name] = np.stack([pw[name] for pw in per_window], axis=1).reshape(-1)
    return pd.DataFrame(data)


def is_unstable(
    y: ArrayLike, u: ArrayLike, r: ArrayLike, *, bound: float = 1e3
) -> NDArray[np.bool_]:
    """Flag loops whose record is unstable.

    Parameters
    ----------
    y, u, r : array_like, shape (N,) or (N, B)
        Output, control signal and (finite) reference over the whole record.
        A 1-D array (or a single column) is broadcast over the ``B`` loops.
    bound : float, optional
        Relative bound; a loop is unstable when ``y`` or ``u`` is not finite
        somewhere, or ``|y|`` or ``|u|`` exceeds ``bound * max(1, max |r|)``.
        Default 1e3.

    Returns
    -------
    ndarray of bool, shape (B,)
        True for unstable loops.

    Raises
    ------
    ValueError
        If an argument is malformed; the message names the argument.
    """
    bound = _check_bound(bound)
    y_arr = np.asarray(y, dtype=float)
    if y_arr.ndim not in (1, 2) or y_arr.shape[0] == 0:
        raise ValueError(f"y must have shape (N,) or (N, B); got shape {y_arr.shape}")
    n = y_arr.shape[0]
    r2 = _as_columns("r", r, n)
    (R, Y, U), b = _broadcast_signals(n, [("r", r2), ("y", y_arr), ("u", u)])
    thr = _threshold(r2, bound, b)
    good = np.empty(b, dtype=bool)
    with np.errstate(all="ignore"):
        for k in _loop_blocks(n, b):  # bounded temporaries, one block of loops at a time
            good[k] = (np.abs(Y[:, k]) <= thr[k]).all(axis=0) & (np.abs(U[:, k]) <= thr[k]).all(axis=0)
    return ~good
