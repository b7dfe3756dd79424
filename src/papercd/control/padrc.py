"""PADRC: a Smith predictor in front of the LADRC's observer (paper fig. 3, its ref. [12]).

The ESO's measurement is ``y_fb = y_p + G_m(s) (1 - e^{-l_m s}) u = y_p + y_p' - y_m1``
(docs/controllers.md, "PADRC"), with ``y_p' = G_m u`` the delay-free model output and
``y_m1 = e^{-l_m s} G_m u`` the delayed one, both driven by the *applied*
command. The internal model (:class:`papercd.control._model.PredictorModel`)
runs on the same exact simulator as the process
(:class:`papercd.plant.fopdt.DiscreteFOPDT`): ZOH lag and a delay line with
the exact fractional delay, so with a perfect model ``y_m1`` equals the process
output to the bit.
"""

from __future__ import annotations

from typing import Any

from ..plant.fopdt import FOPDT
from ._model import PredictorHooks, check_model_lines, smith_feedback
from .ladrc import _ADRCCore

__all__ = ["PADRC", "smith_feedback", "check_model_lines"]


class PADRC(PredictorHooks, _ADRCCore):
    """Predictive ADRC: LADRC whose observer sees the Smith-predictor signal.

    Parameters
    ----------
    b0, wc, wo : float or array_like
        Input gain estimate, controller and observer bandwidths (rad/s), all ``> 0``.
    model : FOPDT
        Internal model ``K_m / (T_m s + 1) e^{-l_m s}``, may be batched. Its
        delay is any ``l_m >= 0``: a fractional number of samples of ``ts``
        (an identified dead time) is simulated exactly, as the process is.
    ts : float
        Sample time in seconds, ``> 0``.
    u_min, u_max, rate_limit, u0, y_min, y_max
        See :class:`~papercd.control.base.Controller`. The internal model
        starts at the steady state of ``u0`` and is driven by the applied
        (limited) command.

    Notes
    -----
    ``y_fb(k) = y_p'(k) + (y_p(k) - y_m1(k))``, added in this order so that a
    model that matches the process to the bit gives ``y_fb = y_p'`` exactly
    (the Smith property holds to rounding, not just approximately).

    Examples
    --------
    >>> import papercd as pc
    >>> c = pc.PADRC(b0=0.94, wc=0.5, wo=1.6, model=pc.FOPDT(1.14, 2.43, 8.0), ts=0.1)
    >>> res = pc.simulate(pc.FOPDT(1.14, 2.43, 8.0), c, t_end=60, dt=0.1)
    >>> bool(abs(res.y[-1] - 1.0) < 1e-3)
    True
    """

    kind = "padrc"

    def __init__(self, b0: Any, wc: Any, wo: Any, model: FOPDT, ts: float, u_min: Any = None, u_max: Any = None,
                 *, rate_limit: Any = None, u0: Any = 0.0, y_min: Any = None, y_max: Any = None) -> None:
        self._init_core(b0, wc, wo, ts, u_min, u_max, rate_limit, u0, y_min, y_max)
        self._init_model(model)
        self._validate_params()
        self._finish_init()
