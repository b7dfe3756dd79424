"""LADRC: the discrete current-observer form against independent continuous references.

References are computed here, independently of the controller code:
* the closed forms ``C_fb(s) = [(2 wc wo + wo^2) s + wc wo^2] / [b0 s (s + wc + 2 wo)]``
  (the paper's eq. 22) and ``C_r(s) = wc (s + wo)^2 / [b0 s (s + wc + 2 wo)]``
  (from eqs. 4, 5, 7: ``z1 = [(2 wo s + wo^2) y + b0 s u] / (s + wo)^2``,
  ``z2 = wo^2 (s y - b0 u) / (s + wo)^2``), built with ``control.tf``;
* the continuous closed loop with a delay-free plant, from python-control.
"""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

import papercd as pc

K, T = 1.14, 2.43


def closed_forms(b0, wc, wo):
    s = ct.tf("s")
    c_fb = ((2 * wc * wo + wo**2) * s + wc * wo**2) / (b0 * s * (s + wc + 2 * wo))
    c_r = wc * (s + wo) ** 2 / (b0 * s * (s + wc + 2 * wo))
    return c_fb, c_r


@pytest.mark.parametrize("b0,wc,wo", [(2 * K / T, 1.96, 3.2 * 1.96), (0.94, 0.3, 1.0), (5.0, 2.0, 20.0)])
def test_continuous_linear_form_equals_closed_form(b0, wc, wo):
    c_fb, c_r = closed_forms(b0, wc, wo)
    w = np.logspace(-3, 2, 60)
    cr, cy = pc.LADRC(b0, wc, wo, 0.01).linear_form().frequency_response(w)
    np.testing.assert_allclose(-cy, c_fb(1j * w), rtol=1e-9)
    np.testing.assert_allclose(cr, c_r(1j * w), rtol=1e-9)


@pytest.mark.parametrize("b0,wc,wo", [(2 * K / T, 1.96, 3.2 * 1.96), (0.94, 0.3, 1.0), (5.0, 2.0, 20.0)])
def test_discrete_frequency_response_matches_closed_form(b0, wc, wo):
    # ts = 1e-3: the current observer and ZOH law differ from the continuous form by O(w ts).
    ts = 1e-3
    c_fb, c_r = closed_forms(b0, wc, wo)
    w = np.logspace(-3, np.log10(wo), 50)
    cr, cy = pc.LADRC(b0, wc, wo, ts).linear_form().frequency_response(w, discrete=True)
    np.testing.assert_allclose(-cy, c_fb(1j * w), rtol=1e-2)
    np.testing.assert_allclose(cr, c_r(1j * w), rtol=1e-2)
    # and the error really is a discretisation error: it shrinks with ts
    cr10, cy10 = pc.LADRC(b0, wc, wo, 10 * ts).linear_form().frequency_response(w, discrete=True)
    err1 = np.max(np.abs(-cy / c_fb(1j * w) - 1))
    err10 = np.max(np.abs(-cy10 / c_fb(1j * w) - 1))
    assert err1 < err10 / 5


def test_closed_loop_matches_continuous_reference_first_order():
    # LADRC on a delay-free FOPDT: the sampled loop converges to the continuous closed loop
    # P C_r / (1 - P C_y) at first order in ts (ZOH and the sampled observer).
    b0, wc, wo = 2 * K / T, 1.0, 4.0
    c_fb, c_r = closed_forms(b0, wc, wo)
    p = ct.tf([K], [T, 1])
    g_y = ct.minreal(p * c_r / (1 + p * c_fb), verbose=False)
    g_u = ct.minreal(c_r / (1 + p * c_fb), verbose=False)
    errs = []
    for ts in (1e-2, 1e-3):
        res = pc.simulate(pc.FOPDT(K, T, 0.0), pc.LADRC(b0, wc, wo, ts), 10, ts)
        _, y_ref = ct.step_response(g_y, T=res.t)
        _, u_ref = ct.step_response(g_u, T=res.t)
        errs.append((np.max(np.abs(res.y - y_ref)), np.max(np.abs(res.u - u_ref))))
    (ey2, eu2), (ey3, eu3) = errs
    assert ey3 < 1e-3 and eu3 < 1e-3 * 1.2  # |u| peaks near 1.2
    assert 5 < ey2 / ey3 < 20 and 5 < eu2 / eu3 < 20  # first-order convergence


