"""Two-dimensional (spatial x temporal) analysis of CD loops and the robust tuning over a model uncertainty."""

from __future__ import annotations

import numpy as np
import pytest

from papercd.analysis.cd_spatial import (ModelUncertainty, circulant_symbol, mode_controllers, mode_loop,
                                         mode_step_response, spatial_analysis, true_mode_gains)
from papercd.control.cd import ActuatorLimits, design_cd
from papercd.plant.cd import CDProcess
from papercd.tuning.cd_tuning import tune_cd

TS, ALPHA = 20.0, 0.6
PROC = CDProcess(n_zones=16, n_bins=64, zone_width_mm=60.0)
LIM = ActuatorLimits(-2.0, 2.0, 0.5)


def test_the_symbol_of_a_circulant_matrix_is_its_dft():
    rng = np.random.default_rng(0)
    n = 12
    a = rng.normal(size=n)
    c = np.array([[a[(j - i) % n] for j in range(n)] for i in range(n)])
    nu, sym = circulant_symbol(c)
    np.testing.assert_allclose(nu, np.arange(n // 2 + 1) / n)
    np.testing.assert_allclose(sym, np.fft.fft(a)[: n // 2 + 1], atol=1e-12)
    # and the Fourier mode is an eigenvector with that eigenvalue (the conjugate mode, numpy's sign convention)
    k = 3
    v = np.exp(-2j * np.pi * k * np.arange(n) / n)
    np.testing.assert_allclose(c @ v, sym[k] * v, atol=1e-12)


@pytest.mark.parametrize("kind", ["mpc", "pi"])
def test_the_state_space_loop_and_the_transfer_function_agree(kind):
    """Each mode's closed loop two ways: its step response settles at the sensitivity's value at z = 1."""
    ctrl, _ = design_cd(kind, PROC, LIM, TS, filter_factor=ALPHA)
    nu, mc = mode_controllers(ctrl, PROC)
    g = mc.model_gain
    step = mode_step_response(mc, g, TS, ALPHA, 300)
    s1 = mode_loop(mc, g, np.array([np.exp(1e-9j)]), TS, ALPHA)  # z = 1 is the pole of an integrating controller
    act = mc.active
    assert np.all(s1["radius"][act] < 1.0)
    np.testing.assert_allclose(step[act, -1], s1["S"][act, 0], atol=1e-6)
    if kind == "pi":
        assert np.max(np.abs(s1["S"][act, 0])) < 1e-6  # integral action: no offset
    else:
        # the CD-MPC leaves what its steady-state QP leaves of the mode: s (w_u + w_bend lam) / (gamma^2 + ...)
        pen = ctrl.scales[0] * (ctrl.weight_u[0] + ctrl.weight_bend[0] * 16.0 * np.sin(np.pi * nu) ** 4)
        gam2 = np.abs(g) ** 2
        np.testing.assert_allclose(s1["S"][act, 0].real, (pen / (gam2 + pen))[act], rtol=1e-5)


def test_the_robust_margin_and_the_perturbed_loops_are_consistent():
    for unc, wm in ((ModelUncertainty(0.2, 0.1, 0.2), 0.02), (ModelUncertainty(0.9, 0.5, 1.0), 1e-4)):
        ctrl, _ = design_cd("mpc", PROC, LIM, TS, filter_factor=ALPHA, weight_move=wm)
        sa = spatial_analysis(ctrl, PROC, unc, filter_factor=ALPHA, n_omega=64)
        assert sa.ms_worst >= sa.ms_nominal
        assert np.all(sa.gain_band[:, 0] <= sa.gain + 1e-12) and np.all(sa.gain + 1e-12 >= sa.gain_band[:, 0])
        # every perturbed loop, by its eigenvalues, against the analysis's verdict
        nu, mc = mode_controllers(ctrl, PROC)
        gt, _ = true_mode_gains(ctrl, PROC, nu, unc, mc)
        rad = mode_loop(mc, gt, np.array([1.0 + 0j]), TS, ALPHA)["radius"]
        stable_here = bool(np.all(rad[:, mc.active] < 1.0))
        if sa.rs_margin > 1.0:  # the small-gain theorem: a margin above 1 proves the whole set stable
            assert stable_here and sa.stable_all
        assert sa.stable_all <= stable_here  # the analysis checks more zone delays than the central one
    # the second set is too wide for the aggressive tuning: an unstable process in it
    assert not sa.stable_all and sa.rs_margin < 1.0


@pytest.mark.parametrize("kind", ["mpc", "pi"])
def test_the_robust_tuning_meets_its_target_and_picks_the_best_that_does(kind):
    ctrl, info = tune_cd(kind, PROC, LIM, TS, filter_factor=ALPHA, ms_max=2.0, margin_min=1.2, n_omega=48)
    rep = info["robust_tuning"]
    ach = rep["achieved"]
    assert ach["ms_worst"] <= 2.0 and ach["rs_margin"] >= 1.2 and ach["stable_all"] == 1.0
    assert rep["feasible"] >= 1
    # the designed controller is the chosen tuning: its own analysis gives the reported margins
    sa = spatial_analysis(ctrl, PROC, ModelUncertainty(), filter_factor=ALPHA, n_omega=48)
    assert sa.ms_worst == pytest.approx(ach["ms_worst"], rel=1e-9)
    assert sa.step_cost == pytest.approx(ach["step_cost"], rel=1e-9)


def test_an_unreachable_target_is_refused_with_the_closest_candidate():
    with pytest.raises(ValueError, match=r"no CD-MPC tuning of the search space meets the robustness target "
                                         r"\(worst-case Ms <= 1.01, .*closest: "):
        tune_cd("mpc", PROC, LIM, TS, filter_factor=ALPHA, ms_max=1.01, n_omega=16)
    with pytest.raises(ValueError, match=r"CD kind 'qp' has no search space"):
        tune_cd("qp", PROC, LIM, TS, filter_factor=ALPHA)
