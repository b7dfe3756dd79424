"""Analysis: margins, Ms and stability with exact dead times, against independent references."""

import warnings

import control as ct
import numpy as np
import pytest
from scipy.optimize import brentq

import papercd as pc
from papercd.analysis import (PadeAccuracyWarning, claims, closed_loop_stable, loop, loop_response, margins,
                              pade_controller, pade_loop, setpoint_path, stability)
from papercd.control.registry import make_controller

K, T, L = 1.14, 2.43, 8.0
B = K / T
NOMINAL = pc.FOPDT(K, T, L)


def ctrl_tf(controller):
    """The controller's feedback part C_fb = -C_y as a python-control TransferFunction (no internal delays)."""
    lf = controller.linear_form()
    assert lf.delays == ()
    return -ct.ss2tf(lf.continuous)[0, 1]


def independent_margins(controller, plant, w_hi=20.0, n=400_001):
    """Gain/phase crossovers and Ms by brute force: python-control's C(jw) times the analytic FOPDT, brentq."""
    c = ctrl_tf(controller)
    k, t, l = (float(v[0]) for v in (plant.gain, plant.time_constant, plant.delay))

    def lfun(w):
        return c(1j * w) * k / (1j * w * t + 1) * np.exp(-1j * w * l)

    w = np.linspace(1e-4, w_hi, n)
    lv = lfun(w)
    mag = np.log(np.abs(lv))
    gcs = [brentq(lambda x: np.log(abs(lfun(x))), w[i], w[i + 1], xtol=1e-15)
           for i in np.flatnonzero(np.sign(mag[:-1]) != np.sign(mag[1:]))]
    im = lv.imag
    pcs = [brentq(lambda x: lfun(x).imag, w[i], w[i + 1], xtol=1e-15)
           for i in np.flatnonzero((np.sign(im[:-1]) != np.sign(im[1:])) & (lv.real[:-1] < 0))]
    pcs = [x for x in pcs if lfun(x).real < 0 and abs(lfun(x)) >= 0.02]  # margins() resolves GM <= 50
    ms = np.max(np.abs(1 / (1 + lv)))
    return gcs, pcs, lfun, ms


# ---------------------------------------------------------------------------- delay-free loops
@pytest.mark.parametrize("make", [
    lambda: pc.PI(0.5, 0.3, ts=0.01),
    lambda: pc.PI(3.0, 2.0, ts=0.01),
    lambda: pc.LADRC(b0=1.0, wc=0.5, wo=2.0, ts=0.01),
    lambda: pc.LADRC(b0=0.3, wc=2.0, wo=5.0, ts=0.01),
])
def test_delay_free_margins_equal_python_control(make):
    c = make()
    plant = pc.FOPDT(K, T, 0.0)
    m = margins(plant, c)
    gm, pm_, sm, wpc, wgc, wms = ct.stability_margins(ctrl_tf(c) * ct.tf([K], [T, 1.0]))
    assert m.stable
    assert m.pm == pytest.approx(pm_, rel=1e-9)
    assert m.w_gc == pytest.approx(wgc, rel=1e-9)
    assert np.isinf(m.gm) and np.isinf(gm)  # a first-order lag and an integrator: no phase crossover
    if np.isfinite(sm) and sm < 1:  # python-control's sm = min |1 + L| = 1 / Ms where the peak is interior
        assert m.ms == pytest.approx(1 / sm, rel=1e-7)


@pytest.mark.parametrize("kp,ki,delay", [(0.5, 0.3, 0.0), (0.8, 0.4, 1.5), (0.2, 0.05, 4.0)])
def test_sampled_loop_margins_equal_python_control_discrete(kp, ki, delay):
    """discrete=True against python-control on C_d(z) c2d(G) z^-n, an exact rational loop (delay = n ts)."""
    ts = 0.5
    c = pc.PI(kp, ki, ts=ts)
    m = margins(pc.FOPDT(K, T, delay), c, discrete=True)
    n = int(round(delay / ts))
    cd = -ct.ss2tf(c.linear_form().discrete)[0, 1]
    gd = ct.c2d(ct.tf([K], [T, 1.0]), ts, "zoh") * ct.tf([1.0], [1.0] + [0.0] * n, ts)
    gm, pm_, _, wpc, wgc, _ = ct.stability_margins(cd * gd)
    assert m.stable
    assert m.pm == pytest.approx(pm_, rel=1e-7)
    assert m.w_gc == pytest.approx(wgc, rel=1e-7)
    assert m.gm == pytest.approx(gm, rel=1e-7)
    assert m.w_pc == pytest.approx(wpc, rel=1e-7, nan_ok=True)
    # the closed-loop poles of the rational sampled loop decide stability independently
    assert np.max(np.abs(ct.feedback(cd * gd, 1).poles())) < 1


