"""CD performance assessment: variance partition, controllable band, best achievable 2-sigma, and their report."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.optimize import lsq_linear

import control as ct

from papercd.analysis.cd_performance import (TemporalLimit, band_split, best_achievable, unpredictable_variance,
                                             variance_partition)
from papercd.app.cd import run_cd_config
from papercd.control.cd import ActuatorLimits
from papercd.plant.cd import CDDisturbance, CDProcess


@settings(max_examples=50, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 12), st.integers(1, 30)),
              elements=st.floats(-1e3, 1e3, allow_nan=False)))
def test_the_partition_parts_add_up_to_the_total_variance(y):
    part = variance_partition(y)
    assert part.md + part.cd + part.residual == pytest.approx(part.total, rel=1e-9, abs=1e-9)
    # independent: the MD part is the variance of the scan means, the CD part that of the bin means
    assert part.md == pytest.approx(np.var(y.mean(axis=1)), rel=1e-9, abs=1e-9)
    assert part.cd == pytest.approx(np.var(y.mean(axis=0)), rel=1e-9, abs=1e-9)
    assert part.total == pytest.approx(np.var(y), rel=1e-9, abs=1e-9)


def test_partition_of_known_parts_and_refusals():
    k, m = 7, 40
    md = np.sin(np.arange(k))
    cd = np.cos(np.arange(m) * 0.3)
    y = 5.0 + md[:, None] + cd[None, :]
    part = variance_partition(y)
    assert part.residual == pytest.approx(0.0, abs=1e-24)
    assert part.two_sigma["cd"] == pytest.approx(2 * np.std(cd), rel=1e-12)
    with pytest.raises(ValueError, match="scans must be finite"):
        variance_partition(np.array([[1.0, np.nan]]))
    with pytest.raises(ValueError, match=r"scans must be a 2-D array"):
        variance_partition(np.ones(3))


def test_band_split_is_parseval_and_puts_a_sine_on_its_side_of_the_band_edge():
    bw, spacing = 10.0, 60.0  # mm; the band edge is 1 / (2 * 60 mm) = 8.33 cycles/m
    x = (np.arange(200) + 0.5) * bw / 1000.0
    low, high = np.sin(2 * np.pi * 4.0 * x), 0.5 * np.sin(2 * np.pi * 20.0 * x)
    sp = band_split(low + high, bw, spacing)
    assert sp.controllable + sp.rest == pytest.approx(sp.total, rel=1e-12)
    assert sp.total == pytest.approx(np.var(low + high), rel=1e-12)
    assert sp.controllable == pytest.approx(np.var(low), rel=1e-3)
    assert sp.rest == pytest.approx(np.var(high), rel=1e-3)
    assert sp.band_edge == pytest.approx(1000.0 / 120.0)


def test_best_achievable_is_the_bounded_least_squares_residual():
    """Range limits only: the QP against scipy's bounded least squares with a free mean column."""
    rng = np.random.default_rng(3)
    m, n = 60, 12
    g = np.maximum(0.0, 1.0 - np.abs(np.arange(m)[:, None] / 5.0 - np.arange(n)[None, :] - 0.5) / 1.2)
    gain = 1.4
    d = rng.normal(size=(3, m)) * 2.0
    lim = ActuatorLimits(-0.4, 0.7)
    best = best_achievable(d, g, gain, lim, noise_std=0.1)
    res = []
    for row in d:
        sol = lsq_linear(np.column_stack([g * gain, -np.ones(m)]), -row,
                         bounds=(np.r_[np.full(n, -0.4), -np.inf], np.r_[np.full(n, 0.7), np.inf]), tol=1e-12)
        r = g @ sol.x[:n] * gain + row
        res.append(np.var(r))
    assert best.two_sigma == pytest.approx(2 * np.sqrt(np.mean(res)), rel=1e-5)
    assert best.two_sigma_measured == pytest.approx(2 * np.sqrt(np.mean(res) + 0.01), rel=1e-5)
    assert np.all(best.u <= 0.7 + 1e-7) and np.all(best.u >= -0.4 - 1e-7)
    assert np.max(best.u) == pytest.approx(0.7, abs=1e-6)  # a limit binds: not a plain projection


def test_best_achievable_honours_the_coupling_limits():
    rng = np.random.default_rng(4)
    m, n = 50, 10
    g = np.maximum(0.0, 1.0 - np.abs(np.arange(m)[:, None] / 5.0 - np.arange(n)[None, :] - 0.5) / 1.2)
    d = rng.normal(size=(2, m)) * 3.0
    free = best_achievable(d, g, 1.0)
    lim = ActuatorLimits(max_diff1=0.3, max_diff2=0.2, average_min=-0.05, average_max=0.05)
    tied = best_achievable(d, g, 1.0, lim)
    assert tied.two_sigma > free.two_sigma * 1.05
    for u in tied.u:
        assert lim.max_violation(u) <= 1e-6


