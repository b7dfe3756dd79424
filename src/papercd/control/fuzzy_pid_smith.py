"""FuzzyPID-FSmith: a fuzzy self-tuning PID inside a Smith predictor (paper section 4, its ref. [8]).

docs/controllers.md gives the equations. The PID acts on the Smith-predictor signal

    y_fb = G_m u + (y - e^{-l_m s} G_m u)

(exactly as in :class:`~papercd.control.padrc.PADRC`), and its gains are
adjusted every sample by Mamdani inference (:mod:`papercd.control.fuzzy`) on
the quantised error ``e = r - y_fb`` and error rate ``ec = de/dt``:

    Kp = max(0, kp + sp dKp),  Ki = max(0, ki + si dKi),  Kd = max(0, kd + sd dKd).

The paper gives only the initial gains (Table 1: ``Kp0 = 2.08, Ki0 = 0.55,
Kd0 = 0``, "via the Dahlin method"; this pair is not exactly
Dahlin: ``Kp0 = 2.08`` implies ``lambda ~ 1.03`` and ``Ki0 ~ 0.86``). It gives
neither the quantisation factors ``ke, kec`` nor the output scaling factors
``sp, si, sd``, nor a derivative filter; the defaults here are this project's
choices, documented on :class:`FuzzyPIDSmith` and kept as parameters.
"""

from __future__ import annotations

from types import MappingProxyType
from typing import Any

import numpy as np

from .._jit import HAVE_NUMBA
from .._jit import inline as _inline
from .._jit import njit as _njit
from .._jit import py_func
from .._validation import as_param
from ..plant.fopdt import FOPDT, lag_step, lag_step_frac
from .base import Controller, LinearForm
from .fuzzy import fuzzy_table, infer, infer_one
from .padrc import smith_feedback
from ._model import PredictorModel, fractional_model_port
from .smith_pi import SmithStateMixin, finish_init_with_model

_smith_fb = py_func(smith_feedback)

__all__ = ["FuzzyPIDSmith", "TABLE1_GAINS", "HAVE_NUMBA"]

#: the paper's Table 1 initial gains of FuzzyPID-FSmith
TABLE1_GAINS: dict[str, float] = {"kp": 2.08, "ki": 0.55, "kd": 0.0}


@_inline
def fuzzy_gains(e, d, ke, kec, kp0, ki0, kd0, sp, si, sd, coef, per_unit, n1):  # pragma: no cover - compiled
    """One loop's gains, ``max(k0 + s dK, 0)``, with ``dK`` from the fuzzy table or the exact inference.

    The scalar arithmetic of :meth:`FuzzyPIDSmith._fuzzy`, shared by this
    module's kernel and the compiled closed loops of :mod:`papercd.sim.fast`
    and :mod:`papercd.sim.fast_transport` (all scalars but ``coef``, the
    table's ``(n1 * n1, 12)`` bilinear coefficients). ``per_unit == 0``
    selects ``fuzzy="exact"`` (a table always has ``per_unit >= 1``; ``coef``
    is then unused): :func:`~papercd.control.fuzzy.infer_one`.
    """
    if per_unit == 0.0:
        dkp, dki, dkd = infer_one(ke * e, kec * d)
    else:
        x = (ke * e - -3.0) * per_unit
        z = (kec * d - -3.0) * per_unit
        # saturate as the fmax/fmin of FuzzyTable.lookup, written so that a NaN (a diverged loop)
        # lands on the low edge instead of becoming an out-of-range index (numba does not bounds-check)
        x = x if x > 0.0 else 0.0
        z = z if z > 0.0 else 0.0
        x = x if x < n1 else float(n1)
        z = z if z < n1 else float(n1)
        i = min(int(x), n1 - 1)
        j = min(int(z), n1 - 1)
        tx = x - i
        tz = z - j
        c = i * n1 + j
        dkp = coef[c, 0] + coef[c, 1] * tx + (coef[c, 2] + coef[c, 3] * tx) * tz
        dki = coef[c, 4] + coef[c, 5] * tx + (coef[c, 6] + coef[c, 7] * tx) * tz
        dkd = coef[c, 8] + coef[c, 9] * tx + (coef[c, 10] + coef[c, 11] * tx) * tz
    # max(k, 0) as a select with the numpy code's comparison (NaN and -0.0 give 0.0 in both)
    kp = kp0 + sp * dkp
    ki = ki0 + si * dki
    kd = kd0 + sd * dkd
    return kp if kp > 0.0 else 0.0, ki if ki > 0.0 else 0.0, kd if kd > 0.0 else 0.0


