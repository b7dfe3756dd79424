"""M-PADRC: limit cases, steady state under model error, the dead-time cut of eq. (15), speed scheduling.

Parameters for the structural tests are a detuned, stable set found by
simulation (b0 = 2 K/T, wc = 0.3, wo = 3.2 wc = 0.96, pm = 6.58, T_f = 8 on the
paper's plant with a +20 % gain error; 300 s, settled), *not* the paper's
Table 1 (whose M-PADRC row is unstable on the nominal plant).

References, all independent of the controller code: LADRC and PADRC runs
(limits), the steady-state formula of the literal eq. (14) derived by hand
(docs/controllers.md), the closed forms of both readings with the exact dead time,
the analytic continuous step response of ``y_fb``, and the first-order Pade
model of eq. (15) from python-control.
"""

from __future__ import annotations

import control as ct
import numpy as np
import pytest
from scipy.integrate import trapezoid
from scipy.optimize import minimize_scalar

import papercd as pc

K, T, L = 1.14, 2.43, 8.0
B0 = 2 * K / T
WC, WO, PM, TF = 0.3, 0.96, 6.58, 8.0
MODEL = pc.FOPDT(K, T, L)


# ----------------------------------------------------------------- limit cases
@pytest.mark.parametrize("feedback", ["filtered", "weighted"])
@pytest.mark.parametrize("plant", [MODEL, MODEL.scaled(gain=1.2, delay=1.1)])
def test_pm_one_tf_zero_is_ladrc(feedback, plant):
    # pm = 1 makes W = 0 exactly and tf = 0 makes y_d = y_p - y_m1 exactly: y_fb = y_p.
    ts = 0.01
    kw = dict(disturbance=pc.Step(60, -0.2))
    m = pc.simulate(plant, pc.MPADRC(B0, WC, WO, MODEL, 1.0, 0.0, ts, feedback=feedback), 100, ts, **kw)
    ref = pc.simulate(plant, pc.LADRC(B0, WC, WO, ts), 100, ts, **kw)
    assert not ref.unstable
    np.testing.assert_allclose(m.u, ref.u, rtol=0, atol=1e-12)
    np.testing.assert_allclose(m.y, ref.y, rtol=0, atol=1e-12)


def test_large_pm_tf_zero_is_padrc():
    # For pm -> inf, W -> (pm - 1) / pm with a time constant l_m / (2 pm) far below ts, so
    # y_fb(MPADRC) - y_fb(PADRC) = -(y_p' - y_m1) / pm exactly (|y_p' - y_m1| <~ 1): the loops
    # differ by a linear response to an O(1/pm) perturbation, so the gap must scale like 1/pm.
    ts = 0.01
    plant = MODEL.scaled(gain=1.1)
    kw = dict(disturbance=pc.Step(40, -0.2))
    ref = pc.simulate(plant, pc.PADRC(B0, 0.5, 1.6, MODEL, ts), 60, ts, **kw)
    gaps = []
    for pm in (1e5, 1e6):
        m = pc.simulate(plant, pc.MPADRC(B0, 0.5, 1.6, MODEL, pm, 0.0, ts), 60, ts, **kw)
        gaps.append(max(np.abs(m.y - ref.y).max(), np.abs(m.u - ref.u).max()))
    assert gaps[1] < 1e-5
    assert 8 < gaps[0] / gaps[1] < 12


# ----------------------------------------------------------------- steady state under model error
def test_filtered_no_offset_under_gain_error():
    ts = 0.05
    plant = pc.FOPDT(1.368, T, L)  # +20 % gain, model 1.14
    for pm in (PM, 3.0):
        res = pc.simulate(plant, pc.MPADRC(B0, WC, WO, MODEL, pm, TF, ts), 300, ts)
        assert not res.unstable
        assert abs(res.y[-1] - 1.0) < 1e-6


