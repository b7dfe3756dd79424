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

__all__ = ["available", "KERNELS", "unsupported_reason", "run_prefix", "require_numba"]

try:  # numba is optional: papercd[fast]
    import numba as _numba

    _njit = _numba.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
    _HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only without numba
    _numba = None
    _HAVE_NUMBA = False

    def _njit(f: Callable) -> Callable:
        return f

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
# PI (control/pi.py); same layout as the ADRC kernel below (see its comment)
# ---------------------------------------------------------------------------
_PI_X, _PI_U, _PI_UH, _PI_YL, _PI_NC, _PI_I, _PI_E = range(7)
_PI_PHI, _PI_CN, _PI_CO, _PI_KP, _PI_CT, _PI_DU, _PI_LO, _PI_HI = range(8)


@_njit
def _pi_kernel(n_run, m, phase0, S, P, G, W, nd, buf, k0, r, d_in, d_out, nz, y_rec, u_rec):
    sx, su, suh, syl, snc, si, se = S  # the states as separate arrays (see the ADRC kernel)
    B = sx.shape[0]
    size = buf.shape[0]
    ticks = 0
    for k in range(n_run):
        row = (k0 + k) % size
        _gather(G, 0, buf, row, nd, 0)
        _gather(G, 1, buf, row, nd, 1)
        _signal_fill(d_in, k, W, 0)
        _signal_fill(d_out, k, W, 1)
        _signal_fill(nz, k, W, 2)
        _signal_fill(r, k, W, 3)
        tick = (k + phase0) % m == 0
        for b in range(B):
            # measure: y = x + d_out + noise (engine order)
            y = sx[b] + W[1, b] + W[2, b]
            y_rec[k, b] = y
            ub = suh[b]
            if tick:
                # hold a non-finite y, counted; PI._control, Controller._limit, PI._commit
                bad = not np.isfinite(y)
                snc[b] += 1.0 if bad else 0.0
                yc = syl[b] if bad else y
                e = W[3, b] - yc
                u_raw = P[_PI_KP, b] * e + si[b]
                ub = _limit(u_raw, su[b], P[_PI_DU, b], P[_PI_LO, b], P[_PI_HI, b])
                si[b] = ub + P[_PI_CT, b] * e  # integral = u + (ki ts - kp) e
                se[b] = e
                su[b] = ub
                suh[b] = ub
                syl[b] = yc
            u_rec[k, b] = ub
            # plant: DiscreteFOPDT.advance at constant speed
            ui = ub + W[0, b]
            buf[row, b] = ui
            new = ui if nd[b] == 0 else G[0, b]
            sx[b] = P[_PI_PHI, b] * sx[b] + P[_PI_CN, b] * new + P[_PI_CO, b] * G[1, b]
        if tick:
            ticks += 1
    return ticks


def _rows(n: int, batch: int, values: tuple) -> np.ndarray:
    out = np.empty((n, batch))
    for i, v in values:
        out[i] = np.broadcast_to(np.asarray(v, dtype=float), (batch,))
    return out


def _pi_run(ctrl: Any, common: dict[str, Any]) -> int:
    b = common["batch"]
    pl = common["plant"]
    S = _rows(7, b, ((_PI_X, pl["x"]), (_PI_U, ctrl._u_last), (_PI_UH, common["u"]), (_PI_YL, ctrl._y_last),
                     (_PI_NC, 0.0), (_PI_I, ctrl.integral), (_PI_E, ctrl._e)))
    P = _rows(8, b, ((_PI_PHI, pl["phi"]), (_PI_CN, pl["c_new"]), (_PI_CO, pl["c_old"]), (_PI_KP, ctrl.kp),
                     (_PI_CT, ctrl._c_track), (_PI_DU, common["du"]), (_PI_LO, common["lo"]),
                     (_PI_HI, common["hi"])))
    ticks = _pi_kernel(*common["head"], tuple(S), P, np.zeros((2, b)), np.zeros((4, b)), pl["n"], pl["buffer"], pl["k"], *common["signals"], *common["rec"])
    pl["x"], common["u"] = S[_PI_X].copy(), S[_PI_UH].copy()
    ctrl.integral, ctrl._e = S[_PI_I].copy(), S[_PI_E].copy()
    if ticks:
        ctrl._u_last, ctrl._y_last = S[_PI_U].copy(), S[_PI_YL].copy()
    ctrl.nan_count = ctrl.nan_count + S[_PI_NC].astype(np.int64)
    return ticks


