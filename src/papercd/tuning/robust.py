"""One robust tuner for every controller kind: worst-case IAE at a bounded Ms over an uncertainty set.

Problem (the same for every kind in the registry)::

    minimise   max_p IAE_p(x)            (objective="worst"; "mean": the mean over p)
    subject to Ms_p(x) <= ms_max         for every plant p of the set (frequency domain, exact delays)
               closed loop stable        for every p (argument principle, and the simulation stays bounded)
               TV_p(u) <= tv_max         for every p
               max |u_p| <= u_peak_max   for every p (optional)
               kick_p <= kick_max        for every p (optional; the peak |u| before the output can respond)
    over       x in a box, log-scaled per parameter (the kind's ``search_space`` classmethod, or ``bounds=``)

* **Scenario** (the paper's, on a shorter horizon for speed): unit setpoint
  step at ``t = 0``, load step ``-0.5`` at the process input at
  ``t = 60 s``, horizon ``0 .. 120 s``, ``dt = ts = 0.05 s`` unless ``ts`` is
  given. ``IAE`` is the trapezoidal integral of ``|r - y|`` over the whole
  horizon; ``TV = sum |u[k+1] - u[k]|``; the *kick* on plant ``p`` is
  ``max |u(t)|`` for ``t < l_p``, what the controller commands on the setpoint
  step before any of it can show in the measurement.
* **Uncertainty set** (default): gain ``+/- 20 %``, time constant
  ``+/- 30 %``, delay ``+/- 20 %`` of the nominal process: the 8 corners and the
  centre. Controllers keep the nominal model ``(K_m, T_m, l_m)``.
* **Frequency-domain checks** analyse the sampled loop that actually runs
  (discrete controller at ``ts``, exact ZOH process;
  :func:`papercd.analysis.margins` with ``discrete=True``); the final report
  also gives the continuous-time ``Ms``.
* **Actuator limits**: ``u_min``, ``u_max`` and ``rate_limit`` are constructor
  options of every kind and pass through ``**fixed``; the simulation (IAE, TV,
  kick) then runs with them, the frequency-domain checks analyse the linear
  loop (the limits inactive).
* **Optimiser** (:func:`tune` documents the defaults): ``restarts``
  independent searches, each a differential evolution (DE/best/1/bin, ``F``
  dithered in ``[0.5, 1)``, ``CR = 0.7``, Latin-hypercube start) followed by a
  local polish of its best point (a pattern search on the constrained problem
  whose ``2 d`` poll directions are a fresh random orthonormal basis at every
  iteration, so it can follow a curved constraint boundary; the step doubles
  after a success and halves after a failure). Candidates compare by Deb's
  feasibility rules (a feasible candidate beats an infeasible one; feasible
  ones compare by objective, infeasible ones by total violation). Written here
  rather than calling ``scipy.optimize`` for two reasons: (1) a whole
  generation, or a whole poll, is simulated as *one* batch (candidates x plants
  loops in one :func:`papercd.simulate` call: a candidate costs about 1 ms on
  9 plants), and (2) the frequency-domain check (a ``linear_form`` and margins
  on every plant, about 10 times a simulation) is evaluated lazily, only for a
  candidate that could be accepted (its simulated objective is better than
  what it would replace), and in the order of that objective, which scipy's
  interfaces cannot express. ``benchmarks/bench_tune.py`` compares the result
  with scipy's ``differential_evolution`` and a multi-start Nelder-Mead on the
  same objective.
* **Convergence evidence** (:class:`TuneConvergence`): the best objective of
  every restart (their spread: restarts that agree found the same optimum),
  the parameters that end on a bound of the search box, and the constraints
  that bind at the optimum (Ms, TV, peak, kick, per plant).
* **FuzzyPID-FSmith** is nonlinear: its frequency-domain checks use the
  frozen-gain linear form (its initial gains, as ``linear_form`` gives it);
  the online gain adaptation acts only in the simulation (IAE, TV, bounded).
  Han's NLADRC and PNLADRC likewise: their ``linear_form`` is the small-signal
  linearisation (errors inside ``fal``'s linear zones), and ``fal`` acts only in
  the simulation.
* **Deterministic** for a given ``seed`` (numpy ``default_rng``).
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

__all__ = ["tune", "TuneResult", "TuneReport", "TuneConvergence", "DEFAULT_UNCERTAINTY", "uncertainty_set",
           "search_box", "default_budget"]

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

#: default cap on simulated candidates per searched parameter; restarts; DE generations per restart
_BUDGET_PER_PARAM, _RESTARTS, _GENERATIONS = 400, 2, 10
#: a parameter within this fraction of its log range from a bound is reported "on the bound"
_ON_BOUND = 0.01
#: a constraint within this fraction of its bound is reported binding
_BINDING = 0.005
#: restarts within this fraction of the best objective "agree"
_AGREE = 0.01


@dataclass
class TuneReport:
    """Achieved figures of a tuned controller on every plant of the set (arrays over plants).

    Attributes
    ----------
    worst_iae, mean_iae : float
        Largest and mean IAE over the set.
    iae, tv : numpy.ndarray
        IAE and control total variation per plant.
    peak_u, kick : numpy.ndarray
        ``max |u|`` per plant, and the kick: ``max |u|`` before the output can
        respond to the setpoint step (``t < l_p``).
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
        Candidates whose frequency-domain constraints were evaluated in full.
    screened : int
        Candidates rejected by the cheap screen of the check (``|S|`` on the
        frequency grid already above ``ms_max``), without the full check.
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
    peak_u: np.ndarray = field(default_factory=lambda: np.zeros(0))
    kick: np.ndarray = field(default_factory=lambda: np.zeros(0))
    screened: int = 0


