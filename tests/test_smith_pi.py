"""Tests of the filtered Smith predictor PI (papercd.control.smith_pi).

References: the Smith property (a perfect model turns the loop into the
delay-free PI loop shifted by the dead time), the delay-free loop computed
independently as a discrete LTI closed loop with python-control, closed-form
frequency responses of the predictor structure, final-value arguments for
zero offset, and a manual recursion of the discrete linear form.
"""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

import papercd as pc
from lft_reference import run_linear_form

K, T, L = 1.14, 2.43, 8.0
KP, KI = 1.0, 0.41  # a PI for the delay-free lag (Ti = T / 1: cancels the pole, kp K / T ~ 0.47 rad/s)


def _model(gain=K, tau=T, delay=L) -> pc.FOPDT:
    return pc.FOPDT(gain, tau, delay)


# ----------------------------------------------------------------- Smith property
def test_smith_property_perfect_model():
    ts = dt = 0.01
    n_delay = int(round(L / dt))
    smith = pc.simulate(_model(), pc.FilteredSmithPI(KP, KI, _model(), ts, tf=0.0), 40, dt)
    free = pc.simulate(_model(delay=0.0), pc.PI(KP, KI, ts), 40 - L, dt)
    # the PI sees G_m u exactly, so u is the delay-free loop's u and y is its y, 8 s late
    np.testing.assert_allclose(smith.u[: free.u.size], free.u, rtol=0, atol=1e-12)
    np.testing.assert_allclose(smith.y[n_delay:], free.y, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(smith.y[:n_delay], 0.0)

    # independent reference for the delay-free loop: discrete closed loop of ZOH lag and the PI
    phi = np.exp(-ts / T)
    g = ct.ss([[phi]], [[K * (1 - phi)]], [[1.0]], [[0.0]], ts)
    pi = ct.ss([[1.0]], [[KI * ts]], [[1.0]], [[KP]], ts)
    cl = ct.feedback(g * pi, 1)
    resp = ct.forced_response(cl, T=free.t, U=np.ones_like(free.t))
    np.testing.assert_allclose(free.y, np.asarray(resp.outputs).ravel(), atol=1e-10)


def test_filter_does_not_change_a_perfect_model_setpoint_response():
    a = pc.simulate(_model(), pc.FilteredSmithPI(KP, KI, _model(), 0.1, tf=0.0), 60, 0.1)
    b = pc.simulate(_model(), pc.FilteredSmithPI(KP, KI, _model(), 0.1, tf=8.0), 60, 0.1)
    np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-12)


@pytest.mark.parametrize("tf", [0.0, 4.0, 8.0])
def test_no_offset_with_model_error_and_load(tf):
    # +20 % gain, +30 % lag: the mismatch path has DC gain 1 and the PI integrates, so e -> 0.
    plant = _model().scaled(gain=1.2, time_constant=1.3)
    res = pc.simulate(plant, pc.FilteredSmithPI(KP, KI, _model(), 0.1, tf=tf), 240, 0.1,
                      disturbance=pc.Step(120, -0.5))
    assert not res.unstable
    assert abs(res.y[1199] - 1.0) < 1e-4  # before the load step
    assert abs(res.y[-1] - 1.0) < 1e-4  # after the load step


def test_filter_slows_load_rejection_by_its_lag():
    # Perfect model: the load appears in y - y_m1 and reaches the PI through F_r; a larger tf
    # lets the load act longer, so the peak deviation grows with tf.
    peaks = []
    for tf in (0.0, 4.0, 8.0):
        res = pc.simulate(_model(), pc.FilteredSmithPI(KP, KI, _model(), 0.1, tf=tf), 120, 0.1,
                          disturbance=pc.Step(40, -0.5))
        peaks.append(np.abs(res.y[400:] - 1.0).max())
    assert peaks[0] < peaks[1] < peaks[2]


# ----------------------------------------------------------------- equivalence with FuzzyPIDSmith
def test_frozen_fuzzy_pid_smith_equals_smith_pi():
    # sp = si = sd = 0 and kd = 0: the same PI on the same Smith signal, also with mismatch,
    # limits and a load step (anti-windup identical too).
    plant = _model().scaled(gain=1.2, delay=1.1)
    kw = dict(u_min=-0.2, u_max=1.6)
    a = pc.simulate(plant, pc.FuzzyPIDSmith(2.08, 0.55, 0.0, _model(), 0.01, sp=0, si=0, sd=0, **kw), 160, 0.01,
                    disturbance=pc.Step(80, -0.5))
    b = pc.simulate(plant, pc.FilteredSmithPI(2.08, 0.55, _model(), 0.01, tf=0.0, **kw), 160, 0.01,
                    disturbance=pc.Step(80, -0.5))
    assert np.any(a.u == 1.6)
    np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-12)


