"""Dynamic CD-MPC (kind "mpc"): the closed-form step, the limits, the steady-state prediction, several beams."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from papercd.control.cd import CDMPC, ActuatorLimits, design_cd
from papercd.plant.cd import CDDisturbance, CDProcess, MultiBeamCDProcess
from papercd.plant.fopdt import FOPDT
from papercd.plant.scanner import MDCDSeparator, ScanningGauge
from papercd.sim.cd_sim import max_limit_violation, simulate_cd

TS = 20.0


def _small_process(n_zones: int = 12, n_bins: int = 48, **kw) -> CDProcess:
    return CDProcess(n_zones=n_zones, n_bins=n_bins, zone_width_mm=60.0, **kw)


@pytest.mark.parametrize("formulation", ["condensed", "sparse"])
def test_horizon_one_without_limits_is_the_closed_form_least_squares_step(formulation):
    """From rest, one predicted scan and one move: the QP's minimiser is a regularised least-squares step."""
    rng = np.random.default_rng(0)
    m, n = 30, 8
    g = np.abs(rng.normal(size=(m, n))) * (rng.random((m, n)) < 0.4) + np.eye(m, n)
    k, tau = 1.3, 4.0
    model = FOPDT(k, tau, 0.0)  # no dead time: the prediction is the next scan, p = 1
    wm, wu, wb = 0.05, 0.02, 0.1
    u_ref = rng.normal(size=n)
    ctrl = CDMPC(g, model, TS, ActuatorLimits(), horizon=1, control_horizon=1, weight_move=wm, weight_u=wu,
                 weight_bend=wb, filter_factor=1.0, u_ref=u_ref, formulation=formulation, eps=1e-10,
                 max_iter=200000)
    assert ctrl.hp == 1
    y = rng.normal(size=m)
    u = ctrl.step(y)
    # Independent closed form: y(k+1) = y + S G K U (S the lag's step after one scan), the mean is MD's (P)
    s_1 = 1.0 - np.exp(-TS / tau)
    gk = g * k
    p = np.eye(m) - np.ones((m, m)) / m
    scale = np.mean(np.sum(gk * gk, axis=0))
    d2 = np.diff(np.eye(n), 2, axis=0)
    h = s_1 ** 2 * gk.T @ p @ gk + scale * (wm * np.eye(n) + s_1 * (wu * np.eye(n) + wb * d2.T @ d2))
    rhs = -s_1 * gk.T @ p @ y + scale * s_1 * wu * u_ref
    np.testing.assert_allclose(u, np.linalg.solve(h, rhs), rtol=1e-6, atol=1e-7)


def test_tiny_penalties_give_the_least_squares_solution():
    rng = np.random.default_rng(1)
    m, n = 40, 10
    g = np.abs(rng.normal(size=(m, n)))
    ctrl = CDMPC(g, FOPDT(1.0, 1e-3, 0.0), TS, horizon=1, weight_move=1e-9, weight_u=0.0, weight_bend=0.0,
                 eps=1e-12, max_iter=500000)
    y = rng.normal(size=m)
    u = ctrl.step(y)
    # lstsq of min ||y + G u - mu 1|| with mu free: a column of ones beside G
    sol = np.linalg.lstsq(np.column_stack([g, -np.ones(m)]), -y, rcond=None)[0][:n]
    np.testing.assert_allclose(u, sol, rtol=1e-4, atol=1e-5)


def test_condensed_and_sparse_formulations_take_the_same_steps():
    proc = _small_process()
    lim = ActuatorLimits(-1.0, 1.0, 0.3, 0.6, 0.8, -0.2, 0.2)
    steps = {}
    rng = np.random.default_rng(2)
    ys = rng.normal(size=(6, proc.n_bins))
    for form in ("condensed", "sparse"):
        ctrl, _ = design_cd("mpc", proc, lim, TS, filter_factor=0.6, horizon=3, control_horizon=2,
                            formulation=form)
        ctrl._solver.update_settings(eps_abs=1e-9, eps_rel=1e-9, max_iter=100000)
        steps[form] = np.array([ctrl.step(y) for y in ys])
    np.testing.assert_allclose(steps["condensed"], steps["sparse"], atol=1e-5)


