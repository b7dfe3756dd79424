"""``papercd reproduce``: the paper's experiments, run faithfully, with a claim-by-claim verdict.

What it runs (see docs/scenarios.md):

1. the three plant cases of section 4 (nominal, mismatch, delay +20 %) for
   the paper's four controllers in three parameter sets: *as printed*
   (Table 1), *fairly tuned* (every kind by the same :func:`papercd.tune`
   call, plus SIMC PI and the filtered Smith PI), and the two readings of the
   M-PADRC signal flow side by side;
2. margins with the exact delay (GM, PM, delay margin, Ms) for every
   controller and plant case; robustness maps; Bode/Nyquist of the printed
   M-PADRC;
3. beyond the paper: a seeded Monte Carlo over the uncertainty set, and
   machine-speed scenarios with an M-PADRC whose model delay is scheduled
   from the measured speed;
4. the claims table.

Everything is written to one directory: ``report.md``, ``report.html``, PNG
figures, metrics as CSV and Parquet, and ``parameters.toml`` with the exact
parameters of every controller, so any number can be regenerated.
"""

from __future__ import annotations

import os
import platform
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pandas as pd

from .. import __version__
from ..plant.fopdt import FOPDT
from ..sim.engine import simulate
from .scenarios import (NOMINAL_SPEED_M_MIN, PAPER_FIGURE, PAPER_PLANT, PAPER_WINDOW_NAMES, PAPER_WINDOWS,
                         PLANT_CASES, SPEED_SCENARIOS,
                         paper_scenarios, speed_profile)
from .document import Document
from .specs import PAPER_LABELS, ControllerSpec, table1_specs

__all__ = ["run_reproduce", "Reproduction", "DEFAULT_UNCERTAINTY", "settled"]

TS = 0.01
DT = 0.01
#: the uncertainty set of the fair tuning and the Monte Carlo (gain, time constant, delay), +/- fractions
DEFAULT_UNCERTAINTY = {"gain": 0.2, "time_constant": 0.3, "delay": 0.2}
MS_MAX = 1.7


@dataclass
class Reproduction:
    """What a reproduction run produced (the tables are also on disk)."""

    out_dir: Path
    metrics: pd.DataFrame
    margins: pd.DataFrame
    claims: list[dict[str, Any]]
    specs: dict[str, dict[str, ControllerSpec]]
    timings: dict[str, float] = field(default_factory=dict)
    monte_carlo: pd.DataFrame | None = None
    tune_table: pd.DataFrame | None = None
    fronts: pd.DataFrame | None = None
    front_metrics: pd.DataFrame | None = None
    tune_details: dict[str, Any] = field(default_factory=dict)
    speed_table: pd.DataFrame | None = None
    maps: pd.DataFrame | None = None
    claim_extras: dict[str, Any] = field(default_factory=dict)
    n_mc: int = 0
    ms_max: float = MS_MAX

    def summary(self) -> pd.DataFrame:
        """Per set, controller and case: stable?, IAE of both windows, Ms and delay margin."""
        m = self.metrics.pivot_table(index=["set", "controller", "case"], columns="window", values="iae",
                                     aggfunc="first")
        m.columns = [f"IAE {c}" for c in m.columns]
        g = self.margins.set_index(["set", "controller", "case"])[["stable", "ms", "dm"]]
        return m.join(g).reset_index()

    def __rich__(self):
        """The summary as a rich table (what ``papercd reproduce`` prints at the end)."""
        from rich.table import Table

        from .document import format_value

        df = self.summary()
        table = Table(title=f"papercd reproduce: {len(self.claims)} claims, report in {self.out_dir}")
        for col in df.columns:
            table.add_column(str(col))
        for row in df.itertuples(index=False):
            stable = bool(row.stable)
            cells = [format_value(v, 3) for v in row]
            table.add_row(*cells, style=None if stable else "red")
        verdicts = pd.Series([c["verdict"] for c in self.claims]).value_counts()
        table.caption = "claims: " + ", ".join(f"{k} {v}" for k, v in verdicts.items())
        return table


class _Progress:
    """A rich progress bar over the named steps, or nothing when disabled."""

    def __init__(self, enabled: bool, total: int) -> None:
        self.enabled = enabled
        self.total = total
        self._bar = None
        if enabled:
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            self._bar = Progress(TextColumn("[bold]reproduce[/]"), BarColumn(), TextColumn("{task.description}"),
                                 TimeElapsedColumn(), transient=False)
            self._task = self._bar.add_task("starting", total=total)
            self._bar.start()

    def step(self, text: str) -> None:
        if self._bar is not None:
            self._bar.update(self._task, advance=1, description=text)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()


# ------------------------------------------------------------------ runs
def _same_value(a: Any, b: Any) -> bool:
    """Equal simulation arguments: numbers, arrays, or signals of one type with equal attributes."""
    if type(a) is not type(b):
        return False
    if hasattr(a, "__dict__"):
        va, vb = vars(a), vars(b)
        return va.keys() == vb.keys() and all(_same_value(va[k], vb[k]) for k in va)
    if isinstance(a, np.ndarray):
        return a.shape == b.shape and bool(np.array_equal(a, b))
    return bool(a == b)


