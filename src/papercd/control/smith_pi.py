"""Filtered Smith predictor with a PI primary controller (Normey-Rico & Camacho).

The PI acts on the prediction

    yhat = G_n u + F_r(s) (y - G_n e^{-l_n s} u),     F_r(s) = 1 / (tf s + 1),

so with a perfect model and no disturbance the PI sees the delay-free model
output and the loop behaves like the delay-free PI loop shifted by the dead
time (the Smith property). ``tf = 0`` is the classic Smith predictor;
``tf > 0`` low-passes the model mismatch, which buys robustness against
model error (delay error above all) at the price of slower load rejection.
The mismatch path has unit DC gain, so a model gain error leaves no offset.

The internal model ``G_n e^{-l_n s}`` runs on papercd's exact plant code
(:class:`~papercd.control._model.PredictorModel`, two
:class:`~papercd.plant.fopdt.DiscreteFOPDT`): ``G_n u`` and the delayed
path are two simulators driven by the applied, limited command, the delay
any ``l_n >= 0`` (a fractional number of samples is exact).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._jit import inline, py_func
from .._validation import as_param, named_batch_size
from ..plant.fopdt import FOPDT
from ._model import PredictorModel, fractional_model_port
from .base import Controller, LinearForm
from .pi import PI, pi_bumpless

_pi_bumpless = py_func(pi_bumpless)

__all__ = ["FilteredSmithPI", "SmithModel", "SmithStateMixin", "smith_filter"]


#: the internal model of the Smith controllers: the one shared by every model-based controller
SmithModel = PredictorModel


def finish_init_with_model(ctrl: Controller, model: FOPDT) -> None:
    """``Controller._finish_init`` for a controller whose internal model may be batched.

    The base class sizes the batch from the tuning parameters and limits
    only; a batched model is a batch axis too, so it joins the check here.
    """
    arrays = ctrl._batch_arrays()
    arrays.update({"model.gain": model.gain, "model.time_constant": model.time_constant, "model.delay": model.delay})
    ctrl.batch_size = named_batch_size(arrays)
    ctrl.reset()


class SmithStateMixin:
    """``state()`` / ``load_state()`` that also carry the internal :class:`SmithModel` (``self._smith``).

    Put it before the :class:`~papercd.control.base.Controller` base in the
    class list of a controller that owns a Smith model.
    """

    def _sim_entries(self) -> dict[str, Any]:
        return self._smith.sims()  # type: ignore[attr-defined]


@inline
def smith_filter(mismatch, xf, phi, one_minus_phi):
    """The robustness filter ``F_r`` in the current form: ``phi xf + (1 - phi) (y - y_m1)``."""
    return phi * xf + one_minus_phi * mismatch


_filter = py_func(smith_filter)


class FilteredSmithPI(SmithStateMixin, PI):
    """PI controller inside a filtered Smith predictor.

    ``u = kp e + ki * integral(e)`` with ``e = r - yhat`` and
    ``yhat = G_n u + F_r (y - G_n e^{-l_n s} u)``. The PI part is
    :class:`~papercd.control.pi.PI` itself (forward-Euler integral, tracking
    anti-windup on the applied command); this class only forms ``yhat``.

    Discretisation: the model paths are exact (ZOH lag, the delay line with the exact fractional delay);
    the filter is the step-invariant "current" form
    ``x_k = phi x_{k-1} + (1 - phi) (y_k - y_m1,k)``, ``phi = exp(-ts / tf)``,
    which for ``tf = 0`` passes the mismatch through exactly. The filter
    state starts from the first mismatch sample, so a controller started on
    a plant that is not at the model's steady state does not see a step.

    Parameters
    ----------
    kp : float or array_like
        Proportional gain, ``>= 0``.
    ki : float or array_like
        Integral gain in 1/s, ``>= 0``.
    model : FOPDT
        Process model ``G_n e^{-l_n s}`` (batched or not); ``model.delay`` is
        any ``l_n >= 0`` (fractional samples of ``ts`` are exact).
    ts : float
        Sample time in seconds.
    tf : float or array_like, optional
        Robustness filter time constant ``T_f >= 0`` in seconds. Default
        ``model.delay / 2``: a project choice halfway between the classic
        Smith predictor (0) and the paper's rule ``T_f = l_m`` (section 3.3,
        see :func:`papercd.tuning.paper_rules`); not a Normey-Rico rule.
    u_min, u_max, rate_limit, u0, y_min, y_max
        See :class:`~papercd.control.base.Controller`.

    Examples
    --------
    >>> import papercd as pc
    >>> plant = pc.FOPDT(1.14, 2.43, 8.0)
    >>> c = pc.FilteredSmithPI(kp=1.0, ki=0.41, model=plant, ts=0.1, tf=0.0)
    >>> res = pc.simulate(plant, c, t_end=60, dt=0.1)
    >>> bool(abs(res.y[-1] - 1.0) < 1e-3)
    True
    """

    kind = "filtered_smith_pi"
    model_args = ("model",)
    param_names = ("kp", "ki", "tf")
    state_names = ("integral", "_xf", "_yhat", "_first")
    state_kinds = {"_first": "bool"}

    @classmethod
    def search_space(cls, K: float, T: float, l: float) -> list[tuple[str, float, float]]:
        """``kp`` in ``[0.01, 100] / K``, ``ki`` in ``[0.1 / (K (T + l)), 100 / (K T)]``, ``tf`` in ``[0.02, 10] l``.

        The predictor removes the dead time from the nominal loop, so the primary
        PI may be far more aggressive than a PI on the plant: the upper bounds are
        wide enough that an effort or robustness bound binds, not the box.
        """
        return [("kp", 0.01 / K, 100.0 / K), ("ki", 0.1 / (K * (T + l)), 100.0 / (K * T)),
                ("tf", 0.02 * l, 10.0 * l)]

    def __init__(self, kp: Any, ki: Any, model: FOPDT, ts: float, tf: Any = None, u_min: Any = None,
                 u_max: Any = None, *, rate_limit: Any = None, u0: Any = 0.0, y_min: Any = None, y_max: Any = None) -> None:
        self._smith = SmithModel(model, ts, type(self).__name__)
        self.model = model
        self.tf = 0.5 * model.delay if tf is None else tf
        super().__init__(kp, ki, ts, u_min, u_max, rate_limit=rate_limit, u0=u0, y_min=y_min, y_max=y_max)

    # ----------------------------------------------------------- parameters
    def _validate_params(self) -> None:
        # Own checks first: PI's validation ends by calling _params_changed, which needs tf.
        self.kp = as_param("kp", self.kp, lo=0.0)
        self.tf = as_param("tf", self.tf, lo=0.0)
        super()._validate_params()

    def _params_changed(self) -> None:
        super()._params_changed()
        tf = self.tf
        with np.errstate(divide="ignore"):
            # tf = 0 gives phi = exp(-inf) = 0 exactly: the mismatch passes straight through.
            with np.errstate(over="ignore"):  # a subnormal tf: exp(-inf) = 0, the tf = 0 limit
                self._phi = np.where(tf > 0, np.exp(-self.ts / np.where(tf > 0, tf, 1.0)), 0.0)
        self._one_minus_phi = 1.0 - self._phi

    def _finish_init(self) -> None:
        finish_init_with_model(self, self.model)

    # ---------------------------------------------------------------- loop
    def _reset_states(self, batch_size: int) -> None:
        if self.model.batch_size not in (1, batch_size):
            raise ValueError(f"model batch size {self.model.batch_size} does not match the controller's "
                             f"{batch_size} loops")
        super()._reset_states(batch_size)
        self._smith.reset(batch_size, self._u_last)
        ym, _ = self._smith.outputs()
        self._xf = np.zeros(batch_size)
        self._yhat = ym.copy()
        self._first = True

    def _control(self, r: np.ndarray, y: np.ndarray) -> np.ndarray:
        ym, ym1 = self._smith.outputs()
        mismatch = y - ym1
        if self._first:
            self._xf = mismatch
            self._first = False
        else:
            self._xf = _filter(mismatch, self._xf, self._phi, self._one_minus_phi)
        self._yhat = ym + self._xf
        return super()._control(r, self._yhat)

    def _commit(self, u: np.ndarray) -> None:
        super()._commit(u)
        self._smith.advance(u)

    def _bumpless(self, r: np.ndarray, y: np.ndarray, u: np.ndarray) -> None:
        # PI's rule, applied to the prediction the PI actually saw.
        super()._bumpless(r, self._yhat, u)

    def coefficients(self) -> dict[str, Any]:
        """:meth:`PI.coefficients` and the robustness filter's ``phi``, ``one_minus_phi``."""
        return {**super().coefficients(), "phi": self._phi, "one_minus_phi": self._one_minus_phi}

    def _fault_sum(self, u_raw: np.ndarray) -> np.ndarray:
        return u_raw + self.integral + self._xf + self._smith.free.x + self._smith.delayed.x

    def _recover(self, bad: np.ndarray, r: np.ndarray, y: np.ndarray, u: np.ndarray) -> None:
        # models at the steady state of u, the filter at the steady state of its input, PI's bumpless rule
        self._smith.reinit(bad, u)
        ym, ym1 = self._smith.outputs()
        xf = y - ym1
        yhat = ym + xf
        self._xf = np.where(bad, xf, self._xf)
        self._yhat = np.where(bad, yhat, self._yhat)
        self.integral = np.where(bad, _pi_bumpless(u, r - yhat, self.kp, self.ki, self.ts), self.integral)

    # -------------------------------------------------------------- linear
    def linear_form(self, index: int = 0) -> LinearForm:
        """Delay-free interconnection with the model dead time as a delay port.

        Inputs ``[r, y, w]``, outputs ``[u, z]``; ``z = G_n u`` (the model
        lag's state) and ``w(t) = z(t - l_n)``, so ``w`` is the delayed model
        output. Continuous: PI ``kp + ki/s``, lag ``K/(T s + 1)``, filter
        ``1/(tf s + 1)`` (no state for ``tf = 0``). Discrete: forward-Euler
        PI, ZOH lag and the "current" filter, exactly what :meth:`step` runs;
        for a delay ``(n + f) ts`` with ``f > 0``, ``z`` is the model lag behind
        ``f ts`` (two more states, the modified z-transform) and the port delays
        it by ``n`` samples.
        """
        import control as ct

        kp, ki, tf, ts = self._p("kp", index), self._p("ki", index), self._p("tf", index), self.ts
        km, tm, lm = self._smith.parameters(index)
        # ---- continuous: states [I, xm, (xf)]
        if tf > 0:
            # e = r - xm - xf
            ce = np.array([0.0, -1.0, -1.0])
            de = np.array([1.0, 0.0, 0.0])
        else:
            # e = r - xm - (y - w)
            ce = np.array([0.0, -1.0])
            de = np.array([1.0, -1.0, 1.0])
        nx = ce.size
        cu = kp * ce + np.eye(nx)[0]
        du = kp * de
        a = np.zeros((nx, nx))
        b = np.zeros((nx, 3))
        a[0], b[0] = ki * ce, ki * de  # I' = ki e
        a[1], b[1] = km / tm * cu, km / tm * du  # xm' = (K u - xm)/T
        a[1, 1] -= 1.0 / tm
        if tf > 0:
            a[2, 2] = -1.0 / tf  # xf' = (y - w - xf)/tf
            b[2] = [0.0, 1.0 / tf, -1.0 / tf]
        c = np.vstack([cu, np.eye(nx)[1]])
        d = np.vstack([du, np.zeros(3)])
        cont = ct.ss(a, b, c, d)
        # ---- discrete: states [I, xm, xf_prev]; xf = phi xf_prev + (1 - phi)(y - w)
        phi = float(np.exp(-ts / tf)) if tf > 0 else 0.0
        phim = float(np.exp(-ts / tm))
        cm = km * (1.0 - phim)
        ce = np.array([0.0, -1.0, -phi])
        de = np.array([1.0, -(1.0 - phi), 1.0 - phi])
        cu = kp * ce + np.array([1.0, 0.0, 0.0])
        du = kp * de
        ad = np.zeros((3, 3))
        bd = np.zeros((3, 3))
        ad[0], bd[0] = np.array([1.0, 0.0, 0.0]) + ki * ts * ce, ki * ts * de
        ad[1], bd[1] = cm * cu, cm * du
        ad[1, 1] += phim
        ad[2, 2], bd[2] = phi, [0.0, 1.0 - phi, -(1.0 - phi)]
        cd = np.vstack([cu, [0.0, 1.0, 0.0]])
        dd = np.vstack([du, np.zeros(3)])
        # a fractional model delay: z becomes the lag behind the fraction, the port delays the whole samples
        disc = fractional_model_port(ct.ss(ad, bd, cd, dd, ts), km, tm, lm)
        return LinearForm(cont, disc, (self._smith.port_delay(index),))
