"""Figures of identification results (computation stays in the result objects; this module only draws)."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["plot_identification", "plot_delay_profile", "plot_cd_bumps", "plot_cd_mapping"]


def plot_identification(result: Any, fig: Any = None):
    """Data and model, residuals, residual autocorrelation and input cross-correlation of an ``IdentResult``.

    Parameters
    ----------
    result : IdentResult
        A single-loop identification.
    fig : matplotlib.figure.Figure, optional
        Figure to draw into (a new one by default).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from .._plotting import pyplot

    plt = pyplot()

    fig = fig or plt.figure(figsize=(10, 8))
    gs = fig.add_gridspec(3, 2, height_ratios=[2.2, 1.2, 1.2])
    ax = fig.add_subplot(gs[0, :])
    t = result.t
    ax.plot(t, result.y, ".", ms=2.5, color="0.55", label="measured y")
    ax.plot(t, result.y_model, "-", lw=1.6, color="C0", label=f"{result.kind.upper()} model ({result.fit_percent:.1f} % fit)")
    ax.set_ylabel("y")
    ax2 = ax.twinx()
    ax2.step(t, result.u, where="post", color="C3", lw=1.0, alpha=0.7, label="u")
    ax2.set_ylabel("u", color="C3")
    p = result.params
    title = ", ".join(f"{k} = {p[k]:.4g}" for k in result.param_names if k not in ("offset", "drift"))
    ax.set_title(title, fontsize=10)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="best", fontsize=8)
    axr = fig.add_subplot(gs[1, :], sharex=ax)
    axr.plot(t, result.residuals, ".", ms=2, color="C2")
    axr.axhline(0.0, color="k", lw=0.6)
    axr.set_ylabel("residual")
    axr.set_xlabel("time (s, from the first sample)")
    for col, test, name in ((0, result.whiteness, "residual autocorrelation"),
                            (1, result.cross_correlation, "residual-input cross-correlation")):
        a = fig.add_subplot(gs[2, col])
        a.vlines(test.lags, 0.0, test.values, color="C0")
        a.axhspan(-test.bound, test.bound, color="0.85", zorder=0)
        a.set_title(f"{name}: {'pass' if test.passed else 'FAIL'} (p = {test.p_value:.2g})", fontsize=9)
        a.set_xlabel("lag (samples)")
    fig.tight_layout()
    return fig


def plot_delay_profile(result: Any, fig: Any = None, n: int = 25):
    """The residual sum of squares profiled over the delay, with the 95 % threshold and intervals.

    Parameters
    ----------
    result : IdentResult
        A single-loop identification (with its fitted problem).
    fig : matplotlib.figure.Figure, optional
        Figure to draw into.
    n : int
        Number of profile points.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from .._plotting import pyplot

    plt = pyplot()

    fig = fig or plt.figure(figsize=(6, 4))
    ax = fig.add_subplot(1, 1, 1)
    d, rss, thr = result.delay_profile(n)
    ax.plot(d, rss, "o-", ms=3, label="profile RSS")
    ax.axhline(thr, color="C3", ls="--", lw=1, label="95 % threshold (F-test)")
    lo, hi = result.ci["delay"]
    ax.axvspan(lo, hi, color="C1", alpha=0.2, label="95 % covariance interval")
    ax.axvline(result.delay, color="k", lw=0.8)
    ax.set_xlabel("delay (s)")
    ax.set_ylabel("residual sum of squares")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def plot_cd_bumps(result: Any, fig: Any = None):
    """Each bumped zone's settled response: the measured change (MD and static profile removed) and the fit.

    Parameters
    ----------
    result : CDIdentResult
        A CD identification.
    fig : matplotlib.figure.Figure, optional
        Figure to draw into.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from .._plotting import pyplot

    plt = pyplot()

    zones = result.zones
    n = zones.size
    cols = min(n, 5)
    rows = int(np.ceil(n / cols))
    fig = fig or plt.figure(figsize=(2.6 * cols, 2.3 * rows + 0.4))
    y, f = result.data[0], result.model[0]
    k = y.shape[0]
    late = slice(k - max(1, k // 3), k)  # the last third of the scans: settled
    meas, fit = y[late].mean(axis=0), f[late].mean(axis=0)
    x = np.arange(y.shape[1]) + 0.5
    half = 4.0 * result.params["width_bins"]
    for p, (z, c) in enumerate(zip(zones, result.centres)):
        ax = fig.add_subplot(rows, cols, p + 1)
        sel = np.abs(x - c) <= half
        ax.plot(x[sel], meas[sel], ".", ms=2.5, color="0.5", label="measured")
        ax.plot(x[sel], fit[sel], "-", color="C0", label="model")
        ax.axvline(c, color="C3", lw=0.8)
        ax.set_title(f"zone {int(z)}: centre {c:.2f} bins", fontsize=8)
        ax.tick_params(labelsize=7)
        if p == 0:
            ax.legend(fontsize=7)
    fig.suptitle(f"settled bump responses (last {late.stop - late.start} scans); K = {result.params['gain']:.4g}, "
                 f"w = {result.params['width']:.3g} spacings, a = {result.params['attenuation']:.3g}, "
                 f"d = {result.params['divergence']:.3g}", fontsize=9)
    fig.tight_layout()
    return fig


def plot_cd_mapping(result: Any, fig: Any = None):
    """The mapping across the sheet: bumped zones' centres (95 % intervals), the fitted map and the nominal one.

    Parameters
    ----------
    result : CDIdentResult
        A CD identification.
    fig : matplotlib.figure.Figure, optional
        Figure to draw into.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from .._plotting import pyplot

    plt = pyplot()

    fig = fig or plt.figure(figsize=(9, 6))
    ax = fig.add_subplot(2, 1, 1)
    b = np.asarray(result.mapping["boundaries"])
    centres = 0.5 * (b[:-1] + b[1:])
    zones = np.arange(result.n_zones)
    ax.plot(zones, centres, "-", color="C0", label="identified map")
    lo, hi = result.centres_ci[:, 0], result.centres_ci[:, 1]
    ax.errorbar(result.zones, result.centres, yerr=[result.centres - lo, hi - result.centres], fmt="o", ms=3,
                color="C3", label="bumped zones (95 %)")
    ax.set_ylabel("centre (bins)")
    ax.legend(fontsize=8)
    ax2 = fig.add_subplot(2, 1, 2, sharex=ax)
    ax2.plot(zones, np.diff(b), "-", color="C0", label="identified zone width")
    if result.nominal_centres is not None:
        ax2.plot(result.zones, result.alignment, "s", ms=4, color="C2", label="alignment: fitted - nominal centre")
    ax2.axhline(0.0, color="k", lw=0.5)
    ax2.set_xlabel("zone")
    ax2.set_ylabel("bins")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    return fig