@_inline
def pid_rate(e, e_prev, d_prev, a, b):
    """The filtered error rate ``a d_prev + (1 - a) / ts (e - e_prev)`` (``b = (1 - a) / ts``)."""
    return a * d_prev + b * (e - e_prev)


@_inline
def pid_law(e, integral, d, kp, kd):
    """The raw PID command ``Kp e + I + Kd d``."""
    return kp * e + integral + kd * d


@_inline
def pid_track(u, e, d, kp, ki, kd, ts):
    """The integral after the applied command ``u`` (tracking anti-windup): ``u + (Ki ts - Kp) e - Kd d``."""
    return u + (ki * ts - kp) * e - kd * d


_rate, _law, _track = py_func(pid_rate), py_func(pid_law), py_func(pid_track)

#: the ``coef`` argument of :func:`fuzzy_gains` without a table (exact inference; never read)
_NO_TABLE = np.zeros((1, 12))
_NO_TABLE.setflags(write=False)


def table_args(table: Any) -> tuple[np.ndarray, float, int]:
    """``(coef, per_unit, n1)`` of :func:`fuzzy_gains` for a :class:`FuzzyTable`, or for ``None`` (exact)."""
    if table is None:
        return _NO_TABLE, 0.0, 1
    return table.coefficients, float(table.per_unit), int(table.n - 1)


@_njit
def _control_kernel(r, y, ym, ym1, e_prev, d_prev, first, a, bcoef, ke, kec, kp0, ki0, kd0, sp, si, sd,
                    integral, coef, per_unit, n1):  # pragma: no cover - compiled; checked against numpy in tests
    """One sample of :meth:`FuzzyPIDSmith._control` (table or exact inference), fused over the batch.

    Why by hand: the numpy version is about 40 array operations per sample,
    each costing more in dispatch than in arithmetic at batch sizes of 1000.
    This loop mirrors the numpy code operation by operation (same order, no
    fused multiply-add: ``fastmath=False``), so both give the same bits.
    Length-1 arrays broadcast over the batch.
    """
    nb = y.shape[0]
    yfb = np.empty(nb)
    e_out = np.empty(nb)
    d_out = np.empty(nb)
    kp_out = np.empty(nb)
    ki_out = np.empty(nb)
    kd_out = np.empty(nb)
    u_raw = np.empty(nb)
    for b in range(nb):
        rb = r[b if r.shape[0] > 1 else 0]
        v = smith_feedback(y[b], ym[b], ym1[b])
        e = rb - v
        ep = e if first else e_prev[b]
        d = pid_rate(e, ep, d_prev[b], a[b if a.shape[0] > 1 else 0], bcoef[b if bcoef.shape[0] > 1 else 0])
        kp, ki, kd = fuzzy_gains(e, d, ke[b if ke.shape[0] > 1 else 0], kec[b if kec.shape[0] > 1 else 0],
                                 kp0[b if kp0.shape[0] > 1 else 0], ki0[b if ki0.shape[0] > 1 else 0],
                                 kd0[b if kd0.shape[0] > 1 else 0], sp[b if sp.shape[0] > 1 else 0],
                                 si[b if si.shape[0] > 1 else 0], sd[b if sd.shape[0] > 1 else 0], coef, per_unit, n1)
        yfb[b] = v
        e_out[b] = e
        d_out[b] = d
        kp_out[b] = kp
        ki_out[b] = ki
        kd_out[b] = kd
        u_raw[b] = pid_law(e, integral[b], d, kp, kd)
    return yfb, e_out, d_out, kp_out, ki_out, kd_out, u_raw