@dataclass
class TuneConvergence:
    """What a tuning run can show of its own convergence.

    Attributes
    ----------
    restart_best : numpy.ndarray
        Best objective of every restart after its polish (``inf`` for a restart
        that found no feasible point).
    spread : float
        ``(max - min) / min`` of the feasible restarts' best objectives: 0 when
        they all found the same optimum.
    agree : int
        Restarts within 1 % of the best objective.
    on_bound : dict
        Searched parameters of the result within 1 % (of their log range) of a
        bound of the search box: ``{name: ("low" or "high", bound)}``. A
        parameter on a bound means the box, a modelling choice, limits the result.
    binding : dict
        Constraints within 0.5 % of their bound at the result, with the plants
        (indices into ``TuneResult.plants``) where they bind:
        ``{"ms": [...], "tv": [...], "peak_u": [...], "kick": [...]}``.
    trace : numpy.ndarray
        ``(k, 3)``: evaluations spent, seconds since the search began and the best feasible
        objective, at every improvement.
    restart_params : list of dict
        The searched parameters each restart ended at.
    """

    restart_best: np.ndarray
    spread: float
    agree: int
    on_bound: dict
    binding: dict
    trace: np.ndarray
    restart_params: list = field(default_factory=list)

    @property
    def converged(self) -> bool:
        """At least two restarts agree within 1 % of the best (one restart cannot show it)."""
        return self.agree >= 2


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
    convergence : TuneConvergence
        Spread over restarts, parameters on a bound, binding constraints.
    """

    kind: str
    feasible: bool
    controller: Controller | None
    params: dict
    report: TuneReport
    message: str
    plants: FOPDT
    settings: dict = field(default_factory=dict)
    convergence: TuneConvergence | None = None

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
                 ts: float, t_end: float, t_load: float, fixed: dict, *, u_peak_max: float = np.inf,
                 kick_max: float = np.inf, bounds: dict | None = None) -> None:
        from ..analysis._core import PlantSet

        self.kind, self.nominal, self.plants = kind, plant, plants
        self.ms_max, self.tv_max, self.objective, self.ts = ms_max, tv_max, objective, ts
        self.u_peak_max, self.kick_max = u_peak_max, kick_max
        self.t_end, self.t_load = t_end, t_load
        self.n = plants.batch_size
        self.plantset = PlantSet.from_fopdt(plants)
        from ..control.registry import controller_class

        cls = controller_class(kind)
        space = search_box(kind, plant)
        self.fixed = {**cls.fixed_defaults, **fixed}
        bounds = dict(bounds or {})
        names = [name for name, _, _ in space]
        unknown = set(bounds) - set(names)
        if unknown:
            raise ValueError(f"bounds names {sorted(unknown)} are not searched parameters of {kind!r} "
                             f"(searched: {', '.join(names)})")
        searched = []
        for name, lo, hi in space:
            if name in self.fixed or (name == "ko" and "wo" in self.fixed):
                continue
            if name in bounds:
                lo, hi = _check_bounds(name, bounds[name], 1.0 if name == "pm" else 0.0)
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
        from ..sim.engine import time_grid

        tg = time_grid(t_end, ts)
        self.n_steps = tg.size
        # before the dead time of plant p nothing of the setpoint step is measured: the kick window
        mask = tg[:, None] < np.broadcast_to(np.asarray(plants.delay, float), (self.n,))[None, :]
        self._n_kick = max(1, int(mask.any(axis=1).sum()))
        self._kick_mask = mask[:self._n_kick]
        self.loop_steps = 0
        self.margin_checks = 0
        self.screens = 0
        self.screened_out = 0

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

    def encode(self, params: dict[str, Any]) -> np.ndarray:
        """Constructor parameters of one candidate to a unit-cube point (clipped to the box)."""
        vals = []
        for name, lo, hi in self.space:
            if name == "ko":
                v = float(params["wo"]) / float(params.get("wc", self.fixed.get("wc")))
            else:
                v = float(params[name])
            vals.append(np.log(max(v, 1e-300)))
        return np.clip((np.array(vals) - self.lo) / (self.hi - self.lo), 0.0, 1.0)

    def build(self, params: dict[str, Any]) -> Controller:
        from ..control.registry import make_controller

        return make_controller(self.kind, ts=self.ts, **self.model_kwargs, **self.fixed, **params)

    def simulate(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """Simulate candidates ``x`` on every plant as one batch: objective and figures, ``(P,)`` / ``(P, n)``."""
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

    def _figures(self, res, p: int) -> dict[str, np.ndarray]:
        n = self.n
        y = res.y.reshape(res.t.size, p, n)
        r = res.r.reshape(res.t.size, p, n)
        u = res.u.reshape(res.t.size, p, n)
        with np.errstate(all="ignore"):
            e = np.abs(r - y)
            iae = np.trapezoid(e, dx=self.ts, axis=0)
            tv = np.abs(np.diff(u, axis=0)).sum(axis=0)
            peak = np.maximum(u.max(axis=0), -u.min(axis=0))
            head = np.abs(u[:self._n_kick])
            kick = np.where(self._kick_mask[:, None, :], head, 0.0).max(axis=0)
        sim_ok = (~np.asarray(res.unstable).reshape(p, n) & np.isfinite(iae) & np.isfinite(tv)
                  & np.isfinite(peak))
        iae = np.where(sim_ok, iae, np.inf)
        j = iae.max(axis=1) if self.objective == "worst" else iae.mean(axis=1)
        inf = np.inf
        return {"j": j, "iae": iae, "tv": np.where(sim_ok, tv, inf), "peak": np.where(sim_ok, peak, inf),
                "kick": np.where(sim_ok, kick, inf), "ok": sim_ok}

    def check(self, params: dict[str, float], full: bool = False, screen: bool = False) -> dict[str, Any]:
        """Frequency-domain figures of one candidate on every plant (sampled loop, exact delays).

        ``full=False`` computes only what the constraints need (stability and Ms).
        ``screen=True`` first evaluates ``|S|`` on the loop's frequency grid
        alone: if its maximum already exceeds ``ms_max`` on a plant, the
        candidate is infeasible whether the loop is stable or not (an unstable
        loop is infeasible, a stable one has ``Ms >=`` that maximum), and the
        grid values are returned (``"screened": True``) without the stability
        count and the peak refinement, which cost about three times as much.
        """
        from ..analysis._core import ControllerEval, frequency_grid
        from ..analysis.margins import _Loop, _margins_core

        ctrl = self.build(params)
        try:
            ce = ControllerEval(ctrl.linear_form(), discrete=True)
            if screen:
                self.screens += 1
                grid = frequency_grid(ce, self.plantset)
                with np.errstate(divide="ignore", invalid="ignore"):
                    sv = np.abs(1.0 / (1.0 + _Loop(ce, self.plantset).grid(grid[grid > 0])))
                ms_grid = np.max(np.where(np.isfinite(sv), sv, np.inf), axis=1)
                if np.any(ms_grid > self.ms_max):
                    self.screened_out += 1
                    return {"stable": np.ones(self.n, bool), "ms": ms_grid, "screened": True}
            self.margin_checks += 1
            if full:
                return _margins_core(ce, self.plantset)
            # 12 golden-section steps place Ms to about 1e-9 (30: 1e-15) at three quarters of the cost;
            # the search's bound is lowered by 1e-8 to cover it, the final check is the full one
            fd = _margins_core(ce, self.plantset, only_ms=True, peak_iter=12)
            fd["ms"] = fd["ms"] * (1.0 + 1e-8)
            return fd
        except ValueError as exc:  # e.g. a loop that cannot be analysed: treat as violating everything
            nan = np.full(self.n, np.nan)
            return {"stable": np.zeros(self.n, bool), "ms": np.full(self.n, np.inf), "gm": nan, "pm": nan,
                    "dm": nan, "error": str(exc)}

    def violation(self, fd: dict[str, Any], figs: dict[str, np.ndarray]) -> float:
        """Total constraint violation (0 = feasible): 2 per unstable plant plus relative excesses.

        ``figs`` holds one candidate's per-plant figures (``(n,)`` arrays).
        """
        sim_ok = figs["ok"]
        stable = fd["stable"] & sim_ok
        v = 2.0 * np.sum(~stable)
        ms = np.where(stable, fd["ms"], self.ms_max)
        v += np.sum(np.maximum(0.0, ms / self.ms_max - 1.0))
        for name, bound in (("tv", self.tv_max), ("peak", self.u_peak_max), ("kick", self.kick_max)):
            if np.isfinite(bound):
                v += np.sum(np.where(sim_ok, np.maximum(0.0, figs[name] / bound - 1.0), 0.0))
        return float(v)


def _check_bounds(name: str, value: Any, floor: float) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"bounds[{name!r}] must be a pair (low, high) of numbers, got {value!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and max(floor, 0.0) <= lo < hi and lo > 0):
        rng = f"{floor:g} <= low < high" if floor > 0 else "0 < low < high"
        raise ValueError(f"bounds[{name!r}] must be finite with {rng} (searched on a log scale), got {value!r}")
    return lo, hi


def _key(viol: float, j: float) -> tuple[int, float]:
    """Deb's order: feasible before infeasible; feasible by objective, infeasible by violation."""
    return (0, float(j)) if viol == 0.0 else (1, float(viol))