def _run_cases(spec: ControllerSpec, cases: dict[str, Any], dt: float) -> dict[str, Any]:
    """Simulate one controller on every plant case; one result per case.

    Cases that differ only in the plant (the paper's three) run as one batch:
    loops of a batch are independent (the engine computes them exactly as it
    would one by one), and on the numpy path one batched step costs about what
    one single-loop step does.
    """
    kws = {case: dict(sc.simulate_kwargs(), dt=dt) for case, sc in cases.items()}
    first = next(iter(kws.values()))
    same = all(kw.keys() == first.keys() and all(_same_value(kw[k], first[k]) for k in kw) for kw in kws.values())
    plants = [sc.plant for sc in cases.values()]
    if not same or "speed" in first or any(p.batch_size != 1 for p in plants):
        return {case: simulate(sc.plant, spec.build(), **kws[case]) for case, sc in cases.items()}
    batch = FOPDT(*(np.concatenate([np.asarray(getattr(p, a), dtype=float).reshape(-1) for p in plants])
                    for a in ("gain", "time_constant", "delay")))
    res = simulate(batch, spec.build(), **first)
    return {case: res.loop(i) for i, case in enumerate(cases)}


def _metrics_rows(set_name: str, label: str, results: dict[str, Any], cases: dict[str, Any]) -> pd.DataFrame:
    frames = []
    for case, res in results.items():
        m = res.metrics(**cases[case].metrics_kwargs())  # the scenario's windows (the paper's two halves)
        m.insert(0, "case", case)
        m.insert(0, "controller", label)
        m.insert(0, "set", set_name)
        frames.append(m.drop(columns=["loop"]))
    return pd.concat(frames, ignore_index=True)


def settled(y: np.ndarray, dt: float) -> np.ndarray:
    """Whether simulated runs stayed bounded and came to rest (per column of ``y``).

    Rest: the peak-to-peak of ``y`` over the last 10 s is below 1e-3 or at most
    0.9 times its value over the 10 s starting 30 s earlier. A slow but
    converging loop passes, and so does a steady offset; a growing or
    sustained oscillation does not.

    Parameters
    ----------
    y : numpy.ndarray
        Outputs, shape ``(N,)`` or ``(N, B)``, at least 40 s long.
    dt : float
        Sample spacing in seconds.

    Returns
    -------
    numpy.ndarray
        Boolean per column.
    """
    y = np.asarray(y, float)
    y = y[:, None] if y.ndim == 1 else y
    n = int(round(10.0 / dt))
    with np.errstate(invalid="ignore"):
        last = np.ptp(y[-n:], axis=0)
        before = np.ptp(y[-4 * n:-3 * n], axis=0)
        ok = np.all(np.isfinite(y), axis=0) & (np.max(np.abs(y), axis=0) < 1e3) & ((last < 1e-3) | (last <= 0.9 * before))
    return ok


def _settled(res: Any) -> bool:
    """:func:`settled` for one run."""
    return bool(settled(res.y, res.dt)[0])


def _margin_rows(set_name: str, spec: ControllerSpec, cases: dict[str, Any],
                 results: dict[str, Any]) -> list[dict[str, Any]]:
    """Margins with the exact delay, and whether the simulation of the same loop settled.

    ``stable`` is the frequency-domain verdict of the linear loop (for
    FuzzyPID-FSmith: at its initial, frozen gains); ``settled`` is the
    simulated, possibly nonlinear loop. The report counts a loop as stable
    only when both say so.
    """
    from ..analysis.margins import margins

    rows = []
    for case, sc in cases.items():
        m = margins(sc.plant, spec.build())
        rows.append(dict(set=set_name, controller=spec.label, case=case, stable=bool(m.stable),
                         settled=_settled(results[case]),
                         gm=float(m.gm), pm=float(m.pm), dm=float(m.dm), ms=float(m.ms), mt=float(m.mt),
                         w_gc=float(np.ravel(m.w_gc)[0]) if np.size(m.w_gc) else float("nan"),
                         n_unstable=int(m.n_unstable)))
    return rows


# ------------------------------------------------------------------ fair tuning
#: The fairly tuned comparison: report label -> registered kind. Every row is tuned by the same ``pc.tune`` call,
#: gets its two fronts, its limited variant, its Monte Carlo run and its rows in every table and figure; a new kind
#: (one with a ``search_space``) is compared by adding its row here, nothing else.
FAIR_KINDS = {"M-PADRC": "mpadrc", "PADRC": "padrc", "FuzzyPID-FSmith": "fuzzy_pid_smith", "ADRC": "ladrc",
              "PI (tuned)": "pi", "Filtered Smith PI": "filtered_smith_pi",
              # beyond the paper (issue 22): second-order linear ADRC and Han's nonlinear ADRC
              "LADRC2": "ladrc2", "NLADRC": "nladrc"}


def _workers(quick: bool, n_tasks: int) -> int:
    """Processes for independent pieces of the full run (one per core); the quick run stays in one."""
    return 1 if quick else max(1, min(n_tasks, os.cpu_count() or 1))


def _pool_map(fn: Callable[..., Any], tasks: list[tuple], workers: int,
              on_done: Callable[[Any], None] | None = None) -> list[Any]:
    """``[fn(*t) for t in tasks]``, in a process pool when ``workers > 1``; results in task order.

    Every task is deterministic and independent of the others, so the results
    do not depend on the number of processes. The pool forks where the platform
    has it: the workers inherit the imported (and compiled) package.
    """
    done = on_done or (lambda _: None)
    if workers <= 1:
        out = []
        for t in tasks:
            out.append(fn(*t))
            done(out[-1])
        return out
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
    with ProcessPoolExecutor(workers, mp_context=mp.get_context(method)) as pool:
        futs = [pool.submit(fn, *t) for t in tasks]
        out = []
        for f in futs:
            out.append(f.result())
            done(out[-1])
    return out


