"""Compiled kernel of the order-n ADRC family: LADRC2, NLADRC and PNLADRC (control/_esocore.py).

One kernel runs every variant of :class:`papercd.control._esocore._ESOCore`:
ESO order 1 or 2, linear or ``fal`` corrections, each of the three ESO
discretisations, the optional ``fhan`` tracking differentiator, a linear or
``fal`` law and the Smith predictor of :class:`~papercd.PNLADRC`. The
controller arithmetic is not written here: the kernel calls the scalar step
functions of :mod:`papercd.control._eso` (``td_step``, ``nfal``,
``eso*_correct``, ``eso*_zoh``, ``eso*_euler``, ``law1``, ``law2``), which
numba inlines and which the numpy classes call on arrays, so both backends
run the same IEEE operations in the same order (``tests/test_fast_eso.py``
compares them bit for bit). The variant flags are run-time values, so the
kernel compiles once for all of them.

It also records the observer (``simulate(..., observer=True)``): the
estimates the law used, the ESO's measurement and input, held between
samples, NaN before this run's first sample, exactly what the numpy engine
records from :meth:`~papercd.control._esocore._ESOCore.observer_record`.
A run without the observer passes a one-element dummy and never writes it.

Layout: states, coefficients as ``(rows, B)`` arrays, time outer and loops
inner, the delay lines in the simulators' own ``(size, B)`` layout (copied,
so the simulators are changed only when the run completes). This is simpler
than the blocked layout of :mod:`papercd.sim.fast`, whose reason (SIMD over
loops) matters less here: the ``fal`` corrections call ``pow`` per element.
``benchmarks/bench_fast.py`` times it beside the others.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._jit import inline as _inline
from .._jit import njit as _njit
from ..control._eso import (EULER, eso1_correct, eso1_euler, eso1_zoh, eso2_correct, eso2_euler, eso2_zoh, law1,
                            law2, nfal, td_step)
from ..control.base import measurement_ok
from .fast import _limit, _wrap

__all__ = ["run_eso"]

# rows of S (states)
(_X, _XP, _XM, _Z1, _Z2, _Z3, _V1, _V2, _U, _UC, _YL, _NC, _O1, _O2, _O3, _O4, _O5, _RC) = range(18)
_NS = 18
# rows of P (coefficients)
(_PHI, _CN, _CO, _PHIP, _CNP, _COP, _PHIM, _CNM, _COM, _B0, _L1, _L2, _L3, _K1, _K2, _K3, _B0TS, _B0TS2, _INVD,
 _INVDL, _R0, _D0, _H0, _DU, _LO, _HI, _YLO, _YHI) = range(28)
_NP = 28
# entries of the integer configuration
_C_ORDER, _C_DCODE, _C_TD, _C_SMITH, _C_NLE1, _C_NLE2, _C_NLE3, _C_NLL1, _C_NLL2, _C_FIRST, _C_OBS, _C_FRACP, \
    _C_FRACMP, _C_FRACMM, _C_HDIN, _C_HDOUT, _C_HNZ = range(17)
_NC_CFG = 17


@_inline
def _sig(s, k, j):
    # a (N, 1) signal is shared by every loop, a (N, B) one per loop
    return s[k, 0] if s.shape[1] == 1 else s[k, j]


@_njit
def _eso_kernel(n_run, m, phase0, cfg, am, ts, ts2, S, P, nP, ring, k0, nMP, ringMP, kMP0, nMM, ringMM, kMM0,
                r, d_in, d_out, nz, yf, uf, obs, B):  # pragma: no cover - compiled (tested against numpy)
    order, dcode, td, smith = cfg[_C_ORDER], cfg[_C_DCODE], cfg[_C_TD] == 1, cfg[_C_SMITH] == 1
    nle1, nle2, nle3 = cfg[_C_NLE1] == 1, cfg[_C_NLE2] == 1, cfg[_C_NLE3] == 1
    nll1, nll2 = cfg[_C_NLL1] == 1, cfg[_C_NLL2] == 1
    first_tick, rec_obs = cfg[_C_FIRST], cfg[_C_OBS] == 1
    frac_p, frac_mp, frac_mm = cfg[_C_FRACP] == 1, cfg[_C_FRACMP] == 1, cfg[_C_FRACMM] == 1
    h_din, h_dout, h_nz = cfg[_C_HDIN] == 1, cfg[_C_HDOUT] == 1, cfg[_C_HNZ] == 1
    ame1, ame2, ame3, aml1, aml2 = am[0], am[1], am[2], am[3], am[4]
    euler = dcode == EULER
    current = dcode == 0
    n_obs = order + 3
    size, sizeMP, sizeMM = ring.shape[0], ringMP.shape[0], ringMM.shape[0]
    ph = phase0 % m
    ticks = 0
    # ring positions of this step (plant) and of this sample (internal models), by increments
    kp, kmp, kmm = k0 % size, kMP0 % sizeMP, kMM0 % sizeMM
    for k in range(n_run):
        tick = ph == 0
        for j in range(B):
            # measure: y = x + d_out + noise (engine order; an absent signal adds nothing)
            y = S[_X, j]
            if h_dout:
                y = y + _sig(d_out, k, j)
            if h_nz:
                y = y + _sig(nz, k, j)
            yf[k * B + j] = y
            if tick:
                # Controller.step_array: hold an invalid y (counted), _control, _limit, _commit
                ok = measurement_ok(y, P[_YLO, j], P[_YHI, j])
                S[_NC, j] += 0.0 if ok else 1.0
                yc = y if ok else S[_YL, j]
                xpv, xmv = S[_XP, j], S[_XM, j]
                yfb = xpv + (yc - xmv) if smith else yc
                if k == first_tick:
                    # _ESOCore._start: the ESO at [y_fb, (0,) -b0 u0], the TD at (y_fb, 0)
                    last = -P[_B0, j] * S[_U, j]
                    S[_Z1, j] = yfb
                    if order == 1:
                        S[_Z2, j] = last
                    else:
                        S[_Z2, j] = 0.0
                        S[_Z3, j] = last
                    if td:
                        S[_V1, j] = yfb
                        S[_V2, j] = 0.0
                rc = _sig(r, k, j)
                if td:
                    v1, v2 = td_step(S[_V1, j], S[_V2, j], rc, P[_R0, j], P[_D0, j], P[_H0, j], ts)
                    S[_V1, j] = v1
                    S[_V2, j] = v2
                    ref1, ref2 = v1, v2
                else:
                    ref1, ref2 = rc, 0.0
                xp1, xp2, xp3 = S[_Z1, j], S[_Z2, j], S[_Z3, j]
                z1, z2, z3 = xp1, xp2, xp3
                e = yfb - xp1
                inv_d = P[_INVD, j]
                e1 = nfal(e, ame1, inv_d) if nle1 else e
                e2 = nfal(e, ame2, inv_d) if nle2 else e
                e3 = nfal(e, ame3, inv_d) if nle3 else e
                l1, l2, l3 = P[_L1, j], P[_L2, j], P[_L3, j]
                if order == 1:
                    if euler:
                        zh1, zh2 = xp1, xp2
                    else:
                        z1, z2 = eso1_correct(xp1, xp2, l1, l2, e1, e2)
                        zh1, zh2 = (z1, z2) if current else (xp1, xp2)
                    zh3 = 0.0
                    u_raw = law1(ref1, zh1, zh2, P[_K1, j], P[_K2, j], nll1, aml1, P[_INVDL, j])
                else:
                    if euler:
                        zh1, zh2, zh3 = xp1, xp2, xp3
                    else:
                        z1, z2, z3 = eso2_correct(xp1, xp2, xp3, l1, l2, l3, e1, e2, e3)
                        zh1, zh2, zh3 = (z1, z2, z3) if current else (xp1, xp2, xp3)
                    u_raw = law2(ref1, ref2, zh1, zh2, zh3, P[_K1, j], P[_K2, j], P[_K3, j], nll1, nll2, aml1,
                                 aml2, P[_INVDL, j])
                ub = _limit(u_raw, S[_U, j], P[_DU, j], P[_LO, j], P[_HI, j])
                # _commit: the internal models (PNLADRC), then the ESO prediction with the applied command
                if smith:
                    ringMP[kmp, j] = ub
                    q = _wrap(kmp - nMP[j], sizeMP)
                    x = P[_PHIP, j] * xpv + P[_CNP, j] * ringMP[q, j]
                    if frac_mp:
                        x = x + P[_COP, j] * ringMP[_wrap(q - 1, sizeMP), j]
                    S[_XP, j] = x
                    ringMM[kmm, j] = ub
                    q = _wrap(kmm - nMM[j], sizeMM)
                    x = P[_PHIM, j] * xmv + P[_CNM, j] * ringMM[q, j]
                    if frac_mm:
                        x = x + P[_COM, j] * ringMM[_wrap(q - 1, sizeMM), j]
                    S[_XM, j] = x
                ue = ub
                b0ts = P[_B0TS, j]
                if order == 1:
                    if euler:
                        n1, n2 = eso1_euler(xp1, xp2, ue, ts, b0ts, l1, l2, e1, e2)
                    else:
                        n1, n2 = eso1_zoh(z1, z2, ue, ts, b0ts)
                    n3 = 0.0
                elif euler:
                    n1, n2, n3 = eso2_euler(xp1, xp2, xp3, ue, ts, b0ts, l1, l2, l3, e1, e2, e3)
                else:
                    n1, n2, n3 = eso2_zoh(z1, z2, z3, ue, ts, ts2, b0ts, P[_B0TS2, j])
                S[_Z1, j] = n1
                S[_Z2, j] = n2
                S[_Z3, j] = n3
                # the fault check of Controller.step_array (its default sum: u_raw and the (B,) states in
                # state_names order); this kernel leaves the recovery to numpy (run_eso falls back)
                tot = u_raw + n1 + n2
                if order == 2:
                    tot = tot + n3
                if td:
                    tot = tot + S[_V1, j] + S[_V2, j]
                S[_RC, j] += 0.0 if tot - tot == 0.0 else 1.0
                S[_U, j] = ub
                S[_UC, j] = ub
                S[_YL, j] = yc
                S[_O1, j] = zh1
                S[_O2, j] = zh2
                S[_O3, j] = zh3
                S[_O4, j] = yfb
                S[_O5, j] = ue
            ub = S[_UC, j]
            uf[k * B + j] = ub
            if rec_obs:
                o = (k * B + j) * n_obs
                if order == 1:
                    obs[o] = S[_O1, j]
                    obs[o + 1] = S[_O2, j]
                    obs[o + 2] = S[_O4, j]
                    obs[o + 3] = S[_O5, j]
                else:
                    obs[o] = S[_O1, j]
                    obs[o + 1] = S[_O2, j]
                    obs[o + 2] = S[_O3, j]
                    obs[o + 3] = S[_O4, j]
                    obs[o + 4] = S[_O5, j]
            # plant: DiscreteFOPDT.advance at constant speed
            ui = ub + _sig(d_in, k, j) if h_din else ub
            ring[kp, j] = ui
            q = _wrap(kp - nP[j], size)
            x = P[_PHI, j] * S[_X, j] + P[_CN, j] * ring[q, j]
            if frac_p:
                x = x + P[_CO, j] * ring[_wrap(q - 1, size), j]
            S[_X, j] = x
        if tick:
            ticks += 1
            kmp = kmp + 1 if kmp + 1 < sizeMP else 0
            kmm = kmm + 1 if kmm + 1 < sizeMM else 0
        kp = kp + 1 if kp + 1 < size else 0
        ph = ph + 1 if ph + 1 < m else 0
    return ticks


def _col(v: Any, batch: int) -> np.ndarray:
    return np.broadcast_to(np.asarray(v, dtype=float).reshape(-1), (batch,))


def _model(st: Any, co: Any, batch: int) -> tuple:
    """An internal model's ``state()`` and ``coefficients`` as (x, phi, c_new, c_old, fractional, n, ring, k).

    A 1-slot dummy for ``None`` (no such model).
    """
    if st is None:
        z = np.zeros(1)
        return z, z, z, z, False, np.zeros(batch, dtype=np.int64), np.zeros((1, batch)), 0
    n = np.ascontiguousarray(np.broadcast_to(np.asarray(co["n"], dtype=np.int64), (batch,))).copy()
    return (st["x"], co["phi"], co["c_new"], co["c_old"], bool(co["fractional"]), n,
            np.array(st["buffer"], dtype=float, order="C"), int(st["k"]))


def run_eso(ctrl: Any, common: dict[str, Any]) -> int:
    """Run the loop compiled for a LADRC2 / NLADRC / PNLADRC (the runner :func:`papercd.sim.fast.register_kernel` takes).

    Parameters
    ----------
    ctrl : LADRC2 or NLADRC or PNLADRC
        The controller, reset or loaded with its state; its states are written
        back as the numpy class leaves them.
    common : dict
        The arrays :func:`papercd.sim.fast.run_prefix` prepares (plant, signals,
        records, limits, the held command; ``"obs"``: the observer record).

    Returns
    -------
    int
        The number of controller samples the run took, or ``-1`` when a loop faulted (its states
        turned non-finite): the kernel does not re-initialise a loop, so nothing is written
        back and the engine runs the loop on numpy, which recovers it (``Controller.step_array``).
    """
    from ..control.nladrc import PNLADRC

    b = common["batch"]
    n_run, m, phase0 = common["head"]
    smith = isinstance(ctrl, PNLADRC)
    st, co = common["state"], common["coef"]  # the controller's public state() and coefficients()
    first_tick = -1 if st["_started"] else (-phase0) % m
    pl = common["plant"]
    xP, phiP, cnP, coP, fracP, nMP, ringMP, kMP0 = _model(st.get("_sim_p"), co.get("_sim_p"), b)
    xM, phiM, cnM, coM, fracM, nMM, ringMM, kMM0 = _model(st.get("_sim_m"), co.get("_sim_m"), b)
    order = ctrl.order
    xp = tuple(st[f"_xp{i + 1}"] for i in range(order + 1))
    zero = np.zeros(1)
    l = co["l"] + (zero,) * (3 - len(co["l"]))
    kl = co["kl"] + (zero,) * (3 - len(co["kl"]))
    nan = np.full(1, np.nan)
    # the observer values held before this run's first sample: NaN (as the numpy engine's)
    srows = [(_X, pl["x"]), (_XP, xP), (_XM, xM), (_Z1, xp[0]), (_Z2, xp[1]), (_Z3, xp[2] if order == 2 else zero),
             (_V1, st["_v1"] if ctrl.td else zero), (_V2, st["_v2"] if ctrl.td else zero), (_U, st["_u_last"]),
             (_UC, common["u"]), (_YL, st["_y_last"]), (_NC, zero), (_O1, nan), (_O2, nan), (_O3, nan), (_O4, nan),
             (_O5, nan), (_RC, zero)]
    S = np.empty((_NS, b))
    for i, v in srows:
        S[i] = _col(v, b)
    prows = [(_PHI, pl["phi"]), (_CN, pl["c_new"]), (_CO, pl["c_old"]), (_PHIP, phiP), (_CNP, cnP), (_COP, coP),
             (_PHIM, phiM), (_CNM, cnM), (_COM, coM), (_B0, co["b0"]), (_L1, l[0]), (_L2, l[1]), (_L3, l[2]),
             (_K1, kl[0]), (_K2, kl[1]), (_K3, kl[2]), (_B0TS, co["b0ts"]), (_B0TS2, co["b0ts2"]),
             (_INVD, co["inv_d"]), (_INVDL, co["inv_dl"]), (_R0, co["r0"]), (_D0, co["d0"]), (_H0, co["h0"]),
             (_DU, co["du"]), (_LO, co["lo"]), (_HI, co["hi"]), (_YLO, co["y_min"]), (_YHI, co["y_max"])]
    P = np.empty((_NP, b))
    for i, v in prows:
        P[i] = _col(v, b)
    nl_e = ctrl._nl_eso + (False,) * (3 - len(ctrl._nl_eso))
    nl_l = ctrl._nl_law + (False,) * (2 - len(ctrl._nl_law))
    am_e = tuple(a - 1.0 for a in ctrl.alpha) + (0.0,) * (3 - len(ctrl.alpha))
    am_l = tuple(a - 1.0 for a in ctrl.alpha_law) + (0.0,) * (2 - len(ctrl.alpha_law))
    obs = common.get("obs")
    r, d_in, d_out, nz = common["signals"]
    cfg = np.array([order, ctrl._dcode, ctrl.td, smith, *nl_e, *nl_l, first_tick, obs is not None,
                    pl["fractional"], fracP, fracM, d_in.shape[0] > 1, d_out.shape[0] > 1, nz.shape[0] > 1],
                   dtype=np.int64)
    ring = np.array(pl["buffer"], dtype=float, order="C")
    ticks = _eso_kernel(n_run, m, phase0, cfg, np.array(am_e + am_l), float(ctrl.ts), float(co["ts2"]), S, P,
                        pl["n"], ring, pl["k"], nMP, ringMP, kMP0, nMM, ringMM, kMM0, r, d_in, d_out, nz,
                        *common["flat_rec"], np.empty(1) if obs is None else obs.reshape(-1), b)
    if np.any(S[_RC] != 0.0):
        return -1  # a faulted loop: numpy runs (and recovers) it; nothing above was written back
    # the state the numpy steps would leave, into the state dict run_prefix loads back
    pl["buffer"] = ring
    pl["x"] = S[_X].copy()
    common["u"] = S[_UC].copy()
    st["nan_count"] = st["nan_count"] + S[_NC].astype(np.int64)
    if ticks:
        for i, row in enumerate((_Z1, _Z2, _Z3)[:order + 1]):
            st[f"_xp{i + 1}"] = S[row].copy()
        if ctrl.td:
            st["_v1"], st["_v2"] = S[_V1].copy(), S[_V2].copy()
        st["_u_last"], st["_y_last"] = S[_U].copy(), S[_YL].copy()
        st["_started"] = True
        if smith:
            for name, x, ring_m, k_m in (("_sim_p", _XP, ringMP, kMP0), ("_sim_m", _XM, ringMM, kMM0)):
                st[name] = {"x": S[x].copy(), "buffer": ring_m, "k": k_m + ticks}
        # what the last sample computed, for observer_record() (a display, not state: not saved)
        ctrl._zhat = tuple(S[i].copy() for i in (_O1, _O2, _O3)[:order + 1])
        ctrl._yfb_last, ctrl._ue_last = S[_O4].copy(), S[_O5].copy()
    return ticks
