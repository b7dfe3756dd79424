"""Scanning gauge, MD/CD separation, bins-to-zones average, and a bump test through the scanner."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import curve_fit
from scipy.signal import lfilter

from papercd.plant.cd import CDDisturbance, CDProcess, SpatialResponse, ZoneMap, gorinevsky_response
from papercd.plant.disturbances import Ramp, Samples, Sine
from papercd.plant.scanner import MDCDSeparator, ScanningGauge, zone_average_matrix
from papercd.sim.cd_sim import simulate_cd

S = 20.0


class Scripted:
    """A 'controller' that plays a fixed actuator profile from a given scan on (bump tests)."""

    def __init__(self, profile: np.ndarray, from_step: int) -> None:
        self.ts, self.profile, self.from_step = S, np.asarray(profile, float), from_step

    def reset(self, u0):
        self.k, self.u0 = 0, np.broadcast_to(u0, self.profile.shape).astype(float)

    def step(self, cd):
        self.k += 1
        return self.profile.copy() if self.k >= self.from_step else self.u0.copy()


# ----------------------------------------------------------------------------- gauge
def test_sample_offsets_follow_the_diagonal_path():
    g = ScanningGauge(400, S)
    np.testing.assert_allclose(g.sample_offsets(0), np.arange(400) / 400 * S)
    b = ScanningGauge(400, S, bidirectional=True)
    np.testing.assert_allclose(b.sample_offsets(1), (399 - np.arange(400)) / 400 * S)
    np.testing.assert_allclose(b.sample_offsets(2), g.sample_offsets(0))


def test_noise_is_white_seeded_and_restarts_on_reset():
    g = ScanningGauge(2000, S, noise_std=0.2, seed=3)
    a = np.array([g.noise() for _ in range(50)])
    assert a.std() == pytest.approx(0.2, rel=0.02)
    assert abs(np.corrcoef(a[:, 1:].ravel(), a[:, :-1].ravel())[0, 1]) < 0.02
    g.reset()
    np.testing.assert_array_equal(g.noise(), a[0])
    with pytest.raises(ValueError, match="noise_std"):
        ScanningGauge(10, S, noise_std=-1.0)


# ----------------------------------------------------------------------------- MD/CD separation
def _md_only(md, method, n_scans=12, m=200):
    proc = CDProcess(n_zones=20, n_bins=m)
    res = simulate_cd(proc, None, n_scans, gauge=ScanningGauge(m, S), separator=MDCDSeparator(method, 1.0, S),
                      disturbance=CDDisturbance(md=md), dt=S / m)
    return res


def test_mean_removal_leaves_exactly_the_tilt_of_an_md_ramp():
    # Closed form: a ramp of slope c sampled along the scan path t0 + j/M S leaves the tilt
    # c S (j/M - (M-1)/(2M)) after the scan mean is removed.
    slope, m = 0.01, 200
    res = _md_only(Ramp(0.0, slope), "mean", m=m)
    j = np.arange(m)
    tilt = slope * S * (j / m - (m - 1) / (2 * m))
    for k in range(res.n_scans):
        np.testing.assert_allclose(res.cd_raw[k], tilt, atol=1e-10)


def test_trend_separation_removes_an_md_ramp_exactly():
    res = _md_only(Ramp(0.0, 0.01), "trend")
    assert np.max(np.abs(res.cd_raw[1:])) < 1e-10  # from the second scan (a slope needs two means)


def test_mean_removal_removes_md_steps_between_scans_exactly():
    m, n_scans = 200, 10
    t = (S / m) * np.arange(n_scans * m + 1)
    level = np.where(t < 3 * S, 0.0, 1.0) + np.where(t < 7 * S, 0.0, -0.4)  # changes at scan boundaries
    res = _md_only(Samples(level), "mean", n_scans=n_scans, m=m)
    assert np.max(np.abs(res.cd_raw)) < 1e-12
    np.testing.assert_allclose(res.md_estimate, [0, 0, 0, 1, 1, 1, 1, 0.6, 0.6, 0.6])


def test_separation_removes_a_pure_md_variation():
    # A 10-minute MD sine (amplitude 0.5 g/m^2): the mean leaves a tilt of about the change during a
    # scan, the causal trend leaves a residue of the order of A (omega S)^2.
    amp, period = 0.5, 600.0
    md = Sine(amp, period)
    mean = _md_only(md, "mean", n_scans=30)
    trend = _md_only(md, "trend", n_scans=30)
    md_2sigma = 2 * amp / np.sqrt(2)
    ws = 2 * np.pi / period * S
    r_mean = mean.two_sigma("measured")[1:].max()
    r_trend = trend.two_sigma("measured")[1:].max()
    # at the steepest point the scan sees a linear tilt of range A w S: 2-sigma = A w S / sqrt(3)
    assert r_mean == pytest.approx(amp * ws / np.sqrt(3), rel=0.02)
    assert r_trend < amp * ws**2
    assert r_trend < 0.02 * md_2sigma < r_mean


def test_exponential_filter_is_the_first_order_recursion():
    rng = np.random.default_rng(0)
    scans = rng.normal(size=(15, 50))
    off = np.arange(50) / 50 * S
    sep = MDCDSeparator("mean", 0.3, S)
    out = np.array([sep.update(s, off)[0] for s in scans])
    raw = scans - scans.mean(axis=1, keepdims=True)
    # y[k] = 0.3 x[k] + 0.7 y[k-1], started at y[0] = x[0]
    ref, _ = lfilter([0.3], [1, -0.7], raw[1:], axis=0, zi=0.7 * raw[:1])
    np.testing.assert_allclose(out[1:], ref, atol=1e-12)
    np.testing.assert_allclose(out[0], raw[0])
    assert sep.filter_delay_scans == pytest.approx(0.7 / 0.3)
    with pytest.raises(ValueError, match="filter_factor"):
        MDCDSeparator("mean", 0.0, S)
    with pytest.raises(ValueError, match="method"):
        MDCDSeparator("median", 1.0, S)


def test_invalid_bins_take_no_part_and_the_filter_holds_them():
    """A scan with NaN bins separates as the scan of its valid bins alone; the filter keeps those bins' values.

    Before, one NaN bin made the scan mean NaN and so every bin's filtered value NaN for good: a CD
    controller then held every zone on every later scan.
    """
    rng = np.random.default_rng(2)
    scans = 66 + rng.normal(size=(6, 40))
    off = np.linspace(0, S, 40, endpoint=False)
    bad = np.zeros(40, bool)
    bad[[0, 1, 17]] = True
    scans[3, bad] = np.nan
    scans[3, 5] = np.inf
    ok = np.isfinite(scans[3])
    a = MDCDSeparator("trend", 0.5, S)
    b = MDCDSeparator("trend", 0.5, S)  # the reference: the valid bins of scan 3 alone
    outs = []
    for k in range(6):
        if k == 3:
            cd_ref, md_ref, mean_ref = b.separate(scans[3, ok], off[ok])
            cd, md, mean = a.separate(scans[3], off)
            assert mean == mean_ref and np.array_equal(cd[ok], cd_ref) and np.isnan(cd[~ok]).all()
            assert np.array_equal(md[ok], md_ref)
        before = None if a._filtered is None else a._filtered.copy()
        outs.append(a.update(scans[k], off)[0])
        if k == 3:
            np.testing.assert_array_equal(outs[-1][~ok], before[~ok])  # the missing bins hold their value
            np.testing.assert_array_equal(outs[-1][ok], before[ok] + 0.5 * (cd_ref - before[ok]))
        elif k < 3:
            b.update(scans[k], off)  # the same trend as a's up to scan 3
    assert np.isfinite(np.array(outs)).all()
    none = MDCDSeparator("trend", 0.5, S)
    none.update(scans[0], off)
    kept = none._filtered.copy()
    out = none.update(np.full(40, np.nan), off)[0]  # no valid bin: trend and filter untouched
    assert none._prev_mean == float(np.mean(scans[0])) and np.array_equal(out, kept)


# ----------------------------------------------------------------------------- bins to zones
def test_zone_average_weights():
    mp = ZoneMap(boundaries=np.array([0.0, 4.0, 8.0, 10.5, 12.0]), n_bins=12, bin_width_mm=1.0)
    w = zone_average_matrix(mp)
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    np.testing.assert_allclose(w[0, :4], 0.25)
    np.testing.assert_allclose(w[2, 8:11], np.array([1.0, 1.0, 0.5]) / 2.5)
    np.testing.assert_allclose(w[3, 10:12], np.array([0.5, 1.0]) / 1.5)


def test_zone_average_with_edge_zones_off_the_sheet():
    mp = ZoneMap(boundaries=np.array([-6.0, -2.0, 2.0, 6.0, 10.0]), n_bins=8, bin_width_mm=1.0)
    w = zone_average_matrix(mp, "none")
    assert np.all(np.isnan(w[0]))  # wholly off the sheet: no measurement
    np.testing.assert_allclose(w[1, :2], 0.5)  # only its on-sheet half is averaged
    wm = zone_average_matrix(mp, "mean")
    np.testing.assert_allclose(wm.sum(axis=1), 1.0)
    y = np.arange(8.0)
    # mean padding: the off-sheet bins hold the edge value 0
    assert (wm @ y)[0] == pytest.approx(0.0)
    assert (wm @ y)[1] == pytest.approx((0 + 0 + 0 + 1) / 4)


# ----------------------------------------------------------------------------- bump test
def test_bump_test_recovers_response_shape_and_centre_through_the_scanner():
    response = SpatialResponse(width=2.3, attenuation=6.0, divergence=0.2)
    proc = CDProcess(n_zones=40, n_bins=400, zone_width_mm=60.0, sheet_width_mm=2300.0, edge_shrinkage_ratio=2.0,
                     response=response, shift_mm=17.0)  # the true map is off by 17 mm
    zone, size = 17, 2.0
    bump = np.zeros(40)
    bump[zone] = size
    gauge = ScanningGauge(400, S, noise_std=0.03, seed=5)
    res = simulate_cd(proc, Scripted(bump, 1), 16, gauge=gauge, separator=MDCDSeparator("trend", 1.0, S),
                      disturbance=CDDisturbance(smooth_std=0.3, md=Sine(0.2, 400.0), seed=1), control_start=2)
    # before: scans 0-2; the move is applied from scan 3 and fully seen from scan 4 (delay 8 s + path)
    profile = res.cd_raw[5:].mean(axis=0) - res.cd_raw[:3].mean(axis=0)
    x = np.arange(400) + 0.5
    sp = proc.true_map.mean_spacing

    def model(x, g, c, w, a, d, off):
        return gorinevsky_response(x, c, g, w, a, d) + off

    c0 = proc.model_map.centres[zone]  # start from the controller's (wrong) map
    p, _ = curve_fit(model, x, profile, p0=[1.0, c0, 2.0 * sp, 7.0, 0.15, 0.0],
                     bounds=([0, c0 - 10, 0.5 * sp, 0.5, 0.0, -1], [10, c0 + 10, 5 * sp, 30, 0.45, 1]))
    g_fit, c_fit, w_fit, a_fit, d_fit, _ = p
    peak = g_fit * SpatialResponse(w_fit / sp, a_fit, d_fit).peak()
    assert c_fit == pytest.approx(proc.true_map.centres[zone], abs=0.15)  # the true centre, not the model's
    assert abs(proc.true_map.centres[zone] - c0) == pytest.approx(17.0 / proc.bin_width_mm)
    assert w_fit / sp == pytest.approx(2.3, rel=0.03)
    assert peak == pytest.approx(1.14 * size, rel=0.03)  # the zone's own peak carries K
    assert a_fit == pytest.approx(6.0, rel=0.25)
    assert d_fit == pytest.approx(0.2, abs=0.05)
