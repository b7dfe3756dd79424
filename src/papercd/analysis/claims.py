"""The paper's analytical claims (sections 3.1-3.2), computed rather than assumed.

* :func:`effective_delay` — eq. (15): with a matched model the M-PADRC
  feedback signal ``y_fb`` responds to ``u`` like ``G_m e^{-(l_m / p_m) s}``.
  The transfer ``y_fb / u`` is recovered from the linear forms only
  (M-PADRC's and a LADRC's with the same ``b0, wc, wo``; see the function),
  and its apparent dead time is measured from the phase.
* :func:`eq22_check` — eq. (22): the LADRC loop
  ``[(2 wc wo + wo^2) s + wc wo^2] / (b0 [s^2 + (2 wo + wc) s]) G_p`` versus the
  LADRC class's linear form. (As printed, eq. (22)'s numerator lacks the
  ``s`` of its first term; the dimensionally consistent form is used.)
* :func:`eq21_coefficients` — eq. (21)'s printed coefficients ``A_4..A_0``,
  ``C_3..C_0`` against the algebra of the structure they describe.
* :func:`pole_shift` — section 3.2's claim that the modified structure moves
  the open-loop poles left (eq. 23 versus eq. 22), with the true poles of
  M-PADRC's feedback controller beside the paper's expressions.

Notation: ``k1 = wc``, ``N(s) = (2 wc wo + wo^2) s + wc wo^2``, ``c = wc + 2 wo``,
``a_m = 1 / T_m``, ``b_m = K_m / T_m``, ``l = l_m``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..plant.fopdt import FOPDT
from ._core import ControllerEval, PlantSet, frequency_grid, plant_response, winding

__all__ = ["EffectiveDelay", "effective_delay", "feedback_transfer", "Eq22Check", "eq22_check", "eq22_loop",
           "eq21_coefficients", "PoleShift", "pole_shift"]


def _ladrc(b0: float, wc: float, wo: float, ts: float):
    from ..control.registry import make_controller

    return make_controller("ladrc", b0=b0, wc=wc, wo=wo, ts=ts)


def _mpadrc(b0, wc, wo, model, pm, tf, ts, feedback="filtered"):
    from ..control.registry import make_controller

    return make_controller("mpadrc", b0=b0, wc=wc, wo=wo, model=model, pm=pm, tf=tf, ts=ts, feedback=feedback)


def _single(model: Any) -> FOPDT:
    if not isinstance(model, FOPDT) or model.batch_size != 1:
        raise ValueError("model must be a single papercd FOPDT (K_m, T_m, l_m)")
    return model


# --------------------------------------------------------------------------- eq. (15)
@dataclass
class EffectiveDelay:
    """Apparent dead time of M-PADRC's feedback signal with a matched model (eq. 15).

    Attributes
    ----------
    pm, lm : float
        Pade parameter and model delay.
    claimed : float
        ``l_m / p_m``.
    low_frequency : float
        ``-d(phase)/dw`` at ``w -> 0`` of ``(y_fb / u) / G_m``: the delay that
        ``y_fb`` shows to slow signals (seconds).
    at_wc : float
        Phase delay ``-phase / w`` of ``(y_fb / u) / G_m`` at ``w = wc``.
    omega, phase_delay : numpy.ndarray
        Phase delay over frequency.
    gain_error : float
        ``max | |y_fb/u / G_m| - 1 |`` over ``omega``: how far ``y_fb`` is from a
        delayed ``G_m`` in gain (eq. 15 says 0).
    valid_up_to : float
        Largest frequency below which ``|y_fb/u - G_m e^{-(l_m/p_m) s}| <= 0.1 |G_m|``
        everywhere on ``omega`` (where eq. 15 holds to 10 %); 0 if nowhere.
    """

    pm: float
    lm: float
    claimed: float
    low_frequency: float
    at_wc: float
    omega: np.ndarray = field(repr=False)
    phase_delay: np.ndarray = field(repr=False)
    gain_error: float = 0.0
    valid_up_to: float = 0.0


def feedback_transfer(controller: Any, s: np.ndarray, index: int = 0) -> np.ndarray:
    """``y_fb / u`` of an ADRC-family controller with a matched process, from linear forms.

    The ESO core is a LADRC: ``u = A r - B y_fb`` with ``A = C_r``,
    ``B = -C_y`` of a LADRC with the same ``b0, wc, wo``. Writing the
    feedback signal as ``y_fb = F_u u + F_y y``, the controller's linear form
    is ``C_r = A / (1 + B F_u)``, ``C_y = -B F_y / (1 + B F_u)``, so with the
    matched process ``y = G_m e^{-l_m s} u``:

        y_fb / u = F_u + F_y G_p = [A (1 - C_y G_p) / C_r - 1] / B.

    Parameters
    ----------
    controller : Controller
        An ADRC-family controller with ``b0, wc, wo`` and a ``model`` (M-PADRC, PADRC).
    s : numpy.ndarray
        Complex frequencies.
    index : int
        Batch element.

    Returns
    -------
    numpy.ndarray
        ``y_fb / u`` at ``s``.
    """
    p = controller.params(index)
    ref = ControllerEval(_ladrc(p["b0"], p["wc"], p["wo"], controller.ts).linear_form())
    a, mb, _ = ref.response(s)
    cr, cy, _ = ControllerEval(controller.linear_form(index)).response(s)
    m = controller.model[index] if controller.model.batch_size > 1 else controller.model
    gp = plant_response(PlantSet.from_fopdt(m), s)[0]
    return (a * (1.0 - cy * gp) / cr - 1.0) / (-mb)


def effective_delay(controller: Any, index: int = 0, omega: Any = None) -> EffectiveDelay:
    """Apparent dead time of M-PADRC's ``y_fb`` (eq. 15) from its linear form.

    Parameters
    ----------
    controller : MPADRC
        The controller (its own model is the matched process).
    index : int
        Batch element.
    omega : array_like, optional
        Frequencies for the phase-delay curve (default up to ``3 wc``).

    Returns
    -------
    EffectiveDelay

    Examples
    --------
    >>> import papercd as pc
    >>> from papercd.analysis.claims import effective_delay
    >>> c = pc.MPADRC(b0=0.94, wc=0.3, wo=1.0, model=pc.FOPDT(1.14, 2.43, 8.0), pm=4, tf=8, ts=0.01)
    >>> e = effective_delay(c)
    >>> round(e.claimed, 3), round(e.low_frequency, 3)
    (2.0, 2.0)
    """
    p = controller.params(index)
    m = controller.model[index] if controller.model.batch_size > 1 else controller.model
    lm, pm, wc = float(m.delay[0]), float(p["pm"]), float(p["wc"])
    gm = lambda s: float(m.gain[0]) / (float(m.time_constant[0]) * s + 1.0)  # noqa: E731
    w = np.linspace(wc / 300, 3 * wc, 300) if omega is None else np.asarray(omega, dtype=float)
    # low-frequency phase slope by a central difference of the unwrapped phase at tiny w
    w0 = 1e-4 / max(lm, 1e-9)
    h0 = feedback_transfer(controller, 1j * np.array([w0, 2 * w0]), index) / gm(1j * np.array([w0, 2 * w0]))
    ph0 = np.unwrap(np.angle(h0))
    low = float(-(ph0[1] - ph0[0]) / w0)
    grid = np.concatenate([np.linspace(0, w.min(), 50)[1:-1], np.sort(w)])
    h = feedback_transfer(controller, 1j * grid, index) / gm(1j * grid)
    ph = np.unwrap(np.angle(h))[-w.size:]
    pd = -ph / np.sort(w)
    hc = feedback_transfer(controller, 1j * np.array([wc]), index) / gm(1j * wc)
    # phase at wc continued from the grid (unwrapped), not the principal value
    phc = np.interp(wc, np.sort(w), ph) if w.min() <= wc <= w.max() else float(np.angle(hc[0]))
    hw = h[-w.size:]
    bad = np.abs(hw - np.exp(-1j * np.sort(w) * lm / pm)) > 0.1
    valid = float(np.sort(w)[np.argmax(bad)] if bad.any() else np.max(w))
    if bad.any() and np.argmax(bad) == 0:
        valid = 0.0
    return EffectiveDelay(pm=pm, lm=lm, claimed=lm / pm, low_frequency=low, at_wc=float(-phc / wc),
                          omega=np.sort(w), phase_delay=pd, gain_error=float(np.max(np.abs(np.abs(hw) - 1.0))),
                          valid_up_to=valid)


# --------------------------------------------------------------------------- eq. (22)
@dataclass
class Eq22Check:
    """Eq. (22) versus the LADRC linear form (attributes: frequencies, both loops, largest relative error)."""

    omega: np.ndarray = field(repr=False)
    paper: np.ndarray = field(repr=False)
    form: np.ndarray = field(repr=False)
    max_rel_error: float = 0.0


def eq22_loop(s: np.ndarray, b0: float, wc: float, wo: float, plant: FOPDT) -> np.ndarray:
    """Eq. (22), ``[(2 wc wo + wo^2) s + wc wo^2] / (b0 [s^2 + (2 wo + wc) s]) G_p(s)``, at ``s``.

    Parameters
    ----------
    s : array_like
        Complex frequencies.
    b0, wc, wo : float
        LADRC parameters.
    plant : FOPDT
        Process ``G_p`` (exact dead time).

    Returns
    -------
    numpy.ndarray
        The loop at ``s``.
    """
    s = np.asarray(s, dtype=complex)
    num = (2 * wc * wo + wo**2) * s + wc * wo**2
    return num / (b0 * (s**2 + (2 * wo + wc) * s)) * plant_response(PlantSet.from_fopdt(_single(plant)), s)[0]


def eq22_check(plant: FOPDT, b0: float, wc: float, wo: float, *, ts: float = 0.01, omega: Any = None) -> Eq22Check:
    """Compare eq. (22) with ``-C_y G_p`` of the LADRC class's continuous linear form.

    Parameters
    ----------
    plant : FOPDT
        Process ``G_p``.
    b0, wc, wo : float
        LADRC parameters.
    ts : float
        Sample time of the LADRC object (the continuous form does not depend on it).
    omega : array_like, optional
        Frequencies (default 1e-3 ... 1e3 rad/s).

    Returns
    -------
    Eq22Check
    """
    w = np.logspace(-3, 3, 400) if omega is None else np.asarray(omega, dtype=float)
    ctrl = ControllerEval(_ladrc(b0, wc, wo, ts).linear_form())
    _, cy, _ = ctrl.response(1j * w)
    form = -cy * plant_response(PlantSet.from_fopdt(_single(plant)), 1j * w)[0]
    paper = eq22_loop(1j * w, b0, wc, wo, plant)
    return Eq22Check(w, paper, form, float(np.max(np.abs(form - paper) / np.abs(paper))))


# --------------------------------------------------------------------------- eq. (21)
def _weighted_polys(b0, wc, wo, model: FOPDT, pm):
    """Numerator/denominator of the weighted reading's ``C_fb`` (multiplied by ``(l s + 2)(s + a_m)``)."""
    km, tm, lm = float(model.gain[0]), float(model.time_constant[0]), float(model.delay[0])
    am, bm = 1.0 / tm, km / tm
    c = wc + 2 * wo
    nb = np.array([2 * wc * wo + wo**2, wc * wo**2])
    den = b0 * np.polymul(np.polymul([1.0, c, 0.0], [lm, 2 * pm]), [1.0, am])
    den = np.polyadd(den, bm * (2 * pm - 2) * nb)
    num = np.polymul(np.polymul(nb, [lm, 2.0]), [1.0, am])
    return num, den