# ---------------------------------------------------------------------------- loops with dead time
@pytest.mark.parametrize("make", [
    lambda: pc.PI(0.133, 0.133 / 2.43, ts=0.01),
    lambda: pc.PI(0.3, 0.06, ts=0.01),
    lambda: pc.LADRC(b0=4.0, wc=0.25, wo=1.0, ts=0.01),
])
def test_margins_with_delay_equal_independent_frequency_response(make):
    c = make()
    m = margins(NOMINAL, c)
    gcs, pcs, lfun, ms = independent_margins(c, NOMINAL)
    assert m.stable
    assert len(m.gain_crossovers[0]) == len(gcs)
    np.testing.assert_allclose(m.gain_crossovers[0], gcs, rtol=1e-9)
    np.testing.assert_allclose(m.phase_crossovers[0], pcs, rtol=1e-9)
    pms = [np.remainder(np.degrees(np.angle(lfun(w))), 360) - 180 for w in gcs]
    assert m.pm == pytest.approx(min(pms, key=abs), rel=1e-8)
    gms = [1 / abs(lfun(w)) for w in pcs]
    assert m.gm == pytest.approx(min(gms, key=lambda g: abs(np.log(g))), rel=1e-8)
    dms = [np.remainder(np.angle(lfun(w)) + np.pi, 2 * np.pi) / w for w in gcs]
    assert m.dm == pytest.approx(min(dms), rel=1e-8)
    # Ms: the refined peak is the maximum of a 400k-point grid (up to the grid's resolution)
    assert m.ms == pytest.approx(ms, rel=1e-6)
    assert m.ms >= ms * (1 - 1e-12)


def test_ms_mt_against_python_control_frd_evaluation():
    c = pc.LADRC(b0=4.0, wc=0.25, wo=1.0, ts=0.01)
    w = np.concatenate([np.logspace(-8, -3, 500, endpoint=False), np.linspace(1e-3, 10, 300_001)])
    frd = ct.frd(ctrl_tf(c) * ct.tf([K], [T, 1.0]), w)
    lv = frd.frdata[0, 0] * np.exp(-1j * w * L)
    m = margins(NOMINAL, c)
    assert m.ms == pytest.approx(np.max(np.abs(1 / (1 + lv))), rel=1e-6)
    assert m.mt == pytest.approx(np.max(np.abs(lv / (1 + lv))), rel=1e-6)


def test_delay_margin_confirmed_by_simulation():
    plant = pc.FOPDT(1.0, 1.0, 1.0)
    c = pc.PI(0.5, 0.5, ts=0.02)
    m = margins(plant, c)
    assert m.stable and 1.0 < m.dm < 4.0  # a clear margin: L = 0.5 e^{-s} / s, DM = (pi/2 - 0.5) / 0.5
    assert m.dm == pytest.approx((np.pi / 2 - 0.5) / 0.5, rel=1e-9)
    extra = np.array([0.95, 1.05]) * m.dm
    res = pc.simulate(pc.FOPDT(1.0, 1.0, 1.0 + extra), c, t_end=600, dt=0.02)
    e = np.abs(res.y - 1.0)
    early, late = e[10000:15000].max(axis=0), e[-5000:].max(axis=0)
    assert late[0] < 0.2 * early[0]  # 0.95 DM: decaying
    assert late[1] > 5.0 * early[1]  # 1.05 DM: growing
    assert stability(pc.FOPDT(1.0, 1.0, 1.0 + extra), c).stable.tolist() == [True, False]


# ---------------------------------------------------------------------------- stability
def table1():
    model = NOMINAL
    return {
        "mpadrc": make_controller("mpadrc", b0=2 * B, wc=1.96, wo=3.2 * 1.96, model=model, pm=6.58, tf=8.0, ts=0.01),
        "padrc": make_controller("padrc", b0=2 * B, wc=1.96, wo=3.2 * 1.96, model=model, ts=0.01),
        "ladrc": make_controller("ladrc", b0=2.9 * B, wc=2.05, wo=2.5 * 2.05, ts=0.01),
    }


