"""The robust tuner: constraints re-checked independently, infeasibility explained, bad input rejected."""

import numpy as np
import pytest

import papercd as pc
from papercd.analysis import margins, stability
from papercd.plant.disturbances import Step
from papercd.tuning import uncertainty_set

NOMINAL = pc.FOPDT(1.14, 2.43, 8.0)


def recheck(res, ms_max):
    """Check a tuned controller plant by plant, with fresh objects and no shared state with the optimiser."""
    ts = res.settings["ts"]
    c = res.controller
    plants = res.plants
    for i in range(plants.batch_size):
        p = plants[i]
        md = margins(p, c, discrete=True)  # the sampled loop, as the tuner's constraint
        assert md.stable, f"plant {i} unstable"
        assert md.ms <= ms_max + 1e-9
        assert md.ms == pytest.approx(res.report.ms[i], rel=1e-9)
        assert stability(p, c).stable  # continuous-time equivalent: stable too
        assert margins(p, c).ms <= ms_max * 1.02  # and within 2 % of the bound (half-sample delay)
        sim = pc.simulate(p, c, t_end=res.settings["t_end"], dt=ts, disturbance=Step(res.settings["t_load"], -0.5))
        assert not sim.unstable
        e = np.abs(sim.r - sim.y)
        assert np.trapezoid(e, dx=ts) == pytest.approx(res.report.iae[i], rel=1e-9)
        assert np.abs(np.diff(sim.u)).sum() <= res.settings["tv_max"] + 1e-9


def test_default_uncertainty_set_is_corners_and_centre():
    ps = uncertainty_set(NOMINAL)
    assert ps.batch_size == 9
    np.testing.assert_allclose(sorted(set(np.round(ps.gain, 9))), [1.14 * 0.8, 1.14, 1.14 * 1.2])
    np.testing.assert_allclose(sorted(set(np.round(ps.time_constant, 9))), [2.43 * 0.7, 2.43, 2.43 * 1.3])
    np.testing.assert_allclose(sorted(set(np.round(ps.delay, 9))), [6.4, 8.0, 9.6])
    assert (float(ps.gain[-1]), float(ps.time_constant[-1]), float(ps.delay[-1])) == (1.14, 2.43, 8.0)


def test_tuned_pi_meets_its_constraints_on_every_plant():
    res = pc.tune("pi", NOMINAL, ms_max=1.5, budget=60, seed=1)
    assert res.feasible, res.message
    assert isinstance(res.controller, pc.PI)
    assert res.report.evaluations <= 60
    assert res.report.worst_iae == pytest.approx(np.max(res.report.iae))
    recheck(res, 1.5)


def test_tuned_mpadrc_meets_its_constraints_on_every_plant():
    res = pc.tune("mpadrc", NOMINAL, budget=60, seed=0)
    assert res.feasible, res.message
    assert isinstance(res.controller, pc.MPADRC)
    assert set(res.params) >= {"b0", "wc", "wo", "pm", "tf"}
    # the controller keeps the nominal model
    m = res.controller.model
    assert (float(m.gain[0]), float(m.time_constant[0]), float(m.delay[0])) == (1.14, 2.43, 8.0)
    recheck(res, 1.6)


def test_same_seed_same_result_and_fixed_parameters_are_kept():
    a = pc.tune("ladrc", NOMINAL, budget=24, seed=3)
    b = pc.tune("ladrc", NOMINAL, budget=24, seed=3)
    assert a.params == b.params and a.report.worst_iae == b.report.worst_iae
    c = pc.tune("mpadrc", NOMINAL, budget=24, seed=0, tf=8.0, pm=6.58)
    assert c.params["tf"] == 8.0 and c.params["pm"] == 6.58
    assert "tf" not in c.settings["search_box"] and "pm" not in c.settings["search_box"]
    assert c.feasible, c.message  # the fixed values must reach the controller the tuner returns
    assert float(c.controller.tf[0]) == 8.0 and float(c.controller.pm[0]) == 6.58


def test_impossible_ms_target_is_reported_infeasible():
    res = pc.tune("pi", NOMINAL, ms_max=1.01, budget=24)
    assert not res.feasible
    assert res.controller is None
    assert "infeasible" in res.message and "ms_max=1.01" in res.message
    assert np.all(res.report.ms > 1.01)


