"""The joint least-squares MD/CD separation (``MDCDSeparator(method="fit")``) against closed forms and an
independent fit."""

from __future__ import annotations

import numpy as np
import pytest

from papercd.app.cd import build_cd
from papercd.plant.scanner import MDCDSeparator, ScanningGauge

S = 20.0


def _scans(md, cd, n_scans, m, bidirectional=False, noise=0.0, seed=0):
    """Scans of a fixed CD profile plus the MD function ``md(t)`` at each bin's own time."""
    g = ScanningGauge(m, S, bidirectional=bidirectional)
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_scans):
        off = g.sample_offsets(k)
        out.append((cd + md(k * S + off) + noise * rng.standard_normal(m), off))
    return out


@pytest.mark.parametrize("bidirectional", [False, True])
@pytest.mark.parametrize(("scans", "degree"), [(2, 1), (3, 2), (5, 3)])
def test_fit_recovers_the_cd_profile_of_an_md_polynomial_exactly(bidirectional, scans, degree):
    # closed form: MD a polynomial of the fit's degree, CD fixed, no noise -> the CD profile exactly
    m = 40
    rng = np.random.default_rng(1)
    cd = rng.standard_normal(m)
    coef = rng.standard_normal(degree + 1) * np.array([1.0, 1e-2, 1e-4, 1e-6][: degree + 1])
    sep = MDCDSeparator("fit", 1.0, S, scans, degree)
    for k, (y, off) in enumerate(_scans(lambda t: np.polyval(coef[::-1], t), cd, scans + 3, m, bidirectional)):
        sep.update(y, off)
        if k >= degree:  # the window holds enough scans for the full degree
            np.testing.assert_allclose(sep.last_raw, cd - cd.mean(), atol=1e-9)


def test_trend_leaves_a_tilt_of_a_quadratic_md_that_fit_removes():
    # the two-scan slope lags a curving MD: "trend" leaves a tilt, "fit" with degree 2 none
    m = 50
    cd = np.zeros(m)
    trend, fit = MDCDSeparator("trend", 1.0, S), MDCDSeparator("fit", 1.0, S, 3, 2)
    for y, off in _scans(lambda t: 1e-4 * t ** 2, cd, 5, m):
        trend.update(y, off)
        fit.update(y, off)
    # closed form of the leak, md = c t^2, x = t - (the scan's mean time): the backward slope lags md' there by
    # c S, and a line cannot take the curvature, so what is left is c S x + c (x^2 - mean x^2)
    c = 1e-4
    off = ScanningGauge(m, S).sample_offsets(0)
    x = off - off.mean()
    np.testing.assert_allclose(trend.last_raw, c * S * x + c * (x ** 2 - np.mean(x ** 2)), atol=1e-9)
    np.testing.assert_allclose(fit.last_raw, 0.0, atol=1e-9)


def test_fit_with_two_scans_and_degree_one_is_the_trend_on_a_forward_scan():
    # unidirectional: the joint fit over two scans gives the slope (m_k - m_{k-1}) / S of "trend"
    rng = np.random.default_rng(2)
    a, b = MDCDSeparator("trend", 0.5, S), MDCDSeparator("fit", 0.5, S, 2, 1)
    off = ScanningGauge(30, S).sample_offsets(0)
    for _ in range(4):
        y = rng.standard_normal(30)
        fa, _ = a.update(y, off)
        fb, _ = b.update(y, off)
        np.testing.assert_allclose(fb, fa, atol=1e-12)


def _reference(window, degree):
    """Independent fit: least squares over every valid bin of the window, unknowns the CD value of each bin and
    the MD polynomial's coefficients (the constant in the CD values), then the last scan minus the fitted MD."""
    n = len(window)
    m = window[0][0].size
    rows, rhs = [], []
    for i, (y, off) in enumerate(window):
        t = off - (n - 1 - i) * S
        for j in np.flatnonzero(np.isfinite(y)):
            r = np.zeros(m + degree)
            r[j] = 1.0
            r[m:] = t[j] ** np.arange(1, degree + 1)
            rows.append(r)
            rhs.append(y[j])
    sol, *_ = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)
    y, off = window[-1]
    cd = y - (off[:, None] ** np.arange(1, degree + 1)) @ sol[m:]
    ok = np.isfinite(cd)
    return cd - cd[ok].mean()


def test_fit_matches_an_independent_least_squares_with_invalid_bins_left_out():
    m, scans, degree = 16, 4, 2
    rng = np.random.default_rng(3)
    data = _scans(lambda t: 0.3 * np.sin(2 * np.pi * t / 300.0), rng.standard_normal(m), 7, m,
                  bidirectional=True, noise=0.1, seed=4)
    data[5][0][[2, 9]] = np.nan  # invalid bins: in a past scan of the window ...
    data[6][0][[4]] = np.nan  # ... and in the last one
    sep = MDCDSeparator("fit", 1.0, S, scans, degree)
    for y, off in data:
        sep.update(y, off)
    ref = _reference(data[-scans:], degree)
    assert np.isnan(sep.last_raw[4])
    np.testing.assert_allclose(sep.last_raw, ref, atol=1e-10)  # NaN at the same bins (assert_allclose checks it)


@pytest.mark.parametrize(("kw", "name"), [({"fit_scans": 1}, "fit_scans"), ({"fit_scans": 51}, "fit_scans"),
                                          ({"fit_degree": 0}, "fit_degree"), ({"fit_degree": 6}, "fit_degree"),
                                          ({"fit_scans": 3, "fit_degree": 3}, "fit_degree"),
                                          ({"fit_scans": 2.5}, "fit_scans")])
def test_fit_settings_out_of_range_are_refused_by_name(kw, name):
    with pytest.raises(ValueError, match=name):
        MDCDSeparator("fit", 1.0, S, **kw)


def test_scanner_table_selects_the_fit():
    cfg = {"machine": {"n_zones": 8, "zone_width_mm": 70.0, "n_bins": 40, "sheet_width_mm": 560.0},
           "scanner": {"separation": "fit", "fit_scans": 5, "fit_degree": 3},
           "control": {"kind": "pi"}, "run": {"n_scans": 4}}
    sep = build_cd(cfg).separator
    assert (sep.method, sep.fit_scans, sep.fit_degree) == ("fit", 5, 3)
