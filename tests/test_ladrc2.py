"""Second-order linear ADRC against closed forms, and the three ESO discretisations.

* the continuous linear form against the analytic controller and loop transfer
  functions (derived by hand: docs/controllers.md, "LADRC2"), evaluated with
  python-control's frequency response;
* the discrete observer gains place every ESO pole where each
  discretisation says (characteristic polynomials, independent of the code's
  gain formulas);
* the discrete forms approach the continuous one as ts -> 0, and the three
  discretisations' loops differ in the way docs/controllers.md states (only
  the current observer answers ``y(k)`` at once; the Euler form's ESO leaves
  the unit circle for ``wo ts > 2``);
* a delay-free first-order process is controlled without offset.
"""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

import papercd as pc
from papercd.analysis import loop_response, margins

K, T, L = 1.14, 2.43, 8.0
PLANT = pc.FOPDT(K, T, L)


def cfb_closed_form(s, b0, wc, wo):
    """C_fb(s) of the continuous second-order LADRC, derived by hand (docs/controllers.md, "LADRC2")."""
    num = (3 * wc**2 * wo + 6 * wc * wo**2 + wo**3) * s**2 + (3 * wc**2 * wo**2 + 2 * wc * wo**3) * s \
        + wc**2 * wo**3
    den = b0 * s * (s**2 + (2 * wc + 3 * wo) * s + wc**2 + 6 * wc * wo + 3 * wo**2)
    return num / den


def cr_closed_form(s, b0, wc, wo):
    """C_r(s): the setpoint part, wc^2 (s + wo)^3 / (b0 s (s^2 + ...))."""
    return wc**2 * (s + wo) ** 3 / (b0 * s * (s**2 + (2 * wc + 3 * wo) * s + wc**2 + 6 * wc * wo + 3 * wo**2))


PARAMS = [(K / (T * L), 0.15, 0.6), (0.94, 0.4, 1.3), (5.0, 2.0, 20.0)]


@pytest.mark.parametrize("b0,wc,wo", PARAMS)
def test_continuous_linear_form_equals_closed_form(b0, wc, wo):
    c = pc.LADRC2(b0, wc, wo, ts=0.01)
    sys = c.linear_form().continuous
    w = np.logspace(-3, 2, 60)
    resp = ct.frequency_response(sys, w)
    fr = np.asarray(resp.complex).reshape(sys.noutputs, sys.ninputs, w.size)
    s = 1j * w
    np.testing.assert_allclose(-fr[0, 1], cfb_closed_form(s, b0, wc, wo), rtol=1e-9)
    np.testing.assert_allclose(fr[0, 0], cr_closed_form(s, b0, wc, wo), rtol=1e-9)


@pytest.mark.parametrize("b0,wc,wo", PARAMS)
def test_loop_transfer_function_equals_closed_form_with_exact_delay(b0, wc, wo):
    # L(jw) = C_fb(jw) K e^{-jwl} / (T jw + 1), the exact dead time, from the analysis layer
    c = pc.LADRC2(b0, wc, wo, ts=0.01)
    w = np.logspace(-2, 1, 50)
    lr = loop_response(PLANT, c, w)
    s = 1j * w
    g = K * np.exp(-s * L) / (T * s + 1)
    np.testing.assert_allclose(lr.L[0], cfb_closed_form(s, b0, wc, wo) * g, rtol=1e-9)


@pytest.mark.parametrize("disc", ["current", "predictive", "euler"])
def test_discrete_form_approaches_continuous_closed_form(disc):
    b0, wc, wo = 0.94, 0.4, 1.3
    c = pc.LADRC2(b0, wc, wo, ts=1e-4, discretization=disc)
    w = np.logspace(-2, 0.5, 20)
    cr, cy = c.linear_form().frequency_response(w, discrete=True)
    np.testing.assert_allclose(-cy, cfb_closed_form(1j * w, b0, wc, wo), rtol=2e-3)


def test_observer_poles_of_each_discretisation():
    # the characteristic polynomial of the ESO error dynamics, from the matrices of the
    # discretised extended plant: current/predictive (I - l C) Ad -> (z - exp(-wo ts))^3,
    # Euler I + ts (A - L C) -> (z - (1 - wo ts))^3
    from papercd.control._eso import eso_gains

    for ts, wo in ((0.1, 1.3), (0.01, 20.0), (0.5, 0.3)):
        ad = np.array([[1, ts, ts**2 / 2], [0, 1, ts], [0, 0, 1]])
        c = np.array([1.0, 0, 0])
        l = np.array([float(np.ravel(g)[0]) for g in eso_gains(2, np.array([wo]), ts, "current")])
        np.testing.assert_allclose(np.poly((np.eye(3) - np.outer(l, c)) @ ad), np.poly([np.exp(-wo * ts)] * 3),
                                   atol=1e-12)
        g = np.array([float(np.ravel(v)[0]) for v in eso_gains(2, np.array([wo]), ts, "euler")])
        a = np.diag([1.0, 1.0], 1)
        np.testing.assert_allclose(np.poly(np.eye(3) + ts * a - np.outer(g, c)), np.poly([1 - wo * ts] * 3),
                                   atol=1e-12)
        # and the first-order gains, the same way
        ad1 = np.array([[1, ts], [0, 1]])
        l1 = np.array([float(np.ravel(v)[0]) for v in eso_gains(1, np.array([wo]), ts, "current")])
        np.testing.assert_allclose(np.poly((np.eye(2) - np.outer(l1, [1.0, 0])) @ ad1),
                                   np.poly([np.exp(-wo * ts)] * 2), atol=1e-12)


