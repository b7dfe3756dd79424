"""PADRC (Smith predictor + LADRC) and the delayed-input ADRC.

Independent references: the delay-free LADRC loop (Smith property), and the
closed forms of both controllers with the exact dead time, derived by hand
from the continuous ESO (eqs. 4, 5, 7) and checked against the linear forms'
delay-port evaluation.
"""

from __future__ import annotations

import numpy as np
import pytest

import papercd as pc

K, T, L = 1.14, 2.43, 8.0
B0 = 2 * K / T


def ladrc_closed_forms(b0, wc, wo, s):
    """``C_r``, ``C_y`` of LADRC (``u = C_r r + C_y y``), evaluated at complex ``s``."""
    den = b0 * s * (s + wc + 2 * wo)
    return wc * (s + wo) ** 2 / den, -((2 * wc * wo + wo**2) * s + wc * wo**2) / den


# ----------------------------------------------------------------- PADRC
@pytest.mark.parametrize("ts", [0.01, 0.1])
def test_smith_property_perfect_model(ts):
    # With a perfect model the ESO sees the delay-free model output, so the loop is the
    # delay-free LADRC loop with the output shifted by the dead time (the Smith property).
    plant = pc.FOPDT(K, T, L)
    wc, wo = 0.5, 1.6
    n = int(round(L / ts))
    sp = pc.Step(2.0, 1.0)
    pad = pc.simulate(plant, pc.PADRC(B0, wc, wo, plant, ts), 60, ts, setpoint=sp)
    ref = pc.simulate(pc.FOPDT(K, T, 0.0), pc.LADRC(B0, wc, wo, ts), 60, ts, setpoint=sp)
    np.testing.assert_allclose(pad.u, ref.u, rtol=0, atol=1e-9)
    np.testing.assert_allclose(pad.y[n:], ref.y[:-n], rtol=0, atol=1e-9)
    np.testing.assert_allclose(pad.y[:n], 0.0, atol=1e-12)
    assert ref.y[-1] == pytest.approx(1.0, abs=1e-4)


def test_smith_property_batch_of_plants_with_different_delays():
    ts = 0.05
    plants = pc.FOPDT([1.0, 1.14, 1.5], [2.0, 2.43, 4.0], [1.0, 8.0, 3.0])
    pad = pc.simulate(plants, pc.PADRC(B0, 0.5, 1.6, plants, ts), 40, ts)
    for i in range(3):
        p = plants[i]
        n = int(round(float(p.delay[0]) / ts))
        ref = pc.simulate(pc.FOPDT(p.gain, p.time_constant, 0.0), pc.LADRC(B0, 0.5, 1.6, ts), 40, ts)
        np.testing.assert_allclose(pad.y[n:, i], ref.y[:-n], rtol=0, atol=1e-9)


def test_padrc_continuous_form_is_smith_predictor_around_ladrc():
    # u = C_r r + C_y (y + G_m (1 - e^{-l s}) u)  =>  u = (C_r r + C_y y) / (1 - C_y G_m (1 - e^{-l s}))
    wc, wo = 0.5, 1.6
    model = pc.FOPDT(K, T, L)
    w = np.logspace(-3, 1, 40)
    s = 1j * w
    cr_l, cy_l = ladrc_closed_forms(B0, wc, wo, s)
    gm = K / (T * s + 1)
    den = 1 - cy_l * gm * (1 - np.exp(-L * s))
    lf = pc.PADRC(B0, wc, wo, model, 0.01).linear_form()
    assert lf.delays == (L,)
    cr, cy = lf.frequency_response(w)
    np.testing.assert_allclose(cr, cr_l / den, rtol=1e-9)
    np.testing.assert_allclose(cy, cy_l / den, rtol=1e-9)


def test_padrc_no_offset_under_gain_error_and_load():
    model = pc.FOPDT(K, T, L)
    res = pc.simulate(model.scaled(gain=1.2), pc.PADRC(B0, 0.5, 1.6, model, 0.05), 200, 0.05,
                      disturbance=pc.Step(100, -0.3))
    assert not res.unstable
    assert abs(res.y[-1] - 1.0) < 1e-4
    assert res.y[2000:2600].min() < 0.9  # the load was felt


