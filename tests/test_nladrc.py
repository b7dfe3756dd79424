"""Han's nonlinear ADRC: its limits against the linear ADRC, fal and fhan against their definitions.

* every exponent 1 (``fal`` linear) gives the linear ADRC of the same order and
  discretisation *to the bit*, and so does a ``delta`` larger than any error;
* ``fal`` against Han's piecewise definition written out here, and Han's gains
  ``beta_0i`` against the bandwidth gains they are derived from;
* the ``fhan`` tracking differentiator brings its output to a step without
  overshoot (beyond ``r0 h0^2``, the discrete arrival), with its rate's slope
  bounded by ``r0`` and in the time a time-optimal double integrator needs,
  ``2 sqrt(A / r0)``;
* the Smith-predictor variant with a perfect model is the delay-free loop,
  delayed, to the bit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import papercd as pc
from papercd.control._eso import fal, fhan, nfal, td_step
from papercd.control.registry import make_controller

K, T, L = 1.14, 2.43, 8.0
TS = 0.1


def _signals(seed=3, n=400):
    rng = np.random.default_rng(seed)
    r = np.repeat(rng.uniform(-2, 2, n // 40), 40)
    y = np.cumsum(rng.normal(0, 0.2, n))
    y[rng.random(n) < 0.03] = np.nan
    return r, y


def _commands(ctrl, r, y):
    return np.array([ctrl.step(a, b) for a, b in zip(r, y)])


LIM = dict(u_min=-2.0, u_max=0.9, rate_limit=5.0, u0=0.2)


@pytest.mark.parametrize("disc", ["current", "predictive", "euler"])
def test_linear_exponents_give_ladrc2_to_the_bit(disc):
    r, y = _signals()
    lin = pc.LADRC2(0.5, 0.4, 1.3, TS, discretization=disc, **LIM)
    han = pc.NLADRC(0.5, 0.4, 1.3, TS, order=2, alpha=(1, 1, 1), alpha_law=(1, 1), discretization=disc, **LIM)
    ua, ub = _commands(lin, r, y), _commands(han, r, y)
    np.testing.assert_array_equal(ua, ub)
    assert np.any(ua == 0.9) and np.any(ua == -2.0)  # the limits were active
    # and a delta larger than every error: inside fal's linear zone throughout
    wide = pc.NLADRC(0.5, 0.4, 1.3, TS, order=2, delta=1e12, discretization=disc, **LIM)
    np.testing.assert_array_equal(ua, _commands(wide, r, y))


def test_linear_exponents_give_first_order_ladrc_to_the_bit():
    r, y = _signals(4)
    lin = pc.LADRC(0.94, 0.4, 1.3, TS, **LIM)
    han = pc.NLADRC(0.94, 0.4, 1.3, TS, alpha=(1, 1), alpha_law=(1,), discretization="current", **LIM)
    np.testing.assert_array_equal(_commands(lin, r, y), _commands(han, r, y))
    # in a closed loop with the paper's plant and a load, too
    a = pc.simulate(pc.FOPDT(K, T, L), pc.LADRC(0.94, 0.3, 1.0, TS), 60, TS, disturbance=pc.Step(30, -0.5))
    b = pc.simulate(pc.FOPDT(K, T, L), pc.NLADRC(0.94, 0.3, 1.0, TS, alpha=1.0, alpha_law=1.0,
                                                 discretization="current"), 60, TS, disturbance=pc.Step(30, -0.5))
    np.testing.assert_array_equal(a.u, b.u)


def _fal_reference(e, alpha, delta):
    # Han 2009: fal(e, alpha, delta) = e / delta^(1 - alpha) for |e| <= delta, |e|^alpha sign(e) otherwise
    if abs(e) <= delta:
        return e / delta ** (1 - alpha)
    return abs(e) ** alpha * math.copysign(1.0, e)


def test_fal_matches_hans_definition():
    es = np.concatenate([np.linspace(-3, 3, 121), [1e-9, -1e-9, 0.1, -0.1, 0.1 + 1e-12]])
    for alpha, delta in ((0.5, 0.1), (0.25, 0.01), (0.75, 1.0), (1.5, 0.2), (1.0, 0.3)):
        ref = np.array([_fal_reference(e, alpha, delta) for e in es])
        np.testing.assert_allclose(fal(es, alpha, delta), ref, rtol=1e-14, atol=1e-300)
        # odd, continuous at the zone boundary, and the normalised form is e itself inside the zone
        np.testing.assert_array_equal(fal(-es, alpha, delta), -fal(es, alpha, delta))
        assert float(fal(delta * (1 + 1e-12), alpha, delta)) == pytest.approx(float(fal(delta, alpha, delta)),
                                                                              rel=1e-9)
        inside = es[np.abs(es) <= delta]
        np.testing.assert_array_equal(nfal(inside, alpha - 1, 1 / delta), inside)


def test_han_gains_are_the_bandwidth_gains_in_the_linear_zone():
    c = pc.NLADRC(0.94, 0.4, 1.3, TS, order=2, delta=0.05, alpha_law=(0.7, 1.2), delta_law=0.2)
    wo, wc = 1.3, 0.4
    lin = (3 * wo, 3 * wo**2, wo**3)
    for beta, g, a in zip(c.beta_eso, lin, c.alpha):
        assert beta == pytest.approx(g * 0.05 ** (1 - a), rel=1e-14)
        # Han's correction beta fal(e) is the bandwidth gain times the normalised fal, everywhere
        e = np.linspace(-1, 1, 41)
        np.testing.assert_allclose(beta * fal(e, a, 0.05), g * nfal(e, a - 1, 1 / 0.05), rtol=1e-13, atol=1e-15)
    assert c.alpha == (1.0, 0.5, 0.25)  # Han's defaults
    for beta, g, a in zip(c.beta_law, (wc**2, 2 * wc), (0.7, 1.2)):
        assert beta == pytest.approx(g * 0.2 ** (1 - a), rel=1e-14)


def test_large_errors_get_a_smaller_gain():
    # "small error, large gain; large error, small gain": the effective gain nfal(e) / e is 1 inside
    # the zone and falls as |e|^(alpha - 1) outside
    e = np.array([0.01, 0.1, 0.4, 1.6, 6.4])
    ratio = nfal(e, 0.5 - 1, 1 / 0.1) / e
    np.testing.assert_allclose(ratio, [1.0, 1.0, 0.5, 0.25, 0.125], rtol=1e-14)


@pytest.mark.parametrize("size,r0", [(1.0, 0.16), (2.5, 4.0), (-0.3, 1.0)])
def test_td_tracks_a_step_without_overshoot_at_its_rate(size, r0):
    ts = 0.01
    v1, v2 = 0.0, 0.0
    d0 = r0 * ts * ts
    out, rate = [], []
    for _ in range(int(6 * math.sqrt(abs(size) / r0) / ts)):
        v1, v2 = td_step(v1, v2, size, r0, d0, ts, ts)
        out.append(float(v1))
        rate.append(float(v2))
    out, rate = np.array(out) / size, np.array(rate) / size  # normalised to a positive unit step
    # monotone, and no overshoot beyond d0 = r0 h0^2, the discrete arrival (one step's acceleration
    # inside fhan's linear zone, from which the TD is deadbeat)
    tol = d0 / abs(size)
    assert np.all(np.diff(out) >= -tol)
    assert out.max() <= 1.0 + tol
    assert np.all(np.abs(np.diff(rate)) * abs(size) <= r0 * ts * (1 + 1e-9))  # |dv2/dt| <= r0
    # time optimal: a double integrator with |acceleration| <= r0 needs 2 sqrt(A / r0) for the step A
    t_opt = 2 * math.sqrt(abs(size) / r0)
    k_reach = int(np.argmax(np.abs(out - 1.0) < 1e-9))
    assert abs(out[k_reach] - 1.0) < 1e-9
    assert k_reach * ts == pytest.approx(t_opt, abs=3 * ts)
    assert rate.max() * abs(size) == pytest.approx(math.sqrt(abs(size) * r0), rel=0.02)  # the peak rate


def test_fhan_is_the_time_optimal_feedback_near_the_origin():
    # in its linear zone fhan is -(x1 + 2 h x2) / h^2: the TD is then deadbeat (both poles at 0)
    r, h = 3.0, 0.05
    for x1, x2 in ((1e-5, 0.0), (-2e-5, 1e-4), (0.0, -1e-4)):
        assert float(fhan(x1, x2, r, r * h * h, h)) == pytest.approx(-(x1 + 2 * h * x2) / h**2, rel=1e-12)
    # far away it is bang-bang: -r sign of the switching function
    assert float(fhan(5.0, 0.0, r, r * h * h, h)) == -r
    assert float(fhan(-5.0, 1.0, r, r * h * h, h)) == r


def test_td_removes_the_setpoint_kick():
    plant = pc.FOPDT(K, T, 0.0)
    plain = pc.simulate(plant, pc.NLADRC(0.94, 0.6, 3.0, 0.01, delta=0.2), 30, 0.01)
    td = pc.simulate(plant, pc.NLADRC(0.94, 0.6, 3.0, 0.01, delta=0.2, td=True), 30, 0.01)
    assert abs(td.u[0]) < 0.05 * abs(plain.u[0])
    assert np.abs(td.y[-1] - 1) < 1e-3 and np.abs(plain.y[-1] - 1) < 1e-3
    assert td.y.max() <= 1.0 + 1e-3  # the profiled setpoint is approached without overshoot


def test_smith_variant_with_a_perfect_model_is_the_delay_free_loop_delayed():
    # y_fb = y_p' + (y - y_m1) = y_p' exactly (the model simulator is the process simulator), so the
    # controller sees the delay-free loop: its commands are that loop's, the output is that loop's
    # output 8 s later
    n = int(round(L / TS))
    kw = dict(delta=0.2, td=True, u_max=1.5)
    smith = pc.simulate(pc.FOPDT(K, T, L), pc.PNLADRC(0.94, 0.3, 1.0, pc.FOPDT(K, T, L), TS, **kw), 60, TS)
    free = pc.simulate(pc.FOPDT(K, T, 0.0), pc.NLADRC(0.94, 0.3, 1.0, TS, **kw), 60, TS)
    np.testing.assert_array_equal(smith.u, free.u)
    np.testing.assert_array_equal(smith.y[n:], free.y[:-n])


def test_registry_and_defaults():
    c = make_controller("nladrc", b0=0.94, wc=0.3, wo=1.0, ts=TS)
    assert isinstance(c, pc.NLADRC) and c.order == 1 and c.alpha == (1.0, 0.5) and c.alpha_law == (0.5,)
    assert c.discretization == "euler" and not c.td and float(c.delta[0]) == 0.1
    p = make_controller("pnladrc", b0=0.94, wc=0.3, wo=1.0, model=pc.FOPDT(K, T, L), ts=TS, order=2)
    assert isinstance(p, pc.PNLADRC) and p.alpha == (1.0, 0.5, 0.25) and p.alpha_law == (0.75, 1.5)
    assert isinstance(make_controller("ladrc2", b0=0.06, wc=0.3, wo=1.0, ts=TS), pc.LADRC2)


BAD = [
    (lambda: pc.NLADRC(1, 1, 1, TS, order=3), ValueError, "order must be 1 or 2"),
    (lambda: pc.NLADRC(1, 1, 1, TS, alpha=(1, 0.5, 0.2)), ValueError, r"alpha must have 2 exponents"),
    (lambda: pc.NLADRC(1, 1, 1, TS, alpha=(1, 0.0)), ValueError, r"alpha\[1\] must be a number in \(0, 2\]"),
    (lambda: pc.NLADRC(1, 1, 1, TS, alpha_law=(3.0,)), ValueError, r"alpha_law\[0\] must be a number in \(0, 2\]"),
    (lambda: pc.NLADRC(1, 1, 1, TS, delta=0.0), ValueError, "delta"),
    (lambda: pc.NLADRC(1, 1, 1, TS, delta=None), ValueError, "delta is required"),
    (lambda: pc.NLADRC(1, 1, 1, TS, td=True, h0=0.05), ValueError, "h0"),
    (lambda: pc.NLADRC(1, 1, 1, TS, td=True, r0=-1.0), ValueError, "r0"),
    (lambda: pc.NLADRC(1, 1, 1, TS, td="yes"), TypeError, "td must be True or False"),
    (lambda: pc.NLADRC(1, 1, 1, TS, discretization="zoh"), ValueError, "discretization must be one of"),
    (lambda: pc.NLADRC(1, 1, 1, TS, beta=(1, 2)), TypeError, "beta"),
    (lambda: pc.PNLADRC(1, 1, 1, _bad_delay(np.nan), TS), ValueError, r"model\.delay=nan must be a finite delay in "
                                                                        r"\[0, inf\)"),
]


def _bad_delay(value):
    # a model whose delay was changed after FOPDT checked it (a fractional delay, 0.25 s at TS, is exact now)
    m = pc.FOPDT(1, 1, 0.25)
    m.delay = np.array([value])
    return m


@pytest.mark.parametrize("make,exc,match", BAD)
def test_bad_parameters_name_the_parameter(make, exc, match):
    with pytest.raises(exc, match=match):
        make()