# ----------------------------------------------------------------- linear form


@pytest.mark.parametrize("tf", [0.0, 1.5])
def test_discrete_linear_form_is_the_step_recursion(tf):
    rng = np.random.default_rng(11)
    n = 150
    r, y = rng.normal(size=n), rng.normal(size=n)
    c = pc.FilteredSmithPI(1.3, 0.6, _model(delay=0.5), 0.1, tf=tf)
    u = np.array([c.step(r[k], y[k]) for k in range(n)])
    lf = c.linear_form()
    assert lf.delays == (0.5,)
    # the filter starts from the first mismatch y(0) - y_m1(0) = y(0): state x_f,prev = y(0)
    u_lf = run_linear_form(lf, r, y, x0=[0.0, 0.0, y[0]])
    np.testing.assert_allclose(u, u_lf, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("tf", [0.0, 3.0])
def test_continuous_linear_form_is_the_closed_form(tf):
    c = pc.FilteredSmithPI(KP, KI, _model(), 0.01, tf=tf)
    w = np.logspace(-2, 1, 25)
    s = 1j * w
    pi = KP + KI / s
    g = K / (T * s + 1)
    f = 1 / (tf * s + 1)
    # u = C (r - G u - F (y - G e^{-ls} u))  =>  u (1 + C G (1 - F e^{-ls})) = C r - C F y
    den = 1 + pi * g * (1 - f * np.exp(-s * L))
    cr, cy = c.linear_form().frequency_response(w)
    np.testing.assert_allclose(cr, pi / den, rtol=1e-10)
    np.testing.assert_allclose(cy, -pi * f / den, rtol=1e-10)
    lf = pc.FilteredSmithPI(KP, KI, _model(), 1e-3, tf=tf).linear_form()
    wl = np.logspace(-2, 0, 10)
    np.testing.assert_allclose(lf.frequency_response(wl, discrete=True)[1], lf.frequency_response(wl)[1],
                               rtol=1e-2)


# ----------------------------------------------------------------- practical features
def test_models_see_the_applied_command():
    c = pc.FilteredSmithPI(2.08, 0.55, _model(), 0.1, u_min=0.0, u_max=1.0)
    res = pc.simulate(_model(), c, 40, 0.1)
    assert np.any(res.u == 1.0)
    free, delayed = pc.FOPDT(K, T, 0.0).discretize(0.1), _model().discretize(0.1)
    for uk in res.u:
        free.advance(np.array([uk]))
        delayed.advance(np.array([uk]))
    np.testing.assert_array_equal(c._smith.free.x, free.x)
    np.testing.assert_array_equal(c._smith.delayed.x, delayed.x)


def test_state_round_trip_and_continuation():
    plant = _model().scaled(gain=1.1, delay=1.05)
    make = lambda: pc.FilteredSmithPI(KP, KI, _model(), 0.1, tf=3.0, u_min=-2, u_max=2)  # noqa: E731
    full = pc.simulate(plant, make(), 60, 0.1, disturbance=pc.Step(30, 0.3))
    first = pc.simulate(plant, make(), 30, 0.1, disturbance=pc.Step(30, 0.3))
    second = pc.simulate(plant, make(), 60, 0.1, disturbance=pc.Step(30, 0.3), t_start=30,
                         state=first.final_state)
    np.testing.assert_array_equal(second.u, full.u[300:])
    c = make()
    c.step(1.0, 0.0)
    st = c.state()
    ua = [c.step(1.0, 0.1 * k) for k in range(30)]
    c.load_state(st)
    assert [c.step(1.0, 0.1 * k) for k in range(30)] == ua


def test_bumpless_manual_to_auto_and_parameter_change():
    plant = _model(delay=0.5).discretize(0.1)
    c = pc.FilteredSmithPI(KP, KI, _model(delay=0.5), 0.1, tf=0.5)
    c.set_manual(0.3)
    us = []
    for k in range(360):
        if k == 300:
            c.set_auto()
        if k == 330:
            c.set_params(kp=2.0, tf=1.0)
        u = c.step(1.0, float(plant.output()[0]))
        us.append(u)
        plant.advance(np.array([u]))
    # integrator tracking: the switch adds one integration step ki ts e, not a kp e kick
    e = 1.0 - K * 0.3
    assert abs(us[300] - us[299]) <= KI * 0.1 * e * 1.01
    steady = np.abs(np.diff(us[320:330])).max()
    assert abs(us[330] - us[329]) <= 2 * steady + 1e-3
    assert float(c.tf[0]) == 1.0
    with pytest.raises(ValueError, match="tf"):
        c.set_params(tf=-1.0)
    assert float(c.tf[0]) == 1.0


def test_non_finite_measurement_and_batch():
    a, b = (pc.FilteredSmithPI(KP, KI, _model(delay=0.5), 0.1) for _ in range(2))
    assert [a.step(1.0, v) for v in (0.0, 0.2, np.nan, 0.4)] == [b.step(1.0, v) for v in (0.0, 0.2, 0.2, 0.4)]
    assert int(a.nan_count[0]) == 1
    plants = pc.FOPDT([1.0, 1.14, 1.3], [2.0, 2.43, 3.0], 1.0)
    models = pc.FOPDT([1.0, 1.14, 1.2], 2.43, [1.0, 1.0, 1.2])
    tf = np.array([0.0, 1.0, 2.0])
    batch = pc.simulate(plants, pc.FilteredSmithPI(KP, KI, models, 0.1, tf=tf), 30, 0.1)
    for i in range(3):
        one = pc.simulate(plants[i], pc.FilteredSmithPI(KP, KI, models[i], 0.1, tf=tf[i]), 30, 0.1)
        np.testing.assert_allclose(batch.u[:, i], one.u, rtol=0, atol=1e-12)


def test_default_filter_and_registry():
    from papercd.control.registry import CONTROLLERS, make_controller

    c = pc.FilteredSmithPI(KP, KI, _model(), 0.1)
    assert float(c.tf[0]) == L / 2
    assert CONTROLLERS["filtered_smith_pi"] is pc.FilteredSmithPI
    assert isinstance(make_controller("filtered_smith_pi", kp=1, ki=0.4, model=_model(), ts=0.1),
                      pc.FilteredSmithPI)


def _bad_delay(value):
    m = _model()
    m.delay = np.array([value])
    return m


BAD = [
    (lambda: pc.FilteredSmithPI(-1.0, 0.4, _model(), 0.1), ValueError, "kp"),
    (lambda: pc.FilteredSmithPI(1.0, -0.4, _model(), 0.1), ValueError, "ki"),
    (lambda: pc.FilteredSmithPI(1.0, 0.4, _model(), 0.1, tf=-1.0), ValueError, "tf"),
    # a fractional model delay (8.05 s at ts = 0.1) is exact now; a negative or non-finite one (a model
    # changed after FOPDT checked it) is refused with the parameter and its range
    (lambda: pc.FilteredSmithPI(1.0, 0.4, _bad_delay(-0.5), 0.1), ValueError, r"model\.delay=-0\.5 .*\[0, inf\)"),
    (lambda: pc.FilteredSmithPI(1.0, 0.4, _bad_delay(np.inf), 0.1), ValueError, r"model\.delay=inf .*\[0, inf\)"),
    (lambda: pc.FilteredSmithPI(1.0, 0.4, "plant", 0.1), TypeError, "model"),
    (lambda: pc.FilteredSmithPI(1.0, 0.4, _model(), 0.1, Tf=2.0), TypeError, "Tf"),
    (lambda: pc.FilteredSmithPI(1.0, 0.4, _model(), -0.1), ValueError, "ts"),
]


@pytest.mark.parametrize("make,exc,match", BAD)
def test_bad_parameters_name_the_parameter(make, exc, match):
    with pytest.raises(exc, match=match):
        make()


def test_subnormal_filter_time_constant_is_the_zero_limit():
    """tf = 5e-324 overflows ts/tf; the filter must act as tf = 0 without a warning (found by Hypothesis)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        a = pc.FilteredSmithPI(0.5, 0.2, _model(), 0.01, tf=5e-324)
        m = pc.MPADRC(0.9, 0.3, 1.0, _model(), 4.0, 5e-324, ts=0.01)
    b = pc.FilteredSmithPI(0.5, 0.2, _model(), 0.01, tf=0.0)
    ya = [a.step(1.0, 0.1 * k) for k in range(50)]
    yb = [b.step(1.0, 0.1 * k) for k in range(50)]
    assert ya == yb
    assert np.isfinite(m.step(1.0, 0.0))