# one controller per shape; the property draws limits and profiles (a new QP setup per example is the cost)
_LIMITS = st.fixed_dictionaries({
    "span": st.floats(0.05, 3.0), "low": st.floats(0.0, 1.0), "move": st.one_of(st.none(), st.floats(0.01, 1.0)),
    "diff1": st.one_of(st.none(), st.floats(0.02, 1.0)), "diff2": st.one_of(st.none(), st.floats(0.02, 1.0)),
    "avg": st.one_of(st.none(), st.floats(0.001, 0.5)),
})


@settings(max_examples=40, deadline=None)
@given(lim=_LIMITS, seed=st.integers(0, 2 ** 31 - 1), hc=st.integers(1, 3))
def test_every_applied_profile_honours_every_limit(lim, seed, hc):
    """40 limit sets x 25 scans of random (large, non-finite now and then) profiles: 1000 constrained steps."""
    rng = np.random.default_rng(seed)
    n, m = 9, 27
    u_min = -lim["low"] * lim["span"]
    limits = ActuatorLimits(u_min, u_min + lim["span"], lim["move"], lim["diff1"], lim["diff2"],
                            None if lim["avg"] is None else -lim["avg"] * lim["span"] / 2,
                            None if lim["avg"] is None else lim["avg"] * lim["span"] / 2)
    g = np.maximum(0.0, 1.0 - np.abs(np.arange(m)[:, None] / 3.0 - np.arange(n)[None, :] - 0.5) / 1.5)
    ctrl = CDMPC(g, FOPDT(1.0, 5.0, rng.uniform(0, 45)), TS, limits, horizon=3, control_horizon=hc,
                 weight_move=float(rng.choice([1e-4, 0.02, 1.0])), weight_bend=float(rng.choice([0.0, 0.1])))
    u_prev = ctrl.last_u
    for k in range(25):
        y = rng.normal(scale=float(rng.choice([0.1, 10.0, 1e3])), size=m)
        if k % 11 == 5:
            y[rng.integers(m)] = np.nan
        u = ctrl.step(y)
        assert np.all(np.isfinite(u))
        assert limits.max_violation(u, u_prev) <= 1e-9 * limits.scale()
        u_prev = u


def _nominal_run(proc, ctrl, dist, n_scans, limits):
    gauge = ScanningGauge(proc.n_bins, scan_time=TS, noise_std=0.0)
    sep = MDCDSeparator("mean", filter_factor=0.6, scan_time=TS)
    run = simulate_cd(proc, ctrl, n_scans, gauge=gauge, separator=sep, disturbance=dist, dt=2.0, control_start=1)
    assert max_limit_violation(run, limits) <= 1e-9
    return run


@pytest.mark.parametrize("estimate", [{}, {"disturbance_model": "kalman", "drift_std": 0.1, "model_noise_std": 0.05}],
                         ids=["step", "kalman"])
def test_the_steady_state_prediction_is_the_simulated_closed_loop_steady_state(estimate):
    proc = _small_process(16, 64, sheet_width_mm=930.0)
    lim = ActuatorLimits(-0.6, 0.6, 0.3, None, 0.5)
    dist = CDDisturbance(smooth_std=0.6, smooth_correlation=2.0, edge_amplitude=0.4, edge_width_mm=80.0, seed=4)
    ctrl, _ = design_cd("mpc", proc, lim, TS, filter_factor=0.6, weight_move=0.05, weight_bend=0.02, **estimate)
    run = _nominal_run(proc, ctrl, dist, 40, lim)
    pred = ctrl.predict_steady_state(dist.static_profile(proc.true_map))
    sim = 2.0 * run.profile[-1].std()
    # the limits bind (the prediction is the constrained steady state, not a linear one)
    assert np.max(np.abs(pred.u)) == pytest.approx(0.6, abs=1e-6)
    assert sim == pytest.approx(pred.two_sigma, rel=0.01)
    np.testing.assert_allclose(run.u[-1], pred.u, atol=2e-3)