@_njit
def _commit_kernel(u, e, d, kp, ki, kd, ts, x_p, phi_p, c_p, n_p, buf_p, k_p, x_m, phi_m, c_m, n_m, buf_m,
                   k_m, co_m, frac_m):  # pragma: no cover - compiled; checked against numpy in tests
    """:meth:`FuzzyPIDSmith._commit` fused: the tracking integrator and both model simulators.

    The two model steps are :meth:`DiscreteFOPDT.advance` at constant speed
    (what :class:`~papercd.control._model.PredictorModel` builds; the delayed
    model with the fractional delay's ``c_old u[k-n-1]`` term when ``frac_m``),
    done in place on the simulators' own state arrays, operation for operation.
    """
    nb = u.shape[0]
    integral = np.empty(nb)
    size_p = buf_p.shape[0]
    size_m = buf_m.shape[0]
    row_p = k_p % size_p
    row_m = k_m % size_m
    for b in range(nb):
        ub = u[b]
        g = b if kp.shape[0] > 1 else 0  # gains are (B,) after a sample, (1,) right after reset
        integral[b] = pid_track(ub, e[b], d[b], kp[g], ki[g], kd[g], ts)
        buf_p[row_p, b] = ub
        x_p[b] = lag_step(x_p[b], phi_p[b], c_p[b], buf_p[(k_p - n_p[b]) % size_p, b])
        buf_m[row_m, b] = ub
        new_m = buf_m[(k_m - n_m[b]) % size_m, b]
        if frac_m:
            x_m[b] = lag_step_frac(x_m[b], phi_m[b], c_m[b], new_m, co_m[b], buf_m[(k_m - n_m[b] - 1) % size_m, b])
        else:
            x_m[b] = lag_step(x_m[b], phi_m[b], c_m[b], new_m)
    return integral