def test_non_physical_uncertainty_sets_are_rejected():
    with pytest.raises(ValueError, match="gain"):
        pc.tune("pi", NOMINAL, uncertainty={"gain": 1.2})
    with pytest.raises(ValueError, match="time_constant"):
        pc.tune("pi", NOMINAL, uncertainty={"time_constant": 1.0})
    with pytest.raises(ValueError, match="negative delay"):
        pc.tune("pi", NOMINAL, uncertainty={"delay": 1.5})
    with pytest.raises(ValueError, match="delay factor"):
        pc.tune("pi", NOMINAL, uncertainty=[(1.0, 1.0, 1.0), (1.0, 1.0, -0.1)])
    with pytest.raises(ValueError, match="gain must be > 0"):
        pc.tune("pi", NOMINAL, uncertainty=pc.FOPDT([1.0, -1.0], 2.0, 8.0))
    with pytest.raises(ValueError, match="keys"):
        pc.tune("pi", NOMINAL, uncertainty={"speed": 0.1})


def test_bad_arguments():
    with pytest.raises(ValueError, match="kind"):
        pc.tune("pid", NOMINAL)
    with pytest.raises(ValueError, match="objective"):
        pc.tune("pi", NOMINAL, objective="best")
    with pytest.raises(ValueError, match="ms_max"):
        pc.tune("pi", NOMINAL, ms_max=1.0)
    with pytest.raises(ValueError, match="budget"):
        pc.tune("pi", NOMINAL, budget=3)
    with pytest.raises(ValueError, match="single"):
        pc.tune("pi", pc.FOPDT([1.0, 2.0], 1.0, 1.0))
    with pytest.raises(TypeError, match="bogus"):
        pc.tune("pi", NOMINAL, budget=8, bogus=1.0)


def test_custom_uncertainty_set_and_mean_objective():
    plants = pc.FOPDT([1.0, 1.2], [2.0, 2.5], [7.0, 9.0])
    res = pc.tune("pi", NOMINAL, uncertainty=plants, objective="mean", budget=24)
    assert res.plants is plants and res.report.iae.shape == (2,)
    assert res.feasible, res.message
    assert res.report.mean_iae == pytest.approx(np.mean(res.report.iae))


# ------------------------------------------------------------------ issue 14: evidence, effort bounds, options
def test_convergence_evidence_names_the_bound_that_binds():
    # a box whose kp ceiling is below PI's optimum (about 0.21): the result must sit on it and say so
    res = pc.tune("pi", NOMINAL, ms_max=1.7, budget=200, restarts=2, generations=4, bounds={"kp": (0.01, 0.1)})
    assert res.feasible, res.message
    conv = res.convergence
    assert res.params["kp"] == pytest.approx(0.1, rel=0.01)
    assert conv.on_bound.get("kp") == ("high", 0.1)
    assert "ki" not in conv.on_bound
    assert conv.restart_best.shape == (2,) and len(conv.restart_params) == 2
    assert conv.spread == pytest.approx((np.max(conv.restart_best) - np.min(conv.restart_best))
                                        / np.min(conv.restart_best))
    assert res.report.worst_iae == pytest.approx(np.min(conv.restart_best))


def test_binding_constraints_are_the_ones_at_their_bound():
    res = pc.tune("pi", NOMINAL, ms_max=1.6, budget=240, seed=2)
    assert res.feasible, res.message
    b = res.convergence.binding
    # PI's optimum is limited by Ms (its TV stays far below the default bound)
    assert b["ms"] and all(res.report.ms[i] >= 0.995 * 1.6 for i in b["ms"])
    assert "tv" not in b and np.max(res.report.tv) < 0.5 * res.settings["tv_max"]
    # the trace records improvements only
    tr = res.convergence.trace
    assert np.all(np.diff(tr[:, 2]) < 0) and np.all(np.diff(tr[:, 0]) >= 0) and np.all(np.diff(tr[:, 1]) >= 0)
    assert tr[-1, 2] == pytest.approx(res.report.worst_iae)


def test_effort_bounds_hold_on_every_plant_when_resimulated():
    res = pc.tune("filtered_smith_pi", NOMINAL, ms_max=1.7, budget=300, restarts=1, generations=5,
                  kick_max=1.5, u_peak_max=2.0)
    assert res.feasible, res.message
    assert np.max(res.report.kick) <= 1.5 + 1e-12 and np.max(res.report.peak_u) <= 2.0 + 1e-12
    for i in range(res.plants.batch_size):
        p = res.plants[i]
        sim = pc.simulate(p, res.controller, t_end=120.0, dt=0.05, disturbance=Step(60.0, -0.5))
        u = np.ravel(sim.u)
        assert np.max(np.abs(u)) <= 2.0 + 1e-12
        assert np.max(np.abs(u[sim.t < float(p.delay[0])])) <= 1.5 + 1e-12
        assert np.max(np.abs(u[sim.t < float(p.delay[0])])) == pytest.approx(res.report.kick[i], rel=1e-12)


