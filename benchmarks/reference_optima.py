"""Reference optima of the robust tuning problem, found by a far larger search and verified independently.

For every controller kind and Ms bound, on the paper's plant with
:func:`papercd.tune`'s default uncertainty set, TV bound and search box:

1. ``pc.tune`` with far more than its default effort (``--restarts`` restarts
   of ``--generations`` DE generations each, every one polished) at two seeds;
2. scipy's ``differential_evolution`` (population ``15 d``, ``--de-iter``
   generations) on the penalised objective of ``benchmarks/_objective.py``,
   followed by scipy's Nelder-Mead from its best point;
3. the best of these, polished once more with a ten times finer tolerance.

The best point is then verified with separate code: the controller is built
from its parameters with :func:`papercd.control.registry.make_controller`,
simulated plant by plant with :func:`papercd.simulate` (one loop at a time,
not the tuner's batch), its IAE recomputed with ``numpy.trapezoid`` and its
TV with ``numpy.diff``, and its stability and Ms recomputed per plant with
:func:`papercd.analysis.margins` (``discrete=True``). The result goes to
``tests/data/reference_optima.json``; the tests compare ``pc.tune`` at its
defaults with it.

Regenerate (about an hour on a quiet 2-core host)::

    python benchmarks/reference_optima.py                 # every kind, Ms <= 1.6 and 1.7
    python benchmarks/reference_optima.py pi mpadrc --ms 1.6
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import papercd as pc  # noqa: E402
from papercd.analysis import margins  # noqa: E402
from papercd.control.registry import make_controller  # noqa: E402
from papercd.plant.disturbances import Step  # noqa: E402
from papercd.tuning.robust import _Search, uncertainty_set  # noqa: E402

from _objective import PAPER_PLANT, PenaltyObjective  # noqa: E402

OUT = Path(__file__).resolve().parents[1] / "tests" / "data" / "reference_optima.json"
KINDS = ("pi", "filtered_smith_pi", "fuzzy_pid_smith", "ladrc", "ladrc2", "nladrc", "delayed_input_adrc", "padrc",
         "mpadrc")
MODEL_ARGS = {"delayed_input_adrc": "delay", "padrc": "model", "mpadrc": "model", "fuzzy_pid_smith": "model",
              "filtered_smith_pi": "model"}


def verify(kind: str, params: dict, ms_max: float, tv_max: float) -> dict:
    """Worst IAE, max Ms, max TV and stability, recomputed plant by plant from the parameters alone."""
    plants = uncertainty_set(PAPER_PLANT)
    extra = {}
    if kind in MODEL_ARGS:
        extra[MODEL_ARGS[kind]] = PAPER_PLANT if MODEL_ARGS[kind] == "model" else 8.0
    iae, tv, ms, stable = [], [], [], []
    for i in range(plants.batch_size):
        p = plants[i]
        ctrl = make_controller(kind, ts=0.05, **extra, **params)
        res = pc.simulate(p, ctrl, t_end=120.0, dt=0.05, disturbance=Step(60.0, -0.5))
        y, u, r = (np.ravel(a) for a in (res.y, res.u, res.r))
        iae.append(float(np.trapezoid(np.abs(r - y), dx=0.05)))
        tv.append(float(np.sum(np.abs(np.diff(u)))))
        m = margins(p, make_controller(kind, ts=0.05, **extra, **params), discrete=True)
        ms.append(float(m.ms))
        stable.append(bool(m.stable) and not bool(np.ravel(res.unstable)[0]))
    return {"worst_iae": max(iae), "max_ms": max(ms), "max_tv": max(tv), "stable": all(stable),
            "feasible": all(stable) and max(ms) <= ms_max and max(tv) <= tv_max}


def search(kind: str, ms_max: float, args: argparse.Namespace) -> dict:
    found = []
    t0 = time.perf_counter()
    for seed in args.seeds:
        res = pc.tune(kind, PAPER_PLANT, ms_max=ms_max, seed=seed, restarts=args.restarts,
                      generations=args.generations, budget=args.budget)
        if res.feasible:
            found.append((res.report.worst_iae, dict(res.params),
                          f"pc.tune(restarts={args.restarts}, generations={args.generations}, seed={seed})"))
        print(f"  {kind} Ms<={ms_max}: pc.tune seed {seed}: {res.report.worst_iae:.4f} "
              f"(restarts {np.round(res.convergence.restart_best, 3).tolist()}) {time.perf_counter() - t0:.0f} s",
              flush=True)
    from scipy.optimize import differential_evolution, minimize

    obj = PenaltyObjective(kind, ms_max=ms_max)
    d = obj.dim
    de = differential_evolution(obj, [(0.0, 1.0)] * d, popsize=15, maxiter=args.de_iter, seed=args.seeds[0],
                                vectorized=True, updating="deferred", polish=False, tol=0.0)
    nm = minimize(obj, de.x, method="Nelder-Mead", options={"maxfev": 200 * d, "xatol": 1e-5, "fatol": 1e-6})
    if obj.best_x is not None:
        found.append((obj.best, obj.params(obj.best_x), f"scipy differential_evolution(popsize=15, "
                      f"maxiter={args.de_iter}) + Nelder-Mead, {obj.evals} evaluations"))
    print(f"  {kind} Ms<={ms_max}: scipy DE {de.fun:.4f}, + NM {nm.fun:.4f} {time.perf_counter() - t0:.0f} s",
          flush=True)
    best_j, best_p, how = min(found, key=lambda f: f[0])
    # a last, finer polish of the best point
    prob = obj.prob
    s = _Search(prob, 10 ** 6, np.random.default_rng(0), False)
    x0 = prob.encode(best_p)
    figs = s.simulate(x0[None, :])
    v0 = s.violation(x0, {k: a[0] for k, a in figs.items()})
    x, j, v = s.slp(x0, float(figs["j"][0]), v0, 4000, step=0.005, tol=1e-5)
    if v == 0.0 and j < best_j:
        best_j, best_p, how = j, {k: float(a[0]) for k, a in prob.decode(x[None, :]).items()}, how + " + fine polish"
    params = {**{k: v for k, v in prob.fixed.items() if not isinstance(v, pc.FOPDT)},
              **{k: float(v) for k, v in best_p.items() if not isinstance(v, str)}}
    ver = verify(kind, params, ms_max, prob.tv_max)
    print(f"  {kind} Ms<={ms_max}: best {best_j:.4f} ({how}); verified {ver}", flush=True)
    assert ver["feasible"], ver
    assert abs(ver["worst_iae"] - best_j) <= 1e-9 * best_j, (ver, best_j)
    return {"kind": kind, "ms_max": ms_max, "tv_max": prob.tv_max, "objective": best_j, "params": params,
            "how": how, "verified": ver, "search_box": {n: [lo, hi] for n, lo, hi in prob.space},
            "candidates": sorted(f[0] for f in found), "seconds": time.perf_counter() - t0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("kinds", nargs="*", default=list(KINDS))
    ap.add_argument("--ms", type=float, nargs="*", default=[1.6, 1.7])
    ap.add_argument("--seeds", type=int, nargs="*", default=[101, 102])
    ap.add_argument("--restarts", type=int, default=8)
    ap.add_argument("--generations", type=int, default=40)
    ap.add_argument("--budget", type=int, default=60000)
    ap.add_argument("--de-iter", type=int, default=60)
    args = ap.parse_args()
    data = json.loads(OUT.read_text()) if OUT.exists() else {"entries": []}
    entries = {(e["kind"], e["ms_max"]): e for e in data["entries"]}
    for kind in args.kinds:
        for ms in args.ms:
            new = search(kind, ms, args)
            old = entries.get((kind, ms))
            if old is not None:
                # a reference made before a change of the controller's arithmetic no longer re-simulates
                # to its objective: it is stale, whatever its value
                ver = verify(kind, old["params"], ms, old["tv_max"])
                if not (ver["feasible"] and abs(ver["worst_iae"] - old["objective"]) <= 1e-9 * old["objective"]):
                    print(f"  the earlier reference {old['objective']:.4f} is stale (now {ver})")
                    # its point, re-verified, is still a candidate (when still feasible)
                    old = dict(old, objective=ver["worst_iae"], verified=ver,
                               how=old["how"] + " (re-verified after a change of the controller)") \
                        if ver["feasible"] else None
            # a reference only improves: a later, different search that finds less keeps the earlier point
            if old is None or new["objective"] < old["objective"] or old.get("search_box") != new["search_box"]:
                entries[(kind, ms)] = new
            else:
                print(f"  keeping the earlier reference {old['objective']:.4f} <= {new['objective']:.4f}")
            data = {"command": "python benchmarks/reference_optima.py", "plant": PAPER_PLANT.to_dict(),
                    "uncertainty": "papercd.tuning.robust.DEFAULT_UNCERTAINTY (8 corners and the centre)",
                    "scenario": "tune()'s: unit setpoint step at 0, load -0.5 at 60 s, 120 s, dt = ts = 0.05 s",
                    "papercd": pc.__version__,
                    "entries": sorted(entries.values(), key=lambda e: (KINDS.index(e["kind"]), e["ms_max"]))}
            OUT.write_text(json.dumps(data, indent=1, default=float) + "\n")


if __name__ == "__main__":
    main()