CASES = [
    ("pi-simc", lambda: pc.PI(0.133, 0.0547, ts=0.01)),
    ("pi-hot", lambda: pc.PI(0.6, 0.25, ts=0.01)),
    ("ladrc-slow", lambda: pc.LADRC(b0=4.0, wc=0.25, wo=1.0, ts=0.01)),
    ("padrc-slow", lambda: pc.PADRC(b0=1.0, wc=0.4, wo=1.2, model=NOMINAL, ts=0.01)),
    ("mpadrc-slow", lambda: pc.MPADRC(b0=1.0, wc=0.3, wo=1.0, model=NOMINAL, pm=3.0, tf=8.0, ts=0.01)),
    ("mpadrc-table1", lambda: table1()["mpadrc"]),
    ("padrc-table1", lambda: table1()["padrc"]),
    ("ladrc-table1", lambda: table1()["ladrc"]),
]


@pytest.mark.parametrize("name,make", CASES)
@pytest.mark.parametrize("plant", [NOMINAL, pc.FOPDT(1.368, 3.159, 7.2)])
def test_stability_count_equals_pade_closed_loop_poles(name, make, plant):
    """The argument-principle count equals the RHP poles of a converged high-order Pade closed loop."""
    c = make()
    st = stability(plant, c)
    for order in (40, 120):  # fast loops need a higher order; the order check says when it suffices
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", PadeAccuracyWarning)
            poles = pade_loop(plant, c, order).poles()
        if not caught:
            break
    assert not caught, f"{name}: Pade order {order} still not enough"
    clear = np.all(np.abs(poles.real) > 1e-5)
    assert clear, f"{name}: a pole on the boundary; pick another case"
    assert st.resolved
    assert st.n_unstable == int(np.sum(poles.real > 0))
    assert st.stable == bool(np.all(poles.real < 0))


@pytest.mark.parametrize("name", ["mpadrc", "padrc", "ladrc"])
def test_table1_verdicts_agree_with_simulation(name):
    c = table1()[name]
    plants = pc.FOPDT([K, 1.368, K], [T, 3.159, T], [L, 7.2, 9.6])
    st = stability(plants, c)
    res = pc.simulate(plants, c, t_end=300, dt=0.01)
    e = np.abs(res.y - 1.0)
    grows = e[-3000:].max(axis=0) > e[-9000:-6000].max(axis=0)
    assert list(st.stable) == list(~(res.unstable | grows))


@pytest.mark.parametrize("make", [
    lambda: pc.FilteredSmithPI(kp=3.0, ki=2.0, model=NOMINAL, ts=0.01, tf=0.0),
    lambda: pc.FuzzyPIDSmith(kp=2.08, ki=0.55, kd=0.0, model=NOMINAL, ts=0.01, sp=0.0, si=0.0, sd=0.0),
])
def test_smith_type_pi_and_frozen_fuzzy_verdicts_agree_with_pade_and_simulation(make):
    plants = pc.FOPDT([K, 1.368, K], [T, 3.159, T], [L, 7.2, 9.6])
    st = stability(plants, make())
    for i in range(3):
        poles = pade_loop(plants[i], make(), 120, check="raise").poles()
        assert st.n_unstable[i] == int(np.sum(poles.real > 0))
    res = pc.simulate(plants, make(), t_end=300, dt=0.01)
    e = np.abs(res.y - 1.0)
    grows = e[-3000:].max(axis=0) > e[-9000:-6000].max(axis=0)
    assert list(st.stable) == list(~(res.unstable | grows))


def test_closed_loop_stable_batch_equals_single_plants():
    c = pc.PI(0.3, 0.08, ts=0.01)
    plants = pc.FOPDT([1.0, 1.3, 0.8, 1.14], [2.0, 2.43, 4.0, 1.0], [4.0, 8.0, 12.0, 20.0])
    batch = closed_loop_stable(plants, c)
    assert batch.shape == (4,)
    assert list(batch) == [closed_loop_stable(plants[i], c) for i in range(4)]
    assert batch.any() and not batch.all()