@pytest.mark.parametrize("pm", [PM, 3.0])
def test_weighted_offset_formula(pm):
    # Literal eq. (14): y_fb = y_p + W (y_p' - y_p), W(0) = (pm - 1)/pm; the ESO drives y_fb -> r, so
    # y_ss = r K pm / (K + (pm - 1) K_m).
    ts = 0.05
    k_plant = 1.368
    res = pc.simulate(pc.FOPDT(k_plant, T, L), pc.MPADRC(B0, WC, WO, MODEL, pm, TF, ts, feedback="weighted"), 300,
                      ts)
    expected = k_plant * pm / (k_plant + (pm - 1) * K)
    assert res.y[-1] == pytest.approx(expected, rel=1e-3)
    assert expected > 1.1  # a real offset (+16.5 % at pm = 6.58)


# ----------------------------------------------------------------- closed forms
def _ladrc(s):
    den = B0 * s * (s + WC + 2 * WO)
    return WC * (s + WO) ** 2 / den, -((2 * WC * WO + WO**2) * s + WC * WO**2) / den


@pytest.mark.parametrize("tf", [TF, 0.0])
def test_filtered_continuous_form_closed_form(tf):
    # y_fb = F y + G u [e^{-ls} (1 - W - F) + W]  and  u = C_r r + C_y y_fb
    #   =>  u = (C_r r + C_y F y) / (1 - C_y G [e^{-ls} (1 - W - F) + W]).
    w = np.logspace(-3, 1, 40)
    s = 1j * w
    cr_l, cy_l = _ladrc(s)
    g = K / (T * s + 1)
    wf = (2 * PM - 2) / (L * s + 2 * PM)
    f = 1 / (tf * s + 1)
    den = 1 - cy_l * g * (np.exp(-L * s) * (1 - wf - f) + wf)
    lf = pc.MPADRC(B0, WC, WO, MODEL, PM, tf, 0.01).linear_form()
    assert lf.delays == (L,)
    cr, cy = lf.frequency_response(w)
    np.testing.assert_allclose(cr, cr_l / den, rtol=1e-9)
    np.testing.assert_allclose(cy, cy_l * f / den, rtol=1e-9)


def test_weighted_continuous_form_closed_form():
    # y_fb = (1 - W) y + W G u  =>  u = (C_r r + C_y (1 - W) y) / (1 - C_y W G); no delay port.
    w = np.logspace(-3, 1, 40)
    s = 1j * w
    cr_l, cy_l = _ladrc(s)
    g = K / (T * s + 1)
    wf = (2 * PM - 2) / (L * s + 2 * PM)
    lf = pc.MPADRC(B0, WC, WO, MODEL, PM, TF, 0.01, feedback="weighted").linear_form()
    assert lf.delays == ()
    cr, cy = lf.frequency_response(w)
    np.testing.assert_allclose(cr, cr_l / (1 - cy_l * wf * g), rtol=1e-9)
    np.testing.assert_allclose(cy, cy_l * (1 - wf) / (1 - cy_l * wf * g), rtol=1e-9)


# ----------------------------------------------------------------- eq. (15): the dead-time cut
PMS = [2.0, 4.0, 6.58]


def _analytic_yfb(t, pm):
    """Continuous step response of y_fb = G [e^{-ls} + W (1 - e^{-ls})] u (matched model)."""
    tau, g = L / (2 * pm), (pm - 1) / pm

    def wg(tt):  # step response of W G = g / ((tau s + 1)(T s + 1))
        tt = np.maximum(tt, 0.0)
        return K * g * (1 - (T * np.exp(-tt / T) - tau * np.exp(-tt / tau)) / (T - tau))

    def gs(tt):
        return K * (1 - np.exp(-np.maximum(tt, 0.0) / T))

    return wg(t) + gs(t - L) - wg(t - L)


@pytest.mark.parametrize("pm", PMS)
def test_feedback_signal_matches_continuous_signal_flow(pm):
    ts = 0.01
    c = pc.MPADRC(B0, WC, WO, MODEL, pm, TF, ts)
    t, y = c.feedback_signal_response(30.0)
    exact = _analytic_yfb(t, pm)
    # the current-form W is the step-invariant discretisation advanced by one sample: the
    # error is at most one sample of time shift, ts * max|y_fb'|
    bound = ts * np.max(np.abs(np.gradient(exact, t)))
    assert np.max(np.abs(y - exact)) < bound
    # with a matched model both readings feed the ESO the same signal (y_p = y_m1)
    _, y_w = pc.MPADRC(B0, WC, WO, MODEL, pm, TF, ts, feedback="weighted").feedback_signal_response(30.0)
    np.testing.assert_allclose(y_w, y, rtol=0, atol=1e-12)


