"""First-order linear ADRC (paper eqs. 1-7) and the ESO core the predictive variants share.

The discrete form (docs/controllers.md, "LADRC"):
zero-order-hold model of the extended plant and a *current* observer, i.e. the
observer is corrected with ``y(k)`` before ``u(k)`` is computed::

    Ad = [[1, ts], [0, 1]],  Bd = [b0 ts, 0]^T,  C = [1, 0]
    beta = exp(-wo ts),  l = [1 - beta^2, (1 - beta)^2 / ts]^T
    xhat(k) = xpred(k) + l (y_fb(k) - xpred1(k))                  (correction)
    u(k)    = (wc (r(k) - xhat1(k)) - xhat2(k)) / b0              (control law)
    xpred(k+1) = Ad xhat(k) + Bd u_eso(k)                          (prediction)

which is ``xhat(k) = (Ad - l C Ad) xhat(k-1) + (Bd - l C Bd) u(k-1) + l y(k)``
written in two halves. ``Ad`` and ``Bd`` are the exact ZOH of the continuous
extended plant (``e^{A ts} B = B`` because ``A B = 0``), and ``l`` places both
observer poles at ``beta``, the image of the continuous ``-wo``.

The four ADRC controllers differ only in two signals, so :class:`_ADRCCore`
holds the ESO and the control law and a subclass supplies

* ``_feedback(y, update)``: the ESO's measurement ``y_fb`` built from the
  plant output (``y`` itself for LADRC, a Smith-predictor signal for PADRC,
  the weighted/filtered signal for M-PADRC), and
* ``_advance_models(u)``: propagate internal models with the *applied*
  command and return the input the ESO's prediction uses (``u`` itself, or
  ``u(k - n)`` for the delayed-input ADRC).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._jit import inline, py_func
from .._validation import TINY, as_param, check_positive
from .base import Controller, LinearForm

__all__ = ["LADRC", "eso_correct", "eso_law", "eso_predict", "eso_bumpless", "eso_start"]

# The ESO's arithmetic, once: scalar step functions the compiled kernels inline (papercd.sim.fast,
# papercd.sim.fast_transport) and _ADRCCore calls on (B,) arrays; the same bits either way.
@inline
def eso_correct(yfb, xp1, xp2, l1, l2):
    """The current observer's correction with ``y_fb(k)``: ``(z1, z2)``."""
    e = yfb - xp1
    return xp1 + l1 * e, xp2 + l2 * e


@inline
def eso_law(r, z1, z2, kr, k2):
    """The control law ``(wc (r - z1) - z2) / b0``, as ``kr (r - z1) - k2 z2``."""
    return kr * (r - z1) - k2 * z2


@inline
def eso_predict(z1, z2, ue, ts, b0ts):
    """The predicted ``xhat1(k+1)`` from the applied (or delayed) command ``ue``; ``xhat2(k+1) = z2``."""
    return z1 + ts * z2 + b0ts * ue


@inline
def eso_bumpless(r, yfb, u, wc, b0):
    """The predicted ``xhat2`` that makes the next command ``u`` (``xhat1 = y_fb``, an unchanged measurement)."""
    return wc * (r - yfb) - b0 * u


@inline
def eso_start(u, b0):
    """``xhat2`` at the first sample, ``-b0 u``: the observer takes over from a manual command ``u`` without a kick."""
    return -b0 * u


_correct, _law, _predict, _bumpless_x2, _start_x2 = (py_func(f) for f in (eso_correct, eso_law, eso_predict,
                                                                         eso_bumpless, eso_start))