SMALL = {"machine": {"n_zones": 16, "zone_width_mm": 60.0, "n_bins": 96},
         "scanner": {"noise_std": 0.05, "seed": 2},
         "disturbance": {"seed": 1, "smooth_std": 0.5, "smooth_correlation": 3.0, "edge_amplitude": 0.3},
         "limits": {"max_diff2": 1.0},
         "run": {"n_scans": 24, "dt": 2.0}, "control": {"start_scan": 2}}


def test_every_cd_run_reports_the_best_achievable_beside_the_achieved(tmp_path):
    cfg = {**SMALL, "control": {**SMALL["control"], "kind": "mpc"}}
    m = run_cd_config(cfg, tmp_path)
    row = pd.read_csv(tmp_path / "metrics.csv").iloc[0].to_dict()
    for key in ("two_sigma_after", "two_sigma_best_achievable", "ratio_to_best", "scan_variance_total"):
        assert key in row, key
    assert row["ratio_to_best"] == pytest.approx(row["two_sigma_after"] / row["two_sigma_best_achievable"])
    # Whatever the controller, its (feasible) actuators cannot beat the best feasible profile of each scan.
    assert row["ratio_to_best_static"] >= 1.0 - 1e-6
    # the causal limit adds what the loop cannot know (here: the noise it must average; no drift)
    assert row["two_sigma_best_achievable"] == pytest.approx(
        np.hypot(row["two_sigma_best_static"], row["two_sigma_best_unpredictable"]))
    assert 0 < row["two_sigma_best_unpredictable"] < 0.2 * row["two_sigma_best_static"]
    assert row["ratio_to_best"] >= 1.0
    assert m["scan_variance_md"] + m["scan_variance_cd"] + m["scan_variance_residual"] == pytest.approx(
        m["scan_variance_total"])
    assert (tmp_path / "best_achievable.png").stat().st_size > 10_000
    assert (tmp_path / "spatial.png").stat().st_size > 10_000
    assert 0.0 < m["robust_spatial_bandwidth"] <= 0.5
    # the measured profile's floor: the best plus what the open-loop gauge showed that was not the sheet's profile
    assert m["two_sigma_best_achievable_measured"] == pytest.approx(
        np.hypot(m["two_sigma_best_achievable"], m["two_sigma_measurement_error"]))
    assert m["two_sigma_measurement_error"] >= 0.5 * m["two_sigma_scanner_noise"] > 0
    # the fast predictions (the CD-MPC on its own model at the scan rate on the open-loop record; the
    # mode-by-mode linear one) against the simulated closed loop of this run
    assert abs(m["prediction_error"]) < 0.05 and abs(m["prediction_error_dynamic"]) < 0.05


def _mean_free_projector(g):
    """Projector onto range(J G) by the pseudo-inverse (independent of the SVD basis the library uses)."""
    jg = g - g.mean(axis=0, keepdims=True)
    return jg @ np.linalg.pinv(jg)


def test_unpredictable_variance_meets_its_closed_forms():
    """Averaging (no drift), Harris's minimum variance (no noise), the local-level model (phi = 1)."""
    rng = np.random.default_rng(5)
    m = 8
    g = rng.normal(size=(m, 3))
    proj = _mean_free_projector(g)
    dims = np.trace(proj)
    # no drift: each reachable direction known to noise^2 / n after n observations
    t = TemporalLimit(None, 0.9, 0.2, lead=2, first_scan=1)
    assert unpredictable_variance(g, t, [3, 6, 12]) == pytest.approx(0.04 * dims / m / np.array([1, 4, 10]))
    a = rng.normal(size=(m, m))
    q = 0.01 * a @ a.T  # a drift innovation not aligned with the reachable profiles
    for lead in (1, 3):
        # no noise, a long record: only the innovations over the lead are unknown
        got = unpredictable_variance(g, TemporalLimit(q, 0.5, 0.0, lead=lead), [4000])[0]
        assert got == pytest.approx(np.trace(proj @ q) * (1 - 0.25 ** lead) / 0.75 / m, rel=1e-3)
    # a random walk seen through noise: the local level model's steady state, one direction
    v = np.zeros(m)
    v[:2] = [1.0, -1.0]
    v /= np.linalg.norm(v)
    qq, r = 0.02, 0.01
    got = unpredictable_variance(np.outer(v, [1.0]) + 1.0, TemporalLimit(qq * np.outer(v, v), 1.0, 0.1), [300])[0]
    assert got * m == pytest.approx((qq + np.sqrt(qq * qq + 4 * qq * r)) / 2, rel=1e-6)