def test_two_beams_on_one_profile_honour_their_own_limits_and_reach_the_predicted_steady_state():
    fine = _small_process(16, 64, sheet_width_mm=930.0)
    coarse = CDProcess(n_zones=4, n_bins=64, zone_width_mm=240.0, sheet_width_mm=930.0,
                       dynamics=FOPDT(0.6, 30.0, 12.0))
    proc = MultiBeamCDProcess([fine, coarse], ["dilution", "steam"])
    lims = [ActuatorLimits(-0.5, 0.5, 0.2, None, 0.4), ActuatorLimits(-2.0, 2.0, 0.5, average_min=-0.3,
                                                                      average_max=0.3)]
    # Both beams reach the low spatial frequencies: only the setpoint weight fixes how they share them, and with a
    # small one (1e-3) that shared direction converges over hundreds of scans; 0.05 settles in 40.
    ctrl, info = design_cd("mpc", proc, lims, TS, filter_factor=0.6, weight_move=[0.05, 0.1], weight_u=0.05)
    assert ctrl.beam_sizes == (16, 4) and info["weight_move"] == [0.05, 0.1]
    dist = CDDisturbance(smooth_std=0.5, smooth_correlation=4.0, edge_amplitude=0.6, edge_width_mm=150.0, seed=2)
    run = _nominal_run(proc, ctrl, dist, 45, lims)
    d = dist.static_profile(proc.true_map)
    pred = ctrl.predict_steady_state(d)
    assert 2.0 * run.profile[-1].std() == pytest.approx(pred.two_sigma, rel=0.01)
    assert 2.0 * run.profile[-1].std() < 0.5 * 2.0 * d.std()
    # both beams work, the steam box inside its average band
    assert np.abs(run.u[-1, :16]).max() > 0.05 and np.abs(run.u[-1, 16:]).max() > 0.05
    assert abs(run.u[-1, 16:].mean()) <= 0.3 + 1e-9
    with pytest.raises(ValueError, match=r"CD kind 'qp' controls one actuator beam, the process has 2"):
        design_cd("qp", proc, lims, TS, filter_factor=0.6)


@pytest.mark.parametrize("estimate", [{}, {"disturbance_model": "kalman", "drift_std": 0.2, "model_noise_std": 0.1}],
                         ids=["step", "kalman"])
def test_a_restored_controller_continues_bit_for_bit_and_manual_tracks(estimate):
    proc = _small_process()
    lim = ActuatorLimits(-1.0, 1.0, 0.2, None, 0.5)
    rng = np.random.default_rng(5)
    ys = rng.normal(size=(8, proc.n_bins))
    a, _ = design_cd("mpc", proc, lim, TS, filter_factor=0.6, control_horizon=2, **estimate)
    b, _ = design_cd("mpc", proc, lim, TS, filter_factor=0.6, control_horizon=2, **estimate)
    for y in ys[:4]:
        a.step(y)
    b.load_state(a.state())
    for y in ys[4:]:
        np.testing.assert_array_equal(a.step(y), b.step(y))
    a.set_manual(np.full(proc.n_zones, 0.9))
    assert a.manual
    u = a.step(ys[0])  # the operator's profile through the move limit
    assert a.limits[0].max_violation(u, b.last_u) <= 1e-12 and np.all(u > b.last_u)
    a.set_auto()
    assert not a.manual and np.all(np.isfinite(a.step(ys[1])))


def test_bad_settings_are_refused_with_the_parameter_named():
    g = np.eye(6)
    m = FOPDT(1.0, 2.0, 5.0)
    with pytest.raises(ValueError, match=r"horizon must be an integer in \[1, 200\]"):
        CDMPC(g, m, TS, horizon=0)
    with pytest.raises(ValueError, match=r"control_horizon must be an integer in \[1, 2\]"):
        CDMPC(g, m, TS, horizon=2, control_horizon=3)
    with pytest.raises(ValueError, match=r"weight_move \+ weight_u must be > 0"):
        CDMPC(g, m, TS, weight_move=0.0, weight_u=0.0)
    with pytest.raises(ValueError, match=r"formulation must be one of condensed, sparse"):
        CDMPC(g, m, TS, formulation="dense")
    with pytest.raises(ValueError, match=r"beam_sizes \[4, 4\] add up to 8, G has 6 zones"):
        CDMPC(g, m, TS, beam_sizes=[4, 4])
    with pytest.raises(ValueError, match=r"average_min must be < average_max"):
        ActuatorLimits(average_min=0.5, average_max=0.1)
    with pytest.raises(ValueError, match=r"disturbance_model must be one of step, kalman"):
        CDMPC(g, m, TS, disturbance_model="ar")
    with pytest.raises(ValueError, match=r"drift_time_constant must be"):
        CDMPC(g, m, TS, disturbance_model="kalman", drift_time_constant=0.0)