@pytest.mark.parametrize("pm", PMS)
def test_dead_time_cut_to_lm_over_pm(pm):
    ts = 0.01
    c = pc.MPADRC(B0, WC, WO, MODEL, pm, TF, ts)
    np.testing.assert_allclose(c.effective_delay, L / pm)
    t, y = c.feedback_signal_response(80.0)

    # (1) Apparent dead time by the method of moments: for a response K (1 - ...) of a lag T and a
    # dead time theta, integral of (1 - y/K) = T + theta. The delay factor of y_fb,
    # D(s) = e^{-ls} + W (1 - e^{-ls}), has D'(0) = -l (1 - W(0)) = -l / pm, so theta = l/pm exactly,
    # with or without Pade. Tolerance: trapezoid rule at ts = 0.01 (O(ts^2)), tail beyond 80 s ~ 0.
    theta_m = trapezoid(1 - y / K, t) - T
    assert theta_m == pytest.approx(L / pm, abs=1e-4)

    # (2) The paper's eq. (15) prediction G_m (2 pm - l s) / (2 pm + l s), simulated by python-control,
    # has the same moment dead time ...
    pade = ct.tf([K], [T, 1]) * ct.tf([-L, 2 * pm], [L, 2 * pm])
    _, y_p = ct.step_response(pade, T=t)
    assert trapezoid(1 - y_p / K, t) - T == pytest.approx(theta_m, abs=2e-4)

    # (3) ... and a least-squares FOPDT fit (K, T known, dead time free) gives about l/pm: the real
    # response is not an FOPDT (W acts at once, the delayed model path at t = l), so the fitted dead
    # time is only near l/pm. Observed: 4.85 (pm 2), 1.89 (pm 4), 1.04 (pm 6.58) for l/pm = 4, 2, 1.22;
    # the 25 % tolerance was set after looking at these values.
    def fopdt(theta):
        return np.where(t > theta, K * (1 - np.exp(-np.maximum(t - theta, 0) / T)), 0.0)

    fit = minimize_scalar(lambda th: np.sum((y - fopdt(th)) ** 2), bounds=(0, L), method="bounded").x
    assert fit == pytest.approx(L / pm, rel=0.25)
    assert fit < 0.65 * L  # well below the process dead time in every case


def test_pade_prediction_improves_with_pm():
    # The gap between the real y_fb and the eq. (15) Pade prediction shrinks as pm grows.
    gaps = []
    for pm in PMS:
        t, y = pc.MPADRC(B0, WC, WO, MODEL, pm, TF, 0.01).feedback_signal_response(60.0)
        _, y_p = ct.step_response(ct.tf([K], [T, 1]) * ct.tf([-L, 2 * pm], [L, 2 * pm]), T=t)
        gaps.append(np.sqrt(np.mean((y - y_p) ** 2)))
    assert gaps[0] > gaps[1] > gaps[2]


# ----------------------------------------------------------------- speed scheduling
def test_speed_scheduled_flags_and_effective_delay():
    c = pc.MPADRC(B0, WC, WO, MODEL, PM, TF, 0.01, speed_scheduled=True)
    assert c.uses_speed is True
    assert pc.MPADRC(B0, WC, WO, MODEL, PM, TF, 0.01).uses_speed is False
    assert pc.MPADRC.uses_speed is False  # the class default is untouched
    c.set_speed(0.8)
    np.testing.assert_allclose(c.effective_delay, L / (PM * 0.8))
    with pytest.raises(ValueError, match="speed"):
        c.set_speed(0.0)
    with pytest.raises(ValueError, match="min_speed=0.5"):
        c.set_speed(0.4)  # below min_speed = 0.5: the delay line cannot hold the material
    slow = pc.MPADRC(B0, WC, WO, MODEL, PM, TF, 0.01, speed_scheduled=True, min_speed=0.3)
    slow.set_speed(0.4)
    slow.step(1.0, 0.0)


