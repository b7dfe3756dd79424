"""The CD process: response shape, interaction matrix, mapping, padding, disturbances."""

from __future__ import annotations

import numpy as np
import pytest

from papercd.plant.cd import (CDDisturbance, CDProcess, SpatialResponse, ZoneMap, gorinevsky_response,
                              interaction_matrix, pad_profile, padding_matrix)
from papercd.plant.disturbances import Sine


def uniform_map(n_zones: int, bins_per_zone: int) -> ZoneMap:
    """No shrinkage, no offsets: zone i covers bins [i p, (i + 1) p)."""
    return ZoneMap.from_geometry(n_zones, 50.0, n_zones * bins_per_zone, n_zones * 50.0)


# ----------------------------------------------------------------------------- response shape
def test_shape_matches_the_spec_formula_and_has_unit_peak():
    r = SpatialResponse(width=2.2, attenuation=7.0, divergence=0.15)
    x = np.linspace(-10, 10, 20001)
    w, a, d = 2.2 * 4.0, 7.0, 0.15
    raw = 0.5 * (np.exp(-a * ((x - d * w) / w) ** 2) * np.cos(np.pi * (x - d * w) / w)
                 + np.exp(-a * ((x + d * w) / w) ** 2) * np.cos(np.pi * (x + d * w) / w))
    b = r.evaluate(x, 0.0, 4.0)
    np.testing.assert_allclose(b, raw / raw.max(), rtol=1e-6, atol=1e-9)
    assert abs(b.max() - 1.0) < 1e-6
    np.testing.assert_allclose(b, b[::-1], atol=1e-12)  # even
    np.testing.assert_allclose(gorinevsky_response(x, 1.5, 2.0, w, a, d), 2.0 * gorinevsky_response(x - 1.5, 0, 1, w, a, d))


