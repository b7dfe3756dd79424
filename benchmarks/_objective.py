"""The tuner's problem as a plain penalised objective, for scipy's optimisers (not a benchmark).

``PenaltyObjective(kind, ...)(X)`` evaluates unit-cube points ``X`` (``(P, d)``
or ``(d,)``) of :func:`papercd.tune`'s search box:

    f(x) = J(x)                          if every constraint holds
    f(x) = J_cap + RHO * violation(x)    otherwise

with ``J`` the worst-case IAE over the uncertainty set and the violation
papercd's own (2 per unstable plant plus the relative excesses of Ms, TV,
peak and kick). An infeasible point is worse than every feasible one (the
same order as Deb's rules for these two classes), so the optimum is the
tuner's. Every point is simulated (in one batch per call) and gets the
frequency-domain check (with the tuner's cheap screen, which only skips work
for points that are infeasible anyway): no laziness that a general-purpose
optimiser could not have. It counts evaluations and time and keeps the best
feasible point with its time of discovery.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

import papercd as pc
from papercd.tuning.robust import _Problem, uncertainty_set

PAPER_PLANT = pc.FOPDT(1.14, 2.43, 8.0)
J_CAP, RHO = 1.0e3, 1.0e3


class PenaltyObjective:
    """Penalised tuning objective over the unit cube of :func:`papercd.tune`'s search box."""

    def __init__(self, kind: str, ms_max: float = 1.6, tv_max: float | None = None, plant: pc.FOPDT = PAPER_PLANT,
                 bounds: dict | None = None, **fixed: Any) -> None:
        plants = uncertainty_set(plant)
        if tv_max is None:
            tv_max = 4.0 * (1.0 / float(np.min(plants.gain)) + 0.5)  # tune()'s default
        self.prob = _Problem(kind, plant, plants, ms_max, tv_max, "worst", 0.05, 120.0, 60.0, fixed, bounds=bounds)
        self.dim = self.prob.dim
        self.evals = 0
        self.t0 = time.perf_counter()
        self.best = np.inf
        self.best_x: np.ndarray | None = None
        self.trace: list[tuple[int, float, float]] = []  # (evaluations, seconds, best feasible J)

    def reset_clock(self) -> None:
        self.t0 = time.perf_counter()

    def __call__(self, x: np.ndarray) -> np.ndarray | float:
        x = np.asarray(x, float)
        single = x.ndim == 1
        # scipy's vectorised differential_evolution passes (d, P)
        pts = x[None, :] if single else (x.T if x.shape[0] == self.dim and x.shape[1] != self.dim else x)
        pts = np.clip(pts, 0.0, 1.0)
        figs = self.prob.simulate(pts)
        out = np.empty(pts.shape[0])
        for i in range(pts.shape[0]):
            row = {k: v[i] for k, v in figs.items()}
            params = {k: float(v[0]) for k, v in self.prob.decode(pts[i:i + 1]).items()}
            viol = self.prob.violation(self.prob.check(params, screen=True), row)
            j = float(figs["j"][i])
            self.evals += 1
            if viol == 0.0:
                out[i] = j
                if j < self.best:
                    self.best, self.best_x = j, pts[i].copy()
                    self.trace.append((self.evals, time.perf_counter() - self.t0, j))
            else:
                out[i] = J_CAP + RHO * viol
        return float(out[0]) if single else out

    def params(self, x: np.ndarray) -> dict[str, float]:
        """Constructor parameters of a unit-cube point."""
        return {k: float(v[0]) for k, v in self.prob.decode(np.asarray(x, float)[None, :]).items()}
