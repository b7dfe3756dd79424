"""Delayed-input ADRC (Zhao & Gao, ISA Trans. 53(4), 2014): the ESO is driven by ``u(t - delay)``.

For a process with dead time ``l`` the measurement ``y(t)`` answers the input
``u(t - l)``; feeding the ESO's prediction the command delayed by the same
``l`` puts both ESO inputs on one time base (the paper's eq. (11)
discussion), the simplest delay fix for ADRC (docs/controllers.md, "DelayedInputADRC").
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._jit import py_func
from .._memory import check_allocation
from .._validation import as_param
from ..plant.fopdt import ring_taps
from ._model import check_model_delay, delayed_input
from .ladrc import _ADRCCore

__all__ = ["DelayedInputADRC"]

_delayed = py_func(delayed_input)


class DelayedInputADRC(_ADRCCore):
    """First-order LADRC whose observer prediction uses the command delayed by ``delay``.

    Parameters
    ----------
    b0, wc, wo : float or array_like
        Input gain estimate, controller and observer bandwidths (rad/s), all
        ``> 0`` (as :class:`~papercd.control.ladrc.LADRC`).
    delay : float or array_like
        Input delay of the ESO in seconds, any finite ``>= 0`` (``0`` gives
        plain LADRC). Usually the process dead time; a fractional number
        of samples is exact.
    ts : float
        Sample time in seconds, ``> 0``.
    u_min, u_max, rate_limit, u0, y_min, y_max
        See :class:`~papercd.control.base.Controller`. The delay line holds
        *applied* (limited) commands and starts filled with ``u0``.

    Notes
    -----
    Discrete form: the LADRC update of :mod:`papercd.control.ladrc` with the
    prediction ``xpred(k+1) = Ad xhat(k) + Bd u_d(k)``: for ``delay = (n + f) ts``
    the held command delayed by ``delay`` is ``u(k-n-1)`` over the first ``f ts``
    of the step and ``u(k-n)`` over the rest, and the ESO integrates its input,
    so ``u_d(k) = (1 - f) u(k-n) + f u(k-n-1)`` is exact (``u(k-n)`` for a
    whole number of samples).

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
        self._n, self._f = check_model_delay("delay", self.delay, self.ts)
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
        f = np.broadcast_to(self._f, (batch_size,)).copy()
        self._fractional = bool(np.any(f > 0))
        self._w_old, self._w_new = f, 1.0 - f
        # u(k) is written before u(k - n) (and u(k - n - 1) for a fractional delay) is read
        self._size = int(n.max()) + (2 if self._fractional else 1)
        self._ubuf = np.tile(self._u_last, (self._size, 1))
        self._k = 0
        self._uniform = bool(np.all(n == n[0]))
        self._cols = np.arange(batch_size)

    def coefficients(self) -> dict[str, Any]:
        """:meth:`_ADRCCore.coefficients` and ``n``, the whole samples of the delay per loop ``(B,)``, and
        for the fraction ``f``: ``w_new = 1 - f``, ``w_old = f`` ``(B,)`` and ``fractional`` (any ``f > 0``)."""
        return {**super().coefficients(), "n": self._nb, "w_new": self._w_new, "w_old": self._w_old,
                "fractional": self._fractional}

    def _reinit_models(self, bad: np.ndarray, y: np.ndarray, u: np.ndarray) -> None:
        # the delay line as if u had always been applied
        self._ubuf[:, bad] = u[bad]

    def _advance_models(self, u: np.ndarray) -> np.ndarray:
        k = self._k
        self._ubuf[k % self._size] = u
        self._k = k + 1
        new, old = ring_taps(self._ubuf, k, self._nb, self._cols, self._uniform, self._fractional)
        return new if old is None else _delayed(new, old, self._w_new, self._w_old)

    def _linear_blocks(self, index: int, discrete: bool) -> tuple[list, list[str], list[float]]:
        import control as ct

        dt = self.ts if discrete else 0
        # z1 = u, w1 = u(t - delay) drives the ESO prediction; discrete with a fraction f of a sample:
        # z1 = (1 - f) u(k) + f u(k-1) (one state), which the port delays by the whole samples
        delay = self._p("delay", index)
        f = float(np.broadcast_to(self._f, (self.batch_size,))[index]) if discrete else 0.0
        blocks = [ct.summing_junction(["y"], "yfb", dt=dt, name="fb"),
                  ct.summing_junction(["w1"], "ueso", dt=dt, name="ue")]
        if f == 0.0:
            return blocks + [ct.summing_junction(["u"], "zu", dt=dt, name="ucopy")], ["zu"], [delay]
        return blocks + [ct.ss([[0.0]], [[1.0]], [[f]], [[1.0 - f]], dt, inputs=["u"], outputs=["zu"],
                               name="ufrac")], ["zu"], [delay]
