"""The shared body of the order-``n`` ADRC controllers: LADRC2, NLADRC and its Smith-predictor variant.

One class, :class:`_ESOCore`, runs an extended state observer of order 1
(two states) or 2 (three states), linear or with Han's ``fal`` corrections, in
one of the three discretisations of :mod:`papercd.control._eso`, an optional
tracking differentiator on the setpoint, and a linear or ``fal`` state error
feedback. A subclass fixes which of these it is and may supply the ESO's
measurement signal (``_feedback``, e.g. a Smith predictor) and internal models
(``_advance_models``), as :class:`papercd.control.ladrc._ADRCCore` does for the
first-order family. The arithmetic is that of the shared step functions of
:mod:`papercd.control._eso`, which the compiled kernels inline too.

One sample (docs/controllers.md, "LADRC2" and "NLADRC")::

    y_fb(k) = feedback(y(k))
    (v1, v2) = TD step towards r(k)           (or v1 = r(k), v2 = 0 without TD)
    e(k)    = y_fb(k) - xp1(k);  e_i = nfal(e, alpha_i, delta)   (e_i = e if linear)
    z(k)    = xp(k) + l e                     ("current", "predictive")
    u_raw   = law(v - zhat),  zhat = z(k) ("current") or xp(k) ("predictive", "euler")
    xp(k+1) = Ad z(k) + Bd u_eso(k)           ("current", "predictive")
            = xp(k) + ts (A xp(k) + B u_eso(k)) + g e     ("euler")
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._validation import TINY, as_param, check_positive
from ._eso import (CURRENT, EULER, check_discretization, continuous_gains, eso1_correct, eso1_euler, eso1_zoh,
                   eso2_correct, eso2_euler, eso2_zoh, eso_gains, law1, law2, nfal, td_step)
from .base import Controller, LinearForm

__all__: list[str] = []


class _ESOCore(Controller):
    """Order-``n`` ESO, optional TD and state error feedback (module docstring).

    Subclasses call :meth:`_init_core` from ``__init__``, then ``_validate_params()``
    and ``_finish_init()``.
    """

    param_names: tuple[str, ...] = ("b0", "wc", "wo")
    #: names of the ESO states a run records (:meth:`observer_record`); set per instance
    observer_names: tuple[str, ...] = ()
    #: attributes holding internal-model simulators (``DiscreteFOPDT``), saved through their own state()
    _sim_names: tuple[str, ...] = ()

    # ------------------------------------------------------------ set-up
    def _init_core(self, order: int, b0: Any, wc: Any, wo: Any, ts: float, discretization: str, u_min: Any,
                   u_max: Any, rate_limit: Any, u0: Any, *, alpha: tuple = (), alpha_law: tuple = (),
                   delta: Any = None, delta_law: Any = None, td: bool = False, r0: Any = None,
                   h0: Any = None, y_min: Any = None, y_max: Any = None) -> None:
        Controller.__init__(self, ts, u_min=u_min, u_max=u_max, rate_limit=rate_limit, u0=u0, y_min=y_min,
                            y_max=y_max)
        if order not in (1, 2) or isinstance(order, bool):
            raise ValueError(f"order must be 1 or 2 (the plant model's order), got {order!r}")
        self.order = int(order)
        self._dcode = check_discretization(discretization)
        self.discretization = discretization
        if not isinstance(td, (bool, np.bool_)):
            raise TypeError(f"td must be True or False, got {td!r}")
        self.td = bool(td)
        self.b0, self.wc, self.wo = b0, wc, wo
        self.delta, self.delta_law, self.r0, self.h0 = delta, delta_law, r0, h0
        self.alpha = self._exponents("alpha", alpha, self.order + 1)
        self.alpha_law = self._exponents("alpha_law", alpha_law, self.order)
        self._nl_eso = tuple(a != 1.0 for a in self.alpha)
        self._nl_law = tuple(a != 1.0 for a in self.alpha_law)
        n = self.order + 1
        self.observer_names = tuple(f"z{i + 1}" for i in range(n))
        self._xnames = tuple(f"_xp{i + 1}" for i in range(n))
        self.state_names = self._xnames + ("_started",) + (("_v1", "_v2") if self.td else ())

    @staticmethod
    def _exponents(name: str, value: Any, count: int) -> tuple[float, ...]:
        vals = tuple(value) if isinstance(value, (tuple, list)) else (value,) * count if value != () else ()
        if not vals:
            return (1.0,) * count
        if len(vals) != count:
            raise ValueError(f"{name} must have {count} exponents (one per {'ESO state' if name == 'alpha' else 'error'}"
                             f"), got {value!r}")
        out = []
        for i, a in enumerate(vals):
            if isinstance(a, (bool, np.bool_)) or not isinstance(a, (int, float, np.integer, np.floating)) or \
                    not 0.0 < float(a) <= 2.0:
                raise ValueError(f"{name}[{i}] must be a number in (0, 2] (1: linear), got {a!r}")
            out.append(float(a))
        return tuple(out)

    # ------------------------------------------------------------ parameters
    def _validate_params(self) -> None:
        # b0 is divided by: at least TINY, so that 1 / b0 and wc / b0 stay finite
        self.b0 = as_param("b0", self.b0, lo=TINY)
        self.wc = check_positive("wc", self.wc)
        self.wo = check_positive("wo", self.wo)
        if self.delta is not None:
            self.delta = as_param("delta", self.delta, lo=TINY)
        if self.delta_law is not None:
            self.delta_law = as_param("delta_law", self.delta_law, lo=TINY)
        if self.r0 is not None:
            self.r0 = as_param("r0", self.r0, lo=0.0, lo_open=True)
        if self.h0 is not None:
            self.h0 = as_param("h0", self.h0, lo=self.ts * (1 - 1e-12))

    def _params_changed(self) -> None:
        ts, n = self.ts, self.order
        self._l = eso_gains(n, self.wo, ts, self.discretization)
        wc, b0 = self.wc, self.b0
        if n == 1:
            self._kl = (wc / b0, 1.0 / b0)
        else:
            self._kl = (wc * wc / b0, 2.0 * wc / b0, 1.0 / b0)
        self._b0ts = b0 * ts
        self._b0ts2 = b0 * (ts * ts * 0.5)
        self._ts2 = ts * ts * 0.5
        delta = self.delta if self.delta is not None else np.ones(1)
        dlaw = self.delta_law if self.delta_law is not None else delta
        self._inv_d = 1.0 / delta
        self._inv_dl = 1.0 / dlaw
        r0 = self.r0 if self.r0 is not None else wc * wc
        h0 = self.h0 if self.h0 is not None else np.full(1, ts)
        self._r0, self._h0, self._d0 = r0, h0, r0 * h0 * h0
        for what, v in (("the observer gains", np.concatenate([np.ravel(g) for g in self._l])),
                        ("wc / b0", self._kl[0]), ("1 / b0", self._kl[-1]), ("b0 ts", self._b0ts),
                        ("1 / delta", self._inv_d), ("r0 h0^2", self._d0)):
            if not np.all(np.isfinite(v)) or (what == "r0 h0^2" and self.td and np.any(v <= 0)):
                raise ValueError(f"b0, wc, wo, delta, r0, h0 and ts={ts!r} give a non-finite coefficient {what}: "
                                 f"b0={self.b0.tolist()[:5]}, wc={self.wc.tolist()[:5]}, wo={self.wo.tolist()[:5]}")

    # ------------------------------------------------------------ state
    def _reset_states(self, batch_size: int) -> None:
        for name in self._xnames:
            setattr(self, name, np.zeros(batch_size))
        self._started = False
        if self.td:
            self._v1 = np.zeros(batch_size)
            self._v2 = np.zeros(batch_size)
        # what the last sample computed, for observer_record()
        self._zhat: tuple[np.ndarray, ...] = ()
        self._yfb_last = self._ue_last = np.zeros(batch_size)
        self._reset_models(batch_size)

    def _reset_models(self, batch_size: int) -> None:
        """Reset internal models and filters (subclass hook)."""

    def _xp(self) -> tuple[np.ndarray, ...]:
        return tuple(getattr(self, name) for name in self._xnames)

    def _set_xp(self, values: tuple) -> None:
        b = self.batch_size
        for name, v in zip(self._xnames, values):
            setattr(self, name, np.broadcast_to(np.asarray(v, dtype=float), (b,)).copy())

    def _start(self, yfb: np.ndarray) -> None:
        # First sample: take over from u0 as from a manual operator, xhat = [y_fb, (0,) -b0 u0]
        # (bumpless initialisation), so switching on never kicks the process.
        zero = np.zeros(self.batch_size)
        last = -self.b0 * self._u_last
        self._set_xp((yfb, last) if self.order == 1 else (yfb, zero, last))
        if self.td:
            self._v1 = np.broadcast_to(yfb, (self.batch_size,)).astype(float)
            self._v2 = zero.copy()
        self._started = True

    def _sim_entries(self) -> dict[str, Any]:
        # the internal model simulators, saved (and checked) through Controller.state / load_state
        return {name: getattr(self, name, None) for name in self._sim_names}

    def coefficients(self) -> dict[str, Any]:
        """:meth:`Controller.coefficients` and the ESO's: ``b0``, the observer gains ``l`` and the law's ``kl``
        (tuples, one array per state), ``b0ts``, ``b0ts2``, ``ts2``, ``inv_d``, ``inv_dl`` and the TD's ``r0``,
        ``d0``, ``h0``."""
        return {**super().coefficients(), "b0": self.b0, "l": self._l, "kl": self._kl, "b0ts": self._b0ts,
                "b0ts2": self._b0ts2, "ts2": self._ts2, "inv_d": self._inv_d, "inv_dl": self._inv_dl, "r0": self._r0,
                "d0": self._d0, "h0": self._h0}

    # ------------------------------------------------------------ hooks
    def _feedback(self, y: np.ndarray, update: bool) -> np.ndarray:
        """The ESO's measurement ``y_fb(k)``; ``update=False`` must not change any state."""
        return y

    def _advance_models(self, u: np.ndarray) -> np.ndarray:
        """Propagate internal models with the applied ``u(k)``; return the ESO prediction's input."""
        return u

    # ------------------------------------------------------------ the step
    def _innovations(self, e: np.ndarray) -> tuple[np.ndarray, ...]:
        return tuple(nfal(e, a - 1.0, self._inv_d) if nl else e for a, nl in zip(self.alpha, self._nl_eso))

    def _refs(self, r: np.ndarray) -> tuple[Any, Any]:
        if not self.td:
            return r, 0.0
        v1, v2 = td_step(self._v1, self._v2, r, self._r0, self._d0, self._h0, self.ts)
        self._v1, self._v2 = v1, v2
        return v1, v2

    def _law(self, ref1: Any, ref2: Any, zh: tuple) -> np.ndarray:
        k, nl, al = self._kl, self._nl_law, self.alpha_law
        if self.order == 1:
            return law1(ref1, zh[0], zh[1], k[0], k[1], nl[0], al[0] - 1.0, self._inv_dl)
        return law2(ref1, ref2, zh[0], zh[1], zh[2], k[0], k[1], k[2], nl[0], nl[1], al[0] - 1.0, al[1] - 1.0,
                     self._inv_dl)

    def _control(self, r: np.ndarray, y: np.ndarray) -> np.ndarray:
        yfb = self._feedback(y, True)
        if not self._started:
            self._start(yfb)
        ref1, ref2 = self._refs(r)
        xp = self._xp()
        eps = self._innovations(yfb - xp[0])
        self._eps = eps
        if self._dcode == EULER:
            zh = xp
        else:
            z = eso1_correct(*xp, *self._l, *eps) if self.order == 1 else eso2_correct(*xp, *self._l, *eps)
            self._z = z
            zh = z if self._dcode == CURRENT else xp
        self._zhat = zh
        self._yfb_last = yfb
        return self._law(ref1, ref2, zh)

    def _commit(self, u: np.ndarray) -> None:
        ue = self._advance_models(u)
        self._ue_last = ue
        # Prediction with the applied (limited) command: observer anti-windup.
        ts = self.ts
        if self._dcode == EULER:
            xp, g, eps = self._xp(), self._l, self._eps
            if self.order == 1:
                new = eso1_euler(*xp, ue, ts, self._b0ts, *g, *eps)
            else:
                new = eso2_euler(*xp, ue, ts, self._b0ts, *g, *eps)
        elif self.order == 1:
            new = eso1_zoh(*self._z, ue, ts, self._b0ts)
        else:
            new = eso2_zoh(*self._z, ue, ts, self._ts2, self._b0ts, self._b0ts2)
        for name, v in zip(self._xnames, new):
            setattr(self, name, v)

    def _bumpless(self, r: np.ndarray, y: np.ndarray, u: np.ndarray) -> None:
        """Set the TD and the ESO so that the next command equals ``u`` (for an unchanged measurement and setpoint).

        The prediction becomes ``xp1 = y_fb`` (so the next correction is zero),
        ``xp2 = 0`` for order 2, and the last state (the total disturbance) is
        chosen so that the law returns ``u``: ``wc E1 - b0 u`` (order 1) or
        ``wc^2 E1 + 2 wc E2 - b0 u`` (order 2), with ``E1``, ``E2`` the law's
        (possibly ``fal``) errors at the next sample. The TD restarts from
        ``(y_fb, 0)``, so it profiles the way from the output to the setpoint.
        """
        if not self._started:
            return  # the first sample initialises from the measurement anyway
        b = self.batch_size
        yfb = np.array(np.broadcast_to(self._feedback(y, False), (b,)), dtype=float)
        zero = np.zeros(b)
        if self.td:
            self._v1, self._v2 = yfb.copy(), zero.copy()
            ref1, ref2 = td_step(yfb, zero, r, self._r0, self._d0, self._h0, self.ts)
        else:
            ref1, ref2 = r, 0.0
        wc = self.wc
        e1 = ref1 - yfb
        if self._nl_law[0]:
            e1 = nfal(e1, self.alpha_law[0] - 1.0, self._inv_dl)
        if self.order == 1:
            self._set_xp((yfb, wc * e1 - self.b0 * u))
            return
        e2 = ref2 - zero
        if self._nl_law[1]:
            e2 = nfal(e2, self.alpha_law[1] - 1.0, self._inv_dl)
        self._set_xp((yfb, zero, wc * wc * e1 + 2.0 * wc * e2 - self.b0 * u))

    # ------------------------------------------------------------ the observer record
    def observer_record(self) -> np.ndarray:
        """What the last sample's observer computed, shape ``(n + 3, B)`` (NaN before the first sample).

        Rows: the ESO estimate the control law used (``z1 .. z_{n+1}``, named
        :attr:`observer_names`; the last is the total-disturbance estimate),
        then the ESO's measurement ``y_fb`` and the input its prediction used,
        ``u_eso``.
        """
        b = self.batch_size
        if not self._started:
            return np.full((self.order + 3, b), np.nan)
        rows = [*self._zhat, self._yfb_last, self._ue_last]
        return np.array([np.broadcast_to(v, (b,)) for v in rows], dtype=float)

    # ------------------------------------------------------------ linear form
    def _eso_blocks(self, index: int):
        """Continuous and discrete ESO + law blocks: inputs ``ref1, ref2, yfb, ueso``, output ``u``.

        The linearisation at the origin: inside the linear zones of ``fal``
        (``|e| <= delta``) it is exact, since ``nfal(e) = e`` there.
        """
        import control as ct

        b0, wc, wo, ts = self._p("b0", index), self._p("wc", index), self._p("wo", index), self.ts
        n = self.order + 1
        a = np.diag(np.ones(n - 1), 1)
        bvec = np.zeros(n)
        bvec[n - 2] = b0
        c = np.zeros(n)
        c[0] = 1.0
        lc = np.array(continuous_gains(self.order, wo), dtype=float)
        if self.order == 1:
            k = np.array([-wc / b0, -1.0 / b0])
            kr = np.array([wc / b0, 0.0])
        else:
            k = np.array([-wc * wc / b0, -2.0 * wc / b0, -1.0 / b0])
            kr = np.array([wc * wc / b0, 2.0 * wc / b0])
        names = dict(inputs=["ref1", "ref2", "yfb", "ueso"], outputs=["u"], name="eso")
        cont = ct.ss(a - np.outer(lc, c), np.column_stack([np.zeros((n, 2)), lc, bvec]), k[None, :],
                          np.concatenate([kr, [0.0, 0.0]])[None, :], **names)
        l = np.array([float(np.ravel(g)[index if np.size(g) > 1 else 0]) for g in self._l])
        if self._dcode == EULER:
            ad = np.eye(n) + ts * a - np.outer(l, c)
            disc = ct.ss(ad, np.column_stack([np.zeros((n, 2)), l, ts * bvec]), k[None, :],
                              np.concatenate([kr, [0.0, 0.0]])[None, :], ts, **names)
            return cont, disc
        if self.order == 1:
            ad = np.array([[1.0, ts], [0.0, 1.0]])
            bd = np.array([b0 * ts, 0.0])
        else:
            ad = np.array([[1.0, ts, ts * ts / 2], [0.0, 1.0, ts], [0.0, 0.0, 1.0]])
            bd = np.array([b0 * ts * ts / 2, b0 * ts, 0.0])
        m = np.eye(n) - np.outer(l, c)
        bmat = np.column_stack([np.zeros((n, 2)), ad @ l, bd])
        if self._dcode == CURRENT:
            disc = ct.ss(ad @ m, bmat, (k @ m)[None, :], np.concatenate([kr, [float(k @ l), 0.0]])[None, :],
                              ts, **names)
        else:
            disc = ct.ss(ad @ m, bmat, k[None, :], np.concatenate([kr, [0.0, 0.0]])[None, :], ts, **names)
        return cont, disc

    def _td_block(self, index: int, discrete: bool):
        """The setpoint path: the TD linearised in its linear zone (``fhan = -(x1 + 2 h0 x2) / h0^2``), or ``r`` itself."""
        import control as ct

        names = dict(inputs=["r"], outputs=["ref1", "ref2"], name="td")
        if not self.td:
            d = np.array([[1.0], [0.0]])
            return ct.ss(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((2, 0)), d, self.ts if discrete else 0,
                              **names)
        h0 = float(np.ravel(self._h0)[index if np.size(self._h0) > 1 else 0])
        ts = self.ts
        if discrete:
            # state: (v1, v2) of the last sample; outputs: this sample's updated (v1, v2)
            a = np.array([[1.0, ts], [-ts / h0 ** 2, 1.0 - 2.0 * ts / h0]])
            b = np.array([[0.0], [ts / h0 ** 2]])
            return ct.ss(a, b, a, b, ts, **names)
        a = np.array([[0.0, 1.0], [-1.0 / h0 ** 2, -2.0 / h0]])
        b = np.array([[0.0], [1.0 / h0 ** 2]])
        return ct.ss(a, b, np.eye(2), np.zeros((2, 1)), **names)

    def _linear_blocks(self, index: int, discrete: bool) -> tuple[list, list[str], list[float]]:
        """Subsystems besides the ESO and the TD, the names of the delay ports' ``z`` outputs, and their delays."""
        import control as ct

        dt = self.ts if discrete else 0
        return [ct.summing_junction(["y"], "yfb", dt=dt, name="fb"),
                ct.summing_junction(["u"], "ueso", dt=dt, name="ue")], [], []

    def linear_form(self, index: int = 0) -> LinearForm:
        """Linear structure of loop ``index``: inputs ``[r, y, w...]``, outputs ``[u, z...]``.

        The discrete form is exactly the update :meth:`step` runs without
        limits (for ``fal`` and ``fhan``: their linearisation at the origin,
        exact while every error stays inside its linear zone), the continuous
        form its continuous-time equivalent; internal dead times are delay
        ports ``w_i(t) = z_i(t - delays[i])``.
        """
        import warnings

        import control as ct

        eso_c, eso_d = self._eso_blocks(index)
        forms = []
        delays: list[float] = []
        for discrete, eso in ((False, eso_c), (True, eso_d)):
            blocks, znames, delays = self._linear_blocks(index, discrete)
            wnames = [f"w{i + 1}" for i in range(len(znames))]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # python-control warns about signals used only as outputs
                p = ct.interconnect([eso, self._td_block(index, discrete), *blocks],
                                         inputs=["r", "y", *wnames], outputs=["u", *znames])
            forms.append(ct.ss(p.A, p.B, p.C, p.D, self.ts if discrete else 0,
                                    inputs=["r", "y", *wnames],
                                    outputs=["u", *[f"z{i + 1}" for i in range(len(znames))]]))
        return LinearForm(forms[0], forms[1], tuple(float(t) for t in delays))