# ---------------------------------------------------------------------------
# ADRC family (control/ladrc.py _ADRCCore and its subclasses)
# ---------------------------------------------------------------------------
# Layout chosen so that LLVM vectorises the loop over the batch (measured in
# benchmarks/bench_fast.py): every per-loop state is a row of one array S and
# every coefficient a row of one array P (LLVM gives up on SIMD when it must
# check too many separate arrays for overlap), the delay lines are read in a
# separate gather pass before each step (a read at a per-loop row next to a
# write in the same loop is not vectorisable), absent signals are rows of zeros
# (adding 0.0 changes nothing), and the variants are selected per element, not
# branched on. LADRC is the delayed-input ADRC with zero delay (the select then
# returns u itself).
_LADRC, _DELAYED, _PADRC, _MPADRC_FILTERED, _MPADRC_WEIGHTED = 0, 1, 2, 3, 4
# rows of S (states)
_X, _XP, _XM, _XP1, _XP2, _Z1, _Z2, _U, _YL, _XW, _XD, _NC, _UH = range(13)
_NS = 13
# rows of P (coefficients)
(_PHI, _CN, _CO, _PHIP, _CNP, _PHIM, _CNM, _COM, _B0, _L1, _L2, _KR, _K2, _B0TS, _GW, _PHW, _CW, _PHD, _CD,
 _DU, _LO, _HI) = range(22)
_NP = 22
# rows of G (gathered delay-line reads)
_G_NEW, _G_OLD, _G_MNEW, _G_MOLD, _G_U = range(5)


@_njit
def _gather(G, gi, buf, row, nd, lag):
    # G[gi, b] = buf[(row - nd[b] - lag) mod size, b]: the delay line's read, scalar gather
    size = buf.shape[0]
    for b in range(G.shape[1]):
        G[gi, b] = buf[_wrap(row - nd[b] - lag, size), b]


@_njit
def _signal_fill(sig, k, W, i):
    # W[i] = row k of an (N, 1) or (N, B) signal; (1, 1) is an absent signal and W[i] stays
    # zeros (every run has N >= 2). The SIMD loops read only rows of argument arrays:
    # numba passes those as non-aliasing, so LLVM needs no overlap checks for them.
    if sig.shape[0] == 1:
        return
    if sig.shape[1] == W.shape[1]:
        for b in range(W.shape[1]):
            W[i, b] = sig[k, b]
    else:
        v = sig[k, 0]
        for b in range(W.shape[1]):
            W[i, b] = v