def test_discrete_margins_converge_to_continuous_as_ts_shrinks():
    mc = margins(NOMINAL, pc.LADRC(b0=4.0, wc=0.25, wo=1.0, ts=0.001))
    md = margins(NOMINAL, pc.LADRC(b0=4.0, wc=0.25, wo=1.0, ts=0.001), discrete=True)
    assert md.pm == pytest.approx(mc.pm, rel=2e-3)
    assert md.ms == pytest.approx(mc.ms, rel=2e-3)
    assert md.dm == pytest.approx(mc.dm, rel=2e-3)


def test_unstable_loop_reports_no_robustness():
    m = margins(NOMINAL, pc.PI(2.0, 0.8, ts=0.01))
    assert not m.stable and m.n_unstable >= 2
    assert m.dm == 0.0 and np.isinf(m.ms) and np.isinf(m.mt)


# ---------------------------------------------------------------------------- loop / setpoint / Pade
def test_loop_frd_equals_analytic_pi_loop():
    kp, ki = 0.3, 0.06
    w = np.array([0.01, 0.1, 0.5, 2.0])
    lfrd = loop(NOMINAL, pc.PI(kp, ki, ts=0.01), omega=w)
    assert isinstance(lfrd, ct.FrequencyResponseData)
    s = 1j * w
    expected = (kp + ki / s) * K / (T * s + 1) * np.exp(-L * s)
    np.testing.assert_allclose(lfrd.frdata[0, 0], expected, rtol=1e-12)
    # PI acts on the error, so C_r = -C_y and y/r = L / (1 + L)
    sp = setpoint_path(NOMINAL, pc.PI(kp, ki, ts=0.01), omega=w)
    np.testing.assert_allclose(sp.frdata[0, 0], expected / (1 + expected), rtol=1e-12)


def test_loop_of_a_batch_is_a_list_and_internal_delay_is_exact():
    c = pc.PADRC(b0=1.0, wc=0.4, wo=1.2, model=NOMINAL, ts=0.01)
    plants = pc.FOPDT([K, 1.3], [T, T], [L, 9.0])
    frds = loop(plants, c, omega=[0.05, 0.3])
    assert isinstance(frds, list) and len(frds) == 2
    # Smith-type controller with the exact internal delay: C = C0 / (1 + C0 G_m (1 - e^{-l s})), C0 = LADRC
    s = 1j * np.array([0.05, 0.3])
    c0 = ((2 * 0.4 * 1.2 + 1.44) * s + 0.4 * 1.44) / (1.0 * s * (s + 0.4 + 2.4))
    gm = K / (T * s + 1)
    cfb = c0 / (1 + c0 * gm * (1 - np.exp(-L * s)))
    np.testing.assert_allclose(frds[1].frdata[0, 0], cfb * 1.3 / (T * s + 1) * np.exp(-9.0 * s), rtol=1e-10)


def test_pade_order_check_warns_raises_and_passes():
    c = pc.PI(0.133, 0.0547, ts=0.01)
    with pytest.warns(PadeAccuracyWarning, match="order 1"):
        pade_loop(NOMINAL, c, 1)
    with pytest.raises(ValueError, match="not enough"):
        pade_loop(NOMINAL, c, 1, check="raise")
    with warnings.catch_warnings():
        warnings.simplefilter("error", PadeAccuracyWarning)
        sys = pade_loop(NOMINAL, c, 12)
    # the Pade closed loop's DC gain from r to y is 1 (integral action)
    assert sys.dcgain()[0, 0] == pytest.approx(1.0, rel=1e-9)
    with pytest.raises(ValueError, match="single plant"):
        pade_loop(pc.FOPDT([1.0, 2.0], 1.0, 1.0), c, 5)
    with pytest.raises(ValueError, match="check"):
        pade_loop(NOMINAL, c, 5, check="maybe")
    with pytest.raises(ValueError, match="order"):
        pade_loop(NOMINAL, c, 0)


def test_pade_controller_poles_converge_to_exact_count():
    c = table1()["mpadrc"]
    p = pade_controller(c, 40).poles()
    # the internal delay loop of Table 1's M-PADRC is itself unstable; the exact count agrees
    ps = claims.pole_shift(2 * B, 1.96, 3.2 * 1.96, NOMINAL, 6.58, 8.0)
    assert ps.filtered_rhp == int(np.sum(p.real > 1e-6)) > 0


