"""The paper's eq. (18) against the algebra of eqs. (5), (14), (16), (17), symbolically (sympy).

The report's claim C22 checks it numerically (papercd.report.misreadings.eq18_check); here the
derivation is done by a computer algebra system, independently of that code.
"""

import numpy as np
import pytest
import sympy as sp

import papercd as pc
from papercd.report.misreadings import eq18_check


def test_eq18_right_hand_side_lacks_the_factor_pm_plus_one():
    s, b0, k1, wo, P, Gm, r, yp, u = sp.symbols("s b0 k1 w_o P_m G_m1 r y_p u")
    D = (s + wo) ** 2
    yfb = yp / (P + 1) + P / (P + 1) * Gm * u  # eq. (14), the weighted feedback
    z1 = (2 * wo * s + wo**2) / D * yfb + b0 * s / D * u  # eq. (16) without the y_d term
    z2 = wo**2 * s / D * yfb - wo**2 * b0 / D * u  # eq. (17), with the observer's sign of the u term
    derived = sp.solve(sp.Eq(b0 * u, k1 * (r - z1) - z2), u)[0]  # the control law, eq. (5)
    N = (2 * k1 * wo + wo**2) * s + k1 * wo**2
    frac = D / (b0 * (s**2 + (k1 + 2 * wo) * s) * (P + 1) + N * P * Gm)
    printed = frac * (k1 * r - N / (D * (P + 1)) * yp)  # eq. (18) as printed (y_d = 0)
    corrected = frac * (P + 1) * (k1 * r - N / (D * (P + 1)) * yp)
    assert sp.simplify(derived - corrected) == 0
    assert sp.simplify(derived / printed - (P + 1)) == 0
    # with the printed sign of eq. (17) the denominator would differ: that is not eq. (18)'s
    z2_printed = wo**2 * s / D * yfb + wo**2 * b0 / D * u
    other = sp.solve(sp.Eq(b0 * u, k1 * (r - z1) - z2_printed), u)[0]
    assert sp.simplify(other - corrected) != 0


@pytest.mark.parametrize("s", [0.3 + 0.7j, 0.01 + 3.0j])
def test_numeric_check_agrees_with_the_symbolic_one(s):
    c = eq18_check(2 * 1.14 / 2.43, 1.96, 6.272, 6.58, pc.FOPDT(1.14, 2.43, 8.0), s)
    assert c["ratio_r"] == pytest.approx(c["one_over_p1"], rel=1e-12)
    assert c["ratio_y"] == pytest.approx(c["one_over_p1"], rel=1e-12)
    assert abs(c["one_over_p1"] - 1) > 0.1  # the slip is not a rounding: P_m is far from 0
    assert np.isfinite(abs(c["derived_r"]))