def _run_with_speed(ctrl, plant, v, ts):
    sim = plant.discretize(ts, speed=v, n_steps=v.size)
    xd, ys = [], []
    ctrl.reset()
    for k in range(v.size):
        y = sim.output()
        ctrl.set_speed(v[k])
        u = ctrl.step_array(1.0, y)
        xd.append(float(ctrl._xd[0]))
        ys.append(float(y[0]))
        sim.advance(u, v[k])
    return np.array(xd), np.array(ys)


def test_speed_scheduled_model_follows_transport():
    # Matched model on a machine whose speed drops 20 % at t = 20 s: the scheduled model's delay line
    # follows the material like the process, so the mismatch y_p - y_m1 stays exactly zero; a model
    # with the fixed nominal delay sees a mismatch after the speed change.
    ts = 0.05
    n = int(60 / ts) + 1
    v = np.where(np.arange(n) * ts < 20, 1.0, 0.8)
    xd_s, y_s = _run_with_speed(pc.MPADRC(B0, WC, WO, MODEL, PM, TF, ts, speed_scheduled=True), MODEL, v, ts)
    xd_f, y_f = _run_with_speed(pc.MPADRC(B0, WC, WO, MODEL, PM, TF, ts), MODEL, v, ts)
    assert np.max(np.abs(xd_s)) == 0.0
    assert np.max(np.abs(xd_f)) > 1e-3
    # the engine passes the speed to a scheduled controller each sample
    c = pc.MPADRC(B0, WC, WO, MODEL, PM, TF, ts, speed_scheduled=True)
    res = pc.simulate(MODEL, c, 60, ts, speed=v)
    np.testing.assert_allclose(res.y, y_s, rtol=0, atol=1e-12)
    assert float(np.ravel(c._speed)[0]) == 0.8


def test_speed_scheduled_at_constant_nominal_speed_equals_unscheduled():
    ts = 0.05
    a = pc.simulate(MODEL.scaled(gain=1.2), pc.MPADRC(B0, WC, WO, MODEL, PM, TF, ts, speed_scheduled=True), 60, ts)
    b = pc.simulate(MODEL.scaled(gain=1.2), pc.MPADRC(B0, WC, WO, MODEL, PM, TF, ts), 60, ts)
    np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-12)


def test_state_round_trip_speed_scheduled():
    ts = 0.05
    n = int(40 / ts) + 1
    v = np.where(np.arange(n) * ts < 10, 1.0, 0.9)
    full = pc.simulate(MODEL, pc.MPADRC(B0, WC, WO, MODEL, PM, TF, ts, speed_scheduled=True), 40, ts, speed=v)
    c = pc.MPADRC(B0, WC, WO, MODEL, PM, TF, ts, speed_scheduled=True)
    c.reset()
    sim = MODEL.discretize(ts, speed=v, n_steps=n)
    us = []
    for k in range(n):
        if k == 400:
            saved = c.state()
            c.reset()
            c.load_state(saved)
        c.set_speed(v[k])
        u = c.step_array(1.0, sim.output())
        us.append(float(u[0]))
        sim.advance(u, v[k])
    np.testing.assert_array_equal(np.array(us), full.u)


def test_feedback_signal_response_validation():
    c = pc.MPADRC(B0, WC, WO, MODEL, PM, TF, 0.1)
    with pytest.raises(ValueError, match="dt"):
        c.feedback_signal_response(10.0, dt=0.0)
    # a step the model delay is not a whole multiple of (8 s = 26.7 samples of 0.3 s) is exact now:
    # the signal starts at rest and settles at the model's gain
    t, yfb = c.feedback_signal_response(60.0, dt=0.3)
    assert t.size == 201 and yfb[0] == 0.0 and abs(yfb[-1] - float(MODEL.gain[0])) < 1e-6
    with pytest.raises(ValueError, match="t_end"):
        c.feedback_signal_response(10.05)