def eq21_coefficients(b0: float, wc: float, wo: float, model: FOPDT, pm: float) -> dict[str, Any]:
    """Eq. (21)'s printed coefficients against the algebra of the weighted-average structure.

    The algebra: with ``W = P_m / (1 + P_m) = (2 p_m - 2) / (l s + 2 p_m)``
    and ``y_fb = y_p + W (y_p' - y_p)`` (eq. 14), the feedback controller is
    ``C_fb = B (1 - W) / (1 + B G_m W)`` with the LADRC ``B = N / (b0 s (s + c))``,
    i.e. ``C_fb = C(s) / A(s)`` with

        C(s) = N(s) (l s + 2) (s + a_m)
        A(s) = b0 s (s + c) (l s + 2 p_m) (s + a_m) + b_m (2 p_m - 2) N(s).

    Parameters
    ----------
    b0, wc, wo : float
        ADRC parameters (``wc = k1``).
    model : FOPDT
        Model ``K_m, T_m, l_m``.
    pm : float
        Pade parameter.

    Returns
    -------
    dict
        ``paper_A``, ``algebra_A`` (``A_4..A_0``), ``paper_C``, ``algebra_C``
        (``C_3..C_0``) and ``mismatch``: names of the coefficients that differ
        (relative difference above 1e-9).
    """
    model = _single(model)
    km, tm, lm = float(model.gain[0]), float(model.time_constant[0]), float(model.delay[0])
    am, bm, k1 = 1.0 / tm, km / tm, wc
    a4 = b0 * lm
    a3 = b0 * lm * (2 * wo + k1) + b0 * (2 * pm + am * lm)
    a2 = b0 * lm * (2 * wo + k1) * (2 * pm + am * lm) + 2 * b0 * pm * am
    a1 = 2 * b0 * pm * am * (2 * wo + k1) + bm * (2 * pm - 2) * (2 * k1 * wo + wo**2)
    a0 = 2 * bm * (2 * pm - 2) * k1 * wo**2
    c3 = lm * (2 * k1 * wo + wo**2)
    c2 = lm * k1 * wo**2 + (2 * k1 * wo + wo**2) * (2 + am * lm)
    c1 = k1 * wo**2 * (2 + am * lm) + 2 * am * (2 * k1 * wo + wo**2)
    c0 = 2 * am * k1 * wo**2
    num, den = _weighted_polys(b0, wc, wo, model, pm)
    paper_a, paper_c = np.array([a4, a3, a2, a1, a0]), np.array([c3, c2, c1, c0])
    mismatch = [f"A{4 - i}" for i in range(5) if abs(paper_a[i] - den[i]) > 1e-9 * max(abs(den[i]), 1e-300)]
    mismatch += [f"C{3 - i}" for i in range(4) if abs(paper_c[i] - num[i]) > 1e-9 * max(abs(num[i]), 1e-300)]
    return {"paper_A": paper_a, "algebra_A": den, "paper_C": paper_c, "algebra_C": num, "mismatch": mismatch}


