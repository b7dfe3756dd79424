"""Tuner benchmark (issue 14): papercd's tuner against scipy's optimisers on the same objective, same run.

For each kind (default ``pi`` and ``mpadrc``) on the paper's plant at :func:`papercd.tune`'s
defaults (Ms <= 1.6, the default TV bound and box), three optimisers:

* ``pc.tune`` at its defaults (seed 0);
* ``scipy.optimize.differential_evolution`` (popsize 15, ``--de-iter`` generations, vectorised:
  one batch simulation per generation) on the penalised objective of ``benchmarks/_objective.py``;
* a multi-start Nelder-Mead (``--nm-starts`` Latin-hypercube starts, ``--nm-fev`` evaluations
  each) on the same objective.

The objective is the tuner's own problem (worst IAE over the uncertainty set, Ms and TV bounds);
scipy's optimisers see it as a penalty (an infeasible point is worse than every feasible one) and
get every point simulated and checked, as a general-purpose optimiser must. Printed per
optimiser: evaluations and seconds until the best feasible objective first comes within 1 % of
the best known point (the cached reference optimum, ``tests/data/reference_optima.json``), and
the final best with its totals; then the ratios of the seconds to 1 %.

Target: papercd reaches 1 % of the best known point in fewer seconds than both.

Run: ``python benchmarks/bench_tune.py [kind ...] [--de-iter N] [--nm-starts N] [--nm-fev N]``.

``python benchmarks/bench_tune.py pi mpadrc padrc ... --seeds 0 1 2`` instead prints, per kind and seed,
``pc.tune`` at its defaults against the reference optimum (the gap in %, evaluations, CPU seconds): the
check at three seeds that the test suite makes for PI only (M-PADRC there at one seed, for its time).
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

from _objective import PAPER_PLANT, PenaltyObjective  # noqa: E402

REF = Path(__file__).resolve().parents[1] / "tests" / "data" / "reference_optima.json"


def first_within(trace: np.ndarray, target: float) -> tuple[float, float]:
    """(evaluations, seconds) when the best objective of ``trace`` (rows: evals, seconds, J) first <= target."""
    hit = np.flatnonzero(trace[:, 2] <= target) if trace.size else np.zeros(0, int)
    return (float(trace[hit[0], 0]), float(trace[hit[0], 1])) if hit.size else (np.nan, np.nan)


def run_papercd(kind: str) -> dict:
    t0 = time.perf_counter()
    res = pc.tune(kind, PAPER_PLANT, seed=0)
    wall = time.perf_counter() - t0
    return {"name": "papercd tune (defaults)", "trace": res.convergence.trace, "best": res.report.worst_iae,
            "evals": res.report.evaluations, "seconds": wall}


def run_de(kind: str, iters: int) -> dict:
    from scipy.optimize import differential_evolution

    obj = PenaltyObjective(kind, ms_max=1.6)
    obj.reset_clock()
    differential_evolution(obj, [(0.0, 1.0)] * obj.dim, popsize=15, maxiter=iters, seed=0, vectorized=True,
                           updating="deferred", polish=False, tol=0.0)
    return {"name": f"scipy differential_evolution (popsize 15, {iters} gen)", "trace": np.array(obj.trace),
            "best": obj.best, "evals": obj.evals, "seconds": time.perf_counter() - obj.t0}


def run_nm(kind: str, starts: int, fev: int) -> dict:
    from scipy.optimize import minimize
    from scipy.stats import qmc

    obj = PenaltyObjective(kind, ms_max=1.6)
    obj.reset_clock()
    for x0 in qmc.LatinHypercube(d=obj.dim, seed=0).random(starts):
        minimize(obj, x0, method="Nelder-Mead", options={"maxfev": fev, "xatol": 1e-6, "fatol": 1e-6})
    return {"name": f"multi-start Nelder-Mead ({starts} x {fev})", "trace": np.array(obj.trace), "best": obj.best,
            "evals": obj.evals, "seconds": time.perf_counter() - obj.t0}


def seeds_report(kinds: list[str], seeds: list[int], refs: dict) -> None:
    """``pc.tune`` at its defaults (Ms <= 1.6) per kind and seed: worst IAE, gap to the reference, CPU seconds."""
    print(f"  {'kind':20s} {'seed':>4s} {'worst IAE':>10s} {'reference':>10s} {'gap %':>7s} {'evals':>6s} "
          f"{'CPU s':>6s}")
    for kind in kinds:
        for seed in seeds:
            c0 = time.process_time()
            res = pc.tune(kind, PAPER_PLANT, seed=seed)
            cpu = time.process_time() - c0
            ref = refs[(kind, 1.6)]
            gap = 100 * (res.report.worst_iae / ref - 1) if res.feasible else np.inf
            print(f"  {kind:20s} {seed:4d} {res.report.worst_iae:10.4f} {ref:10.4f} {gap:7.2f} "
                  f"{res.report.evaluations:6d} {cpu:6.1f}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("kinds", nargs="*", default=["pi", "mpadrc"])
    ap.add_argument("--de-iter", type=int, default=40)
    ap.add_argument("--nm-starts", type=int, default=8)
    ap.add_argument("--nm-fev", type=int, default=300)
    ap.add_argument("--seeds", type=int, nargs="*", default=None,
                    help="instead of the peers: pc.tune at its defaults at these seeds, gap to the reference")
    args = ap.parse_args()
    refs = {(e["kind"], e["ms_max"]): e["objective"] for e in json.loads(REF.read_text())["entries"]}
    if args.seeds is not None:
        seeds_report(args.kinds, args.seeds, refs)
        return
    # warm-up: imports and the compiled kernels' first calls are nobody's cost
    pc.tune("pi", PAPER_PLANT, budget=16, restarts=1)
    for kind in args.kinds:
        best_known = refs[(kind, 1.6)]
        target = 1.01 * best_known
        print(f"\n{kind}: best known {best_known:.4f} (reference optimum), target {target:.4f}")
        rows = [run_papercd(kind), run_de(kind, args.de_iter), run_nm(kind, args.nm_starts, args.nm_fev)]
        print(f"  {'optimiser':48s} {'evals to 1%':>11s} {'s to 1%':>8s} {'best':>9s} {'evals':>6s} {'s':>7s}")
        for r in rows:
            r["to_eval"], r["to_s"] = first_within(r["trace"], target)
            print(f"  {r['name']:48s} {r['to_eval']:11.0f} {r['to_s']:8.1f} {r['best']:9.4f} {r['evals']:6d} "
                  f"{r['seconds']:7.1f}")
        mine = rows[0]["to_s"]
        for r in rows[1:]:
            ratio = r["to_s"] / mine if np.isfinite(r["to_s"]) and np.isfinite(mine) else np.nan
            print(f"  seconds to 1 %: {r['name'].split(' (')[0]} / papercd = {ratio:.2f}"
                  + ("" if np.isfinite(r["to_s"]) else " (never reached 1 %)"))
        met = np.isfinite(mine) and all(not np.isfinite(r["to_s"]) or r["to_s"] > mine for r in rows[1:])
        print(f"  target (papercd first to 1 %): {'met' if met else 'NOT met'}")


if __name__ == "__main__":
    main()