def _row(figs: dict[str, np.ndarray], i: int) -> dict[str, np.ndarray]:
    return {k: v[i] for k, v in figs.items()}


class _Search:
    """The evaluations of one tuning run: batched simulation, lazy checks (cached), the record of the search."""

    def __init__(self, prob: _Problem, budget: int, rng: np.random.Generator, progress: bool) -> None:
        self.prob, self.budget, self.rng, self.progress = prob, budget, rng, progress
        self.evals = 0
        self._viol: dict[bytes, float] = {}
        self._cx: list[np.ndarray] = []  # checked points and their Ms per plant (inf: unstable)
        self._cms: list[np.ndarray] = []
        # (evaluations, seconds, best feasible objective) at every improvement
        self.trace: list[tuple[int, float, float]] = []
        self._t0 = time.perf_counter()
        self.phases: list[tuple] = []  # (restart, phase, evaluations, full checks, screens, objective, violation)
        self._best = np.inf
        self._shown = ("", "")  # the last progress line printed, and where

    def _say(self, where: str, line: str, last: bool = False) -> None:
        """A progress line when ``line`` differs from the one before (and at the ``last`` step of a phase)."""
        if line != self._shown[0] or last:
            same = f" (unchanged since {self._shown[1]})" if line == self._shown[0] else ""
            print(f"tune({self.prob.kind!r}) {where}: {self.evals} evaluations, {line}{same}")
            if line != self._shown[0]:
                self._shown = (line, where)
        if last:
            self._shown = ("", "")

    def left(self, limit: int) -> int:
        return min(limit, self.budget) - self.evals

    def simulate(self, x: np.ndarray) -> dict[str, np.ndarray]:
        figs = self.prob.simulate(x)
        self.evals += x.shape[0]
        return figs

    def violation(self, x: np.ndarray, figs_i: dict[str, np.ndarray]) -> float:
        """Total violation of one candidate; its frequency-domain check runs once per distinct point."""
        k = x.tobytes()
        v = self._viol.get(k)
        if v is None:
            params = {n: float(a[0]) for n, a in self.prob.decode(x[None, :]).items()}
            fd = self.prob.check(params, screen=True)
            v = self.prob.violation(fd, figs_i)
            self._viol[k] = v
            ms = np.where(np.asarray(fd["stable"], bool), np.asarray(fd["ms"], float), np.inf)
            # a screened point's grid values are good to about 1e-3 near the boundary (and such a loop
            # is stable); far beyond it they may be those of an unstable loop: no use to the model
            if not fd.get("screened") or np.max(ms) <= 1.2 * self.prob.ms_max:
                self._cx.append(x.copy())
                self._cms.append(ms)
        if v == 0.0 and figs_i["j"] < self._best:
            self._best = float(figs_i["j"])
            self.trace.append((self.evals, time.perf_counter() - self._t0, self._best))
        return v

    def best_of(self, x: np.ndarray) -> tuple[np.ndarray, float, float]:
        """The best of the points ``x`` (Deb's order), all simulated and checked."""
        figs = self.simulate(x)
        keys = [(_key(self.violation(x[i], _row(figs, i)), figs["j"][i]), i) for i in range(x.shape[0])]
        (k, i) = min(keys)
        return x[i].copy(), float(figs["j"][i]), 0.0 if k[0] == 0 else float(k[1])

    # ------------------------------------------------------------ global: differential evolution
    def de(self, n_evals: int, npop: int, starts: np.ndarray) -> tuple[np.ndarray, float, float]:
        """One differential evolution of about ``n_evals`` simulated candidates; its best ``(x, j, viol)``."""
        from scipy.stats import qmc

        prob, rng = self.prob, self.rng
        d = prob.dim
        limit = self.evals + n_evals
        npop = max(4, min(npop, self.left(limit)))
        x = qmc.LatinHypercube(d=d, seed=rng).random(npop)
        if starts.size:
            x[:min(len(starts), npop)] = starts[:npop]
        figs = self.simulate(x)
        j = figs["j"].copy()
        viol = np.array([self.violation(x[i], _row(figs, i)) for i in range(npop)])
        gen = 0
        while self.left(limit) >= npop:
            gen += 1
            best = min(range(npop), key=lambda i: _key(viol[i], j[i]))
            f = rng.uniform(0.5, 1.0)
            trials = np.empty_like(x)
            for i in range(npop):
                r1, r2 = rng.choice([k for k in range(npop) if k != i], 2, replace=False)
                mutant = x[best] + f * (x[r1] - x[r2])
                cross = rng.random(d) < 0.7
                cross[rng.integers(d)] = True
                trials[i] = np.clip(np.where(cross, mutant, x[i]), 0.0, 1.0)
            tf = self.simulate(trials)
            for i in range(npop):
                if viol[i] == 0.0 and not tf["j"][i] <= j[i]:
                    continue  # cannot beat a feasible target: skip the expensive check
                vt = self.violation(trials[i], _row(tf, i))
                if _key(vt, tf["j"][i]) <= _key(viol[i], j[i]):
                    x[i], j[i], viol[i] = trials[i], tf["j"][i], vt
            if self.progress:
                b = min(range(npop), key=lambda i: _key(viol[i], j[i]))
                state = f"J = {j[b]:.4g}" if viol[b] == 0 else f"infeasible (violation {viol[b]:.3g})"
                self._say(f"DE generation {gen}", f"best {state}, {int((viol == 0).sum())}/{npop} feasible",
                          last=self.left(limit) < npop)
        b = min(range(npop), key=lambda i: _key(viol[i], j[i]))
        return x[b].copy(), float(j[b]), float(viol[b])

    # ------------------------------------------------------------ local: rotated pattern search
    def polish(self, x: np.ndarray, j: float, viol: float, n_evals: int, step: float = 0.05,
               tol: float = 1e-3) -> tuple[np.ndarray, float, float]:
        """Pattern search from ``x`` with ``2 d`` poll points per iteration along a random orthonormal basis.

        The poll is simulated as one batch; its points are checked in the order
        of their objective, and the first one that beats the incumbent is taken
        (so a poll costs a check or a few, not ``2 d``). Success doubles the
        step (up to ``4 step``), failure halves it; it stops below ``tol`` (in
        the unit cube of log-scaled parameters) or when ``n_evals`` are spent.
        """
        prob, rng = self.prob, self.rng
        d = prob.dim
        limit = self.evals + n_evals
        s = step
        it = 0
        while s >= tol and self.left(limit) >= 2 * d:
            it += 1
            q, _ = np.linalg.qr(rng.standard_normal((d, d)))
            pts = np.clip(x[None, :] + s * np.vstack([q, -q]), 0.0, 1.0)
            figs = self.simulate(pts)
            moved = False
            for i in np.argsort(figs["j"], kind="stable"):
                if viol == 0.0 and not figs["j"][i] < j:
                    break  # sorted: no later point can beat a feasible incumbent
                if np.array_equal(pts[i], x):
                    continue
                vt = self.violation(pts[i], _row(figs, i))
                if _key(vt, figs["j"][i]) < _key(viol, j):
                    x, j, viol = pts[i].copy(), float(figs["j"][i]), vt
                    moved = True
                    break
            s = min(2.0 * s, 4.0 * step) if moved else 0.5 * s
            if self.progress:
                state = f"J = {j:.4g}" if viol == 0 else f"infeasible (violation {viol:.3g})"
                self._say(f"polish iteration {it}", f"best {state}", last=not (s >= tol and self.left(limit) >= 2 * d))
        return x, j, viol


    # ------------------------------------------------------------ local: the Ms model of the checks
    def _ms_model(self, x0: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray] | None:
        """Per-plant linear model ``Ms_p(x) ~ a_p + g_p . (x - x0)`` from the checked points near ``x0``.

        When ``x0`` itself was checked the model passes through its values
        (``a`` exact, the gradients fitted to the differences); otherwise ``a``
        is fitted too. Weighted least squares over the stable checked points
        within ``radius`` (weights fall off as a Gaussian of the distance);
        ``None`` with too few such points to determine the gradients.
        """
        if not self._cx:
            return None
        d = self.prob.dim
        cx = np.array(self._cx)
        cms = np.array(self._cms)
        dist = np.linalg.norm(cx - x0[None, :], axis=1)
        here = dist == 0.0
        anchor = cms[here][0] if here.any() and np.all(np.isfinite(cms[here][0])) else None
        sel = (dist <= radius) & ~here & np.all(np.isfinite(cms), axis=1)
        need = d if anchor is not None else d + 1
        if sel.sum() < need:
            return None
        dx = cx[sel] - x0[None, :]
        w = np.sqrt(np.exp(-(dist[sel] / radius) ** 2))
        if anchor is not None:
            coef, _, rank, _ = np.linalg.lstsq(dx * w[:, None], (cms[sel] - anchor[None, :]) * w[:, None], rcond=None)
            return (anchor, coef.T) if rank == d else None
        a = np.hstack([np.ones((dx.shape[0], 1)), dx]) * w[:, None]
        coef, _, rank, _ = np.linalg.lstsq(a, cms[sel] * w[:, None], rcond=None)
        if rank < d + 1:
            return None
        return coef[0], coef[1:].T  # (n,), (n, d)

    # ------------------------------------------------------------ local: sequential linear programming
    def slp(self, x: np.ndarray, j: float, viol: float, n_evals: int, step: float = 0.01,
            tol: float = 1e-4) -> tuple[np.ndarray, float, float]:
        """Trust-region sequential linear programming on the minimax problem, from a feasible ``x``.

        Every iteration linearises each plant's IAE (and TV, peak, kick) by
        central differences (``2 d`` simulations in one batch) and each plant's
        Ms by least squares over the checked points near ``x`` (the check is
        ten times a simulation, so its gradient is not bought by differences:
        ``d`` stencil points are checked only while too few are near). The
        linear program ``min t`` s.t. ``IAE_p + g_p . dx <= t``, ``Ms_p + h_p
        . dx <= ms_max``, the other bounds likewise, ``|dx| <= step`` gives
        one candidate, simulated and checked. The trust region ``step``
        doubles when the prediction was good, halves when it was poor or the
        candidate infeasible. A worst-case objective is a maximum over plants,
        non-smooth where the worst plant changes; the per-plant linearisation
        sees that kink, which a search of the maximum alone does not.
        """
        from scipy.optimize import linprog

        prob = self.prob
        limit = self.evals + n_evals
        if viol > 0.0:
            x, j, viol = self._restore(x, j, viol, n_evals, max(step, 0.02))
            if viol > 0.0:
                return self.polish(x, j, viol, self.left(limit), step, tol)
        d, n, m = prob.dim, prob.n, prob.ms_max
        s, margin, it = step, 1e-5, 0
        eye = np.eye(d)
        bounds_fig = [(k, b) for k, b in (("tv", prob.tv_max), ("peak", prob.u_peak_max), ("kick", prob.kick_max))
                      if np.isfinite(b)]
        f0 = None
        while s >= tol and self.left(limit) >= 2 * d + 3:
            it += 1
            h = min(0.25 * s, 0.005)
            lo_pts = np.clip(x[None, :] - h * eye, 0.0, 1.0)
            hi_pts = np.clip(x[None, :] + h * eye, 0.0, 1.0)
            stencil = np.vstack([lo_pts, hi_pts]) if f0 is not None else np.vstack([lo_pts, hi_pts, x[None, :]])
            figs = self.simulate(stencil)
            if f0 is None:
                f0 = _row(figs, 2 * d)
            span = (hi_pts - lo_pts).diagonal()
            span = np.where(span > 0, span, 1.0)
            grads = {k: (figs[k][d:2 * d] - figs[k][:d]).T / span[None, :]
                     for k in ["iae"] + [b[0] for b in bounds_fig]}
            if not all(np.all(np.isfinite(g)) for g in grads.values()):
                s *= 0.5
                continue
            model = self._ms_model(x, max(4.0 * s, 0.004))
            if model is None:  # check the upper stencil points: d checks buy a first Ms model
                for i in range(d):
                    vt = self.violation(hi_pts[i], _row(figs, d + i))
                    if _key(vt, figs["j"][d + i]) < _key(viol, j):
                        x, j, viol, f0 = hi_pts[i].copy(), float(figs["j"][d + i]), vt, _row(figs, d + i)
                model = self._ms_model(x, max(4.0 * s, 0.004))
                if model is None:
                    s *= 0.5
                    continue
            a_ms, g_ms = model
            # variables [dx (d), t]; minimise t
            a_ub = [np.hstack([grads["iae"], -np.ones((n, 1))])]
            b_ub = [-f0["iae"]]
            a_ub.append(np.hstack([g_ms, np.zeros((n, 1))]))
            b_ub.append(m * (1.0 - margin) - a_ms)
            for k, b in bounds_fig:
                a_ub.append(np.hstack([grads[k], np.zeros((n, 1))]))
                b_ub.append(b * (1.0 - margin) - f0[k])
            lb = np.maximum(-s, -x)
            ub = np.minimum(s, 1.0 - x)
            lp = linprog(np.r_[np.zeros(d), 1.0], A_ub=np.vstack(a_ub), b_ub=np.concatenate(b_ub),
                         bounds=list(zip(lb, ub)) + [(None, None)], method="highs")
            if lp.status != 0:
                s *= 0.5
                continue
            dx, t_pred = lp.x[:d], float(lp.x[d])
            if j - t_pred <= 1e-6 * j:  # no predicted progress within the region
                s *= 0.5
                continue
            cand = np.clip(x + dx, 0.0, 1.0)
            fc = self.simulate(cand[None, :])
            jc = float(fc["j"][0])
            moved = False
            if jc < j:
                vt = self.violation(cand, _row(fc, 0))
                ms_c = self._cms[-1] if self._cx and np.array_equal(self._cx[-1], cand) else None
                if vt > 0.0 and ms_c is not None and np.all(np.isfinite(ms_c)):
                    # second-order correction: back onto the boundary along the constraints' model
                    # gradients, with the excesses measured at the candidate (the boundary curves, the
                    # linear model does not)
                    ex = [ms_c - m * (1.0 - margin)] + [fc[k][0] - b * (1.0 - margin) for k, b in bounds_fig]
                    gs = [g_ms] + [grads[k] for k, _ in bounds_fig]
                    ex, gs = np.concatenate(ex), np.vstack(gs)
                    act = ex > 0
                    ga = gs[act]
                    corr = ga.T @ np.linalg.lstsq(ga @ ga.T, ex[act], rcond=None)[0]
                    cand = np.clip(cand - corr, 0.0, 1.0)
                    fc = self.simulate(cand[None, :])
                    jc = float(fc["j"][0])
                    vt = self.violation(cand, _row(fc, 0)) if jc < j else np.inf
                if vt == 0.0:
                    rho = (j - jc) / (j - t_pred)
                    x, j, viol, f0 = cand, jc, vt, _row(fc, 0)
                    moved = True
                    at_edge = np.max(np.abs(dx)) >= 0.99 * s
                    s = min(2.0 * s, 4.0 * step) if (rho > 0.5 and at_edge) else (s if rho > 0.1 else 0.5 * s)
            if not moved:
                s *= 0.5
            if self.progress:
                self._say(f"SLP iteration {it}", f"best J = {j:.5g}")
        return x, j, viol


    def _restore(self, x: np.ndarray, j: float, viol: float, n_evals: int,
                 step: float) -> tuple[np.ndarray, float, float]:
        """Phase 1 of :meth:`slp`: from a stable but infeasible ``x`` (e.g. the optimum of a looser
        bound), linear programs that minimise the largest relative excess of the linearised
        constraints, until a candidate is feasible. Returns the point reached (still infeasible
        when it could not restore feasibility within ``n_evals`` or 8 iterations)."""
        from scipy.optimize import linprog

        prob = self.prob
        d, n = prob.dim, prob.n
        limit = self.evals + n_evals
        eye = np.eye(d)
        bounds_fig = [(k, b) for k, b in (("tv", prob.tv_max), ("peak", prob.u_peak_max), ("kick", prob.kick_max))
                      if np.isfinite(b)]
        s = step
        for _ in range(8):
            if viol == 0.0 or self.left(limit) < 3 * d + 1:
                break
            model = self._ms_model(x, max(4.0 * s, 0.004))
            h = min(0.25 * s, 0.005)
            pts = np.vstack([np.clip(x[None, :] - h * eye, 0.0, 1.0), np.clip(x[None, :] + h * eye, 0.0, 1.0),
                             x[None, :]])
            figs = self.simulate(pts)
            f0 = _row(figs, 2 * d)
            if model is None:
                for i in range(d):
                    vt = self.violation(pts[d + i], _row(figs, d + i))
                    if _key(vt, figs["j"][d + i]) < _key(viol, j):
                        x, j, viol, f0 = pts[d + i].copy(), float(figs["j"][d + i]), vt, _row(figs, d + i)
                model = self._ms_model(x, max(4.0 * s, 0.004))
                if model is None or viol == 0.0:
                    continue
            a_ms, g_ms = model
            if not np.all(np.isfinite(a_ms)):
                break
            span = np.where((pts[d:2 * d] - pts[:d]).diagonal() > 0, (pts[d:2 * d] - pts[:d]).diagonal(), 1.0)
            rows, rhs = [np.hstack([g_ms / prob.ms_max, -np.ones((n, 1))])], [1.0 - 1e-4 - a_ms / prob.ms_max]
            for k, b in bounds_fig:
                g = (figs[k][d:2 * d] - figs[k][:d]).T / span[None, :]
                rows.append(np.hstack([g / b, -np.ones((n, 1))]))
                rhs.append(1.0 - 1e-4 - f0[k] / b)
            lp = linprog(np.r_[np.zeros(d), 1.0], A_ub=np.vstack(rows), b_ub=np.concatenate(rhs),
                         bounds=list(zip(np.maximum(-s, -x), np.minimum(s, 1.0 - x))) + [(-1e-4, None)],
                         method="highs")
            if lp.status != 0 or not np.all(np.isfinite(lp.x)):
                s *= 2.0
                continue
            cand = np.clip(x + lp.x[:d], 0.0, 1.0)
            fc = self.simulate(cand[None, :])
            vt = self.violation(cand, _row(fc, 0))
            if _key(vt, fc["j"][0]) < _key(viol, j):
                x, j, viol = cand, float(fc["j"][0]), vt
            else:
                s *= 0.5
        return x, j, viol

    # ------------------------------------------------------------ local: the polish of a restart
    def polish_local(self, x: np.ndarray, j: float, viol: float, n_evals: int) -> tuple[np.ndarray, float, float]:
        """:meth:`slp`, then :meth:`nelder_mead` from where it stops, alternating while either gains 0.01 %."""
        limit = self.evals + n_evals
        d = self.prob.dim
        x, j, viol = self.slp(x, j, viol, self.left(limit))
        while self.left(limit) > 4 * d:
            x2, j2, v2 = self.nelder_mead(x, j, viol, min(self.left(limit), 40 * d))
            if not (v2 == 0.0 and j2 < j * (1.0 - 1e-4)):
                break
            x, j, viol = self.slp(x2, j2, v2, self.left(limit))
            if not j < j2 * (1.0 - 1e-4):
                break
        return x, j, viol

    # ------------------------------------------------------------ local: Nelder-Mead, lazily checked
    def nelder_mead(self, x: np.ndarray, j: float, viol: float, n_evals: int, scale: float = 0.01,
                    tol: float = 1e-4) -> tuple[np.ndarray, float, float]:
        """Nelder-Mead on Deb's order from ``x`` (adaptive coefficients of Gao and Han 2012).

        Derivative-free, it goes on where a linearisation fails (a total
        variation that binds is only piecewise smooth in the parameters). The
        four trial points of an iteration (reflection, expansion, both
        contractions) are simulated as one batch; a trial is checked only when
        its objective could make it replace the worst vertex. It stops when
        the simplex is smaller than ``tol`` or ``n_evals`` are spent.
        """
        prob = self.prob
        d = prob.dim
        limit = self.evals + n_evals
        al, ga, rh, de = 1.0, 1.0 + 2.0 / d, 0.75 - 0.5 / d, 1.0 - 1.0 / d
        verts = np.vstack([x, np.clip(x[None, :] + scale * np.eye(d), 0.0, 1.0)])
        figs = self.simulate(verts[1:])
        keys = [_key(viol, j)] + [_key(self.violation(verts[1 + i], _row(figs, i)), figs["j"][i]) for i in range(d)]
        it = 0
        while self.left(limit) >= 4:
            it += 1
            order = sorted(range(d + 1), key=lambda i: keys[i])
            verts, keys = verts[order], [keys[i] for i in order]
            if np.max(np.abs(verts[1:] - verts[0])) < tol:
                break
            c = verts[:-1].mean(axis=0)
            xw = verts[-1]
            trial = np.clip(np.vstack([c + al * (c - xw), c + ga * al * (c - xw), c + rh * al * (c - xw),
                                       c - rh * (c - xw)]), 0.0, 1.0)
            tf = self.simulate(trial)
            kw = keys[-1]

            def key(i: int) -> tuple[int, float]:
                # lazily: a point no better than the worst vertex needs no check
                if kw[0] == 0 and not tf["j"][i] < kw[1]:
                    return (2, float(tf["j"][i]))
                return _key(self.violation(trial[i], _row(tf, i)), tf["j"][i])

            kr = key(0)
            new = None
            if kr < keys[0]:
                ke = key(1)
                new = (1, ke) if ke < kr else (0, kr)
            elif kr < keys[-2]:
                new = (0, kr)
            elif kr < kw:
                koc = key(2)
                if koc <= kr:
                    new = (2, koc)
            else:
                kic = key(3)
                if kic < kw:
                    new = (3, kic)
            if new is not None:
                verts[-1], keys[-1] = trial[new[0]], new[1]
                continue
            if self.left(limit) < d:
                break
            verts[1:] = verts[0] + de * (verts[1:] - verts[0])
            sf = self.simulate(verts[1:])
            keys[1:] = [_key(self.violation(verts[1 + i], _row(sf, i)), sf["j"][i]) for i in range(d)]
            if self.progress:
                k0 = min(keys)
                self._say(f"Nelder-Mead iteration {it}",
                          f"best J = {k0[1]:.5g}" if k0[0] == 0 else f"best infeasible (violation {k0[1]:.3g})")
        b = min(range(d + 1), key=lambda i: keys[i])
        kb = keys[b]
        return verts[b].copy(), kb[1] if kb[0] == 0 else j, 0.0 if kb[0] == 0 else viol


