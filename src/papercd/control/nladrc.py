"""Han's nonlinear ADRC: ``fal`` ESO, nonlinear state error feedback, optional ``fhan`` tracking differentiator.

J. Han, *From PID to active disturbance rejection control*, IEEE Trans.
Industrial Electronics 56(3), 2009, builds ADRC from three parts (the paper's
fig. 2): a tracking differentiator (TD) that gives the setpoint a transient
profile ``v1`` and its rate ``v2`` (``fhan``, speed factor ``r0``, filter factor
``h0``); an extended state observer whose corrections are ``beta_0i fal(e,
alpha_i, delta)`` instead of ``l_i e``; and a nonlinear state error feedback
``u0 = sum beta_i fal(e_i, alpha_i', delta')``, ``u = (u0 - z_{n+1}) / b0``.
``fal`` has "small error, large gain; large error, small gain": linear with
slope ``delta^(alpha - 1)`` for ``|e| <= delta``, ``|e|^alpha`` beyond.

papercd's parameterisation keeps Han's meanings and derives the gains from
bandwidths (docs/controllers.md, "NLADRC"): in the linear zone the ESO is the
bandwidth ESO of ``wo`` and the law the bandwidth law of ``wc``, i.e.
``beta_0i = l_i(wo) delta^(1 - alpha_i)`` and ``beta_i = k_i(wc) delta_law^(1 - alpha_i')``
(:attr:`NLADRC.beta_eso`, :attr:`NLADRC.beta_law`). With every ``alpha = 1`` the
controller *is* the linear ADRC of the same order and discretisation, to the bit.

:class:`PNLADRC` puts a Smith predictor in front of the ESO, as PADRC does for
the linear one: ``y_fb = y_p' + (y - y_m1)``.
"""

from __future__ import annotations

from typing import Any

from ..plant.fopdt import FOPDT
from ._eso import continuous_gains
from ._esocore import _ESOCore
from ._model import PredictorHooks

__all__ = ["NLADRC", "PNLADRC", "DEFAULT_ALPHA", "DEFAULT_ALPHA_LAW"]

#: Han's exponents of the ESO corrections: ``1, 1/2`` (order 1) and ``1, 1/2, 1/4`` (order 2)
DEFAULT_ALPHA = {1: (1.0, 0.5), 2: (1.0, 0.5, 0.25)}
#: exponents of the state error feedback: ``1/2`` (order 1) and ``3/4, 3/2`` (order 2, Han's ``0 < a1 < 1 < a2``)
DEFAULT_ALPHA_LAW = {1: (0.5,), 2: (0.75, 1.5)}