#: the Pareto fronts: Ms bounds (TV at the tuner's default) and TV bounds (Ms at MS_MAX)
MS_FRONT = {"quick": (1.5, 1.7), "full": (1.3, 1.4, 1.5, 1.6, 1.7, 1.8, 2.0)}
TV_FRONT = {"quick": (3.0,), "full": (1.6, 2.0, 3.0, 4.5)}
#: actuator limits of the "limited" tuning (illustrative: the paper gives none), see the report
ACTUATOR = {"u_min": -2.0, "u_max": 2.0, "rate_limit": 0.5}


def _cost_order(items: list[tuple[str, str]]) -> list[tuple[str, str]]:
    """The order the kinds are tuned in: longest first (most searched parameters: the budget grows with them),
    so that the processes of the pool finish together; ties keep FAIR_KINDS' order."""
    from ..tuning.robust import search_box

    return sorted(items, key=lambda kv: -len(search_box(kv[1], PAPER_PLANT)))


def _tune_kind(label: str, kind: str, quick: bool) -> tuple[str, dict[str, Any]]:
    """Tune one kind: the headline point, its two fronts and the actuator-limited variant (module-level for a
    process pool)."""
    from ..tuning import tune, tune_front

    t0, c0 = time.perf_counter(), time.process_time()
    kw: dict[str, Any] = dict(uncertainty=DEFAULT_UNCERTAINTY, seed=0)
    if quick:
        kw.update(budget=120, restarts=1, generations=3)
    res = tune(kind, PAPER_PLANT, ms_max=MS_MAX, **kw)
    size = "quick" if quick else "full"
    cont = {"budget": 40} if quick else None
    # the headline point is on both fronts; a front polishes a point again from a stricter neighbour that beats
    # it (feasible there too), so the headline is what the second front leaves, and the first front shows it
    tv_default = float(res.settings["tv_max"])
    tv_front = tune_front(kind, PAPER_PLANT, "tv_max", TV_FRONT[size] + (tv_default,), anchor=res,
                          continuation=cont, ms_max=MS_MAX, **kw)
    ms_front = tune_front(kind, PAPER_PLANT, "ms_max", MS_FRONT[size], anchor=tv_front.results[tv_front.anchor],
                          continuation=cont, **kw)
    full, res = res, ms_front.results[ms_front.anchor]
    tv_front.results[tv_front.anchor] = res
    start = [{k: float(v) for k, v in res.params.items() if isinstance(v, float)}] if res.feasible else None
    lim_kw = {**kw, **(cont or {}), "restarts": 1, "generations": 0 if start else 3}
    limited = tune(kind, PAPER_PLANT, ms_max=MS_MAX, start=start, **lim_kw, **ACTUATOR)
    fronts = pd.concat([ms_front.table(), tv_front.table()], ignore_index=True)
    fronts.insert(0, "controller", label)
    out = _result_dict(res)
    if res is not full:
        # polished again from a front point: the convergence evidence is still the full tune's restarts
        out.update(restart_best=_result_dict(full)["restart_best"], spread=float(full.convergence.spread),
                   agree=int(full.convergence.agree), full_tune_iae=float(full.report.worst_iae),
                   evaluations=int(full.report.evaluations) + out["evaluations"])
    return label, dict(kind=kind, result=out, limited=_result_dict(limited), fronts=fronts,
                       repaired={"ms_max": [float(ms_front.values[i]) for i in ms_front.repaired],
                                 "tv_max": [float(tv_front.values[i]) for i in tv_front.repaired]},
                       seconds=time.perf_counter() - t0, cpu_seconds=time.process_time() - c0)


def _result_dict(res: Any) -> dict[str, Any]:
    """What the report needs of a TuneResult, as plain data (picklable, small)."""
    rep, conv = res.report, res.convergence
    return dict(kind=res.kind, feasible=bool(res.feasible), message=str(res.message),
                params={k: (float(v) if isinstance(v, (int, float, np.floating)) else v)
                        for k, v in res.params.items()},
                ts=float(res.settings.get("ts", 0.05)), worst_iae=float(rep.worst_iae), mean_iae=float(rep.mean_iae),
                max_ms=float(np.max(rep.ms)), max_tv=float(np.max(rep.tv)), max_peak_u=float(np.max(rep.peak_u)),
                max_kick=float(np.max(rep.kick)), tv_max=float(res.settings["tv_max"]),
                evaluations=int(rep.evaluations), checks=int(rep.margin_checks), screened=int(rep.screened),
                restart_best=[float(v) for v in conv.restart_best], spread=float(conv.spread), agree=int(conv.agree),
                on_bound={k: [v[0], float(v[1])] for k, v in conv.on_bound.items()},
                binding={k: list(v) for k, v in conv.binding.items()},
                search_box={k: [float(a), float(b)] for k, (a, b) in res.settings["search_box"].items()},
                settings={k: res.settings[k] for k in ("restarts", "generations", "budget", "seed", "ms_max")},
                wall_time=float(rep.wall_time))


