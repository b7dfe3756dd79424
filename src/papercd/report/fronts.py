"""The report's Pareto fronts: figures and rankings per point of a front (kept apart from the tuning)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pandas as pd

from .._plotting import pyplot

__all__ = ["fig_fronts", "ranking", "rank_text", "fig_kicks"]

#: one colour and marker per controller, the same in every figure of the report's fronts
_STYLE = {"M-PADRC": ("C3", "o"), "PADRC": ("C1", "s"), "FuzzyPID-FSmith": ("C2", "^"), "ADRC": ("C4", "v"),
          "PI (tuned)": ("C0", "D"), "Filtered Smith PI": ("C5", "P"), "LADRC2": ("C6", "X"), "NLADRC": ("C7", "*")}


#: colours and markers for controllers added to the comparison later (in the order they are first drawn)
_MORE = (("C6", "X"), ("C7", "*"), ("C8", "h"), ("C9", "<"), ("k", ">"), ("C0", "x"))


def _style(label: str) -> tuple[str, str]:
    """The label's colour and marker: fixed for the report's controllers, the next free pair for a new one."""
    if label not in _STYLE:
        _STYLE[label] = _MORE[sum(1 for k in _STYLE if _STYLE[k] in _MORE) % len(_MORE)]
    return _STYLE[label]


def fig_fronts(fronts: pd.DataFrame, path: Path) -> None:
    """Worst-case IAE against the Ms bound and against the TV bound, every kind; effort along the Ms front.

    Parameters
    ----------
    fronts : pandas.DataFrame
        The fronts of every kind (:meth:`papercd.tuning.TuneFront.table` rows with a ``controller`` column).
    path : Path
        Output file (PNG).

    Top row: the two fronts (worst IAE over the uncertainty set, tuner scenario).
    Bottom row, along the Ms front: the kick (``max |u|`` before the output can
    respond to the setpoint step) and the total variation of ``u``, worst plant.
    """
    plt = pyplot()
    fig, ax = plt.subplots(2, 2, figsize=(11.5, 8.0))
    try:
        for label, g in fronts.groupby("controller", sort=False):
            c, mk = _style(str(label))
            ms = g[(g.bound == "ms_max") & g.feasible].sort_values("value")
            tv = g[(g.bound == "tv_max") & g.feasible].sort_values("value")
            ax[0, 0].plot(ms.value, ms.worst_iae, marker=mk, color=c, label=label)
            ax[0, 1].plot(tv.max_tv, tv.worst_iae, marker=mk, color=c, label=label)
            ax[1, 0].plot(ms.value, ms.max_kick, marker=mk, color=c, label=label)
            ax[1, 1].plot(ms.value, ms.max_tv, marker=mk, color=c, label=label)
        ax[0, 0].set_xlabel("Ms bound (every plant of the set)")
        ax[0, 0].set_ylabel("worst-case IAE (tuner scenario)")
        ax[0, 0].set_title("robustness front (TV bound at the tuner's default)", fontsize=9)
        ax[0, 1].set_xlabel("achieved worst-plant TV of u (the bound at each point: 1.6 ... default)")
        ax[0, 1].set_ylabel("worst-case IAE (tuner scenario)")
        ax[0, 1].set_title("effort front (Ms <= 1.7)", fontsize=9)
        ax[1, 0].set_xlabel("Ms bound")
        ax[1, 0].set_ylabel("kick: max |u| before the output responds")
        ax[1, 0].set_yscale("log")
        ax[1, 1].set_xlabel("Ms bound")
        ax[1, 1].set_ylabel("worst-plant TV of u")
        for a in ax.ravel():
            a.grid(True, alpha=0.3)
        handles, labels = ax[0, 0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
        fig.tight_layout(rect=(0, 0.05, 1, 1))
        fig.savefig(path, dpi=110)
    finally:
        plt.close(fig)


def ranking(fronts: pd.DataFrame, bound: str, value: float) -> pd.DataFrame:
    """The controllers ranked by worst-case IAE at one point of one front (infeasible ones last).

    Parameters
    ----------
    fronts : pandas.DataFrame
        The fronts of every kind (as :func:`fig_fronts`).
    bound : str
        ``"ms_max"`` or ``"tv_max"``: which front.
    value : float
        The bound's value at the point (matched to rounding).

    Returns
    -------
    pandas.DataFrame
        ``rank, controller, worst_iae, max_ms, max_tv, max_kick, max_peak_u`` at that point.
    """
    sel = fronts[(fronts.bound == bound) & np.isclose(fronts.value, value)].copy()
    sel["key"] = np.where(sel.feasible, sel.worst_iae, np.inf)
    sel = sel.sort_values("key", kind="stable")
    sel.insert(0, "rank", np.arange(1, len(sel) + 1))
    return sel[["rank", "controller", "worst_iae", "max_ms", "max_tv", "max_kick", "max_peak_u"]].reset_index(
        drop=True)


def rank_text(fronts: pd.DataFrame, bound: str, value: float, who: str = "M-PADRC") -> str:
    """``"M-PADRC 2nd of 6 (best: X 25.97)"`` at one point of a front.

    Parameters
    ----------
    fronts, bound, value
        As :func:`ranking`.
    who : str
        The controller whose rank is told.
    """
    r = ranking(fronts, bound, value)
    if not len(r):
        return "no point"
    row = r[r.controller == who]
    pos = int(row["rank"].iloc[0]) if len(row) else len(r) + 1
    best = r.iloc[0]
    return f"{who} {_ordinal(pos)} of {len(r)} (best: {best.controller} {best.worst_iae:.4g})"


def _ordinal(n: int) -> str:
    return f"{n}{'th' if 10 <= n % 100 <= 20 else {1: 'st', 2: 'nd', 3: 'rd'}.get(n % 10, 'th')}"


def fig_kicks(runs: dict[str, Any], path: Path, t_end: float = 30.0, steady: float | None = None) -> None:
    """The command of each tuned controller at the start of the setpoint step (nominal plant).

    Parameters
    ----------
    runs : dict of str to SimResult
        Single-loop results of the paper's experiment.
    path : Path
        Output file.
    t_end : float
        Seconds shown.
    steady : float, optional
        The steady command ``1 / K`` drawn dashed for scale.
    """
    plt = pyplot()
    fig, ax = plt.subplots(1, 1, figsize=(8.5, 4.2))
    try:
        for label, res in runs.items():
            c, _ = _style(label)
            t = np.asarray(res.t)
            sel = t <= t_end
            ax.plot(t[sel], np.ravel(res.u)[sel] if np.ndim(res.u) == 1 else np.asarray(res.u)[sel, 0],
                    color=c, lw=1.2, label=label)
        if steady is not None:
            ax.axhline(steady, color="k", ls="--", lw=0.8, label=f"steady command 1/K = {steady:.3g}")
        ax.set_xlabel("time [s] (setpoint step at 0, dead time 8 s)")
        ax.set_ylabel("command u")
        ax.set_title("The setpoint kick of each tuned controller (nominal plant)", fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="upper right", ncol=2)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
    finally:
        plt.close(fig)


def front_points(fronts: pd.DataFrame, bound: str, values: Sequence[float]) -> list[float]:
    """The values of ``values`` that are points of the ``bound`` front (tolerant to rounding)."""
    have = np.unique(fronts.loc[fronts.bound == bound, "value"].to_numpy(float))
    return [float(v) for v in values if np.any(np.isclose(have, v))]