def test_the_modal_kalman_filter_is_the_full_kalman_filter_of_the_profile():
    """Static part (diffuse: a huge prior) plus AR(1) drift, all bins at once, textbook matrices, against the
    per-mode filters: the same predictions, a non-finite scan held alike."""
    from papercd.control.cd.disturbance_model import ModalKalman

    rng = np.random.default_rng(8)
    m, phi, noise = 5, 0.8, 0.3
    a = rng.normal(size=(m, m))
    q = 0.05 * a @ a.T
    kf = ModalKalman(q, phi, noise, m)
    big = 1e9  # the diffuse prior of the static part (its rounding in (I - K H) P: about 1e-7 here)
    f = np.block([[np.eye(m), np.zeros((m, m))], [np.zeros((m, m)), phi * np.eye(m)]])  # (s, w)
    h = np.hstack([np.eye(m), np.eye(m)])
    qq = np.block([[np.zeros((m, m)), np.zeros((m, m))], [np.zeros((m, m)), q]])
    x = np.zeros(2 * m)
    p = np.block([[big * np.eye(m), np.zeros((m, m))], [np.zeros((m, m)), q / (1 - phi ** 2)]])
    ys = rng.normal(size=(12, m))
    for j, y in enumerate(ys):
        if j:
            x, p = f @ x, f @ p @ f.T + qq
        if j == 6:  # a held scan: time update only
            kf.hold()
        else:
            s = h @ p @ h.T + noise ** 2 * np.eye(m)
            k = p @ h.T @ np.linalg.inv(s)
            x, p = x + k @ (y - h @ x), (np.eye(2 * m) - k @ h) @ p
            kf.update(y)
        for ahead in (1, 3):
            xp = np.linalg.matrix_power(f, ahead) @ x
            np.testing.assert_allclose(kf.predict([ahead])[0], h @ xp, rtol=1e-5, atol=1e-5)  # the 1e9 prior rounds


def test_the_nominal_run_prediction_matches_the_simulated_loop_with_drift_md_variation_and_noise():
    """Two beams, a drifting disturbance, MD variation the separation leaves, scanner noise: the prediction on the
    controller's own model at the scan rate against the fine-step closed loop on the (nominal) process."""
    from papercd.analysis.cd_performance import predict_nominal_run
    from papercd.plant.disturbances import Sine

    fine = _small_process(16, 64, sheet_width_mm=930.0)
    coarse = CDProcess(n_zones=4, n_bins=64, zone_width_mm=240.0, sheet_width_mm=930.0,
                       dynamics=FOPDT(0.6, 30.0, 12.0))
    proc = MultiBeamCDProcess([fine, coarse], ["dilution", "steam"])
    lims = [ActuatorLimits(-0.5, 0.5, 0.2, None, 0.4), ActuatorLimits(-2.0, 2.0, 0.5)]
    ctrl, _ = design_cd("mpc", proc, lims, TS, filter_factor=0.6, weight_move=0.05, weight_u=0.05)
    dist = CDDisturbance(smooth_std=0.5, smooth_correlation=4.0, drift_std=0.3, drift_time_constant=400.0,
                         md=Sine(0.3, 300.0), seed=2)
    gauge = ScanningGauge(proc.n_bins, scan_time=TS, noise_std=0.05, seed=1)
    sep = MDCDSeparator("trend", filter_factor=0.6, scan_time=TS)
    common = dict(gauge=gauge, separator=sep, disturbance=dist, dt=2.0)
    ol = simulate_cd(proc, None, 40, **common)
    cl = simulate_cd(proc, ctrl, 40, control_start=2, **common)
    before = ctrl.state()
    pred = predict_nominal_run(ctrl, proc, ol, gauge, sep, control_start=2, window_start=15)
    after = 2.0 * np.sqrt(np.mean(np.var(cl.profile[15:], axis=1)))
    after_meas = 2.0 * np.sqrt(np.mean(np.var(cl.cd_raw[15:], axis=1)))
    assert pred.two_sigma == pytest.approx(after, rel=0.02)
    assert pred.two_sigma_measured == pytest.approx(after_meas, rel=0.02)
    # the drift and the noise make the loop's 2-sigma well above its steady state on the mean disturbance
    steady = ctrl.predict_steady_state(ol.profile[15:].mean(axis=0)).two_sigma
    assert after > 1.3 * steady
    # the controller is left as it was (its counts, its plan)
    assert ctrl.counts == before["counts"] and np.array_equal(ctrl.last_plan, before["plan"])
    with pytest.raises(ValueError, match="window_start"):
        predict_nominal_run(ctrl, proc, ol, gauge, sep, control_start=2, window_start=40)
