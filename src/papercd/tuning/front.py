"""Pareto fronts of the robust tuning problem: the best worst-case IAE as one bound is varied.

A comparison of controllers at one point (one Ms bound, one effort bound)
ranks them at that point only; for a process with a dead time the fair
comparison is the trade-off curve (Grimholt and Skogestad, "Optimal PI and
PID control of first-order plus delay processes and evaluation of the
original and improved SIMC rules", J. Process Control 2018): the best
achievable worst-case IAE against the robustness bound (``ms_max``) and
against the actuator effort allowed (``tv_max``, ``u_peak_max``,
``kick_max``).

:func:`tune_front` computes one such front for one kind with the same
:func:`papercd.tune` at every point. One point (the *anchor*) is tuned in
full; the others follow by continuation: each is tuned from the optimum of
its neighbour (and the anchor's restart optima, so that a front can change
mode), with the global search reduced to those start points and the full
local polish. Towards looser bounds the start is feasible, so the front
cannot get worse there; towards stricter ones the polish first restores
feasibility (:meth:`papercd.tuning.robust._Search.slp`). A point that came
out worse than its stricter neighbour (whose parameters are feasible for the
looser bound too) is polished again from that neighbour, so a front is
monotone (a looser bound never costs IAE); the repairs are counted in
``TuneFront.repaired``, evidence of how often a single continuation stopped
short.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from ..plant.fopdt import FOPDT
from .robust import TuneResult, tune

__all__ = ["tune_front", "TuneFront", "FRONT_BOUNDS"]

#: the bounds a front can vary (keyword arguments of :func:`papercd.tune`)
FRONT_BOUNDS = ("ms_max", "tv_max", "u_peak_max", "kick_max")


@dataclass
class TuneFront:
    """One kind's front: the tuned result at every value of one bound.

    Attributes
    ----------
    kind : str
        Controller kind.
    bound : str
        The bound varied (one of :data:`FRONT_BOUNDS`).
    values : numpy.ndarray
        Its values, increasing (looser to the right).
    results : list of TuneResult
        The tuned result at each value.
    anchor : int
        Index of the point tuned in full (the others by continuation).
    repaired : list of int
        Indices of the points polished again from their stricter neighbour.
    settings : dict
        The other arguments of :func:`papercd.tune` used at every point.
    """

    kind: str
    bound: str
    values: np.ndarray
    results: list
    anchor: int
    settings: dict = field(default_factory=dict)
    repaired: list = field(default_factory=list)

    def table(self):
        """One row per point: the bound, the worst IAE and the achieved figures (max over plants).

        Returns
        -------
        pandas.DataFrame
            Columns ``kind, bound, value, feasible, worst_iae, max_ms, max_tv, max_peak_u, max_kick,
            evaluations, anchor`` and ``param_<name>`` for each parameter.
        """
        import pandas as pd

        rows = []
        for i, (v, r) in enumerate(zip(self.values, self.results)):
            rep = r.report
            row = dict(kind=self.kind, bound=self.bound, value=float(v), feasible=bool(r.feasible),
                       worst_iae=float(rep.worst_iae) if r.feasible else np.nan, max_ms=float(np.max(rep.ms)),
                       max_tv=float(np.max(rep.tv)), max_peak_u=float(np.max(rep.peak_u)),
                       max_kick=float(np.max(rep.kick)), evaluations=int(rep.evaluations), anchor=i == self.anchor)
            row.update({f"param_{k}": float(p) for k, p in r.params.items() if isinstance(p, (int, float))})
            rows.append(row)
        return pd.DataFrame(rows)

    def monotone(self, rtol: float = 0.0) -> bool:
        """Whether a looser bound never gives a worse IAE (up to ``rtol`` relative) among feasible points."""
        j = np.array([r.report.worst_iae if r.feasible else np.inf for r in self.results])
        ok = np.isfinite(j)
        jj = j[ok]
        return bool(np.all(jj[1:] <= jj[:-1] * (1.0 + rtol)))


def tune_front(kind: str, plant: FOPDT, bound: str, values: Sequence[float], *, anchor: TuneResult | None = None,
               anchor_value: float | None = None, seed: int = 0, continuation: dict | None = None,
               **tune_kw: Any) -> TuneFront:
    """Tune ``kind`` at every value of one bound: a Pareto front of worst-case IAE against that bound.

    Parameters
    ----------
    kind : str
        Controller kind (as :func:`papercd.tune`).
    plant : FOPDT
        Nominal process.
    bound : str
        ``"ms_max"``, ``"tv_max"``, ``"u_peak_max"`` or ``"kick_max"``.
    values : sequence of float
        The bound's values (positive; ``ms_max`` values ``> 1``); sorted increasing.
    anchor : TuneResult, optional
        A result already tuned at one of the values (``anchor_value``, default
        the anchor's own setting of ``bound``) with the same other settings:
        the continuation starts from it instead of a new full tune.
    anchor_value : float, optional
        The value tuned in full when no anchor is given (default: the middle one).
    seed : int
        Seed of every tune.
    continuation : dict, optional
        :func:`papercd.tune` arguments for the continued points (default
        ``restarts=1, generations=0``: the start points, then the full polish).
    **tune_kw
        Every other argument of :func:`papercd.tune`, the same at every point.

    Returns
    -------
    TuneFront

    Raises
    ------
    ValueError
        An unknown bound, fewer than one value, or an anchor value not among the values.

    Examples
    --------
    >>> import papercd as pc
    >>> from papercd.tuning import tune_front
    >>> f = tune_front("pi", pc.FOPDT(1.14, 2.43, 8.0), "ms_max", [1.4, 1.6], budget=60)
    >>> f.monotone(rtol=0.01)
    True
    """
    if bound not in FRONT_BOUNDS:
        raise ValueError(f"bound must be one of {', '.join(FRONT_BOUNDS)}, got {bound!r}")
    if bound in tune_kw:
        raise ValueError(f"{bound} is the bound the front varies; give its values in values=, not {bound}=")
    try:
        vals = np.sort(np.asarray(values, dtype=float).reshape(-1))
    except (TypeError, ValueError):
        raise ValueError(f"values must be numbers, got {values!r}") from None
    if vals.size < 1 or not np.all(np.isfinite(vals) | (vals == np.inf)) or np.any(vals <= 0):
        raise ValueError(f"values must be one or more positive numbers (inf: no bound), got {values!r}")
    cont = {"restarts": 1, "generations": 0, **(continuation or {})}
    results: list[TuneResult | None] = [None] * vals.size
    if anchor is not None:
        av = anchor.settings.get(bound) if anchor_value is None else anchor_value
        hit = np.flatnonzero(np.isclose(vals, float(av)))
        if not hit.size:
            raise ValueError(f"the anchor's {bound}={av!r} is not among the values {vals.tolist()}")
        ia = int(hit[0])
        results[ia] = anchor
    else:
        av = vals[vals.size // 2] if anchor_value is None else float(anchor_value)
        hit = np.flatnonzero(np.isclose(vals, av))
        if not hit.size:
            raise ValueError(f"anchor_value={anchor_value!r} is not among the values {vals.tolist()}")
        ia = int(hit[0])
        results[ia] = tune(kind, plant, seed=seed, **{bound: float(vals[ia])}, **tune_kw)
    base = results[ia]
    assert base is not None
    extra = _restart_points(base)
    for direction in (range(ia + 1, vals.size), range(ia - 1, -1, -1)):
        prev = base
        for i in direction:
            starts = [_searched(prev)] + extra if prev.feasible else extra
            kw = {**tune_kw, **cont}
            res = tune(kind, plant, seed=seed, **{bound: float(vals[i])}, start=starts or None, **kw)
            results[i] = res
            if res.feasible:
                prev = res
    # a point feasible at a stricter bound is feasible at every looser one: where a looser point came out
    # worse than its stricter neighbour (a continuation that stopped in another local optimum), polish it
    # again from that neighbour (and its own optimum), so the front is monotone by construction
    repaired: list[int] = []
    for i in range(1, vals.size):
        prev, cur = results[i - 1], results[i]
        if prev is not None and cur is not None and prev.feasible and (
                not cur.feasible or prev.report.worst_iae < cur.report.worst_iae):
            starts = [_searched(prev)] + ([_searched(cur)] if cur.feasible else [])
            results[i] = tune(kind, plant, seed=seed, **{bound: float(vals[i])}, start=starts,
                              **{**tune_kw, **cont})
            repaired.append(i)
    settings = {k: v for k, v in tune_kw.items()}
    return TuneFront(kind=kind, bound=bound, values=vals, results=list(results), anchor=ia, settings=settings,
                     repaired=repaired)


def _searched(res: TuneResult) -> dict[str, float]:
    """The numeric parameters of a result (a start point for :func:`papercd.tune`)."""
    return {k: float(v) for k, v in res.params.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}


def _restart_points(res: TuneResult) -> list[dict[str, float]]:
    """The anchor's restart optima as parameter sets (other modes a front may switch to)."""
    conv = res.convergence
    pts = getattr(conv, "restart_params", None) if conv is not None else None
    return [dict(p) for p in (pts or [])]