def test_padrc_anti_windup():
    # wc = 1: the first command wc / b0 = 1.07 exceeds u_max = 0.95 (the steady command is 0.877).
    plant = pc.FOPDT(K, T, L)

    class Windup(pc.PADRC):
        def _control(self, r, y):
            self._raw = super()._control(r, y)
            return self._raw

        def _commit(self, u):
            super()._commit(self._raw)  # observer AND internal model fed the unlimited command

    make = lambda cls: cls(B0, 1.0, 3.0, plant, 0.01, u_min=0.0, u_max=0.95)  # noqa: E731
    good = pc.simulate(plant, make(pc.PADRC), 100, 0.01)
    bad = pc.simulate(plant, make(Windup), 100, 0.01)
    assert np.any(good.u == 0.95)
    assert bad.y.max() - 1 > 0.03
    assert good.y.max() - 1 < 0.25 * (bad.y.max() - 1)
    assert abs(good.y[-1] - 1) < 1e-3


def test_internal_model_starts_at_u0_steady_state():
    # Process running at K u0 with the matched model: y_fb = y_p' + (y_p - y_m1) = K u0, nothing moves.
    plant = pc.FOPDT(K, T, L)
    res = pc.simulate(plant, pc.PADRC(B0, 0.5, 1.6, plant, 0.1, u0=0.4), 30, 0.1, setpoint=K * 0.4, u0=0.4)
    np.testing.assert_allclose(res.u, 0.4, atol=1e-12)


# ----------------------------------------------------------------- delayed-input ADRC
def test_delayed_input_zero_delay_is_ladrc():
    plant = pc.FOPDT(K, T, 1.0)
    a = pc.simulate(plant, pc.DelayedInputADRC(B0, 1.0, 3.0, 0.0, 0.01), 30, 0.01)
    b = pc.simulate(plant, pc.LADRC(B0, 1.0, 3.0, 0.01), 30, 0.01)
    np.testing.assert_array_equal(a.u, b.u)


def test_delayed_input_continuous_form_closed_form():
    # ESO driven by u(t - l): z1 = [(2 wo s + wo^2) y + b0 s e^{-ls} u] / (s + wo)^2,
    # z2 = wo^2 (s y - b0 e^{-ls} u) / (s + wo)^2, and b0 u = wc (r - z1) - z2 give
    # u = [wc (s + wo)^2 r - N(s) y] / (b0 [(s + wo)^2 + (wc s - wo^2) e^{-ls}]).
    wc, wo = 0.5, 1.5
    w = np.logspace(-3, 1, 40)
    s = 1j * w
    num_y = (2 * wc * wo + wo**2) * s + wc * wo**2
    den = B0 * ((s + wo) ** 2 + (wc * s - wo**2) * np.exp(-L * s))
    lf = pc.DelayedInputADRC(B0, wc, wo, L, 0.01).linear_form()
    assert lf.delays == (L,)
    cr, cy = lf.frequency_response(w)
    np.testing.assert_allclose(cr, wc * (s + wo) ** 2 / den, rtol=1e-9)
    np.testing.assert_allclose(cy, -num_y / den, rtol=1e-9)


def test_delayed_input_adrc_closed_loop():
    res = pc.simulate(pc.FOPDT(K, T, L), pc.DelayedInputADRC(B0, 0.5, 5.0, L, 0.01), 200, 0.01,
                      disturbance=pc.Step(100, -0.3))
    assert not res.unstable
    assert abs(res.y[-1] - 1.0) < 1e-3
    assert res.y[10000:13000].min() < 0.9


def test_delayed_input_uses_delayed_applied_command():
    ts, n = 0.1, 3
    c = pc.DelayedInputADRC(0.5, 1.0, 2.0, n * ts, ts, u_min=-1, u_max=1, u0=0.2)
    applied = []
    for k in range(10):
        applied.append(c.step(5.0 if k < 5 else -5.0, 0.1 * k))
        z1, z2 = c._z1[0], c._z2[0]
        u_del = applied[k - n] if k >= n else 0.2  # the line starts full of u0
        assert c._xp1[0] == pytest.approx(z1 + ts * z2 + 0.5 * ts * u_del, rel=1e-14, abs=1e-14)


def test_delayed_input_batched_delays():
    ts = 0.1
    d = np.array([0.5, 1.0, 2.0])
    plants = pc.FOPDT(K, T, d)
    batch = pc.simulate(plants, pc.DelayedInputADRC(B0, 0.5, 1.5, d, ts), 30, ts)
    for i in range(3):
        one = pc.simulate(plants[i], pc.DelayedInputADRC(B0, 0.5, 1.5, d[i], ts), 30, ts)
        np.testing.assert_allclose(batch.u[:, i], one.u, rtol=0, atol=1e-13)
