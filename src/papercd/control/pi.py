"""PI controller with anti-windup (the engine's reference controller and the SIMC baseline)."""

from __future__ import annotations

from typing import Any

import numpy as np

from .._jit import inline, py_func
from .._validation import as_param
from .base import Controller, LinearForm

__all__ = ["PI", "pi_law", "pi_track", "pi_bumpless"]


# The PI's arithmetic, once: scalar step functions the compiled kernels inline (papercd.sim.fast,
# papercd.sim.fast_transport) and the class below calls on (B,) arrays; the same bits either way.
@inline
def pi_law(e, integral, kp):
    """The raw command ``kp e + integral``."""
    return kp * e + integral


@inline
def pi_track(u, e, c_track):
    """The integral after the applied command ``u``: tracking anti-windup, ``c_track = ki ts - kp``."""
    return u + c_track * e


@inline
def pi_bumpless(u, e, kp, ki, ts):
    """The integral that makes the next command ``u`` for an unchanged error ``e``."""
    return u - kp * e + ki * ts * e


_law, _track, _bumpless = py_func(pi_law), py_func(pi_track), py_func(pi_bumpless)


class PI(Controller):
    """Discrete PI controller ``u = kp e + ki * integral(e)`` with anti-windup.

    The integral is a forward-Euler sum. Anti-windup is by tracking: after
    limiting, the integrator is set so that it would have produced the
    applied command (back-calculation with tracking time ``ts``), so the
    integral never runs past what the actuator can do.

    Parameters
    ----------
    kp : float or array_like
        Proportional gain (finite; may be 0 for pure I control).
    ki : float or array_like
        Integral gain in 1/s, ``>= 0``.
    ts : float
        Sample time in seconds, ``> 0``.
    u_min, u_max, rate_limit, u0, y_min, y_max
        See :class:`~papercd.control.base.Controller`.

    Examples
    --------
    >>> import papercd as pc
    >>> pi = pc.PI(kp=0.133, ki=0.133 / 2.43, ts=0.1)
    >>> u = pi.step(1.0, 0.0)
    >>> round(u, 3)
    0.133
    """

    kind = "pi"
    param_names = ("kp", "ki")
    state_names = ("integral",)

    @classmethod
    def search_space(cls, K: float, T: float, l: float) -> list[tuple[str, float, float]]:
        """``kp`` in ``[0.01, 10] / K``, ``ki`` in ``[0.1, 10] / (K (T + l))`` (see :meth:`Controller.search_space`)."""
        tau = T + l
        return [("kp", 0.01 / K, 10.0 / K), ("ki", 0.1 / (K * tau), 10.0 / (K * tau))]

    def __init__(self, kp: Any, ki: Any, ts: float, u_min: Any = None, u_max: Any = None, *,
                 rate_limit: Any = None, u0: Any = 0.0, y_min: Any = None, y_max: Any = None) -> None:
        super().__init__(ts, u_min=u_min, u_max=u_max, rate_limit=rate_limit, u0=u0, y_min=y_min, y_max=y_max)
        self.kp, self.ki = kp, ki
        self._validate_params()
        self._finish_init()

    def _validate_params(self) -> None:
        self.kp = as_param("kp", self.kp)
        self.ki = as_param("ki", self.ki, lo=0.0)
        self._params_changed()

    def _reset_states(self, batch_size: int) -> None:
        # Start so that the first command with zero error equals u0 (bumpless start).
        self.integral = np.broadcast_to(self._u_last, (batch_size,)).astype(float).copy()
        self._e = np.zeros(batch_size)

    def _control(self, r: np.ndarray, y: np.ndarray) -> np.ndarray:
        e = r - y
        self._e = e
        return _law(e, self.integral, self.kp)

    def _params_changed(self) -> None:
        self._c_track = self.ki * self.ts - self.kp

    def _commit(self, u: np.ndarray) -> None:
        # Tracking anti-windup: the integrator follows the applied command,
        # integral = u - kp e + ki ts e (equal to integral + ki ts e when unsaturated).
        self.integral = _track(u, self._e, self._c_track)

    def _bumpless(self, r: np.ndarray, y: np.ndarray, u: np.ndarray) -> None:
        self.integral = _bumpless(u, r - y, self.kp, self.ki, self.ts)

    def coefficients(self) -> dict[str, Any]:
        """:meth:`Controller.coefficients` and ``kp``, ``c_track = ki ts - kp``, ``ki``."""
        return {**super().coefficients(), "kp": self.kp, "ki": self.ki, "c_track": self._c_track}

    def _fault_sum(self, u_raw: np.ndarray) -> np.ndarray:
        return u_raw + self.integral

    def _recover(self, bad: np.ndarray, r: np.ndarray, y: np.ndarray, u: np.ndarray) -> None:
        self.integral = np.where(bad, _bumpless(u, r - y, self.kp, self.ki, self.ts), self.integral)

    def linear_form(self, index: int = 0) -> LinearForm:
        """Continuous ``kp + ki/s`` and the discrete forward-Euler PI, inputs ``(r, y)``."""
        import control as ct

        kp, ki, ts = self._p("kp", index), self._p("ki", index), self.ts
        cont = ct.ss([[0.0]], [[1.0, -1.0]], [[ki]], [[kp, -kp]])
        disc = ct.ss([[1.0]], [[ki * ts, -ki * ts]], [[1.0]], [[kp, -kp]], ts)
        return LinearForm(cont, disc)
