"""Tests of the Mamdani inference (papercd.control.fuzzy) and the FuzzyPIDSmith controller.

References used: centroids of clipped triangles computed by hand (exact
fractions), a brute-force grid inference that shares no code with the exact
one, the rule tables parsed from docs/controllers.md, closed-form frequency
responses of a PID inside a Smith predictor, and python-control-free manual
recursions of the discrete linear form.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import papercd as pc
from lft_reference import run_linear_form
from papercd.control import fuzzy
from papercd.control.fuzzy import (
    LABELS,
    RULES_KD,
    RULES_KI,
    RULES_KP,
    TABLE_MAX_ERROR,
    FuzzyTable,
    fuzzy_table,
    infer,
    infer_grid,
    memberships,
)
from papercd.control.fuzzy_pid_smith import TABLE1_GAINS

K, T, L = 1.14, 2.43, 8.0
DOC = Path(__file__).resolve().parents[1] / "docs" / "controllers.md"


# ----------------------------------------------------------------- rule tables and sets
def _documented_tables() -> dict[str, np.ndarray]:
    """Parse the three rule tables of docs/controllers.md, independently of the module.

    Each table follows a line holding only its name in backticks (`dKp`, `dKi`, `dKd`) and is a
    Markdown table with rows e = NB..PB and columns ec = NB..PB.
    """
    lines = DOC.read_text().splitlines()
    tables = {}
    for name in ("dKp", "dKi", "dKd"):
        start = lines.index(f"`{name}`")
        header = [c.strip() for c in lines[start + 2].strip().strip("|").split("|")]
        assert header[1:] == list(LABELS), header  # the columns are ec = NB..PB, in order
        rows = {}
        for line in lines[start + 4:start + 11]:
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            rows[cells[0]] = [LABELS.index(c) for c in cells[1:]]
        assert list(rows) == list(LABELS), list(rows)  # seven rows, e = NB..PB, in order
        tables[name] = np.array([rows[r] for r in LABELS])
    return tables


def test_rule_tables_are_the_documented_ones():
    doc = _documented_tables()
    np.testing.assert_array_equal(RULES_KP, doc["dKp"])
    np.testing.assert_array_equal(RULES_KI, doc["dKi"])
    np.testing.assert_array_equal(RULES_KD, doc["dKd"])


def test_memberships_partition_of_unity_and_saturation():
    x = np.linspace(-5, 5, 1001)
    mu = memberships(x)
    np.testing.assert_allclose(mu.sum(axis=-1), 1.0, atol=1e-15)
    assert np.all(mu >= 0)
    np.testing.assert_array_equal(mu[x <= -3], np.eye(7)[0][None].repeat((x <= -3).sum(), 0))  # NB shoulder
    np.testing.assert_array_equal(mu[x >= 3], np.eye(7)[6][None].repeat((x >= 3).sum(), 0))  # PB shoulder
    # peaks at -3..3 with unit spacing
    np.testing.assert_array_equal(memberships(np.arange(-3.0, 4.0)), np.eye(7))
    np.testing.assert_allclose(memberships(0.25)[[3, 4]], [0.75, 0.25])


# ----------------------------------------------------------------- hand-computed cells
def test_single_fired_rule_corner():
    # e = NB, ec = NB exactly: only rule (NB, NB) fires, with strength 1.
    # dKp = PB: the PB set on [-3, 3] is the half-triangle mu = y - 2 on [2, 3]:
    # centroid = int y (y-2) / int (y-2) = (4/3) / (1/2) = 8/3. dKi = NB: -8/3 by mirror.
    # dKd = PS: the full triangle at 1, centroid 1.
    dkp, dki, dkd = infer(-3.0, -3.0)
    assert float(dkp) == pytest.approx(8 / 3, abs=1e-14)
    assert float(dki) == pytest.approx(-8 / 3, abs=1e-14)
    assert float(dkd) == pytest.approx(1.0, abs=1e-14)


def test_clipped_set_centroid():
    # e = -2.5 (NB 0.5, NM 0.5), ec = -3 (NB 1): rules (NB,NB) and (NM,NB) fire at 0.5 and
    # both conclude dKp = PB. PB clipped at 0.5, with s = y - 2 on [0, 1]: mu = min(s, 1/2).
    # area = 1/8 + 1/4 = 3/8; moment = int_0^.5 (s+2) s ds + int_.5^1 (s+2)/2 ds = 7/24 + 11/16 = 47/48.
    dkp, _, _ = infer(-2.5, -3.0)
    assert float(dkp) == pytest.approx((47 / 48) / (3 / 8), abs=1e-14)  # 47/18 = 2.6111


def test_two_clipped_sets():
    # e = 0 (ZO 1), ec = 0.5 (ZO 0.5, PS 0.5): dKp rules (ZO,ZO) -> ZO and (ZO,PS) -> NS, both at 0.5.
    # The union of ZO and NS clipped at 0.5 is flat at 0.5 on [-1.5, 0.5] with ramps on [-2, -1.5]
    # and [0.5, 1]: symmetric about -0.5, so the centroid is -0.5. dKi: ZO and PS -> +0.5.
    # dKd: (ZO,ZO) -> NS and (ZO,PS) -> NS: NS clipped, symmetric about -1.
    dkp, dki, dkd = infer(0.0, 0.5)
    assert float(dkp) == pytest.approx(-0.5, abs=1e-14)
    assert float(dki) == pytest.approx(0.5, abs=1e-14)
    assert float(dkd) == pytest.approx(-1.0, abs=1e-14)


def test_every_node_is_its_rule_set_centroid():
    # At integer (e, ec) exactly one rule fires at strength 1: the output is the centroid of the
    # concluded set on [-3, 3]: +-8/3 for NB/PB (half triangles), the peak otherwise.
    centroid = np.array([-8 / 3, -2, -1, 0, 1, 2, 8 / 3])
    g = np.arange(-3.0, 4.0)
    ee, cc = np.meshgrid(g, g, indexing="ij")
    for out, table in zip(infer(ee, cc), (RULES_KP, RULES_KI, RULES_KD)):
        np.testing.assert_allclose(out, centroid[table], atol=1e-14)


# ----------------------------------------------------------------- against brute force
def test_exact_matches_brute_force_grid():
    rng = np.random.default_rng(3)
    e = rng.uniform(-4, 4, 300)
    ec = rng.uniform(-4, 4, 300)
    exact = np.array(infer(e, ec))
    grid = np.array(infer_grid(e, ec, n=6001))
    # trapezoidal error of the grid reference is O(h^2) with h = 1e-3
    np.testing.assert_allclose(exact, grid, atol=1e-5)


def test_batch_equals_elementwise_and_shapes():
    rng = np.random.default_rng(4)
    e = rng.uniform(-3, 3, 40)
    ec = rng.uniform(-3, 3, 40)
    batch = np.array(infer(e, ec))
    one = np.array([[float(v) for v in infer(a, b)] for a, b in zip(e, ec)]).T
    np.testing.assert_allclose(batch, one, rtol=0, atol=1e-15)
    out = infer(np.zeros((2, 3)), 1.0)
    assert all(o.shape == (2, 3) for o in out)


def test_inputs_outside_the_universe_saturate():
    np.testing.assert_array_equal(np.array(infer([5.0, -10.0, 0.5], [-7.0, 0.5, 99.0])),
                                  np.array(infer([3.0, -3.0, 0.5], [-3.0, 0.5, 3.0])))


# ----------------------------------------------------------------- properties the tables imply
def test_symmetries_implied_by_the_tables():
    ec = np.linspace(-3.5, 3.5, 141)
    zero = np.zeros_like(ec)
    # row ZO of dKp and dKi is antisymmetric (PM PM PS ZO NS NM NM, NM NM NS ZO PS PM PM), and at
    # e = 0 only that row fires, so dKp(0, .) and dKi(0, .) are odd; row ZO of dKd is symmetric.
    dkp, dki, dkd = infer(zero, ec)
    dkp_m, dki_m, dkd_m = infer(zero, -ec)
    np.testing.assert_allclose(dkp, -dkp_m, atol=1e-14)
    np.testing.assert_allclose(dki, -dki_m, atol=1e-14)
    np.testing.assert_allclose(dkd, dkd_m, atol=1e-14)
    # row PS of dKd is all ZO: at e = PS (1.0) dKd = 0 whatever ec is
    np.testing.assert_allclose(infer(np.ones_like(ec), ec)[2], 0.0, atol=1e-14)


def test_monotonic_where_the_tables_are():
    x = np.linspace(-3, 3, 601)
    zero = np.zeros_like(x)
    # row ZO: dKp labels non-increasing and dKi non-decreasing in ec;
    # column ZO: dKp non-increasing (PM PS PS ZO NS NM NM) and dKi non-decreasing (NM NS NS ZO PS PS PM) in e.
    dkp_r, dki_r, _ = infer(zero, x)
    dkp_c, dki_c, _ = infer(x, zero)
    assert np.all(np.diff(dkp_r) <= 1e-12)
    assert np.all(np.diff(dki_r) >= -1e-12)
    assert np.all(np.diff(dkp_c) <= 1e-12)
    assert np.all(np.diff(dki_c) >= -1e-12)
    # and strictly so between the end points
    assert dkp_r[0] > dkp_r[-1] and dki_r[0] < dki_r[-1] and dkp_c[0] > dkp_c[-1] and dki_c[0] < dki_c[-1]


# ----------------------------------------------------------------- the fuzzy control table
def test_table_exact_at_nodes_and_bounded_between():
    table = fuzzy_table()
    assert table is fuzzy_table()  # cached
    nodes = np.linspace(-3, 3, table.n)
    ee, cc = np.meshgrid(nodes[::7], nodes[::5], indexing="ij")
    np.testing.assert_allclose(np.array(table(ee, cc)), np.array(infer(ee, cc)), atol=1e-13)
    # bilinear interpolation error is largest inside the cells: check every cell centre
    mids = (nodes[:-1] + nodes[1:]) / 2
    ee, cc = np.meshgrid(mids, mids, indexing="ij")
    err = np.abs(np.array(table(ee.ravel(), cc.ravel())) - np.array(infer(ee.ravel(), cc.ravel()))).max(axis=1)
    assert np.all(err <= np.array(TABLE_MAX_ERROR)), err
    # saturation outside [-3, 3] like the exact inference
    np.testing.assert_allclose(np.array(table([4.0, -9.0], [-5.0, 3.5])), np.array(infer([3.0, -3.0], [-3.0, 3.0])),
                               atol=1e-13)


def test_table_converges_with_the_step():
    rng = np.random.default_rng(5)
    e, ec = rng.uniform(-3, 3, 4000), rng.uniform(-3, 3, 4000)
    exact = np.array(infer(e, ec))
    errs = [np.abs(np.array(FuzzyTable(s)(e, ec)) - exact).max() for s in (1 / 5, 1 / 10, 1 / 20)]
    assert errs[0] > errs[1] > errs[2]


def test_table_rejects_bad_step():
    with pytest.raises(ValueError, match="step"):
        FuzzyTable(0.3)


# ================================================================= FuzzyPIDSmith
def _model(delay: float = L) -> pc.FOPDT:
    return pc.FOPDT(K, T, delay)


def test_documented_default_scaling_factors():
    c = pc.FuzzyPIDSmith(2.08, 0.55, 0.0, _model(), ts=0.01)
    p = c.params()
    assert p["ke"] == 3.0
    assert p["kec"] == pytest.approx(3.0 * T / (K * 2.08))
    assert p["sp"] == pytest.approx(0.208) and p["si"] == pytest.approx(0.055)
    # kd_ref = kp Ti / 4 for Kd0 = 0, Ti = min(kp / ki, T_m): Table 1's kp / ki = 3.8 s is capped at T_m = 2.43 s
    assert p["sd"] == pytest.approx(0.1 * 2.08 * T / 4)
    assert pc.FuzzyPIDSmith(2.08, 1.1, 0.0, _model(), ts=0.01).params()["sd"] == pytest.approx(0.1 * 2.08 * (2.08 / 1.1) / 4)
    assert p["tdf"] == pytest.approx(T / 10)
    assert set(c.param_names) >= {"ke", "kec", "sp", "si", "sd"}
    assert TABLE1_GAINS == {"kp": 2.08, "ki": 0.55, "kd": 0.0}
    c2 = pc.FuzzyPIDSmith(2.0, 0.5, 0.4, _model(), ts=0.01)
    assert c2.params()["sd"] == pytest.approx(0.04)


def test_gains_follow_the_inference():
    # First sample from rest: y_fb = y (models at 0), e = r - y, rate 0 (first sample).
    c = pc.FuzzyPIDSmith(2.0, 0.5, 0.3, _model(), ts=0.1, fuzzy="exact")
    r, y = 0.7, 0.1
    u = c.step(r, y)
    e = r - y
    dkp, dki, dkd = (float(v) for v in infer(3.0 * e, 0.0))
    p = c.params()
    kp, ki, kd = (max(0.0, p[g] + p[s] * dk) for g, s, dk in (("kp", "sp", dkp), ("ki", "si", dki), ("kd", "sd", dkd)))
    np.testing.assert_allclose([float(g[0]) for g in c.gains], [kp, ki, kd], rtol=1e-14)
    assert u == pytest.approx(kp * e, rel=1e-14)  # integrator starts at u0 = 0, derivative rate 0
    # second sample: y_fb = G_m u + y, filtered backward-difference rate d = (1 - a) (e2 - e1) / ts
    u2 = c.step(r, 0.3)
    ym = K * (1 - np.exp(-0.1 / T)) * u  # delay-free model after one sample; the delayed one is still 0
    e2 = r - (ym + 0.3)
    a = np.exp(-0.1 / p["tdf"])
    d = (1 - a) * (e2 - e) / 0.1
    dkp, dki, dkd = (float(v) for v in infer(3.0 * e2, p["kec"] * d))
    kp2, ki2, kd2 = (max(0.0, p[g] + p[s] * dk) for g, s, dk in (("kp", "sp", dkp), ("ki", "si", dki),
                                                                  ("kd", "sd", dkd)))
    integral = u + (ki * 0.1 - kp) * e  # tracking: u - kp e + ki ts e (kd term zero: rate was 0)
    assert u2 == pytest.approx(kp2 * e2 + integral + kd2 * d, rel=1e-13)


def test_gains_are_clipped_non_negative():
    # e = PB, ec = ZO -> dKp = NM (-2): with sp = kp the raw Kp would be -kp; it is clipped to 0.
    c = pc.FuzzyPIDSmith(1.0, 0.5, 0.0, _model(), ts=0.1, sp=1.0, si=0.0, sd=1.0, fuzzy="exact")
    u = c.step(1.0, 0.0)
    kp, ki, kd = (float(g[0]) for g in c.gains)
    assert kp == 0.0 and u == 0.0
    assert ki == 0.5 and kd >= 0.0


def test_frozen_gains_equal_a_pid_smith_recursion():
    # sp = si = sd = 0 and the table or exact inference make no difference at all
    plant = _model().scaled(gain=1.2)
    runs = [pc.simulate(plant, pc.FuzzyPIDSmith(1.0, 0.4, 0.2, _model(), ts=0.1, sp=0, si=0, sd=0, fuzzy=f),
                        60, 0.1, disturbance=pc.Step(30, -0.5)) for f in ("table", "exact")]
    np.testing.assert_array_equal(runs[0].u, runs[1].u)


@pytest.mark.parametrize("mode", ["table", "exact"])
def test_compiled_and_numpy_backends_agree_bit_for_bit(mode):
    # batch with per-loop gains, models, limits, mismatch and a load step: every branch of the kernels
    plants = pc.FOPDT([1.14, 1.3, 1.0], [2.43, 3.0, 2.0], [8.0, 8.8, 7.2])
    models = pc.FOPDT(1.14, [2.43, 2.0, 3.0], [8.0, 7.0, 9.0])
    runs, ctrls = [], []
    for backend in ("numpy", "numba"):
        c = pc.FuzzyPIDSmith([2.08, 1.5, 1.0], 0.55, 0.2, models, 0.1, backend=backend, u_min=-0.5, u_max=1.8,
                             fuzzy=mode)
        # the engine's numpy path, so that the controller's own per-sample kernels are what differs
        runs.append(pc.simulate(plants, c, 100, 0.1, disturbance=pc.Step(50, -0.5), backend="numpy"))
        ctrls.append(c)
    assert not ctrls[0]._compiled and ctrls[1]._compiled
    np.testing.assert_array_equal(runs[0].u, runs[1].u)
    s0, s1 = ctrls[0].state(), ctrls[1].state()
    for key in ("_sim_p", "_sim_m"):
        for kk in s0[key]:
            np.testing.assert_array_equal(s0[key][kk], s1[key][kk])
    np.testing.assert_array_equal(s0["integral"], s1["integral"])
    # a state saved on one backend continues on the other
    c = pc.FuzzyPIDSmith([2.08, 1.5, 1.0], 0.55, 0.2, models, 0.1, backend="numpy", u_min=-0.5, u_max=1.8,
                         fuzzy=mode)
    c.load_state(s1)
    d = pc.FuzzyPIDSmith([2.08, 1.5, 1.0], 0.55, 0.2, models, 0.1, backend="numba", u_min=-0.5, u_max=1.8,
                         fuzzy=mode)
    d.load_state(s1)
    for k in range(20):
        y = np.array([0.9, 1.0, 1.1]) + 0.01 * k
        np.testing.assert_array_equal(c.step(1.0, y), d.step(1.0, y))
    with pytest.raises(ValueError, match="backend"):
        pc.FuzzyPIDSmith(1.0, 0.5, 0.0, _model(), 0.1, backend="gpu")


def _infer_compiled(e, ec):
    """:func:`fuzzy.infer_one` (compiled) called on every pair."""
    pytest.importorskip("numba")
    return np.array([fuzzy.infer_one(float(a), float(b)) for a, b in zip(np.ravel(e), np.ravel(ec))]).T.reshape(
        3, np.size(e))


def test_compiled_inference_is_infer_bit_for_bit():
    # every kink: the set peaks, the half-way points, a fine grid, outside the universe, inf, NaN
    g = np.concatenate([np.linspace(-3.5, 3.5, 141), np.arange(-3.0, 3.5, 0.5), [np.inf, -np.inf, np.nan, -0.0,
                                                                                   5e-324, 1.0 - 2**-53]])
    e, ec = (a.ravel() for a in np.meshgrid(g, g))
    rng = np.random.default_rng(7)
    e = np.concatenate([e, rng.uniform(-4, 4, 20000)])
    ec = np.concatenate([ec, rng.uniform(-4, 4, 20000)])
    np.testing.assert_array_equal(_infer_compiled(e, ec), np.array(infer(e, ec)))
    # independent check too: the brute-force grid inference
    sub = slice(0, None, 97)
    np.testing.assert_allclose(_infer_compiled(e[sub], ec[sub])[:, np.isfinite(e[sub] + ec[sub])],
                               np.array(infer_grid(e[sub], ec[sub]))[:, np.isfinite(e[sub] + ec[sub])], atol=1e-5)


def test_compiled_inference_of_nan_is_zero_like_infer():
    out = _infer_compiled(np.array([np.nan, 0.5, np.nan]), np.array([0.5, np.nan, np.nan]))
    np.testing.assert_array_equal(out, np.zeros((3, 3)))
    np.testing.assert_array_equal(np.array(infer([np.nan, 0.5], [0.5, np.nan])), np.zeros((3, 2)))


def test_table_and_exact_controllers_close():
    plant = _model()
    kw = dict(ts=0.1)
    a = pc.simulate(plant, pc.FuzzyPIDSmith(2.08, 0.55, 0.0, _model(), fuzzy="table", **kw), 80, 0.1)
    b = pc.simulate(plant, pc.FuzzyPIDSmith(2.08, 0.55, 0.0, _model(), fuzzy="exact", **kw), 80, 0.1)
    # gain errors <= sp * 0.016 etc. change the command by a few 1e-3 at most
    assert np.abs(a.u - b.u).max() < 0.02
    assert np.abs(a.y - b.y).max() < 0.01


def test_adaptive_loop_tracks_and_rejects_without_offset():
    res = pc.simulate(_model(), pc.FuzzyPIDSmith(2.08, 0.55, 0.0, _model(), ts=0.1), 160, 0.1,
                      disturbance=pc.Step(80, -0.5))
    assert not res.unstable
    assert abs(res.y[799] - 1.0) < 1e-3 and abs(res.y[-1] - 1.0) < 1e-3


# ----------------------------------------------------------------- linear form


def test_discrete_linear_form_is_the_step_recursion():
    rng = np.random.default_rng(7)
    n = 150
    r, y = rng.normal(size=n), rng.normal(size=n)
    c = pc.FuzzyPIDSmith(1.3, 0.6, 0.25, _model(delay=0.5), ts=0.1, sp=0, si=0, sd=0)
    u = np.array([c.step(r[k], y[k]) for k in range(n)])
    lf = c.linear_form()
    assert lf.delays == (0.5,)
    # the controller takes the first rate as 0: the LFT's e_prev state starts at e(0) = r0 - y0
    u_lf = run_linear_form(lf, r, y, x0=[0.0, 0.0, r[0] - y[0], 0.0])
    np.testing.assert_allclose(u, u_lf, rtol=1e-10, atol=1e-10)


def test_continuous_linear_form_is_the_pid_smith_closed_form():
    kp, ki, kd, tdf = 1.3, 0.6, 0.25, 0.3
    c = pc.FuzzyPIDSmith(kp, ki, kd, _model(), ts=0.01, tdf=tdf)
    w = np.logspace(-2, 1, 25)
    s = 1j * w
    pid = kp + ki / s + kd * s / (tdf * s + 1)
    g = K / (T * s + 1)
    # u = C (r - y - G (1 - e^{-ls}) u)  =>  u = C / (1 + C G (1 - e^{-ls})) (r - y)
    ref = pid / (1 + pid * g * (1 - np.exp(-s * L)))
    cr, cy = c.linear_form().frequency_response(w)
    np.testing.assert_allclose(cr, ref, rtol=1e-10)
    np.testing.assert_allclose(cy, -ref, rtol=1e-10)
    # and the discrete form approaches it for small ts
    c = pc.FuzzyPIDSmith(kp, ki, kd, _model(), ts=1e-3, tdf=tdf)
    lf = c.linear_form()
    wl = np.logspace(-2, 0, 10)
    np.testing.assert_allclose(lf.frequency_response(wl, discrete=True)[1], lf.frequency_response(wl)[1],
                               rtol=1e-2)


# ----------------------------------------------------------------- practical features
def test_limits_feed_the_applied_command_to_the_models():
    plant = _model()
    # the first kick (Kp0 e = 2.08) hits u_max and the rate limit (0.01 per sample) holds the command
    # back for many samples; holding y = 1 against the load needs 1/K + 0.5 = 1.38 < u_max
    c = pc.FuzzyPIDSmith(2.08, 0.55, 0.1, _model(), ts=0.1, u_min=0.0, u_max=1.4, rate_limit=0.1)
    res = pc.simulate(plant, c, 80, 0.1, disturbance=pc.Step(30, -0.5))
    assert np.sum(np.abs(np.abs(np.diff(res.u)) - 0.01) < 1e-12) > 20
    ref_free = pc.FOPDT(K, T, 0.0).discretize(0.1)
    ref_delayed = pc.FOPDT(K, T, L).discretize(0.1)
    for uk in res.u:
        ref_free.advance(np.array([uk]))
        ref_delayed.advance(np.array([uk]))
    np.testing.assert_array_equal(c._smith.free.x, ref_free.x)
    np.testing.assert_array_equal(c._smith.delayed.x, ref_delayed.x)
    # no windup: the saturated loop still settles
    assert abs(res.y[-1] - 1.0) < 0.02


def test_state_round_trip_and_continuation():
    plant = _model().scaled(gain=1.1, delay=1.0)
    make = lambda: pc.FuzzyPIDSmith(2.08, 0.55, 0.1, _model(), ts=0.1, u_min=-2, u_max=2)  # noqa: E731
    full = pc.simulate(plant, make(), 60, 0.1, disturbance=pc.Step(30, 0.3))
    first = pc.simulate(plant, make(), 30, 0.1, disturbance=pc.Step(30, 0.3))
    second = pc.simulate(plant, make(), 60, 0.1, disturbance=pc.Step(30, 0.3), t_start=30,
                         state=first.final_state)
    np.testing.assert_array_equal(second.u, full.u[300:])
    c = make()
    for k in range(50):
        c.step(1.0, 0.01 * k)
    st = c.state()
    ua = [c.step(1.0, 0.4 + 0.01 * k) for k in range(100)]
    c.load_state(st)
    ub = [c.step(1.0, 0.4 + 0.01 * k) for k in range(100)]
    assert ua == ub
    with pytest.raises(ValueError):
        pc.FuzzyPIDSmith(2.08, 0.55, 0.1, _model(), ts=0.1).load_state(pc.PI(1, 1, 0.1).state())


def _switch_run(make, change):
    plant = _model(delay=0.5).discretize(0.1)
    c = make()
    us = []
    for k in range(400):
        if k == 300:
            change(c)
        u = c.step(1.0 if k < 250 else 1.5, float(plant.output()[0]))
        us.append(u)
        plant.advance(np.array([u]))
    return np.array(us)


def test_bumpless_parameter_change_and_manual_to_auto():
    make = lambda: pc.FuzzyPIDSmith(1.0, 0.4, 0.1, _model(delay=0.5), ts=0.1)  # noqa: E731
    base = _switch_run(make, lambda c: None)
    steady = np.abs(np.diff(base[295:305])).max()  # normal sample-to-sample change around k = 300
    retuned = _switch_run(make, lambda c: c.set_params(kp=2.0, ki=0.8, sp=0.3))
    assert abs(retuned[300] - retuned[299]) <= 2 * steady + 1e-3

    def manual_then_auto(c):
        c.set_manual(0.2)

    plant = _model(delay=0.5).discretize(0.1)
    c = make()
    c.set_manual(0.3)
    us = []
    for k in range(350):
        if k == 300:
            c.set_auto()
        u = c.step(1.0, float(plant.output()[0]))  # process at 0.342: a large error
        us.append(u)
        plant.advance(np.array([u]))
    # with integrator tracking the jump is one integration step, ki ts e, not kp e
    e = 1.0 - K * 0.3
    assert abs(us[300] - us[299]) <= 0.4 * 0.1 * e * 1.5 + 0.1 * 0.03 * e * 1.5
    with pytest.raises(ValueError, match="kp"):
        c.set_params(kp=-1.0)
    with pytest.raises(TypeError, match="bogus"):
        c.set_params(bogus=1.0)


def test_non_finite_measurement_holds_last_valid():
    make = lambda: pc.FuzzyPIDSmith(1.0, 0.4, 0.1, _model(delay=0.5), ts=0.1)  # noqa: E731
    a, b = make(), make()
    ua = [a.step(1.0, v) for v in (0.0, 0.2, np.nan, np.inf, 0.5)]
    ub = [b.step(1.0, v) for v in (0.0, 0.2, 0.2, 0.2, 0.5)]
    assert ua == ub and int(a.nan_count[0]) == 2


def test_batch_equals_separate_loops():
    plants = pc.FOPDT([1.0, 1.14, 1.3], [2.0, 2.43, 3.0], 1.0)
    kp = np.array([1.0, 2.08, 1.5])
    models = pc.FOPDT([1.0, 1.14, 1.2], 2.43, [1.0, 1.0, 1.2])
    batch = pc.simulate(plants, pc.FuzzyPIDSmith(kp, 0.55, 0.0, models, ts=0.1, u_max=3.0), 30, 0.1)
    for i in range(3):
        one = pc.simulate(plants[i], pc.FuzzyPIDSmith(kp[i], 0.55, 0.0, models[i], ts=0.1, u_max=3.0), 30, 0.1)
        np.testing.assert_allclose(batch.u[:, i], one.u, rtol=0, atol=1e-12)


def _negative_delay() -> pc.FOPDT:
    m = _model()
    m.delay = np.array([-1.0])
    return m


BAD = [
    (lambda: pc.FuzzyPIDSmith(-1.0, 0.5, 0.0, _model(), 0.1), ValueError, "kp"),
    (lambda: pc.FuzzyPIDSmith(1.0, -0.5, 0.0, _model(), 0.1), ValueError, "ki"),
    (lambda: pc.FuzzyPIDSmith(1.0, 0.5, -0.1, _model(), 0.1), ValueError, "kd"),
    (lambda: pc.FuzzyPIDSmith(1.0, 0.5, 0.0, _model(), 0.1, ke=0.0), ValueError, "ke"),
    (lambda: pc.FuzzyPIDSmith(1.0, 0.5, 0.0, _model(), 0.1, sp=-1), ValueError, "sp"),
    (lambda: pc.FuzzyPIDSmith(1.0, 0.5, 0.0, _model(), 0.1, tdf=0), ValueError, "tdf"),
    # a fractional model delay (8.05 s at ts = 0.1) is exact now; a negative one (set after FOPDT checked it) is not
    (lambda: pc.FuzzyPIDSmith(1.0, 0.5, 0.0, _negative_delay(), 0.1), ValueError,
     r"model\.delay=-1\.0 must be a finite delay in \[0, inf\)"),
    (lambda: pc.FuzzyPIDSmith(1.0, 0.5, 0.0, (1, 2, 3), 0.1), TypeError, "model"),
    (lambda: pc.FuzzyPIDSmith(1.0, 0.5, 0.0, _model(), 0.1, fuzzy="skfuzzy"), ValueError, "fuzzy"),
    (lambda: pc.FuzzyPIDSmith(1.0, 0.5, 0.0, _model(), 0.1, kc=2), TypeError, "kc"),
    (lambda: pc.FuzzyPIDSmith(1.0, 0.5, 0.0, _model(), 0.0), ValueError, "ts"),
]


@pytest.mark.parametrize("make,exc,match", BAD)
def test_bad_parameters_name_the_parameter(make, exc, match):
    with pytest.raises(exc, match=match):
        make()


def test_registry_knows_the_fuzzy_controller():
    from papercd.control.registry import CONTROLLERS, make_controller

    assert CONTROLLERS["fuzzy_pid_smith"] is pc.FuzzyPIDSmith
    c = make_controller("fuzzy_pid_smith", kp=2.08, ki=0.55, kd=0.0, model=_model(), ts=0.1)
    assert isinstance(c, pc.FuzzyPIDSmith)
    assert fuzzy.__all__  # module exports its API


def test_table_lookup_saturates_non_finite_inputs():
    """A diverged loop can hand the table NaN or inf: the lookup stays finite and in range."""
    from papercd.control.fuzzy import fuzzy_table

    tab = fuzzy_table()
    e = np.array([np.nan, np.inf, -np.inf, 0.0])
    for out in tab.lookup(e, e[::-1].copy()):
        assert np.all(np.isfinite(out))


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_fuzzy_pid_smith_command_finite_when_the_loop_diverges(backend):
    """Huge alternating measurements (a diverged loop) make e - e_prev = inf - inf = NaN inside the
    controller; the table lookup must not turn that into an invalid index, and the command stays finite."""
    if backend == "numba":
        pytest.importorskip("numba")
    ctrl = pc.FuzzyPIDSmith(2.08, 0.55, 0.0, pc.FOPDT(1.14, 2.43, 8.0), ts=0.05, backend=backend,
                            u_min=-10, u_max=10)
    for k in range(200):
        u = ctrl.step(1.0, 1e308 if k % 2 else -1e308)
        assert np.isfinite(u) and -10 <= u <= 10


def test_subnormal_gains_give_finite_default_scaling():
    """Default scaling factors divide by the gains; a subnormal gain must not overflow to inf."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for kp, ki in ((5e-324, 1.0), (1.0, 5e-324)):
            c = pc.FuzzyPIDSmith(kp, ki, 0.0, pc.FOPDT(K, T, L), ts=0.05)
            for name in ("kec", "sd"):
                assert np.all(np.isfinite(getattr(c, name))), (kp, ki, name)
            assert np.isfinite(c.step(1.0, 0.0))


