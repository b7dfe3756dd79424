"""PADRC: a Smith predictor in front of the LADRC's observer (paper fig. 3, its ref. [12]).

The ESO's measurement is ``y_fb = y_p + G_m(s) (1 - e^{-l_m s}) u = y_p + y_p' - y_m1``
(docs/controllers.md, "PADRC"), with ``y_p' = G_m u`` the delay-free model output and
``y_m1 = e^{-l_m s} G_m u`` the delayed one, both driven by the *applied*
command. The internal model runs on the same exact simulator as the process
(:class:`papercd.plant.fopdt.DiscreteFOPDT`): ZOH lag and a whole-sample delay
line, so with a perfect model ``y_m1`` equals the process output to the bit.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._jit import inline, py_func
from .._memory import check_allocation
from ..plant.fopdt import FOPDT
from .ladrc import _ADRCCore, _whole_steps

__all__ = ["PADRC", "smith_feedback"]


@inline
def smith_feedback(y, ypm, ym1):
    """The Smith predictor's signal ``y_p' + (y - y_m1)``, in this order: a bit-exact model gives ``y_p'``."""
    return ypm + (y - ym1)


_smith_fb = py_func(smith_feedback)


def _check_model(model: Any) -> FOPDT:
    if not isinstance(model, FOPDT):
        raise TypeError(f"model must be a papercd FOPDT (K_m, T_m, l_m), got {type(model).__name__}")
    return model


def _loops(b: int) -> str:
    return "1 loop" if b == 1 else f"{b} loops"


def check_model_lines(where: str, model: FOPDT, ts: float, batch: int, min_speed: float | None = None) -> None:
    """Refuse, before it is allocated, an internal model whose delay line would not fit in memory.

    The delay line of ``model`` sampled at ``ts`` holds ``floor(delay / ts) + 2``
    rows of ``batch`` floats; a speed-scheduled one (:class:`~papercd.plant.fopdt.TransportDelay`,
    sized for the slowest speed ``min_speed``) three arrays of
    ``ceil(delay / (min_speed ts)) + 4`` rows. The limit is papercd's memory
    limit (:func:`papercd.sim.set_memory_limit`).

    Raises
    ------
    papercd.sim.RunTooLargeError
        A ``ValueError`` naming the parameters that size the line and the estimate.
    """
    steps = float(np.max(model.delay)) / ts  # a float: an absurd delay may exceed any integer type
    if min_speed is None:
        rows = np.floor(steps + 1e-9) + 2.0
        check_allocation(where, rows * batch * 8.0,
                         f"(model.delay / ts + 2) = {rows:.4g} samples x {_loops(batch)} x 8 B",
                         ("model.delay", "ts"))
    else:
        rows = np.ceil(steps / min_speed) + 4.0
        check_allocation(where, 3.0 * rows * batch * 8.0,
                         f"3 arrays of (model.delay / (min_speed ts) + 4) = {rows:.4g} samples x {_loops(batch)} "
                         "x 8 B", ("model.delay", "min_speed", "ts"))


def _model_steps(model: FOPDT, ts: float) -> np.ndarray:
    return _whole_steps("model.delay", model.delay, "ts", ts, "model delay not representable as whole samples")


def _lag_block(model: FOPDT, index: int, ts: float, discrete: bool, out: str):
    """The delay-free model ``G_m``: input ``u``, output ``out`` (the simulator's ``x``, no feedthrough)."""
    import control as ct

    m = model[index] if model.batch_size > 1 else model
    k, t = float(m.gain[0]), float(m.time_constant[0])
    if discrete:
        phi = np.exp(-ts / t)  # the same ZOH coefficients as DiscreteFOPDT
        return ct.ss([[phi]], [[k * (1 - phi)]], [[1.0]], [[0.0]], ts, inputs=["u"], outputs=[out],
                          name="model")
    return ct.ss([[-1 / t]], [[k / t]], [[1.0]], [[0.0]], inputs=["u"], outputs=[out], name="model")


class PADRC(_ADRCCore):
    """Predictive ADRC: LADRC whose observer sees the Smith-predictor signal.

    Parameters
    ----------
    b0, wc, wo : float or array_like
        Input gain estimate, controller and observer bandwidths (rad/s), all ``> 0``.
    model : FOPDT
        Internal model ``K_m / (T_m s + 1) e^{-l_m s}``, may be batched. Its
        delay must be a whole multiple of ``ts`` (the delay line is exact).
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
    model_args = ("model",)
    _sim_names = ("_sim_p", "_sim_m")

    def __init__(self, b0: Any, wc: Any, wo: Any, model: FOPDT, ts: float, u_min: Any = None, u_max: Any = None,
                 *, rate_limit: Any = None, u0: Any = 0.0, y_min: Any = None, y_max: Any = None) -> None:
        self._init_core(b0, wc, wo, ts, u_min, u_max, rate_limit, u0, y_min, y_max)
        self.model = _check_model(model)
        _model_steps(self.model, self.ts)
        self._validate_params()
        self._finish_init()

    def _batch_arrays(self) -> dict[str, Any]:
        m = self.model
        return {**super()._batch_arrays(), "model.gain": m.gain, "model.time_constant": m.time_constant,
                "model.delay": m.delay}

    def _reset_models(self, batch_size: int) -> None:
        m = self.model
        check_model_lines("PADRC()", m, self.ts, batch_size)
        self._sim_p = FOPDT(m.gain, m.time_constant, 0.0).discretize(self.ts, batch_size=batch_size,
                                                                     u0=self._u_last)
        self._sim_m = m.discretize(self.ts, batch_size=batch_size, u0=self._u_last)

    def _feedback(self, y: np.ndarray, update: bool) -> np.ndarray:
        # Outputs are read before the step (they do not depend on u(k)); no state changes here.
        return _smith_fb(y, self._sim_p.output(), self._sim_m.output())

    def _fault_models(self) -> list[np.ndarray]:
        return [self._sim_p.x, self._sim_m.x]

    def _reinit_models(self, bad: np.ndarray, y: np.ndarray, u: np.ndarray) -> None:
        self._sim_p.reinit(bad, u)
        self._sim_m.reinit(bad, u)

    def _advance_models(self, u: np.ndarray) -> np.ndarray:
        self._sim_p.advance(u)
        self._sim_m.advance(u)
        return u

    def _linear_blocks(self, index: int, discrete: bool) -> tuple[list, list[str], list[float]]:
        import control as ct

        dt = self.ts if discrete else 0
        # z1 = y_p' (model output), w1 = y_m1 = y_p'(t - l_m)
        blocks = [_lag_block(self.model, index, self.ts, discrete, "ypm"),
                  ct.summing_junction(["ypm", "y", "-w1"], "yfb", dt=dt, name="fb"),
                  ct.summing_junction(["u"], "ueso", dt=dt, name="ue")]
        m = self.model[index] if self.model.batch_size > 1 else self.model
        return blocks, ["ypm"], [float(m.delay[0])]
