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
engine falls back to numpy under ``backend="auto"``): a controller in
manual mode, and controller classes not registered here (subclasses
included, since they may change the arithmetic). A time-varying machine
speed and the speed-scheduled M-PADRC run in :mod:`papercd.sim.fast_transport`
(every family registered here). FuzzyPIDSmith runs compiled with either
``fuzzy`` mode, the exact inference through
:func:`~papercd.control.fuzzy.infer_one` (same bits as numpy's). LADRC2,
NLADRC and PNLADRC run in :mod:`papercd.sim.fast_eso` (at constant speed).
At constant speed the ADRC kernels also record the observer
(``simulate(..., observer=True)``, :data:`OBSERVER_KERNELS`).

Batch layout: the batch is cut into blocks of :data:`BLK` loops and time
into tiles of :data:`TT` steps; for each tile, each block runs the tile's
steps with its loops innermost (SIMD over loops, states in L1, the tile's
record rows in L2). See the "memory layout" comment below and
``benchmarks/bench_fast.py`` for the measurements behind it (the other
order, each block's whole horizon at once, writes the records in 512-byte
pieces 8 kB apart and measured about twice as slow at batch 1000).

State continuation: a compiled run's :attr:`SimResult.final_state` is the
numpy path's (same keys and values), so ``state=`` works across backends.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .._jit import HAVE_NUMBA as _HAVE_NUMBA
from .._jit import inline as _inline
from .._jit import njit as _njit
from .._jit import require_numba as _require_numba
from .._state import engine_hand_back
from ..control._model import delayed_input
from ..control.base import measurement_ok
from ..control.fuzzy_pid_smith import fuzzy_gains, pid_law, pid_rate, pid_track, table_args
from ..control.ladrc import eso_bumpless, eso_correct, eso_law, eso_predict, eso_start
from ..control.mpadrc import feedback_filtered, feedback_weighted, filters_start_filtered, filters_start_weighted
from ..control.padrc import smith_feedback
from ..control.pi import pi_bumpless, pi_law, pi_track
from ..control.smith_pi import smith_filter
from ..plant.fopdt import lag_step, lag_step_frac
from ._records import empty_record

__all__ = ["available", "KERNELS", "register_kernel", "unsupported_reason", "run_prefix", "require_numba"]


def available() -> bool:
    """Whether numba is importable (the compiled backend can run)."""
    return _HAVE_NUMBA


def require_numba() -> None:
    """Raise a clear :class:`ImportError` if numba is missing."""
    _require_numba(_HAVE_NUMBA)


# ---------------------------------------------------------------------------
# shared pieces of every kernel
# ---------------------------------------------------------------------------
# The plant, the signals and the measurement hold are written out in each kernel
# (marked "plant" / "measure" / "hold"): numba passes arrays to an out-of-line helper
# with reference-count updates (~20 ns a call, and no SIMD), and its IR inlining did
# not remove that cost here. Helpers below take and return scalars only.
@_inline
def _finite(v):
    # np.isfinite without a library call (a call stops SIMD): v - v is 0 exactly unless v is inf/NaN
    return v - v == 0.0


@_inline
def _step(a):
    # at least one float step of a: |a| 2**-52, or the smallest subnormal (control.base.rate_bounds)
    s = abs(a) * 2.220446049250313e-16
    return s if s > 5e-324 else 5e-324


@_inline
def _limit(u_raw, u_last, du, lo, hi):
    # Controller._limit: non-finite -> last command, then the rate window of
    # control.base.rate_bounds (exact: |u - u_last| <= du in floating point), then the range;
    # written as selects with numpy's comparisons (numba's min/max are calls)
    u = u_raw if _finite(u_raw) else u_last
    a = u_last - du
    a = a + _step(a) if u_last - a > du else a
    a = u_last if a > u_last else a
    u = a if a > u else u
    a = u_last + du
    a = a - _step(a) if a - u_last > du else a
    a = u_last if a < u_last else a
    u = a if a < u else u
    u = lo if lo > u else u
    return hi if hi < u else u


@_inline
def _wrap(j, size):
    # Ring index j mod size for j in (-size, size): a select, not an integer division.
    return j + size if j < 0 else j


# ---------------------------------------------------------------------------
# memory layout (why it looks like this: LLVM must vectorise the loop over loops)
# ---------------------------------------------------------------------------
# The batch is cut into blocks of BLK loops and time into tiles of TT steps (loops are
# independent, so blocks may run ahead of each other within a tile). Per block, every
# state is a row of BLK values
# in one flat array (S), every coefficient a row in another (P), every integer delay
# a row in a third (I): rows sit at *compile-time constant* distances (BLK is a
# frozen global), so LLVM proves they do not overlap. With one array per state it
# must instead check each pair of arrays for overlap at run time, and gives up
# (more than 128 checks). Delay-line reads at a per-loop row are done in a separate
# scalar gather pass into G (a read at a data-dependent row next to a write in the
# same loop is not vectorisable); signals are copied per step into W (zeros for an
# absent signal: adding 0.0 changes nothing); records, rings and signals are indexed
# with unsigned offsets (numba adds negative-index handling to signed ones, which
# also stops SIMD); the variants are selected per element, not branched on. The delay
# lines are blocked too (block bi's ring contiguous, position-major), so a block's ring
# traffic stays within its own pages.
#
# The per-step gathers and signal copies are written out in each kernel instead of being
# calls to a helper: a numba call with array arguments costs about 20 ns (each array is
# passed as 7 values), and numba's inline="always" with array arguments measured no
# faster. Out of 200 ns per step of the ADRC kernel at batch 1, 130 ns were these calls
# (six per block and step); at batch 1000 they were ~2 ns per loop-step.
#: Loops per block (a compile-time constant of the kernels).
BLK = 64
#: Steps per time tile (measured: 16 and 32 best, 64 and 128 slower at batch 1000).
TT = 16


@_inline
def _u(i):
    return np.uint64(i)


@_inline
def _ring_row(bi, size, j):
    # Offset of ring position j mod size (j in (-size, size)) in block bi's part of a blocked ring.
    return _u((bi * size + _wrap(j, size)) * BLK)


@_njit
def _gather(G, gi, ring, size, pos, I, ib, ii, lag, bi, nb, uniform):
    # G[gi] = the delay-line read of block bi's loops at ring position (pos - delay - lag) mod
    # size. Rings are blocked: block bi's ring is ring[bi * size * BLK:(bi + 1) * size * BLK],
    # position-major, so a step's write is one contiguous row of BLK values (SIMD, in the main
    # loop) and, with one delay for the whole block (`uniform` >= 0), so is the read; other
    # blocks take a scalar gather within their own ring. Called once per run (the reads
    # before the first step); the kernels' per-step reads are the same loops written out.
    if uniform >= 0:
        o = _ring_row(bi, size, pos - uniform - lag)
        for j in range(nb):
            G[gi * BLK + j] = ring[o + _u(j)]
        return
    for j in range(nb):
        G[gi * BLK + j] = ring[_ring_row(bi, size, pos - I[ib + ii * BLK + j] - lag) + _u(j)]


@_njit
def _step_rows(n_run, m, phase0, k0, size, kM0, sizeM, ku0, sizeU):
    # Row k (k <= n_run) of the run: the plant's delay-line row (k0 + k) mod size, the internal
    # model's and the delayed input's rows (these advance once per sample), 1 if the controller
    # samples at k ((k + phase0) mod m == 0), and the samples taken before k (row n_run: all of
    # them). Once per run and by increments, not per block and step by division: four integer
    # divisions per block and step were ~0.5 ns per loop-step at batch 1000.
    RW = np.empty((n_run + 1, 5), dtype=np.int64)
    row, rowM, rowU, ph, t = k0 % size, kM0 % sizeM, ku0 % sizeU, phase0 % m, 0
    for k in range(n_run + 1):
        tick = ph == 0
        RW[k, 0] = row
        RW[k, 1] = rowM
        RW[k, 2] = rowU
        RW[k, 3] = 1 if tick else 0
        RW[k, 4] = t
        row = row + 1 if row + 1 < size else 0
        ph = ph + 1 if ph + 1 < m else 0
        if tick:
            t += 1
            rowM = rowM + 1 if rowM + 1 < sizeM else 0
            rowU = rowU + 1 if rowU + 1 < sizeU else 0
    return RW


# ---------------------------------------------------------------------------
# PI (control/pi.py)
# ---------------------------------------------------------------------------
# The step functions are the controllers' own (papercd.control.*): the kernels inline them, the
# numpy classes call them on arrays. What is written here is the memory layout, the plant, the
# measurement check and the per-loop selects.
_PI_X, _PI_U, _PI_UH, _PI_YL, _PI_NC, _PI_I, _PI_E, _PI_XO, _PI_RC = range(9)
_PI_PHI, _PI_CN, _PI_CO, _PI_KP, _PI_CT, _PI_DU, _PI_LO, _PI_HI, _PI_YLO, _PI_YHI, _PI_KI = range(11)
_PI_NS, _PI_NP = 9, 11


@_njit
def _pi_kernel(n_run, m, phase0, frac_p, ts, S_all, P_all, I_all, U_all, buf, k0, r, d_in, d_out, nz, yf, uf, B):
    nblk = (B + BLK - 1) // BLK
    size = buf.size // (nblk * BLK)
    G = np.zeros(2 * BLK)
    W = np.zeros(4 * BLK)
    # u[k-n-1] of step k is u[k-1-n] of step k-1: carried in XO, read from the ring once
    for bi in range(nblk):
        b0 = bi * BLK
        nb = min(BLK, B - b0)
        _gather(G, 1, buf, size, k0 % size, I_all, bi * BLK, 0, 1, bi, nb, U_all[bi])
        for j in range(nb):
            S_all[bi * _PI_NS * BLK + _PI_XO * BLK + j] = G[BLK + j]
    RW = _step_rows(n_run, m, phase0, k0, size, 0, 1, 0, 1)
    # time tiles of TT steps, blocks inside, steps of the tile inside that: a block's states
    # stay in L1 for TT steps, and the TT rows of the records the tile writes stay in L2
    # until every block has written its part (blocks are independent loops)
    sigs = (d_in, d_out, nz, r)
    for kt in range(0, n_run, TT):
        for bi in range(nblk):
            for k in range(kt, min(kt + TT, n_run)):
                row, tick, sampled = RW[k, 0], RW[k, 3] == 1, RW[k, 4] > 0
                b0 = bi * BLK
                nb = min(BLK, B - b0)
                sb, pb, ib = bi * _PI_NS * BLK, bi * _PI_NP * BLK, bi * BLK
                # the step's delay-line read and signals (W rows: d_in, d_out, noise, r)
                g = U_all[bi]
                if g >= 0:
                    o = _ring_row(bi, size, row - g)
                    for j in range(nb):
                        G[j] = buf[o + _u(j)]
                else:
                    for j in range(nb):
                        G[j] = buf[_ring_row(bi, size, row - I_all[ib + j]) + _u(j)]
                for i in range(4):
                    s = sigs[i]
                    if s.shape[0] > 1:  # a (1, 1) signal is absent: W row i stays zeros
                        if s.shape[1] == 1:
                            v = s[k, 0]
                            for j in range(nb):
                                W[i * BLK + j] = v
                        else:
                            for j in range(nb):
                                W[i * BLK + j] = s[k, _u(b0 + j)]
                orec = _u(k * B + b0)
                obuf = _u((bi * size + row) * BLK)
                for j in range(nb):
                    # measure: y = x + d_out + noise (engine order)
                    y = S_all[sb + _PI_X * BLK + j] + W[BLK + j] + W[2 * BLK + j]
                    yf[orec + _u(j)] = y
                    ua, uh = S_all[sb + _PI_U * BLK + j], S_all[sb + _PI_UH * BLK + j]  # both loaded: a select, no branch
                    ub = ua if sampled else uh
                    if tick:
                        # Controller.step_array: hold an invalid y (counted), PI._control, _limit, PI._commit,
                        # the fault check and PI._recover (a select: no delay line to refill)
                        ok = measurement_ok(y, P_all[pb + _PI_YLO * BLK + j], P_all[pb + _PI_YHI * BLK + j])
                        S_all[sb + _PI_NC * BLK + j] += 0.0 if ok else 1.0
                        yc = y if ok else S_all[sb + _PI_YL * BLK + j]
                        rc = W[3 * BLK + j]
                        e = rc - yc
                        u_raw = pi_law(e, S_all[sb + _PI_I * BLK + j], P_all[pb + _PI_KP * BLK + j])
                        ub = _limit(u_raw, S_all[sb + _PI_U * BLK + j], P_all[pb + _PI_DU * BLK + j],
                                    P_all[pb + _PI_LO * BLK + j], P_all[pb + _PI_HI * BLK + j])
                        integral = pi_track(ub, e, P_all[pb + _PI_CT * BLK + j])
                        fault = not _finite(u_raw + integral)
                        S_all[sb + _PI_RC * BLK + j] += 1.0 if fault else 0.0
                        reinit = pi_bumpless(ub, e, P_all[pb + _PI_KP * BLK + j], P_all[pb + _PI_KI * BLK + j], ts)
                        S_all[sb + _PI_I * BLK + j] = reinit if fault else integral
                        S_all[sb + _PI_E * BLK + j] = e
                        S_all[sb + _PI_U * BLK + j] = ub
                        S_all[sb + _PI_YL * BLK + j] = yc
                    uf[orec + _u(j)] = ub
                    # plant: DiscreteFOPDT.advance at constant speed
                    ui = ub + W[j]
                    buf[obuf + _u(j)] = ui
                    new = ui if I_all[ib + j] == 0 else G[j]
                    xv, phv, cnv = S_all[sb + _PI_X * BLK + j], P_all[pb + _PI_PHI * BLK + j], P_all[pb + _PI_CN * BLK + j]
                    S_all[sb + _PI_X * BLK + j] = lag_step_frac(xv, phv, cnv, new, P_all[pb + _PI_CO * BLK + j],
                                                                S_all[sb + _PI_XO * BLK + j]) if frac_p \
                        else lag_step(xv, phv, cnv, new)
                    S_all[sb + _PI_XO * BLK + j] = new
    return RW[n_run, 4]

def _blocked(rows: int, batch: int, values: tuple, dtype: Any = float) -> np.ndarray:
    """Flat block layout: element (row i, loop b) at ``((b // BLK) * rows + i) * BLK + b % BLK``.

    Padding loops of the last block repeat the last loop (their results are never read).
    """
    nblk = -(-batch // BLK)
    out = np.empty((nblk * BLK, rows), dtype=dtype)
    for i, v in values:
        col = np.broadcast_to(np.asarray(v, dtype=dtype), (batch,))
        out[:batch, i] = col
        out[batch:, i] = col[-1]
    return np.ascontiguousarray(out.reshape(nblk, BLK, rows).transpose(0, 2, 1)).reshape(-1)


def _scratch(slot: str, n: int) -> np.ndarray:
    """A float scratch array of ``n`` elements for one run (``slot`` names the ring it holds).

    The kernels' working rings are scratch: the runners copy them back into the simulator's
    and controller's own rings (:func:`_ring_rows`). A large one comes from the record cache
    (:mod:`papercd.sim._records`), which hands back the pages of the last run's ring once it
    is dropped.
    """
    # benchmarks/bench_buffers.py (scratch block): at batch 8000 (51 MB a line) fresh np.empty took
    # 1.09-1.22x the CPU of this, a per-thread pool 1.02x; at batch 1000 (6.4 MB) all three alike
    return empty_record((n,))


def _ring_blocks(ring: np.ndarray, slot: str) -> np.ndarray:
    """A ``DiscreteFOPDT`` ring ``(size, B)`` in the kernels' blocked layout (see :func:`_gather`).

    The result is a scratch array for this run (:func:`_scratch`).
    """
    size, batch = ring.shape
    nblk = -(-batch // BLK)
    out = _scratch(slot, nblk * size * BLK).reshape(nblk, size, BLK)
    for bi in range(nblk):
        b0 = bi * BLK
        nb = min(BLK, batch - b0)
        out[bi, :, :nb] = ring[:, b0:b0 + nb]
        out[bi, :, nb:] = 0.0
    return out.reshape(-1)


def _ring_rows(flat: np.ndarray, dest: np.ndarray) -> np.ndarray:
    """Inverse of :func:`_ring_blocks`, written into the ``(size, B)`` ring ``dest`` and returned.

    In place: the rings belong to the engine's plant simulator and the controller's internal
    models (``state()`` and ``load_state()`` copy them), and a fresh 6.4 MB array would cost
    its first touch again.
    """
    size, batch = dest.shape
    nblk = -(-batch // BLK)
    blocks = flat.reshape(nblk, size, BLK)
    ok = dest.dtype == np.float64 and dest.flags.c_contiguous and dest.flags.writeable
    out = dest if ok else np.empty((size, batch))
    for bi in range(nblk):
        b0 = bi * BLK
        nb = min(BLK, batch - b0)
        out[:, b0:b0 + nb] = blocks[bi, :, :nb]
    return out


def _uniform_rows(flat: np.ndarray, rows: int, batch: int) -> np.ndarray:
    """Per block and integer row of a :func:`_blocked` array: the common value, or -1 if they differ."""
    nblk = -(-batch // BLK)
    v = flat.reshape(nblk, rows, BLK)
    out = np.full((nblk, rows), -1, dtype=np.int64)
    for bi in range(nblk):
        col = v[bi, :, :min(BLK, batch - bi * BLK)]
        same = np.all(col == col[:, :1], axis=1)
        out[bi, same] = col[same, 0]
    return out.reshape(-1)


def _unblocked(flat: np.ndarray, rows: int, i: int, batch: int) -> np.ndarray:
    """Row ``i`` of a :func:`_blocked` array as a fresh ``(B,)`` array."""
    return flat.reshape(-1, rows, BLK)[:, i, :].reshape(-1)[:batch].copy()



def _count_rows(flat: np.ndarray, rows: int, i: int, batch: int) -> np.ndarray:
    """Row ``i`` of a :func:`_blocked` array of counts (held as floats in the kernel) as ``(B,)`` int64."""
    return _unblocked(flat, rows, i, batch).astype(np.int64)


def _pi_run(ctrl: Any, common: dict[str, Any]) -> int:
    b = common["batch"]
    pl = common["plant"]
    st, co = common["state"], common["coef"]
    S = _blocked(_PI_NS, b, ((_PI_X, pl["x"]), (_PI_U, st["_u_last"]), (_PI_UH, common["u"]),
                             (_PI_YL, st["_y_last"]), (_PI_NC, 0.0), (_PI_I, st["integral"]), (_PI_E, 0.0),
                             (_PI_XO, 0.0), (_PI_RC, 0.0)))
    P = _blocked(_PI_NP, b, ((_PI_PHI, pl["phi"]), (_PI_CN, pl["c_new"]), (_PI_CO, pl["c_old"]),
                             (_PI_KP, co["kp"]), (_PI_CT, co["c_track"]), (_PI_DU, co["du"]), (_PI_LO, co["lo"]),
                             (_PI_HI, co["hi"]), (_PI_YLO, co["y_min"]), (_PI_YHI, co["y_max"]), (_PI_KI, co["ki"])))
    I = _blocked(1, b, ((0, pl["n"]),), dtype=np.int64)
    ring = _ring_blocks(pl["buffer"], "plant")
    n_run, m, phase0 = common["head"]
    ticks = _pi_kernel(n_run, m, phase0, pl["fractional"], float(ctrl.ts), S, P, I, _uniform_rows(I, 1, b), ring,
                       pl["k"], *common["signals"], *common["flat_rec"], b)
    pl["buffer"] = _ring_rows(ring, pl["buffer"])
    row = lambda i: _unblocked(S, _PI_NS, i, b)  # noqa: E731
    pl["x"], common["u"] = row(_PI_X), row(_PI_U if ticks else _PI_UH)
    st["integral"] = row(_PI_I)
    if ticks:
        st["_u_last"], st["_y_last"] = row(_PI_U), row(_PI_YL)
    st["nan_count"] = st["nan_count"] + _count_rows(S, _PI_NS, _PI_NC, b)
    st["recovery_count"] = st["recovery_count"] + _count_rows(S, _PI_NS, _PI_RC, b)
    return ticks


# ---------------------------------------------------------------------------
# ADRC family (control/ladrc.py _ADRCCore and its subclasses)
# ---------------------------------------------------------------------------
# One kernel body; LADRC is the delayed-input ADRC with zero delay (the select then returns
# u itself), and the feedback signal of each variant is selected per element. The kernel
# compiles the body twice: once for the filtered M-PADRC with its mode a constant, once for
# the rest with the mode a run-time value.
_LADRC, _DELAYED, _PADRC, _MPADRC_FILTERED, _MPADRC_WEIGHTED = 0, 1, 2, 3, 4
# rows of S (states); RC counts recoveries, LR is the sample count at a loop's last recovery + 1
# (no z rows: after a sample z2 equals xp2, the ESO prediction's rate, and z1 is not kept)
# O1..O4: the observer's last sample (z1, z2, y_fb, u_eso), written only by a recording run
# XUO: the delayed-input ADRC's u[k-n-1] for a fractional delay (carried as XO / XMO are)
_X, _XP, _XM, _XP1, _XP2, _U, _YL, _XW, _XD, _NC, _UH, _XO, _XMO, _RC, _LR, _O1, _O2, _O3, _O4, _XUO = range(20)
_NS = 20
# rows of P (coefficients); KMP, KMM: the internal models' gains (their steady state K u)
# WUN, WUO: the delayed-input ADRC's weights 1 - f and f of u[k-n] and u[k-n-1] (delayed_input)
(_PHI, _CN, _CO, _PHIP, _CNP, _PHIM, _CNM, _COM, _B0, _L1, _L2, _KR, _K2, _B0TS, _GW, _PHW, _CW, _PHD, _CD,
 _DU, _LO, _HI, _YLO, _YHI, _WC, _KMP, _KMM, _WUN, _WUO) = range(29)
_NP = 29
# rows of I (delays in steps): plant, delayed model, delayed-input ring
_ND, _NM, _NU = range(3)
# rows of G (gathered delay-line reads)
_G_NEW, _G_OLD, _G_MNEW, _G_MOLD, _G_U, _G_UOLD = range(6)


@_njit
def _adrc_kernel(n_run, m, phase0, mode, first_tick, frac_p, frac_m, frac_u, ts, S_all, P_all, I_all, U_all, buf, k0, bufM,
                 kM0, ubuf, ku0, obs, rec_obs, r, d_in, d_out, nz, yf, uf, B):
    # M-PADRC (filtered), the paper's controller, gets its own copy of the body with the mode
    # a constant: LLVM then drops the other variants' selects and branches (33.7 instructions
    # per loop-step at batch 1000, against 39.1 for PADRC through the generic body, before the
    # measurement range, the exact rate window and the fault check were added:
    # benchmarks/callgrind_kernel.py [--generic]); benchmarks/bench_kernel_anatomy.py times
    # the two (its "generic body" row).
    if mode == _MPADRC_FILTERED:
        return _adrc_body(n_run, m, phase0, _MPADRC_FILTERED, first_tick, frac_p, frac_m, False, ts, S_all, P_all,
                          I_all,
                          U_all, buf, k0, bufM, kM0, ubuf, ku0, obs, rec_obs, r, d_in, d_out, nz, yf, uf, B)
    return _adrc_body(n_run, m, phase0, mode, first_tick, frac_p, frac_m, frac_u, ts, S_all, P_all, I_all, U_all,
                      buf, k0,
                      bufM, kM0, ubuf, ku0, obs, rec_obs, r, d_in, d_out, nz, yf, uf, B)


@_inline
def _adrc_feedback(mode, yc, xpv, xmv, xw, xd, phw, cw, phd, cd):
    # _feedback(y) of each variant: (y_fb, xw, xd) after the sample, the unused filters unchanged
    yfb_f, xwf, xdf = feedback_filtered(yc, xpv, xmv, xw, xd, phw, cw, phd, cd)
    yfb_w, xww = feedback_weighted(yc, xpv, xw, phw, cw)
    yfb_p = smith_feedback(yc, xpv, xmv)
    filtered = mode == _MPADRC_FILTERED
    weighted = mode == _MPADRC_WEIGHTED
    yfb = yfb_f if filtered else (yfb_w if weighted else (yfb_p if mode == _PADRC else yc))
    xwv = xwf if filtered else (xww if weighted else xw)
    xdv = xdf if filtered else xd
    return yfb, xwv, xdv


@_inline
def _adrc_body(n_run, m, phase0, mode, first_tick, frac_p, frac_m, frac_u, ts, S_all, P_all, I_all, U_all, buf, k0, bufM,
               kM0, ubuf, ku0, obs, rec_obs, r, d_in, d_out, nz, yf, uf, B):
    nblk = (B + BLK - 1) // BLK
    nbb = nblk * BLK
    size, sizeM, sizeU = buf.size // nbb, bufM.size // nbb, ubuf.size // nbb
    filtered = mode == _MPADRC_FILTERED
    weighted = mode == _MPADRC_WEIGHTED
    padrc = mode == _PADRC
    use_m = filtered or padrc
    G = np.zeros(6 * BLK)
    W = np.zeros(4 * BLK)
    F = np.zeros(BLK, dtype=np.int64)  # per loop of a block: faulted at this sample
    # u[k-n-1] of step k is u[k-1-n] of step k-1 (the same for the delayed model, per
    # sample): carried in XO / XMO, read from the rings once
    for bi in range(nblk):
        b0 = bi * BLK
        nb = min(BLK, B - b0)
        sb, ib = bi * _NS * BLK, bi * 3 * BLK
        _gather(G, _G_OLD, buf, size, k0 % size, I_all, ib, _ND, 1, bi, nb, U_all[3 * bi])
        _gather(G, _G_MOLD, bufM, sizeM, kM0 % sizeM, I_all, ib, _NM, 1, bi, nb, U_all[3 * bi + 1])
        _gather(G, _G_UOLD, ubuf, sizeU, ku0 % sizeU, I_all, ib, _NU, 1, bi, nb, U_all[3 * bi + 2])
        for j in range(nb):
            S_all[sb + _XO * BLK + j] = G[_G_OLD * BLK + j]
            S_all[sb + _XMO * BLK + j] = G[_G_MOLD * BLK + j]
            S_all[sb + _XUO * BLK + j] = G[_G_UOLD * BLK + j]
    RW = _step_rows(n_run, m, phase0, k0, size, kM0, sizeM, ku0, sizeU)
    # time tiles of TT steps, blocks inside, steps of the tile inside that: a block's states
    # stay in L1 for TT steps, and the TT rows of the records the tile writes stay in L2
    # until every block has written its part (blocks are independent loops)
    sigs = (d_in, d_out, nz, r)
    for kt in range(0, n_run, TT):
        for bi in range(nblk):
            for k in range(kt, min(kt + TT, n_run)):
                row, rowM, rowU, tick, sampled = RW[k, 0], RW[k, 1], RW[k, 2], RW[k, 3] == 1, RW[k, 4] > 0
                b0 = bi * BLK
                nb = min(BLK, B - b0)
                sb, pb, ib = bi * _NS * BLK, bi * _NP * BLK, bi * 3 * BLK
                # the step's delay-line read and signals (W rows: d_in, d_out, noise; r on samples)
                g = U_all[3 * bi]
                if g >= 0:
                    o = _ring_row(bi, size, row - g)
                    for j in range(nb):
                        G[_G_NEW * BLK + j] = buf[o + _u(j)]
                else:
                    for j in range(nb):
                        G[_G_NEW * BLK + j] = buf[_ring_row(bi, size, row - I_all[ib + _ND * BLK + j]) + _u(j)]
                for i in range(4 if tick else 3):
                    s = sigs[i]
                    if s.shape[0] > 1:  # a (1, 1) signal is absent: W row i stays zeros
                        if s.shape[1] == 1:
                            v = s[k, 0]
                            for j in range(nb):
                                W[i * BLK + j] = v
                        else:
                            for j in range(nb):
                                W[i * BLK + j] = s[k, _u(b0 + j)]
                orec = _u(k * B + b0)
                obuf = _u((bi * size + row) * BLK)
                if not tick:
                    # between samples: the command is held, only the plant moves. The held
                    # command is the last sample's (row U) once this run has sampled: a sample
                    # writes U only, one store fewer per loop than writing UH too. Both rows are
                    # loaded and one selected: a row chosen at run time would be a load LLVM
                    # cannot prove apart from the loop's stores, which stops SIMD
                    for j in range(nb):
                        y = S_all[sb + _X * BLK + j] + W[BLK + j] + W[2 * BLK + j]
                        yf[orec + _u(j)] = y
                        ua, uh = S_all[sb + _U * BLK + j], S_all[sb + _UH * BLK + j]  # both loaded: a select, no branch
                        ub = ua if sampled else uh
                        uf[orec + _u(j)] = ub
                        ui = ub + W[j]
                        buf[obuf + _u(j)] = ui
                        new = ui if I_all[ib + _ND * BLK + j] == 0 else G[_G_NEW * BLK + j]
                        xv, phv, cnv = S_all[sb + _X * BLK + j], P_all[pb + _PHI * BLK + j], P_all[pb + _CN * BLK + j]
                        S_all[sb + _X * BLK + j] = lag_step_frac(xv, phv, cnv, new, P_all[pb + _CO * BLK + j],
                                                                 S_all[sb + _XO * BLK + j]) if frac_p \
                            else lag_step(xv, phv, cnv, new)
                        S_all[sb + _XO * BLK + j] = new
                    if rec_obs:
                        _adrc_obs_write(obs, k * B + b0, nb, sb, S_all)
                    continue
                if use_m:
                    g = U_all[3 * bi + 1]
                    if g >= 0:
                        o = _ring_row(bi, sizeM, rowM - g)
                        for j in range(nb):
                            G[_G_MNEW * BLK + j] = bufM[o + _u(j)]
                    else:
                        for j in range(nb):
                            G[_G_MNEW * BLK + j] = bufM[_ring_row(bi, sizeM, rowM - I_all[ib + _NM * BLK + j]) + _u(j)]
                if mode == _DELAYED:
                    g = U_all[3 * bi + 2]
                    if g >= 0:
                        o = _ring_row(bi, sizeU, rowU - g)
                        for j in range(nb):
                            G[_G_U * BLK + j] = ubuf[o + _u(j)]
                    else:
                        for j in range(nb):
                            G[_G_U * BLK + j] = ubuf[_ring_row(bi, sizeU, rowU - I_all[ib + _NU * BLK + j]) + _u(j)]
                obufM = _u((bi * sizeM + rowM) * BLK)
                obufU = _u((bi * sizeU + rowU) * BLK)
                if k == first_tick:
                    # _ADRCCore._start (and M-PADRC's filter start) on the first sample: set the
                    # states so that the general update below reproduces it (e = 0, filters at
                    # the steady state of their first input)
                    for j in range(nb):
                        y = S_all[sb + _X * BLK + j] + W[BLK + j] + W[2 * BLK + j]
                        ok = measurement_ok(y, P_all[pb + _YLO * BLK + j], P_all[pb + _YHI * BLK + j])
                        yc = y if ok else S_all[sb + _YL * BLK + j]
                        xpv, xmv = S_all[sb + _XP * BLK + j], S_all[sb + _XM * BLK + j]
                        gw = P_all[pb + _GW * BLK + j]
                        xw0, xd0 = filters_start_filtered(yc, xpv, xmv, gw)
                        xw0 = xw0 if filtered else (filters_start_weighted(yc, xpv, gw) if weighted
                                                    else S_all[sb + _XW * BLK + j])
                        xd0 = xd0 if filtered else S_all[sb + _XD * BLK + j]
                        S_all[sb + _XW * BLK + j] = xw0
                        S_all[sb + _XD * BLK + j] = xd0
                        yfb, _, _ = _adrc_feedback(mode, yc, xpv, xmv, xw0, xd0, P_all[pb + _PHW * BLK + j],
                                                   P_all[pb + _CW * BLK + j], P_all[pb + _PHD * BLK + j],
                                                   P_all[pb + _CD * BLK + j])
                        S_all[sb + _XP1 * BLK + j] = yfb
                        S_all[sb + _XP2 * BLK + j] = eso_start(S_all[sb + _U * BLK + j], P_all[pb + _B0 * BLK + j])
                if rec_obs:
                    # simulate(observer=True): the sample's z1, z2, y_fb, u_eso, computed by the same
                    # functions as below in a pass of their own, so that a run without the observer
                    # runs the loop below unchanged
                    for j in range(nb):
                        y = S_all[sb + _X * BLK + j] + W[BLK + j] + W[2 * BLK + j]
                        ok = measurement_ok(y, P_all[pb + _YLO * BLK + j], P_all[pb + _YHI * BLK + j])
                        yc = y if ok else S_all[sb + _YL * BLK + j]
                        yfb, _, _ = _adrc_feedback(mode, yc, S_all[sb + _XP * BLK + j], S_all[sb + _XM * BLK + j],
                                                   S_all[sb + _XW * BLK + j], S_all[sb + _XD * BLK + j],
                                                   P_all[pb + _PHW * BLK + j], P_all[pb + _CW * BLK + j],
                                                   P_all[pb + _PHD * BLK + j], P_all[pb + _CD * BLK + j])
                        z1v, z2v = eso_correct(yfb, S_all[sb + _XP1 * BLK + j], S_all[sb + _XP2 * BLK + j],
                                               P_all[pb + _L1 * BLK + j], P_all[pb + _L2 * BLK + j])
                        u_raw = eso_law(W[3 * BLK + j], z1v, z2v, P_all[pb + _KR * BLK + j],
                                        P_all[pb + _K2 * BLK + j])
                        ub = _limit(u_raw, S_all[sb + _U * BLK + j], P_all[pb + _DU * BLK + j],
                                    P_all[pb + _LO * BLK + j], P_all[pb + _HI * BLK + j])
                        S_all[sb + _O1 * BLK + j] = z1v
                        S_all[sb + _O2 * BLK + j] = z2v
                        S_all[sb + _O3 * BLK + j] = yfb
                        uen = ub if I_all[ib + _NU * BLK + j] == 0 else G[_G_U * BLK + j]
                        S_all[sb + _O4 * BLK + j] = delayed_input(uen, S_all[sb + _XUO * BLK + j],
                                                                  P_all[pb + _WUN * BLK + j],
                                                                  P_all[pb + _WUO * BLK + j]) if frac_u else uen
                    _adrc_obs_write(obs, k * B + b0, nb, sb, S_all)
                nbad = 0
                for j in range(nb):
                    # measure: y = x + d_out + noise (engine order); hold an invalid y, counted
                    y = S_all[sb + _X * BLK + j] + W[BLK + j] + W[2 * BLK + j]
                    yf[orec + _u(j)] = y
                    ok = measurement_ok(y, P_all[pb + _YLO * BLK + j], P_all[pb + _YHI * BLK + j])
                    S_all[sb + _NC * BLK + j] += 0.0 if ok else 1.0
                    yc = y if ok else S_all[sb + _YL * BLK + j]
                    # _feedback(y), _control: the current observer's correction and the law
                    xpv, xmv = S_all[sb + _XP * BLK + j], S_all[sb + _XM * BLK + j]
                    yfb, xwv, xdv = _adrc_feedback(mode, yc, xpv, xmv, S_all[sb + _XW * BLK + j],
                                                   S_all[sb + _XD * BLK + j], P_all[pb + _PHW * BLK + j],
                                                   P_all[pb + _CW * BLK + j], P_all[pb + _PHD * BLK + j],
                                                   P_all[pb + _CD * BLK + j])
                    z1v, z2v = eso_correct(yfb, S_all[sb + _XP1 * BLK + j], S_all[sb + _XP2 * BLK + j],
                                           P_all[pb + _L1 * BLK + j], P_all[pb + _L2 * BLK + j])
                    u_raw = eso_law(W[3 * BLK + j], z1v, z2v, P_all[pb + _KR * BLK + j], P_all[pb + _K2 * BLK + j])
                    ub = _limit(u_raw, S_all[sb + _U * BLK + j], P_all[pb + _DU * BLK + j], P_all[pb + _LO * BLK + j],
                                P_all[pb + _HI * BLK + j])
                    # _commit: the internal models and the ESO prediction follow the applied command
                    xpn = lag_step(xpv, P_all[pb + _PHIP * BLK + j], P_all[pb + _CNP * BLK + j], ub)
                    bufM[obufM + _u(j)] = ub
                    if mode == _DELAYED:  # a constant in the filtered M-PADRC's body: no store there
                        ubuf[obufU + _u(j)] = ub
                    newm = ub if I_all[ib + _NM * BLK + j] == 0 else G[_G_MNEW * BLK + j]
                    phm, cnm = P_all[pb + _PHIM * BLK + j], P_all[pb + _CNM * BLK + j]
                    xmn = lag_step_frac(xmv, phm, cnm, newm, P_all[pb + _COM * BLK + j],
                                        S_all[sb + _XMO * BLK + j]) if frac_m else lag_step(xmv, phm, cnm, newm)
                    S_all[sb + _XMO * BLK + j] = newm
                    ue = ub if I_all[ib + _NU * BLK + j] == 0 else G[_G_U * BLK + j]
                    if frac_u:  # the delayed-input ADRC's fractional delay: (1 - f) u[k-n] + f u[k-n-1]
                        uen = ue
                        ue = delayed_input(uen, S_all[sb + _XUO * BLK + j], P_all[pb + _WUN * BLK + j],
                                           P_all[pb + _WUO * BLK + j])
                        S_all[sb + _XUO * BLK + j] = uen
                    xp1n = eso_predict(z1v, z2v, ue, ts, P_all[pb + _B0TS * BLK + j])
                    S_all[sb + _XP * BLK + j] = xpn
                    S_all[sb + _XM * BLK + j] = xmn
                    S_all[sb + _XP1 * BLK + j] = xp1n
                    S_all[sb + _XP2 * BLK + j] = z2v
                    S_all[sb + _XW * BLK + j] = xwv
                    S_all[sb + _XD * BLK + j] = xdv
                    S_all[sb + _U * BLK + j] = ub
                    S_all[sb + _YL * BLK + j] = yc
                    # the fault check of Controller.step_array (_ADRCCore._fault_sum's order; absent
                    # models and filters are zeros here, which change no partial sum)
                    fault = 0 if _finite(u_raw + xp1n + z2v + xpn + xmn + xwv + xdv) else 1
                    F[j] = fault
                    nbad += fault
                    uf[orec + _u(j)] = ub
                    # plant: DiscreteFOPDT.advance at constant speed
                    ui = ub + W[j]
                    buf[obuf + _u(j)] = ui
                    new = ui if I_all[ib + _ND * BLK + j] == 0 else G[_G_NEW * BLK + j]
                    xv, phv, cnv = S_all[sb + _X * BLK + j], P_all[pb + _PHI * BLK + j], P_all[pb + _CN * BLK + j]
                    S_all[sb + _X * BLK + j] = lag_step_frac(xv, phv, cnv, new, P_all[pb + _CO * BLK + j],
                                                             S_all[sb + _XO * BLK + j]) if frac_p \
                        else lag_step(xv, phv, cnv, new)
                    S_all[sb + _XO * BLK + j] = new
                if nbad:
                    # _ADRCCore._recover, rare: a scalar pass (it refills whole delay lines)
                    for j in range(nb):
                        if F[j]:
                            _adrc_recover(mode, j, bi, sb, pb, RW[k, 4] + 1, S_all, P_all, W[3 * BLK + j], bufM,
                                          sizeM, ubuf, sizeU)
    return RW[n_run, 4]


@_inline
def _adrc_obs_write(obs, o0, nb, sb, S_all):
    # the observer record's rows (N, B, 4) of loops o0 .. o0 + nb - 1 of this step: the held values
    for j in range(nb):
        o = _u((o0 + j) * 4)
        obs[o] = S_all[sb + _O1 * BLK + j]
        obs[o + _u(1)] = S_all[sb + _O2 * BLK + j]
        obs[o + _u(2)] = S_all[sb + _O3 * BLK + j]
        obs[o + _u(3)] = S_all[sb + _O4 * BLK + j]


@_inline
def _adrc_recover(mode, j, bi, sb, pb, count, S_all, P_all, rc, bufM, sizeM, ubuf, sizeU):
    # models at the steady state of the applied command (DiscreteFOPDT.reinit), filters at the
    # steady state of their inputs, then the bumpless ESO: _ADRCCore._recover operation for operation
    ub, yc = S_all[sb + _U * BLK + j], S_all[sb + _YL * BLK + j]
    S_all[sb + _RC * BLK + j] += 1.0
    S_all[sb + _LR * BLK + j] = count
    xpn = P_all[pb + _KMP * BLK + j] * ub
    xmn = P_all[pb + _KMM * BLK + j] * ub
    S_all[sb + _XP * BLK + j] = xpn
    S_all[sb + _XM * BLK + j] = xmn
    S_all[sb + _XMO * BLK + j] = ub
    if mode == _PADRC or mode == _MPADRC_FILTERED:
        for s in range(sizeM):
            bufM[_u((bi * sizeM + s) * BLK + j)] = ub
    if mode == _DELAYED:
        for s in range(sizeU):
            ubuf[_u((bi * sizeU + s) * BLK + j)] = ub
        S_all[sb + _XUO * BLK + j] = ub
    gw = P_all[pb + _GW * BLK + j]
    if mode == _MPADRC_FILTERED:
        xw, xd = filters_start_filtered(yc, xpn, xmn, gw)
        S_all[sb + _XW * BLK + j] = xw
        S_all[sb + _XD * BLK + j] = xd
    elif mode == _MPADRC_WEIGHTED:
        S_all[sb + _XW * BLK + j] = filters_start_weighted(yc, xpn, gw)
    yfb, _, _ = _adrc_feedback(mode, yc, xpn, xmn, S_all[sb + _XW * BLK + j], S_all[sb + _XD * BLK + j],
                               P_all[pb + _PHW * BLK + j], P_all[pb + _CW * BLK + j], P_all[pb + _PHD * BLK + j],
                               P_all[pb + _CD * BLK + j])
    S_all[sb + _XP1 * BLK + j] = yfb
    S_all[sb + _XP2 * BLK + j] = eso_bumpless(rc, yfb, ub, P_all[pb + _WC * BLK + j], P_all[pb + _B0 * BLK + j])


def _last_ticks(n_run: int, m: int, phase0: int, count: int) -> list[int]:
    """The last ``count`` steps ``k < n_run`` at which the controller sampled, latest first."""
    k = n_run - 1 - ((n_run - 1 + phase0) % m)  # the latest k with (k + phase0) % m == 0
    return [k - i * m for i in range(count) if k - i * m >= 0]


def _model_rows(sim_state: Any, coef: Any, batch: int) -> tuple:
    """An internal model's state and coefficients as (x, phi, c_new, c_old, gain, n, buffer, k, fractional).

    Zeros and a 1-row ring where the controller has no such model (``None``).
    """
    if sim_state is None:
        z = np.zeros(batch)
        return z, z, z, z, z, np.zeros(batch, dtype=np.int64), np.zeros((1, batch)), 0, False
    return (sim_state["x"], coef["phi"], coef["c_new"], coef["c_old"], coef["gain"], _int_rows(coef["n"], batch),
            sim_state["buffer"], int(sim_state["k"]), bool(coef["fractional"]))


def _int_rows(a: Any, batch: int) -> np.ndarray:
    return np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype=np.int64), (batch,))).copy()


def _two_slot_ring(buf: np.ndarray, k0: int, ticks: int, ur: np.ndarray, n_run: int, m: int, phase0: int,
                   recovered_last: np.ndarray) -> np.ndarray:
    """The delay-free model's 2-slot ring after ``ticks`` samples: the last two applied commands.

    A loop recovered at the last sample holds its command in both slots (``DiscreteFOPDT.reinit``).
    """
    out = np.array(buf)
    for j, k in enumerate(_last_ticks(n_run, m, phase0, out.shape[0])):
        out[(k0 + ticks - 1 - j) % out.shape[0]] = ur[k]
    if ticks and recovered_last.any():
        k = _last_ticks(n_run, m, phase0, 1)[0]
        out[:, recovered_last] = ur[k][recovered_last]
    return out


def _adrc_run(ctrl: Any, common: dict[str, Any]) -> int:
    from ..control.delayed_adrc import DelayedInputADRC
    from ..control.mpadrc import MPADRC
    from ..control.padrc import PADRC

    b = common["batch"]
    n_run, m, phase0 = common["head"]
    st, co = common["state"], common["coef"]
    if isinstance(ctrl, MPADRC):
        mode = _MPADRC_FILTERED if ctrl.feedback == "filtered" else _MPADRC_WEIGHTED
    elif isinstance(ctrl, PADRC):
        mode = _PADRC
    elif isinstance(ctrl, DelayedInputADRC):
        mode = _DELAYED
    else:
        mode = _LADRC
    first_tick = -1 if st["_started"] else (-phase0) % m
    p_st = st.get("_sim_p") if mode >= _PADRC else None
    m_st = st.get("_sim_m") if mode in (_PADRC, _MPADRC_FILTERED) else None
    xP, phiP, cnP, _, kmP, nP, bufP, kP0, fracP = _model_rows(p_st, co.get("_sim_p"), b)
    xM, phiM, cnM, coM, kmM, nM, bufM, kM0, fracM = _model_rows(m_st, co.get("_sim_m"), b)
    if p_st is not None and (np.any(nP != 0) or fracP):
        raise ValueError("internal delay-free model has a delay")  # cannot happen: built with delay 0
    if mode == _DELAYED:
        ubuf, nu, ku0 = st["_ubuf"], _int_rows(co["n"], b), int(st["_k"])
        frac_u, wun, wuo = bool(co["fractional"]), co["w_new"], co["w_old"]
    else:
        ubuf, nu, ku0 = np.zeros((1, b)), np.zeros(b, dtype=np.int64), 0
        frac_u, wun, wuo = False, np.ones(1), np.zeros(1)
    zero = np.zeros(1)
    nan = np.full(1, np.nan)  # the observer rows before this run's first sample (as the numpy engine's)
    mp = mode >= _MPADRC_FILTERED
    pl = common["plant"]
    S = _blocked(_NS, b, ((_X, pl["x"]), (_XP, xP), (_XM, xM), (_XP1, st["_xp1"]), (_XP2, st["_xp2"]),
                 (_U, st["_u_last"]), (_YL, st["_y_last"]), (_XW, st["_xw"] if mp else zero),
                 (_XD, st["_xd"] if mp else zero), (_NC, zero), (_UH, common["u"]), (_XO, zero), (_XMO, zero),
                 (_RC, zero), (_LR, zero), (_O1, nan), (_O2, nan), (_O3, nan), (_O4, nan), (_XUO, zero)))
    P = _blocked(_NP, b, ((_PHI, pl["phi"]), (_CN, pl["c_new"]), (_CO, pl["c_old"]), (_PHIP, phiP), (_CNP, cnP),
                 (_PHIM, phiM), (_CNM, cnM), (_COM, coM), (_B0, co["b0"]), (_L1, co["l1"]), (_L2, co["l2"]),
                 (_KR, co["kr"]), (_K2, co["k2"]), (_B0TS, co["b0ts"]), (_GW, co["gw"] if mp else zero),
                 (_PHW, co["phw"] if mp else zero), (_CW, co["cw"] if mp else zero),
                 (_PHD, co["phd"] if mp else zero), (_CD, co["cd"] if mp else zero), (_DU, co["du"]),
                 (_LO, co["lo"]), (_HI, co["hi"]), (_YLO, co["y_min"]), (_YHI, co["y_max"]), (_WC, co["wc"]),
                 (_KMP, kmP), (_KMM, kmM), (_WUN, wun), (_WUO, wuo)))
    I = _blocked(3, b, ((_ND, pl["n"]), (_NM, nM), (_NU, nu)), dtype=np.int64)
    ring, ringM = _ring_blocks(pl["buffer"], "plant"), _ring_blocks(bufM, "model")
    ringU = _ring_blocks(ubuf, "u")
    obs = common.get("obs")
    ticks = _adrc_kernel(n_run, m, phase0, mode, first_tick, pl["fractional"], fracM, frac_u, float(ctrl.ts), S, P,
                         I,
                         _uniform_rows(I, 3, b), ring, pl["k"], ringM, kM0, ringU, ku0,
                         np.empty(1) if obs is None else obs.reshape(-1), obs is not None, *common["signals"],
                         *common["flat_rec"], b)
    pl["buffer"] = _ring_rows(ring, pl["buffer"])
    row = lambda i: _unblocked(S, _NS, i, b)  # noqa: E731
    # the state the numpy steps would leave, back through the controller's load_state
    pl["x"] = row(_X)
    common["u"] = row(_U if ticks else _UH)  # the kernel's held command (see its non-sample branch)
    st["_xp1"], st["_xp2"] = row(_XP1), row(_XP2)
    if ticks:
        st["_u_last"], st["_y_last"] = row(_U), row(_YL)
    st["nan_count"] = st["nan_count"] + _count_rows(S, _NS, _NC, b)
    st["recovery_count"] = st["recovery_count"] + _count_rows(S, _NS, _RC, b)
    if ticks and first_tick >= 0:
        st["_started"] = True
    if p_st is not None:
        recovered_last = row(_LR) == ticks
        p_st["x"], p_st["k"] = row(_XP), kP0 + ticks
        p_st["buffer"] = _two_slot_ring(bufP, kP0, ticks, common["rec"][1], n_run, m, phase0, recovered_last)
    if m_st is not None:
        m_st["x"], m_st["buffer"], m_st["k"] = row(_XM), _ring_rows(ringM, bufM), kM0 + ticks
    if mode == _DELAYED:
        st["_ubuf"], st["_k"] = _ring_rows(ringU, ubuf), ku0 + ticks
    if mp:
        st["_xw"] = row(_XW)
        if mode == _MPADRC_FILTERED:  # the weighted reading has no D filter: numpy leaves _xd alone
            st["_xd"] = row(_XD)
    if ticks and obs is not None:
        # what observer_record() reads (not part of the state): the last sample's rows
        ctrl._z1, ctrl._z2, ctrl._yfb, ctrl._ue = row(_O1), row(_O2), row(_O3), row(_O4)
    return ticks


# ---------------------------------------------------------------------------
# Smith-predictor PI / PID: FilteredSmithPI (control/smith_pi.py) and FuzzyPIDSmith with
# its fuzzy table (control/fuzzy_pid_smith.py), from their own step functions
# ---------------------------------------------------------------------------
_SM_X, _SM_XO, _SM_XP, _SM_XM, _SM_XMO, _SM_I, _SM_E, _SM_XF, _SM_YH, _SM_U, _SM_UH, _SM_YL, _SM_NC, _SM_D, \
    _SM_KP, _SM_KI, _SM_KD, _SM_RC, _SM_LR = range(19)
_SM_NS = 19
(_SM_PHI, _SM_CN, _SM_CO, _SM_PHIP, _SM_CNP, _SM_PHIM, _SM_CNM, _SM_COM, _SM_KP0, _SM_CT, _SM_PHF, _SM_OMF,
 _SM_DU, _SM_LO, _SM_HI, _SM_KI0, _SM_KD0, _SM_A, _SM_BC, _SM_KE, _SM_KEC, _SM_SP, _SM_SI, _SM_SD, _SM_YLO, _SM_YHI,
 _SM_KMP, _SM_KMM) = range(28)
_SM_NP = 28


@_njit
def _smith_kernel(n_run, m, phase0, fuzzy, first_tick, frac_p, frac_m, ts, S_all, P_all, I_all, U_all, buf, k0, bufM,
                  kM0, coef, per_unit, n1, r, d_in, d_out, nz, yf, uf, B):
    nblk = (B + BLK - 1) // BLK
    nbb = nblk * BLK
    size, sizeM = buf.size // nbb, bufM.size // nbb
    G = np.zeros(4 * BLK)
    W = np.zeros(4 * BLK)
    F = np.zeros(BLK, dtype=np.int64)
    for bi in range(nblk):
        b0 = bi * BLK
        nb = min(BLK, B - b0)
        sb, ib = bi * _SM_NS * BLK, bi * 2 * BLK
        _gather(G, 1, buf, size, k0 % size, I_all, ib, 0, 1, bi, nb, U_all[2 * bi])
        _gather(G, 3, bufM, sizeM, kM0 % sizeM, I_all, ib, 1, 1, bi, nb, U_all[2 * bi + 1])
        for j in range(nb):
            S_all[sb + _SM_XO * BLK + j] = G[BLK + j]
            S_all[sb + _SM_XMO * BLK + j] = G[3 * BLK + j]
    RW = _step_rows(n_run, m, phase0, k0, size, kM0, sizeM, 0, 1)
    # time tiles of TT steps, blocks inside, steps of the tile inside that: a block's states
    # stay in L1 for TT steps, and the TT rows of the records the tile writes stay in L2
    # until every block has written its part (blocks are independent loops)
    sigs = (d_in, d_out, nz, r)
    for kt in range(0, n_run, TT):
        for bi in range(nblk):
            for k in range(kt, min(kt + TT, n_run)):
                row, rowM, tick, sampled = RW[k, 0], RW[k, 1], RW[k, 3] == 1, RW[k, 4] > 0
                first = k == first_tick
                b0 = bi * BLK
                nb = min(BLK, B - b0)
                sb, pb, ib = bi * _SM_NS * BLK, bi * _SM_NP * BLK, bi * 2 * BLK
                # the step's delay-line read and signals (W rows: d_in, d_out, noise; r on samples)
                g = U_all[2 * bi]
                if g >= 0:
                    o = _ring_row(bi, size, row - g)
                    for j in range(nb):
                        G[j] = buf[o + _u(j)]
                else:
                    for j in range(nb):
                        G[j] = buf[_ring_row(bi, size, row - I_all[ib + j]) + _u(j)]
                for i in range(4 if tick else 3):
                    s = sigs[i]
                    if s.shape[0] > 1:  # a (1, 1) signal is absent: W row i stays zeros
                        if s.shape[1] == 1:
                            v = s[k, 0]
                            for j in range(nb):
                                W[i * BLK + j] = v
                        else:
                            for j in range(nb):
                                W[i * BLK + j] = s[k, _u(b0 + j)]
                orec = _u(k * B + b0)
                obuf = _u((bi * size + row) * BLK)
                if tick:
                    g = U_all[2 * bi + 1]
                    if g >= 0:
                        o = _ring_row(bi, sizeM, rowM - g)
                        for j in range(nb):
                            G[2 * BLK + j] = bufM[o + _u(j)]
                    else:
                        for j in range(nb):
                            G[2 * BLK + j] = bufM[_ring_row(bi, sizeM, rowM - I_all[ib + BLK + j]) + _u(j)]
                    obufM = _u((bi * sizeM + rowM) * BLK)
                nbad = 0
                for j in range(nb):
                    # measure: y = x + d_out + noise (engine order)
                    y = S_all[sb + _SM_X * BLK + j] + W[BLK + j] + W[2 * BLK + j]
                    yf[orec + _u(j)] = y
                    ua, uh = S_all[sb + _SM_U * BLK + j], S_all[sb + _SM_UH * BLK + j]  # both loaded: a select, no branch
                    ub = ua if sampled else uh
                    if tick:
                        ok = measurement_ok(y, P_all[pb + _SM_YLO * BLK + j], P_all[pb + _SM_YHI * BLK + j])
                        S_all[sb + _SM_NC * BLK + j] += 0.0 if ok else 1.0
                        yc = y if ok else S_all[sb + _SM_YL * BLK + j]
                        rc = W[3 * BLK + j]
                        ym, ym1 = S_all[sb + _SM_XP * BLK + j], S_all[sb + _SM_XM * BLK + j]
                        if fuzzy:
                            # FuzzyPIDSmith: _control, Controller._limit, _commit
                            v = smith_feedback(yc, ym, ym1)
                            e = rc - v
                            ep = e if first else S_all[sb + _SM_E * BLK + j]
                            d = pid_rate(e, ep, S_all[sb + _SM_D * BLK + j], P_all[pb + _SM_A * BLK + j],
                                         P_all[pb + _SM_BC * BLK + j])
                            kp, ki, kd = fuzzy_gains(
                                e, d, P_all[pb + _SM_KE * BLK + j], P_all[pb + _SM_KEC * BLK + j],
                                P_all[pb + _SM_KP0 * BLK + j], P_all[pb + _SM_KI0 * BLK + j],
                                P_all[pb + _SM_KD0 * BLK + j], P_all[pb + _SM_SP * BLK + j],
                                P_all[pb + _SM_SI * BLK + j], P_all[pb + _SM_SD * BLK + j], coef, per_unit, n1)
                            u_raw = pid_law(e, S_all[sb + _SM_I * BLK + j], d, kp, kd)
                            ub = _limit(u_raw, S_all[sb + _SM_U * BLK + j], P_all[pb + _SM_DU * BLK + j],
                                        P_all[pb + _SM_LO * BLK + j], P_all[pb + _SM_HI * BLK + j])
                            integral = pid_track(ub, e, d, kp, ki, kd, ts)
                            S_all[sb + _SM_YH * BLK + j] = v
                            S_all[sb + _SM_D * BLK + j] = d
                            S_all[sb + _SM_KP * BLK + j] = kp
                            S_all[sb + _SM_KI * BLK + j] = ki
                            S_all[sb + _SM_KD * BLK + j] = kd
                            extra = d
                        else:
                            # FilteredSmithPI._control (filter, prediction), PI._control, _limit, PI._commit
                            mis = yc - ym1
                            xf = mis if first else smith_filter(mis, S_all[sb + _SM_XF * BLK + j],
                                                                P_all[pb + _SM_PHF * BLK + j],
                                                                P_all[pb + _SM_OMF * BLK + j])
                            yh = ym + xf
                            e = rc - yh
                            u_raw = pi_law(e, S_all[sb + _SM_I * BLK + j], P_all[pb + _SM_KP0 * BLK + j])
                            ub = _limit(u_raw, S_all[sb + _SM_U * BLK + j], P_all[pb + _SM_DU * BLK + j],
                                        P_all[pb + _SM_LO * BLK + j], P_all[pb + _SM_HI * BLK + j])
                            integral = pi_track(ub, e, P_all[pb + _SM_CT * BLK + j])
                            S_all[sb + _SM_XF * BLK + j] = xf
                            S_all[sb + _SM_YH * BLK + j] = yh
                            extra = xf
                        S_all[sb + _SM_I * BLK + j] = integral
                        S_all[sb + _SM_E * BLK + j] = e
                        # PredictorModel.advance(u): both model simulators with the applied command
                        xpn = lag_step(ym, P_all[pb + _SM_PHIP * BLK + j], P_all[pb + _SM_CNP * BLK + j], ub)
                        bufM[obufM + _u(j)] = ub
                        newm = ub if I_all[ib + BLK + j] == 0 else G[2 * BLK + j]
                        phm, cnm = P_all[pb + _SM_PHIM * BLK + j], P_all[pb + _SM_CNM * BLK + j]
                        xmn = lag_step_frac(ym1, phm, cnm, newm, P_all[pb + _SM_COM * BLK + j],
                                            S_all[sb + _SM_XMO * BLK + j]) if frac_m else lag_step(ym1, phm, cnm, newm)
                        S_all[sb + _SM_XP * BLK + j] = xpn
                        S_all[sb + _SM_XM * BLK + j] = xmn
                        S_all[sb + _SM_XMO * BLK + j] = newm
                        S_all[sb + _SM_U * BLK + j] = ub
                        S_all[sb + _SM_YL * BLK + j] = yc
                        # the fault check (the classes' _fault_sum order)
                        fault = 0 if _finite(u_raw + integral + extra + xpn + xmn) else 1
                        F[j] = fault
                        nbad += fault
                    uf[orec + _u(j)] = ub
                    # plant: DiscreteFOPDT.advance at constant speed
                    ui = ub + W[j]
                    buf[obuf + _u(j)] = ui
                    new = ui if I_all[ib + j] == 0 else G[j]
                    xv, phv, cnv = S_all[sb + _SM_X * BLK + j], P_all[pb + _SM_PHI * BLK + j], P_all[pb + _SM_CN * BLK + j]
                    S_all[sb + _SM_X * BLK + j] = lag_step_frac(xv, phv, cnv, new, P_all[pb + _SM_CO * BLK + j],
                                                                S_all[sb + _SM_XO * BLK + j]) if frac_p \
                        else lag_step(xv, phv, cnv, new)
                    S_all[sb + _SM_XO * BLK + j] = new
                if nbad:
                    for j in range(nb):
                        if F[j]:
                            _smith_recover(fuzzy, j, bi, sb, pb, ts, RW[k, 4] + 1, S_all, P_all, W[3 * BLK + j], bufM,
                                           sizeM, coef, per_unit, n1)
    return RW[n_run, 4]


@_inline
def _smith_recover(fuzzy, j, bi, sb, pb, ts, count, S_all, P_all, rc, bufM, sizeM, coef, per_unit, n1):
    # FilteredSmithPI._recover / FuzzyPIDSmith._recover, operation for operation
    ub, yc = S_all[sb + _SM_U * BLK + j], S_all[sb + _SM_YL * BLK + j]
    S_all[sb + _SM_RC * BLK + j] += 1.0
    S_all[sb + _SM_LR * BLK + j] = count
    xpn = P_all[pb + _SM_KMP * BLK + j] * ub
    xmn = P_all[pb + _SM_KMM * BLK + j] * ub
    S_all[sb + _SM_XP * BLK + j] = xpn
    S_all[sb + _SM_XM * BLK + j] = xmn
    S_all[sb + _SM_XMO * BLK + j] = ub
    for s in range(sizeM):
        bufM[_u((bi * sizeM + s) * BLK + j)] = ub
    if fuzzy:
        v = smith_feedback(yc, xpn, xmn)
        e = rc - v
        kp, ki, kd = fuzzy_gains(e, 0.0, P_all[pb + _SM_KE * BLK + j], P_all[pb + _SM_KEC * BLK + j],
                                 P_all[pb + _SM_KP0 * BLK + j], P_all[pb + _SM_KI0 * BLK + j],
                                 P_all[pb + _SM_KD0 * BLK + j], P_all[pb + _SM_SP * BLK + j],
                                 P_all[pb + _SM_SI * BLK + j], P_all[pb + _SM_SD * BLK + j], coef, per_unit, n1)
        S_all[sb + _SM_I * BLK + j] = pid_track(ub, e, 0.0, kp, ki, kd, ts)
        S_all[sb + _SM_YH * BLK + j] = v
        S_all[sb + _SM_E * BLK + j] = e
        S_all[sb + _SM_D * BLK + j] = 0.0
        S_all[sb + _SM_KP * BLK + j] = kp
        S_all[sb + _SM_KI * BLK + j] = ki
        S_all[sb + _SM_KD * BLK + j] = kd
    else:
        xf = yc - xmn
        yh = xpn + xf
        S_all[sb + _SM_XF * BLK + j] = xf
        S_all[sb + _SM_YH * BLK + j] = yh
        S_all[sb + _SM_I * BLK + j] = pi_bumpless(ub, rc - yh, P_all[pb + _SM_KP0 * BLK + j],
                                                  P_all[pb + _SM_KI0 * BLK + j], ts)


def _smith_run(ctrl: Any, common: dict[str, Any]) -> int:
    from ..control.fuzzy_pid_smith import FuzzyPIDSmith

    b = common["batch"]
    n_run, m, phase0 = common["head"]
    st, co = common["state"], common["coef"]
    fuzzy = isinstance(ctrl, FuzzyPIDSmith)
    first_tick = (-phase0) % m if st["_first"] else -1
    p_st, m_st = st["_sim_p"], st["_sim_m"]
    xP, phiP, cnP, _, kmP, nP, bufP, kP0, fracP = _model_rows(p_st, co["_sim_p"], b)
    xM, phiM, cnM, coM, kmM, nM, bufM, kM0, fracM = _model_rows(m_st, co["_sim_m"], b)
    if np.any(nP != 0) or fracP:
        raise ValueError("internal delay-free model has a delay")  # cannot happen: built with delay 0
    pl = common["plant"]
    zero = np.zeros(1)
    if fuzzy:
        gk = [np.broadcast_to(g, (b,)) for g in st["_gains"]]
        extra_s = ((_SM_E, st["_e"]), (_SM_D, st["_d"]), (_SM_YH, st["_yfb"]), (_SM_XF, zero),
                   (_SM_KP, gk[0]), (_SM_KI, gk[1]), (_SM_KD, gk[2]))
        coef, per_unit, n1 = table_args(co["table"])  # per_unit 0: fuzzy='exact'
        extra_p = ((_SM_KP0, co["kp"]), (_SM_KI0, co["ki"]), (_SM_KD0, co["kd"]), (_SM_A, co["a"]),
                   (_SM_BC, co["b"]), (_SM_KE, co["ke"]), (_SM_KEC, co["kec"]), (_SM_SP, co["sp"]),
                   (_SM_SI, co["si"]), (_SM_SD, co["sd"]), (_SM_CT, zero), (_SM_PHF, zero), (_SM_OMF, zero))
    else:
        extra_s = ((_SM_E, zero), (_SM_D, zero), (_SM_YH, st["_yhat"]), (_SM_XF, st["_xf"]), (_SM_KP, zero),
                   (_SM_KI, zero), (_SM_KD, zero))
        coef, per_unit, n1 = table_args(None)  # never read (read-only, like a table's: one numba type)
        extra_p = ((_SM_KP0, co["kp"]), (_SM_CT, co["c_track"]), (_SM_PHF, co["phi"]),
                   (_SM_OMF, co["one_minus_phi"]), (_SM_KI0, co["ki"]), (_SM_KD0, zero), (_SM_A, zero),
                   (_SM_BC, zero), (_SM_KE, zero), (_SM_KEC, zero), (_SM_SP, zero), (_SM_SI, zero), (_SM_SD, zero))
    S = _blocked(_SM_NS, b, ((_SM_X, pl["x"]), (_SM_XO, zero), (_SM_XP, xP), (_SM_XM, xM), (_SM_XMO, zero),
                             (_SM_I, st["integral"]), (_SM_U, st["_u_last"]), (_SM_UH, common["u"]),
                             (_SM_YL, st["_y_last"]), (_SM_NC, zero), (_SM_RC, zero), (_SM_LR, zero), *extra_s))
    P = _blocked(_SM_NP, b, ((_SM_PHI, pl["phi"]), (_SM_CN, pl["c_new"]), (_SM_CO, pl["c_old"]), (_SM_PHIP, phiP),
                             (_SM_CNP, cnP), (_SM_PHIM, phiM), (_SM_CNM, cnM), (_SM_COM, coM), (_SM_DU, co["du"]),
                             (_SM_LO, co["lo"]), (_SM_HI, co["hi"]), (_SM_YLO, co["y_min"]), (_SM_YHI, co["y_max"]),
                             (_SM_KMP, kmP), (_SM_KMM, kmM), *extra_p))
    I = _blocked(2, b, ((0, pl["n"]), (1, nM)), dtype=np.int64)
    ring, ringM = _ring_blocks(pl["buffer"], "plant"), _ring_blocks(bufM, "model")
    ticks = _smith_kernel(n_run, m, phase0, fuzzy, first_tick, pl["fractional"], fracM, float(ctrl.ts), S, P, I,
                          _uniform_rows(I, 2, b), ring, pl["k"], ringM, kM0, coef, per_unit, int(n1),
                          *common["signals"], *common["flat_rec"], b)
    pl["buffer"] = _ring_rows(ring, pl["buffer"])
    row = lambda i: _unblocked(S, _SM_NS, i, b)  # noqa: E731
    pl["x"], common["u"] = row(_SM_X), row(_SM_U if ticks else _SM_UH)
    st["integral"] = row(_SM_I)
    if ticks:
        st["_u_last"], st["_y_last"] = row(_SM_U), row(_SM_YL)
        if first_tick >= 0:
            st["_first"] = False
        if fuzzy:
            st["_e"], st["_d"], st["_yfb"] = row(_SM_E), row(_SM_D), row(_SM_YH)
            st["_gains"] = (row(_SM_KP), row(_SM_KI), row(_SM_KD))
        else:
            st["_xf"], st["_yhat"] = row(_SM_XF), row(_SM_YH)
    st["nan_count"] = st["nan_count"] + _count_rows(S, _SM_NS, _SM_NC, b)
    st["recovery_count"] = st["recovery_count"] + _count_rows(S, _SM_NS, _SM_RC, b)
    # the delay-free model's two slots hold the last two applied commands, both the last one for a
    # loop recovered at the last sample (DiscreteFOPDT.reinit)
    recovered_last = row(_SM_LR) == ticks
    p_st["x"], p_st["k"] = row(_SM_XP), kP0 + ticks
    p_st["buffer"] = _two_slot_ring(bufP, kP0, ticks, common["rec"][1], n_run, m, phase0, recovered_last)
    m_st["x"], m_st["buffer"], m_st["k"] = row(_SM_XM), _ring_rows(ringM, bufM), kM0 + ticks
    return ticks


# ---------------------------------------------------------------------------
# registry and driver
# ---------------------------------------------------------------------------
#: Compiled controller families: controller class -> runner(controller, common arrays).
KERNELS: dict[type, Callable[[Any, dict[str, Any]], int]] = {}
#: Classes whose runner also records the observer (``common["obs"]``, ``simulate(..., observer=True)``).
OBSERVER_KERNELS: set[type] = set()


def register_kernel(runner: Callable[[Any, dict[str, Any]], int], *classes: type) -> None:
    """Run the controllers of exactly these classes with ``runner`` (subclasses are not included).

    Parameters
    ----------
    runner : callable
        ``runner(controller, common) -> ticks``, as :func:`_pi_run`.
    *classes : type
        Controller classes whose arithmetic the runner's kernel reproduces.
    """
    for cls in classes:
        KERNELS[cls] = runner


def _eso_run(ctrl: Any, common: dict[str, Any]) -> int:
    from .fast_eso import run_eso  # imported at the first run: fast_eso imports this module

    return run_eso(ctrl, common)


def _register_builtin() -> None:
    from ..control import (PI, LADRC, MPADRC, PADRC, DelayedInputADRC, FilteredSmithPI,  # noqa: I001
                           FuzzyPIDSmith)

    register_kernel(_pi_run, PI)
    register_kernel(_adrc_run, LADRC, DelayedInputADRC, PADRC, MPADRC)
    register_kernel(_smith_run, FilteredSmithPI, FuzzyPIDSmith)
    from ..control import LADRC2, NLADRC, PNLADRC

    register_kernel(_eso_run, LADRC2, NLADRC, PNLADRC)
    OBSERVER_KERNELS.update((LADRC, DelayedInputADRC, PADRC, MPADRC, LADRC2, NLADRC, PNLADRC))


_register_builtin()


def _kernel_for(controller: Any) -> Callable | None:
    # Exact class only: a subclass may change the arithmetic.
    return KERNELS.get(type(controller))


def unsupported_reason(sim: Any, controller: Any, *, observer: bool = False) -> str | None:
    """Why a loop cannot run compiled (``None`` if it can).

    Parameters
    ----------
    sim : DiscreteFOPDT
        The discretised plant the engine built.
    controller : Controller
        The controller, already reset or loaded with its state.
    observer : bool
        Whether the run records the controller's observer (``simulate(..., observer=True)``).

    Returns
    -------
    str or None
        A short reason, or ``None`` when the compiled path supports the loop.
    """
    if not _HAVE_NUMBA:
        return 'numba is not installed (pip install ".[fast]" in the source folder, or "papercd[fast]")'
    if controller.limit_hook is not None:
        return "controller has a joint limit hook (set_limit_hook)"
    if _kernel_for(controller) is None:
        return f"no compiled kernel for controller {type(controller).__name__}"
    varying = getattr(sim, "transport", None) is not None or getattr(controller, "uses_speed", False)
    if observer and (type(controller) not in OBSERVER_KERNELS or varying):
        return (f"the compiled kernel of {type(controller).__name__} does not record the observer"
                + (" at a varying speed" if varying else ""))
    if getattr(sim, "transport", None) is not None or getattr(controller, "uses_speed", False):
        from . import fast_transport  # varying speed / speed-scheduled: its own kernels

        return fast_transport.unsupported_reason(sim, controller)
    if controller.manual:
        return "controller is in manual mode"
    return None


def _signal_2d(a: np.ndarray | None) -> np.ndarray:
    """Engine signal as a C-contiguous, writeable ``(N, 1)`` or ``(N, B)`` array; ``(1, 1)`` zeros when absent.

    Writeable too, so that the four signals have one numba type: the kernels loop over
    them as a homogeneous tuple (a read-only array is a different type).
    """
    if a is None:
        return np.zeros((1, 1))
    a = np.asarray(a, dtype=float)
    return np.require(a[:, None] if a.ndim == 1 else a, requirements=("C", "W"))


def run_prefix(sim: Any, controller: Any, *, r: np.ndarray | None, d_in: np.ndarray | None,
               d_out: np.ndarray | None, noise: np.ndarray | None, u: np.ndarray, phase0: int, m: int,
               n_run: int, y_rec: np.ndarray, u_rec: np.ndarray, speed: np.ndarray | None = None,
               obs_rec: np.ndarray | None = None) -> np.ndarray:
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
    speed : numpy.ndarray or None
        The engine's sampled relative speed (``None`` at constant speed); a
        varying-speed plant or a speed-reading controller runs in
        :mod:`papercd.sim.fast_transport`.
    obs_rec : numpy.ndarray or None
        The observer record ``(N, B, n_obs)`` of ``simulate(..., observer=True)``
        (C-contiguous); rows ``0 .. n_run-1`` are filled. Only for the classes in
        :data:`OBSERVER_KERNELS`.

    Returns
    -------
    numpy.ndarray, shape (B,), or None
        The held command after step ``n_run - 1``; ``None`` when a runner that
        leaves fault recovery to numpy (:func:`papercd.sim.fast_eso.run_eso`)
        found a faulted loop: nothing is changed then, and the caller runs the
        steps on numpy.
    """
    if getattr(sim, "transport", None) is not None or getattr(controller, "uses_speed", False):
        from . import fast_transport

        return fast_transport.run_prefix(sim, controller, r=r, d_in=d_in, d_out=d_out, noise=noise, u=u,
                                         phase0=phase0, m=m, n_run=n_run, y_rec=y_rec, u_rec=u_rec, speed=speed)
    run = _kernel_for(controller)
    if run is None:
        raise ValueError(unsupported_reason(sim, controller) or "unsupported loop")
    n_total, batch = y_rec.shape
    lag = sim._lag
    buf = np.ascontiguousarray(sim.buffer, dtype=float)  # read only: the runner returns a new ring
    yr = y_rec if y_rec.flags.c_contiguous else np.empty_like(y_rec)
    ur = u_rec if u_rec.flags.c_contiguous else np.empty_like(u_rec)
    # The controller's state and coefficients through its public interface: the runner fills the
    # state dict with what the numpy steps would leave, and load_state checks and sets it.
    common: dict[str, Any] = {
        "batch": batch,
        "head": (int(n_run), int(m), int(phase0)),
        "plant": {"x": sim.x, "phi": lag.phi, "c_new": lag.c_new, "c_old": lag.c_old, "fractional": sim._fractional,
                  "n": np.ascontiguousarray(np.broadcast_to(sim.n, (batch,)), dtype=np.int64).copy(),
                  "buffer": buf, "k": int(sim.k), "fractional": bool(sim._fractional)},
        "signals": tuple(_signal_2d(a) for a in (r, d_in, d_out, noise)),
        "u": u,
        "state": controller.state(arrays=True),
        "coef": controller.coefficients(),
        "rec": (yr, ur),
        "flat_rec": (yr.reshape(-1), ur.reshape(-1)),
    }
    if obs_rec is not None:
        common["obs"] = obs_rec
    ticks = run(controller, common)
    if ticks < 0:
        # the runner found a faulted loop it does not recover itself: nothing was changed, the
        # engine runs the loop on numpy, which recovers (Controller.step_array)
        return None
    st = common["state"]
    if ticks:
        # r_last as step_array leaves it: the engine passes r[k]
        k_last = max(k for k in range(n_run - 1, max(-1, n_run - 1 - m), -1) if (k + phase0) % m == 0)
        st["_r_last"] = np.zeros(batch) if r is None else np.array(np.broadcast_to(r[k_last], (batch,)), dtype=float)
    with engine_hand_back():  # a diverged loop's NaN/inf stay, as the numpy steps leave them
        controller.load_state(st, copy=False)  # fresh arrays (the runners own them): no second copy
    if yr is not y_rec:
        y_rec[:n_run] = yr[:n_run]
        u_rec[:n_run] = ur[:n_run]
    sim.x = common["plant"]["x"]
    sim.buffer = common["plant"]["buffer"]
    sim.k = int(sim.k) + int(n_run)
    return np.asarray(common["u"], dtype=float).copy()
