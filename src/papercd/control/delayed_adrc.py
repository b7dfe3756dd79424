"""Delayed-input ADRC (Zhao & Gao, ISA Trans. 53(4), 2014): the ESO is driven by ``u(t - delay)``.

For a process with dead time ``l`` the measurement ``y(t)`` answers the input
``u(t - l)``; feeding the ESO's prediction the command delayed by the same
``l`` puts both ESO inputs on one time base (the paper's eq. (11)
discussion), the simplest delay fix for ADRC (docs/controllers.md, "DelayedInputADRC").
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._memory import check_allocation
from .._validation import as_param
from .ladrc import _ADRCCore, _whole_steps

__all__ = ["DelayedInputADRC"]


class DelayedInputADRC(_ADRCCore):
    """First-order LADRC whose observer prediction uses the command delayed by ``delay``.

    Parameters
    ----------
    b0, wc, wo : float or array_like
        Input gain estimate, controller and observer bandwidths (rad/s), all
        ``> 0`` (as :class:`~papercd.control.ladrc.LADRC`).
    delay : float or array_like
        Input delay of the ESO in seconds, ``>= 0``, a whole multiple of
        ``ts`` (``0`` gives plain LADRC). Usually the process dead time.
    ts : float
        Sample time in seconds, ``> 0``.
    u_min, u_max, rate_limit, u0, y_min, y_max
        See :class:`~papercd.control.base.Controller`. The delay line holds
        *applied* (limited) commands and starts filled with ``u0``.

    Notes
    -----
    Discrete form: the LADRC update of :mod:`papercd.control.ladrc` with the
    prediction ``xpred(k+1) = Ad xhat(k) + Bd u(k - n)``, ``n = delay / ts``.

    Examples
    --------
    >>> import papercd as pc
    >>> c = pc.DelayedInputADRC(b0=0.94, wc=0.3, wo=1.0, delay=8.0, ts=0.1)
    >>> c.linear_form().delays
    (8.0,)
    """

    kind = "delayed_input_adrc"
    model_args = ("delay",)
    state_names = _ADRCCore.state_names + ("_ubuf", "_k")
    state_kinds = {**_ADRCCore.state_kinds, "_ubuf": "ring", "_k": "count"}

    def __init__(self, b0: Any, wc: Any, wo: Any, delay: Any, ts: float, u_min: Any = None, u_max: Any = None, *,
                 rate_limit: Any = None, u0: Any = 0.0, y_min: Any = None, y_max: Any = None) -> None:
        self._init_core(b0, wc, wo, ts, u_min, u_max, rate_limit, u0, y_min, y_max)
        self.delay = as_param("delay", delay, lo=0.0)
        self._n = _whole_steps("delay", self.delay, "ts", self.ts)
        self._validate_params()
        self._finish_init()

    def _batch_arrays(self) -> dict[str, Any]:
        return {**super()._batch_arrays(), "delay": self.delay}

    def _reset_models(self, batch_size: int) -> None:
        # refuse a line that will not fit before allocating it (a float: delay / ts may exceed any integer)
        rows = float(np.max(self.delay)) / self.ts + 1.0
        loops = "1 loop" if batch_size == 1 else f"{batch_size} loops"
        check_allocation("DelayedInputADRC()", rows * batch_size * 8.0,
                         f"(delay / ts + 1) = {rows:.4g} samples x {loops} x 8 B", ("delay", "ts"))
        n = np.broadcast_to(self._n, (batch_size,)).copy()
        self._nb = n
        self._size = int(n.max()) + 1  # u(k) is written before u(k - n) is read
        self._ubuf = np.tile(self._u_last, (self._size, 1))
        self._k = 0
        self._uniform = bool(np.all(n == n[0]))
        self._cols = np.arange(batch_size)

    def coefficients(self) -> dict[str, Any]:
        """:meth:`_ADRCCore.coefficients` and ``n``, the delay in samples per loop ``(B,)``."""
        return {**super().coefficients(), "n": self._nb}

    def _reinit_models(self, bad: np.ndarray, y: np.ndarray, u: np.ndarray) -> None:
        # the delay line as if u had always been applied
        self._ubuf[:, bad] = u[bad]

    def _advance_models(self, u: np.ndarray) -> np.ndarray:
        size, k = self._size, self._k
        buf = self._ubuf
        buf[k % size] = u
        self._k = k + 1
        if self._uniform:
            return buf[(k - int(self._nb[0])) % size]
        return buf[(k - self._nb) % size, self._cols]

    def _linear_blocks(self, index: int, discrete: bool) -> tuple[list, list[str], list[float]]:
        import control as ct

        dt = self.ts if discrete else 0
        # z1 = u, w1 = u(t - delay) drives the ESO prediction
        blocks = [ct.summing_junction(["y"], "yfb", dt=dt, name="fb"),
                  ct.summing_junction(["w1"], "ueso", dt=dt, name="ue"),
                  ct.summing_junction(["u"], "zu", dt=dt, name="ucopy")]
        return blocks, ["zu"], [self._p("delay", index)]