def test_the_three_discretisations_differ_as_documented():
    # docs/controllers.md, "ESO discretisations", on the paper's plant at b0 = 30 K / (T l), wc = 0.3,
    # wo = 2.4: (1) only the current observer's command answers y(k) at once (a feedthrough from y);
    # (2) all three tend to the continuous design as ts -> 0; (3) Euler's ESO poles 1 - wo ts are
    # negative for wo ts > 1 (test_observer_poles_of_each_discretisation), and at ts = 0.5
    # (wo ts = 1.2) Euler's loop is already unstable while the ZOH forms' are not
    b0, wc, wo = 30 * K / (T * L), 0.3, 2.4
    forms = {ts: {d: pc.LADRC2(b0, wc, wo, ts, discretization=d) for d in ("current", "predictive", "euler")}
             for ts in (0.01, 0.5)}
    for d, c in forms[0.5].items():
        d_y = float(c.linear_form().discrete.D[0, 1])
        assert (d_y != 0.0) == (d == "current"), d
    fine = {d: margins(PLANT, c, discrete=True) for d, c in forms[0.01].items()}
    cont = margins(PLANT, forms[0.01]["current"])
    for m in fine.values():
        assert m.stable and m.ms == pytest.approx(cont.ms, rel=0.01) and m.dm == pytest.approx(cont.dm, rel=0.05)
    coarse = {d: margins(PLANT, c, discrete=True) for d, c in forms[0.5].items()}
    assert coarse["current"].stable and coarse["predictive"].stable and not coarse["euler"].stable


def test_no_offset_under_a_load_on_a_first_order_process():
    plant = pc.FOPDT(K, T, 0.0)
    c = pc.LADRC2(K / (T * 0.5), 1.0, 4.0, 0.01)
    res = pc.simulate(plant, c, 60.0, 0.01, disturbance=pc.Step(30.0, -0.5))
    assert abs(res.y[2999] - 1.0) < 1e-4 and abs(res.y[-1] - 1.0) < 1e-4
    assert res.y[3100] < 1.0 - 1e-2  # the load did act


def test_bad_parameters():
    with pytest.raises(ValueError, match="discretization must be one of 'current', 'predictive', 'euler'"):
        pc.LADRC2(1.0, 1.0, 1.0, 0.1, discretization="tustin")
    with pytest.raises(ValueError, match="b0"):
        pc.LADRC2(0.0, 1.0, 1.0, 0.1)
    with pytest.raises(TypeError, match="order"):
        pc.LADRC2(1.0, 1.0, 1.0, 0.1, order=3)


def test_the_documented_discretisation_table_is_what_the_code_computes():
    # docs/controllers.md, "ESO discretisations": every row recomputed (margins of the sampled loop
    # with the exact dead time, IAE of the paper's 160 s protocol), to the digits printed
    import pathlib
    import re

    page = (pathlib.Path(__file__).resolve().parents[1] / "docs" / "controllers.md").read_text()
    section = page[page.index("## ESO discretisations"):page.index("## The observer record")]
    rows = re.findall(r"^\| (current|predictive|euler) \| ([0-9.]+) \| (yes|no) \|(.*)\|$", section, re.M)
    assert len(rows) == 9
    b0, wc, wo = 30 * K / (T * L), 0.3, 2.4
    for disc, ts, stable, rest in rows:
        ts = float(ts)
        c = pc.LADRC2(b0, wc, wo, ts, discretization=disc)
        m = margins(PLANT, c, discrete=True)
        assert bool(m.stable) == (stable == "yes"), (disc, ts)
        cells = [v.strip() for v in rest.split("|")]
        res = pc.simulate(PLANT, c, 160.0, ts, disturbance=pc.Step(80.0, -0.5))
        if stable == "no":
            assert np.any(res.unstable) and cells[-1] == "diverges"
            continue
        iae = np.trapezoid(np.abs(res.r - res.y), dx=ts)
        expect = [f"{m.gm:.2f}", f"{m.pm:.1f}", f"{m.dm:.1f}", f"{m.ms:.2f}", f"{iae:.2f}"]
        assert cells == expect, (disc, ts)


@pytest.mark.parametrize("make", [lambda: pc.LADRC2(0.06, 0.3, 1.0, 0.1), lambda: pc.NLADRC(0.94, 0.3, 1.0, 0.1),
                                  lambda: pc.PNLADRC(0.94, 0.3, 1.0, pc.FOPDT(1.14, 2.43, 8.0), 0.1)])
def test_code_export_refuses_the_order_n_kinds_by_name(make):
    # papercd.export writes code for the first-order family only: the refusal names the class
    # and what it exports
    from papercd.export import to_c

    c = make()
    with pytest.raises(TypeError, match=f"controller must be one of .*MPADRC.*got {type(c).__name__}$"):
        to_c(c)
