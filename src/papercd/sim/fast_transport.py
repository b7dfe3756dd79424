"""Compiled closed loops with a time-varying machine speed, and the speed-scheduled M-PADRC.

:mod:`papercd.sim.fast` compiles the closed loop at constant machine speed.
This module covers the two cases it hands over (see
:func:`papercd.sim.fast.unsupported_reason` and
:func:`papercd.sim.fast.run_prefix`):

* a process whose dead time follows a varying speed: the plant's
  :class:`~papercd.plant.fopdt.TransportDelay` (position-indexed delay line,
  both its "shared" mode, one speed and path length for every loop with
  scalar positions and read pointer, and its per-loop mode, including the
  switch from shared to per-loop when a per-loop speed arrives), for PI,
  the ADRC family (LADRC, DelayedInputADRC, PADRC, M-PADRC filtered and
  weighted) and the Smith predictors (FilteredSmithPI, FuzzyPIDSmith with
  either ``fuzzy`` mode; their internal models keep the nominal, constant delay);
* :class:`~papercd.control.mpadrc.MPADRC` with ``speed_scheduled=True``
  (its model delay is a TransportDelay fed the measured speed, and the
  ``W`` filter coefficient follows the speed), on a varying- or a
  constant-speed process.

Arithmetic: every operation mirrors the numpy code (``DiscreteFOPDT.advance``,
``TransportDelay.push``, ``Controller.step_array`` and the controllers'
``_control`` / ``_commit``) in the same order, with ``fastmath=False``, so
the records agree with the numpy engine bit for bit
(``tests/test_fast_transport.py``). The one function the kernels do not
evaluate themselves is the exponential of the speed-scheduled ``W``
coefficient, ``exp(-2 p_m ts v / l_m)``: numpy's SIMD ``exp`` and the libm
``exp`` numba calls differ in the last bit for a few percent of arguments,
so the coefficients are computed by numpy (the very expression
``MPADRC._update_w`` evaluates) for each sample of a chunk of steps before
the kernel runs the chunk.

Layout: simpler than :mod:`papercd.sim.fast`'s tiled blocks. Time is the
outer loop, the batch the inner one, states are per-loop rows of one
``(rows, B)`` array, delay lines keep the numpy objects' own arrays (updated
in place). A position-indexed delay line has a data-dependent read pointer
per step, which does not vectorise across loops the way a fixed delay does.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._jit import HAVE_NUMBA as _HAVE_NUMBA
from .._jit import inline as _inline
from .._jit import njit as _njit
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
from .fast import _finite, _limit

__all__ = ["available", "unsupported_reason", "run_prefix", "CHUNK"]


#: Steps per kernel call for the speed-scheduled M-PADRC (its per-sample W coefficients are
#: computed by numpy for one chunk at a time, to bound their memory at large batches).
CHUNK = 2048


def available() -> bool:
    """Whether numba is importable (the compiled backend can run)."""
    return _HAVE_NUMBA


# ---------------------------------------------------------------------------
# delay lines
# ---------------------------------------------------------------------------
# A "line" is one DiscreteFOPDT (the process, or a controller's internal model) as a
# tuple of arrays: (TI, TF, x, phi, c_new, c_old, n, buf, Xs, Xp, C, U, U_prev, ptr, length).
# TI (int64): [k, shared read pointer, shared flag, step of the shared -> per-loop switch
# (-1: none), kind (0 constant delay, 1 transport), fractional flag]; TF: [path length, dt].
# The kernel unpacks the tuples once and calls _const_advance or _transport_advance per push.
# Constant delay: n, buf (the ring) are used; transport: Xs (shared positions) or Xp
# (per-loop positions), C, U, U_prev, ptr (per-loop pointers), length.
_K, _PTR, _SHARED, _SWITCH, _KIND, _FRAC = range(6)


@_inline
def _const_advance(TI, x, phi, cn, co, nd, buf, ui, B):
    # DiscreteFOPDT.advance at constant speed: write u[k], read u[k - n] (and u[k - n - 1] for a
    # fractional delay)
    k = TI[_K]
    size = buf.shape[0]
    s = k % size
    frac = TI[_FRAC] == 1
    for b in range(B):
        buf[s, b] = ui[b]
        # (k - n) mod size as one wrap, not an integer division per loop: 0 <= n, n + 1 < size
        j = s - nd[b]
        j = j + size if j < 0 else j
        if frac:
            i = j - 1
            i = i + size if i < 0 else i
            x[b] = lag_step_frac(x[b], phi[b], cn[b], buf[j, b], co[b], buf[i, b])
        else:
            x[b] = lag_step(x[b], phi[b], cn[b], buf[j, b])
    TI[_K] = k + 1


@_inline
def _transport_advance(TI, TF, x, phi, cn, Xs, Xp, C, U, Uprev, ptrp, length, ui, V, kv, B):
    # DiscreteFOPDT.advance with a TransportDelay: push(ui, V[kv]), then x = phi x + c_new * mean
    k = TI[_K]
    size = C.shape[0]
    s0 = k % size
    s1 = (k + 1) % size
    dt = TF[1]
    vc = 0 if V.shape[1] == 1 else 1
    if TI[_SHARED] == 1 and TI[_SWITCH] == k:
        # TransportDelay._to_per_loop: a per-loop speed arrived
        for s in range(size):
            for b in range(B):
                Xp[s, b] = Xs[s]
        for b in range(B):
            ptrp[b] = TI[_PTR]
        TI[_SHARED] = 0
    if TI[_SHARED] == 1:
        vdt = V[kv, 0] * dt
        for b in range(B):
            U[s0, b] = ui[b]
            C[s1, b] = C[s0, b] + ui[b] * vdt
        Xs[s1] = Xs[s0] + vdt
        target = Xs[s1] - TF[0]
        p = TI[_PTR]
        # advance the pointer to the interval [X_j, X_{j+1}) that holds the target position
        while p + 1 <= k and Xs[(p + 1) % size] <= target:
            p += 1
        TI[_PTR] = p
        slot = p % size
        d = target - Xs[slot]
        for b in range(B):
            un = C[slot, b] + U[slot, b] * d
            mean = (un - Uprev[b]) / vdt
            Uprev[b] = un
            x[b] = lag_step(x[b], phi[b], cn[b], mean)
    else:
        for b in range(B):
            vdt = V[kv, b * vc] * dt
            U[s0, b] = ui[b]
            C[s1, b] = C[s0, b] + ui[b] * vdt
            Xp[s1, b] = Xp[s0, b] + vdt
            target = Xp[s1, b] - length[b]
            p = ptrp[b]
            while p + 1 <= k and Xp[(p + 1) % size, b] <= target:
                p += 1
            ptrp[b] = p
            slot = p % size
            un = C[slot, b] + U[slot, b] * (target - Xp[slot, b])
            mean = (un - Uprev[b]) / vdt
            Uprev[b] = un
            x[b] = lag_step(x[b], phi[b], cn[b], mean)
    TI[_K] = k + 1


# ---------------------------------------------------------------------------
# the closed loop
# ---------------------------------------------------------------------------
# The controllers' arithmetic is their own scalar step functions (papercd.control.*), the same
# ones papercd.sim.fast inlines; what is written here is the layout and the per-mode selection.
_PI, _LADRC, _DELAYED, _PADRC, _MP_FILTERED, _MP_WEIGHTED, _SMITH, _FUZZY = range(8)
# rows of S (per-loop states); XF, YH: FilteredSmithPI's filter and prediction (YH is
# FuzzyPIDSmith's y_fb), D and GKP..GKD: FuzzyPIDSmith's filtered rate and last gains; UR the
# sample's raw command (for the fault check), RC the recoveries
_U, _UH, _YL, _NC, _I, _E, _XP1, _XP2, _Z1, _Z2, _XW, _XD, _XF, _YH, _D, _GKP, _GKI, _GKD, _UR, _RC = range(20)
_NS = 20
# rows of P (per-loop coefficients); KP is FuzzyPIDSmith's initial gain kp; KMP, KMM the internal
# models' gains (their steady state K u); WUN, WUO the delayed-input ADRC's weights 1 - f, f
(_DU, _LO, _HI, _KP, _CT, _B0, _L1, _L2, _KR, _K2, _B0TS, _GW, _PHD, _CD, _PHF, _OMF, _KI0, _KD0, _A, _BC, _KE,
 _KEC, _SP, _SI, _SD, _YLO, _YHI, _WC, _KMP, _KMM, _WUN, _WUO) = range(32)
_NP = 32


@_inline
def _reinit_line(TI, x, buf, Xs, Xp, C, U, Uprev, length, km, ub, b):
    # DiscreteFOPDT.reinit of loop b: x = K u, the delay line as if u had always been applied
    x[b] = km * ub
    if TI[_KIND] == 1:  # TransportDelay.reinit
        size = C.shape[0]
        shared = TI[_SHARED] == 1
        for s in range(size):
            C[s, b] = ub * (Xs[s] if shared else Xp[s, b])
            U[s, b] = ub
        last = Xs[TI[_K] % size] if shared else Xp[TI[_K] % size, b]
        Uprev[b] = ub * (last - length[b])
    else:
        for s in range(buf.shape[0]):
            buf[s, b] = ub


@_njit
def _kernel(ka, kb, m, phase0, mode, first_tick, ts, S, P, PHW, CW, tab_rs, LP, LMp, LMm, ubuf, UK, nu, fu,
            coef, per_unit, n1, r, d_in, d_out, nz, V, y_rec, u_rec, B):
    # steps ka .. kb-1 of the engine loop; returns the samples taken
    rc = 0 if r.shape[1] == 1 else 1
    r_on = r.shape[0] > 1
    dic = 0 if d_in.shape[1] == 1 else 1
    di_on = d_in.shape[0] > 1
    doc = 0 if d_out.shape[1] == 1 else 1
    do_on = d_out.shape[0] > 1
    nzc = 0 if nz.shape[1] == 1 else 1
    nz_on = nz.shape[0] > 1
    v_on = V.shape[0] > 1
    twc = 0 if PHW.shape[1] == 1 else 1
    # the lines' arrays, unpacked once (a tuple unpacked per step costs a reference count per array)
    TIp, TFp, x, phip, cnp, cop, ndp, bufp, Xsp, Xpp, Cp, Up, Uprevp, ptrpp, lenp = LP
    TIa, _, xp, phia, cna, coa, nda, bufa, Xsa, Xpa, Ca, Ua, Upreva, _, lena = LMp
    TIm, TFm, xm, phim, cnm, com, ndm, bufm, Xsm, Xpm, Cm, Um, Uprevm, ptrpm, lenm = LMm
    p_tr = TIp[_KIND] == 1
    m_tr = TIm[_KIND] == 1
    sizeU = ubuf.shape[0]
    smith = mode == _SMITH or mode == _FUZZY
    Y = np.empty(B)
    UC = np.empty(B)
    UI = np.empty(B)
    ticks = 0
    for k in range(ka, kb):
        kv = k if v_on else 0
        # measure: y = x + d_out + noise (engine order; an absent signal adds nothing)
        for b in range(B):
            y = x[b]
            if do_on:
                y = y + d_out[k, b * doc]
            if nz_on:
                y = y + nz[k, b * nzc]
            Y[b] = y
            y_rec[k, b] = y
        if (k + phase0) % m == 0:
            first = k == first_tick
            row = ticks * tab_rs
            for b in range(B):
                # Controller.step_array: hold an invalid y (counted), control, limit
                y = Y[b]
                ok = measurement_ok(y, P[_YLO, b], P[_YHI, b])
                S[_NC, b] += 0.0 if ok else 1.0
                yc = y if ok else S[_YL, b]
                rv = r[k, b * rc] if r_on else 0.0
                if mode == _PI:
                    # PI._control, Controller._limit, PI._commit
                    e = rv - yc
                    S[_E, b] = e
                    u_raw = pi_law(e, S[_I, b], P[_KP, b])
                    ub = _limit(u_raw, S[_U, b], P[_DU, b], P[_LO, b], P[_HI, b])
                    S[_I, b] = pi_track(ub, e, P[_CT, b])
                elif mode == _SMITH:
                    # FilteredSmithPI._control (filter, prediction), PI._control, _limit, PI._commit
                    mis = yc - xm[b]
                    xf = mis if first else smith_filter(mis, S[_XF, b], P[_PHF, b], P[_OMF, b])
                    yh = xp[b] + xf
                    e = rv - yh
                    u_raw = pi_law(e, S[_I, b], P[_KP, b])
                    ub = _limit(u_raw, S[_U, b], P[_DU, b], P[_LO, b], P[_HI, b])
                    S[_I, b] = pi_track(ub, e, P[_CT, b])
                    S[_XF, b] = xf
                    S[_YH, b] = yh
                    S[_E, b] = e
                elif mode == _FUZZY:
                    # FuzzyPIDSmith._control, _limit, the integral of _commit
                    v = smith_feedback(yc, xp[b], xm[b])
                    e = rv - v
                    ep = e if first else S[_E, b]
                    d = pid_rate(e, ep, S[_D, b], P[_A, b], P[_BC, b])
                    kp, ki, kd = fuzzy_gains(e, d, P[_KE, b], P[_KEC, b], P[_KP, b], P[_KI0, b], P[_KD0, b],
                                              P[_SP, b], P[_SI, b], P[_SD, b], coef, per_unit, n1)
                    u_raw = pid_law(e, S[_I, b], d, kp, kd)
                    ub = _limit(u_raw, S[_U, b], P[_DU, b], P[_LO, b], P[_HI, b])
                    S[_I, b] = pid_track(ub, e, d, kp, ki, kd, ts)
                    S[_YH, b] = v
                    S[_E, b] = e
                    S[_D, b] = d
                    S[_GKP, b] = kp
                    S[_GKI, b] = ki
                    S[_GKD, b] = kd
                else:
                    # _ADRCCore._control with each variant's _feedback
                    if mode == _MP_FILTERED:
                        xw0, xd0 = filters_start_filtered(yc, xp[b], xm[b], P[_GW, b])
                        xw0 = xw0 if first else S[_XW, b]
                        xd0 = xd0 if first else S[_XD, b]
                        yfb, xwv, xdv = feedback_filtered(yc, xp[b], xm[b], xw0, xd0, PHW[row, b * twc],
                                                          CW[row, b * twc], P[_PHD, b], P[_CD, b])
                        S[_XW, b] = xwv
                        S[_XD, b] = xdv
                    elif mode == _MP_WEIGHTED:
                        xw0 = filters_start_weighted(yc, xp[b], P[_GW, b]) if first else S[_XW, b]
                        yfb, xwv = feedback_weighted(yc, xp[b], xw0, PHW[row, b * twc], CW[row, b * twc])
                        S[_XW, b] = xwv
                    elif mode == _PADRC:
                        yfb = smith_feedback(yc, xp[b], xm[b])
                    else:
                        yfb = yc
                    if first:
                        # _ADRCCore._start: xhat = [y_fb, -b0 u0]
                        S[_XP1, b] = yfb
                        S[_XP2, b] = eso_start(S[_U, b], P[_B0, b])
                    z1, z2 = eso_correct(yfb, S[_XP1, b], S[_XP2, b], P[_L1, b], P[_L2, b])
                    S[_Z1, b] = z1
                    S[_Z2, b] = z2
                    u_raw = eso_law(rv, z1, z2, P[_KR, b], P[_K2, b])
                    ub = _limit(u_raw, S[_U, b], P[_DU, b], P[_LO, b], P[_HI, b])
                S[_UR, b] = u_raw
                UC[b] = ub
                S[_U, b] = ub
                S[_UH, b] = ub
                S[_YL, b] = yc
            if mode != _PI:
                # _commit: internal models with the applied command, then (ADRC) the ESO prediction.
                # The Smith models (PredictorModel.advance) are constant-delay lines (m_tr is False)
                if mode == _PADRC or mode == _MP_FILTERED or mode == _MP_WEIGHTED or smith:
                    _const_advance(TIa, xp, phia, cna, coa, nda, bufa, UC, B)  # the delay-free model
                if mode == _PADRC or mode == _MP_FILTERED or smith:
                    if m_tr:
                        _transport_advance(TIm, TFm, xm, phim, cnm, Xsm, Xpm, Cm, Um, Uprevm, ptrpm, lenm, UC, V,
                                           kv, B)
                    else:
                        _const_advance(TIm, xm, phim, cnm, com, ndm, bufm, UC, B)
                ku = UK[0]
                su = ku % sizeU
                for b in range(0 if smith else B):  # the ESO prediction (a Smith predictor has none)
                    ub = UC[b]
                    if mode == _DELAYED:
                        ubuf[su, b] = ub
                        j = su - nu[b]  # (ku - n) mod size; 0 <= n < size
                        j = j + sizeU if j < 0 else j
                        ue = ubuf[j, b]
                        if fu:  # a fractional delay: (1 - f) u[k-n] + f u[k-n-1] (n + 2 <= size)
                            j = j - 1
                            ue = delayed_input(ue, ubuf[j + sizeU if j < 0 else j, b], P[_WUN, b], P[_WUO, b])
                    else:
                        ue = ub
                    z2 = S[_Z2, b]
                    S[_XP1, b] = eso_predict(S[_Z1, b], z2, ue, ts, P[_B0TS, b])
                    S[_XP2, b] = z2
                if mode == _DELAYED:
                    UK[0] = ku + 1
            # the fault check of Controller.step_array and the classes' _recover
            has_p = mode == _PADRC or mode == _MP_FILTERED or mode == _MP_WEIGHTED or smith
            has_m = mode == _PADRC or mode == _MP_FILTERED or smith
            for b in range(B):
                if mode == _PI:
                    total = S[_UR, b] + S[_I, b]
                elif mode == _SMITH:
                    total = S[_UR, b] + S[_I, b] + S[_XF, b] + xp[b] + xm[b]
                elif mode == _FUZZY:
                    total = S[_UR, b] + S[_I, b] + S[_D, b] + xp[b] + xm[b]
                else:
                    total = S[_UR, b] + S[_XP1, b] + S[_XP2, b]
                    if has_p:
                        total = total + xp[b]
                    if has_m:
                        total = total + xm[b]
                    if mode == _MP_FILTERED or mode == _MP_WEIGHTED:
                        total = total + S[_XW, b] + S[_XD, b]
                if _finite(total):
                    continue
                S[_RC, b] += 1.0
                ub, yc = S[_U, b], S[_YL, b]
                rv = r[k, b * rc] if r_on else 0.0
                if mode == _PI:
                    S[_I, b] = pi_bumpless(ub, rv - yc, P[_KP, b], P[_KI0, b], ts)
                    continue
                if has_p:
                    _reinit_line(TIa, xp, bufa, Xsa, Xpa, Ca, Ua, Upreva, lena, P[_KMP, b], ub, b)
                if has_m:
                    _reinit_line(TIm, xm, bufm, Xsm, Xpm, Cm, Um, Uprevm, lenm, P[_KMM, b], ub, b)
                if mode == _SMITH:
                    xf = yc - xm[b]
                    yh = xp[b] + xf
                    S[_XF, b] = xf
                    S[_YH, b] = yh
                    S[_I, b] = pi_bumpless(ub, rv - yh, P[_KP, b], P[_KI0, b], ts)
                elif mode == _FUZZY:
                    v = smith_feedback(yc, xp[b], xm[b])
                    e = rv - v
                    kp, ki, kd = fuzzy_gains(e, 0.0, P[_KE, b], P[_KEC, b], P[_KP, b], P[_KI0, b], P[_KD0, b],
                                              P[_SP, b], P[_SI, b], P[_SD, b], coef, per_unit, n1)
                    S[_I, b] = pid_track(ub, e, 0.0, kp, ki, kd, ts)
                    S[_YH, b] = v
                    S[_E, b] = e
                    S[_D, b] = 0.0
                    S[_GKP, b] = kp
                    S[_GKI, b] = ki
                    S[_GKD, b] = kd
                else:
                    if mode == _DELAYED:
                        for s in range(sizeU):
                            ubuf[s, b] = ub
                    if mode == _MP_FILTERED:
                        xw, xd = filters_start_filtered(yc, xp[b], xm[b], P[_GW, b])
                        S[_XW, b] = xw
                        S[_XD, b] = xd
                        yfb, _, _ = feedback_filtered(yc, xp[b], xm[b], xw, xd, PHW[row, b * twc], CW[row, b * twc],
                                                      P[_PHD, b], P[_CD, b])
                    elif mode == _MP_WEIGHTED:
                        xw = filters_start_weighted(yc, xp[b], P[_GW, b])
                        S[_XW, b] = xw
                        yfb, _ = feedback_weighted(yc, xp[b], xw, PHW[row, b * twc], CW[row, b * twc])
                    elif mode == _PADRC:
                        yfb = smith_feedback(yc, xp[b], xm[b])
                    else:
                        yfb = yc
                    S[_XP1, b] = yfb
                    S[_XP2, b] = eso_bumpless(rv, yfb, ub, P[_WC, b], P[_B0, b])
            ticks += 1
        # hold, record, plant (input disturbance before the dead time)
        for b in range(B):
            ub = S[_UH, b]
            u_rec[k, b] = ub
            UI[b] = ub + d_in[k, b * dic] if di_on else ub
        if p_tr:
            _transport_advance(TIp, TFp, x, phip, cnp, Xsp, Xpp, Cp, Up, Uprevp, ptrpp, lenp, UI, V, kv, B)
        else:
            _const_advance(TIp, x, phip, cnp, cop, ndp, bufp, UI, B)
    return ticks


# ---------------------------------------------------------------------------
# Python side: pack, check, run, write back
# ---------------------------------------------------------------------------
def _families() -> dict[type, int]:
    from ..control import PI, LADRC, MPADRC, PADRC, DelayedInputADRC, FilteredSmithPI, FuzzyPIDSmith  # noqa: I001

    return {PI: _PI, LADRC: _LADRC, DelayedInputADRC: _DELAYED, PADRC: _PADRC, MPADRC: _MP_FILTERED,
            FilteredSmithPI: _SMITH, FuzzyPIDSmith: _FUZZY}


#: controller class -> kernel mode (exact classes: a subclass may change the arithmetic)
_FAMILIES = _families()


def _mode_of(controller: Any) -> int | None:
    mode = _FAMILIES.get(type(controller))
    if mode is None:
        return None
    if mode == _MP_FILTERED and controller.feedback != "filtered":
        return _MP_WEIGHTED
    return mode


def unsupported_reason(sim: Any, controller: Any) -> str | None:
    """Why a varying-speed or speed-reading loop cannot run compiled (``None`` if it can).

    Parameters
    ----------
    sim : DiscreteFOPDT
        The discretised plant the engine built (constant speed or transport delay).
    controller : Controller
        The controller, already reset or loaded with its state.

    Returns
    -------
    str or None
        A short reason, or ``None`` when :func:`run_prefix` supports the loop.
    """
    if not _HAVE_NUMBA:
        return 'numba is not installed (pip install ".[fast]" in the source folder, or "papercd[fast]")'
    name = type(controller).__name__
    if _mode_of(controller) is None:
        if getattr(sim, "transport", None) is not None:
            return f"time-varying machine speed (transport delay) with {name} runs on numpy"
        return f"{name} reads the machine speed"
    mpadrc = _mode_of(controller) in (_MP_FILTERED, _MP_WEIGHTED)
    if getattr(controller, "uses_speed", False) and not (mpadrc and controller.speed_scheduled):
        return f"{name} reads the machine speed"
    if controller.limit_hook is not None:
        return "controller has a joint limit hook (set_limit_hook)"
    if controller.manual:
        return "controller is in manual mode"
    return None


def _dense(a: Any, dtype: Any = float) -> np.ndarray:
    # C-contiguous and writeable (the same numba type every time); the object itself when it is already
    a = np.ascontiguousarray(a, dtype=dtype)
    return a if a.flags.writeable else a.copy()


def _bc(a: Any, batch: int, dtype: Any = float) -> np.ndarray:
    # always a fresh writeable array: a read-only one is another numba type (another compilation)
    return np.array(np.broadcast_to(np.asarray(a, dtype=dtype), (batch,)), dtype=dtype, order="C")


def _signal(a: np.ndarray | None, fill: float = 0.0) -> np.ndarray:
    """Engine signal as C-contiguous ``(N, 1)`` or ``(N, B)``; ``(1, 1)`` when absent."""
    if a is None:
        return np.full((1, 1), fill)
    a = np.asarray(a, dtype=float)
    return np.ascontiguousarray(a[:, None] if a.ndim == 1 else a)


def _first_unequal(rows: np.ndarray) -> int:
    """Index of the first row whose entries are not all equal (``-1`` if none)."""
    if rows.ndim < 2 or rows.shape[1] < 2 or rows.shape[0] == 0:
        return -1
    bad = np.any(rows != rows[:, :1], axis=1)
    return int(np.argmax(bad)) if bad.any() else -1


def _line(st: dict[str, Any], co: dict[str, Any], batch: int, speed_rows: np.ndarray | None) -> tuple:
    """A DiscreteFOPDT's ``state()`` and ``coefficients`` as the kernels' line tuple (arrays the kernel updates).

    ``speed_rows`` are the speeds of its next pushes (a transport line's shared -> per-loop switch).
    """
    z1, zi = np.zeros(1), np.zeros(1, dtype=np.int64)
    zz = np.zeros((1, 1))
    x = _bc(st["x"], batch)
    phi, cn = _bc(co["phi"], batch), _bc(co["c_new"], batch)
    tr = co.get("transport")
    if tr is None:
        ti = np.array([st["k"], 0, 0, -1, 0, 1 if co["fractional"] else 0], dtype=np.int64)
        return (ti, np.zeros(2), x, phi, cn, _bc(co["c_old"], batch), _bc(co["n"], batch, np.int64),
                _dense(st["buffer"]), z1, zz, zz, zz, z1, zi, z1)
    ts = st["transport"]
    switch = -1
    if ts["shared"] and speed_rows is not None:
        i = _first_unequal(speed_rows)
        switch = -1 if i < 0 else int(ts["k"]) + i
    if ts["shared"]:
        xs = _dense(ts["X"])
        xp = np.zeros((xs.shape[0], batch)) if switch >= 0 else zz
        ptr, ptrp = int(ts["ptr"]), np.zeros(batch, dtype=np.int64)
    else:
        xs, xp, ptr, ptrp = z1, _dense(ts["X"]), 0, _dense(ts["ptr"], np.int64).copy()
    ti = np.array([ts["k"], ptr, 1 if ts["shared"] else 0, switch, 1, 0], dtype=np.int64)
    tf = np.array([float(tr.length[0]), float(tr.dt)])
    return (ti, tf, x, phi, cn, z1, zi, zz, xs, xp, _dense(ts["C"]), _dense(ts["U"]), _bc(ts["U_prev"], batch), ptrp,
            _bc(tr.length, batch))


def _line_state(st: dict[str, Any], L: tuple) -> dict[str, Any]:
    """The line tuple back into the DiscreteFOPDT ``state()`` it came from: what the numpy steps would leave."""
    ti, _, x, _, _, _, _, buf, xs, xp, C, U, uprev, ptrp, _ = L
    if "transport" not in st:
        return {"x": x, "buffer": buf, "k": int(ti[_K])}
    shared = bool(ti[_SHARED] == 1)
    return {"x": x, "transport": {"X": xs if shared else xp, "C": C, "U": U, "k": int(ti[_K]),
                                  "ptr": int(ti[_PTR]) if shared else ptrp, "U_prev": uprev, "shared": shared}}


def _dummy_line(batch: int) -> tuple:
    z1, zi, zz = np.zeros(1), np.zeros(1, dtype=np.int64), np.zeros((1, 1))
    ti = np.array([0, 0, 0, -1, 0, 0], dtype=np.int64)
    zb = np.zeros(batch)
    return (ti, np.zeros(2), zb, zb, zb, zb, np.zeros(batch, dtype=np.int64), np.zeros((1, batch)), z1, zz, zz, zz,
            z1, zi, z1)


def _check_plant_speed(sim: Any, V: np.ndarray, n_run: int) -> None:
    tr = sim.transport
    if tr is None or V.shape[0] == 1:
        return
    lo = float(V[:n_run].min())
    if lo < tr.min_speed * (1 - 1e-12):  # the message of TransportDelay.push
        raise ValueError(f"speed {lo:g} is below the minimum {tr.min_speed:g} this delay line was sized for")


def run_prefix(sim: Any, controller: Any, *, r: np.ndarray | None, d_in: np.ndarray | None,
               d_out: np.ndarray | None, noise: np.ndarray | None, u: np.ndarray, phase0: int, m: int,
               n_run: int, y_rec: np.ndarray, u_rec: np.ndarray, speed: np.ndarray | None = None) -> np.ndarray:
    """Run the first ``n_run`` engine steps compiled, updating ``sim`` and ``controller`` in place.

    The counterpart of :func:`papercd.sim.fast.run_prefix` for a varying-speed
    process (``sim.transport`` set) or a speed-scheduled M-PADRC. The
    controller's state comes from its :meth:`~papercd.control.base.Controller.state`
    and :meth:`~papercd.control.base.Controller.coefficients` and goes back
    through its ``load_state``.

    Parameters
    ----------
    sim, controller, r, d_in, d_out, noise, u, phase0, m, n_run, y_rec, u_rec
        As :func:`papercd.sim.fast.run_prefix`; ``sim`` may also be a
        transport-delay plant, and ``controller`` is one this module supports
        (see :func:`unsupported_reason`).
    speed : numpy.ndarray or None
        The engine's sampled relative speed ``(N,)`` or ``(N, B)`` (``None``:
        constant speed, the controller then reads 1.0).

    Returns
    -------
    numpy.ndarray, shape (B,)
        The held command after step ``n_run - 1``.

    Raises
    ------
    ValueError
        For an unsupported loop, or (as the numpy path does) a speed below
        the slowest one a delay line was sized for.
    """
    why = unsupported_reason(sim, controller)
    if why is not None:
        raise ValueError(why)
    mode = _mode_of(controller)
    n_total, batch = y_rec.shape
    n_run, m, phase0 = int(n_run), int(m), int(phase0)
    V = _signal(speed, 1.0)
    if sim.transport is not None and V.shape[0] == 1:
        raise ValueError("speed is required at every step for a time-varying-speed plant")
    scheduled = mode in (_MP_FILTERED, _MP_WEIGHTED) and controller.speed_scheduled
    tick_steps = np.arange((-phase0) % m, n_run, m, dtype=np.int64)  # steps k < n_run with (k + phase0) % m == 0
    tick_v = V[tick_steps] if V.shape[0] > 1 else np.ones((tick_steps.size, 1))
    # --- the speed errors of the numpy path, before anything runs
    _check_plant_speed(sim, V, n_run)
    if scheduled and mode == _MP_FILTERED and V.shape[0] > 1:
        low = np.any(tick_v < min(1.0, controller.min_speed) * (1 - 1e-12), axis=1)
        if low.any():
            # MPADRC.set_speed raises its own message and changes no state when it refuses
            controller.set_speed(speed[int(tick_steps[int(np.argmax(low))])])
            raise AssertionError("MPADRC.set_speed accepted a speed below min_speed")  # pragma: no cover
    c = controller
    st, co = c.state(arrays=True), c.coefficients()
    S = np.zeros((_NS, batch))
    P = np.zeros((_NP, batch))
    for i, v in ((_U, st["_u_last"]), (_UH, u), (_YL, st["_y_last"])):
        S[i] = v
    for i, v in ((_DU, co["du"]), (_LO, co["lo"]), (_HI, co["hi"]), (_YLO, co["y_min"]), (_YHI, co["y_max"])):
        P[i] = v
    LMp = LMm = _dummy_line(batch)
    ubuf, UK, nu = np.zeros((1, batch)), np.zeros(1, dtype=np.int64), np.zeros(batch, dtype=np.int64)
    fu = False
    PHW = CW = np.zeros((1, 1))
    coef, per_unit, n1 = table_args(None)  # read-only, like a table's (one numba type)
    first_tick = -1
    has_p = mode in (_PADRC, _MP_FILTERED, _MP_WEIGHTED, _SMITH, _FUZZY)
    has_m = mode in (_PADRC, _MP_FILTERED, _SMITH, _FUZZY)
    if has_p:
        # the Smith models are sampled at ts with the nominal delay (no speed), so they are
        # constant-delay lines whatever the plant's transport does; M-PADRC's scheduled one is not
        LMp = _line(st["_sim_p"], co["_sim_p"], batch, None)
        P[_KMP] = co["_sim_p"]["gain"]
    if has_m:
        LMm = _line(st["_sim_m"], co["_sim_m"], batch, tick_v if scheduled else None)
        P[_KMM] = co["_sim_m"]["gain"]
    if mode == _PI:
        S[_I] = st["integral"]
        P[_KP], P[_CT], P[_KI0] = co["kp"], co["c_track"], co["ki"]
    elif mode in (_SMITH, _FUZZY):
        first_tick = (-phase0) % m if st["_first"] else -1
        S[_I], S[_YH] = st["integral"], st["_yhat"] if mode == _SMITH else st["_yfb"]
        if mode == _SMITH:
            S[_XF] = st["_xf"]
            for i, v in ((_KP, co["kp"]), (_CT, co["c_track"]), (_PHF, co["phi"]), (_OMF, co["one_minus_phi"]),
                         (_KI0, co["ki"])):
                P[i] = v
        else:
            S[_E], S[_D] = st["_e"], st["_d"]
            S[_GKP], S[_GKI], S[_GKD] = st["_gains"]
            for i, v in ((_KP, co["kp"]), (_KI0, co["ki"]), (_KD0, co["kd"]), (_A, co["a"]), (_BC, co["b"]),
                         (_KE, co["ke"]), (_KEC, co["kec"]), (_SP, co["sp"]), (_SI, co["si"]), (_SD, co["sd"])):
                P[i] = v
            coef, per_unit, n1 = table_args(co["table"])  # per_unit 0: fuzzy='exact'
    else:
        first_tick = -1 if st["_started"] else (-phase0) % m
        S[_XP1], S[_XP2] = st["_xp1"], st["_xp2"]
        for i, v in ((_B0, co["b0"]), (_L1, co["l1"]), (_L2, co["l2"]), (_KR, co["kr"]), (_K2, co["k2"]),
                     (_B0TS, co["b0ts"]), (_WC, co["wc"])):
            P[i] = v
        if mode == _DELAYED:
            ubuf, UK, nu = _dense(st["_ubuf"]).copy(), np.array([st["_k"]], dtype=np.int64), _bc(co["n"], batch,
                                                                                                  np.int64)
            fu = bool(co["fractional"])
            P[_WUN], P[_WUO] = co["w_new"], co["w_old"]
        if mode in (_MP_FILTERED, _MP_WEIGHTED):
            S[_XW], S[_XD] = st["_xw"], st["_xd"]
            P[_GW], P[_PHD], P[_CD] = co["gw"], co["phd"], co["cd"]
            if not scheduled:
                PHW, CW = _dense(np.atleast_1d(co["phw"])[None, :]), _dense(np.atleast_1d(co["cw"])[None, :])
    plant_state = sim.state()
    LP = _line(plant_state, sim.coefficients, batch, V[:n_run] if V.shape[0] > 1 else None)
    sig = tuple(_signal(a) for a in (r, d_in, d_out, noise))
    yr = y_rec if y_rec.flags.c_contiguous else np.empty_like(y_rec)
    ur = u_rec if u_rec.flags.c_contiguous else np.empty_like(u_rec)
    ts = float(c.ts)
    if not scheduled:
        ticks = _kernel(0, n_run, m, phase0, mode, first_tick, ts, S, P, PHW, CW, 0, LP, LMp, LMm, ubuf, UK, nu, fu,
                        coef, per_unit, n1, *sig, V, yr, ur, batch)
    else:
        # W = g / (tau s + 1) with tau = (l_m / v) / (2 p_m): MPADRC._update_w's numpy expressions, per sample
        w_rate = np.atleast_1d(co["w_rate"])
        gw = np.atleast_1d(co["gw"])
        ticks = 0
        for ka in range(0, n_run, CHUNK):
            kb = min(n_run, ka + CHUNK)
            sel = tick_v[ticks:ticks + int(np.count_nonzero((tick_steps >= ka) & (tick_steps < kb)))]
            if sel.shape[0] == 0:
                PHW = CW = np.zeros((1, 1))
            else:
                phw = np.exp(w_rate[None, :] * sel)
                cw = (1.0 - phw) * gw[None, :]
                width = max(phw.shape[1], cw.shape[1])
                PHW = np.array(np.broadcast_to(phw, (sel.shape[0], width)), order="C")
                CW = np.array(np.broadcast_to(cw, (sel.shape[0], width)), order="C")
            ticks += _kernel(ka, kb, m, phase0, mode, first_tick, ts, S, P, PHW, CW, 1, LP, LMp, LMm, ubuf, UK,
                             nu, fu, coef, per_unit, n1, *sig, V, yr, ur, batch)
    if yr is not y_rec:
        y_rec[:n_run] = yr[:n_run]
        u_rec[:n_run] = ur[:n_run]
    # --- the state the numpy steps would leave, back through load_state
    with engine_hand_back():  # a diverged loop's NaN/inf stay, as the numpy steps leave them
        sim.load_state(_line_state(plant_state, LP), copy=False)  # its own state() copies: no second copy
    row = lambda i: S[i].copy()  # noqa: E731
    if ticks:
        st["_u_last"], st["_y_last"] = row(_U), row(_YL)
    st["nan_count"] = st["nan_count"] + S[_NC].astype(np.int64)
    st["recovery_count"] = st["recovery_count"] + S[_RC].astype(np.int64)
    if has_p:
        st["_sim_p"] = _line_state(st["_sim_p"], LMp)
    if has_m:
        st["_sim_m"] = _line_state(st["_sim_m"], LMm)
    if mode == _PI:
        st["integral"] = row(_I)
    elif mode in (_SMITH, _FUZZY):
        st["integral"] = row(_I)
        if ticks:
            if first_tick >= 0:
                st["_first"] = False
            if mode == _SMITH:
                st["_xf"], st["_yhat"] = row(_XF), row(_YH)
            else:
                st["_e"], st["_d"], st["_yfb"] = row(_E), row(_D), row(_YH)
                st["_gains"] = (row(_GKP), row(_GKI), row(_GKD))
    else:
        st["_xp1"], st["_xp2"] = row(_XP1), row(_XP2)
        if ticks and first_tick >= 0:
            st["_started"] = True
        if mode == _DELAYED:
            st["_ubuf"], st["_k"] = ubuf, int(UK[0])
        if mode == _MP_FILTERED:
            st["_xw"], st["_xd"] = row(_XW), row(_XD)
        elif mode == _MP_WEIGHTED:
            st["_xw"] = row(_XW)  # the weighted reading has no mismatch filter: _xd stays untouched
        if scheduled and ticks:
            # MPADRC.set_speed of the last sample: a float for a shared speed, the row for per-loop ones
            k_last = int(tick_steps[-1])
            if speed is None:
                st["_speed"] = 1.0
            elif np.ndim(speed) == 1:
                st["_speed"] = float(speed[k_last])
            else:
                st["_speed"] = np.asarray(speed[k_last], dtype=float).copy()
    if ticks:
        # r_last as step_array leaves it: the engine passes r[k]
        k_last = int(tick_steps[-1])
        st["_r_last"] = np.zeros(batch) if r is None else np.array(np.broadcast_to(r[k_last], (batch,)), dtype=float)
    with engine_hand_back():  # checks every entry (NaN/inf of a diverged loop kept), takes the fresh arrays
        c.load_state(st, copy=False)  # over, recomputes W at the speed
    return S[_UH].copy()
