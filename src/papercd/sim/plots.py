"""Figures of simulation results, kept apart from computation (:meth:`papercd.SimResult.plot` draws here)."""

from __future__ import annotations

from typing import Any

from .._plotting import pyplot

__all__ = ["plot_response", "plot_observer"]


def plot_response(result: Any, ax: Any = None, label: str | None = None, show_setpoint: bool = True):
    """Output (top) and command (bottom) against time, one line per loop.

    Parameters
    ----------
    result : SimResult
        A simulation result.
    ax : pair of matplotlib Axes, optional
        Axes to draw on; new ones are made if omitted.
    label : str, optional
        Legend label.
    show_setpoint : bool
        Draw the setpoint dashed.

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = pyplot()
    if ax is None:
        fig, ax = plt.subplots(2, 1, sharex=True, figsize=(8, 5.5))
    else:
        fig = ax[0].figure
    y = result.y if result.y.ndim == 2 else result.y[:, None]
    u = result.u if result.u.ndim == 2 else result.u[:, None]
    ax[0].plot(result.t, y, label=label, lw=1.2)
    if show_setpoint:
        r = result.r if result.r.ndim == 1 else result.r[:, 0]
        ax[0].plot(result.t, r, "k--", lw=0.8, label="setpoint")
    ax[1].plot(result.t, u, lw=1.0, label=label)
    ax[0].set_ylabel("basis weight deviation y")
    ax[1].set_ylabel("command u")
    ax[1].set_xlabel("time [s]")
    for a in ax:
        a.grid(True, alpha=0.3)
    return fig


def plot_observer(result: Any, ax: Any = None, loop: int = 0):
    """The ESO's estimates against the truth: ``z1`` against the output, the disturbance estimate against the true one.

    Panels: (1) the output ``y``, the ESO's measurement ``y_fb`` where it
    differs from ``y`` (a predictor's signal) and the estimate ``z1``;
    (2, order 2 only) the rate estimate ``z2`` against the rate of ``y_fb``
    over each sample; (last) the total-disturbance estimate against the true
    total disturbance (:attr:`SimResult.total_disturbance`).

    Parameters
    ----------
    result : SimResult
        A run of ``simulate(..., observer=True)``.
    ax : sequence of matplotlib Axes, optional
        One per panel (2, or 3 for an order-2 ESO); new ones are made if omitted.
    loop : int
        Which loop of a batch.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import numpy as np

    from .observer import total_disturbance

    rec = result._observer()
    b = rec.values.shape[1]
    if not isinstance(loop, (int, np.integer)) or isinstance(loop, bool) or not 0 <= loop < b:
        raise ValueError(f"loop must be an integer in [0, {b - 1}], got {loop!r}")
    n = rec.order
    plt = pyplot()
    panels = 3 if n == 2 else 2
    if ax is None:
        fig, ax = plt.subplots(panels, 1, sharex=True, figsize=(8, 2.6 * panels + 0.6))
    else:
        if len(ax) != panels:
            raise ValueError(f"ax must hold {panels} axes for an order-{n} ESO, got {len(ax)}")
        fig = ax[0].figure
    t = result.t
    v = rec.values[:, loop]
    y = result._2d("y")[:, loop]
    ax[0].plot(t, y, lw=1.2, label="output y")
    yfb = v[:, n + 1]
    if not np.allclose(np.nan_to_num(yfb), np.nan_to_num(y), rtol=0, atol=0) and np.any(np.isfinite(yfb)):
        ax[0].plot(t, yfb, lw=1.0, label="ESO measurement y_fb")
    ax[0].plot(t, v[:, 0], "--", lw=1.0, label="estimate z1")
    ax[0].set_ylabel("output")
    if n == 2:
        s = rec.samples
        rate = np.full(t.size, np.nan)
        if s.size > 1:
            d = (yfb[s[1:]] - yfb[s[:-1]]) / rec.ts
            idx = np.searchsorted(s, np.arange(t.size), side="right") - 1
            ok = (idx >= 0) & (idx < d.size)
            rate[ok] = d[idx[ok]]
        ax[1].plot(t, rate, lw=1.2, label="rate of y_fb over each sample")
        ax[1].plot(t, v[:, 1], "--", lw=1.0, label="estimate z2")
        ax[1].set_ylabel("rate")
    f = total_disturbance(rec)[:, loop]
    ax[-1].plot(t, f, lw=1.2, label="true total disturbance f")
    ax[-1].plot(t, v[:, n], "--", lw=1.0, label=f"estimate z{n + 1}")
    ax[-1].set_ylabel("total disturbance")
    ax[-1].set_xlabel("time [s]")
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(loc="best", fontsize=8)
    return fig
