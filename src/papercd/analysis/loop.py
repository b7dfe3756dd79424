"""Frequency responses of the loop with exact dead times, and Pade closed loops for poles.

:func:`loop` and :func:`setpoint_path` evaluate the loop of a FOPDT process
and a papercd controller on a frequency grid, with the process dead time and
the controller's internal dead times exact (python-control has no exact
delay; its ``FrequencyResponseData`` is used as the container).
:func:`pade_loop` and :func:`pade_controller` replace every dead time by a
Pade approximation, for the one job a rational model is needed for: poles.
They check that the order suffices against the exact response.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..control.base import Controller, LinearForm
from ._core import ControllerEval, as_plantset, frequency_grid, plant_response

__all__ = ["LoopResponse", "loop_response", "loop", "setpoint_path", "pade_controller", "pade_loop",
           "pade_delay", "PadeAccuracyWarning"]


class PadeAccuracyWarning(UserWarning):
    """The Pade order is too low for the exact loop over its bandwidth."""


@dataclass
class LoopResponse:
    """Exact frequency responses of a loop (rows: plants of a batch).

    Attributes
    ----------
    omega : numpy.ndarray
        Frequencies in rad/s, shape ``(N,)``.
    L : numpy.ndarray
        Loop transfer function ``C_fb G``, shape ``(B, N)``.
    S, T : numpy.ndarray
        Sensitivity ``1/(1+L)`` and complementary sensitivity ``L/(1+L)``.
    setpoint : numpy.ndarray
        Setpoint path ``y/r = G C_r / (1 + L)``.
    control : numpy.ndarray
        Setpoint-to-command path ``u/r = C_r / (1 + L)``.
    C_fb, C_r : numpy.ndarray
        Controller feedback part ``-C_y`` and setpoint part, shape ``(N,)``.
    G : numpy.ndarray
        Process response, shape ``(B, N)``.
    discrete : bool
        Whether the sampled loop was evaluated (at ``z = e^{j w ts}``).
    ts : float or None
        Sample time of a discrete evaluation.
    """

    omega: np.ndarray
    L: np.ndarray
    S: np.ndarray
    T: np.ndarray
    setpoint: np.ndarray
    control: np.ndarray
    C_fb: np.ndarray
    C_r: np.ndarray
    G: np.ndarray
    discrete: bool = False
    ts: float | None = None


def _default_omega(ctrl: ControllerEval, ps) -> np.ndarray:
    w = frequency_grid(ctrl, ps)
    return w[w > 0]


def loop_response(plant: Any, controller: Controller | LinearForm, omega: Any = None, index: int = 0, *,
                  discrete: bool = False) -> LoopResponse:
    """Exact frequency responses of the loop (see :class:`LoopResponse`).

    Parameters
    ----------
    plant : FOPDT
        Process (a batch gives one row per plant).
    controller : Controller or LinearForm
        The controller (``linear_form(index)`` is used) or its linear form.
    omega : array_like, optional
        Frequencies in rad/s (``> 0``); default: a grid fine enough for the
        dead times (:func:`papercd.analysis._core.frequency_grid`).
    index : int
        Which element of a batched controller.
    discrete : bool
        Evaluate the sampled loop (discrete controller, ZOH process).

    Returns
    -------
    LoopResponse
    """
    ps = as_plantset(plant)
    ctrl = ControllerEval.of(controller, index, discrete)
    if omega is None:
        w = _default_omega(ctrl, ps)
    else:
        w = np.atleast_1d(np.asarray(omega, dtype=float))
        if w.ndim != 1 or not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError("omega must be a 1-D array of finite frequencies >= 0 (rad/s)")
    s = 1j * w
    cr, cy, _ = ctrl.response(s)
    g = plant_response(ps, s, ctrl.ts)
    lv = -cy[None, :] * g
    with np.errstate(divide="ignore", invalid="ignore"):
        sv = 1.0 / (1.0 + lv)
    return LoopResponse(omega=w, L=lv, S=sv, T=lv * sv, setpoint=g * cr[None, :] * sv, control=cr[None, :] * sv,
                        C_fb=-cy, C_r=cr, G=g, discrete=discrete, ts=ctrl.ts)


def _frd(values: np.ndarray, w: np.ndarray, ts: float | None, name: str):
    import control as ct

    out = [ct.frd(v, w, dt=ts if ts is not None else 0, name=f"{name}[{i}]" if values.shape[0] > 1 else name)
           for i, v in enumerate(values)]
    return out[0] if len(out) == 1 else out


def loop(plant: Any, controller: Controller | LinearForm, omega: Any = None, index: int = 0, *,
         discrete: bool = False):
    """Loop transfer function ``L(jw) = C_fb(jw) G(jw)`` with exact dead times.

    Parameters
    ----------
    plant : FOPDT
        Process.
    controller : Controller or LinearForm
        The controller (``C_fb = -C_y`` of its ``linear_form(index)``).
    omega : array_like, optional
        Frequencies in rad/s; default as in :func:`loop_response`.
    index : int
        Which element of a batched controller.
    discrete : bool
        Evaluate the sampled loop (the FRD then carries ``dt = ts``).

    Returns
    -------
    control.FrequencyResponseData
        One FRD for one plant, a list of FRDs for a batch of plants.

    Examples
    --------
    >>> import papercd as pc
    >>> from papercd.analysis import loop
    >>> L = loop(pc.FOPDT(1.0, 1.0, 0.0), pc.PI(1.0, 0.0, ts=0.01), omega=[1.0])
    >>> complex(L.frdata[0, 0, 0])   # 1 / (j + 1)
    (0.5-0.5j)
    """
    r = loop_response(plant, controller, omega, index, discrete=discrete)
    return _frd(r.L, r.omega, r.ts, "L")


def setpoint_path(plant: Any, controller: Controller | LinearForm, omega: Any = None, index: int = 0, *,
                  discrete: bool = False):
    """Setpoint-to-output response ``y/r = G C_r / (1 + L)`` with exact dead times.

    Parameters are those of :func:`loop`.

    Returns
    -------
    control.FrequencyResponseData
        One FRD for one plant, a list for a batch.
    """
    r = loop_response(plant, controller, omega, index, discrete=discrete)
    return _frd(r.setpoint, r.omega, r.ts, "y/r")


# --------------------------------------------------------------------------- Pade models
def pade_delay(tau: float, order: int):
    """State-space Pade approximation of ``e^{-tau s}`` of total order ``order``.

    Orders above 10 are built as a cascade of equal sections of order at most
    10 (each for ``tau / k``): ``control.pade``'s polynomial coefficients are
    ill-conditioned at high order, the cascade is not.

    Parameters
    ----------
    tau : float
        Delay in seconds, ``>= 0``.
    order : int
        Total order, ``>= 1``.

    Returns
    -------
    control.StateSpace
    """
    import control as ct

    order = int(order)
    if order < 1:
        raise ValueError(f"order must be an integer >= 1, got {order!r}")
    if not (np.isfinite(tau) and tau >= 0):
        raise ValueError(f"tau must be a finite delay >= 0, got {tau!r}")
    if tau == 0:
        return ct.ss([], [], [], [[1.0]])
    k = int(np.ceil(order / 10))
    sizes = [order // k + (1 if i < order % k else 0) for i in range(k)]
    sys = None
    for n in sizes:
        num, den = ct.pade(tau * n / order, n)
        sec = ct.tf2ss(ct.tf(num, den))
        sys = sec if sys is None else ct.series(sys, sec)
    return sys


def _pade_bank(delays: tuple[float, ...] | np.ndarray, order: int):
    import control as ct

    if len(delays) == 0:
        return None
    bank = pade_delay(float(delays[0]), order)
    for tau in delays[1:]:
        bank = ct.append(bank, pade_delay(float(tau), order))
    return bank


def pade_controller(controller: Controller | LinearForm, order: int, index: int = 0):
    """The controller ``u = C_r r + C_y y`` with its internal dead times replaced by Pade approximations.

    Parameters
    ----------
    controller : Controller or LinearForm
        The controller or its linear form (continuous part).
    order : int
        Pade order per delay.
    index : int
        Which element of a batched controller.

    Returns
    -------
    control.StateSpace
        Inputs ``[r, y]``, output ``u``. Its poles approximate the
        controller's (infinitely many, for an internal delay loop) poles;
        the ones near the origin converge first as ``order`` grows.
    """
    import control as ct

    form = controller if isinstance(controller, LinearForm) else controller.linear_form(index)
    p = form.continuous
    m = len(form.delays)
    p = ct.ss(p.A, p.B, p.C, p.D)
    if not m:
        return p
    return p.lft(_pade_bank(form.delays, order), nu=m, ny=m)


def pade_loop(plant: Any, controller: Controller | LinearForm, order: int, index: int = 0, *,
              tol: float = 0.02, check: str = "warn"):
    """Closed loop with every dead time replaced by a Pade approximation of order ``order``.

    Use only where poles are wanted; frequency responses and margins should
    use the exact delays (:func:`loop`, :func:`~papercd.analysis.margins`).

    Parameters
    ----------
    plant : FOPDT
        A single process.
    controller : Controller or LinearForm
        The controller (continuous linear form).
    order : int
        Pade order for each dead time (plant and internal).
    index : int
        Which element of a batched controller.
    tol : float
        Largest accepted deviation of the Pade loop's sensitivity ``S`` and
        complementary sensitivity ``T`` from the exact ones over the loop
        bandwidth (frequencies up to twice the highest gain crossover, at
        least up to where ``|L|`` falls below 0.1).
    check : {"warn", "raise", "ignore"}
        What to do when the order does not suffice: warn with
        :class:`PadeAccuracyWarning`, raise ``ValueError``, or nothing.

    Returns
    -------
    control.StateSpace
        Inputs ``[r, d]`` (setpoint, load at the process input), outputs
        ``[y, u]``; ``.poles()`` are the approximate closed-loop poles.
    """
    import control as ct

    if check not in ("warn", "raise", "ignore"):
        raise ValueError(f"check must be 'warn', 'raise' or 'ignore', got {check!r}")
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a finite value in (0, inf), got {tol!r}")
    ps = as_plantset(plant)
    if ps.size != 1:
        raise ValueError(f"pade_loop takes a single plant, got a batch of {ps.size}")
    form = controller if isinstance(controller, LinearForm) else controller.linear_form(index)
    c = pade_controller(form, order)
    k, t, l = float(ps.gain[0]), float(ps.time_constant[0]), float(ps.delay[0])
    g = ct.series(pade_delay(l, order), ct.ss([[-1.0 / t]], [[k / t]], [[1.0]], [[0.0]]))
    # u = c_r r + c_y y,  y = g (u + d):  close by hand to keep the state order [controller, plant]
    ac, bc, cc, dc = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (c.A, c.B, c.C, c.D))
    ag, bg, cg, dg = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (g.A, g.B, g.C, g.D))
    nc, ng = ac.shape[0], ag.shape[0]
    bc = bc.reshape(nc, 2)
    cc = cc.reshape(1, nc)
    dcr, dcy = dc.reshape(2)
    cg = cg.reshape(1, ng)
    if abs(float(dg.reshape(-1)[0])) > 0:
        raise ValueError("internal error: the Pade plant must be strictly proper")
    # y = cg xg ; u = cc xc + dcr r + dcy cg xg
    a = np.block([[ac, bc[:, 1:2] @ cg], [bg @ cc, ag + bg @ (dcy * cg)]])
    b = np.block([[bc[:, 0:1], np.zeros((nc, 1))], [bg * dcr, bg]])
    cmat = np.block([[np.zeros((1, nc)), cg], [cc, dcy * cg]])
    d = np.array([[0.0, 0.0], [dcr, 0.0]])
    sys = ct.ss(a, b, cmat, d, inputs=["r", "d"], outputs=["y", "u"])
    if check != "ignore":
        err, w_chk = _pade_error(ps, form, order)
        if err > tol:
            msg = (f"Pade order {order} is not enough: the Pade loop's S or T deviates by {err:.3g} (> tol={tol:g}) "
                   f"from the exact one below {w_chk:.3g} rad/s; raise the order")
            if check == "raise":
                raise ValueError(msg)
            warnings.warn(msg, PadeAccuracyWarning, stacklevel=2)
    return sys


def _pade_response(tau: float, order: int, s: np.ndarray) -> np.ndarray:
    """Frequency response of :func:`pade_delay` (the same sections), evaluated as rational functions."""
    import control as ct

    if tau == 0:
        return np.ones(s.shape, dtype=complex)
    k = int(np.ceil(order / 10))
    sizes = [order // k + (1 if i < order % k else 0) for i in range(k)]
    out = np.ones(s.shape, dtype=complex)
    for n in sizes:
        num, den = ct.pade(tau * n / order, n)
        out *= np.polyval(num, s) / np.polyval(den, s)
    return out


def _pade_error(ps, form: LinearForm, order: int) -> tuple[float, float]:
    """Largest |S_pade - S| or |T_pade - T| over the loop bandwidth.

    The Pade loop's response is evaluated by substituting the Pade sections'
    rational responses for ``e^{-tau s}`` in the exact loop formulas (cheap
    and well conditioned, unlike a frequency sweep of the large state-space
    model, whose assembly the tests check through its poles).
    """
    exact = loop_response(ps, form)
    w = exact.omega
    mag = np.abs(exact.L[0])
    above = np.flatnonzero(mag >= 0.1)
    w_chk = w[above.max()] if above.size else w[0]
    cross = np.flatnonzero(np.diff(np.sign(np.log(np.maximum(mag, 1e-300)))) != 0)
    if cross.size:
        w_chk = max(w_chk, 2.0 * w[cross.max() + 1])
    w = w[w <= w_chk]
    s = 1j * w
    ctrl = ControllerEval(form)
    p = ctrl.P(s)
    m = ctrl.m
    if m:
        dly = np.stack([_pade_response(float(t), order, s) for t in ctrl.tau], axis=1)
        mz = np.eye(m)[None] - p[:, 1:, 2:] * dly[:, None, :]
        zsol = np.linalg.solve(mz, p[:, 1:, :2])
        cy = p[:, 0, 1] + np.einsum("nm,nm,nm->n", p[:, 0, 2:], dly, zsol[:, :, 1])
    else:
        cy = p[:, 0, 1]
    k, t, l = float(ps.gain[0]), float(ps.time_constant[0]), float(ps.delay[0])
    lp = -cy * k / (t * s + 1.0) * _pade_response(l, order, s)
    with np.errstate(divide="ignore", invalid="ignore"):
        s_p = 1.0 / (1.0 + lp)
    sel = exact.omega <= w_chk
    err = max(np.max(np.abs(s_p - exact.S[0, sel])), np.max(np.abs(lp * s_p - exact.T[0, sel])))
    return float(err), float(w_chk)
