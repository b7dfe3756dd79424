"""Pareto fronts (papercd.tuning.tune_front): monotone, and each point as good as a tune of its own."""

import numpy as np
import pytest

import papercd as pc
from papercd.tuning import tune_front

NOMINAL = pc.FOPDT(1.14, 2.43, 8.0)


def test_ms_front_is_monotone_and_every_point_matches_an_independent_tune():
    front = tune_front("pi", NOMINAL, "ms_max", [1.4, 1.6, 1.8], anchor_value=1.6, seed=3)
    assert front.monotone(rtol=1e-3)
    j = [r.report.worst_iae for r in front.results]
    assert j[0] > j[1] > j[2]  # more robustness costs IAE (strictly, for PI on this plant)
    for v, r in zip(front.values, front.results):
        assert r.feasible and np.max(r.report.ms) <= v
        own = pc.tune("pi", NOMINAL, ms_max=float(v), seed=11)  # a fresh, full tune at that point
        assert r.report.worst_iae <= own.report.worst_iae * 1.01
    t = front.table()
    assert list(t.value) == [1.4, 1.6, 1.8] and t.anchor.tolist() == [False, True, False]
    assert np.allclose(t.worst_iae, j)


def test_effort_front_where_the_bound_binds():
    # the Filtered Smith PI buys its IAE with a large setpoint kick: a TV bound costs it IAE
    front = tune_front("filtered_smith_pi", NOMINAL, "tv_max", [2.0, 3.5, 6.4], anchor_value=6.4, ms_max=1.7,
                       budget=900)
    assert front.monotone(rtol=1e-3)
    j = np.array([r.report.worst_iae for r in front.results])
    assert j[0] > 1.05 * j[-1]
    for v, r in zip(front.values, front.results):
        assert r.feasible and np.max(r.report.tv) <= v * (1 + 1e-12)


def test_bad_front_arguments():
    with pytest.raises(ValueError, match="bound must be one of"):
        tune_front("pi", NOMINAL, "gm_min", [1.0])
    with pytest.raises(ValueError, match="values="):
        tune_front("pi", NOMINAL, "ms_max", [1.5], ms_max=1.6)
    with pytest.raises(ValueError, match="positive"):
        tune_front("pi", NOMINAL, "tv_max", [-1.0, 2.0])
    with pytest.raises(ValueError, match="not among the values"):
        tune_front("pi", NOMINAL, "ms_max", [1.5, 1.7], anchor_value=1.6)
