"""Figures, kept apart from computation: each function takes results and draws them."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from .._plotting import pyplot

__all__ = ["plot_comparison"]


def plot_comparison(results: dict[str, Any], title: str = "", ylim: Sequence[float] | None = None,
                    ulim: Sequence[float] | None = None, events: dict[float, str] | None = None):
    """Several controllers' responses on one figure, in the style of the paper's figs. 6-8.

    A diverging run is drawn dashed up to where it leaves the axes and stopped
    there (marked "(unstable)" in the legend), so the bounded runs keep the
    axes; the command axis is scaled to the bounded runs. ``events`` are marked
    as vertical lines (e.g. the load step). The legend sits beside the axes, not
    on the data.

    Parameters
    ----------
    results : dict of str to SimResult
        Label -> single-loop result.
    title : str
        Figure title.
    ylim, ulim : pair of float, optional
        Axis limits of the output and the command (default: -0.5..2 and the
        range of the bounded runs).
    events : dict of float to str, optional
        Times to mark, with their labels.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from ..sim.metrics import is_unstable

    plt = pyplot()
    fig, ax = plt.subplots(2, 1, sharex=True, figsize=(10, 6))
    first = next(iter(results.values()))
    # Every k-th sample: a few thousand points per line look the same and draw several times faster.
    k = max(1, first.t.size // 4000)
    ax[0].plot(first.t[::k], (first.r if first.r.ndim == 1 else first.r[:, 0])[::k], "k--", lw=0.8,
               label="setpoint")

    def bad_run(res: Any) -> bool:
        y, u = np.asarray(res.y, float), np.asarray(res.u, float)
        return bool(np.any(is_unstable(np.atleast_2d(y.T).T, np.atleast_2d(u.T).T, np.atleast_2d(res.r.T).T)))

    ylim = tuple(ylim or (-0.5, 2.0))
    if ulim is None:
        ok = [np.asarray(r.u, float) for r in results.values() if not bad_run(r)]
        if ok:
            lo, hi = min(float(np.min(u)) for u in ok), max(float(np.max(u)) for u in ok)
            pad = 0.15 * max(hi - lo, 1e-3)
            ulim = (lo - pad, hi + pad)
        else:
            ulim = (-5.0, 5.0)
    for i, (name, res) in enumerate(results.items()):
        y, u = np.asarray(res.y, float).reshape(-1), np.asarray(res.u, float).reshape(-1)
        bad = bad_run(res)
        style = dict(lw=1.2, color=f"C{i}")
        if bad:
            # stop a diverging trace where it first leaves the axes: beyond, it only hides the others
            for arr, lim in ((y, ylim), (u, ulim)):
                span = lim[1] - lim[0]
                out = np.flatnonzero((arr < lim[0] - 0.05 * span) | (arr > lim[1] + 0.05 * span) | ~np.isfinite(arr))
                if out.size:
                    arr[out[0] + 1:] = np.nan
            style.update(ls="--", lw=0.9, alpha=0.8)
        lab = f"{name} (unstable)" if bad else name
        ax[0].plot(res.t[::k], y[::k], label=lab, **style)
        ax[1].plot(res.t[::k], u[::k], **style)
    ax[0].set_ylim(*ylim)
    ax[1].set_ylim(*ulim)
    for t_ev, text in (events or {}).items():
        for a in ax:
            a.axvline(t_ev, color="0.4", ls=":", lw=1.0)
        ax[0].annotate(text, xy=(t_ev, ylim[1]), xytext=(4, -12), textcoords="offset points", fontsize=8,
                       color="0.3")
    ax[0].set_ylabel("basis weight deviation y")
    ax[1].set_ylabel("command u")
    ax[1].set_xlabel("time [s]")
    ax[0].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    if title:
        ax[0].set_title(title, fontsize=10)
    for a in ax:
        a.grid(True, alpha=0.3)
    fig.tight_layout()
    return fig