# --------------------------------------------------------------------------- eq. (23) vs (22)
@dataclass
class PoleShift:
    """Section 3.2's pole-shift claim, computed (see :func:`pole_shift`).

    Attributes
    ----------
    eq22, eq23 : numpy.ndarray
        Poles of ``G_o / G_p`` by eq. (22) (``0`` and ``-(2 wo + wc)``) and eq. (23).
    eq21_paper : numpy.ndarray
        Roots of eq. (21)'s denominator with the printed coefficients.
    weighted : numpy.ndarray
        Exact poles of the weighted reading's ``C_fb`` (rational).
    filtered : numpy.ndarray
        Poles of the filtered reading's (the default M-PADRC's) ``C_fb``
        nearest the origin, from Pade approximations of its internal delay
        that agree between two orders (converged).
    filtered_rhp : int
        Number of poles with ``Re s > 0`` of the filtered reading's controller
        (the integrator at 0 not counted), counted exactly (argument principle
        on its internal delay loop), not from the Pade model.
    eq23_left_of_eq22 : bool
        Whether each eq. (23) pole lies left of the matching eq. (22) pole
        (the claim as stated, for the paper's own expressions).
    filtered_keeps_integrator : bool
        Whether the true controller keeps the pole at ``s = 0`` that eq. (23) removes.
    closed_loop_stable : bool
        Stability of the nominal closed loop (matched process) with the filtered M-PADRC.
    summary : str
        One-paragraph verdict.
    """

    eq22: np.ndarray
    eq23: np.ndarray
    eq21_paper: np.ndarray
    weighted: np.ndarray
    filtered: np.ndarray
    filtered_rhp: int
    eq23_left_of_eq22: bool
    filtered_keeps_integrator: bool
    closed_loop_stable: bool
    summary: str = ""


