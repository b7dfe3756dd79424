"""Figures of the analysis results, kept apart from computation: each function draws data it is given."""

from __future__ import annotations

from typing import Any

import numpy as np

from .._plotting import pyplot

__all__ = ["bode_plot", "nyquist_plot", "robustness_heatmap"]




def bode_plot(response: Any, ax: Any = None, *, which: str = "L", labels: Any = None):
    """Magnitude and phase of a :class:`~papercd.analysis.loop.LoopResponse`.

    Parameters
    ----------
    response : LoopResponse
        From :func:`~papercd.analysis.loop.loop_response`.
    ax : pair of matplotlib Axes, optional
        (magnitude, phase) axes; new ones are made if omitted.
    which : {"L", "S", "T", "setpoint", "control"}
        Which response to draw.
    labels : sequence of str, optional
        One legend label per plant.

    Returns
    -------
    (Figure, (Axes, Axes))
    """
    if which not in ("L", "S", "T", "setpoint", "control"):
        raise ValueError(f"which must be one of 'L', 'S', 'T', 'setpoint', 'control', got {which!r}")
    plt = pyplot()
    if ax is None:
        fig, ax = plt.subplots(2, 1, sharex=True, figsize=(6, 5))
    else:
        fig = ax[0].figure
    vals = np.atleast_2d(getattr(response, which))
    w = response.omega
    for i, v in enumerate(vals):
        lab = None if labels is None else labels[i]
        ax[0].loglog(w, np.abs(v), label=lab)
        ax[1].semilogx(w, np.degrees(np.unwrap(np.angle(v))), label=lab)
    ax[0].set_ylabel(f"|{which}|")
    ax[1].set_ylabel("phase [deg]")
    ax[1].set_xlabel("frequency [rad/s]")
    if labels is not None:
        ax[0].legend()
    return fig, ax


def nyquist_plot(response: Any, ax: Any = None, *, labels: Any = None, ms_circle: float | None = None):
    """Nyquist curve of ``L`` from a :class:`~papercd.analysis.loop.LoopResponse` (positive frequencies).

    Parameters
    ----------
    response : LoopResponse
        From :func:`~papercd.analysis.loop.loop_response`.
    ax : matplotlib Axes, optional
        Axes to draw on.
    labels : sequence of str, optional
        One label per plant.
    ms_circle : float, optional
        Draw the circle ``|1 + L| = 1 / ms_circle`` (the Ms bound) around -1.

    Returns
    -------
    (Figure, Axes)
    """
    plt = pyplot()
    if ax is None:
        fig, ax = plt.subplots(figsize=(5, 5))
    else:
        fig = ax.figure
    for i, v in enumerate(np.atleast_2d(response.L)):
        ax.plot(v.real, v.imag, label=None if labels is None else labels[i])
    ax.plot([-1], [0], "r+", markersize=12)
    if ms_circle is not None:
        th = np.linspace(0, 2 * np.pi, 200)
        r = 1.0 / float(ms_circle)
        ax.plot(-1 + r * np.cos(th), r * np.sin(th), "r--", linewidth=0.8, label=f"Ms = {ms_circle:g}")
    ax.set_xlim(-3, 1.5)
    ax.set_ylim(-2.5, 2.0)
    ax.set_aspect("equal")
    ax.set_xlabel("Re L")
    ax.set_ylabel("Im L")
    if labels is not None or ms_circle is not None:
        ax.legend()
    return fig, ax


def robustness_heatmap(rmap: Any, quantity: str = "dm", *, fix: str = "time_constant", at: float = 1.0,
                       ax: Any = None):
    """A 2-D slice of a :class:`~papercd.analysis.robustness.RobustnessMap` as a heat map.

    Parameters
    ----------
    rmap : RobustnessMap
        From :func:`~papercd.analysis.robustness.robustness_map` (or the simulated map).
    quantity : {"dm", "ms", "stable"}
        What to colour. Unstable points are hatched grey for ``"dm"`` and ``"ms"``.
    fix : {"gain", "time_constant", "delay"}
        The axis held fixed; the other two span the picture.
    at : float
        The multiplicative error of the fixed axis (the nearest grid value is used).
    ax : matplotlib Axes, optional
        Axes to draw on.

    Returns
    -------
    (Figure, Axes)
    """
    names = ("gain", "time_constant", "delay")
    if fix not in names:
        raise ValueError(f"fix must be one of {names}, got {fix!r}")
    if quantity not in ("dm", "ms", "stable"):
        raise ValueError(f"quantity must be 'dm', 'ms' or 'stable', got {quantity!r}")
    plt = pyplot()
    axis = names.index(fix)
    grid = getattr(rmap, fix)
    j = int(np.argmin(np.abs(grid - at)))
    data = np.take(getattr(rmap, quantity), j, axis=axis).astype(float)
    stable = np.take(rmap.stable, j, axis=axis)
    rest = [n for n in names if n != fix]
    if ax is None:
        fig, ax = plt.subplots(figsize=(5, 4))
    else:
        fig = ax.figure
    shown = np.where(stable, data, np.nan) if quantity != "stable" else data
    xs, ys = getattr(rmap, rest[1]), getattr(rmap, rest[0])
    im = ax.pcolormesh(xs, ys, shown, shading="nearest")
    if quantity != "stable" and not stable.all():
        ax.pcolormesh(xs, ys, np.where(stable, np.nan, 0.0), shading="nearest", cmap="Greys", vmin=-1, vmax=1,
                      hatch="//", alpha=0.6)
    fig.colorbar(im, ax=ax, label=quantity)
    ax.set_xlabel(f"{rest[1]} factor")
    ax.set_ylabel(f"{rest[0]} factor")
    ax.set_title(f"{quantity} at {fix} x {grid[j]:g}")
    return fig, ax