@_njit
def _adrc_kernel(n_run, m, phase0, mode, first_tick, ts, S, P, G, W, nd, buf, k0, nM, bufM, kM0, nu, ubuf, ku0,
                 r, d_in, d_out, nz, y_rec, u_rec):
    # S: the per-loop states as separate arrays (a tuple), each its own non-aliasing argument
    sx, sxp, sxm, sxp1, sxp2, sz1, sz2, su, syl, sxw, sxd, snc, suh = S
    B = sx.shape[0]
    size, sizeM, sizeU = buf.shape[0], bufM.shape[0], ubuf.shape[0]
    filtered = mode == _MPADRC_FILTERED
    weighted = mode == _MPADRC_WEIGHTED
    padrc = mode == _PADRC
    ticks = 0
    for k in range(n_run):
        row = (k0 + k) % size
        _gather(G, _G_NEW, buf, row, nd, 0)
        _gather(G, _G_OLD, buf, row, nd, 1)
        _signal_fill(d_in, k, W, 0)
        _signal_fill(d_out, k, W, 1)
        _signal_fill(nz, k, W, 2)
        if (k + phase0) % m != 0:
            # between samples: the command is held, only the plant moves
            for b in range(B):
                y = sx[b] + W[1, b] + W[2, b]
                y_rec[k, b] = y
                ub = suh[b]
                u_rec[k, b] = ub
                ui = ub + W[0, b]
                buf[row, b] = ui
                new = ui if nd[b] == 0 else G[_G_NEW, b]
                sx[b] = P[_PHI, b] * sx[b] + P[_CN, b] * new + P[_CO, b] * G[_G_OLD, b]
            continue
        rowM = (kM0 + ticks) % sizeM
        rowU = (ku0 + ticks) % sizeU
        _gather(G, _G_MNEW, bufM, rowM, nM, 0)
        _gather(G, _G_MOLD, bufM, rowM, nM, 1)
        _gather(G, _G_U, ubuf, rowU, nu, 0)
        _signal_fill(r, k, W, 3)
        if k == first_tick:
            # _ADRCCore._start (and M-PADRC's filter start) on the first sample: set the states
            # so that the general update below reproduces it (e = 0, filters from their input)
            for b in range(B):
                y = sx[b] + W[1, b] + W[2, b]
                yc = syl[b] if not np.isfinite(y) else y
                xpv, xmv = sxp[b], sxm[b]
                dw = xpv - xmv if filtered else xpv - yc
                dd = yc - xmv
                sxw[b] = P[_GW, b] * dw
                sxd[b] = dd
                xwv = P[_PHW, b] * sxw[b] + P[_CW, b] * dw
                xdv = P[_PHD, b] * sxd[b] + P[_CD, b] * dd
                if filtered:
                    yfb = xmv + xwv + xdv
                elif weighted:
                    yfb = yc + xwv
                elif padrc:
                    yfb = xpv + (yc - xmv)
                else:
                    yfb = yc
                sxp1[b] = yfb
                sxp2[b] = -P[_B0, b] * su[b]
        for b in range(B):
            # measure: y = x + d_out + noise (engine order); hold a non-finite y, counted
            y = sx[b] + W[1, b] + W[2, b]
            y_rec[k, b] = y
            bad = not np.isfinite(y)
            snc[b] += 1.0 if bad else 0.0
            yc = syl[b] if bad else y
            # _feedback(y): the ESO's measurement, per variant (selects: no branch in the SIMD loop)
            xpv, xmv = sxp[b], sxm[b]
            dw = xpv - xmv if filtered else xpv - yc
            dd = yc - xmv
            xwv = P[_PHW, b] * sxw[b] + P[_CW, b] * dw
            xdv = P[_PHD, b] * sxd[b] + P[_CD, b] * dd
            yfb_f = xmv + xwv + xdv
            yfb_w = yc + xwv
            yfb_p = xpv + (yc - xmv)
            yfb = yfb_f if filtered else (yfb_w if weighted else (yfb_p if padrc else yc))
            # _control: current observer correction, control law
            xp1 = sxp1[b]
            e = yfb - xp1
            z1v = xp1 + P[_L1, b] * e
            z2v = sxp2[b] + P[_L2, b] * e
            u_raw = P[_KR, b] * (W[3, b] - z1v) - P[_K2, b] * z2v
            ub = _limit(u_raw, su[b], P[_DU, b], P[_LO, b], P[_HI, b])
            # _commit: the internal models and the ESO prediction follow the applied command
            sxp[b] = P[_PHIP, b] * xpv + P[_CNP, b] * ub
            bufM[rowM, b] = ub
            newm = ub if nM[b] == 0 else G[_G_MNEW, b]
            sxm[b] = P[_PHIM, b] * xmv + P[_CNM, b] * newm + P[_COM, b] * G[_G_MOLD, b]
            ubuf[rowU, b] = ub
            ue = ub if nu[b] == 0 else G[_G_U, b]
            sxp1[b] = z1v + ts * z2v + P[_B0TS, b] * ue
            sxp2[b] = z2v
            sz1[b] = z1v
            sz2[b] = z2v
            sxw[b] = xwv
            sxd[b] = xdv
            su[b] = ub
            suh[b] = ub
            syl[b] = yc
            u_rec[k, b] = ub
            # plant: DiscreteFOPDT.advance at constant speed
            ui = ub + W[0, b]
            buf[row, b] = ui
            new = ui if nd[b] == 0 else G[_G_NEW, b]
            sx[b] = P[_PHI, b] * sx[b] + P[_CN, b] * new + P[_CO, b] * G[_G_OLD, b]
        ticks += 1
    return ticks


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