def test_unpredictable_variance_is_the_kalman_predictor_of_python_control():
    """Many bins at once: the decoupled filters against python-control's steady-state Kalman filter (dlqe)."""
    rng = np.random.default_rng(6)
    m, phi, noise = 7, 0.6, 0.15
    g = rng.normal(size=(m, 3))
    a = rng.normal(size=(m, m))
    q = 0.02 * a @ a.T
    _, p_prior, _ = ct.dlqe(phi * np.eye(m), np.eye(m), np.eye(m), q, noise ** 2 * np.eye(m))
    got = unpredictable_variance(g, TemporalLimit(q, phi, noise), [3000])[0]
    assert got == pytest.approx(np.trace(_mean_free_projector(g) @ p_prior) / m, rel=2e-3)
    with pytest.raises(ValueError, match="lead=2"):
        unpredictable_variance(g, TemporalLimit(q, phi, noise, lead=2), [1])
    with pytest.raises(ValueError, match="phi must be in"):
        TemporalLimit(q, 1.5, noise)


def test_drift_covariance_is_the_drift_profiles_covariance():
    proc = CDProcess(n_zones=8, n_bins=40)
    dist = CDDisturbance(drift_std=0.3, smooth_correlation=1.5, drift_time_constant=1e-3, seed=2)
    samples = dist.drift_profiles(proc.true_map, np.arange(1500.0))  # phi ~ 0: independent profiles
    cov = dist.drift_covariance(proc.true_map)
    assert np.mean(np.diag(cov)) == pytest.approx(0.09, rel=1e-12)
    assert np.abs(np.cov(samples.T, bias=True) - cov).max() < 0.1 * np.abs(cov).max()
    assert dist.drift_phi(20.0) == pytest.approx(np.exp(-20.0 / 1e-3))
    assert CDDisturbance().drift_covariance(proc.true_map) is None


def test_best_achievable_adds_the_unpredictable_part():
    rng = np.random.default_rng(7)
    m, n = 30, 6
    g = np.maximum(0.0, 1.0 - np.abs(np.arange(m)[:, None] / 5.0 - np.arange(n)[None, :] - 0.5) / 1.2)
    d = rng.normal(size=(4, m))
    t = TemporalLimit(0.001 * np.eye(m), 0.95, 0.1)
    best = best_achievable(d, g, 1.3, temporal=t, scans=np.arange(5, 9))
    unpred = unpredictable_variance(g * 1.3, t, np.arange(5, 9))
    assert best.two_sigma_static == pytest.approx(best_achievable(d, g, 1.3).two_sigma)
    assert best.two_sigma == pytest.approx(2 * np.sqrt(best.two_sigma_static ** 2 / 4 + unpred.mean()))
    assert best.two_sigma_unpredictable == pytest.approx(2 * np.sqrt(unpred.mean()))
    with pytest.raises(ValueError, match="scans must give the record index"):
        best_achievable(d, g, temporal=t)


def test_the_kalman_disturbance_model_takes_the_runs_statistics_unless_given():
    from papercd.app.cd import build_cd
    from papercd.app.config import ConfigError

    cfg = {**SMALL, "disturbance": {**SMALL["disturbance"], "drift_std": 0.15, "drift_time_constant": 900.0},
           "control": {**SMALL["control"], "kind": "mpc", "disturbance_model": "kalman", "drift_correlation": 2.0}}
    info = build_cd(cfg).info
    assert (info["disturbance_model"], info["drift_std"], info["drift_time_constant"]) == ("kalman", 0.15, 900.0)
    assert (info["drift_correlation"], info["model_noise_std"]) == (2.0, 0.05)
    with pytest.raises(ConfigError, match=r"control.tuning.*step disturbance model"):
        build_cd({**cfg, "control": {**cfg["control"], "tuning": "robust"}})


def test_the_ideal_causal_controller_reaches_the_limit_in_its_closed_forms():
    """A static profile seen exactly: the unconstrained projection's residual; a random walk seen exactly one scan
    late: the innovations (the profile moves by them between the observation and the record)."""
    from papercd.analysis.cd_performance import ideal_causal

    rng = np.random.default_rng(9)
    m, n, k = 30, 6, 12
    g = np.maximum(0.0, 1.0 - np.abs(np.arange(m)[:, None] / 5.0 - np.arange(n)[None, :] - 0.5) / 1.2)
    d = np.tile(rng.normal(size=m), (k, 1))
    static = ideal_causal(d, d, g, TemporalLimit(None, 1.0, 0.0), 4)
    assert static == pytest.approx(best_achievable(d[4:], g).two_sigma, rel=1e-6)
    steps = rng.normal(size=(k, m)) * 0.1
    walk = d + np.cumsum(steps, axis=0)
    q = 0.01 * np.eye(m)
    got = ideal_causal(walk, walk, g, TemporalLimit(q, 1.0, 0.0), 4)
    proj = _mean_free_projector(g)
    resid = [(np.eye(m) - proj) @ walk[j] + proj @ steps[j] for j in range(4, k)]
    assert got == pytest.approx(2 * np.sqrt(np.mean([np.var(e) for e in resid])), rel=1e-9)