def test_two_humped_shape_peak_is_off_centre():
    # A large divergence splits the response; the peak is then not at the centre.
    r = SpatialResponse(width=2.0, attenuation=7.0, divergence=0.45)
    x = np.linspace(-20, 20, 400001)
    b = r.evaluate(x, 0.0, 5.0)
    assert abs(b.max() - 1.0) < 1e-6
    assert b[x.size // 2] < 0.999


def test_support_bounds_the_response():
    r = SpatialResponse()
    h = r.support(6.0, tol=1e-9)
    x = np.linspace(h, 3 * h, 1000)
    assert np.max(np.abs(r.evaluate(x, 0.0, 6.0))) < 1e-9


@pytest.mark.parametrize("bad", [dict(width=0), dict(attenuation=-1), dict(divergence=0.5)])
def test_response_rejects_bad_parameters(bad):
    with pytest.raises(ValueError, match="response"):
        SpatialResponse(**bad)


# ----------------------------------------------------------------------------- interaction matrix
def test_interaction_matrix_is_toeplitz_away_from_the_edges():
    # One bin per zone: literally Toeplitz. Four bins per zone: shift-invariant with stride 4.
    r = SpatialResponse()
    g = interaction_matrix(uniform_map(40, 1), r)
    inner = slice(8, 32)
    sub = g[inner, inner]
    np.testing.assert_allclose(sub[1:, 1:], sub[:-1, :-1], atol=1e-12)
    g4 = interaction_matrix(uniform_map(40, 4), r)
    np.testing.assert_allclose(g4[40:120, 11:30], g4[44:124, 12:31], atol=1e-12)
    # ... and not at the edge with "none" padding: the edge column is cut by the sheet edge and keeps
    # its peak sample plus one side of an even response, (interior sum + peak sample) / 2
    assert g[:, 0].sum() == pytest.approx(0.5 * (g[:, 20].sum() + g[20, 20]), rel=1e-12)
    assert g[:, 0].sum() < 0.9 * g[:, 20].sum()


@pytest.mark.parametrize("divergence", [0.0, 0.15, 0.3])
def test_spatial_frequency_response_matches_the_dft_of_the_shape(divergence):
    # Independent reference: the closed-form Fourier transform B(nu) of the continuous shape,
    # aliased by Poisson summation, is the DFT of its samples at the zone spacing, i.e. the
    # eigenvalues of the circulant approximation of G (one bin per zone, spacing 1).
    r = SpatialResponse(width=2.3, attenuation=7.0, divergence=divergence)
    n = 64
    g = interaction_matrix(uniform_map(n, 1), r)
    row = g[n // 2]  # interior row: b sampled at integer offsets
    circ = np.array([row[(n // 2 + k) % n] for k in range(n)])  # periodised, first column of the circulant
    dft = np.fft.fft(circ).real
    nu = np.fft.fftfreq(n)
    ref = sum(r.spatial_frequency_response(nu + k, 1.0) for k in range(-4, 5))
    np.testing.assert_allclose(dft, ref, atol=1e-6)
    # G acting on an interior sinusoid scales it by lambda(nu)
    for m in (3, 9, 20):
        u = np.cos(2 * np.pi * m / n * np.arange(n))
        lam = ref[m]
        np.testing.assert_allclose((g @ u)[16:48], lam * u[16:48], atol=1e-6)


def test_interaction_matrix_sparse_equals_dense():
    m = uniform_map(20, 3)
    r = SpatialResponse()
    np.testing.assert_array_equal(interaction_matrix(m, r, sparse=True).toarray(), interaction_matrix(m, r))
    assert interaction_matrix(m, r, sparse=True).nnz < 0.5 * 60 * 20  # banded


# ----------------------------------------------------------------------------- mapping
def test_uniform_shrinkage_map_closed_form():
    n, zw, m = 10, 100.0, 200
    mp = ZoneMap.from_geometry(n, zw, m, 0.95 * n * zw)
    bw = 0.95 * n * zw / m
    np.testing.assert_allclose(mp.boundaries, 0.95 * zw * np.arange(n + 1) / bw, atol=1e-9)
    assert mp.boundaries[-1] == pytest.approx(m)


def test_edge_shrinkage_narrows_the_edge_zones_and_keeps_the_sheet():
    mp = ZoneMap.from_geometry(50, 70.0, 400, 3360.0, edge_shrinkage_ratio=3.0)
    w = mp.widths
    assert mp.boundaries[0] == pytest.approx(0.0, abs=1e-9) and mp.boundaries[-1] == pytest.approx(400.0)
    assert w[0] < w[25] and w[-1] < w[25]
    # local shrinkage s(xi) = s_c (1 + (r - 1) xi^2), mean 4 %: edge shrinkage s_c r
    s_c = 0.04 / (1 + 2.0 / 3.0)
    assert 1 - w[0] * mp.bin_width_mm / 70.0 == pytest.approx(s_c * 3.0, rel=0.05)
    assert 1 - w[25] * mp.bin_width_mm / 70.0 == pytest.approx(s_c, rel=0.05)


def test_edge_offsets_put_edge_zones_partly_off_the_sheet():
    mp = ZoneMap.from_geometry(20, 50.0, 100, 900.0, low_offset_mm=50.0, high_offset_mm=25.0)
    assert mp.boundaries[0] < 0 and mp.boundaries[1] == pytest.approx(0.0, abs=1e-9)
    assert mp.boundaries[-1] > 100


def test_misalignment_shift_and_shrinkage_error():
    mp = ZoneMap.from_geometry(20, 50.0, 100, 960.0)
    sh = mp.misaligned(shift_mm=24.0)
    np.testing.assert_allclose(sh.centres - mp.centres, 24.0 / mp.bin_width_mm)
    se = mp.misaligned(shrinkage_error=0.02)
    np.testing.assert_allclose(se.centres - 50.0, (mp.centres - 50.0) * 0.98)


@pytest.mark.parametrize("kwargs, match", [
    (dict(n_zones=301), "n_zones"), (dict(n_bins=2001), "n_bins"), (dict(padding="mirror"), "padding"),
    (dict(sheet_width_mm=5000.0), "stretch"), (dict(zone_width_mm=-1.0), "zone_width_mm")])
def test_process_rejects_bad_configuration(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CDProcess(**kwargs)


def test_process_replace_rejects_unknown_fields():
    p = CDProcess(n_zones=8, n_bins=32)
    assert p.replace(shift_mm=5.0).true_map.centres[0] > p.true_map.centres[0]
    with pytest.raises(TypeError, match="colour"):
        p.replace(colour="red")


# ----------------------------------------------------------------------------- padding
def test_padding_matrix_formulas():
    x = np.array([3.0, 5.0, 4.0, 7.0, 6.0])
    np.testing.assert_allclose(pad_profile(x, 2, "mean"), [3, 3, 3, 5, 4, 7, 6, 6, 6])
    np.testing.assert_allclose(pad_profile(x, 2, "linear"), [-1, 1, 3, 5, 4, 7, 6, 5, 4])
    np.testing.assert_allclose(pad_profile(x, 2, "reflection"), [2, 1, 3, 5, 4, 7, 6, 5, 8])
    p = pad_profile(x, 1, "none")
    assert np.isnan(p[0]) and np.isnan(p[-1]) and np.all(p[1:-1] == x)
    assert padding_matrix(5, 2, "none")[:2].sum() == 0
    with pytest.raises(ValueError, match="padding"):
        padding_matrix(5, 1, "wrap")


def test_mean_padding_gives_edge_zones_a_whole_response():
    mp = uniform_map(30, 4)
    r = SpatialResponse()
    flat_none = interaction_matrix(mp, r, padding="none") @ np.ones(30)
    flat_mean = interaction_matrix(mp, r, padding="mean") @ np.ones(30)
    interior = flat_none[40:80].mean()
    assert flat_none[0] < 0.75 * interior  # cut at the edge
    np.testing.assert_allclose(flat_mean, interior, rtol=0.03)  # as if the beam went on


@pytest.mark.parametrize("mode", ["linear", "reflection"])
def test_linear_and_reflection_padding_continue_a_linear_profile(mode):
    # Reference: a longer beam (6 extra zones each side) carrying the extended line, cropped to the sheet.
    n, p = 24, 4
    r = SpatialResponse()
    u = 1.0 + 0.1 * np.arange(n)
    g = interaction_matrix(uniform_map(n, p), r, padding=mode)
    ext = 6
    big = ZoneMap(boundaries=np.arange(-ext, n + ext + 1) * float(p), n_bins=n * p, bin_width_mm=1.0)
    u_big = 1.0 + 0.1 * np.arange(-ext, n + ext)
    ref = interaction_matrix(big, r) @ u_big
    np.testing.assert_allclose(g @ u, ref, atol=1e-6)


# ----------------------------------------------------------------------------- disturbances
def test_disturbance_is_seeded_and_its_parts_are_independent():
    mp = ZoneMap.from_geometry(32, 70.0, 256, 2150.0)
    a = CDDisturbance(smooth_std=0.5, seed=4).static_profile(mp)
    b = CDDisturbance(smooth_std=0.5, seed=4).static_profile(mp)
    c = CDDisturbance(smooth_std=0.5, seed=5).static_profile(mp)
    np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(a - c)) > 0.1
    assert a.std() == pytest.approx(0.5, rel=1e-9) and abs(a.mean()) < 1e-12
    with_streaks = CDDisturbance(smooth_std=0.5, streaks=3, streak_amplitude=1.0, seed=4).static_profile(mp)
    resid = with_streaks - a  # the streaks alone: three narrow bumps of height 1
    assert np.sum(np.abs(resid) > 0.5) <= 3 * 4 and np.max(np.abs(resid)) == pytest.approx(1.0, abs=0.2)


def test_edge_effect_and_explicit_profile():
    mp = ZoneMap.from_geometry(16, 50.0, 80, 800.0)
    x = mp.bin_centres() * mp.bin_width_mm
    d = CDDisturbance(edge_amplitude=0.8, edge_width_mm=60.0, profile=np.full(80, 0.1)).static_profile(mp)
    np.testing.assert_allclose(d, 0.1 + 0.8 * (np.exp(-x / 60) + np.exp(-(800 - x) / 60)))
    with pytest.raises(ValueError, match="bins"):
        CDDisturbance(profile=np.ones(10)).static_profile(mp)


def test_drift_is_stationary_first_order():
    mp = ZoneMap.from_geometry(16, 50.0, 80, 800.0)
    dr = CDDisturbance(drift_std=0.3, drift_time_constant=100.0, seed=2)
    t = 20.0 * np.arange(4000)
    p = dr.drift_profiles(mp, t)
    assert p.std() == pytest.approx(0.3, rel=0.1)
    lag1 = np.mean(p[1:] * p[:-1]) / np.mean(p * p)
    assert lag1 == pytest.approx(np.exp(-20.0 / 100.0), abs=0.03)


def test_md_variation_samples_a_signal():
    d = CDDisturbance(md=Sine(0.3, 300.0))
    t = np.linspace(0, 600, 61)
    np.testing.assert_allclose(d.md_samples(t), 0.3 * np.sin(2 * np.pi * t / 300))
    assert CDDisturbance().md_samples(t) is None
