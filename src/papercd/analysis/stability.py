"""Closed-loop stability with exact dead times, by the argument principle.

The loop is a FOPDT process ``G(s) = K/(T s + 1) e^{-l s}`` and a controller
given by its :class:`~papercd.control.base.LinearForm`: a delay-free system
``P`` (inputs ``r, y, w``; outputs ``u, z``) whose delay ports close through
exact dead times ``w_i = e^{-tau_i s} z_i``. With ``A_P`` the state matrix of
``P``, the closed loop's characteristic (quasi-polynomial) function factors as

    chi(s) = det(sI - A_P) (T s + 1) F_P(s) (1 + L(s)),
    F_P(s) = det(I - P_zw(s) diag(e^{-tau s})),  L = -C_y G,

(the determinant identity of a linear fractional transformation, applied
once for the controller's internal delays and once for the plant's). The
closed-loop roots are the zeros of ``chi``. Along the contour
``s = -eps + j w`` (``eps`` = :data:`~papercd.analysis._core.EPS_SHIFT`, so
integrators at ``s = 0`` lie to its right and need no indentation), closed
by a large right half-circle on which ``F_P (1 + L) -> 1`` (``L`` strictly
proper, internal delay loop of retarded type), the number of roots with
``Re s > -eps`` is

    Z = n(eig A_P right of the contour) - Delta arg[F_P (1 + L)] / pi,

with ``Delta arg`` the unwrapped change of the argument for ``w`` from 0 to
the end of the grid (the half ``w < 0`` is the mirror image, and ``F`` is
real at ``w = 0``). The plant's lag pole is stable (``T > 0``). This handles
integrators and controllers whose internal delay closes through the ESO
(Smith-type): their own unstable internal roots are counted by ``F_P``.

Discrete forms (``discrete=True``) use the same formula on the circle
``z = e^{(-eps + j w) ts}``, ``0 <= w <= pi / ts``, with the process replaced
by its exact zero-order-hold pulse transfer function (what the engine
simulates at ``dt = ts``): the delays are whole samples and the count
``Z`` is of roots outside the circle.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..control.base import Controller
from ._core import EPS_SHIFT, ControllerEval, PlantSet, as_plantset, frequency_grid, plant_response, winding

__all__ = ["Stability", "stability", "closed_loop_stable"]


@dataclass
class Stability:
    """Result of :func:`stability` (arrays of shape ``(B,)`` for a batch of plants, scalars for one).

    Attributes
    ----------
    stable : bool or numpy.ndarray
        No closed-loop root with ``Re s > -eps`` (outside the circle for a
        discrete form), and the count was resolved.
    n_unstable : int or numpy.ndarray
        Number of closed-loop roots right of the contour.
    resolved : bool or numpy.ndarray
        False when the Nyquist curve passes (numerically) through the origin:
        a root on the stability boundary. Such a loop is reported unstable.
    controller_unstable_poles : int
        Eigenvalues of the controller's delay-free ``P`` right of the contour
        (e.g. 1 for an integrator).
    """

    stable: Any
    n_unstable: Any
    resolved: Any
    controller_unstable_poles: int


def _count(ctrl: ControllerEval, plants: PlantSet, grid: np.ndarray | None = None, eps: float = EPS_SHIFT):
    """Closed-loop roots right of the contour per plant: ``(n, resolved, refined grid)``."""
    if grid is None:
        grid = frequency_grid(ctrl, plants, eps=eps)

    def fun(w: np.ndarray) -> np.ndarray:
        s = -eps + 1j * w
        _, cy, fp = ctrl.response(s)
        return fp[None, :] * (1.0 - cy[None, :] * plant_response(plants, s, ctrl.ts))

    dphi, resolved, w, _ = winding(fun, grid)
    z = ctrl.n_unstable_poles(eps) - dphi / np.pi
    zr = np.round(z)
    resolved = resolved & (np.abs(z - zr) < 0.25)
    return zr.astype(int), resolved, w


def stability(plant: Any, controller: Controller, index: int = 0, *, discrete: bool = False,
              eps: float = EPS_SHIFT) -> Stability:
    """Decide closed-loop stability with the exact dead times.

    Parameters
    ----------
    plant : FOPDT
        The process; a batch of plants gives one answer per plant.
    controller : Controller
        Any papercd controller (its ``linear_form(index)`` is used).
    index : int
        Which element of a batched controller.
    discrete : bool
        Analyse the sampled loop the engine runs (discrete controller, ZOH
        process) instead of the continuous equivalent.
    eps : float
        Contour shift in rad/s (roots with ``Re s > -eps`` count as unstable).

    Returns
    -------
    Stability

    Examples
    --------
    >>> import papercd as pc
    >>> from papercd.analysis import stability
    >>> plant = pc.FOPDT(1.14, 2.43, 8.0)
    >>> bool(stability(plant, pc.PI(0.133, 0.0547, ts=0.01)).stable)
    True
    >>> bool(stability(plant, pc.PI(2.0, 0.8, ts=0.01)).stable)
    False
    """
    if not (np.isfinite(eps) and eps > 0):
        raise ValueError(f"eps must be a finite value in (0, inf), got {eps!r}")
    ps = as_plantset(plant)
    ctrl = ControllerEval.of(controller, index, discrete)
    n, resolved, _ = _count(ctrl, ps, eps=eps)
    stable = (n == 0) & resolved
    if ps.size == 1:
        return Stability(bool(stable[0]), int(n[0]), bool(resolved[0]), ctrl.n_unstable_poles(eps))
    return Stability(stable, n, resolved, ctrl.n_unstable_poles(eps))


def closed_loop_stable(plant: Any, controller: Controller, index: int = 0, *, discrete: bool = False) -> Any:
    """Whether the closed loop is stable, per plant (see :func:`stability`).

    Parameters
    ----------
    plant : FOPDT
        The process or a batch of processes.
    controller : Controller
        Any papercd controller.
    index : int
        Which element of a batched controller.
    discrete : bool
        Analyse the sampled loop instead of the continuous equivalent.

    Returns
    -------
    bool or numpy.ndarray
        A bool for one plant, a ``(B,)`` bool array for a batch.
    """
    return stability(plant, controller, index, discrete=discrete).stable
