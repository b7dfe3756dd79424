"""A diverging tuning candidate through the compiled path: no exception, scored as diverged.

The compiled runners hand each loop's state back through the controller's
``load_state``; a loop that diverged leaves NaN in it (as the numpy steps
do), which that internal hand-back must keep while a user's ``load_state``
still refuses it. The candidate is the one the reproduction's DE drew: the
FuzzyPID-FSmith corner kp at the top, ki at the bottom of its search box,
whose integral overflows to NaN on the paper's uncertainty set.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import papercd as pc
from papercd._state import StateError, engine_hand_back
from papercd.control.registry import controller_class, make_controller
from papercd.plant.disturbances import Step
from papercd.tuning.robust import DEFAULT_UNCERTAINTY, _Problem, search_box, uncertainty_set

PLANT = pc.FOPDT(1.14, 2.43, 8.0)
KIND = "fuzzy_pid_smith"


def _corner() -> dict[str, float]:
    box = {name: (lo, hi) for name, lo, hi in search_box(KIND, PLANT)}
    return {"kp": box["kp"][1], "ki": box["ki"][0]}


def _run(backend: str):
    plants = uncertainty_set(PLANT, DEFAULT_UNCERTAINTY)
    ctrl = make_controller(KIND, ts=0.05, model=PLANT, **controller_class(KIND).fixed_defaults, **_corner())
    res = pc.simulate(plants, ctrl, t_end=120.0, dt=0.05, disturbance=Step(60.0, -0.5), backend=backend)
    return res, ctrl


def test_diverging_candidate_compiled_keeps_the_nan_numpy_leaves():
    fast, c_fast = _run("numba")  # would raise StateError("... 'integral' must be finite") before the fix
    slow, c_slow = _run("numpy")
    assert np.isnan(c_fast.integral).any()  # the case is the one that matters: NaN handed back
    np.testing.assert_array_equal(c_fast.integral, c_slow.integral)  # NaN positions equal too
    np.testing.assert_array_equal(fast.y, slow.y)
    np.testing.assert_array_equal(fast.u, slow.u)
    assert np.asarray(fast.unstable).all()


def test_tuner_scores_a_diverging_candidate_as_diverged():
    plants = uncertainty_set(PLANT, DEFAULT_UNCERTAINTY)
    prob = _Problem(KIND, PLANT, plants, 1.7, np.inf, "worst", 0.05, 120.0, 60.0, {})
    assert [n for n, _, _ in prob.space] == ["kp", "ki"]
    figs = prob.simulate(np.array([[1.0, 0.0], [0.5, 0.5]]))  # the corner, and the box's centre
    assert figs["j"][0] == np.inf and not figs["ok"][0].any()
    assert np.isfinite(figs["j"][1]) and figs["ok"][1].all()
    assert np.all(figs["tv"][0] == np.inf) and np.all(figs["peak"][0] == np.inf)


def test_public_load_state_still_refuses_nan():
    c = make_controller(KIND, ts=0.05, model=PLANT, **controller_class(KIND).fixed_defaults, **_corner())
    st = c.state(arrays=True)
    st["integral"] = np.full_like(st["integral"], np.nan)
    with pytest.raises(StateError, match="'integral' must be finite"):
        c.load_state(st)
    with pytest.raises(StateError, match="'integral' must be finite"):
        c.load_state(json.loads(json.dumps(c.state() | {"integral": {
            "dtype": "float64", "shape": [1], "data": ["nan"]}})))
    with engine_hand_back():  # the engines' own hand-back takes it ...
        c.load_state(st, copy=False)
    assert np.isnan(c.integral).all()
    with pytest.raises(StateError, match="'integral' must be finite"):  # ... and only inside it
        c.load_state(st)
