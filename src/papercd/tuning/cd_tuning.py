"""Automatic two-dimensional tuning of CD controllers for a robustness target over a model uncertainty.

Every candidate tuning is judged by the two-dimensional frequency analysis
of its loop (:mod:`papercd.analysis.cd_spatial`) against the uncertainty set
(response gain, width and misalignment, :class:`ModelUncertainty`):

* feasible: every loop of the uncertainty grid is stable (closed-loop
  eigenvalues), the worst peak sensitivity over the grid is at most
  ``ms_max`` (robust performance) and the small-gain robust stability
  margin is at least ``margin_min`` (``>= 1``: stability guaranteed over the
  whole set, not only its grid);
* best: among the feasible, the least predicted CD 2-sigma for a given
  scenario (a sequence of disturbance profiles and the scanner noise,
  :func:`~papercd.analysis.cd_spatial.predicted_variance`), or without a
  scenario the least :attr:`SpatialAnalysis.step_cost` (the mean squared
  profile over the scans after a step disturbance of each controllable
  mode: speed and offset together).

The candidates are each kind's search space, which lives with the kind
(``search_space`` of :func:`~papercd.control.cd.cd_kind`):

* CD-MPC: the move weight (temporal tuning) times the bending weight
  (spatial tuning) on a logarithmic grid, the setpoint weight and horizons
  as given; evaluated on the exact per-mode law of the QP, so a candidate
  costs a few small linear solves, not a QP (:func:`tune_cd_mpc`);
* per-zone SIMC PI: the closed-loop time constant as multiples of each
  zone's delay (``tau_c_factor``);
* per-zone M-PADRC: the stated robust procedure
  (:func:`~papercd.control.cd.design_zone_mpadrc`) with its
  peak-sensitivity bound tightened step by step until its tuning meets the
  target over the uncertainty set (the procedure knows the modal gains and
  scan delays; the uncertainty of gain, width and alignment is checked here).

:func:`tune_cd` runs it for any kind with a search space.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ..analysis.cd_spatial import (ModelUncertainty, SpatialAnalysis, analyse_modes, delay_zones, modal_model,
                                   mode_controllers, predicted_variance, true_mode_gains)

__all__ = ["CDTuningReport", "Scenario", "tune_cd", "tune_cd_mpc"]


@dataclass
class CDTuningReport:
    """The outcome of a two-dimensional robust tuning.

    Attributes
    ----------
    kind : str
        The controller kind.
    chosen : dict
        The chosen tuning's parameters.
    analysis : SpatialAnalysis
        The chosen tuning's analysis (achieved margins).
    ms_max, margin_min : float
        The robustness target.
    uncertainty : ModelUncertainty
        The uncertainty set.
    candidates : list of dict
        Every candidate: its parameters, ``ms_worst``, ``rs_margin``,
        ``stable_all``, ``step_cost``, ``objective`` and ``feasible``.
    objective : str
        ``"predicted two-sigma"`` (a scenario was given) or ``"step cost"``.
    predicted_two_sigma : float
        The chosen tuning's predicted 2-sigma (NaN without a scenario).
    """

    kind: str
    chosen: dict[str, float]
    analysis: SpatialAnalysis
    ms_max: float
    margin_min: float
    uncertainty: ModelUncertainty
    candidates: list[dict[str, Any]] = field(default_factory=list)
    objective: str = "step cost"
    predicted_two_sigma: float = float("nan")

    @property
    def feasible(self) -> int:
        """Number of candidates meeting the target."""
        return sum(1 for c in self.candidates if c["feasible"])

    def summary(self) -> dict[str, Any]:
        """Plain values: the target, the chosen tuning and its achieved margins."""
        a = self.analysis
        return {"tuning": "robust (2-D)", "target_ms_max": self.ms_max, "target_margin_min": self.margin_min,
                "uncertainty": self.uncertainty.to_dict(), "objective": self.objective,
                "predicted_two_sigma": self.predicted_two_sigma, "chosen": dict(self.chosen),
                "achieved": a.summary(), "candidates": len(self.candidates), "feasible": self.feasible}


def _check_target(ms_max: float, margin_min: float) -> tuple[float, float]:
    for name, v, lo in (("ms_max", ms_max, 1.0), ("margin_min", margin_min, 0.0)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= lo:
            raise ValueError(f"{name} must be a finite number > {lo:g}, got {v!r}")
    return float(ms_max), float(margin_min)


def _judge(sa: SpatialAnalysis, ms_max: float, margin_min: float) -> bool:
    return bool(sa.stable_all and sa.ms_worst <= ms_max and sa.rs_margin >= margin_min)


def _record(params: dict[str, float], sa: SpatialAnalysis, ok: bool, objective: float) -> dict[str, Any]:
    return {**params, "ms_worst": sa.ms_worst, "rs_margin": sa.rs_margin, "stable_all": sa.stable_all,
            "step_cost": sa.step_cost, "spatial_bandwidth": sa.spatial_bandwidth, "objective": objective,
            "feasible": ok}


@dataclass
class Scenario:
    """What a tuning optimises for: disturbance profiles over the scans, the scanner noise, the window.

    Parameters
    ----------
    disturbance : array_like (T, M)
        The profiles the sheet shows with the actuators at 0, one per scan from the start of control.
    noise_std : float
        White scanner noise per bin.
    window_start : int
        First scan (of ``disturbance``) of the window the 2-sigma is pooled over.
    """

    disturbance: Any
    noise_std: float = 0.0
    window_start: int = 0


def _objective(scenario: Scenario | None, model_of: Callable[[], Any], sa: SpatialAnalysis, ts: float,
               alpha: float, feasible: bool) -> float:
    """The candidate's objective: the step cost, or the scenario's predicted 2-sigma (only worked out when
    the candidate meets the target: a prediction costs a linear simulation of every mode)."""
    if scenario is None:
        return sa.step_cost
    if not feasible:
        return math.inf
    pv = predicted_variance(model_of(), scenario.disturbance, ts, alpha, window_start=scenario.window_start,
                            noise_std=scenario.noise_std)
    return pv["two_sigma"]


def _pick(kind: str, evaluated: list[tuple[dict[str, float], SpatialAnalysis, float]], ms_max: float,
          margin_min: float, unc: ModelUncertainty, scenario: Scenario | None = None) -> CDTuningReport:
    rows, best = [], None
    for params, sa, obj in evaluated:
        ok = _judge(sa, ms_max, margin_min)
        rows.append(_record(params, sa, ok, obj))
        if ok and (best is None or obj < best[2] - 1e-12):
            best = (params, sa, obj)
    if best is None:
        closest = min(evaluated, key=lambda e: max(e[1].ms_worst / ms_max, margin_min / max(e[1].rs_margin, 1e-300)))
        sa = closest[1]
        raise ValueError(f"no {kind} tuning of the search space meets the robustness target (worst-case Ms <= "
                         f"{ms_max:g}, robust stability margin >= {margin_min:g}) over the uncertainty "
                         f"{unc.to_dict()}; closest: {closest[0]} with worst-case Ms {sa.ms_worst:.3g}, margin "
                         f"{sa.rs_margin:.3g}, stable {sa.stable_all}: relax the target or the uncertainty")
    return CDTuningReport(kind, dict(best[0]), best[1], ms_max, margin_min, unc, rows,
                          "step cost" if scenario is None else "predicted two-sigma",
                          float("nan") if scenario is None else float(best[2]))


def tune_cd_mpc(controller: Any, process: Any, *, uncertainty: ModelUncertainty | None = None,
                ms_max: float = 2.0, margin_min: float = 1.0, grid: dict[str, Any] | None = None,
                scenario: Scenario | None = None, n_omega: int = 96) -> CDTuningReport:
    """The CD-MPC weights that best reject disturbances while meeting the robustness target (module docstring).

    Parameters
    ----------
    controller : CDMPC
        A CD-MPC on ``process`` (one beam); its horizons, setpoint weight and
        filter are kept, its move and bending weights are searched.
    process : CDProcess
        The process (model side nominal).
    uncertainty : ModelUncertainty, optional
        The uncertainty set (default ``ModelUncertainty()``).
    ms_max : float
        Largest worst-case peak sensitivity over the uncertainty grid (``> 1``).
    margin_min : float
        Smallest small-gain robust stability margin (``> 0``; 1 guarantees the whole set).
    grid : dict, optional
        ``weight_move`` and/or ``weight_bend`` lists replacing
        :attr:`CDMPC.search_space <papercd.control.cd.CDMPC.search_space>`'s.
    scenario : Scenario, optional
        Optimise the predicted 2-sigma of this scenario (default: the step cost).
    n_omega : int
        Temporal frequencies of the analysis.

    Returns
    -------
    CDTuningReport
        ``chosen`` holds ``weight_move``, ``weight_u``, ``weight_bend``.
    """
    from ..control.cd import CDMPC

    if not isinstance(controller, CDMPC):
        raise TypeError(f"controller must be a CDMPC, got {type(controller).__name__}")
    ms_max, margin_min = _check_target(ms_max, margin_min)
    unc = ModelUncertainty() if uncertainty is None else uncertainty
    g = {k: list(v) for k, v in CDMPC.search_space.items()}
    if grid:
        unknown = set(grid) - set(g)
        if unknown:
            raise ValueError(f"grid keys must be among {sorted(g)}, got {sorted(unknown)}")
        g.update({k: [float(x) for x in np.atleast_1d(v)] for k, v in grid.items()})
    wu = float(controller.weight_u[0])
    nu, mc0 = mode_controllers(controller, process)
    gt, _ = true_mode_gains(controller, process, nu, unc, mc0)
    spacing = process.model_map.mean_spacing * process.bin_width_mm
    zones = delay_zones(controller, process)
    evaluated = []
    for wm in g["weight_move"]:
        for wb in g["weight_bend"]:
            if wm + wu <= 0:
                continue
            mcs = [mode_controllers(controller, process, nu, weights=(wm, wu, wb), zone=z)[1] for z in zones]
            sa = analyse_modes(mcs, nu, gt, controller.ts, controller.filter_factor, uncertainty=unc,
                               spacing_mm=spacing, n_omega=n_omega)
            obj = _objective(scenario, lambda: modal_model(controller, process, weights=(wm, wu, wb)), sa,
                             controller.ts, controller.filter_factor, _judge(sa, ms_max, margin_min))
            evaluated.append(({"weight_move": wm, "weight_u": wu, "weight_bend": wb}, sa, obj))
    return _pick("CD-MPC", evaluated, ms_max, margin_min, unc, scenario)


def _decentralised(process: Any, filter_factor: float, unc: ModelUncertainty, factory: Callable[[Any], Any],
                   candidates: list[dict[str, Any]], n_omega: int, ms_max: float, margin_min: float,
                   kind: str, stop_at_first: bool = False, scenario: Scenario | None = None
                   ) -> tuple[CDTuningReport, Any]:
    """Design and analyse each candidate (``factory(params) -> (controller, info)``), pick the best feasible."""
    built, evaluated = [], []
    gt = nu = None
    spacing = process.model_map.mean_spacing * process.bin_width_mm
    for params in candidates:
        try:
            made = factory(params)
        except ValueError:
            continue  # e.g. the M-PADRC procedure found no setting for this bound
        zones = delay_zones(made[0], process)
        mcs = [mode_controllers(made[0], process, zone=z)[1] for z in zones]
        if gt is None:
            nu = mode_controllers(made[0], process)[0]
            gt, _ = true_mode_gains(made[0], process, nu, unc, mcs[0])
        sa = analyse_modes(mcs, nu, gt, made[0].ts, filter_factor, uncertainty=unc, spacing_mm=spacing,
                           n_omega=n_omega)
        obj = _objective(scenario, lambda: modal_model(made[0], process), sa, made[0].ts, filter_factor,
                         _judge(sa, ms_max, margin_min))
        evaluated.append((params, sa, obj))
        built.append(made)
        if stop_at_first and _judge(sa, ms_max, margin_min):
            break
    if not evaluated:
        raise ValueError(f"no {kind} candidate could be designed")
    rep = _pick(kind, evaluated, ms_max, margin_min, unc, scenario)
    idx = next(i for i, (p, _, _) in enumerate(evaluated) if p == rep.chosen)
    return rep, built[idx]


def tune_cd(kind: str, process: Any, limits: Any, scan_time: float, *, filter_factor: float,
            options: dict[str, Any] | None = None, uncertainty: ModelUncertainty | None = None,
            ms_max: float = 2.0, margin_min: float = 1.0, scenario: Scenario | None = None,
            n_omega: int = 96) -> tuple[Any, dict[str, Any]]:
    """Design CD kind ``kind`` with the tuning of its search space that meets the robustness target best.

    The kind's search space (``search_space`` of its design function, see
    :func:`~papercd.control.cd.cd_kind`) is tried with the other options as
    given; each candidate's loop is analysed over the uncertainty set and
    the feasible one with the least step cost is designed (module
    docstring). A CD-MPC's candidates are evaluated on its per-mode law
    without a new QP (:func:`tune_cd_mpc`); other kinds are designed for
    every candidate in the order of the search space, and ``"mpadrc"``,
    whose peak-sensitivity bounds run from aggressive to cautious, stops at
    the first that meets the target.

    Parameters
    ----------
    kind : str
        A CD kind with a search space (``"mpc"``, ``"pi"``, ``"mpadrc"``).
    process : CDProcess
        One beam.
    limits : ActuatorLimits
        The limits.
    scan_time : float
        Scan time.
    filter_factor : float
        The separation filter.
    options : dict, optional
        The kind's other options (fixed; a search-space option given here is searched anyway).
    uncertainty, ms_max, margin_min
        The robustness target (:func:`tune_cd_mpc`).
    scenario : Scenario, optional
        Optimise the predicted 2-sigma of this scenario (default: the step cost).
    n_omega : int
        Temporal frequencies of the analysis.

    Returns
    -------
    controller : CDController
    info : dict
        The design's info, with ``robust_tuning`` (:meth:`CDTuningReport.summary`).
    """
    import itertools

    from ..control.cd import CDMPC, cd_kinds, design_cd

    design = cd_kinds().get(kind)
    if design is None:
        raise ValueError(f"unknown CD controller kind {kind!r} (allowed: {', '.join(sorted(cd_kinds()))})")
    space = getattr(design, "search_space", {})
    if not space:
        with_space = sorted(k for k, f in cd_kinds().items() if getattr(f, "search_space", {}))
        raise ValueError(f"CD kind {kind!r} has no search space for a robust tuning (kinds with one: "
                         f"{', '.join(with_space)})")
    if len(getattr(process, "beam_sizes", (1,))) != 1:
        raise ValueError("the robust tuning is for one actuator beam (the two-dimensional analysis diagonalises "
                         "one beam's interaction); tune several beams by hand")
    ms_max, margin_min = _check_target(ms_max, margin_min)
    unc = ModelUncertainty() if uncertainty is None else uncertainty
    fixed = {k: v for k, v in (options or {}).items() if k not in space}
    if kind == "pi":
        fixed.pop("tau_c", None)  # the search space sets tau_c through tau_c_factor
    if set(space) <= set(CDMPC.search_space):
        # a CD-MPC: its candidates differ only in weights, evaluated on the per-mode law of one design
        ctrl, info = design_cd(kind, process, limits, scan_time, filter_factor=filter_factor, **fixed)
        rep = tune_cd_mpc(ctrl, process, uncertainty=unc, ms_max=ms_max, margin_min=margin_min,
                          grid={k: v for k, v in space.items() if k in ("weight_move", "weight_bend")},
                          scenario=scenario, n_omega=n_omega)
        chosen = {k: rep.chosen[k] for k in space}
        ctrl, info = design_cd(kind, process, limits, scan_time, filter_factor=filter_factor, **fixed, **chosen)
    else:
        names = list(space)
        cands = [dict(zip(names, vals)) for vals in itertools.product(*(space[n] for n in names))]

        def factory(p: dict[str, Any]) -> Any:
            return design_cd(kind, process, limits, scan_time, filter_factor=filter_factor, **fixed, **p)

        # M-PADRC's bounds run from aggressive to cautious: without a scenario the first feasible is the best
        rep, (ctrl, info) = _decentralised(process, filter_factor, unc, factory, cands, n_omega, ms_max,
                                           margin_min, f"CD kind {kind!r}",
                                           stop_at_first=kind == "mpadrc" and scenario is None, scenario=scenario)
    info = dict(info)
    info["robust_tuning"] = rep.summary()
    return ctrl, info