def _fair_specs(quick: bool, log: Callable[[str], None]) -> tuple[dict[str, ControllerSpec], pd.DataFrame,
                                                                  pd.DataFrame, dict[str, Any]]:
    """Every kind tuned by the same :func:`papercd.tune` call (same set, Ms bound, defaults, seed), with fronts.

    The kinds are tuned in parallel processes (one per core, :func:`_pool_map`), longest first.
    Returns the specs, the tuning table, the fronts and the per-kind details (limited variant).
    """
    from ..control.registry import controller_class
    from ..tuning import simc_params

    items = _cost_order(list(FAIR_KINDS.items()))
    tasks = [(label, kind, quick) for label, kind in items]
    done = dict(_pool_map(_tune_kind, tasks, _workers(quick, len(tasks)), lambda r: log(f"tuned {r[0]}")))
    m = {k: float(v) for k, v in PAPER_PLANT.to_dict().items()}
    specs: dict[str, ControllerSpec] = {}
    rows = []
    for label in FAIR_KINDS:
        out = done[label]["result"]
        params = dict(out["params"])
        if "model" in controller_class(out["kind"]).model_args:
            params["model"] = dict(m)
        st = out["settings"]
        src = (f"pc.tune (Ms <= {MS_MAX}, defaults: {st['restarts']} restarts of {st['generations']} DE "
               f"generations + polish, budget {st['budget']}, seed 0, ts {out['ts']:g} s)")
        specs[label] = ControllerSpec(label, out["kind"], params, src,
                                      "" if out["feasible"] else "INFEASIBLE: " + out["message"], ts=out["ts"])
        rows.append({"controller": label} | {k: out[k] for k in (
            "kind", "feasible", "worst_iae", "mean_iae", "max_ms", "max_tv", "tv_max", "max_peak_u", "max_kick",
            "evaluations", "checks", "spread", "agree")} | {"seconds": done[label]["seconds"],
                                                            "cpu_seconds": done[label]["cpu_seconds"]})
    simc = simc_params(PAPER_PLANT)
    specs["SIMC PI"] = ControllerSpec("SIMC PI", "pi", {"kp": float(simc["kp"]), "ki": float(simc["ki"])},
                                      "SIMC rule, tau_c = l (Skogestad 2003)", ts=0.05)
    fronts = pd.concat([done[label]["fronts"] for label in FAIR_KINDS], ignore_index=True)
    details = {label: done[label] | {"fronts": None} for label in FAIR_KINDS}
    return specs, pd.DataFrame(rows), fronts, details


def _front_specs(fronts: pd.DataFrame) -> list[tuple[str, float, ControllerSpec]]:
    """A specification per feasible front point: ``(bound, value, ControllerSpec)``, labelled by its controller."""
    from ..control.registry import controller_class

    m = {k: float(v) for k, v in PAPER_PLANT.to_dict().items()}
    out = []
    for row in fronts[fronts.feasible].itertuples(index=False):
        kind = FAIR_KINDS[row.controller]
        params = {c[len("param_"):]: float(getattr(row, c)) for c in fronts.columns
                  if c.startswith("param_") and np.isfinite(getattr(row, c))}
        if "model" in controller_class(kind).model_args:
            params["model"] = dict(m)
        out.append((row.bound, float(row.value), ControllerSpec(row.controller, kind, params,
                                                                f"front {row.bound} = {row.value:g}", ts=0.05)))
    return out


def _front_metrics_one(items: list[tuple[str, float, ControllerSpec]], dt: float) -> pd.DataFrame:
    """The paper's experiment (three plant cases, two windows) at front points (module-level for a pool)."""
    cases = paper_scenarios(dt)
    frames = []
    for bound, value, spec in items:
        m = _metrics_rows("front", spec.label, _run_cases(spec, cases, dt), cases)
        m.insert(1, "bound", bound)
        m.insert(2, "value", value)
        frames.append(m)
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def _front_metrics(fronts: pd.DataFrame, dt: float, quick: bool) -> pd.DataFrame:
    """:func:`_front_metrics_one` for every feasible point of every front, one task per controller."""
    items = _front_specs(fronts)
    tasks = [([it for it in items if it[2].label == label], dt) for label in FAIR_KINDS]
    parts = _pool_map(_front_metrics_one, [t for t in tasks if t[0]], _workers(quick, len(tasks)))
    return pd.concat([p for p in parts if len(p)], ignore_index=True)


# ------------------------------------------------------------------ Monte Carlo
def _draw_plants(n: int, seed: int = 2024) -> FOPDT:
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1.0, 1.0, size=(3, n))
    k, t, l = (float(p[0]) for p in (PAPER_PLANT.gain, PAPER_PLANT.time_constant, PAPER_PLANT.delay))
    return FOPDT(k * (1 + DEFAULT_UNCERTAINTY["gain"] * u[0]), t * (1 + DEFAULT_UNCERTAINTY["time_constant"] * u[1]),
                 l * (1 + DEFAULT_UNCERTAINTY["delay"] * u[2]))


_MC_CHUNK = 250