def test_first_sample_and_takeover_without_kick():
    c = pc.LADRC(0.94, 0.3, 1.0, 0.01)
    assert c.step(1.0, 0.0) == pytest.approx(0.3 / 0.94, rel=1e-14)  # wc (r - y) / b0
    # Switched on at a process running at its steady state K u0 with r = y: nothing moves.
    plant = pc.FOPDT(K, T, 1.0)
    res = pc.simulate(plant, pc.LADRC(0.94, 0.3, 1.0, 0.01, u0=0.5), 20, 0.01, setpoint=K * 0.5, u0=0.5)
    np.testing.assert_allclose(res.u, 0.5, atol=1e-12)


def test_rejects_input_disturbance_without_offset():
    res = pc.simulate(pc.FOPDT(K, T, 1.0), pc.LADRC(2 * K / T, 0.8, 2.4, 0.01), 60, 0.01,
                      disturbance=pc.Step(20, -0.3))
    assert abs(res.y[-1] - 1.0) < 1e-4
    assert res.y[2000:3000].min() < 0.95  # the disturbance was felt


def _windup(cls):
    class Windup(cls):
        """Deliberately wrong: the observer is fed the raw, unlimited command."""

        def _control(self, r, y):
            self._raw = super()._control(r, y)
            return self._raw

        def _commit(self, u):
            super()._commit(self._raw)

    return Windup


def test_anti_windup_recovery():
    # u_max = 1.0 barely above the steady command 1/K = 0.877: long saturation on a setpoint step.
    plant = pc.FOPDT(K, T, 1.0)
    make = lambda cls: cls(2 * K / T, 1.0, 3.0, 0.01, u_min=0.0, u_max=1.0)  # noqa: E731
    good = pc.simulate(plant, make(pc.LADRC), 60, 0.01)
    bad = pc.simulate(plant, make(_windup(pc.LADRC)), 60, 0.01)
    assert np.any(good.u == 1.0)
    over_good, over_bad = good.y.max() - 1, bad.y.max() - 1
    assert over_bad > 0.05  # the windup-prone variant overshoots ...
    assert over_good < 0.25 * over_bad  # ... far more than the real one
    assert abs(good.y[-1] - 1) < 1e-3


def test_observer_prediction_uses_applied_command():
    c = pc.LADRC(0.94, 2.0, 5.0, 0.1, u_min=-0.2, u_max=0.2, rate_limit=1.0)
    c.step(0.0, 0.0)
    u = c.step(5.0, 0.0)  # raw command ~ 10, rate-limited to 0.1
    assert u == pytest.approx(0.1)
    z1, z2 = c._z1[0], c._z2[0]
    assert c._xp1[0] == pytest.approx(z1 + 0.1 * z2 + 0.94 * 0.1 * u, rel=1e-14)
    assert c._xp2[0] == z2


def test_batch_of_tunings():
    wc = np.array([0.5, 1.0, 2.0])
    res = pc.simulate(pc.FOPDT(K, T, 0.0), pc.LADRC(2 * K / T, wc, 4 * wc, 0.01), 10, 0.01)
    for i, w in enumerate(wc):
        one = pc.simulate(pc.FOPDT(K, T, 0.0), pc.LADRC(2 * K / T, w, 4 * w, 0.01), 10, 0.01)
        np.testing.assert_allclose(res.u[:, i], one.u, rtol=0, atol=1e-13)
    # a faster bandwidth reaches 63 % sooner (eq. 6: y' ~ wc (r - y))
    t63 = [res.t[np.argmax(res.y[:, i] >= 0.632)] for i in range(3)]
    assert t63[0] > t63[1] > t63[2]
