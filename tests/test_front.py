"""Pareto fronts (papercd.tuning.tune_front): monotone, and each point as good as a tune of its own."""

import json
from pathlib import Path

import numpy as np
import pytest

import papercd as pc
from papercd.tuning import tune_front

NOMINAL = pc.FOPDT(1.14, 2.43, 8.0)


def _ref(kind, ms_max):
    """The cached reference optimum of a far larger search (tests/data/reference_optima.json)."""
    return next(e for e in json.loads((Path(__file__).parent / "data" / "reference_optima.json").read_text())[
        "entries"] if e["kind"] == kind and e["ms_max"] == ms_max)


def test_ms_front_is_monotone_and_every_point_reaches_the_reference_optimum():
    # anchored at Ms <= 1.7 by a polish from the reference point there (cheap), continued to 1.6 and 1.8
    ref16, ref17 = _ref("pi", 1.6), _ref("pi", 1.7)
    anchor = pc.tune("pi", NOMINAL, ms_max=1.7, restarts=1, generations=0, start=ref17["params"], budget=60)
    front = tune_front("pi", NOMINAL, "ms_max", [1.6, 1.7, 1.8], anchor=anchor, seed=3)
    assert front.monotone()
    j = [r.report.worst_iae for r in front.results]
    assert j[0] > j[1] > j[2]  # more robustness costs IAE (strictly, for PI on this plant)
    for v, r in zip(front.values, front.results):
        assert r.feasible and np.max(r.report.ms) <= v
    # the continued point at 1.6 reaches the reference optimum a far larger search found there
    assert ref16["objective"] * (1 - 1e-3) <= j[0] <= ref16["objective"] * 1.02
    assert j[1] <= ref17["objective"] * (1 + 1e-9)
    t = front.table()
    assert list(t.value) == [1.6, 1.7, 1.8] and t.anchor.tolist() == [False, True, False]
    assert np.allclose(t.worst_iae, j)


def test_effort_front_where_the_bound_binds():
    # the Filtered Smith PI buys its IAE with a large setpoint kick: a TV bound costs it IAE
    ref = _ref("filtered_smith_pi", 1.7)
    anchor = pc.tune("filtered_smith_pi", NOMINAL, ms_max=1.7, restarts=1, generations=0, start=ref["params"],
                     budget=60)
    tv = anchor.settings["tv_max"]
    front = tune_front("filtered_smith_pi", NOMINAL, "tv_max", [2.0, tv], anchor=anchor, ms_max=1.7,
                       continuation={"budget": 200})
    assert front.monotone()
    j = np.array([r.report.worst_iae for r in front.results])
    assert j[0] > 1.05 * j[-1]
    for v, r in zip(front.values, front.results):
        assert r.feasible and np.max(r.report.tv) <= v * (1 + 1e-12)
    assert np.max(front.results[0].report.kick) < 0.5 * np.max(front.results[1].report.kick)


def test_a_looser_point_beaten_by_its_stricter_neighbour_is_polished_again_from_it():
    # a poor anchor at the looser bound (16 candidates, no polish); its stricter neighbour, continued from it
    # with the full polish, beats it, and is feasible at the looser bound too
    poor = pc.tune("pi", NOMINAL, ms_max=1.7, budget=16, restarts=1, generations=1, polish=False, seed=5)
    front = tune_front("pi", NOMINAL, "ms_max", [1.6, 1.7], anchor=poor, seed=5, continuation={"budget": 150})
    j = [r.report.worst_iae for r in front.results]
    assert front.repaired == [1] and j[1] <= j[0] < poor.report.worst_iae
    assert front.monotone() and front.results[1].feasible and np.max(front.results[1].report.ms) <= 1.7


def test_bad_front_arguments():
    with pytest.raises(ValueError, match="bound must be one of"):
        tune_front("pi", NOMINAL, "gm_min", [1.0])
    with pytest.raises(ValueError, match="values="):
        tune_front("pi", NOMINAL, "ms_max", [1.5], ms_max=1.6)
    with pytest.raises(ValueError, match="positive"):
        tune_front("pi", NOMINAL, "tv_max", [-1.0, 2.0])
    with pytest.raises(ValueError, match="not among the values"):
        tune_front("pi", NOMINAL, "ms_max", [1.5, 1.7], anchor_value=1.6)