def _mc_one(label: str, spec: ControllerSpec, n: int, dt: float) -> pd.DataFrame:
    """One controller on the ``n`` Monte Carlo plants (module-level so a process pool can run it)."""
    from ..plant.disturbances import Step
    from ..sim.metrics import compute_metrics

    plants = _draw_plants(n)
    frames = []
    # in chunks: the records of 1000 loops x 16001 steps and the memory check's estimate of a
    # controller built for one loop and broadcast (its arrays counted once per loop) stay small
    for lo in range(0, n, _MC_CHUNK):
        sl = slice(lo, lo + _MC_CHUNK)
        part = FOPDT(plants.gain[sl], plants.time_constant[sl], plants.delay[sl])
        res = simulate(part, spec.build(), 160.0, dt, setpoint=1.0, disturbance=Step(80.0, -0.5))
        y, u, r = (a if a.ndim == 2 else a[:, None] for a in (res.y, res.u, res.r))
        m = compute_metrics(res.t, r, y, u, windows=((0.0, 160.0),), names=("all",))
        # "Stable" here also requires the run to come to rest: a slowly growing
        # oscillation can stay inside the divergence bound for 160 s.
        m["settled"] = settled(y, dt)
        frames.append(m)
    m = pd.concat(frames, ignore_index=True)
    m["loop"] = np.arange(len(m))
    m["controller"] = label
    m["gain"], m["time_constant"], m["delay"] = plants.gain, plants.time_constant, plants.delay
    return m


def _monte_carlo(specs: dict[str, ControllerSpec], n: int, dt: float, quick: bool) -> pd.DataFrame:
    tasks = [(label, spec, n, dt) for label, spec in specs.items()]
    return pd.concat(_pool_map(_mc_one, tasks, _workers(quick, len(tasks))), ignore_index=True)


# ------------------------------------------------------------------ speed scenarios
def _speed_runs(tuned: ControllerSpec, dt: float) -> tuple[dict[str, dict[str, Any]], pd.DataFrame]:
    """The tuned M-PADRC with and without a speed-scheduled model delay, both speed scenarios in one batch."""
    from ..plant.disturbances import Step
    from ..sim.engine import time_grid

    sched = replace(tuned, label=tuned.label + " + speed schedule", params=dict(tuned.params, speed_scheduled=True),
                    source=tuned.source + "; model delay l_m / v(t)")
    names = list(SPEED_SCENARIOS)
    t = time_grid(160.0, dt)
    # one column of relative speed per scenario: the scenarios run as one batch of loops
    speed = np.column_stack([speed_profile(*SPEED_SCENARIOS[n][:2])(t) for n in names])
    runs: dict[str, dict[str, Any]] = {n: {} for n in names}
    rows = []
    for spec in (tuned, sched):
        res = simulate(PAPER_PLANT, spec.build(), 160.0, dt, setpoint=1.0, disturbance=Step(80.0, -0.5),
                       speed=speed)
        m = res.metrics(windows=PAPER_WINDOWS, names=PAPER_WINDOW_NAMES)
        for i, name in enumerate(names):
            runs[name][spec.label] = res.loop(i)
            for _, row in m[m.loop == i].iterrows():
                rows.append(dict(scenario=name, controller=spec.label, window=row["window"], iae=row["iae"],
                                 peak_dev=row["peak_dev"], overshoot_pct=row["overshoot_pct"],
                                 recovery_time=row["recovery_time"], tv_u=row["tv_u"], unstable=row["unstable"]))
    return runs, pd.DataFrame(rows)


# ------------------------------------------------------------------ figures
def _fig_cases(results: dict[str, dict[str, Any]], case: str, title: str, path: Path) -> None:
    from .._plotting import pyplot
    from .plots import plot_comparison

    plt = pyplot()

    fig = plot_comparison({label: res[case] for label, res in results.items()}, title=title,
                          events={80.0: "load step -0.5 at the process input"})
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fig_monte_carlo(mc: pd.DataFrame, path: Path) -> None:
    from .._plotting import pyplot

    plt = pyplot()

    labels = list(dict.fromkeys(mc["controller"]))
    fig, ax = plt.subplots(1, 3, figsize=(13, 4.2))
    for a, col, name in zip(ax, ("iae", "tv_u", "max_abs_u"), ("IAE over 0-160 s", "total variation of u",
                                                               "max |u|")):
        data = [mc.loc[(mc.controller == c) & mc.settled & ~mc.unstable, col].dropna().to_numpy() for c in labels]
        a.boxplot([d if d.size else [np.nan] for d in data], showfliers=False)
        a.set_xticks(range(1, len(labels) + 1), labels, rotation=35, ha="right", fontsize=8)
        a.set_title(name + " (settled runs)", fontsize=9)
        a.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fig_speed(runs: dict[str, dict[str, Any]], path: Path) -> None:
    from .._plotting import pyplot

    plt = pyplot()

    fig, ax = plt.subplots(3, len(runs), figsize=(12, 7.5), sharex=True)
    for j, (name, res) in enumerate(runs.items()):
        first = next(iter(res.values()))
        ax[0, j].plot(first.t, first.speed * NOMINAL_SPEED_M_MIN, "k")
        ax[0, j].set_title(name, fontsize=10)
        ax[0, j].set_ylabel("speed [m/min]")
        for label, r in res.items():
            ax[1, j].plot(r.t, r.y, label=label, lw=1.1)
            ax[2, j].plot(r.t, r.u, label=label, lw=1.0)
        ax[1, j].plot(first.t, first.r, "k--", lw=0.8)
        ax[1, j].set_ylabel("y")
        ax[2, j].set_ylabel("u")
        ax[2, j].set_xlabel("time [s]")
        if j == 0:
            ax[2, j].legend(fontsize=7, loc="lower right")
        for a in ax[1:, j]:
            a.axvline(80.0, color="0.4", ls=":", lw=1.0)  # the load step
        for a in ax[:, j]:
            a.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fig_bode_nyquist(spec: ControllerSpec, path: Path) -> None:
    """Nyquist of the printed M-PADRC loop on the nominal plant, exact delay."""
    from .._plotting import pyplot
    from ..analysis.loop import loop_response

    plt = pyplot()

    w = np.logspace(-3, 2, 4000)
    resp = np.asarray(loop_response(PAPER_PLANT, spec.build(), omega=w).L).reshape(-1)
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.5))
    ax[0].loglog(w, np.abs(resp))
    ax[0].axhline(1.0, color="k", lw=0.7)
    ax[0].set_xlabel("omega [rad/s]")
    ax[0].set_ylabel("|L(j omega)|")
    ax[0].grid(True, which="both", alpha=0.3)
    ax[1].plot(resp.real, resp.imag, lw=1.0)
    ax[1].plot(resp.real, -resp.imag, lw=0.6, ls="--", color="C0")
    ax[1].plot([-1], [0], "r+", ms=12)
    ax[1].set_xlim(-4, 2)
    ax[1].set_ylim(-3, 3)
    ax[1].set_xlabel("Re L")
    ax[1].set_ylabel("Im L")
    ax[1].set_title("Nyquist, exact dead time")
    ax[1].grid(True, alpha=0.3)
    fig.suptitle(f"{spec.label} ({spec.source}) on the nominal plant")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------ the run