def _sim_rows(sim: Any, batch: int) -> tuple[np.ndarray, ...]:
    """An internal ``DiscreteFOPDT`` as (x, phi, c_new, c_old, n, buffer, k); zeros and a 1-row ring for None."""
    if sim is None:
        z = np.zeros(batch)
        return z, z, z, z, np.zeros(batch, dtype=np.int64), np.zeros((1, batch)), 0
    lag = sim._lag
    c_old = lag.c_old if sim._fractional else np.zeros(1)  # numpy adds the c_old term only then
    return (sim.x, lag.phi, lag.c_new, c_old, _int_rows(sim.n, batch),
            np.ascontiguousarray(sim.buffer, dtype=float).copy(), int(sim.k))


def _int_rows(a: Any, batch: int) -> np.ndarray:
    return np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype=np.int64), (batch,))).copy()


def _adrc_run(ctrl: Any, common: dict[str, Any]) -> int:
    from ..control.delayed_adrc import DelayedInputADRC
    from ..control.mpadrc import MPADRC
    from ..control.padrc import PADRC

    b = common["batch"]
    n_run, m, phase0 = common["head"]
    if isinstance(ctrl, MPADRC):
        mode = _MPADRC_FILTERED if ctrl._filtered else _MPADRC_WEIGHTED
    elif isinstance(ctrl, PADRC):
        mode = _PADRC
    elif isinstance(ctrl, DelayedInputADRC):
        mode = _DELAYED
    else:
        mode = _LADRC
    first_tick = -1 if ctrl._started else (-phase0) % m
    sim_p = ctrl._sim_p if mode >= _PADRC else None
    sim_m = ctrl._sim_m if mode in (_PADRC, _MPADRC_FILTERED) else None
    if sim_p is not None and (np.any(sim_p.n != 0) or sim_p._fractional):
        raise ValueError("internal delay-free model has a delay")  # cannot happen: built with delay 0
    xP, phiP, cnP, _, _, bufP, kP0 = _sim_rows(sim_p, b)
    xM, phiM, cnM, coM, nM, bufM, kM0 = _sim_rows(sim_m, b)
    if mode == _DELAYED:
        ubuf, nu, ku0 = np.ascontiguousarray(ctrl._ubuf, dtype=float).copy(), _int_rows(ctrl._nb, b), int(ctrl._k)
    else:
        ubuf, nu, ku0 = np.zeros((1, b)), np.zeros(b, dtype=np.int64), 0
    zero = np.zeros(1)
    mp = mode >= _MPADRC_FILTERED
    pl = common["plant"]
    S = _rows(_NS, b, ((_X, pl["x"]), (_XP, xP), (_XM, xM), (_XP1, ctrl._xp1), (_XP2, ctrl._xp2), (_Z1, ctrl._z1),
                 (_Z2, ctrl._z2), (_U, ctrl._u_last), (_YL, ctrl._y_last), (_XW, ctrl._xw if mp else zero),
                 (_XD, ctrl._xd if mp else zero), (_NC, zero), (_UH, common["u"])))
    P = _rows(_NP, b, ((_PHI, pl["phi"]), (_CN, pl["c_new"]), (_CO, pl["c_old"]), (_PHIP, phiP), (_CNP, cnP),
                 (_PHIM, phiM), (_CNM, cnM), (_COM, coM), (_B0, ctrl.b0), (_L1, ctrl._l1), (_L2, ctrl._l2),
                 (_KR, ctrl._kr), (_K2, ctrl._k2), (_B0TS, ctrl._b0ts), (_GW, ctrl._gw if mp else zero),
                 (_PHW, ctrl._phw if mp else zero), (_CW, ctrl._cw if mp else zero),
                 (_PHD, ctrl._phd if mp else zero), (_CD, ctrl._cd if mp else zero), (_DU, common["du"]),
                 (_LO, common["lo"]), (_HI, common["hi"])))
    buf = pl["buffer"]
    ticks = _adrc_kernel(n_run, m, phase0, mode, first_tick, float(ctrl.ts), tuple(S), P, np.zeros((5, b)),
                         np.zeros((4, b)), pl["n"], buf, pl["k"],
                         nM, bufM, kM0, nu, ubuf, ku0, *common["signals"], *common["rec"])
    # write everything back where the numpy objects keep it
    pl["x"] = S[_X].copy()
    common["u"] = S[_UH].copy()
    ctrl._xp1, ctrl._xp2, ctrl._z1, ctrl._z2 = (S[i].copy() for i in (_XP1, _XP2, _Z1, _Z2))
    if ticks:
        ctrl._u_last, ctrl._y_last = S[_U].copy(), S[_YL].copy()
    ctrl.nan_count = ctrl.nan_count + S[_NC].astype(np.int64)
    if ticks and first_tick >= 0:
        ctrl._started = True
    if sim_p is not None:
        # the delay-free model's 2-slot ring holds the last two applied commands
        bufP = np.array(sim_p.buffer)
        ur = common["rec"][1]
        tick_steps = [k for k in range(n_run - 1, -1, -1) if (k + phase0) % m == 0][:bufP.shape[0]]
        for j, k in enumerate(tick_steps):
            bufP[(kP0 + ticks - 1 - j) % bufP.shape[0]] = ur[k]
        sim_p.x, sim_p.buffer, sim_p.k = S[_XP].copy(), bufP, kP0 + ticks
    if sim_m is not None:
        sim_m.x, sim_m.buffer, sim_m.k = S[_XM].copy(), bufM, kM0 + ticks
    if mode == _DELAYED:
        ctrl._ubuf, ctrl._k = ubuf, ku0 + ticks
    if mp:
        ctrl._xw, ctrl._xd = S[_XW].copy(), S[_XD].copy()
    return ticks


