"""Figures of ``papercd cd``'s performance assessment and two-dimensional analysis (files belong to the app).

* :func:`plot_spatial_analysis` -- the gain per spatial frequency of the
  model with the band the uncertainty set spans, and the closed loop's
  sensitivity against spatial frequency: steady state and peak over time,
  nominal and the worst over the uncertainty set;
* :func:`plot_best_achievable` -- CD 2-sigma per scan of the open and the
  closed loop against the best achievable (and the CD-MPC's predicted steady
  state), and the window's values side by side.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._plotting import pyplot

__all__ = ["plot_spatial_analysis", "plot_best_achievable"]


def plot_spatial_analysis(sa: Any, *, title: str = ""):
    """Gain and closed-loop sensitivity against spatial frequency, with the uncertainty band.

    Parameters
    ----------
    sa : papercd.analysis.cd_spatial.SpatialAnalysis
        The analysis.
    title : str
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = pyplot()
    fig, (ax_g, ax_s) = plt.subplots(2, 1, figsize=(8.5, 6.6), sharex=True, constrained_layout=True)
    f = sa.nu_per_m
    ax_g.fill_between(f, sa.gain_band[:, 0], sa.gain_band[:, 1], color="C0", alpha=0.25,
                      label="uncertainty set (gain {gain:.0%}, width {width:.0%}, shift {shift:g} zones)".format(
                          **sa.uncertainty.to_dict()))
    ax_g.plot(f, sa.gain, color="C0", label="model |g(nu)|")
    ax_g.set_ylabel("gain per spatial frequency")
    ax_g.set_yscale("log")
    ax_g.grid(alpha=0.3, which="both")
    peak = sa.S.max(axis=1)
    worst = sa.S_worst.max(axis=1)
    ax_s.fill_between(f, peak, worst, color="C3", alpha=0.2, label="peak |S| over the uncertainty set")
    ax_s.plot(f, peak, color="C3", label="peak over time |S|, nominal")
    ax_s.plot(f, sa.steady_state_sensitivity, color="C2", label="steady state |S(1)|, nominal")
    ax_s.plot(f, sa.T.max(axis=1), color="C1", ls=":", label="peak |T|, nominal")
    ax_s.axhline(1.0 / np.sqrt(2.0), color="k", lw=0.6, ls="--")
    if sa.spatial_bandwidth > 0:
        ax_s.axvline(sa.spatial_bandwidth / (sa.spacing_mm / 1000.0), color="C2", lw=0.8, ls="--",
                     label="closed-loop spatial bandwidth")
    for ax in (ax_g, ax_s):
        ax.axvline(sa.band_edge_per_m, color="k", lw=0.8, label="1 / (2 actuator spacings)" if ax is ax_g else None)
    ax_s.set_yscale("log")
    ax_s.set_xlabel("spatial frequency (cycles/m)")
    ax_s.set_ylabel("closed-loop sensitivity")
    ax_s.grid(alpha=0.3, which="both")
    ax_g.legend(fontsize=8, loc="lower left")
    ax_s.legend(fontsize=8, loc="lower right")
    margin = "inf" if not np.isfinite(sa.rs_margin) else f"{sa.rs_margin:.2f}"
    ax_s.set_title(f"robust stability margin {margin}, peak |S| nominal {sa.ms_nominal:.2f}, worst "
                   f"{sa.ms_worst:.2f}, every process of the set stable: {sa.stable_all}", fontsize=9)
    if title:
        fig.suptitle(title)
    return fig


def plot_best_achievable(open_loop: Any, closed_loop: Any, best: Any, window_start: int, *,
                         predicted: float | None = None, basis_weight: float | None = None):
    """CD 2-sigma per scan against the best achievable, and the window's values side by side.

    Parameters
    ----------
    open_loop, closed_loop : CDResult
        The runs.
    best : papercd.analysis.cd_performance.BestAchievable
        Best achievable over the window's scans.
    window_start : int
        First scan of the window.
    predicted : float, optional
        A predicted 2-sigma of the closed loop (the CD-MPC's fast prediction).
    basis_weight : float, optional
        Grade, for a second axis in percent.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from ..sim.cd_sim import _pooled_two_sigma

    plt = pyplot()
    fig, (ax_t, ax_b) = plt.subplots(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [2.2, 1]},
                                     constrained_layout=True)
    t = closed_loop.t / 60.0
    ax_t.plot(t, open_loop.two_sigma(), color="0.5", label="open loop")
    ax_t.plot(t, closed_loop.two_sigma(), color="C0", label="closed loop")
    causal = best.per_profile if best.per_profile_causal is None else best.per_profile_causal
    ax_t.plot(t[window_start:], causal, color="C2", ls="--", label="best achievable (causal loop)")
    ax_t.plot(t[window_start:], best.per_profile, color="C1", ls=":", label="static oracle")
    if predicted is not None:
        ax_t.axhline(predicted, color="C3", ls=":", label="predicted")
    ax_t.axvspan(t[window_start], t[-1], color="0.9", zorder=0, label="metrics window")
    ax_t.set_xlabel("time (min)")
    ax_t.set_ylabel("CD 2-sigma (g/m$^2$)")
    ax_t.set_ylim(bottom=0)
    ax_t.grid(alpha=0.3)
    ax_t.legend(fontsize=8)
    labels = ["before", "after", "best\nachievable", "static\noracle"]
    vals = [_pooled_two_sigma(open_loop.profile[window_start:]), _pooled_two_sigma(closed_loop.profile[window_start:]),
            best.two_sigma, best.two_sigma_static]
    colors = ["0.5", "C0", "C2", "C1"]
    if predicted is not None:
        labels.append("predicted")
        vals.append(predicted)
        colors.append("C3")
    ax_b.bar(labels, vals, color=colors)
    for i, v in enumerate(vals):
        ax_b.text(i, v, f"{v:.3g}", ha="center", va="bottom", fontsize=8)
    ax_b.set_ylabel("CD 2-sigma over the window (g/m$^2$)")
    ratio = vals[1] / vals[2] if vals[2] > 0 else float("inf")
    ratio_s = vals[1] / vals[3] if vals[3] > 0 else float("inf")
    ax_b.set_title(f"achieved / best achievable = {ratio:.2f}\n(/ static oracle = {ratio_s:.2f})", fontsize=9)
    ax_b.tick_params(axis="x", labelsize=8)
    if basis_weight:
        sec = ax_b.secondary_yaxis("right", functions=(lambda v: 100 * v / basis_weight,
                                                       lambda p: p * basis_weight / 100))
        sec.set_ylabel("% of the grade")
    return fig