def run_reproduce(out: str | Path = "reproduction", quick: bool = False, progress: bool = True,
                  dt: float | None = None) -> Reproduction:
    """Run the reproduction and write the report into the directory ``out``.

    Parameters
    ----------
    out : path
        Output directory (created if missing). ``papercd reproduce`` passes a
        fresh temporary directory and renames it into place only on success,
        so the command line never leaves a half-written report.
    quick : bool
        Smoke-test size: dt = ts = 0.05 s, a small tuning budget, 100 Monte
        Carlo plants, coarse maps. Its numbers are not for quoting.
    progress : bool
        Show a progress bar.
    dt : float, optional
        Simulation step (default: the protocol's 0.01 s; 0.05 s with ``quick``).
        The paper's controllers run at ``ts = dt``.

    Returns
    -------
    Reproduction
    """
    import matplotlib

    dt = (0.05 if quick else DT) if dt is None else float(dt)
    matplotlib.use("Agg")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    bar = _Progress(progress, total=15)
    timings: dict[str, float] = {}
    t_start = time.perf_counter()
    try:
        rep = _run(out, quick, dt, bar, timings)
        timings["total"] = time.perf_counter() - t_start
        _write_report(out, rep, quick, dt, timings)
    finally:
        bar.close()
    return rep


def _timed(timings: dict[str, float], name: str):
    class _T:
        def __enter__(self):
            self.t0 = time.perf_counter()

        def __exit__(self, *exc):
            timings[name] = timings.get(name, 0.0) + time.perf_counter() - self.t0
            return False

    return _T()