def test_bad_input():
    c = pc.PI(0.133, 0.0547, ts=0.01)
    with pytest.raises(ValueError, match="omega"):
        loop_response(NOMINAL, c, omega=[-1.0, 1.0])
    with pytest.raises(ValueError, match="eps"):
        stability(NOMINAL, c, eps=0.0)
    with pytest.raises(TypeError, match="FOPDT"):
        margins("plant", c)
    with pytest.raises(TypeError, match="Controller"):
        margins(NOMINAL, "controller")


def test_plots_draw_given_data():
    from papercd.analysis import bode_plot, nyquist_plot

    r = loop_response(NOMINAL, pc.PI(0.133, 0.0547, ts=0.01))
    fig, ax = bode_plot(r, which="S")
    assert ax[0].get_ylabel() == "|S|" and len(ax[0].lines) == 1
    fig2, ax2 = nyquist_plot(r, ms_circle=1.6)
    assert len(ax2.lines) == 3
    with pytest.raises(ValueError, match="which"):
        bode_plot(r, which="Q")


# ---------------------------------------------------------------------------- the paper's claims
def test_eq22_equals_ladrc_linear_form():
    for b0, wc, wo in [(2.9 * B, 2.05, 2.5 * 2.05), (1.0, 0.3, 1.1)]:
        chk = claims.eq22_check(NOMINAL, b0, wc, wo)
        assert chk.max_rel_error < 1e-9


@pytest.mark.parametrize("pm", [1.5, 3.0, 6.58])
def test_eq15_effective_delay_is_lm_over_pm_at_low_frequency(pm):
    c = pc.MPADRC(b0=2 * B, wc=0.3, wo=1.0, model=NOMINAL, pm=pm, tf=8.0, ts=0.01)
    e = claims.effective_delay(c)
    assert e.claimed == pytest.approx(L / pm)
    assert e.low_frequency == pytest.approx(L / pm, rel=1e-5)
    # the transfer recovered from the linear forms is docs/controllers.md's y_fb / u with a matched model
    s = 1j * np.array([0.01, 0.2, 1.0])
    w = (2 * pm - 2) / (L * s + 2 * pm)
    spec = K / (T * s + 1) * (np.exp(-L * s) + w * (1 - np.exp(-L * s)))
    np.testing.assert_allclose(claims.feedback_transfer(c, s), spec, rtol=1e-9)


def test_eq21_printed_coefficients_and_the_algebra():
    b0, wc, wo, pm = 2 * B, 1.96, 3.2 * 1.96, 6.58
    d = claims.eq21_coefficients(b0, wc, wo, NOMINAL, pm)
    assert d["mismatch"] == ["A2", "A0"]  # the printed A2 and A0 are not what the structure gives
    # the algebra's C/A is the weighted reading's C_fb from the class's own linear form
    cw = pc.MPADRC(b0=b0, wc=wc, wo=wo, model=NOMINAL, pm=pm, tf=8.0, ts=0.01, feedback="weighted")
    s = 1j * np.array([0.02, 0.3, 2.0])
    _, cy = cw.linear_form().frequency_response(np.abs(s))
    np.testing.assert_allclose(-cy, np.polyval(d["algebra_C"], s) / np.polyval(d["algebra_A"], s), rtol=1e-9)


def test_pole_shift_claim_is_computed_not_assumed():
    b0, wc, wo = 2 * B, 1.96, 3.2 * 1.96
    ps = claims.pole_shift(b0, wc, wo, NOMINAL, 6.58, 8.0)
    np.testing.assert_allclose(ps.eq22, [0.0, -(2 * wo + wc)])
    quad = np.poly1d([b0, b0 * (2 * wo + wc) + K * (2 * wo * wc + wo**2), K * wc * wo**2])
    np.testing.assert_allclose(np.abs(quad(ps.eq23)), 0, atol=1e-8 * abs(quad.c).max())
    assert ps.eq23_left_of_eq22  # true of the paper's own two expressions...
    assert ps.filtered_keeps_integrator  # ...but the real controller keeps the pole at 0 that eq. 23 removes
    assert not ps.closed_loop_stable
    assert "UNSTABLE" in ps.summary
