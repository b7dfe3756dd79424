"""Compiled (numba) one-pass kernels for :mod:`papercd.sim.metrics`.

:func:`papercd.sim.metrics.window_metrics` and
:func:`~papercd.sim.metrics.compute_metrics` call :func:`window_pass` when
``backend`` is ``"numba"``, or ``"auto"`` with numba importable and a large
enough record. The numpy path makes a dozen full passes over the ``(N, B)``
records (the error, reductions, argmax, ``np.diff``, the crossing searches)
and allocates several ``(N, B)`` temporaries; the kernel reads ``r``, ``y``
and ``u`` once, in time order, with the loops innermost, and keeps every
running quantity (sums, extrema, first-reach and last-exit indices) in a
small per-block state array.

Same definitions as the numpy path, operation by operation (``fastmath=False``,
no fused multiply-add): the same trapezoid weights (computed by the caller
with numpy), the same products (``ise`` term ``(w * e) * e`` as ``np.einsum``
forms it), the same interpolation and clipping of crossing times, the same NaN
rules. Sums are plain sequential sums over time, per loop. The numpy path's
column sums over ``axis=0`` of an ``(n, B)`` array are sequential as well
(numpy adds row after row), so most sums agree bit for bit; where numpy uses
other orders (``w @ |e|`` goes through BLAS; a single column is summed
pairwise), the two differ by rounding only. Being sequential per loop, the
kernel's result depends neither on the thread count nor on the batch size.

Batch layout: the loops are cut into blocks of :data:`BLK`; per block, every
running quantity is a row of ``BLK`` values in one flat array (rows at
compile-time constant distances, so LLVM can vectorise the loop over loops
without run-time overlap checks, as in :mod:`papercd.sim.fast`), and the
window's samples are walked in time order in tiles of :data:`TT` samples, every
block in turn within a tile (the tile's rows stay in cache while the blocks read
them; one block's whole horizon at a time reads 512-byte pieces 8 kB apart and
measured about twice as slow). A signal shared by every loop (an ``(N, 1)``
column, or a broadcast view like :class:`~papercd.SimResult`'s reference) is
read once per sample and copied into the block's row, never expanded to
``(N, B)``; records whose rows are contiguous (C order, or a slice of columns)
are read in place (:func:`as_kernel_signal`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .._jit import HAVE_NUMBA as _HAVE_NUMBA
from .._jit import inline as _inline
from .._jit import njit as _njit
from .._jit import require_numba as _require_numba

__all__ = ["available", "require_numba", "BLK", "TT", "N_OUT", "window_pass", "column_abs_max", "as_kernel_signal"]


def available() -> bool:
    """Whether numba is importable (the compiled metrics can run)."""
    return _HAVE_NUMBA


def require_numba() -> None:
    """Raise a clear :class:`ImportError` if numba is missing."""
    _require_numba(_HAVE_NUMBA)


#: Loops per block (a compile-time constant of the kernel).
BLK = 64
#: Samples per time tile (measured at batch 1000: 8, 16 and 32 alike within noise).
TT = 16

# rows of the per-block state array S (running quantities of each loop)
(_BAD, _YMAX, _YMIN, _UABS, _IAE, _ISE, _ITAE, _SS, _PEAK, _K10, _K90, _KS, _KR, _UPREV, _DPREV, _TVU,
 _TVDU, _MAXDU) = range(18)
_NS = 18
# rows of the per-block parameter array P
_THR, _SGN, _L10, _L90, _LS, _LR = range(6)
_NP = 6
# rows of the output: the metrics in papercd.sim.metrics.METRIC_NAMES order, then the unstable flag
(_O_IAE, _O_ISE, _O_ITAE, _O_OVER, _O_RISE, _O_SETTLE, _O_SS, _O_PEAK, _O_REC, _O_TVU, _O_MAXU, _O_TVDU,
 _O_MAXDU, _O_UNSTABLE) = range(14)
#: Number of output rows (13 metrics and the unstable flag).
N_OUT = 14


@_inline
def _u(i):
    # unsigned offsets: numba adds negative-index handling to signed ones, which stops SIMD
    return np.uint64(i)


# A signal is a tuple (flat, rs, cs): sample (row k, loop b) at flat[k * rs + b * cs], with cs = 0
# for a column shared by every loop (see as_kernel_signal).
@_inline
def _fill(sig, row, W, i, b0, nb):
    # W[i] = row `row` of a signal, block columns b0 .. b0 + nb
    flat, rs, cs = sig
    if cs == 0:
        v = flat[_u(row * rs)]
        for j in range(nb):
            W[_u(i * BLK + j)] = v
    else:
        o = row * rs + b0
        for j in range(nb):
            W[_u(i * BLK + j)] = flat[_u(o + j)]


@_inline
def _at(sig, row, b):
    flat, rs, cs = sig
    return flat[_u(row * rs + b * cs)]


@_inline
def _clip_frac(f):
    # np.clip(np.nan_to_num(f, nan=0.0), 0.0, 1.0): NaN -> 0, +inf -> 1, -inf -> 0
    if f != f:
        return 0.0
    if f < 0.0:
        return 0.0
    if f > 1.0:
        return 1.0
    return f


@_njit
def _first_reach_time(Y, i0, k, b, level, tau):
    # metrics._first_reach for a loop whose first reached sample is k (k >= 0)
    if k == 0:
        return tau[0] + 0.0 * (tau[0] - tau[0])
    y0 = _at(Y, i0 + k - 1, b)
    y1 = _at(Y, i0 + k, b)
    frac = _clip_frac((level - y0) / (y1 - y0))
    return tau[k - 1] + frac * (tau[k] - tau[k - 1])


@_njit
def _last_exit_time(R, Y, i0, n, k, b, level, tau):
    # metrics._last_exit for a loop whose last sample outside the band is k (-1: none)
    if k < 0:
        return 0.0
    if k == n - 1:
        return np.nan
    a0 = abs(_at(R, i0 + k, b) - _at(Y, i0 + k, b))
    a1 = abs(_at(R, i0 + k + 1, b) - _at(Y, i0 + k + 1, b))
    frac = _clip_frac((a0 - level) / (a0 - a1))
    return tau[k] + frac * (tau[k + 1] - tau[k])


@_njit
def _window_kernel(R, Y, U, i0, n, kss, tau, w, wt, thr, band, out):  # pragma: no cover - compiled
    B = out.shape[1]
    nblk = (B + BLK - 1) // BLK
    S_all = np.zeros(nblk * _NS * BLK)
    P_all = np.zeros(nblk * _NP * BLK)
    W = np.zeros(3 * BLK)
    nan = np.nan
    for bi in range(nblk):
        b0 = bi * BLK
        nb = min(BLK, B - b0)
        S = S_all[bi * _NS * BLK:(bi + 1) * _NS * BLK]
        P = P_all[bi * _NP * BLK:(bi + 1) * _NP * BLK]
        # ---- per-loop parameters and initial states (metrics._core's set-up)
        for j in range(nb):
            b = b0 + j
            ref = _at(R, i0, b)
            r_before = _at(R, i0 - 1, b) if i0 > 0 else 0.0
            step = ref - r_before
            abs_step = abs(step)
            P[_THR * BLK + j] = thr[b]
            # first reach of a level: y >= level for a rising step, y <= level for a falling
            # one, written (y - level) * sgn >= 0 (the same test for finite y; a zero step's
            # times are NaN anyway)
            P[_SGN * BLK + j] = 1.0 if step > 0.0 else -1.0
            P[_L10 * BLK + j] = r_before + 0.1 * step
            P[_L90 * BLK + j] = r_before + 0.9 * step
            P[_LS * BLK + j] = band * abs_step
            if ref != 0.0:
                P[_LR * BLK + j] = band * abs(ref)
            elif step != 0.0:
                P[_LR * BLK + j] = band * abs_step
            else:
                P[_LR * BLK + j] = band
            for s in range(_NS):
                S[s * BLK + j] = 0.0
            S[_YMAX * BLK + j] = -np.inf
            S[_YMIN * BLK + j] = np.inf
            S[_K10 * BLK + j] = -1.0
            S[_K90 * BLK + j] = -1.0
            S[_KS * BLK + j] = -1.0
            S[_KR * BLK + j] = -1.0
            # so that the first sample's "du" is u - u = 0 and adds nothing
            S[_UPREV * BLK + j] = _at(U, i0, b)
    # ---- one pass over the window's samples in time order: tiles of TT samples, the blocks
    # inside, the tile's samples inside that (a block's states stay in L1 for TT samples,
    # and the tile's rows of the records stay in cache until every block has read its part)
    for kt in range(0, n, TT):
        for bi in range(nblk):
            b0 = bi * BLK
            nb = min(BLK, B - b0)
            sb = bi * _NS * BLK
            pb = bi * _NP * BLK
            _tile(R, Y, U, i0, kt, min(kt + TT, n), kss, w, wt, S_all, sb, P_all, pb, W, b0, nb)
    # ---- finish: crossing times, NaN rules (metrics._core and _metrics_one_window)
    n_ss = float(n - kss)
    for bi in range(nblk):
        b0 = bi * BLK
        nb = min(BLK, B - b0)
        S = S_all[bi * _NS * BLK:(bi + 1) * _NS * BLK]
        P = P_all[bi * _NP * BLK:(bi + 1) * _NP * BLK]
        for j in range(nb):
            b = b0 + j
            if S[_BAD * BLK + j] != 0.0:
                for o in range(N_OUT - 1):
                    out[o, b] = nan
                out[_O_UNSTABLE, b] = 1.0
                continue
            ref = _at(R, i0, b)
            r_before = _at(R, i0 - 1, b) if i0 > 0 else 0.0
            r_final = _at(R, i0 + n - 1, b)
            step = ref - r_before
            has_step = step != 0.0
            abs_step = abs(step)
            out[_O_IAE, b] = S[_IAE * BLK + j]
            out[_O_ISE, b] = S[_ISE * BLK + j]
            out[_O_ITAE, b] = S[_ITAE * BLK + j]
            out[_O_SS, b] = S[_SS * BLK + j] / n_ss
            out[_O_PEAK, b] = S[_PEAK * BLK + j]
            out[_O_TVU, b] = S[_TVU * BLK + j]
            out[_O_MAXU, b] = S[_UABS * BLK + j]
            out[_O_TVDU, b] = S[_TVDU * BLK + j]
            out[_O_MAXDU, b] = S[_MAXDU * BLK + j]
            out[_O_UNSTABLE, b] = 0.0
            out[_O_REC, b] = _last_exit_time(R, Y, i0, n, int(S[_KR * BLK + j]), b, P[_LR * BLK + j], tau)
            if has_step:
                if step > 0.0:
                    dev = S[_YMAX * BLK + j] - r_final
                else:
                    dev = r_final - S[_YMIN * BLK + j]
                out[_O_OVER, b] = 100.0 * (dev if dev > 0.0 else 0.0) / abs_step
                k10 = int(S[_K10 * BLK + j])
                k90 = int(S[_K90 * BLK + j])
                if k10 >= 0 and k90 >= 0:
                    t10 = _first_reach_time(Y, i0, k10, b, P[_L10 * BLK + j], tau)
                    t90 = _first_reach_time(Y, i0, k90, b, P[_L90 * BLK + j], tau)
                    out[_O_RISE, b] = t90 - t10
                else:
                    out[_O_RISE, b] = nan
                out[_O_SETTLE, b] = _last_exit_time(R, Y, i0, n, int(S[_KS * BLK + j]), b,
                                                    P[_LS * BLK + j], tau)
            else:
                out[_O_OVER, b] = nan
                out[_O_RISE, b] = nan
                out[_O_SETTLE, b] = nan


@_njit
def _tile(R, Y, U, i0, k_lo, k_hi, kss, w, wt, S, sb, P, pb, W, b0, nb):  # pragma: no cover - compiled
    # window-relative samples k_lo .. k_hi - 1 of one block, whose rows start at S[sb], P[pb]
    for k in range(k_lo, k_hi):
        row = i0 + k
        _fill(R, row, W, 0, b0, nb)
        _fill(Y, row, W, 1, b0, nb)
        _fill(U, row, W, 2, b0, nb)
        wk = w[k]
        wtk = wt[k]
        kf = float(k)
        in_ss = k >= kss
        has_dd = k >= 2
        for j in range(nb):
            r = W[_u(j)]
            y = W[_u(BLK + j)]
            u = W[_u(2 * BLK + j)]
            th = P[_u(pb + _THR * BLK + j)]
            # NaN fails every comparison, so this one test catches NaN, +/-inf and |x| > thr
            # (metrics._metrics_one_window's test on the window's max and min)
            ok = (y <= th) & (y >= -th) & (u <= th) & (u >= -th)
            i = _u(sb + _BAD * BLK + j)
            S[i] = S[i] if ok else 1.0
            i = _u(sb + _YMAX * BLK + j)
            S[i] = y if y > S[i] else S[i]
            i = _u(sb + _YMIN * BLK + j)
            S[i] = y if y < S[i] else S[i]
            au = abs(u)
            i = _u(sb + _UABS * BLK + j)
            S[i] = au if au > S[i] else S[i]
            e = r - y
            ae = abs(e)
            # the integrals' terms as numpy forms them: einsum's (w * e) * e, w @ |e|, (w * tau) @ |e|
            S[_u(sb + _ISE * BLK + j)] += (wk * e) * e
            S[_u(sb + _IAE * BLK + j)] += wk * ae
            S[_u(sb + _ITAE * BLK + j)] += wtk * ae
            if in_ss:
                S[_u(sb + _SS * BLK + j)] += e
            i = _u(sb + _PEAK * BLK + j)
            S[i] = ae if ae > S[i] else S[i]
            # first sample at or beyond 10 % / 90 % of the step (index kept as a float)
            sg = P[_u(pb + _SGN * BLK + j)]
            i = _u(sb + _K10 * BLK + j)
            S[i] = kf if (S[i] < 0.0) & ((y - P[_u(pb + _L10 * BLK + j)]) * sg >= 0.0) else S[i]
            i = _u(sb + _K90 * BLK + j)
            S[i] = kf if (S[i] < 0.0) & ((y - P[_u(pb + _L90 * BLK + j)]) * sg >= 0.0) else S[i]
            # last sample outside the settling / recovery band
            i = _u(sb + _KS * BLK + j)
            S[i] = kf if ae > P[_u(pb + _LS * BLK + j)] else S[i]
            i = _u(sb + _KR * BLK + j)
            S[i] = kf if ae > P[_u(pb + _LR * BLK + j)] else S[i]
            # du = diff(u) and diff(du); the first sample's du is u - u = 0 (UPREV starts at u[i0])
            d = u - S[_u(sb + _UPREV * BLK + j)]
            ad = abs(d)
            S[_u(sb + _TVU * BLK + j)] += ad
            i = _u(sb + _MAXDU * BLK + j)
            S[i] = ad if ad > S[i] else S[i]
            if has_dd:
                S[_u(sb + _TVDU * BLK + j)] += abs(d - S[_u(sb + _DPREV * BLK + j)])
            S[_u(sb + _DPREV * BLK + j)] = d
            S[_u(sb + _UPREV * BLK + j)] = u


@_njit
def _abs_max_kernel(R, n, out):  # pragma: no cover - compiled
    # out[0, b] = max |R[:, b]|, out[1, b] = number of non-finite samples of column b
    B = out.shape[1]
    flat, rs, cs = R
    for b in range(B):
        out[0, b] = 0.0
        out[1, b] = 0.0
    for k in range(n):
        o = k * rs
        for b in range(B):
            v = flat[_u(o + b * cs)]
            a = abs(v)
            m = out[0, _u(b)]
            out[0, _u(b)] = a if a > m else m
            out[1, _u(b)] += 0.0 if v - v == 0.0 else 1.0


def as_kernel_signal(x: NDArray[np.float64]) -> tuple[NDArray[np.float64], int, int]:
    """A signal of shape ``(N, B)`` as the kernels take it, without an ``(N, B)`` copy if possible.

    The kernels read sample ``(k, b)`` at ``flat[k * rs + b * cs]``. A column
    shared by every loop (shape ``(N, 1)``, or a broadcast view whose column
    stride is 0) is passed as a contiguous copy of its ``N`` values with
    ``cs = 0``; an array whose rows are contiguous (C order, or a slice of
    columns of a C-order array) as a flat read-only view of the same memory
    with its row stride ``rs``. Any other layout (Fortran order, a column step)
    is copied to C order.

    Parameters
    ----------
    x : ndarray, shape (N, B)
        A float64 signal.

    Returns
    -------
    flat : ndarray, shape (M,)
        Read-only, contiguous.
    rs, cs : int
        Row stride and column stride in elements.
    """
    n, b = x.shape
    isz = x.itemsize
    if b == 1 or x.strides[1] == 0:
        col = np.ascontiguousarray(x[:, 0])
        return np.lib.stride_tricks.as_strided(col, shape=(n,), strides=(isz,), writeable=False), 1, 0
    s0, s1 = x.strides
    if not (s1 == isz and s0 >= b * isz and s0 % isz == 0):
        x = np.ascontiguousarray(x)
        s0 = x.strides[0]
    rs = s0 // isz
    # the rows' span of memory, viewed as one flat run (every index the kernels use lies in it)
    flat = np.lib.stride_tricks.as_strided(x, shape=((n - 1) * rs + b,), strides=(isz,), writeable=False)
    return flat, rs, 1


def column_abs_max(r: NDArray[np.float64]) -> tuple[NDArray[np.float64], bool]:
    """Per-column ``max |r|`` and whether every sample is finite, in one pass.

    Parameters
    ----------
    r : ndarray, shape (N, B)
        The reference.

    Returns
    -------
    rmax : ndarray, shape (B',)
        ``np.abs(r).max(axis=0)`` (``B' = 1`` for a shared column, see
        :func:`as_kernel_signal`); meaningful only when ``finite``.
    finite : bool
        ``np.isfinite(r).all()``.
    """
    require_numba()
    rk = as_kernel_signal(r)
    out = np.empty((2, 1 if rk[2] == 0 else r.shape[1]))
    _abs_max_kernel(rk, r.shape[0], out)
    return out[0], bool((out[1] == 0.0).all())


def window_pass(
    R: NDArray[np.float64],
    Y: NDArray[np.float64],
    U: NDArray[np.float64],
    thr: NDArray[np.float64],
    i0: int,
    i1: int,
    k_ss: int,
    tau: NDArray[np.float64],
    w: NDArray[np.float64],
    wt: NDArray[np.float64],
    band: float,
) -> NDArray[np.float64]:
    """Every metric of one window in one pass over the records (compiled).

    The caller (:mod:`papercd.sim.metrics`) validates the arguments and
    computes the window's index range, ``tau``, the trapezoid weights and the
    thresholds exactly as the numpy path does.

    Parameters
    ----------
    R, Y, U : ndarray, shape (N, B)
        Reference, output and command of every loop (broadcast views allowed:
        see :func:`as_kernel_signal`).
    thr : ndarray, shape (B,)
        Finite per-loop instability thresholds.
    i0, i1 : int
        The window's samples are ``i0 .. i1 - 1`` (``i1 - i0 >= 2``).
    k_ss : int
        First sample of the steady-state span, relative to ``i0``.
    tau, w, wt : ndarray, shape (i1 - i0,)
        Times from the window's start, trapezoid weights, and ``w * tau``.
    band : float
        Relative settling band.

    Returns
    -------
    ndarray, shape (14, B)
        The metrics in :data:`papercd.sim.metrics.METRIC_NAMES` order, then
        the unstable flag as 0.0/1.0.
    """
    require_numba()
    if not (R.shape == Y.shape == U.shape and R.ndim == 2 and 2 <= i1 - i0 and 0 <= i0 and i1 <= Y.shape[0]):
        raise ValueError(f"window_pass: R, Y, U must share one (N, B) shape and 0 <= i0 < i1 - 1 < N; got "
                         f"{R.shape}, {Y.shape}, {U.shape}, i0={i0}, i1={i1}")
    if not (0 <= k_ss < i1 - i0 and tau.shape == w.shape == wt.shape == (i1 - i0,) and thr.shape == (Y.shape[1],)):
        raise ValueError("window_pass: k_ss, tau, w, wt or thr do not match the window")
    b = Y.shape[1]
    n = i1 - i0
    out = np.empty((N_OUT, b))
    f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
    _window_kernel(as_kernel_signal(R), as_kernel_signal(Y), as_kernel_signal(U), int(i0), int(n), int(k_ss),
                   f64(tau), f64(w), f64(wt), f64(thr), float(band), out)
    return out