class NLADRC(_ESOCore):
    """Han's nonlinear ADRC of order 1 (the paper's first-order process) or 2.

    Parameters
    ----------
    b0 : float or array_like
        Input gain estimate ``b0``, ``> 0`` (``y^(n) = f + b0 u``).
    wc : float or array_like
        Controller bandwidth in rad/s, ``> 0``: the law's gains in its linear
        zone, ``wc`` (order 1) or ``wc^2, 2 wc`` (order 2).
    wo : float or array_like
        Observer bandwidth in rad/s, ``> 0``: the ESO's gains in its linear
        zone, ``2 wo, wo^2`` or ``3 wo, 3 wo^2, wo^3``.
    ts : float
        Sample time in seconds (Han's step ``h``), ``> 0``.
    u_min, u_max : float or array_like, optional
        Output limits; the applied, limited command drives the observer.
    order : {1, 2}
        Order of the plant model ``y^(n) = f + b0 u`` (2: Han's classic form).
    alpha : sequence of float, optional
        Exponents of the ESO corrections, one per state, in ``(0, 2]``;
        default Han's ``(1, 1/2)`` or ``(1, 1/2, 1/4)``. ``1`` is linear.
    delta : float or array_like
        ``delta`` of the ESO's ``fal``, the half width of its linear zone in
        units of the measurement, ``> 0``.
    alpha_law : sequence of float, optional
        Exponents of the law's ``fal`` terms (one per error ``v_i - z_i``), in
        ``(0, 2]``; default ``(1/2,)`` or Han's ``(3/4, 3/2)``.
    delta_law : float or array_like, optional
        ``delta`` of the law's ``fal`` (default ``delta``), ``> 0``.
    td : bool
        Profile the setpoint with Han's tracking differentiator; the law then
        tracks ``v1`` (and ``v2``, order 2) instead of ``r``. Off by default:
        for large dead times the TD only slows the response (the paper, sec. 2.1).
    r0 : float or array_like, optional
        TD speed factor ``> 0``: the largest acceleration of ``v1`` (units of
        ``y`` per s^2); default ``wc^2`` (a unit step takes about ``2 / wc`` s).
    h0 : float or array_like, optional
        TD filter factor in seconds, ``>= ts`` (default ``ts``: time optimal).
    discretization : {"euler", "current", "predictive"}
        How the ESO is discretised (docs/controllers.md, "ESO discretisations");
        default ``"euler"``, Han's own discrete ESO.
    rate_limit : float or array_like, optional
        Largest ``|du/dt|`` of the command.
    u0 : float or array_like
        Command before the first sample (the ESO starts at ``[y(0), (0,) -b0 u0]``
        and the TD at ``(y(0), 0)``).

    Examples
    --------
    >>> import papercd as pc
    >>> c = pc.NLADRC(b0=0.94, wc=0.3, wo=1.0, ts=0.05, delta=0.1)
    >>> c.beta_eso   # Han's beta_01, beta_02 for wo = 1, delta = 0.1 and alpha = (1, 1/2)
    (2.0, 0.31622776601683794)
    """

    kind = "nladrc"
    param_names = ("b0", "wc", "wo", "delta", "delta_law", "r0", "h0")

    @classmethod
    def search_space(cls, K: float, T: float, l: float) -> list[tuple[str, float, float]]:
        """The first-order ADRC box (:meth:`papercd.LADRC.search_space`) and ``delta`` in ``[0.01, 1]``.

        ``delta`` is in units of the measurement; the tuner's scenario is a unit
        setpoint step and a load of half a unit at the input, whose errors are of
        order 1, so the box runs from an almost linear controller (``delta = 1``)
        to a strongly nonlinear one (``delta = 0.01``).
        """
        b = K / T
        return [("b0", 0.5 * b, 20.0 * b), ("wc", 0.1 / (T + l), 10.0 / T), ("ko", 1.0, 20.0),
                ("delta", 0.01, 1.0)]

    def __init__(self, b0: Any, wc: Any, wo: Any, ts: float, u_min: Any = None, u_max: Any = None, *,
                 order: int = 1, alpha: Any = None, delta: Any = 0.1, alpha_law: Any = None, delta_law: Any = None,
                 td: bool = False, r0: Any = None, h0: Any = None, discretization: str = "euler",
                 rate_limit: Any = None, u0: Any = 0.0, y_min: Any = None, y_max: Any = None) -> None:
        self._init_nl(b0, wc, wo, ts, u_min, u_max, order, alpha, delta, alpha_law, delta_law, td, r0, h0,
                      discretization, rate_limit, u0, y_min, y_max)
        self._validate_params()
        self._finish_init()

    def _init_nl(self, b0, wc, wo, ts, u_min, u_max, order, alpha, delta, alpha_law, delta_law, td, r0, h0,
                 discretization, rate_limit, u0, y_min=None, y_max=None) -> None:
        if isinstance(order, bool) or order not in (1, 2):
            raise ValueError(f"order must be 1 or 2 (the plant model's order), got {order!r}")
        if delta is None:
            raise ValueError("delta is required (the half width of fal's linear zone, > 0)")
        self._init_core(order, b0, wc, wo, ts, discretization, u_min, u_max, rate_limit, u0,
                        alpha=DEFAULT_ALPHA[order] if alpha is None else alpha,
                        alpha_law=DEFAULT_ALPHA_LAW[order] if alpha_law is None else alpha_law,
                        delta=delta, delta_law=delta_law, td=td, r0=r0, h0=h0, y_min=y_min, y_max=y_max)

    # ------------------------------------------------------------ Han's gains
    @property
    def beta_eso(self) -> tuple:
        """Han's ESO gains ``beta_0i = l_i(wo) delta^(1 - alpha_i)`` (floats, or arrays for a batch)."""
        d = self.delta
        out = tuple(g * d ** (1.0 - a) for g, a in zip(continuous_gains(self.order, self.wo), self.alpha))
        return tuple(float(v[0]) if v.size == 1 else v for v in out)

    @property
    def beta_law(self) -> tuple:
        """Han's law gains ``beta_i = k_i(wc) delta_law^(1 - alpha_i')``, with ``k = wc`` or ``(wc^2, 2 wc)``."""
        d = self.delta if self.delta_law is None else self.delta_law
        k = (self.wc,) if self.order == 1 else (self.wc * self.wc, 2.0 * self.wc)
        out = tuple(g * d ** (1.0 - a) for g, a in zip(k, self.alpha_law))
        return tuple(float(v[0]) if v.size == 1 else v for v in out)


class PNLADRC(PredictorHooks, NLADRC):
    """Predictive NLADRC: :class:`NLADRC` whose ESO sees the Smith-predictor signal ``y_p' + (y - y_m1)``.

    Parameters
    ----------
    b0, wc, wo, ts, u_min, u_max
        As :class:`NLADRC`.
    model : FOPDT
        Internal model ``K_m / (T_m s + 1) e^{-l_m s}``, may be batched; its
        delay is any ``l_m >= 0`` (a fractional number of samples is exact).
    order, alpha, delta, alpha_law, delta_law, td, r0, h0, discretization
        As :class:`NLADRC`.
    rate_limit, u0
        As :class:`NLADRC`; the internal model starts at the steady state of
        ``u0`` and is driven by the applied (limited) command.

    Examples
    --------
    >>> import papercd as pc
    >>> c = pc.PNLADRC(b0=0.94, wc=0.3, wo=1.0, model=pc.FOPDT(1.14, 2.43, 8.0), ts=0.1, delta=0.2)
    >>> res = pc.simulate(pc.FOPDT(1.14, 2.43, 8.0), c, t_end=80, dt=0.1)
    >>> bool(abs(res.y[-1] - 1.0) < 1e-3)
    True
    """

    kind = "pnladrc"

    def __init__(self, b0: Any, wc: Any, wo: Any, model: FOPDT, ts: float, u_min: Any = None, u_max: Any = None,
                 *, order: int = 1, alpha: Any = None, delta: Any = 0.1, alpha_law: Any = None,
                 delta_law: Any = None, td: bool = False, r0: Any = None, h0: Any = None,
                 discretization: str = "euler", rate_limit: Any = None, u0: Any = 0.0, y_min: Any = None,
                 y_max: Any = None) -> None:
        self._init_nl(b0, wc, wo, ts, u_min, u_max, order, alpha, delta, alpha_law, delta_law, td, r0, h0,
                      discretization, rate_limit, u0, y_min, y_max)
        self._init_model(model)
        self._validate_params()
        self._finish_init()