def test_actuator_limits_run_inside_the_tuned_loops():
    res = pc.tune("pi", NOMINAL, ms_max=1.7, budget=120, restarts=1, generations=3, u_min=-1.8, u_max=1.8,
                  rate_limit=0.5)
    assert res.feasible, res.message
    assert res.params["u_max"] == 1.8 and res.params["rate_limit"] == 0.5
    assert np.max(res.report.peak_u) <= 1.8 + 1e-12
    sim = pc.simulate(res.plants[0], res.controller, t_end=120.0, dt=0.05, disturbance=Step(60.0, -0.5))
    assert np.max(np.abs(np.diff(np.ravel(sim.u)))) <= 0.5 * 0.05 + 1e-12


def test_warm_start_from_an_optimum_keeps_it_and_from_a_looser_bound_restores_feasibility():
    import json
    from pathlib import Path

    # the optimum: the cached reference of a far larger search (tests/data/reference_optima.json)
    ref = next(e for e in json.loads((Path(__file__).parent / "data" / "reference_optima.json").read_text())[
        "entries"] if e["kind"] == "pi" and e["ms_max"] == 1.7)
    start = dict(ref["params"])
    same = pc.tune("pi", NOMINAL, ms_max=1.7, restarts=1, generations=0, start=start, budget=80)
    assert same.feasible and same.report.worst_iae <= ref["objective"] * (1 + 1e-9)
    # the same start is infeasible for Ms <= 1.5: the polish must restore feasibility first
    strict = pc.tune("pi", NOMINAL, ms_max=1.5, restarts=1, generations=0, start=start, budget=200)
    assert strict.feasible, strict.message
    assert np.max(strict.report.ms) <= 1.5 and strict.report.worst_iae > ref["objective"]


def test_screened_check_never_rejects_a_feasible_candidate():
    from papercd.tuning.robust import _Problem

    prob = _Problem("mpadrc", NOMINAL, uncertainty_set(NOMINAL), 1.6, 6.4, "worst", 0.05, 120.0, 60.0, {})
    rng = np.random.default_rng(5)
    x = rng.random((40, prob.dim))
    screened = 0
    for i in range(x.shape[0]):
        params = {k: float(v[0]) for k, v in prob.decode(x[i:i + 1]).items()}
        quick = prob.check(params, screen=True)
        full = prob.check(params)
        ok_full = bool(np.all(full["stable"]) and np.max(full["ms"]) <= 1.6)
        if quick.get("screened"):
            screened += 1
            assert not ok_full  # rejected by the screen: infeasible in the full check too
            # the screen's values are grid values, never above the refined peak of a stable loop
            st = np.asarray(full["stable"])
            assert np.all(quick["ms"][st] <= full["ms"][st] * (1 + 1e-9))
    assert 5 <= screened < x.shape[0]  # the sample exercises both branches


def test_bad_options_are_refused_naming_them():
    with pytest.raises(ValueError, match="bounds names"):
        pc.tune("pi", NOMINAL, bounds={"b0": (1.0, 2.0)})
    with pytest.raises(ValueError, match=r"bounds\['kp'\]"):
        pc.tune("pi", NOMINAL, bounds={"kp": (0.2, 0.1)})
    with pytest.raises(ValueError, match=r"bounds\['kp'\]"):
        pc.tune("pi", NOMINAL, bounds={"kp": (0.0, 0.1)})
    with pytest.raises(ValueError, match="restarts"):
        pc.tune("pi", NOMINAL, restarts=0)
    with pytest.raises(ValueError, match="generations"):
        pc.tune("pi", NOMINAL, generations=-1)
    with pytest.raises(ValueError, match="kick_max"):
        pc.tune("pi", NOMINAL, kick_max=0.0)
    with pytest.raises(ValueError, match="tv_max"):
        pc.tune("pi", NOMINAL, tv_max=float("nan"))
    with pytest.raises(ValueError, match=r"start\[0\] lacks"):
        pc.tune("pi", NOMINAL, start={"kp": 0.2})
    with pytest.raises(ValueError, match=r"start\[1\] must be a dict"):
        pc.tune("pi", NOMINAL, start=[{"kp": 0.2, "ki": 0.04}, 3])


def test_default_budget_grows_with_the_dimension():
    from papercd.tuning import default_budget

    # (tests/test_tune_reference.py checks that a default tune uses and keeps to it)
    assert default_budget(5) > default_budget(3) > default_budget(2)
    assert default_budget(5) == 5 * default_budget(1)
