"""The observer record of a run: an ADRC controller's ESO estimates and the total disturbance they estimate.

``simulate(..., observer=True)`` records, at every step, what the
controller's extended state observer computed at its last sample
(:meth:`papercd.control.base.Controller.observer_record`): the estimates
``z1 .. z_{n+1}`` the control law used (``z_{n+1}`` estimates the total
disturbance ``f`` of the ESO's model ``y_fb^(n) = f + b0 u_eso``), the ESO's
measurement ``y_fb`` and the input ``u_eso`` of its prediction. The values
are held between samples, and are NaN before the run's first sample.

The *true* total disturbance is known from the same record, without the
plant: by the definition ``f = y_fb^(n) - b0 u_eso``, and ``u_eso`` being held
over each sample interval,

* order 1: ``(y_fb(k+1) - y_fb(k)) / ts - b0 u_eso(k)`` is exactly the mean of
  ``f`` over ``[t_k, t_k + ts)``;
* order 2: ``(y_fb(k+1) - 2 y_fb(k) + y_fb(k-1)) / ts^2 - b0 (u_eso(k-1) +
  u_eso(k)) / 2`` is exactly the mean of ``f`` over ``[t_k - ts, t_k + ts)``
  weighted by the triangle ``1 - |t - t_k| / ts`` (a jump of ``u`` makes
  ``y''`` jump, and a derivative of a held input is a Dirac pulse; the
  average spreads it over one sample).

Both are exact averages of the true ``f``, not approximations, so an ESO
estimate converging to them converges to ``f``. Measurement noise is part of
``y_fb`` (the ESO cannot tell it from the process) and is differentiated with
it: compare on a noise-free run.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["ObserverRecord", "total_disturbance"]


@dataclass
class ObserverRecord:
    """The observer rows of a run, one value per step and loop.

    Attributes
    ----------
    values : numpy.ndarray
        Shape ``(N, B, n + 3)``: ``z1 .. z_{n+1}``, ``y_fb``, ``u_eso`` per step
        and loop (held between samples, NaN before the first).
    names : tuple of str
        Names of the estimates, ``("z1", "z2")`` or ``("z1", "z2", "z3")``.
    b0 : numpy.ndarray
        The controller's input gain per loop, shape ``(B,)``.
    samples : numpy.ndarray
        Indices of the steps at which the controller sampled.
    ts : float
        Controller sample time.
    """

    values: np.ndarray
    names: tuple[str, ...]
    b0: np.ndarray
    samples: np.ndarray
    ts: float

    @property
    def order(self) -> int:
        """Order ``n`` of the ESO's model (number of estimates minus one)."""
        return len(self.names) - 1

    def loop(self, i: int) -> "ObserverRecord":
        """The record of loop ``i`` alone (batch axis of length 1)."""
        return ObserverRecord(self.values[:, i:i + 1].copy(), self.names, self.b0[i:i + 1].copy(), self.samples,
                              self.ts)


def total_disturbance(rec: ObserverRecord) -> np.ndarray:
    """The true total disturbance of the ESO's model, per step and loop, shape ``(N, B)`` (module docstring).

    Each sample interval's exact average of ``f = y_fb^(n) - b0 u_eso``, held
    over the interval; NaN where it needs a sample outside the run.

    Parameters
    ----------
    rec : ObserverRecord
        The run's observer record (``SimResult.observer``).

    Returns
    -------
    numpy.ndarray
    """
    v = rec.values
    n = rec.order
    yfb, ue = v[:, :, n + 1], v[:, :, n + 2]
    s = rec.samples
    out = np.full(v.shape[:2], np.nan)
    if s.size < 2:
        return out
    ys, us = yfb[s], ue[s]
    ts = rec.ts
    f = np.full(ys.shape, np.nan)
    with np.errstate(invalid="ignore"):
        if n == 1:
            f[:-1] = (ys[1:] - ys[:-1]) / ts - rec.b0 * us[:-1]
        else:
            f[1:-1] = (ys[2:] - 2.0 * ys[1:-1] + ys[:-2]) / (ts * ts) - rec.b0 * (us[:-2] + us[1:-1]) * 0.5
    # hold each sample's value until the next sample (rows before the first sample stay NaN)
    idx = np.searchsorted(s, np.arange(v.shape[0]), side="right") - 1
    ok = idx >= 0
    out[ok] = f[idx[ok]]
    return out


def _as_b0(controller: Any, batch: int) -> np.ndarray:
    return np.broadcast_to(np.asarray(controller.b0, dtype=float), (batch,)).copy()
