"""Second-order linear ADRC: a three-state ESO with bandwidth parameterisation (docs/controllers.md, "LADRC2").

The plant is modelled as ``y'' = f + b0 u`` with ``f`` the total disturbance;
the ESO estimates ``[y, y', f]`` with every pole at ``-wo`` (gains ``3 wo,
3 wo^2, wo^3``), and the law ``u = (wc^2 (r - z1) - 2 wc z2 - z3) / b0``
places the nominal closed loop's poles at ``-wc`` (double). Discretised like
the first-order LADRC (ZOH, current observer) unless ``discretization`` says
otherwise (:mod:`papercd.control._eso`).

For a first-order process (the paper's), the second-order model is the
first-order lag with the dead time approximated by a lag,
``K / ((T s + 1)(l s + 1))``, so ``b0 ~ K / (T l)``; the continuous feedback
part is (derived in docs/controllers.md)

    C_fb(s) = [(3 wc^2 wo + 6 wc wo^2 + wo^3) s^2 + (3 wc^2 wo^2 + 2 wc wo^3) s + wc^2 wo^3]
              / [b0 s (s^2 + (2 wc + 3 wo) s + wc^2 + 6 wc wo + 3 wo^2)]
"""

from __future__ import annotations

from typing import Any

from ._esocore import _ESOCore

__all__ = ["LADRC2"]


class LADRC2(_ESOCore):
    """Second-order linear ADRC, discrete with a current observer by default.

    Parameters
    ----------
    b0 : float or array_like
        Input gain estimate ``b0`` of ``y'' = f + b0 u``, ``> 0`` (for an FOPDT
        process ``K e^{-l s} / (T s + 1)``, ``K / (T l)`` is its order).
    wc : float or array_like
        Controller bandwidth in rad/s, ``> 0`` (``kp = wc^2``, ``kd = 2 wc``).
    wo : float or array_like
        Observer bandwidth in rad/s, ``> 0`` (``beta = 3 wo, 3 wo^2, wo^3``).
    ts : float
        Sample time in seconds, ``> 0``.
    u_min, u_max : float or array_like, optional
        Output limits; the applied, limited command drives the observer.
    discretization : {"current", "predictive", "euler"}
        How the ESO is discretised (docs/controllers.md, "ESO discretisations"):
        ZOH with a current observer (default), the same observer with the law
        on the one-step prediction, or forward Euler of the continuous ESO.
    rate_limit : float or array_like, optional
        Largest ``|du/dt|`` of the command.
    u0 : float or array_like
        Command before the first sample; the observer starts at
        ``[y(0), 0, -b0 u0]``, so the controller takes over without a kick.

    Examples
    --------
    >>> import papercd as pc
    >>> c = pc.LADRC2(b0=0.06, wc=0.3, wo=1.0, ts=0.05)
    >>> round(c.step(1.0, 0.0), 4)   # wc^2 (r - y) / b0 on the first sample
    1.5
    """

    kind = "ladrc2"

    @classmethod
    def search_space(cls, K: float, T: float, l: float) -> list[tuple[str, float, float]]:
        """``b0`` in ``[0.1, 50] K / (T l)``, ``wc`` in ``[0.1 / (T + l), 10 / T]``, ``ko = wo / wc`` in ``[1, 20]``.

        ``K / (T l)`` is the input gain of the second-order model
        ``K / ((T s + 1)(l s + 1))`` of the process (the dead time as a lag);
        the bandwidth ranges are the first-order ADRC's (see
        :meth:`papercd.control.base.Controller.search_space`).
        """
        b = K / (T * l)
        return [("b0", 0.1 * b, 50.0 * b), ("wc", 0.1 / (T + l), 10.0 / T), ("ko", 1.0, 20.0)]

    def __init__(self, b0: Any, wc: Any, wo: Any, ts: float, u_min: Any = None, u_max: Any = None, *,
                 discretization: str = "current", rate_limit: Any = None, u0: Any = 0.0, y_min: Any = None,
                 y_max: Any = None) -> None:
        self._init_core(2, b0, wc, wo, ts, discretization, u_min, u_max, rate_limit, u0, y_min=y_min, y_max=y_max)
        self._validate_params()
        self._finish_init()