class _ADRCCore(Controller):
    """Discrete first-order LESO plus state-error-feedback law (shared by all ADRC variants).

    Subclasses call :meth:`_init_core` from ``__init__`` and override
    :meth:`_feedback`, :meth:`_advance_models`, :meth:`_reset_models` and
    :meth:`_linear_blocks` as needed.
    """

    param_names = ("b0", "wc", "wo")
    observer_names = ("z1", "z2")

    @classmethod
    def search_space(cls, K: float, T: float, l: float) -> list[tuple[str, float, float]]:
        """``b0`` in ``[0.1, 50] K / T``, ``wc`` in ``[0.1 / (T + l), 20 / T]``, ``ko = wo / wc`` in ``[0.01, 100]``.

        The ADRC rule ``wo = 2..10 wc`` is a rule of thumb, not a constraint:
        tuned for robustness the observer may be slower than the loop (``ko < 1``:
        as ``wc`` grows the controller tends to a PI with ``kp = 2 wo / b0``,
        ``ki = wo^2 / b0``) or deadbeat (``exp(-wo ts) ~ 0``, beyond which a larger
        ``wo`` changes nothing). ``wc >= 0.1 / (T + l)`` excludes loops ten times
        slower than the process; ``20 / T`` and ``50 K / T`` are far beyond what a
        robust loop on a process with dead time uses, so that a constraint binds,
        not the box. See :meth:`Controller.search_space`.
        """
        b = K / T
        return [("b0", 0.1 * b, 50.0 * b), ("wc", 0.1 / (T + l), 20.0 / T), ("ko", 0.01, 100.0)]

    # _xp1, _xp2: the ESO's predicted state for the next sample; _started: the
    # observer has been initialised from the first measurement.
    state_names = ("_xp1", "_xp2", "_started")
    state_kinds = {"_started": "bool"}

    def _init_core(self, b0: Any, wc: Any, wo: Any, ts: float, u_min: Any, u_max: Any, rate_limit: Any,
                   u0: Any, y_min: Any = None, y_max: Any = None) -> None:
        Controller.__init__(self, ts, u_min=u_min, u_max=u_max, rate_limit=rate_limit, u0=u0, y_min=y_min,
                            y_max=y_max)
        self.b0, self.wc, self.wo = b0, wc, wo

    # ------------------------------------------------------------ parameters
    def _validate_params(self) -> None:
        # b0 is divided by: at least TINY, so that 1 / b0 and wc / b0 stay finite
        self.b0 = as_param("b0", self.b0, lo=TINY)
        self.wc = check_positive("wc", self.wc)
        self.wo = check_positive("wo", self.wo)

    def _params_changed(self) -> None:
        ts = self.ts
        beta = np.exp(-self.wo * ts)
        self._l1 = 1.0 - beta * beta
        self._l2 = (1.0 - beta) ** 2 / ts
        # u = kr (r - z1) - k2 z2 with kr = wc / b0, k2 = 1 / b0: fewer array ops per step
        self._kr = self.wc / self.b0
        self._k2 = 1.0 / self.b0
        self._b0ts = self.b0 * ts
        for what, v in (("wc / b0", self._kr), ("1 / b0", self._k2), ("b0 ts", self._b0ts),
                        ("(1 - exp(-wo ts))^2 / ts", self._l2)):
            if not np.all(np.isfinite(v)):
                raise ValueError(f"b0, wc, wo and ts={ts!r} give a non-finite coefficient {what}: "
                                 f"b0={self.b0.tolist()[:5]}, wc={self.wc.tolist()[:5]}")

    # ------------------------------------------------------------ state
    def _reset_states(self, batch_size: int) -> None:
        self._xp1 = np.zeros(batch_size)
        self._xp2 = np.zeros(batch_size)
        self._z1 = np.zeros(batch_size)
        self._z2 = np.zeros(batch_size)
        self._yfb = self._ue = np.full(batch_size, np.nan)  # for observer_record(): no sample yet
        self._started = False
        self._reset_models(batch_size)

    def _reset_models(self, batch_size: int) -> None:
        """Reset internal models and filters (subclass hook)."""

    def _start(self, yfb: np.ndarray) -> None:
        # First sample: take over from u0 as from a manual operator, xhat = [y_fb, -b0 u0]
        # (bumpless initialisation), so switching on never kicks the process.
        b = self.batch_size
        self._xp1 = np.array(np.broadcast_to(yfb, (b,)), dtype=float)
        self._xp2 = np.broadcast_to(_start_x2(self._u_last, self.b0), (b,)).astype(float)
        self._started = True

    # ------------------------------------------------------------ save / restore
    #: attributes holding internal-model simulators (``DiscreteFOPDT``), saved through their own state()
    _sim_names: tuple[str, ...] = ()

    def _sim_entries(self) -> dict[str, Any]:
        return {name: getattr(self, name, None) for name in self._sim_names}

    def _state_loaded(self) -> None:
        self._params_changed()  # coefficients that depend on saved state (the speed) follow it

    # ------------------------------------------------------------ hooks
    def _feedback(self, y: np.ndarray, update: bool) -> np.ndarray:
        """The ESO's measurement ``y_fb(k)``; ``update=False`` must not change any state."""
        return y

    def _advance_models(self, u: np.ndarray) -> np.ndarray:
        """Propagate internal models with the applied ``u(k)``; return the ESO prediction's input."""
        return u

    # ------------------------------------------------------------ the step
    def _control(self, r: np.ndarray, y: np.ndarray) -> np.ndarray:
        yfb = self._feedback(y, True)
        if not self._started:
            self._start(yfb)
        z1, z2 = _correct(yfb, self._xp1, self._xp2, self._l1, self._l2)
        self._z1 = z1
        self._z2 = z2
        self._yfb = yfb
        return _law(r, z1, z2, self._kr, self._k2)

    def _commit(self, u: np.ndarray) -> None:
        ue = self._advance_models(u)
        self._ue = ue
        # Prediction with the applied (limited) command: observer anti-windup.
        z2 = self._z2
        self._xp1 = _predict(self._z1, z2, ue, self.ts, self._b0ts)
        self._xp2 = z2

    def _bumpless(self, r: np.ndarray, y: np.ndarray, u: np.ndarray) -> None:
        """Set the ESO so that the next command equals ``u`` (exact, for an unchanged measurement).

        The predicted state becomes ``z1 = y_fb`` (the measurement signal the
        next sample will compute from ``y``, so the correction is zero) and
        ``z2 = wc (r - z1) - b0 u``, which makes the control law return ``u``.
        With ``r = y`` this is ``xhat = [y, -b0 u]``, the start rule.
        """
        if not self._started:
            return  # the first sample initialises from the measurement anyway
        b = self.batch_size
        yfb = np.array(np.broadcast_to(self._feedback(y, False), (b,)), dtype=float)
        self._xp1 = yfb
        self._xp2 = np.broadcast_to(_bumpless_x2(r, yfb, u, self.wc, self.b0), (b,)).astype(float)

    def coefficients(self) -> dict[str, Any]:
        """:meth:`Controller.coefficients` and ``b0``, ``wc``, the observer gains ``l1``, ``l2`` and ``kr = wc / b0``,
        ``k2 = 1 / b0``, ``b0ts = b0 ts``."""
        return {**super().coefficients(), "b0": self.b0, "wc": self.wc, "l1": self._l1, "l2": self._l2, "kr": self._kr,
                "k2": self._k2, "b0ts": self._b0ts}

    # ------------------------------------------------------------ fault check
    def _fault_models(self) -> list[np.ndarray]:
        """Internal model outputs and filter states that the fault check adds, in the kernels' order."""
        return []

    def _fault_sum(self, u_raw: np.ndarray) -> np.ndarray:
        total = u_raw + self._xp1 + self._xp2
        for v in self._fault_models():
            total = total + v
        return total

    def _reinit_models(self, bad: np.ndarray, y: np.ndarray, u: np.ndarray) -> None:
        """Internal models and filters of the loops ``bad`` at the steady state of ``u`` (subclass hook)."""

    def _recover(self, bad: np.ndarray, r: np.ndarray, y: np.ndarray, u: np.ndarray) -> None:
        # models at the steady state of the applied command, then the bumpless ESO of _bumpless
        self._reinit_models(bad, y, u)
        yfb = self._feedback(y, False)
        self._xp1 = np.where(bad, yfb, self._xp1)
        self._xp2 = np.where(bad, _bumpless_x2(r, yfb, u, self.wc, self.b0), self._xp2)

    def observer_record(self) -> np.ndarray:
        """``[z1, z2, y_fb, u_eso]`` of the last sample, shape ``(4, B)`` (NaN before the first sample).

        ``z1, z2`` is the corrected estimate the law used, ``z2`` the
        total-disturbance estimate (see :meth:`Controller.observer_record`).
        """
        b = self.batch_size
        if not self._started:
            return np.full((4, b), np.nan)
        return np.array([np.broadcast_to(v, (b,)) for v in (self._z1, self._z2, self._yfb, self._ue)], dtype=float)

    # ------------------------------------------------------------ linear form
    def _eso_blocks(self, index: int):
        """Continuous and discrete ESO + control law blocks: inputs ``r, yfb, ueso``, output ``u``."""
        import control as ct

        b0, wc, wo, ts = self._p("b0", index), self._p("wc", index), self._p("wo", index), self.ts
        # continuous: z' = (A - L C) z + L yfb + B ueso, u = (wc (r - z1) - z2) / b0
        ac = np.array([[-2 * wo, 1.0], [-wo * wo, 0.0]])
        bc = np.array([[0.0, 2 * wo, b0], [0.0, wo * wo, 0.0]])
        cc = np.array([[-wc / b0, -1.0 / b0]])
        dc = np.array([[wc / b0, 0.0, 0.0]])
        cont = ct.ss(ac, bc, cc, dc, inputs=["r", "yfb", "ueso"], outputs=["u"], name="eso")
        # discrete, state = predicted xhat: z = M xp + l yfb, u = K z + kr r, xp+ = Ad z + Bd ueso
        beta = np.exp(-wo * ts)
        l = np.array([1 - beta**2, (1 - beta) ** 2 / ts])
        m = np.eye(2) - np.outer(l, [1.0, 0.0])
        k = np.array([[-wc / b0, -1.0 / b0]])
        ad = np.array([[1.0, ts], [0.0, 1.0]])
        bd = np.array([b0 * ts, 0.0])
        a = ad @ m
        b = np.column_stack([np.zeros(2), ad @ l, bd])
        c = k @ m
        d = np.array([[wc / b0, float((k @ l)[0]), 0.0]])
        disc = ct.ss(a, b, c, d, ts, inputs=["r", "yfb", "ueso"], outputs=["u"], name="eso")
        return cont, disc

    def _linear_blocks(self, index: int, discrete: bool) -> tuple[list, list[str], list[float]]:
        """Subsystems besides the ESO, the names of the delay ports' ``z`` outputs, and their delays."""
        import control as ct

        dt = self.ts if discrete else 0
        return [ct.summing_junction(["y"], "yfb", dt=dt, name="fb"),
                ct.summing_junction(["u"], "ueso", dt=dt, name="ue")], [], []

    def linear_form(self, index: int = 0) -> LinearForm:
        """Linear structure of loop ``index``: inputs ``[r, y, w...]``, outputs ``[u, z...]``.

        The discrete form is exactly the update :meth:`step` runs (without
        limits), the continuous form its continuous-time equivalent; internal
        dead times are delay ports ``w_i(t) = z_i(t - delays[i])``.
        """
        import control as ct

        from ._connect import interconnect

        eso_c, eso_d = self._eso_blocks(index)
        forms = []
        delays: list[float] = []
        for discrete, eso in ((False, eso_c), (True, eso_d)):
            blocks, znames, delays = self._linear_blocks(index, discrete)
            wnames = [f"w{i + 1}" for i in range(len(znames))]
            # papercd's matrix interconnect: the same algebra as control.interconnect for these
            # LTI blocks at a fraction of its cost (the tuner builds one form per checked candidate)
            p = interconnect([eso, *blocks], inputs=["r", "y", *wnames], outputs=["u", *znames],
                             dt=self.ts if discrete else 0)
            forms.append(ct.ss(p.A, p.B, p.C, p.D, self.ts if discrete else 0,
                                    inputs=["r", "y", *wnames], outputs=["u", *[f"z{i + 1}" for i in
                                                                                  range(len(znames))]]))
        return LinearForm(forms[0], forms[1], tuple(float(t) for t in delays))