# ---------------------------------------------------------------------------
# registry and driver
# ---------------------------------------------------------------------------
#: Compiled controller families: exact class name -> runner(controller, common arrays).
KERNELS: dict[str, Callable[[Any, dict[str, Any]], int]] = {
    "PI": _pi_run, "LADRC": _adrc_run, "DelayedInputADRC": _adrc_run, "PADRC": _adrc_run, "MPADRC": _adrc_run}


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


def _signal_2d(a: np.ndarray | None) -> np.ndarray:
    """Engine signal as a C-contiguous ``(N, 1)`` or ``(N, B)`` array; ``(1, 1)`` zeros when absent."""
    if a is None:
        return np.zeros((1, 1))
    a = np.asarray(a, dtype=float)
    return np.ascontiguousarray(a[:, None] if a.ndim == 1 else a)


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
    inf = np.full(batch, np.inf)
    lag = sim._lag
    # numpy adds the c_old term only for a fractional delay; 0 * old adds nothing here
    c_old = lag.c_old if sim._fractional else np.zeros(1)
    buf = np.ascontiguousarray(sim.buffer, dtype=float).copy()
    yr = y_rec if y_rec.flags.c_contiguous else np.empty_like(y_rec)
    ur = u_rec if u_rec.flags.c_contiguous else np.empty_like(u_rec)
    common: dict[str, Any] = {
        "batch": batch,
        "head": (int(n_run), int(m), int(phase0)),
        "plant": {"x": sim.x, "phi": lag.phi, "c_new": lag.c_new, "c_old": c_old,
                  "n": np.ascontiguousarray(np.broadcast_to(sim.n, (batch,)), dtype=np.int64).copy(),
                  "buffer": buf, "k": int(sim.k)},
        "signals": tuple(_signal_2d(a) for a in (r, d_in, d_out, noise)),
        "u": u,
        "du": inf if controller.rate_limit is None else controller.rate_limit * controller.ts,
        "lo": -inf if controller.u_min is None else controller.u_min,
        "hi": inf if controller.u_max is None else controller.u_max,
        "rec": (yr, ur),
    }
    ticks = run(controller, common)
    if yr is not y_rec:
        y_rec[:n_run] = yr[:n_run]
        u_rec[:n_run] = ur[:n_run]
    sim.x = common["plant"]["x"]
    sim.buffer = buf
    sim.k = int(sim.k) + int(n_run)
    if ticks:
        # r_last as step_array leaves it: the engine passes r[k] (a scalar for a shared setpoint)
        k_last = max(k for k in range(n_run - 1, max(-1, n_run - 1 - m), -1) if (k + phase0) % m == 0)
        controller._r_last = 0.0 if r is None else (np.float64(r[k_last]) if np.ndim(r) == 1 else r[k_last].copy())
    return np.asarray(common["u"], dtype=float).copy()