class FuzzyPIDSmith(SmithStateMixin, Controller):
    """Fuzzy self-tuning PID inside a Smith predictor.

    Discrete law at sample ``k`` (parallel PID)::

        y_fb = ym + (y - ym1)                 ym = G_m u, ym1 = e^{-l_m s} G_m u
        e    = r - y_fb
        d    = a d_prev + (1 - a) (e - e_prev) / ts      a = exp(-ts / tdf)
        dKp, dKi, dKd = fuzzy(clip(ke e), clip(kec d))
        Kp, Ki, Kd = max(0, kp + sp dKp), max(0, ki + si dKi), max(0, kd + sd dKd)
        u    = Kp e + I + Kd d
        I   <- u_applied - Kp e - Kd d + Ki ts e        (tracking anti-windup, as pc.PI)

    The derivative and the fuzzy rate input ``ec`` both use ``d``, the
    backward-difference error rate through a first-order filter of time
    constant ``tdf`` (a raw difference turns every setpoint step into a
    ``1/ts`` spike). Unsaturated, the integral is the forward-Euler sum of
    ``Ki e ts``, so a gain change only affects new increments. The first
    sample takes the rate as zero, and the integrator starts at ``u0``, so
    switching on does not kick the process.

    Parameters
    ----------
    kp, ki, kd : float or array_like
        Initial gains ``Kp0 >= 0``, ``Ki0 >= 0`` (1/s), ``Kd0 >= 0`` (s). Table 1:
        ``2.08, 0.55, 0`` (:data:`TABLE1_GAINS`).
    model : FOPDT
        Internal model ``K_m / (T_m s + 1) e^{-l_m s}`` (may be batched);
        ``model.delay`` is any ``l_m >= 0`` (fractional samples of ``ts`` are exact).
    ts : float
        Sample time in seconds.
    ke : float or array_like, optional
        Error quantisation factor, ``> 0``. Default ``3.0 = 3 / (setpoint step
        size)`` for the paper's unit setpoint step: a full-step error is
        full scale ``|e_q| = 3``. Use ``3 / step`` for other step sizes.
    kec : float or array_like, optional
        Error-rate quantisation factor, ``> 0`` (s). Default
        ``ke T_m / (|K_m| kp)``: after a full-scale error ``e_max = 3 / ke``,
        the fastest error rate the loop itself produces is the initial slope of
        the model output under the proportional kick, ``|K_m| kp e_max / T_m``;
        that rate is mapped to full scale. (``ke T_m`` if ``kp = 0``.)
    sp, si, sd : float or array_like, optional
        Output scaling factors, ``>= 0``. Defaults: a full-scale fuzzy output
        ``|dK| = 3`` moves a gain by 30 % of its reference size, i.e.
        ``sp = 0.1 kp``, ``si = 0.1 ki``, ``sd = 0.1 kd_ref`` with
        ``kd_ref = kd`` if ``kd > 0``, else ``kp Ti / 4`` (the classic
        ``Td = Ti / 4`` ratio) with ``Ti = min(kp / ki, T_m)``, so that
        ``Kd0 = 0`` (Table 1) still lets the rules add derivative action. The
        cap ``T_m`` is the integral time of a PI that cancels the model's lag
        (what the Smith predictor's delay-free loop would use); it keeps the
        default continuous in ``ki``: ``kp / ki`` alone grows without bound as
        ``ki -> 0+`` (``ki = 1e-3`` gave ``sd = 25`` for ``kp = 1``, a bang-bang
        loop), while ``ki = 0`` has no integral time at all and takes ``T_m``.
        For Table 1 (``Ti = 2.08 / 0.55 = 3.8 s > T_m = 2.43 s``) the cap applies.
        ``sp = si = sd = 0`` freezes the gains (a plain PID-Smith).
    tdf : float or array_like, optional
        Time constant of the error-rate filter, ``> 0`` seconds. Default
        ``T_m / 10``: ten times faster than the process lag, so it hardly
        changes the loop, yet it cuts a setpoint step's rate spike by
        ``ts / tdf``.
    backend : {"auto", "numpy", "numba"}
        How the per-sample arithmetic runs: ``"numba"``
        is one compiled loop over the batch (needs numba), ``"numpy"`` array
        operations, ``"auto"`` (default) numba when it is installed. Both give
        the same numbers (tested), with either ``fuzzy``.
    fuzzy : {"table", "exact"}
        Inference used per sample. ``"table"`` (default) reads the cached
        fuzzy control table (:class:`~papercd.control.fuzzy.FuzzyTable`,
        bilinear, step 1/40; max error 0.016 in dKp/dKi, 0.092 in dKd against
        the exact centroid); ``"exact"`` evaluates the exact centroid every
        sample (:func:`~papercd.control.fuzzy.infer`, or its compiled twin
        :func:`~papercd.control.fuzzy.infer_one`; slower than the table).
    u_min, u_max, rate_limit, u0, y_min, y_max
        See :class:`~papercd.control.base.Controller`. The internal model
        starts at the steady state of ``u0`` and is driven by the applied
        (limited) command.

    Notes
    -----
    None of ``ke, kec, sp, si, sd, tdf`` is given by the paper; they are this
    project's documented choices, in :attr:`param_names` so that sweeps and
    :meth:`set_params` can change them. The defaults are evaluated once, at
    construction: ``set_params(kp=...)`` does not rescale ``sp`` or ``kec``.
    :meth:`linear_form` is the frozen-gain PID-Smith at the initial gains
    ``kp, ki, kd``; it matches :meth:`step` exactly for ``sp = si = sd = 0``
    except on the very first sample, where the controller takes the error
    rate as zero (no derivative kick on start-up) while the linear form's
    zero state has ``e_prev = 0``.

    Examples
    --------
    >>> import papercd as pc
    >>> plant = pc.FOPDT(1.14, 2.43, 8.0)
    >>> c = pc.FuzzyPIDSmith(kp=1.0, ki=0.41, kd=0.0, model=plant, ts=0.1)
    >>> res = pc.simulate(plant, c, t_end=80, dt=0.1)
    >>> bool(abs(res.y[-1] - 1.0) < 1e-3)
    True
    """

    kind = "fuzzy_pid_smith"
    model_args = ("model",)
    fixed_defaults = MappingProxyType({"kd": 0.0})  # the tuner holds Table 1's Kd0 = 0
    param_names = ("kp", "ki", "kd", "ke", "kec", "sp", "si", "sd", "tdf")

    @classmethod
    def search_space(cls, K: float, T: float, l: float) -> list[tuple[str, float, float]]:
        """``kp`` in ``[0.01, 100] / K``, ``ki`` in ``[0.1 / (K (T + l)), 100 / (K T)]``.

        As :meth:`FilteredSmithPI.search_space` (a PID inside a Smith predictor); the
        tuner holds ``kd`` at 0 (:attr:`fixed_defaults`). See :meth:`Controller.search_space`.
        """
        return [("kp", 0.01 / K, 100.0 / K), ("ki", 0.1 / (K * (T + l)), 100.0 / (K * T))]
    state_names = ("integral", "_d", "_e", "_first", "_yfb", "_gains")
    state_kinds = {"_first": "bool", "_gains": "gains"}

    def __init__(self, kp: Any, ki: Any, kd: Any, model: FOPDT, ts: float, *, ke: Any = 3.0, kec: Any = None,
                 sp: Any = None, si: Any = None, sd: Any = None, tdf: Any = None, fuzzy: str = "table",
                 backend: str = "auto", u_min: Any = None, u_max: Any = None, rate_limit: Any = None,
                 u0: Any = 0.0, y_min: Any = None, y_max: Any = None) -> None:
        super().__init__(ts, u_min=u_min, u_max=u_max, rate_limit=rate_limit, u0=u0, y_min=y_min, y_max=y_max)
        if fuzzy not in ("table", "exact"):
            raise ValueError(f"fuzzy must be 'table' or 'exact', got {fuzzy!r}")
        if backend not in ("auto", "numpy", "numba"):
            raise ValueError(f"backend must be 'auto', 'numpy' or 'numba', got {backend!r}")
        if backend == "numba" and not HAVE_NUMBA:
            raise ImportError("backend='numba' needs numba, which is not installed: "
                              "pip install \".[fast]\" in the source folder (or pip install \"papercd[fast]\")")
        self.fuzzy = fuzzy
        self.backend = backend
        self._compiled = backend == "numba" or (backend == "auto" and HAVE_NUMBA)
        self._smith = PredictorModel(model, self.ts, type(self).__name__)
        self.model = model
        self.kp = as_param("kp", kp, lo=0.0)
        self.ki = as_param("ki", ki, lo=0.0)
        self.kd = as_param("kd", kd, lo=0.0)
        self.ke = as_param("ke", ke, lo=0.0, lo_open=True)
        km, tm = np.abs(model.gain), model.time_constant
        # A gain so small (subnormal) that a default scaling overflows is treated like a zero gain.
        with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
            if kec is None:
                kec = np.where(self.kp > 0, self.ke * tm / (km * np.where(self.kp > 0, self.kp, 1.0)), self.ke * tm)
                kec = np.where(np.isfinite(kec), kec, self.ke * tm)
            if sp is None:
                sp = 0.1 * self.kp
            if si is None:
                si = 0.1 * self.ki
            if sd is None:
                # Ti = kp / ki capped at the model's lag T_m: continuous in ki (kp / ki -> inf as
                # ki -> 0+ gave sd -> inf, while ki = 0 used T_m), and the select turns NaN into T_m
                ti = np.where(self.ki > 0, self.kp / np.where(self.ki > 0, self.ki, 1.0), tm)
                ti = np.where(ti < tm, ti, tm)
                sd = 0.1 * np.where(self.kd > 0, self.kd, self.kp * ti / 4.0)
        if tdf is None:
            tdf = tm / 10.0
        self.kec, self.sp, self.si, self.sd, self.tdf = kec, sp, si, sd, tdf
        self._validate_params()
        self._finish_init()
        # after the model's delay line is checked: building the table the first time takes ~150 MB of temporaries
        self._table = fuzzy_table() if fuzzy == "table" else None

    # ----------------------------------------------------------- parameters
    def _validate_params(self) -> None:
        for name in ("kp", "ki", "kd", "sp", "si", "sd"):
            setattr(self, name, as_param(name, getattr(self, name), lo=0.0))
        for name in ("ke", "kec", "tdf"):
            setattr(self, name, as_param(name, getattr(self, name), lo=0.0, lo_open=True))

    def _params_changed(self) -> None:
        a = np.exp(-self.ts / self.tdf)
        self._a = a
        self._b = (1.0 - a) / self.ts  # gain of the filtered backward difference

    def _finish_init(self) -> None:
        self._params_changed()
        finish_init_with_model(self, self.model)

    # ----------------------------------------------------------------- loop
    def _reset_states(self, batch_size: int) -> None:
        if self.model.batch_size not in (1, batch_size):
            raise ValueError(f"model batch size {self.model.batch_size} does not match the controller's "
                             f"{batch_size} loops")
        self._smith.reset(batch_size, self._u_last)
        self.integral = np.broadcast_to(self._u_last, (batch_size,)).astype(float).copy()
        self._d = np.zeros(batch_size)
        self._e = np.zeros(batch_size)
        self._yfb = np.zeros(batch_size)
        self._first = True
        self._gains = (self.kp, self.ki, self.kd)

    def _fuzzy(self, e: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Scheduled gains ``(Kp, Ki, Kd)`` for error ``e`` and filtered rate ``d``."""
        if self._table is not None:
            dkp, dki, dkd = self._table.lookup(self.ke * e, self.kec * d)
        else:
            dkp, dki, dkd = infer(self.ke * e, self.kec * d)
        kp, ki, kd = self.kp + self.sp * dkp, self.ki + self.si * dki, self.kd + self.sd * dkd
        # max(k, 0) as the compiled fuzzy_gains' select: NaN and -0.0 give 0.0 on both paths
        return np.where(kp > 0.0, kp, 0.0), np.where(ki > 0.0, ki, 0.0), np.where(kd > 0.0, kd, 0.0)

    def _control(self, r: np.ndarray, y: np.ndarray) -> np.ndarray:
        ym, ym1 = self._smith.outputs()
        if self._compiled:
            coef, per_unit, n1 = table_args(self._table)
            yfb, e, d, kp, ki, kd, u_raw = _control_kernel(
                np.atleast_1d(r), y, ym, ym1, self._e, self._d, self._first, self._a, self._b, self.ke, self.kec,
                self.kp, self.ki, self.kd, self.sp, self.si, self.sd, self.integral, coef, per_unit, n1)
            self._gains = (kp, ki, kd)
            self._yfb, self._e, self._d, self._first = yfb, e, d, False
            return u_raw
        yfb = _smith_fb(y, ym, ym1)  # ym + (y - ym1): a bit-exact model gives y_fb = ym exactly
        e = r - yfb
        e_prev = e if self._first else self._e  # the first sample takes the rate as zero
        d = _rate(e, e_prev, self._d, self._a, self._b)
        kp, ki, kd = self._gains = self._fuzzy(e, d)
        self._yfb, self._e, self._d, self._first = yfb, e, d, False
        return _law(e, self.integral, d, kp, kd)

    def _commit(self, u: np.ndarray) -> None:
        kp, ki, kd = self._gains
        if self._compiled:
            p, m = self._smith.free, self._smith.delayed
            # the kernel updates the simulators' x and delay lines in place (fresh arrays
            # after reset/load_state, never shared with a saved state)
            self.integral = _commit_kernel(u, self._e, self._d, kp, ki, kd, self.ts,
                                           p.x, p._lag.phi, p._lag.c_new, p.n, p.buffer, p.k,
                                           m.x, m._lag.phi, m._lag.c_new, m.n, m.buffer, m.k, m._lag.c_old,
                                           m._fractional)
            p.k += 1
            m.k += 1
            return
        # Tracking anti-windup: the integrator follows the applied command
        # (equal to integral + Ki ts e when unsaturated), same form as pc.PI.
        self.integral = _track(u, self._e, self._d, kp, ki, kd, self.ts)
        self._smith.advance(u)

    def _bumpless(self, r: np.ndarray, y: np.ndarray, u: np.ndarray) -> None:
        # Redo the last commit with the current parameters and the command u,
        # so the next sample continues from u as an ordinary PID step would.
        e = np.broadcast_to(r - self._yfb, (self.batch_size,)).astype(float)
        kp, ki, kd = self._gains = self._fuzzy(e, self._d)
        self.integral = _track(u, e, self._d, kp, ki, kd, self.ts)

    def coefficients(self) -> dict[str, Any]:
        """:meth:`Controller.coefficients`, the initial gains ``kp``, ``ki``, ``kd``, the scaling ``ke``, ``kec``,
        ``sp``, ``si``, ``sd``, the rate filter's ``a``, ``b`` and the inference: ``table`` (the
        :class:`~papercd.control.fuzzy.FuzzyTable`, ``None`` for ``fuzzy="exact"``)."""
        return {**super().coefficients(), "kp": self.kp, "ki": self.ki, "kd": self.kd, "ke": self.ke, "kec": self.kec,
                "sp": self.sp, "si": self.si, "sd": self.sd, "a": self._a, "b": self._b, "table": self._table}

    def _fault_sum(self, u_raw: np.ndarray) -> np.ndarray:
        return u_raw + self.integral + self._d + self._smith.free.x + self._smith.delayed.x

    def _recover(self, bad: np.ndarray, r: np.ndarray, y: np.ndarray, u: np.ndarray) -> None:
        # models at the steady state of u; a fresh start of the PID from the last valid measurement:
        # zero rate, the gains of that error, the integral that gives u (the _bumpless rule)
        self._smith.reinit(bad, u)
        ym, ym1 = self._smith.outputs()
        yfb = _smith_fb(y, ym, ym1)
        e = r - yfb
        d = np.zeros(self.batch_size)
        kp, ki, kd = self._fuzzy(e, d)
        integral = _track(u, e, d, kp, ki, kd, self.ts)
        self.integral = np.where(bad, integral, self.integral)
        self._yfb = np.where(bad, yfb, self._yfb)
        self._e = np.where(bad, e, self._e)
        self._d = np.where(bad, d, self._d)
        self._gains = tuple(np.where(bad, g, np.broadcast_to(old, (self.batch_size,)))
                            for g, old in zip((kp, ki, kd), self._gains))

    @property
    def gains(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The gains ``(Kp, Ki, Kd)`` used at the last sample, each ``(B,)``."""
        return tuple(np.broadcast_to(g, (self.batch_size,)).copy() for g in self._gains)  # type: ignore

    # -------------------------------------------------------------- linear
    def linear_form(self, index: int = 0) -> LinearForm:
        """The frozen-gain PID-Smith at the initial gains ``kp, ki, kd`` (fuzzy adaptation off).

        Inputs ``[r, y, w]``, outputs ``[u, z]`` with ``z = G_m u`` (the model
        lag's state) and ``w(t) = z(t - l_m)``. Continuous: ``kp + ki/s +
        kd s/(tdf s + 1)`` on ``e = r - (z + y - w)``, lag ``K_m/(T_m s + 1)``.
        Discrete: exactly the recursion :meth:`step` runs with ``sp = si = sd
        = 0`` and no limits (states ``[I, d_prev, e_prev, z]``).
        """
        import control as ct

        kp, ki, kd, tdf = (self._p(name, index) for name in ("kp", "ki", "kd", "tdf"))
        ts = self.ts
        km, tm, lm = self._smith.parameters(index)
        # ---- continuous: states [I, xd, xm]; e = r - y + w - xm; D = (kd/tdf)(e - xd), xd' = (e - xd)/tdf
        ce = np.array([0.0, 0.0, -1.0])
        de = np.array([1.0, -1.0, 1.0])
        g = kd / tdf
        cu = (kp + g) * ce + np.array([1.0, -g, 0.0])
        du = (kp + g) * de
        a = np.zeros((3, 3))
        b = np.zeros((3, 3))
        a[0], b[0] = ki * ce, ki * de
        a[1], b[1] = (ce - np.array([0.0, 1.0, 0.0])) / tdf, de / tdf
        a[2], b[2] = km / tm * cu, km / tm * du
        a[2, 2] -= 1.0 / tm
        cont = ct.ss(a, b, np.vstack([cu, [0.0, 0.0, 1.0]]), np.vstack([du, np.zeros(3)]))
        # ---- discrete: states [I, d_prev, e_prev, xm]
        al = float(np.exp(-ts / tdf))
        be = (1.0 - al) / ts
        phim = float(np.exp(-ts / tm))
        cm = km * (1.0 - phim)
        ce = np.array([0.0, 0.0, 0.0, -1.0])
        de = np.array([1.0, -1.0, 1.0])
        # d = al d_prev + be (e - e_prev)
        cdv = al * np.array([0.0, 1.0, 0.0, 0.0]) + be * (ce - np.array([0.0, 0.0, 1.0, 0.0]))
        ddv = be * de
        cu = kp * ce + np.array([1.0, 0.0, 0.0, 0.0]) + kd * cdv
        du = kp * de + kd * ddv
        ad = np.zeros((4, 4))
        bd = np.zeros((4, 3))
        ad[0], bd[0] = np.array([1.0, 0.0, 0.0, 0.0]) + ki * ts * ce, ki * ts * de
        ad[1], bd[1] = cdv, ddv
        ad[2], bd[2] = ce, de
        ad[3], bd[3] = cm * cu, cm * du
        ad[3, 3] += phim
        disc = ct.ss(ad, bd, np.vstack([cu, [0.0, 0.0, 0.0, 1.0]]), np.vstack([du, np.zeros(3)]), ts)
        # a fractional model delay: z becomes the lag behind the fraction, the port delays the whole samples
        return LinearForm(cont, fractional_model_port(disc, km, tm, lm), (self._smith.port_delay(index),))