class LADRC(_ADRCCore):
    """First-order linear ADRC, discrete with a current observer (paper eqs. 1-7).

    Parameters
    ----------
    b0 : float or array_like
        Input gain estimate ``b0`` (``> 0``), e.g. ``K / T`` of the process.
    wc : float or array_like
        Controller bandwidth ``wc = k1`` in rad/s, ``> 0``.
    wo : float or array_like
        Observer bandwidth in rad/s, ``> 0`` (``beta1 = 2 wo``, ``beta2 = wo^2``).
    ts : float
        Sample time in seconds, ``> 0``.
    u_min, u_max : float or array_like, optional
        Output limits; the applied, limited command drives the observer.
    rate_limit : float or array_like, optional
        Largest ``|du/dt|`` of the command.
    y_min, y_max : float or array_like, optional
        Physical range of the measurement (see :class:`~papercd.control.base.Controller`).
    u0 : float or array_like
        Command before the first sample. The observer is initialised at the
        first sample to ``[y(0), -b0 u0]``, so the controller takes over a
        running process without a kick.

    Notes
    -----
    The discrete form is given in the module docstring. For small ``ts`` the
    feedback part approaches ``C_fb(s) = [(2 wc wo + wo^2) s + wc wo^2] /
    [b0 s (s + wc + 2 wo)]`` (see :meth:`linear_form`).

    Examples
    --------
    >>> import papercd as pc
    >>> c = pc.LADRC(b0=0.94, wc=0.3, wo=1.0, ts=0.01)
    >>> u = c.step(1.0, 0.0)
    >>> round(u, 4)   # wc (r - y) / b0 on the first sample
    0.3191
    """

    kind = "ladrc"

    def __init__(self, b0: Any, wc: Any, wo: Any, ts: float, u_min: Any = None, u_max: Any = None, *,
                 rate_limit: Any = None, u0: Any = 0.0, y_min: Any = None, y_max: Any = None) -> None:
        self._init_core(b0, wc, wo, ts, u_min, u_max, rate_limit, u0, y_min, y_max)
        self._validate_params()
        self._finish_init()
