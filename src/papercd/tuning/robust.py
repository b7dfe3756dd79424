"""One robust tuner for every controller kind: worst-case IAE at a bounded Ms over an uncertainty set.

Problem (the same for every kind in the registry)::

    minimise   max_p IAE_p(x)            (objective="worst"; "mean": the mean over p)
    subject to Ms_p(x) <= ms_max         for every plant p of the set (frequency domain, exact delays)
               closed loop stable        for every p (argument principle, and the simulation stays bounded)
               TV_p(u) <= tv_max         for every p
    over       x in a box, log-scaled per parameter (the kind's ``search_space`` classmethod)

* **Scenario** (the paper's, on a shorter horizon for speed): unit setpoint
  step at ``t = 0``, load step ``-0.5`` at the process input at
  ``t = 60 s``, horizon ``0 .. 120 s``, ``dt = ts = 0.05 s`` unless ``ts`` is
  given. ``IAE`` is the trapezoidal integral of ``|r - y|`` over the whole
  horizon; ``TV = sum |u[k+1] - u[k]|``.
* **Uncertainty set** (default): gain ``+/- 20 %``, time constant
  ``+/- 30 %``, delay ``+/- 20 %`` of the nominal process: the 8 corners and the
  centre. Controllers keep the nominal model ``(K_m, T_m, l_m)``.
* **Frequency-domain checks** analyse the sampled loop that actually runs
  (discrete controller at ``ts``, exact ZOH process;
  :func:`papercd.analysis.margins` with ``discrete=True``); the final report
  also gives the continuous-time ``Ms``.
* **Optimiser**: differential evolution (DE/best/1/bin, ``F`` dithered in
  ``[0.5, 1)``, ``CR = 0.7``, Latin-hypercube start, population ``max(8, 6 d)``),
  with Deb's feasibility rules (a feasible candidate beats an infeasible one;
  feasible ones compare by objective, infeasible ones by total violation).
  Written here rather than calling ``scipy.optimize.differential_evolution``
  for two reasons: (1) a whole generation is simulated as *one* batch
  (candidates x plants loops in one :func:`papercd.simulate` call), and
  (2) the expensive frequency-domain check (a ``linear_form`` and margins on
  every plant) is evaluated lazily — only for a trial that could replace its
  target (its simulated objective is better, or the target is infeasible) —
  which scipy's penalty interface cannot express. Population methods beat a
  sequential Nelder-Mead here because the engine's per-step cost hardly
  grows with the batch: 270 loops cost about as much as 9.
* **FuzzyPID-FSmith** is nonlinear: its frequency-domain checks use the
  frozen-gain linear form (its initial gains, as ``linear_form`` gives it);
  the online gain adaptation acts only in the simulation (IAE, TV, bounded).
  Han's NLADRC and PNLADRC likewise: their ``linear_form`` is the small-signal
  linearisation (errors inside ``fal``'s linear zones), and ``fal`` acts only in
  the simulation.
* **Deterministic** for a given ``seed`` (numpy ``default_rng``); the budget
  counts simulated candidates and is the same for every kind.
* **Infeasible** (no candidate meets every constraint on every plant): the
  result has ``feasible=False``, ``controller=None`` and a message naming the
  violated constraints of the least-violating candidate.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._validation import check_no_kwargs, check_scalar_positive
from ..control.base import Controller
from ..plant.fopdt import FOPDT

__all__ = ["tune", "TuneResult", "TuneReport", "DEFAULT_UNCERTAINTY", "uncertainty_set", "search_box"]

#: Default relative half-ranges of the uncertainty set (8 corners + centre).
DEFAULT_UNCERTAINTY = {"gain": 0.2, "time_constant": 0.3, "delay": 0.2}

def search_box(kind: str, plant: FOPDT) -> list[tuple[str, float, float]]:
    """The search box of ``kind`` around the nominal ``plant``: its class's ``search_space(K, T, l)``.

    A delay-free model gets ``l = 0.1 T`` for the bounds that scale with the dead time
    (a filter time, a predictor's filter).

    Parameters
    ----------
    kind : str
        A tunable kind (:func:`papercd.control.registry.tunable_kinds`).
    plant : FOPDT
        The nominal process (its first loop).

    Returns
    -------
    list of (name, low, high)

    Raises
    ------
    ValueError
        If ``kind`` is unknown or cannot be tuned.
    """
    from ..control.registry import tunable_kinds

    kinds = tunable_kinds()
    if kind not in kinds:
        raise ValueError(f"kind must be one of {', '.join(sorted(kinds))}, got {kind!r}")
    k, t, l = float(plant.gain[0]), float(plant.time_constant[0]), float(plant.delay[0])
    return kinds[kind].search_space(k, t, l if l > 0 else 0.1 * t)


_T_END, _T_LOAD, _LOAD, _TS = 120.0, 60.0, -0.5, 0.05


@dataclass
class TuneReport:
    """Achieved figures of a tuned controller on every plant of the set (arrays over plants).

    Attributes
    ----------
    worst_iae, mean_iae : float
        Largest and mean IAE over the set.
    iae, tv : numpy.ndarray
        IAE and control total variation per plant.
    ms, gm, pm, dm : numpy.ndarray
        Sampled-loop Ms, gain margin, phase margin (deg), delay margin (s) per plant.
    ms_continuous : numpy.ndarray
        Ms of the continuous-time equivalent per plant.
    stable : numpy.ndarray
        Frequency-domain closed-loop stability per plant (sampled loop).
    sim_stable : numpy.ndarray
        The fresh simulation stayed bounded per plant.
    evaluations : int
        Candidates simulated (the budget used).
    margin_checks : int
        Candidates whose frequency-domain constraints were evaluated.
    loop_steps : int
        Simulated loop-steps in total (candidates x plants x steps, with the final check).
    wall_time : float
        Seconds.
    """

    worst_iae: float
    mean_iae: float
    iae: np.ndarray
    tv: np.ndarray
    ms: np.ndarray
    gm: np.ndarray
    pm: np.ndarray
    dm: np.ndarray
    ms_continuous: np.ndarray
    stable: np.ndarray
    sim_stable: np.ndarray
    evaluations: int
    margin_checks: int
    loop_steps: int
    wall_time: float


@dataclass
class TuneResult:
    """Outcome of :func:`tune`.

    Attributes
    ----------
    kind : str
        Controller kind.
    feasible : bool
        Every constraint holds on every plant (re-checked after the search).
    controller : Controller or None
        The tuned controller (nominal model, sample time ``ts``); ``None`` when infeasible.
    params : dict
        Constructor parameters of the best candidate (tuned and fixed, without the model).
    report : TuneReport
        Achieved figures of the best candidate (the least-violating one when infeasible).
    message : str
        A one-line summary; for an infeasible result it names the violated constraints.
    plants : FOPDT
        The uncertainty set.
    settings : dict
        ``ms_max``, ``tv_max``, ``objective``, ``budget``, ``seed``, ``ts``, scenario and search box.
    """

    kind: str
    feasible: bool
    controller: Controller | None
    params: dict
    report: TuneReport
    message: str
    plants: FOPDT
    settings: dict = field(default_factory=dict)

    def __repr__(self) -> str:
        return f"TuneResult(kind={self.kind!r}, feasible={self.feasible}, params={self.params}, {self.message!r})"


# --------------------------------------------------------------------------- uncertainty
def uncertainty_set(plant: FOPDT, uncertainty: Any = None) -> FOPDT:
    """The plants of an uncertainty set around a nominal process.

    Parameters
    ----------
    plant : FOPDT
        Nominal process (single, positive gain).
    uncertainty : None, dict, FOPDT or sequence of (g, t, d)
        ``None``: :data:`DEFAULT_UNCERTAINTY`. A dict of relative half-ranges
        (keys ``gain``, ``time_constant``, ``delay``; missing keys are 0): the
        ``2^3`` corners and the centre. A batched FOPDT: those plants. A
        sequence of multiplicative factor triples ``(gain, time_constant, delay)``.

    Returns
    -------
    FOPDT
        A batch of plants.

    Raises
    ------
    ValueError
        If a plant of the set is non-physical: gain or time constant ``<= 0``
        or delay ``< 0``.
    """
    if not isinstance(plant, FOPDT) or plant.batch_size != 1:
        raise ValueError("plant must be a single papercd FOPDT (the nominal process)")
    if float(plant.gain[0]) <= 0:
        raise ValueError(f"the nominal plant's gain must be > 0, got {float(plant.gain[0])!r}")
    k, t, l = float(plant.gain[0]), float(plant.time_constant[0]), float(plant.delay[0])
    if uncertainty is None:
        uncertainty = DEFAULT_UNCERTAINTY
    if isinstance(uncertainty, FOPDT):
        ps = uncertainty
        bad = np.asarray(ps.gain) <= 0
        if np.any(bad):
            raise ValueError(f"uncertainty set has non-physical plants: gain must be > 0, got "
                             f"{np.asarray(ps.gain)[bad].tolist()}")
        return ps
    if isinstance(uncertainty, dict):
        unknown = set(uncertainty) - {"gain", "time_constant", "delay"}
        if unknown:
            raise ValueError(f"uncertainty keys must be 'gain', 'time_constant', 'delay'; got {sorted(unknown)}")
        r = {}
        for name in ("gain", "time_constant", "delay"):
            v = uncertainty.get(name, 0.0)
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise ValueError(f"uncertainty[{name!r}] must be a relative half-range (a number), got {v!r}") \
                    from None
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"uncertainty[{name!r}] must be a finite relative half-range >= 0, got {v!r}")
            limit_ok = v <= 1.0 if name == "delay" else v < 1.0
            if not limit_ok:
                what = "a negative delay" if name == "delay" else f"a non-positive {name.replace('_', ' ')}"
                rng = "[0, 1]" if name == "delay" else "[0, 1)"
                raise ValueError(f"uncertainty[{name!r}]={v!r} gives {what} (1 - {v!r}); "
                                 f"it must be in {rng} for a physical plant")
            r[name] = v
        corners = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, -1).T
        fac = np.vstack([1.0 + corners * np.array([r["gain"], r["time_constant"], r["delay"]]), np.ones((1, 3))])
    else:
        fac = np.asarray(uncertainty, dtype=float)
        if fac.ndim != 2 or fac.shape[1] != 3 or fac.shape[0] < 1:
            raise ValueError("uncertainty must be None, a dict of relative half-ranges, a FOPDT batch, or a "
                             f"sequence of (gain, time_constant, delay) factors; got shape {fac.shape}")
        if not np.all(np.isfinite(fac)):
            raise ValueError("uncertainty factors must be finite")
    for j, name in enumerate(("gain", "time_constant", "delay")):
        bad = fac[:, j] < 0 if name == "delay" else fac[:, j] <= 0
        if np.any(bad):
            rng = ">= 0" if name == "delay" else "> 0"
            raise ValueError(f"uncertainty set has non-physical plants: {name} factor must be {rng}, got "
                             f"{fac[bad, j].tolist()}")
    return FOPDT(k * fac[:, 0], t * fac[:, 1], l * fac[:, 2])


# --------------------------------------------------------------------------- the search
class _Problem:
    """Decoding, batched simulation and the frequency-domain check of one tuning problem."""

    def __init__(self, kind: str, plant: FOPDT, plants: FOPDT, ms_max: float, tv_max: float, objective: str,
                 ts: float, t_end: float, t_load: float, fixed: dict) -> None:
        from ..analysis._core import PlantSet

        self.kind, self.nominal, self.plants = kind, plant, plants
        self.ms_max, self.tv_max, self.objective, self.ts = ms_max, tv_max, objective, ts
        self.t_end, self.t_load = t_end, t_load
        self.n = plants.batch_size
        self.plantset = PlantSet.from_fopdt(plants)
        from ..control.registry import controller_class

        cls = controller_class(kind)
        space = search_box(kind, plant)
        self.fixed = {**cls.fixed_defaults, **fixed}
        searched = []
        for name, lo, hi in space:
            if name in self.fixed or (name == "ko" and "wo" in self.fixed):
                continue
            searched.append((name, float(lo), float(hi)))
        if not searched:
            raise ValueError(f"every tuning parameter of {kind!r} is fixed; nothing to tune")
        self.space = searched
        self.lo = np.log(np.array([s[1] for s in searched]))
        self.hi = np.log(np.array([s[2] for s in searched]))
        self.model_kwargs: dict[str, Any] = {}
        for arg in cls.model_args:
            if arg not in self.fixed:
                self.model_kwargs[arg] = plant if arg == "model" else float(plant.delay[0])
        self.n_steps = int(round(t_end / ts)) + 1
        self.loop_steps = 0
        self.margin_checks = 0

    @property
    def dim(self) -> int:
        return len(self.space)

    def decode(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """Unit-cube points ``(P, d)`` to constructor parameters ``{name: (P,)}`` (``ko`` becomes ``wo``)."""
        v = np.exp(self.lo + np.clip(x, 0.0, 1.0) * (self.hi - self.lo))
        out = {name: v[:, j] for j, (name, _, _) in enumerate(self.space)}
        if "ko" in out:
            ko = out.pop("ko")
            wc = out["wc"] if "wc" in out else np.full(ko.shape, float(self.fixed["wc"]))
            out["wo"] = ko * wc
        return out

    def build(self, params: dict[str, Any]) -> Controller:
        from ..control.registry import make_controller

        return make_controller(self.kind, ts=self.ts, **self.model_kwargs, **self.fixed, **params)

    def simulate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Simulate candidates ``x`` on every plant as one batch: ``(J, iae, tv, sim_ok)``, ``(P,)``/``(P, n)``."""
        from ..plant.disturbances import Step
        from ..sim.engine import simulate

        p, n = x.shape[0], self.n
        params = {k: np.repeat(v, n) for k, v in self.decode(x).items()}
        ctrl = self.build(params)
        tiled = FOPDT(np.tile(self.plants.gain, p), np.tile(self.plants.time_constant, p),
                      np.tile(self.plants.delay, p))
        # a generation's records are reduced to figures at once and dropped: the next one's reuse
        # their pages through simulate's record cache (sim/_records.py); for the whole tuner that is
        # small (fresh pages 1.02x, an own pool 1.01x: benchmarks/bench_buffers.py, tune block)
        res = simulate(tiled, ctrl, t_end=self.t_end, dt=self.ts, disturbance=Step(self.t_load, _LOAD))
        self.loop_steps += p * n * res.t.size
        return self._figures(res, p)

    def _figures(self, res, p: int):
        n = self.n
        y = res.y.reshape(res.t.size, p, n)
        r = res.r.reshape(res.t.size, p, n)
        u = res.u.reshape(res.t.size, p, n)
        with np.errstate(all="ignore"):
            e = np.abs(r - y)
            iae = np.trapezoid(e, dx=self.ts, axis=0)
            tv = np.abs(np.diff(u, axis=0)).sum(axis=0)
        sim_ok = ~np.asarray(res.unstable).reshape(p, n) & np.isfinite(iae) & np.isfinite(tv)
        iae = np.where(sim_ok, iae, np.inf)
        j = iae.max(axis=1) if self.objective == "worst" else iae.mean(axis=1)
        return j, iae, np.where(sim_ok, tv, np.inf), sim_ok

    def check(self, params: dict[str, float], full: bool = False) -> dict[str, Any]:
        """Frequency-domain figures of one candidate on every plant (sampled loop, exact delays).

        ``full=False`` computes only what the constraints need (stability and Ms).
        """
        from ..analysis._core import ControllerEval
        from ..analysis.margins import _margins_core

        self.margin_checks += 1
        ctrl = self.build(params)
        try:
            return _margins_core(ControllerEval(ctrl.linear_form(), discrete=True), self.plantset, only_ms=not full)
        except ValueError as exc:  # e.g. a loop that cannot be analysed: treat as violating everything
            nan = np.full(self.n, np.nan)
            return {"stable": np.zeros(self.n, bool), "ms": np.full(self.n, np.inf), "gm": nan, "pm": nan,
                    "dm": nan, "error": str(exc)}

    def violation(self, fd: dict[str, Any], tv: np.ndarray, sim_ok: np.ndarray) -> float:
        """Total constraint violation (0 = feasible): 2 per unstable plant plus relative excesses."""
        stable = fd["stable"] & sim_ok
        v = 2.0 * np.sum(~stable)
        ms = np.where(stable, fd["ms"], self.ms_max)
        v += np.sum(np.maximum(0.0, ms / self.ms_max - 1.0))
        v += np.sum(np.where(sim_ok, np.maximum(0.0, tv / self.tv_max - 1.0), 0.0))
        return float(v)


def _key(feasible: bool, j: float, viol: float) -> tuple[int, float]:
    return (0, j) if feasible else (1, viol)


def _search(prob: _Problem, budget: int, rng: np.random.Generator, progress: bool):
    from scipy.stats import qmc

    d = prob.dim
    npop = min(max(8, 6 * d), budget)
    x = qmc.LatinHypercube(d=d, seed=rng).random(npop)
    j, _, tv, ok = prob.simulate(x)
    evals = npop
    feas = np.zeros(npop, bool)
    viol = np.zeros(npop)
    for i in range(npop):
        fd = prob.check({k: float(v[0]) for k, v in prob.decode(x[i:i + 1]).items()})
        viol[i] = prob.violation(fd, tv[i], ok[i])
        feas[i] = viol[i] == 0.0
    gen = 0
    shown, since = "", 0  # the last progress line printed, and its generation
    while evals + npop <= budget:
        gen += 1
        best = min(range(npop), key=lambda i: _key(feas[i], j[i], viol[i]))
        f = rng.uniform(0.5, 1.0)
        trials = np.empty_like(x)
        for i in range(npop):
            r1, r2 = rng.choice([k for k in range(npop) if k != i], 2, replace=False)
            mutant = x[best] + f * (x[r1] - x[r2])
            cross = rng.random(d) < 0.7
            cross[rng.integers(d)] = True
            trials[i] = np.clip(np.where(cross, mutant, x[i]), 0.0, 1.0)
        jt, _, tvt, okt = prob.simulate(trials)
        evals += npop
        for i in range(npop):
            if feas[i] and not (okt[i].all() and jt[i] <= j[i] and np.all(tvt[i] <= prob.tv_max)):
                continue  # cannot beat a feasible target: skip the expensive check
            fd = prob.check({k: float(v[0]) for k, v in prob.decode(trials[i:i + 1]).items()})
            vt = prob.violation(fd, tvt[i], okt[i])
            if _key(vt == 0.0, jt[i], vt) <= _key(feas[i], j[i], viol[i]):
                x[i], j[i], viol[i], feas[i] = trials[i], jt[i], vt, vt == 0.0
        if progress:
            b = min(range(npop), key=lambda i: _key(feas[i], j[i], viol[i]))
            state = f"J = {j[b]:.4g}" if feas[b] else f"infeasible (violation {viol[b]:.3g})"
            line = f"best {state}, {int(feas.sum())}/{npop} feasible"
            last_gen = evals + npop > budget
            # a line when something changed (and the last one): not the same line generation after generation
            if line != shown or last_gen:
                same = f" (unchanged since generation {since})" if line == shown else ""
                print(f"tune({prob.kind!r}) generation {gen}: {evals} evaluations, {line}{same}")
                if line != shown:
                    shown, since = line, gen
    best = min(range(npop), key=lambda i: _key(feas[i], j[i], viol[i]))
    return x[best], evals


def tune(kind: str, plant: FOPDT, uncertainty: Any = None, ms_max: float = 1.6, objective: str = "worst",
         tv_max: float | None = None, budget: int = 1000, seed: int = 0, ts: float | None = None,
         progress: bool = False, *, t_end: float = _T_END, t_load: float = _T_LOAD, **fixed: Any) -> TuneResult:
    """Tune a controller of any registered kind for worst-case (or mean) IAE at a bounded Ms.

    See the module docstring for the problem, the scenario and the optimiser.

    Parameters
    ----------
    kind : str
        A registered kind with a search space
        (:func:`papercd.control.registry.tunable_kinds`): ``"pi"``, ``"ladrc"``,
        ``"delayed_input_adrc"``, ``"padrc"``, ``"mpadrc"``, ``"fuzzy_pid_smith"``,
        ``"filtered_smith_pi"``, or a kind defined later.
    plant : FOPDT
        Nominal process; it is also every controller's internal model.
    uncertainty : None, dict, FOPDT or sequence
        The plant set (see :func:`uncertainty_set`); default gain ``+/- 20 %``,
        time constant ``+/- 30 %``, delay ``+/- 20 %`` (corners and centre).
    ms_max : float
        Bound on the peak sensitivity on every plant, ``> 1``.
    objective : {"worst", "mean"}
        Largest or mean IAE over the set.
    tv_max : float, optional
        Bound on the control total variation on every plant. Default: 4 times
        the least TV any controller needs for the scenario on the set's
        lowest-gain plant (a monotone command: ``1 / K_min + 0.5``).
    budget : int
        Candidates to simulate (``>= 8``); the same for every kind.
    seed : int
        Seed of the search (the result is deterministic for a given seed).
    ts : float, optional
        Controller sample time and simulation step (default 0.05 s); the
        model delay (the plant's) may be any fraction of samples of it: the
        predictors' internal models take it exactly.
    progress : bool
        Print one line per generation.
    t_end, t_load : float
        Horizon and time of the load step (default 120 s and 60 s).
    **fixed
        Constructor arguments held fixed (removed from the search if they are
        tuning parameters, e.g. ``tf=8.0``, ``wo=...``; or options such as
        ``feedback="weighted"``, ``u_min=...``).

    Returns
    -------
    TuneResult

    Raises
    ------
    ValueError
        Unknown kind or objective, ``ms_max <= 1``, ``budget < 8``, or an
        uncertainty set with non-physical plants.

    Examples
    --------
    >>> import papercd as pc
    >>> res = pc.tune("pi", pc.FOPDT(1.14, 2.43, 8.0), budget=40)
    >>> res.feasible, bool(max(res.report.ms) <= 1.6)
    (True, True)
    """
    from ..analysis._core import ControllerEval, PlantSet
    from ..analysis.margins import _margins_core

    from ..control.registry import tunable_kinds

    t0 = time.perf_counter()
    if kind not in tunable_kinds():
        raise ValueError(f"kind must be one of {', '.join(sorted(tunable_kinds()))}, got {kind!r}")
    if objective not in ("worst", "mean"):
        raise ValueError(f"objective must be 'worst' or 'mean', got {objective!r}")
    try:
        ms_max = float(ms_max)
    except (TypeError, ValueError):
        raise ValueError(f"ms_max must be a number in (1, inf), got {ms_max!r}") from None
    if not np.isfinite(ms_max) or ms_max <= 1.0:
        raise ValueError(f"ms_max must be a finite value in (1, inf) (Ms >= 1 for any loop whose gain rolls "
                         f"off), got {ms_max!r}")
    if isinstance(budget, bool) or not isinstance(budget, (int, np.integer)) or budget < 8:
        raise ValueError(f"budget must be an integer >= 8 (candidates to simulate), got {budget!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"seed must be an integer, got {seed!r}")
    ts = _TS if ts is None else check_scalar_positive("ts", ts)
    t_end = check_scalar_positive("t_end", t_end)
    t_load = check_scalar_positive("t_load", t_load)
    if t_load >= t_end:
        raise ValueError(f"t_load must be before t_end={t_end!r}, got {t_load!r}")
    if "ts" in fixed or "ko" in fixed:
        check_no_kwargs("tune()", {k: fixed[k] for k in ("ts", "ko") if k in fixed},
                        ("constructor arguments of the kind, except ts (give ts=) and the model"))
    plants = uncertainty_set(plant, uncertainty)
    if tv_max is None:
        tv_max = 4.0 * (1.0 / float(np.min(plants.gain)) + abs(_LOAD))
    tv_max = check_scalar_positive("tv_max", tv_max)
    prob = _Problem(kind, plant, plants, ms_max, tv_max, objective, ts, t_end, t_load, fixed)
    rng = np.random.default_rng(int(seed))
    x_best, evals = _search(prob, int(budget), rng, progress)

    # ---- re-check the winner from scratch: fresh controller, fresh margins, fresh simulation
    params = {k: float(v[0]) for k, v in prob.decode(x_best[None, :]).items()}
    ctrl = prob.build(params)
    fd = prob.check(params, full=True)
    _, iae, tv, sim_ok = prob.simulate(x_best[None, :])
    try:
        ms_c = _margins_core(ControllerEval(ctrl.linear_form(), discrete=False), PlantSet.from_fopdt(plants))["ms"]
    except ValueError:
        ms_c = np.full(prob.n, np.nan)
    viol = prob.violation(fd, tv[0], sim_ok[0])
    feasible = viol == 0.0
    report = TuneReport(worst_iae=float(np.max(iae[0])), mean_iae=float(np.mean(iae[0])), iae=iae[0], tv=tv[0],
                        ms=np.asarray(fd["ms"], float), gm=np.asarray(fd["gm"], float),
                        pm=np.asarray(fd["pm"], float), dm=np.asarray(fd["dm"], float),
                        ms_continuous=np.asarray(ms_c, float), stable=np.asarray(fd["stable"], bool),
                        sim_stable=sim_ok[0], evaluations=evals, margin_checks=prob.margin_checks,
                        loop_steps=prob.loop_steps, wall_time=time.perf_counter() - t0)
    shown = {k: round(v, 4) for k, v in params.items()}
    if feasible:
        message = (f"{kind}: worst IAE {report.worst_iae:.4g}, mean {report.mean_iae:.4g}, max Ms "
                   f"{np.max(report.ms):.3f} <= {ms_max:g}, stable on all {prob.n} plants, max TV "
                   f"{np.max(report.tv):.3g} <= {tv_max:.3g}; {evals} evaluations")
    else:
        stable = report.stable & report.sim_stable
        parts = []
        if not stable.all():
            parts.append(f"unstable on {int(np.sum(~stable))} of {prob.n} plants")
        over = stable & (report.ms > ms_max)
        if over.any():
            parts.append(f"Ms up to {np.max(report.ms[over]):.3f} > ms_max={ms_max:g} on {int(over.sum())} plants")
        tv_over = report.sim_stable & (report.tv > tv_max)
        if tv_over.any():
            parts.append(f"TV up to {np.max(report.tv[tv_over]):.3g} > tv_max={tv_max:.3g}")
        if "error" in fd:
            parts.append(fd["error"])
        message = (f"infeasible: no {kind} candidate of the {evals} evaluated met every constraint on all "
                   f"{prob.n} plants; the least-violating one {shown} is {'; '.join(parts)}")
        ctrl = None
    settings = {"ms_max": ms_max, "tv_max": tv_max, "objective": objective, "budget": int(budget), "seed": int(seed),
                "ts": ts, "dt": ts, "t_end": t_end, "t_load": t_load, "load": _LOAD,
                "search_box": {n: (lo, hi) for n, lo, hi in prob.space}, "fixed": dict(prob.fixed),
                "frequency_check": "sampled loop (discrete=True)"}
    return TuneResult(kind=kind, feasible=feasible, controller=ctrl, params={**params, **{
        k: v for k, v in prob.fixed.items() if not isinstance(v, FOPDT)}}, report=report, message=message,
        plants=plants, settings=settings)