def _run(tmp: Path, quick: bool, dt: float, bar: _Progress, timings: dict[str, float]) -> Reproduction:
    figs = tmp / "figures"
    figs.mkdir(exist_ok=True)
    cases = paper_scenarios(dt)
    printed = table1_specs()
    for s in printed.values():
        s.ts = dt  # the paper's controllers sample at the simulation step
    specs: dict[str, dict[str, ControllerSpec]] = {}
    results: dict[str, dict[str, dict[str, Any]]] = {}
    metric_frames: list[pd.DataFrame] = []
    margin_rows: list[dict[str, Any]] = []

    # 1. as printed
    with _timed(timings, "as printed: simulate"):
        specs["as printed"] = {k: printed[k] for k in PAPER_LABELS}
        results["as printed"] = {k: _run_cases(s, cases, dt) for k, s in specs["as printed"].items()}
    bar.step("Table 1 simulated")
    # 2. fairly tuned
    with _timed(timings, "fair tuning"):
        fair, tune_table, fronts, tune_details = _fair_specs(quick, bar.step)
    specs["fairly tuned"] = fair
    with _timed(timings, "fairly tuned: simulate"):
        results["fairly tuned"] = {k: _run_cases(s, cases, dt) for k, s in fair.items()}
    with _timed(timings, "fronts: simulate"):
        front_metrics = _front_metrics(fronts, dt, quick)
    bar.step("tuned set simulated")
    # 3. the two readings
    readings = {"filtered (Table 1)": replace(printed["M-PADRC"], params=dict(printed["M-PADRC"].params)),
                "weighted (Table 1)": replace(printed["M-PADRC (weighted)"],
                                              params=dict(printed["M-PADRC (weighted)"].params))}
    tuned_m = fair["M-PADRC"]
    readings["filtered (tuned)"] = replace(tuned_m, params=dict(tuned_m.params, feedback="filtered"))
    readings["weighted (tuned)"] = replace(tuned_m, params=dict(tuned_m.params, feedback="weighted"),
                                           source=tuned_m.source + "; feedback switched to weighted")
    for k, s in readings.items():
        s.label = k
    specs["M-PADRC readings"] = readings
    with _timed(timings, "readings: simulate"):
        results["M-PADRC readings"] = {k: _run_cases(s, cases, dt) for k, s in readings.items()}
    bar.step("readings simulated")

    for set_name, per in results.items():
        for label, res in per.items():
            metric_frames.append(_metrics_rows(set_name, label, res, cases))
    metrics = pd.concat(metric_frames, ignore_index=True)
    with _timed(timings, "margins"):
        for set_name, per in specs.items():
            for label, spec in per.items():
                margin_rows += _margin_rows(set_name, spec, cases, results[set_name][label])
    margins_df = pd.DataFrame(margin_rows)
    bar.step("margins computed")

    # figures per set and case
    with _timed(timings, "figures"):
        for set_name, per in results.items():
            for case in cases:
                slug = f"{set_name}_{case}".replace(" ", "-").replace("%", "pct").replace("+", "p")
                _fig_cases(per, case, f"{set_name}: {case} plant ({PAPER_FIGURE[case]} of the paper)",
                           figs / f"response_{slug}.png")
        _fig_bode_nyquist(printed["M-PADRC"], figs / "nyquist_table1_mpadrc.png")
    bar.step("response figures drawn")

    # robustness maps
    with _timed(timings, "robustness maps"):
        maps = _robustness_maps({"M-PADRC (Table 1)": printed["M-PADRC"], **{
            f"{k} (tuned)": fair[k] for k in ("M-PADRC", "PADRC", "ADRC", "Filtered Smith PI")}},
            figs / "robustness_maps.png", n=9 if quick else 15, quick=quick)
    bar.step("robustness maps")

    # Monte Carlo
    n_mc = 100 if quick else 1000
    with _timed(timings, "monte carlo"):
        mc_specs = dict(fair)
        mc = _monte_carlo(mc_specs, n_mc, dt, quick)
        _fig_monte_carlo(mc, figs / "monte_carlo.png")
    bar.step(f"Monte Carlo ({n_mc} plants)")

    # speed
    with _timed(timings, "speed scenarios"):
        speed_runs, speed_table = _speed_runs(fair["M-PADRC"], dt)
        _fig_speed(speed_runs, figs / "speed_scenarios.png")
    bar.step("speed scenarios")

    # claims
    from .claims import evaluate_claims

    with _timed(timings, "claims"):
        claims, claim_extras = evaluate_claims(specs=specs, metrics=metrics, margins=margins_df, results=results,
                                               figures_dir=figs, quick=quick, dt=dt, front_metrics=front_metrics)
    bar.step("claims evaluated")

    with _timed(timings, "fronts, kicks, misreadings"):
        claim_extras.update(_extras(printed, fair, results, fronts, figs, dt))
    bar.step("fronts and misreadings")

    rep = Reproduction(out_dir=tmp, metrics=metrics, margins=margins_df, claims=claims, specs=specs,
                       timings=timings, monte_carlo=mc, tune_table=tune_table, fronts=fronts,
                       front_metrics=front_metrics, tune_details=tune_details, speed_table=speed_table, maps=maps,
                       claim_extras=claim_extras, n_mc=n_mc, ms_max=MS_MAX)
    bar.step("writing report")
    return rep


def _extras(printed: dict[str, ControllerSpec], fair: dict[str, ControllerSpec], results: dict[str, Any],
            fronts: pd.DataFrame, figs: Path, dt: float) -> dict[str, Any]:
    """The fronts figure, the kicks and what the report explains so that it is not misread."""
    from .._plotting import pyplot
    from .fronts import fig_fronts, fig_kicks
    from .misreadings import controller_alone, gain_crossings, weighted_offset

    out: dict[str, Any] = {}
    fig_fronts(fronts, figs / "fronts.png")
    runs = {label: results["fairly tuned"][label]["nominal"] for label in FAIR_KINDS}
    steady = 1.0 / float(PAPER_PLANT.gain[0])
    fig_kicks(runs, figs / "kicks.png", steady=steady)
    rows = {}
    for label, res in runs.items():
        u, t = np.ravel(res.u), np.asarray(res.t)
        rows[label] = dict(kick=float(np.max(np.abs(u[t < float(PAPER_PLANT.delay[0])]))),
                           peak=float(np.max(np.abs(u))), tv=float(np.sum(np.abs(np.diff(u)))))
    out["kicks"] = {"steady": steady, "rows": rows}
    ca = controller_alone(printed["M-PADRC"], dt=dt)
    out["controller_alone"] = {"u_at": ca["u_at"], "grows": ca["grows"]}
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 3.6))
    try:
        ax.plot(ca["t"], ca["u"], lw=1.0)
        ax.set_yscale("symlog", linthresh=1.0)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("command u (symmetric log scale)")
        ax.set_title("Table 1 M-PADRC alone: measurement held at 0, setpoint 1", fontsize=9)
        ax.grid(True, alpha=0.3)
        fig.tight_layout()
        fig.savefig(figs / "table1_mpadrc_alone.png", dpi=110)
    finally:
        plt.close(fig)
    gc = gain_crossings(printed["PADRC"], PAPER_PLANT)
    out["gain_crossings"] = gc
    wo = weighted_offset(fair["M-PADRC"], PAPER_PLANT)
    out["weighted_offset"] = dict(wo, t_end=3000.0)
    return out


