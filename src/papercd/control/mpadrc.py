"""M-PADRC: the paper's modified predictive ADRC (fig. 4, eqs. 12-18; docs/controllers.md, "MPADRC").

Signals, all driven by the controller's applied command ``u``::

    y_p'  = G_m(s) u                          delay-free model output
    y_m1  = e^{-l_m s} y_p'                    delayed model output
    W(s)  = (2 p_m - 2) / (l_m s + 2 p_m)      = P_m / (1 + P_m)
    y_m2  = y_m1 + W(s) (y_p' - y_m1)          weighted model output
    y_d   = (y_p - y_m1) / (T_f s + 1)         filtered model mismatch
    y_fb  = y_m2 + y_d                         the LESO's measurement   (feedback="filtered")

or the literal eq. (14), ``y_fb = y_p + W(s) (y_p' - y_p)`` (``feedback="weighted"``,
no ``y_m1`` and no ``T_f``). With a matched model ``y_fb = G_m [e^{-l s} + W (1 -
e^{-l s})] u``, which is ``G_m (2 p_m - l s) / (2 p_m + l s) u`` when ``e^{-l s}``
is replaced by its first-order Pade approximant: the dead time the ESO sees is
cut to ``l_m / p_m`` (eq. 15, :attr:`MPADRC.effective_delay`).

Discretisation of ``W`` and of the ``T_f`` filter: a first-order lag
``g / (tau s + 1)`` runs in the "current" step-invariant form
``x_k = phi x_{k-1} + (1 - phi) g in_k`` with ``phi = exp(-ts / tau)``. Its
output answers the input of the same sample, and the limit cases are exact,
not approximate: ``p_m = 1`` gives ``g = 0`` so ``W = 0`` to the bit (plain
LADRC on ``y_p``), and ``T_f = 0`` gives ``phi = 0`` so ``y_d = y_p - y_m1``
exactly (PADRC as ``p_m -> inf``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .._jit import inline, py_func
from .._validation import as_param, check_scalar_positive
from ..plant.fopdt import FOPDT
from .base import LinearForm
from .ladrc import _ADRCCore
from ._model import PredictorModel, check_model, fractional_model_block, model_lag_block

__all__ = ["MPADRC", "FEEDBACK_READINGS", "feedback_filtered", "feedback_weighted", "filters_start_filtered",
           "filters_start_weighted"]

#: The two readings of the paper's feedback signal (docs/controllers.md, "The two readings of M-PADRC").
FEEDBACK_READINGS = ("filtered", "weighted")


# The feedback signal's arithmetic, once: scalar step functions the compiled kernels inline
# (papercd.sim.fast, papercd.sim.fast_transport) and MPADRC calls on (B,) arrays.
@inline
def feedback_filtered(y, ypm, ym1, xw, xd, phw, cw, phd, cd):
    """``(y_fb, xw, xd)`` of the filtered reading: ``y_m1 + W (y_p' - y_m1) + F (y - y_m1)``, both lags stepped."""
    dw = ypm - ym1
    dd = y - ym1
    xw = phw * xw + cw * dw
    xd = phd * xd + cd * dd
    return ym1 + xw + xd, xw, xd


@inline
def feedback_weighted(y, ypm, xw, phw, cw):
    """``(y_fb, xw)`` of the weighted reading (eq. 14): ``y + W (y_p' - y)``, the lag stepped."""
    dw = ypm - y
    xw = phw * xw + cw * dw
    return y + xw, xw


@inline
def filters_start_filtered(y, ypm, ym1, gw):
    """``(xw, xd)`` at the steady state of their first inputs (the first sample, a recovery)."""
    return gw * (ypm - ym1), y - ym1


@inline
def filters_start_weighted(y, ypm, gw):
    """``xw`` of the weighted reading at the steady state of its first input."""
    return gw * (ypm - y)


_fb_f, _fb_w, _start_f, _start_w = (py_func(f) for f in (feedback_filtered, feedback_weighted, filters_start_filtered,
                                                        filters_start_weighted))


def _current_form(tau: np.ndarray, gain: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """``(phi, (1 - phi) g)`` of ``g / (tau s + 1)`` in the current form; ``tau = 0`` is the static gain."""
    pos = tau > 0
    with np.errstate(over="ignore"):  # a tiny tau gives -ts/tau = -inf and phi = 0, the right limit
        phi = np.where(pos, np.exp(-ts / np.where(pos, tau, 1.0)), 0.0)
    return phi, (1.0 - phi) * gain


def _w_rate(delay: np.ndarray, pm: np.ndarray, ts: float) -> np.ndarray:
    """``-ts / tau_W`` at nominal speed, ``tau_W = l_m / (2 p_m)``; ``-inf`` (static W) for ``l_m = 0``."""
    pos = delay > 0
    with np.errstate(over="ignore"):  # a tiny delay gives -inf: W is then static, the right limit
        return np.where(pos, -2.0 * pm * ts / np.where(pos, delay, 1.0), -np.inf)


def _filter_block(tau: float, gain: float, ts: float, discrete: bool, inp: str, out: str, name: str):
    """python-control block of ``g / (tau s + 1)``, discretised exactly as the step code runs it."""
    import control as ct

    if discrete:
        phi, c = (float(v[0]) for v in _current_form(np.array([tau]), np.array([gain]), ts))
        # state = x_{k-1}; output x_k = phi x_{k-1} + c in_k; next state x_k
        return ct.ss([[phi]], [[c]], [[phi]], [[c]], ts, inputs=[inp], outputs=[out], name=name)
    if tau > 0:
        return ct.ss([[-1 / tau]], [[gain / tau]], [[1.0]], [[0.0]], inputs=[inp], outputs=[out], name=name)
    return ct.ss(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[gain]], inputs=[inp],
                      outputs=[out], name=name)


class MPADRC(_ADRCCore):
    """Modified predictive ADRC, the paper's controller (docs/controllers.md, "MPADRC").

    Parameters
    ----------
    b0, wc, wo : float or array_like
        Input gain estimate, controller and observer bandwidths (rad/s), all ``> 0``.
    model : FOPDT
        Internal model ``K_m / (T_m s + 1) e^{-l_m s}``, may be batched; its
        delay is any ``l_m >= 0`` (a fractional number of samples of ``ts`` is
        simulated exactly, so a scan-rate controller takes an 8 s delay at 20 s scans).
    pm : float or array_like
        Pade parameter ``p_m >= 1`` (``1``: plain ADRC; large: PADRC).
    tf : float or array_like
        Mismatch filter time constant ``T_f >= 0`` in seconds (the paper's
        "filter coefficient ``T_m``"). Unused by ``feedback="weighted"``.
    ts : float
        Sample time in seconds, ``> 0``.
    feedback : {"filtered", "weighted"}
        Which reading of the feedback signal (module docstring).
    speed_scheduled : bool
        If true, :attr:`uses_speed` is set: the engine passes the measured
        relative machine speed ``v`` to :meth:`set_speed` every sample, the
        delayed model follows transport (a position-indexed delay line, as
        the process: its delay is ``l_m / v(t)`` following the material) and
        ``W``'s time constant ``l_m / (2 p_m)`` uses the current delay ``l_m / v``.
    u_min, u_max, rate_limit, u0, y_min, y_max
        See :class:`~papercd.control.base.Controller`.
    min_speed : float
        Slowest relative speed the transport delay line is sized for
        (``speed_scheduled`` only; default 0.5). A slower speed raises.

    Examples
    --------
    >>> import papercd as pc
    >>> c = pc.MPADRC(b0=0.94, wc=0.3, wo=1.0, model=pc.FOPDT(1.14, 2.43, 8.0), pm=4, tf=8, ts=0.1)
    >>> float(c.effective_delay[0])
    2.0
    """

    kind = "mpadrc"
    model_args = ("model",)
    param_names = ("b0", "wc", "wo", "pm", "tf")
    state_names = _ADRCCore.state_names + ("_xw", "_xd", "_speed")
    state_kinds = {**_ADRCCore.state_kinds, "_speed": "speed"}

    @classmethod
    def search_space(cls, K: float, T: float, l: float) -> list[tuple[str, float, float]]:
        """The ADRC box (:meth:`LADRC.search_space`), ``pm`` in ``[1, 1000]`` and ``tf`` in ``[0.02, 10] l``.

        ``pm = 1000`` stands for ``pm -> inf``: ``W``'s pole ``2 pm / l_m`` is then above
        the Nyquist frequency of any sample time longer than ``pi l_m / 2000`` (0.013 s
        for 8 s) and ``W = (pm - 1) / pm`` is 1 to 0.1 %: M-PADRC there is PADRC with the
        ``tf`` filter on the model mismatch, a limit the tuner may choose.
        """
        return super().search_space(K, T, l) + [("pm", 1.0, 1000.0), ("tf", 0.02 * l, 10.0 * l)]
    _sim_names = ("_sim_p", "_sim_m")

    def __init__(self, b0: Any, wc: Any, wo: Any, model: FOPDT, pm: Any, tf: Any, ts: float,
                 feedback: str = "filtered", speed_scheduled: bool = False, u_min: Any = None, u_max: Any = None,
                 *, rate_limit: Any = None, u0: Any = 0.0, min_speed: float = 0.5, y_min: Any = None,
                 y_max: Any = None) -> None:
        self._init_core(b0, wc, wo, ts, u_min, u_max, rate_limit, u0, y_min, y_max)
        if feedback not in FEEDBACK_READINGS:
            raise ValueError(f"feedback must be one of {', '.join(repr(f) for f in FEEDBACK_READINGS)}, "
                             f"got {feedback!r}")
        self.feedback = feedback
        self._filtered = feedback == "filtered"
        if not isinstance(speed_scheduled, (bool, np.bool_)):
            raise TypeError(f"speed_scheduled must be True or False, got {speed_scheduled!r}")
        self.speed_scheduled = bool(speed_scheduled)
        # Instance attribute shadows the class default: the engine then calls set_speed() each sample.
        self.uses_speed = self.speed_scheduled
        self.min_speed = check_scalar_positive("min_speed", min_speed)
        self.model = check_model(model)
        self._line = PredictorModel(self.model, self.ts, "MPADRC")
        self.pm, self.tf = pm, tf
        self._speed: Any = 1.0
        self._validate_params()
        self._finish_init()

    # ------------------------------------------------------------ parameters
    def _validate_params(self) -> None:
        super()._validate_params()
        self.pm = as_param("pm", self.pm, lo=1.0)
        self.tf = as_param("tf", self.tf, lo=0.0)

    def _params_changed(self) -> None:
        super()._params_changed()
        self._gw = (self.pm - 1.0) / self.pm
        self._w_rate = _w_rate(self.model.delay, self.pm, self.ts)
        self._phd, self._cd = _current_form(self.tf, np.ones(1), self.ts)
        self._update_w()

    def _update_w(self) -> None:
        # W = g / (tau s + 1), g = (pm - 1) / pm, tau = (l_m / v) / (2 pm): phi = exp(rate v) with
        # rate = -2 pm ts / l_m precomputed, so a speed change costs two array operations
        self._phw = np.exp(self._w_rate * self._speed)
        self._cw = (1.0 - self._phw) * self._gw

    def _batch_arrays(self) -> dict[str, Any]:
        m = self.model
        return {**super()._batch_arrays(), "model.gain": m.gain, "model.time_constant": m.time_constant,
                "model.delay": m.delay}

    @property
    def effective_delay(self) -> np.ndarray:
        """Dead time the ESO sees with a matched model, ``l_m / (p_m v)`` (paper eq. 15), shape ``(B,)``."""
        return np.broadcast_to(self.model.delay / (self.pm * self._speed), (self.batch_size,)).copy()

    def set_speed(self, speed: Any) -> None:
        """Receive the measured relative machine speed (used only when ``speed_scheduled``)."""
        if not self.speed_scheduled:
            return
        if np.ndim(speed) == 0:
            v: Any = float(speed)
            if isinstance(self._speed, float) and v == self._speed:
                return  # unchanged: nothing to recompute (the common case)
            ok = math.isfinite(v) and v > 0
        else:
            v = np.asarray(speed, dtype=float)
            ok = bool(np.all(np.isfinite(v)) and np.all(v > 0))
        if not ok:
            raise ValueError(f"speed must be finite and in (0, inf) (relative to nominal), got {speed!r}")
        if self._filtered and np.any(np.asarray(v) < min(1.0, self.min_speed) * (1 - 1e-12)):
            # refuse before any state changes: the delay line cannot hold material this slow
            raise ValueError(f"speed {float(np.min(v)):g} is below min_speed={self.min_speed:g}, the slowest "
                             "speed the model's delay line was sized for")
        self._speed = v
        self._update_w()

    # ------------------------------------------------------------ internal models
    def _reset_models(self, batch_size: int) -> None:
        self._speed = 1.0
        self._update_w()
        if self._line.model is not self.model:  # the model was replaced: the line follows it
            self._line = PredictorModel(check_model(self.model), self.ts, "MPADRC")
        # the literal eq. (14) has no delayed model; speed scheduled: a position-indexed delay line
        # (TransportDelay inside DiscreteFOPDT), sized for min_speed
        self._sim_p, self._sim_m = self._line.reset(
            batch_size, self._u_last, delayed=self._filtered,
            min_speed=min(1.0, self.min_speed) if self.speed_scheduled else None)
        self._xw = np.zeros(batch_size)
        self._xd = np.zeros(batch_size)

    def _feedback(self, y: np.ndarray, update: bool) -> np.ndarray:
        ypm = self._sim_p.output()
        if self._filtered:
            ym1 = self._sim_m.output()
            xw, xd = self._xw, self._xd
            if update and not self._started:
                # first sample: filters at the steady state of their first input (no start-up transient)
                xw, xd = _start_f(y, ypm, ym1, self._gw)
            yfb, xw, xd = _fb_f(y, ypm, ym1, xw, xd, self._phw, self._cw, self._phd, self._cd)
            if update:
                self._xw = xw
                self._xd = xd
            return yfb
        xw = self._xw
        if update and not self._started:
            xw = _start_w(y, ypm, self._gw)
        yfb, xw = _fb_w(y, ypm, xw, self._phw, self._cw)
        if update:
            self._xw = xw
        return yfb

    def coefficients(self) -> dict[str, Any]:
        """:meth:`_ADRCCore.coefficients` and the filters': ``gw = (p_m - 1) / p_m``, ``W``'s ``phw``, ``cw`` (at the
        current speed) and ``w_rate = -ts / tau_W`` at nominal speed, the mismatch filter's ``phd``, ``cd``."""
        return {**super().coefficients(), "gw": self._gw, "phw": self._phw, "cw": self._cw, "w_rate": self._w_rate,
                "phd": self._phd, "cd": self._cd}

    def _fault_models(self) -> list[np.ndarray]:
        models = [self._sim_p.x] if self._sim_m is None else [self._sim_p.x, self._sim_m.x]
        return models + [self._xw, self._xd]

    def _reinit_models(self, bad: np.ndarray, y: np.ndarray, u: np.ndarray) -> None:
        self._sim_p.reinit(bad, u)
        if self._filtered:
            self._sim_m.reinit(bad, u)
            xw, xd = _start_f(y, self._sim_p.x, self._sim_m.x, self._gw)
            self._xw = np.where(bad, xw, self._xw)
            self._xd = np.where(bad, xd, self._xd)
        else:
            self._xw = np.where(bad, _start_w(y, self._sim_p.x, self._gw), self._xw)

    def _advance_models(self, u: np.ndarray) -> np.ndarray:
        self._line.advance(u, self._speed if self.speed_scheduled else None)
        return u

    # ------------------------------------------------------------ analysis
    def _linear_blocks(self, index: int, discrete: bool) -> tuple[list, list[str], list[float]]:
        import control as ct

        dt = self.ts if discrete else 0
        m = self.model[index] if self.model.batch_size > 1 else self.model
        v = float(np.broadcast_to(self._speed, (self.batch_size,))[index])
        lm = float(m.delay[0]) / v
        pm, tf = self._p("pm", index), self._p("tf", index)
        if discrete:  # exactly the coefficients the step uses
            phw = float(np.broadcast_to(self._phw, (self.batch_size,))[index])
            cw = float(np.broadcast_to(self._cw, (self.batch_size,))[index])
            w = ct.ss([[phw]], [[cw]], [[phw]], [[cw]], self.ts, inputs=["dw"], outputs=["xw"], name="W")
        else:
            w = _filter_block(lm / (2 * pm), (pm - 1) / pm, self.ts, False, "dw", "xw", "W")
        blocks = [model_lag_block(self.model, index, self.ts, discrete, "ypm"), w,
                  ct.summing_junction(["u"], "ueso", dt=dt, name="ue")]
        if self._filtered:
            blocks += [ct.summing_junction(["ypm", "-w1"], "dw", dt=dt, name="sw"),
                       ct.summing_junction(["y", "-w1"], "dd", dt=dt, name="sd"),
                       _filter_block(tf, 1.0, self.ts, discrete, "dd", "xd", "F"),
                       ct.summing_junction(["w1", "xw", "xd"], "yfb", dt=dt, name="fb")]
            # discrete: z1 is the lag behind the fraction of l_m (the port delays the whole samples)
            frac = fractional_model_block(float(m.gain[0]), float(m.time_constant[0]), lm, self.ts, "ym1f") \
                if discrete else None
            return (blocks, ["ypm"], [lm]) if frac is None else (blocks + [frac], ["ym1f"], [lm])
        blocks += [ct.summing_junction(["ypm", "-y"], "dw", dt=dt, name="sw"),
                   ct.summing_junction(["y", "xw"], "yfb", dt=dt, name="fb")]
        return blocks, [], []

    def linear_form(self, index: int = 0) -> LinearForm:
        """Linear structure of loop ``index`` (at the current speed when ``speed_scheduled``).

        Inputs ``[r, y, w1]``, outputs ``[u, z1]`` with ``z1 = y_p'`` and
        ``w1 = y_m1 = z1(t - l_m)`` for ``feedback="filtered"``; inputs
        ``[r, y]``, output ``[u]`` for ``"weighted"``.
        """
        return super().linear_form(index)

    def feedback_signal_response(self, t_end: float, *, dt: float | None = None, plant: FOPDT | None = None,
                                 index: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Open-loop response of the ESO's measurement ``y_fb`` to a unit step of ``u`` at ``t = 0``.

        The feedback path of loop ``index`` (internal models and filters,
        discretised at ``dt``) is driven by ``u = 1`` and by the output of
        ``plant`` (default: the model itself, so ``y_p = y_m1`` and
        ``y_d = 0``), from rest, at nominal speed. This is the signal whose
        dead time eq. (15) says is cut to ``l_m / p_m``.

        Parameters
        ----------
        t_end : float
            Length of the response in seconds.
        dt : float, optional
            Step (default ``ts``).
        plant : FOPDT, optional
            Process producing ``y_p`` (single plant).
        index : int
            Which loop's parameters to use.

        Returns
        -------
        tuple of numpy.ndarray
            Times ``t`` and ``y_fb(t)``, sampled at ``dt``.
        """
        dt = self.ts if dt is None else check_scalar_positive("dt", dt)
        m = self.model[index] if self.model.batch_size > 1 else self.model
        clone = MPADRC(self._p("b0", index), self._p("wc", index), self._p("wo", index), m, self._p("pm", index),
                       self._p("tf", index), dt, feedback=self.feedback)
        proc = (m if plant is None else check_model(plant)).discretize(dt)
        n = int(round(float(t_end) / dt))
        if n < 1 or abs(n * dt - float(t_end)) > 1e-9 * max(1.0, float(t_end)):
            raise ValueError(f"t_end={t_end!r} must be a positive whole multiple of dt={dt!r}")
        t = dt * np.arange(n + 1)
        out = np.empty(t.size)
        u = np.ones(1)
        clone._started = True  # at rest: all internal states are zero
        for k in range(t.size):
            out[k] = clone._feedback(proc.output(), True)[0]
            clone._advance_models(u)
            proc.advance(u)
        return t, out