def default_budget(dim: int) -> int:
    """Default number of simulated candidates for ``dim`` searched parameters (:func:`tune`)."""
    return _BUDGET_PER_PARAM * int(dim)


def tune(kind: str, plant: FOPDT, uncertainty: Any = None, ms_max: float = 1.6, objective: str = "worst",
         tv_max: float | None = None, budget: int | None = None, seed: int = 0, ts: float | None = None,
         progress: bool = False, *, t_end: float = _T_END, t_load: float = _T_LOAD, restarts: int = _RESTARTS,
         generations: int = _GENERATIONS, polish: bool = True, u_peak_max: float | None = None, kick_max: float | None = None,
         bounds: dict | None = None, start: Any = None, **fixed: Any) -> TuneResult:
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
        lowest-gain plant (a monotone command: ``1 / K_min + 0.5``);
        ``numpy.inf`` for none.
    budget : int, optional
        Candidates to simulate in all (``>= 8``). Default
        :func:`default_budget` of the number of searched parameters: the
        budget grows with the dimension of the search.
    seed : int
        Seed of the search (the result is deterministic for a given seed).
    ts : float, optional
        Controller sample time and simulation step (default 0.05 s); the
        model delay (the plant's) may be any fraction of samples of it: the
        predictors' internal models take it exactly.
    progress : bool
        Print one line per DE generation and polish iteration.
    t_end, t_load : float
        Horizon and time of the load step (default 120 s and 60 s).
    restarts : int
        Independent searches (DE, then a polish of its best point); the best
        is the result, and their agreement is the evidence of convergence
        (:class:`TuneConvergence`).
    generations : int
        DE generations per restart (population ``max(8, 4 d + 4)``).
    polish : bool
        Polish each restart's best point locally until its step falls below
        ``1e-3`` of the log range (or the restart's share of the budget is spent).
    u_peak_max, kick_max : float, optional
        Bounds on ``max |u|`` and on the kick (``max |u|`` before the
        measurement can respond, ``t < l_p``) on every plant; none by default.
    bounds : dict, optional
        ``{name: (low, high)}`` replacing the default search range of
        searched parameters (absolute values; ``ko = wo / wc`` for the ADRC
        family).
    start : dict or sequence of dict, optional
        Parameter sets (as in ``TuneResult.params``) put into the first
        population of every restart: a warm start, e.g. from the neighbouring
        point of a Pareto front. Values outside the box are clipped to it.
    **fixed
        Constructor arguments held fixed (removed from the search if they are
        tuning parameters, e.g. ``tf=8.0``, ``wo=...``; or options such as
        ``feedback="weighted"``, ``u_min=...``, ``u_max=...``, ``rate_limit=...``).

    Returns
    -------
    TuneResult

    Raises
    ------
    ValueError
        Unknown kind or objective, ``ms_max <= 1``, ``budget < 8``, bad
        bounds, restarts or generations, or an uncertainty set with non-physical plants.

    Examples
    --------
    >>> import papercd as pc
    >>> res = pc.tune("pi", pc.FOPDT(1.14, 2.43, 8.0), budget=40, restarts=1)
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
    if budget is not None and (isinstance(budget, bool) or not isinstance(budget, (int, np.integer)) or budget < 8):
        raise ValueError(f"budget must be an integer >= 8 (candidates to simulate), got {budget!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"seed must be an integer, got {seed!r}")
    if isinstance(restarts, bool) or not isinstance(restarts, (int, np.integer)) or restarts < 1:
        raise ValueError(f"restarts must be an integer >= 1, got {restarts!r}")
    if isinstance(generations, bool) or not isinstance(generations, (int, np.integer)) or generations < 0:
        raise ValueError(f"generations must be an integer >= 0, got {generations!r}")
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
    effort = {}
    for name, v in (("tv_max", tv_max), ("u_peak_max", u_peak_max), ("kick_max", kick_max)):
        if v is None:
            effort[name] = np.inf
            continue
        try:
            v = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a number in (0, inf], got {v!r}") from None
        if np.isnan(v) or v <= 0:
            raise ValueError(f"{name} must be in (0, inf] (inf: no bound), got {v!r}")
        effort[name] = v
    prob = _Problem(kind, plant, plants, ms_max, effort["tv_max"], objective, ts, t_end, t_load, fixed,
                    u_peak_max=effort["u_peak_max"], kick_max=effort["kick_max"], bounds=bounds)
    d = prob.dim
    budget = default_budget(d) if budget is None else int(budget)
    starts = _starts(prob, start)
    rng = np.random.default_rng(int(seed))
    search = _Search(prob, budget, rng, progress)
    npop = max(8, 4 * d + 4)
    finals = []
    for r in range(int(restarts)):
        share = (budget - search.evals) // (int(restarts) - r)  # what is left, split over the restarts to come
        before = search.evals
        if generations == 0 and starts.size:  # a continuation: the start points alone, then the polish
            xr, jr, vr = search.best_of(starts)
        else:
            xr, jr, vr = search.de(min(share, npop * (int(generations) + 1)), npop, starts)
        search.phases.append((r, "global", search.evals, prob.margin_checks, prob.screens, jr, vr))
        if polish:
            xr, jr, vr = search.polish_local(xr, jr, vr, share - (search.evals - before))
            search.phases.append((r, "polish", search.evals, prob.margin_checks, prob.screens, jr, vr))
        finals.append((xr, jr, vr))
    x_best, j_best, _ = min(finals, key=lambda f: _key(f[2], f[1]))
    evals = search.evals

    # ---- re-check the winner from scratch: fresh controller, fresh margins, fresh simulation
    params = {k: float(v[0]) for k, v in prob.decode(x_best[None, :]).items()}
    ctrl = prob.build(params)
    fd = prob.check(params, full=True)
    figs = prob.simulate(x_best[None, :])
    f0 = _row(figs, 0)
    try:
        ms_c = _margins_core(ControllerEval(ctrl.linear_form(), discrete=False), PlantSet.from_fopdt(plants))["ms"]
    except ValueError:
        ms_c = np.full(prob.n, np.nan)
    viol = prob.violation(fd, f0)
    feasible = viol == 0.0
    report = TuneReport(worst_iae=float(np.max(f0["iae"])), mean_iae=float(np.mean(f0["iae"])), iae=f0["iae"],
                        tv=f0["tv"], ms=np.asarray(fd["ms"], float), gm=np.asarray(fd["gm"], float),
                        pm=np.asarray(fd["pm"], float), dm=np.asarray(fd["dm"], float),
                        ms_continuous=np.asarray(ms_c, float), stable=np.asarray(fd["stable"], bool),
                        sim_stable=f0["ok"], evaluations=evals, margin_checks=prob.margin_checks,
                        loop_steps=prob.loop_steps, wall_time=time.perf_counter() - t0, peak_u=f0["peak"],
                        kick=f0["kick"], screened=prob.screened_out)
    conv = _convergence(prob, x_best, finals, report, search)
    shown = {k: round(v, 4) for k, v in params.items()}
    if feasible:
        message = (f"{kind}: worst IAE {report.worst_iae:.4g}, mean {report.mean_iae:.4g}, max Ms "
                   f"{np.max(report.ms):.3f} <= {ms_max:g}, stable on all {prob.n} plants, max TV "
                   f"{np.max(report.tv):.3g} <= {prob.tv_max:.3g}; {evals} evaluations, {restarts} restarts "
                   f"(spread {100 * conv.spread:.2g} %)")
    else:
        stable = report.stable & report.sim_stable
        parts = []
        if not stable.all():
            parts.append(f"unstable on {int(np.sum(~stable))} of {prob.n} plants")
        over = stable & (report.ms > ms_max)
        if over.any():
            parts.append(f"Ms up to {np.max(report.ms[over]):.3f} > ms_max={ms_max:g} on {int(over.sum())} plants")
        for name, arr, bound in (("TV", report.tv, prob.tv_max), ("peak |u|", report.peak_u, prob.u_peak_max),
                                 ("kick", report.kick, prob.kick_max)):
            o = report.sim_stable & (arr > bound)
            if o.any():
                parts.append(f"{name} up to {np.max(arr[o]):.3g} > {bound:.3g}")
        if "error" in fd:
            parts.append(fd["error"])
        message = (f"infeasible: no {kind} candidate of the {evals} evaluated met every constraint on all "
                   f"{prob.n} plants; the least-violating one {shown} is {'; '.join(parts)}")
        ctrl = None
    settings = {"ms_max": ms_max, "tv_max": prob.tv_max, "u_peak_max": prob.u_peak_max, "kick_max": prob.kick_max,
                "objective": objective, "budget": budget, "seed": int(seed), "restarts": int(restarts),
                "generations": int(generations), "polish": bool(polish), "ts": ts, "dt": ts, "t_end": t_end, "t_load": t_load, "load": _LOAD,
                "search_box": {n: (lo, hi) for n, lo, hi in prob.space}, "fixed": dict(prob.fixed),
                "frequency_check": "sampled loop (discrete=True)"}
    return TuneResult(kind=kind, feasible=feasible, controller=ctrl, params={**params, **{
        k: v for k, v in prob.fixed.items() if not isinstance(v, FOPDT)}}, report=report, message=message,
        plants=plants, settings=settings, convergence=conv)


def _starts(prob: _Problem, start: Any) -> np.ndarray:
    """Warm-start parameter sets as unit-cube rows (``(0, d)`` when none)."""
    if start is None:
        return np.zeros((0, prob.dim))
    items = [start] if isinstance(start, dict) else list(start)
    rows = []
    for i, p in enumerate(items):
        if not isinstance(p, dict):
            raise ValueError(f"start[{i}] must be a dict of parameters, got {type(p).__name__}")
        need = [n for n, _, _ in prob.space if n != "ko"] + (["wo", "wc"] if "ko" in dict(
            (n, 0) for n, _, _ in prob.space) else [])
        missing = [n for n in need if n not in p and n not in prob.fixed]
        if missing:
            raise ValueError(f"start[{i}] lacks the searched parameters {missing}")
        try:
            rows.append(prob.encode(p))
        except (TypeError, ValueError):
            raise ValueError(f"start[{i}] must hold positive numbers, got {p!r}") from None
    return np.array(rows).reshape(-1, prob.dim)


def _convergence(prob: _Problem, x_best: np.ndarray, finals: list, report: TuneReport,
                 search: _Search) -> "TuneConvergence":
    feas = np.array([f[1] for f in finals if f[2] == 0.0])
    best = float(np.min(feas)) if feas.size else np.inf
    spread = float((np.max(feas) - best) / best) if feas.size > 1 and np.isfinite(best) and best > 0 else (
        0.0 if feas.size == 1 else np.inf)
    on_bound = {}
    for j, (name, lo, hi) in enumerate(prob.space):
        if x_best[j] <= _ON_BOUND:
            on_bound[name] = ("low", lo)
        elif x_best[j] >= 1.0 - _ON_BOUND:
            on_bound[name] = ("high", hi)
    binding: dict[str, list[int]] = {}
    near = 1.0 - _BINDING
    for name, arr, bound in (("ms", report.ms, prob.ms_max), ("tv", report.tv, prob.tv_max),
                             ("peak_u", report.peak_u, prob.u_peak_max), ("kick", report.kick, prob.kick_max)):
        if np.isfinite(bound):
            hit = np.flatnonzero(np.asarray(arr) >= near * bound)
            if hit.size:
                binding[name] = hit.tolist()
    agree = int(np.sum(feas <= best * (1.0 + _AGREE))) if feas.size else 0
    restart_params = [{k: float(v[0]) for k, v in prob.decode(f[0][None, :]).items()} for f in finals]
    return TuneConvergence(restart_best=np.array([f[1] if f[2] == 0.0 else np.inf for f in finals]),
                           restart_params=restart_params,
                           spread=spread, agree=agree, on_bound=on_bound, binding=binding,
                           trace=np.array(search.trace, dtype=float).reshape(-1, 3))