def _map_one(spec: ControllerSpec, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(stable, delay margin) on the n x n (gain, delay) factor grid (module-level for a process pool).

    The sampled loop the simulations run (``discrete=True``, as ``papercd analyze`` and the tuner's
    checks). Its frequency grid ends at the Nyquist frequency; the continuous equivalent of a controller
    with a fast observer costs far more (a 9 x 9 map of a tuned M-PADRC with w_o = 45 rad/s: 16 s of CPU
    against 1.6 s sampled).
    """
    from ..analysis.robustness import robustness_map

    grid = np.linspace(0.5, 2.5, n)
    rm = robustness_map(PAPER_PLANT, spec.build(), gain=grid, time_constant=np.array([1.0]), delay=grid,
                        discrete=True)
    return (np.asarray(rm.stable).reshape(n, 1, n)[:, 0, :], np.asarray(rm.dm).reshape(n, 1, n)[:, 0, :])


def _robustness_maps(specs: dict[str, ControllerSpec], path: Path, n: int, quick: bool) -> pd.DataFrame:
    """Stable region over (delay error, gain error) at the nominal time constant, per controller.

    The axes are those of ``papercd analyze`` (delay factor across, gain factor up; unstable hatched
    grey, + the nominal plant), and one colour scale of the delay margin serves every panel.
    """
    from .._plotting import pyplot

    plt = pyplot()
    gains = np.linspace(0.5, 2.5, n)
    delays = np.linspace(0.5, 2.5, n)
    maps = _pool_map(_map_one, [(spec, n) for spec in specs.values()], _workers(quick, len(specs)))
    finite = [dm[st & np.isfinite(dm)] for st, dm in maps]
    vmax = max([float(f.max()) for f in finite if f.size] + [1.0])
    rows = []
    fig, ax = plt.subplots(1, len(specs), figsize=(2.9 * len(specs) + 1.2, 3.4), squeeze=False)
    im = None
    try:
        for j, (label, (stable, dm)) in enumerate(zip(specs, maps)):
            a = ax[0, j]
            shown = np.where(stable, dm, np.nan)  # (gain, delay)
            im = a.pcolormesh(delays, gains, shown, shading="nearest", cmap="viridis", vmin=0.0, vmax=vmax)
            if not stable.all():
                a.pcolormesh(delays, gains, np.where(stable, np.nan, 0.0), shading="nearest", cmap="Greys",
                             vmin=-1, vmax=1, hatch="//", alpha=0.6)
            a.plot([1.0], [1.0], "w+", ms=10, mew=2)
            a.set_title(label, fontsize=8)
            a.set_xlabel("delay factor")
            if j == 0:
                a.set_ylabel("gain factor")
            rows.append(dict(controller=label, stable_fraction=float(np.mean(stable)),
                             nominal_stable=bool(stable[n // 2, n // 2])))
        fig.suptitle("Delay margin where stable (one colour scale), unstable hatched grey, + nominal; time "
                     "constant nominal", fontsize=9)
        fig.tight_layout(rect=(0, 0, 0.93, 1))
        cax = fig.add_axes((0.94, 0.15, 0.012, 0.7))
        fig.colorbar(im, cax=cax, label="delay margin [s]")
        fig.savefig(path, dpi=110)
    finally:
        plt.close(fig)
    return pd.DataFrame(rows)


# ------------------------------------------------------------------ report
def _params_toml(rep: Reproduction, dt: float, quick: bool) -> dict[str, Any]:
    doc: dict[str, Any] = {
        "papercd_version": __version__, "quick": quick,
        "simulation": {"dt": dt, "ts_table1": dt, "t_end": 160.0, "setpoint": "unit step at t = 0",
                       "disturbance": "step -0.5 at t = 80 s at the process input"},
        "plant_cases": {c: dict(zip(("gain", "time_constant", "delay"),
                                    (float(PAPER_PLANT.gain[0]) * f[0], float(PAPER_PLANT.time_constant[0]) * f[1],
                                     float(PAPER_PLANT.delay[0]) * f[2]))) for c, f in PLANT_CASES.items()},
        "uncertainty": dict(DEFAULT_UNCERTAINTY, ms_max=MS_MAX),
    }
    for set_name, per in rep.specs.items():
        doc[set_name] = {label: spec.to_toml_dict() for label, spec in per.items()}
    return doc


def _write_report(tmp: Path, rep: Reproduction, quick: bool, dt: float, timings: dict[str, float]) -> None:
    from ..app.config import dump_toml
    from .write import write_report

    rep.metrics.to_csv(tmp / "metrics.csv", index=False)
    rep.metrics.to_parquet(tmp / "metrics.parquet", index=False)
    rep.margins.to_csv(tmp / "margins.csv", index=False)
    rep.margins.to_parquet(tmp / "margins.parquet", index=False)
    if rep.monte_carlo is not None:
        rep.monte_carlo.to_parquet(tmp / "monte_carlo.parquet", index=False)
        rep.monte_carlo.to_csv(tmp / "monte_carlo.csv", index=False)
    pd.DataFrame(rep.claims).to_csv(tmp / "claims.csv", index=False)
    if rep.fronts is not None:
        rep.fronts.to_csv(tmp / "fronts.csv", index=False)
    if rep.front_metrics is not None:
        rep.front_metrics.to_csv(tmp / "front_metrics.csv", index=False)
    (tmp / "parameters.toml").write_text(dump_toml(_params_toml(rep, dt, quick)), encoding="utf-8")
    env = {"python": sys.version.split()[0], "platform": platform.platform(), "papercd": __version__,
           "numpy": np.__version__, "cpus": os.cpu_count()}
    write_report(tmp, rep, quick=quick, dt=dt, timings=timings, env=env)
