"""The tuner at its defaults against reference optima found by a far larger search (issue 14).

``tests/data/reference_optima.json`` holds, per kind and Ms bound on the paper's plant, the best
point of a search with many more restarts and generations and of scipy's differential evolution
with Nelder-Mead (``python benchmarks/reference_optima.py`` regenerates it; every point there was
re-simulated plant by plant and its Ms recomputed when it was made). Here ``pc.tune`` with nothing
but the kind, the plant and a seed must come within 2 % of it, at three seeds.
"""

import json
from pathlib import Path

import numpy as np
import pytest

import papercd as pc
from papercd.control.registry import make_controller
from papercd.plant.disturbances import Step
from papercd.tuning import uncertainty_set
from papercd.tuning.robust import default_budget, search_box

NOMINAL = pc.FOPDT(1.14, 2.43, 8.0)
REF = {(e["kind"], e["ms_max"]): e
       for e in json.loads((Path(__file__).parent / "data" / "reference_optima.json").read_text())["entries"]}


def _worst_iae(kind, params):
    """The objective recomputed from the parameters alone: one loop at a time, numpy's trapezoid."""
    cls_args = {"mpadrc": {"model": NOMINAL}, "padrc": {"model": NOMINAL}, "filtered_smith_pi": {"model": NOMINAL},
                "fuzzy_pid_smith": {"model": NOMINAL}, "delayed_input_adrc": {"delay": 8.0}}.get(kind, {})
    plants = uncertainty_set(NOMINAL)
    worst = 0.0
    for i in range(plants.batch_size):
        sim = pc.simulate(plants[i], make_controller(kind, ts=0.05, **cls_args, **params), t_end=120.0, dt=0.05,
                          disturbance=Step(60.0, -0.5))
        worst = max(worst, float(np.trapezoid(np.abs(np.ravel(sim.r) - np.ravel(sim.y)), dx=0.05)))
    return worst


# PI at three seeds; M-PADRC (about 15 s of CPU per default tune) at one here: its seed-0 tune is the
# published reproduction's, checked against the same references by tests/test_reproduction_published.py,
# and `python benchmarks/bench_tune.py --seeds 0 1 2` prints the gap of every kind at three seeds
@pytest.mark.parametrize(("kind", "seed"), [("pi", 0), ("pi", 1), ("pi", 2), ("mpadrc", 1)])
def test_defaults_reach_the_reference_optimum(kind, seed):
    ref = REF[(kind, 1.6)]
    # the reference is for today's search box: a changed box needs a new reference
    assert {k: list(v) for k, v in ref["search_box"].items()} == \
        {n: [lo, hi] for n, lo, hi in search_box(kind, NOMINAL)}
    res = pc.tune(kind, NOMINAL, seed=seed)  # ms_max 1.6, the default TV bound: tune's defaults
    assert res.feasible, res.message
    assert res.settings["budget"] == default_budget(len(ref["search_box"])) >= res.report.evaluations
    assert res.report.worst_iae <= ref["objective"] * 1.02, (res.report.worst_iae, ref["objective"])
    # and the reference is a real bound: the tuner never beats it by more than rounding
    assert res.report.worst_iae >= ref["objective"] * (1 - 1e-3)


@pytest.mark.parametrize("key", sorted(REF))
def test_reference_points_are_what_they_claim(key):
    """Every cached reference point re-simulates to its objective and meets Ms on every plant."""
    from papercd.analysis import margins

    ref = REF[key]
    kind, ms_max = key
    assert _worst_iae(kind, ref["params"]) == pytest.approx(ref["objective"], rel=1e-9)
    extra = {"mpadrc": {"model": NOMINAL}, "padrc": {"model": NOMINAL}, "filtered_smith_pi": {"model": NOMINAL},
             "fuzzy_pid_smith": {"model": NOMINAL}, "delayed_input_adrc": {"delay": 8.0}}.get(kind, {})
    m = margins(uncertainty_set(NOMINAL), make_controller(kind, ts=0.05, **extra, **ref["params"]), discrete=True)
    assert np.all(m.stable) and np.max(m.ms) <= ms_max * (1 + 1e-9)