def _controller_rhp(ctrl: ControllerEval, plants: PlantSet) -> int:
    """Poles with ``Re s > 1e-6`` of a controller with internal delays (an integrator at 0 is not counted).

    The argument principle on ``s = +1e-6 + j w``: eigenvalues of ``P`` right of
    it minus the winding of ``F_P`` (see :mod:`papercd.analysis.stability`).
    """
    eps = 1e-6
    grid = frequency_grid(ctrl, plants, eps=eps)

    def fun(w):
        return ctrl.response(eps + 1j * w)[2][None, :]

    dphi, _, _, _ = winding(fun, grid)
    n_right = int(np.sum(ctrl.poles.real > eps))
    return int(round(n_right - dphi[0] / np.pi))


def pole_shift(b0: float, wc: float, wo: float, model: FOPDT, pm: float, tf: float, *, ts: float = 0.01,
               orders: tuple[int, int] = (30, 60), radius: float | None = None) -> PoleShift:
    """Compute section 3.2's claim that M-PADRC moves the open-loop poles left.

    Parameters
    ----------
    b0, wc, wo : float
        ADRC parameters.
    model : FOPDT
        Model (and matched process) ``K_m, T_m, l_m``.
    pm, tf : float
        Pade parameter and mismatch-filter time constant.
    ts : float
        Sample time of the controller objects (the continuous forms do not depend on it;
        ``l_m`` must be a multiple of it).
    orders : (int, int)
        Two Pade orders; poles of the filtered reading are kept where both agree to 1e-6.
    radius : float, optional
        Report the filtered reading's converged poles with ``|s| <= radius``
        (default ``2 wc``).

    Returns
    -------
    PoleShift
    """
    from .loop import pade_controller
    from .stability import stability

    model = _single(model)
    km, tm = float(model.gain[0]), float(model.time_constant[0])
    am, bm = 1.0 / tm, km / tm
    eq22 = np.array([0.0, -(2 * wo + wc)])
    eq23 = np.sort_complex(np.roots([b0, b0 * (2 * wo + wc) + bm / am * (2 * wo * wc + wo**2),
                                     bm / am * wc * wo**2]))
    paper_a = eq21_coefficients(b0, wc, wo, model, pm)["paper_A"]
    eq21_paper = np.sort_complex(np.roots(paper_a))
    cw = _mpadrc(b0, wc, wo, model, pm, tf, ts, "weighted")
    weighted = np.sort_complex(pade_controller(cw, 1).poles())
    cf = _mpadrc(b0, wc, wo, model, pm, tf, ts, "filtered")
    p1 = pade_controller(cf, orders[0]).poles()
    p2 = pade_controller(cf, orders[1]).poles()
    d = np.abs(p1[:, None] - p2[None, :]).min(axis=1)
    conv = p1[d < 1e-6 * np.maximum(1.0, np.abs(p1))]
    conv = conv[np.abs(conv) <= (2.0 * wc if radius is None else float(radius))]
    filtered = conv[np.lexsort((conv.imag, -conv.real))]
    rhp = _controller_rhp(ControllerEval(cf.linear_form()), PlantSet.from_fopdt(model))
    e22, e23 = np.sort(eq22.real)[::-1], np.sort(eq23.real)[::-1]
    left = bool(np.all(e23 < e22))
    keeps = bool(np.any(np.abs(filtered) < 1e-6))
    stable = bool(stability(model, cf).stable)
    summary = (f"eq. (22) poles {np.round(eq22, 4).tolist()}, eq. (23) poles {np.round(eq23, 4).tolist()}: "
               f"{'left of' if left else 'not all left of'} eq. (22) as claimed. But eq. (23) has no pole at 0: "
               f"it describes a controller without integral action (the weighted reading, with its Pade and "
               f"model factors frozen at DC and (p_m - 1)/p_m ~ 1). The filtered M-PADRC's feedback controller "
               f"{'keeps' if keeps else 'does not keep'} the integrator; its poles nearest the origin are "
               f"{np.round(filtered, 4).tolist()}, and it has {rhp} pole(s) with Re s > 0 (exact count). "
               f"Open-loop pole positions do not decide closed-loop stability; the nominal closed loop is "
               f"{'stable' if stable else 'UNSTABLE'}.")
    return PoleShift(eq22, eq23, eq21_paper, weighted, filtered, rhp, left, keeps, stable, summary)