def test_default_derivative_scaling_is_continuous_in_ki():
    # issue 16: sd = 0.1 kp (kp / ki) / 4 exploded as ki -> 0+ (ki = 1e-3: sd = 25 against 0.061 at ki = 0)
    plant = pc.FOPDT(1.0, 1.0, 0.0)
    sd0 = float(pc.FuzzyPIDSmith(1.0, 0.0, 0.0, plant, 0.1).sd[0])
    assert sd0 == pytest.approx(0.1 * 1.0 * 1.0 / 4)
    prev = None
    for ki in (1e-12, 1e-6, 1e-3, 0.1, 0.5, 1.0, 2.0, 10.0):
        sd = float(pc.FuzzyPIDSmith(1.0, ki, 0.0, plant, 0.1).sd[0])
        assert sd <= sd0 * (1 + 1e-12)  # never above the ki = 0 value
        if ki <= 1.0:
            assert sd == pytest.approx(sd0)  # kp / ki >= T_m: the cap
        assert prev is None or sd <= prev  # monotone: no jump anywhere
        prev = sd
    # the reproducer: limits +/- 10, ki = 1e-3 banged between them (TV of u 3.2e4); now it behaves as ki = 0 does
    tv = {}
    for ki in (0.0, 1e-3):
        c = pc.FuzzyPIDSmith(1.0, ki, 0.0, pc.FOPDT(1, 1, 0), 0.1, u_min=-10, u_max=10)
        res = pc.simulate(pc.FOPDT(1, 1, 0), c, 100.0, 0.1)
        tv[ki] = float(np.abs(np.diff(res.u)).sum())
    assert tv[1e-3] < 10.0 and tv[1e-3] == pytest.approx(tv[0.0], rel=0.2), tv
