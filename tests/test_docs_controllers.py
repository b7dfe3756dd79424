"""docs/controllers.md states the discrete equations every controller runs: check them against the code.

Each reference below is written from that page alone, one scalar loop per
controller (plain Python floats, no papercd code but the fuzzy centroid), and
must give the controller's commands sample by sample on a random setpoint and
measurement sequence with limits, a rate limit and sensor dropouts.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import papercd as pc
from papercd.control.fuzzy import infer

TS = 0.1
KM, TM, LM = 1.14, 2.43, 0.8  # model: 8 samples of dead time at TS
U_MIN, U_MAX, RATE, U0 = -1.5, 2.5, 4.0, 0.3
N = 480


def _signals(seed: int):
    rng = np.random.default_rng(seed)
    r = np.repeat(np.tile([6.0, -6.0], N // 120) + rng.uniform(-0.5, 0.5, N // 60), 60)  # drives both limits
    y = np.cumsum(rng.normal(0.0, 0.05, N)) + 0.5 * np.sin(0.05 * np.arange(N))
    y[rng.random(N) < 0.03] = np.nan  # dropouts: held at the last finite value
    return r, y


class _Shared:
    """The steps every controller shares (docs/controllers.md, 'What every controller shares')."""

    def __init__(self):
        self.u_prev = min(max(U0, U_MIN), U_MAX)
        self.y_last = 0.0

    def measurement(self, y: float) -> float:
        if math.isfinite(y):
            self.y_last = y
        return self.y_last

    def limit(self, u_raw: float) -> float:
        u = u_raw if math.isfinite(u_raw) else self.u_prev
        u = min(max(u, self.u_prev - RATE * TS), self.u_prev + RATE * TS)
        u = min(max(u, U_MIN), U_MAX)
        self.u_prev = u
        return u


class _Model:
    """x(k+1) = phi x(k) + K (1 - phi) u(k - n), x(0) = K u0, output x(k)."""

    def __init__(self, delay: float):
        self.n = round(delay / TS)
        self.phi = math.exp(-TS / TM)
        self.x = KM * U0
        self.past = [U0] * self.n  # u(k - n) ... u(k - 1)

    def advance(self, u: float) -> None:
        self.past.append(u)
        self.x = self.phi * self.x + KM * (1 - self.phi) * self.past.pop(0)


def _lag(tau: float) -> float:
    return math.exp(-TS / tau) if tau > 0 else 0.0


def reference_adrc(kind: str, r, y, b0=0.94, wc=0.6, wo=2.0, pm=4.0, tf=1.5):
    """LADRC and its variants: correction, law, prediction; y_fb and u_eso per kind."""
    sh = _Shared()
    beta = math.exp(-wo * TS)
    l1, l2 = 1 - beta**2, (1 - beta) ** 2 / TS
    free, delayed = _Model(0.0), _Model(LM)
    g_w = (pm - 1) / pm
    phi_w = math.exp(-2 * pm * TS / LM)
    phi_f = _lag(tf)
    xw = xd = None
    u_hist = [U0] * round(LM / TS)  # DelayedInputADRC: u(k - n) ... u(k - 1)
    xp1 = xp2 = None
    out = []
    for rk, yk in zip(r, y):
        yk = sh.measurement(yk)
        if kind == "LADRC" or kind == "DelayedInputADRC":
            yfb = yk
        elif kind == "PADRC":
            yfb = free.x + (yk - delayed.x)
        elif kind == "MPADRC-filtered":
            dw, dd = free.x - delayed.x, yk - delayed.x
            if xw is None:
                xw, xd = g_w * dw, dd
            xw = phi_w * xw + (1 - phi_w) * g_w * dw
            xd = phi_f * xd + (1 - phi_f) * dd
            yfb = delayed.x + xw + xd
        else:  # MPADRC-weighted
            dw = free.x - yk
            if xw is None:
                xw = g_w * dw
            xw = phi_w * xw + (1 - phi_w) * g_w * dw
            yfb = yk + xw
        if xp1 is None:
            xp1, xp2 = yfb, -b0 * sh.u_prev
        e = yfb - xp1
        z1, z2 = xp1 + l1 * e, xp2 + l2 * e
        u = sh.limit((wc * (rk - z1) - z2) / b0)
        if kind == "DelayedInputADRC":
            u_hist.append(u)
            u_eso = u_hist.pop(0)
        else:
            u_eso = u
        free.advance(u)
        delayed.advance(u)
        xp1, xp2 = z1 + TS * z2 + b0 * TS * u_eso, z2
        out.append(u)
    return np.array(out)


def _nfal(e: float, alpha: float, delta: float) -> float:
    """docs/controllers.md, "NLADRC": nfal(e) = e max(|e| / delta, 1)^(alpha - 1)."""
    return e * max(abs(e) / delta, 1.0) ** (alpha - 1.0) if alpha != 1.0 else e


def _fhan(x1: float, x2: float, r: float, h: float) -> float:
    d = r * h * h
    a0 = h * x2
    yy = x1 + a0
    a = a0 + yy if abs(yy) <= d else a0 + math.copysign(1.0, yy) * (math.sqrt(d * (d + 8 * abs(yy))) - d) / 2
    return -r * a / d if abs(a) <= d else -r * math.copysign(1.0, a)


def reference_eso(r, y, order=2, disc="current", b0=0.5, wc=0.6, wo=2.0, alpha=None, alpha_law=None,
                  delta=0.3, td=False, r0=1.0, h0=TS, smith=False):
    """LADRC2 / NLADRC / PNLADRC: the order-n ESO in one of the three discretisations, the TD, the law."""
    sh = _Shared()
    n = order + 1
    alpha = alpha or (1.0,) * n
    alpha_law = alpha_law or (1.0,) * order
    beta = math.exp(-wo * TS)
    if disc == "euler":
        gains = [TS * g for g in ((2 * wo, wo**2) if order == 1 else (3 * wo, 3 * wo**2, wo**3))]
    elif order == 1:
        gains = [1 - beta**2, (1 - beta) ** 2 / TS]
    else:
        gains = [1 - beta**3, 3 * (1 - beta) ** 2 * (1 + beta) / (2 * TS), (1 - beta) ** 3 / TS**2]
    free, delayed = _Model(0.0), _Model(LM)
    xp = None
    v1 = v2 = None
    out = []
    for rk, yk in zip(r, y):
        yk = sh.measurement(yk)
        yfb = free.x + (yk - delayed.x) if smith else yk
        if xp is None:
            xp = [yfb, -b0 * sh.u_prev] if order == 1 else [yfb, 0.0, -b0 * sh.u_prev]
            v1, v2 = yfb, 0.0
        if td:
            fh = _fhan(v1 - rk, v2, r0, h0)
            v1, v2 = v1 + TS * v2, v2 + TS * fh
            ref1, ref2 = v1, v2
        else:
            ref1, ref2 = rk, 0.0
        e = yfb - xp[0]
        big_e = [_nfal(e, a, delta) for a in alpha]
        z = [xp[i] + gains[i] * big_e[i] for i in range(n)]
        zh = z if disc == "current" else xp
        if order == 1:
            u = sh.limit(wc / b0 * _nfal(ref1 - zh[0], alpha_law[0], delta) - zh[1] / b0)
        else:
            u = sh.limit(wc**2 / b0 * _nfal(ref1 - zh[0], alpha_law[0], delta)
                         + 2 * wc / b0 * _nfal(ref2 - zh[1], alpha_law[1], delta) - zh[2] / b0)
        free.advance(u)
        delayed.advance(u)
        if disc == "euler":
            if order == 1:
                xp = [xp[0] + gains[0] * big_e[0] + TS * xp[1] + b0 * TS * u, xp[1] + gains[1] * big_e[1]]
            else:
                xp = [xp[0] + gains[0] * big_e[0] + TS * xp[1], xp[1] + gains[1] * big_e[1] + TS * xp[2] + b0 * TS * u,
                      xp[2] + gains[2] * big_e[2]]
        elif order == 1:
            xp = [z[0] + TS * z[1] + b0 * TS * u, z[1]]
        else:
            xp = [z[0] + TS * z[1] + TS**2 / 2 * z[2] + b0 * TS**2 / 2 * u, z[1] + TS * z[2] + b0 * TS * u, z[2]]
        out.append(u)
    return np.array(out)


def reference_pi(r, y, kp=0.8, ki=0.4, smith_tf=None):
    """PI with tracking anti-windup; with ``smith_tf`` on the filtered Smith prediction."""
    sh = _Shared()
    integral = sh.u_prev
    free, delayed = _Model(0.0), _Model(LM)
    xf = None
    out = []
    for rk, yk in zip(r, y):
        yk = sh.measurement(yk)
        if smith_tf is not None:
            m = yk - delayed.x
            phi = _lag(smith_tf)
            xf = m if xf is None else phi * xf + (1 - phi) * m
            yk = free.x + xf
        e = rk - yk
        u = sh.limit(kp * e + integral)
        integral = u - kp * e + ki * TS * e
        free.advance(u)
        delayed.advance(u)
        out.append(u)
    return np.array(out)


def reference_fuzzy(r, y, kp=1.0, ki=0.41, kd=0.2):
    """FuzzyPID-FSmith with the documented default scaling factors and the exact centroid."""
    sh = _Shared()
    ke = 3.0
    kec = ke * TM / (KM * kp)
    sp, si, sd = 0.1 * kp, 0.1 * ki, 0.1 * kd
    tdf = TM / 10
    a = math.exp(-TS / tdf)
    integral = sh.u_prev
    free, delayed = _Model(0.0), _Model(LM)
    e_prev, d = None, 0.0
    out = []
    for rk, yk in zip(r, y):
        yk = sh.measurement(yk)
        e = rk - (free.x + (yk - delayed.x))
        d = a * d + (1 - a) * (e - (e if e_prev is None else e_prev)) / TS
        dkp, dki, dkd = (float(v) for v in infer(ke * e, kec * d))
        gp, gi, gd = max(0.0, kp + sp * dkp), max(0.0, ki + si * dki), max(0.0, kd + sd * dkd)
        u = sh.limit(gp * e + integral + gd * d)
        integral = u - gp * e - gd * d + gi * TS * e
        free.advance(u)
        delayed.advance(u)
        e_prev = e
        out.append(u)
    return np.array(out)


LIMITS = dict(u_min=U_MIN, u_max=U_MAX, rate_limit=RATE, u0=U0)
MODEL = pc.FOPDT(KM, TM, LM)
CASES = {
    "LADRC": (lambda: pc.LADRC(0.94, 0.6, 2.0, TS, **LIMITS), lambda r, y: reference_adrc("LADRC", r, y)),
    "DelayedInputADRC": (lambda: pc.DelayedInputADRC(0.94, 0.6, 2.0, LM, TS, **LIMITS),
                         lambda r, y: reference_adrc("DelayedInputADRC", r, y)),
    "PADRC": (lambda: pc.PADRC(0.94, 0.6, 2.0, MODEL, TS, **LIMITS), lambda r, y: reference_adrc("PADRC", r, y)),
    "MPADRC-filtered": (lambda: pc.MPADRC(0.94, 0.6, 2.0, MODEL, 4.0, 1.5, TS, **LIMITS),
                        lambda r, y: reference_adrc("MPADRC-filtered", r, y)),
    "MPADRC-weighted": (lambda: pc.MPADRC(0.94, 0.6, 2.0, MODEL, 4.0, 1.5, TS, feedback="weighted", **LIMITS),
                        lambda r, y: reference_adrc("MPADRC-weighted", r, y)),
    "LADRC2": (lambda: pc.LADRC2(0.5, 0.6, 2.0, TS, **LIMITS), lambda r, y: reference_eso(r, y)),
    "LADRC2-predictive": (lambda: pc.LADRC2(0.5, 0.6, 2.0, TS, discretization="predictive", **LIMITS),
                          lambda r, y: reference_eso(r, y, disc="predictive")),
    "LADRC2-euler": (lambda: pc.LADRC2(0.5, 0.6, 2.0, TS, discretization="euler", **LIMITS),
                     lambda r, y: reference_eso(r, y, disc="euler")),
    "NLADRC": (lambda: pc.NLADRC(0.94, 0.6, 2.0, TS, delta=0.3, **LIMITS),
               lambda r, y: reference_eso(r, y, order=1, disc="euler", b0=0.94, alpha=(1.0, 0.5),
                                          alpha_law=(0.5,))),
    "NLADRC-td-current": (lambda: pc.NLADRC(0.94, 0.6, 2.0, TS, delta=0.3, td=True, r0=100.0,
                                            discretization="current", **LIMITS),
                          lambda r, y: reference_eso(r, y, order=1, disc="current", b0=0.94, alpha=(1.0, 0.5),
                                                     alpha_law=(0.5,), td=True, r0=100.0)),
    "NLADRC2-td": (lambda: pc.NLADRC(0.5, 0.6, 2.0, TS, order=2, delta=0.3, td=True, r0=1.0, **LIMITS),
                   lambda r, y: reference_eso(r, y, disc="euler", alpha=(1.0, 0.5, 0.25), alpha_law=(0.75, 1.5),
                                              td=True)),
    "PNLADRC": (lambda: pc.PNLADRC(0.94, 0.6, 2.0, MODEL, TS, delta=0.3, discretization="predictive", **LIMITS),
                lambda r, y: reference_eso(r, y, order=1, disc="predictive", b0=0.94, alpha=(1.0, 0.5),
                                           alpha_law=(0.5,), smith=True)),
    "PI": (lambda: pc.PI(0.8, 0.4, TS, **LIMITS), reference_pi),
    "FilteredSmithPI": (lambda: pc.FilteredSmithPI(0.8, 0.4, MODEL, TS, 1.2, **LIMITS),
                        lambda r, y: reference_pi(r, y, smith_tf=1.2)),
    "FuzzyPIDSmith": (lambda: pc.FuzzyPIDSmith(1.0, 0.41, 0.2, MODEL, TS, fuzzy="exact", backend="numpy", **LIMITS),
                      reference_fuzzy),
}


@pytest.mark.parametrize("name", list(CASES))
def test_documented_equations_are_what_the_controller_runs(name):
    make, reference = CASES[name]
    r, y = _signals(seed=sorted(CASES).index(name))
    ctrl = make()
    u = np.array([ctrl.step(rk, yk) for rk, yk in zip(r, y)])
    expected = reference(r, y)
    # the run exercises what the page describes: both range limits and the rate limit bind somewhere
    assert np.any(u == U_MIN) and np.any(u == U_MAX)
    assert np.any(np.isclose(np.abs(np.diff(u)), RATE * TS, rtol=1e-12))
    np.testing.assert_allclose(u, expected, rtol=1e-9, atol=1e-12)


def test_documented_fuzzy_scaling_defaults_for_table1():
    # the Table 1 column of the scaling-factor table in docs/controllers.md
    c = pc.FuzzyPIDSmith(2.08, 0.55, 0.0, pc.FOPDT(1.14, 2.43, 8.0), 0.01)
    got = {k: float(getattr(c, k)[0]) for k in ("ke", "kec", "sp", "si", "sd", "tdf")}
    assert got == pytest.approx({"ke": 3.0, "kec": 3.074, "sp": 0.208, "si": 0.055, "sd": 0.1264, "tdf": 0.243},
                                abs=5e-4)
