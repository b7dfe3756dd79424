"""The discrete-time controller interface every papercd controller shares.

A controller is called once per sample, ``u = controller.step(r, y)``. The
base class does the parts every real implementation needs and that are easy
to get wrong when each controller re-does them:

* **batch axis**: parameters may be 1-D arrays; states are arrays of shape
  ``(B,)``, so one object runs ``B`` independent loops (one loop, CD zones,
  a Monte Carlo batch all use the same code);
* **invalid measurements**: a ``y`` that is NaN, inf or outside the
  physical range ``[y_min, y_max]`` is replaced by the last valid one and
  counted in :attr:`nan_count`; the command stays finite;
* **faulted states**: after every sample the loop's states are checked
  (their sum with the raw command must be finite); a loop whose states
  overflowed is re-initialised bumplessly from the last valid measurement
  and the applied command and counted in :attr:`recovery_count`, so a
  controller never freezes silently on a NaN state;
* **limits**: range ``[u_min, u_max]`` and rate ``|du| <= rate_limit * ts``;
  the *applied, limited* command is what :meth:`_commit` hands to every
  observer and internal model, so nothing winds up;
* **manual mode and bumpless transfer**: :meth:`set_manual` /
  :meth:`set_auto`; :meth:`set_params` changes tuning without a bump;
* **state save / restore**: :meth:`state` (JSON data, exact) /
  :meth:`load_state` (every entry checked before any is set).

A class also carries what the rest of papercd needs to know about its kind:
:attr:`Controller.kind` (setting it registers the class in
:mod:`papercd.control.registry`, so configuration files, sweeps and the tuner
know it), :attr:`Controller.model_args`, :attr:`Controller.fixed_defaults` and
:meth:`Controller.search_space` (the tuner's box). One new module with one
class adds a controller kind everywhere.

A subclass implements ``_reset_states(B)``, ``_control(r, y)`` (observer
correction and the raw command), ``_commit(u)`` (propagate internal states
with the applied command), ``_bumpless(r, y, u)`` and ``linear_form()``, and
for the fault check ``_fault_sum(u_raw)`` and ``_recover(bad, r, y, u)``.

The measurement range
---------------------
``y_min`` and ``y_max`` (scalars or one value per loop) bound what a
measurement can physically be; the default is ``[-MAX_ABS, MAX_ABS]`` with
``MAX_ABS = sqrt(DBL_MAX) ~ 1.34e154`` (:mod:`papercd._validation`), the
largest magnitude whose square is finite: a bound of the number format, not
of any process, beyond which a value can only be an overflowed or corrupted
number. It turns away the reproducers of a frozen loop (a sample of 1e300 or
of DBL_MAX) and leaves every real measurement alone; a real installation
should give its sensor's range (basis weight ``[0, 200]`` g/m^2, say), which
also stops a large finite spike from upsetting the observer.
"""

from __future__ import annotations

import copy
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Callable, ClassVar, Mapping

import numpy as np

from .._jit import inline, py_func
from .._state import StateError, decode_array, decode_float, encode
from .._validation import MAX_ABS, as_param, check_no_kwargs, check_number_type, check_scalar_positive, named_batch_size

__all__ = ["Controller", "LinearForm", "rate_bounds", "measurement_ok", "StateError"]

#: version of the :meth:`Controller.state` layout
STATE_FORMAT = 1


@dataclass
class LinearForm:
    """Linear structure of a controller, internal dead times kept exact.

    The controller is the interconnection ``[u; z] = P [r; y; w]`` with
    ``w_i(t) = z_i(t - delays[i])``: a delay-free state-space ``P`` (inputs
    ``r, y, w_1..w_m``; outputs ``u, z_1..z_m``) and ``m`` exact delays.
    Controllers without internal delays have ``m = 0``.

    Attributes
    ----------
    continuous : control.StateSpace
        Continuous-time ``P`` (the equivalent the discrete controller
        approximates for small ``ts``).
    discrete : control.StateSpace
        Discrete-time ``P`` with sample time ``ts``; its delay ports are the
        whole samples ``n`` of ``delay = (n + f) ts`` (:meth:`discrete_steps`):
        a fraction ``f`` is carried exactly by ``z`` itself (the model lag behind
        ``f ts``, the modified z-transform, or the fractionally delayed command).
    delays : tuple of float
        Dead time of each delay port in seconds.
    """

    continuous: Any
    discrete: Any
    delays: tuple[float, ...] = field(default_factory=tuple)

    def _eval(self, sys: Any, s: np.ndarray, delay_factor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a, b, c, d = (np.asarray(m, dtype=complex) for m in (sys.A, sys.B, sys.C, sys.D))
        nx = a.shape[0]
        m = len(self.delays)
        cr = np.empty(s.size, dtype=complex)
        cy = np.empty(s.size, dtype=complex)
        eye = np.eye(nx)
        for i, si in enumerate(s):
            p = d + c @ np.linalg.solve(si * eye - a, b) if nx else d.copy()
            if m:
                dly = np.diag(delay_factor[:, i])
                p_uw, p_zw = p[0, 2:], p[1:, 2:]
                rhs = p[1:, :2]
                zsol = np.linalg.solve(np.eye(m) - p_zw @ dly, rhs)
                g = p[0, :2] + p_uw @ dly @ zsol
            else:
                g = p[0, :2]
            cr[i], cy[i] = g[0], g[1]
        return cr, cy

    def discrete_steps(self) -> tuple[int, ...]:
        """Whole samples of each delay port of the discrete form: ``floor(delay / ts)`` (to ``1e-9`` samples)."""
        from ..plant.fopdt import delay_split

        n, _ = delay_split(np.asarray(self.delays, dtype=float).reshape(-1), float(self.discrete.dt))
        return tuple(int(v) for v in n)

    def frequency_response(self, omega: Any, *, discrete: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Exact complex gains ``(C_r, C_y)`` with ``u = C_r r + C_y y``.

        Parameters
        ----------
        omega : array_like
            Frequencies in rad/s.
        discrete : bool
            Evaluate the discrete form at ``z = exp(j omega ts)`` instead of the
            continuous one at ``s = j omega``.

        Returns
        -------
        tuple of numpy.ndarray
            ``C_r(j omega)`` and ``C_y(j omega)``. The feedback part is
            ``C_fb = -C_y``.
        """
        w = np.atleast_1d(np.asarray(omega, dtype=float))
        if discrete:
            ts = float(self.discrete.dt)
            z = np.exp(1j * w * ts)
            n = np.array(self.discrete_steps(), dtype=float)
            return self._eval(self.discrete, z, z[None, :] ** (-n[:, None]) if len(n) else np.zeros((0, w.size)))
        s = 1j * w
        tau = np.asarray(self.delays, dtype=float)
        return self._eval(self.continuous, s, np.exp(-s[None, :] * tau[:, None]) if tau.size else np.zeros((0, w.size)))


#: one step down (or up) of a float ``a`` is at least ``|a| * _EPS`` (2**-52), or the smallest subnormal
_EPS = 2.0**-52
_SUBNORMAL = 5e-324


def rate_bounds(u_last: Any, du: Any) -> tuple[Any, Any]:
    """The rate window ``[lo, hi]`` around ``u_last`` with ``|u - u_last| <= du`` exact in floating point.

    ``u_last + du`` rounded to the nearest double can exceed ``du`` away from
    ``u_last`` (by up to half an ulp of ``u_last``: ``100 + 1e-9`` is 1.0000036e-9
    above 100). Where the rounded bound's distance ``fl(hi - u_last)`` exceeds
    ``du``, the bound moves one step or two towards ``u_last`` (never past it),
    which puts it strictly inside the exact window; rounding being monotone,
    every command between the bounds then has ``fl(|u - u_last|) <= du``.
    Scalars or arrays; written with selects only, the same arithmetic as the
    compiled kernels' limiter.
    """
    hi = u_last + du
    step = np.abs(hi) * _EPS
    step = np.where(step > _SUBNORMAL, step, _SUBNORMAL)
    hi = np.where(hi - u_last > du, hi - step, hi)
    hi = np.where(hi < u_last, u_last, hi)
    lo = u_last - du
    step = np.abs(lo) * _EPS
    step = np.where(step > _SUBNORMAL, step, _SUBNORMAL)
    lo = np.where(u_last - lo > du, lo + step, lo)
    lo = np.where(lo > u_last, u_last, lo)
    return lo, hi


@inline
def measurement_ok(y, y_min, y_max):
    """Whether a measurement is valid: inside ``[y_min, y_max]`` (so a NaN is not, nor an inf; scalars or arrays)."""
    return (y >= y_min) & (y <= y_max)


_ok = py_func(measurement_ok)


class Controller(ABC):
    """Base class of papercd's discrete-time controllers.

    Parameters
    ----------
    ts : float
        Sample time in seconds, ``> 0``.
    u_min, u_max : float or array_like, optional
        Output limits (``u_min < u_max``); ``None`` means unlimited.
    rate_limit : float or array_like, optional
        Largest ``|u[k] - u[k-1]| / ts``, ``> 0``.
    u0 : float or array_like
        Command before the first sample (and the manual output at start).
    y_min, y_max : float or array_like, optional
        Physical range of the measurement (``y_min < y_max``): a sample
        outside it is invalid, like a NaN (held, counted in :attr:`nan_count`).
        Default ``-1.34e154`` and ``1.34e154`` (``sqrt`` of the largest
        double: a bound of the number format, not of a process; give the
        sensor's range). A setpoint outside it is held too.

    Attributes
    ----------
    nan_count : numpy.ndarray of int64, shape (B,)
        Invalid measurements (NaN, inf or outside ``[y_min, y_max]``) held so far.
    recovery_count : numpy.ndarray of int64, shape (B,)
        Samples after which a loop's states were found non-finite and re-initialised.
    """

    #: names of the tunable parameters (batchable, changed by :meth:`set_params`)
    param_names: ClassVar[tuple[str, ...]] = ()
    #: names of the state attributes saved by :meth:`state`
    state_names: ClassVar[tuple[str, ...]] = ()
    #: what each entry of :attr:`state_names` holds, for :meth:`load_state`'s checks (default: inferred
    #: from the attribute's value, see ``_state_kind``):
    #: ``"vec"`` a finite float array ``(B,)``, ``"vec1"`` ``(1,)`` or ``(B,)``, ``"bool"``, ``"count"``
    #: an int ``>= 0``, ``"speed"`` a positive float or ``(B,)`` array, ``"gains"`` three ``"vec1"``,
    #: ``"ring"`` a finite float array of the attribute's current shape
    state_kinds: ClassVar[Mapping[str, str]] = MappingProxyType({})
    #: whether the controller reads the measured machine speed (see :meth:`set_speed`)
    uses_speed: ClassVar[bool] = False
    #: joint limiter installed by :meth:`set_limit_hook` (``None``: the per-loop limits only)
    limit_hook: Callable[[np.ndarray, Callable[[np.ndarray], np.ndarray]], np.ndarray] | None = None
    #: the kind's name in configuration files and :mod:`papercd.control.registry` (lower case). A class
    #: that sets it in its own body is registered when it is defined; a subclass that does not is
    #: not registered (it does not inherit its parent's kind).
    kind: ClassVar[str | None] = None
    #: constructor arguments that carry the nominal process: ``"model"`` (an FOPDT) or ``"delay"``
    #: (its dead time); the tuner and ``papercd tune`` fill them from the nominal plant
    model_args: ClassVar[tuple[str, ...]] = ()
    #: constructor arguments the tuner holds at these values unless the caller fixes them
    fixed_defaults: ClassVar[Mapping[str, Any]] = MappingProxyType({})
    #: names of the observer's estimates :meth:`observer_record` gives (``()``: the controller has no observer)
    observer_names: ClassVar[tuple[str, ...]] = ()

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if cls.__dict__.get("kind") is not None:
            from .registry import register_controller

            register_controller(cls.kind, cls)

    @classmethod
    def search_space(cls, K: float, T: float, l: float) -> list[tuple[str, float, float]] | None:
        """The tuner's search box for this kind around a nominal process ``K e^{-l s} / (T s + 1)``.

        Parameters
        ----------
        K, T, l : float
            Nominal gain (``> 0``), time constant (``> 0``) and dead time
            (``> 0``; :func:`papercd.tune` passes ``0.1 T`` for a delay-free model).

        Returns
        -------
        list of (name, low, high) or None
            Constructor parameters searched on a log scale between ``low`` and
            ``high`` (``ko`` stands for ``wo = ko wc``); ``None``: the kind
            cannot be tuned (the base class's answer).
        """
        return None

    def __init__(self, ts: float, *, u_min: Any = None, u_max: Any = None, rate_limit: Any = None,
                 u0: Any = 0.0, y_min: Any = None, y_max: Any = None) -> None:
        self.ts = check_scalar_positive("ts", ts)
        self.y_min = as_param("y_min", -MAX_ABS if y_min is None else y_min)
        self.y_max = as_param("y_max", MAX_ABS if y_max is None else y_max)
        if np.any(self.y_min >= self.y_max):
            raise ValueError(f"y_min must be < y_max, got y_min={y_min!r}, y_max={y_max!r}")
        self.u_min = as_param("u_min", u_min, allow_none=True)
        self.u_max = as_param("u_max", u_max, allow_none=True)
        if self.u_min is not None and self.u_max is not None and np.any(self.u_min >= self.u_max):
            raise ValueError(f"u_min must be < u_max, got u_min={u_min!r}, u_max={u_max!r}")
        self.rate_limit = as_param("rate_limit", rate_limit, lo=0.0, lo_open=True, allow_none=True)
        self.u0 = as_param("u0", u0)
        self._manual = False
        self._u_manual: np.ndarray | None = None

    # ----------------------------------------------------------------- set-up
    def _finish_init(self) -> None:
        """Call at the end of a subclass ``__init__``: fixes the batch size, derives the coefficients, resets."""
        self.batch_size = named_batch_size(self._batch_arrays())
        self._params_changed()
        self.reset()

    def _batch_arrays(self) -> dict[str, Any]:
        """Every array that fixes the batch size, by the name an error message gives it (subclasses add)."""
        arrays = {n: getattr(self, n) for n in self.param_names}
        arrays.update(u_min=self.u_min, u_max=self.u_max, rate_limit=self.rate_limit, u0=self.u0, y_min=self.y_min,
                      y_max=self.y_max)
        return arrays

    def _signal(self, name: str, value: Any) -> np.ndarray:
        """``r`` or ``y`` of :meth:`step` as a float array: a real scalar, or one value per loop."""
        check_number_type(name, value)
        try:
            a = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"{name} must be a real number or an array of {self.batch_size}, got {value!r}") from exc
        if a.ndim != 0 and a.shape != (self.batch_size,):
            raise ValueError(f"{name} must be a scalar or have shape ({self.batch_size},), one value per loop of "
                             f"this controller, got shape {a.shape}")
        return a

    def reset(self, batch_size: int | None = None) -> None:
        """Return to the initial state (optionally for a different batch size).

        Parameters
        ----------
        batch_size : int, optional
            Number of loops; only allowed to differ from the parameters' batch
            size when all parameters are scalars.
        """
        if batch_size is not None and batch_size != self.batch_size:
            if self.batch_size != 1:
                raise ValueError(
                    f"controller parameters have batch size {self.batch_size}, cannot run {batch_size} loops")
            self.batch_size = int(batch_size)
        b = self.batch_size
        u0 = self._clip_range(np.broadcast_to(self.u0, (b,)).astype(float))
        self._u_last = u0.copy()
        # before any valid sample the hold value is 0, clipped into the measurement range
        hold = np.broadcast_to(np.where(self.y_min > 0.0, self.y_min, np.where(self.y_max < 0.0, self.y_max, 0.0)),
                               (b,))
        self._y_last = hold.copy()
        self._r_last = hold.copy()
        self.nan_count = np.zeros(b, dtype=np.int64)
        self.recovery_count = np.zeros(b, dtype=np.int64)
        # scalar bounds (the common case): the check is two reductions per sample
        self._y_scalar = (float(self.y_min[0]), float(self.y_max[0])) \
            if self.y_min.size == 1 and self.y_max.size == 1 else None
        self._reset_states(b)

    # ------------------------------------------------------------ main entry
    def step(self, r: Any, y: Any) -> np.ndarray | float:
        """One sample: read setpoint ``r`` and measurement ``y``, return the command.

        Parameters
        ----------
        r, y : float or array_like
            Setpoint and measurement, scalars or arrays of shape ``(B,)``.

        Returns
        -------
        float or numpy.ndarray
            The applied (limited) command; a float for a single loop fed scalars.
        """
        scalar = np.ndim(r) == 0 and np.ndim(y) == 0 and self.batch_size == 1
        r = self._signal("r", r)
        ok = _ok(r, self.y_min, self.y_max)
        if not np.all(ok):
            r = np.where(ok, r, self._r_last)  # a setpoint that is not a valid measurement is held too
        y = np.broadcast_to(self._signal("y", y), (self.batch_size,))
        with np.errstate(all="ignore"):
            u = self.step_array(r, y)
        return float(u[0]) if scalar else u.copy()

    def step_array(self, r: Any, y: np.ndarray) -> np.ndarray:
        """Like :meth:`step`, for the engine: ``y`` of shape ``(B,)``, ``r`` valid, returns the internal array.

        The engine runs this under ``numpy.errstate`` and has validated ``r``;
        this path skips those checks because it runs once per sample.
        """
        rng = self._y_scalar
        if rng is None or not (y.min() >= rng[0] and y.max() <= rng[1]):  # a NaN fails both comparisons
            good = _ok(y, self.y_min, self.y_max)
            if not good.all():
                # Hold the last valid measurement and count the bad sample.
                self.nan_count += ~good
                y = np.where(good, y, self._y_last)
        u_raw = self._control(r, y)
        u_want = self._u_manual if self._manual else u_raw
        u = self._limit(u_want) if self.limit_hook is None else self.limit_hook(u_want, self._limit)
        self._commit(u)
        # Fault check: the raw command and the committed states are finite (one reduction when they
        # are: a finite sum of finite values; an overflowing one goes on to the element-wise test)
        total = self._fault_sum(u_raw)
        if not np.isfinite(total.sum()):
            bad = ~np.isfinite(total)
            if bad.any():
                self.recovery_count += bad
                self._recover(bad, np.broadcast_to(r, bad.shape), y, u)
        self._u_last = u
        self._y_last = y
        self._r_last = r
        return u

    def _limit(self, u_raw: np.ndarray) -> np.ndarray:
        """Per-loop limiting: non-finite -> last command, then the rate limit, then the range.

        Written as selects with the same comparisons as the compiled kernels' ``_limit``
        (:mod:`papercd.sim.fast`), so both give the same bits, signs of zero included
        (``np.maximum`` of ``0.0`` and ``-0.0`` returns either, depending on numpy's SIMD path).
        """
        u = u_raw
        if not np.isfinite(u.sum()):
            u = np.where(np.isfinite(u), u, self._u_last)
        if self.rate_limit is not None:
            ul, du = self._u_last, self.rate_limit * self.ts
            lo, hi = rate_bounds(ul, du)
            u = np.where(lo > u, lo, u)
            u = np.where(hi < u, hi, u)
        return self._clip_range(u)

    def _clip_range(self, u: np.ndarray) -> np.ndarray:
        if self.u_min is not None:
            u = np.where(self.u_min > u, self.u_min, u)
        if self.u_max is not None:
            u = np.where(self.u_max < u, self.u_max, u)
        return u

    # ------------------------------------------------- modes and parameters
    def set_limit_hook(self, hook: Callable[[np.ndarray, Callable[[np.ndarray], np.ndarray]], np.ndarray] | None
                       ) -> None:
        """Install a limiter that acts on all loops of the batch at once (``None`` removes it).

        Every sample, ``hook(u_raw, limit)`` receives the raw commands ``(B,)``
        and this controller's own per-loop limiting ``limit`` (non-finite hold,
        rate limit, range) and returns the commands to apply. The controller
        commits what the hook returns, so its observers and internal models
        follow the applied command. Used for constraints that couple loops,
        e.g. the neighbour limits of a CD actuator beam
        (:class:`papercd.control.cd.DecentralisedCD`). A controller with a hook
        runs on the numpy engine.

        Parameters
        ----------
        hook : callable or None
            ``hook(u_raw, limit) -> u``, with ``u`` of shape ``(B,)``.
        """
        if hook is not None and not callable(hook):
            raise TypeError(f"hook must be callable or None, got {type(hook).__name__}")
        self.limit_hook = hook

    def set_manual(self, u: Any) -> None:
        """Switch to manual: the output is ``u`` (limited) while observers keep tracking."""
        v = as_param("u", u)
        if v.size not in (1, self.batch_size):
            raise ValueError(f"u has {v.size} values but the controller runs {self.batch_size} loop(s)")
        self._manual = True
        self._u_manual = np.broadcast_to(v, (self.batch_size,)).astype(float)

    def set_auto(self) -> None:
        """Switch back to automatic without a bump in the command."""
        if self._manual:
            self._manual = False
            self._bumpless(self._r_last, self._y_last, self._u_last)

    @property
    def manual(self) -> bool:
        """Whether the controller is in manual mode."""
        return self._manual

    def set_params(self, **params: Any) -> None:
        """Change tuning parameters while running, without a bump in the command.

        Parameters
        ----------
        **params
            Any of :attr:`param_names`; validated like the constructor's.
        """
        unknown = set(params) - set(self.param_names)
        check_no_kwargs(f"{type(self).__name__}.set_params()", {k: params[k] for k in unknown}, self.param_names)
        new = copy.copy(self)
        for k, v in params.items():
            setattr(new, k, v)
        new._validate_params()
        for k in params:
            size = np.size(getattr(new, k))
            if size not in (1, self.batch_size):
                raise ValueError(f"{k} has {size} values but the controller runs {self.batch_size} loop(s): "
                                 "a parameter is a scalar or one value per loop")
        new._params_changed()  # derived coefficients are checked before anything changes here
        for k in params:
            setattr(self, k, getattr(new, k))
        self._params_changed()
        self._bumpless(self._r_last, self._y_last, self._u_last)

    def _validate_params(self) -> None:
        """Re-validate parameters set by :meth:`set_params` (subclasses override)."""

    def _params_changed(self) -> None:
        """Recompute derived coefficients after a parameter change (subclasses override)."""

    def set_speed(self, speed: Any) -> None:
        """Receive the measured relative machine speed (ignored unless :attr:`uses_speed`)."""

    # --------------------------------------------------------- observer
    def observer_record(self) -> np.ndarray:
        """What the controller's observer computed at the last sample, shape ``(len(observer_names) + 2, B)``.

        For the ADRC family: the estimates the control law used (named
        :attr:`observer_names`, the last one the total-disturbance estimate),
        then the ESO's measurement ``y_fb`` and the input ``u_eso`` its
        prediction used; NaN before the first sample.
        ``simulate(..., observer=True)`` records it every sample
        (:attr:`papercd.SimResult.observer`).

        Raises
        ------
        TypeError
            If the controller has no observer (:attr:`observer_names` is empty).
        """
        raise TypeError(f"{type(self).__name__} has no observer to record (only the ADRC family has one)")

    def coefficients(self) -> dict[str, Any]:
        """The derived coefficients one sample computes with, by name (arrays ``(1,)`` or ``(B,)``).

        With :meth:`state` this is what a compiled kernel needs to run the
        controller's arithmetic (:mod:`papercd.sim.fast`): parameters and the
        numbers derived from them, and under ``_sim_*`` the internal models'
        :attr:`~papercd.plant.fopdt.DiscreteFOPDT.coefficients`. The base class
        gives the limits: ``du = rate_limit ts`` (``inf`` without a rate
        limit), ``lo`` / ``hi`` (``u_min`` / ``u_max``, ``-inf`` / ``inf`` when
        absent) and the measurement range ``y_min`` / ``y_max``.
        """
        inf = np.full(1, np.inf)
        out: dict[str, Any] = {"du": inf if self.rate_limit is None else self.rate_limit * self.ts,
                               "lo": -inf if self.u_min is None else self.u_min,
                               "hi": inf if self.u_max is None else self.u_max,
                               "y_min": self.y_min, "y_max": self.y_max}
        for n, sim in self._sim_entries().items():
            out[n] = None if sim is None else sim.coefficients
        return out

    # --------------------------------------------------------- fault check
    def _fault_sum(self, u_raw: np.ndarray) -> np.ndarray:
        """``u_raw`` plus the committed states, in a fixed order (non-finite: the loop is faulted).

        The default adds every float state of :attr:`state_names` with one value per loop (a
        ``(B,)`` array) in that order, so a new class is covered without writing this; the
        classes with compiled kernels override it with the sum their kernels form.
        """
        total = u_raw
        for n in self.state_names:
            v = getattr(self, n)
            if isinstance(v, np.ndarray) and v.dtype.kind == "f" and v.shape == u_raw.shape:
                total = total + v
        return total

    def _recover(self, bad: np.ndarray, r: np.ndarray, y: np.ndarray, u: np.ndarray) -> None:
        """Re-initialise the loops ``bad`` (a ``(B,)`` mask) so that the next command equals ``u``.

        ``y`` is the last valid measurement, ``u`` the applied command, ``r`` the setpoint.
        The default runs :meth:`_bumpless` and keeps the other loops' ``(B,)`` states as they
        were; controllers with internal models override it (their models restart at the
        steady state of ``u``).
        """
        keep = {n: np.array(v) for n in self.state_names
                if isinstance(v := getattr(self, n), np.ndarray) and v.shape == bad.shape}
        self._bumpless(r, y, u)
        for n, old in keep.items():
            new = getattr(self, n)
            if isinstance(new, np.ndarray) and new.shape == bad.shape:
                setattr(self, n, np.where(bad, new, old))

    # --------------------------------------------------------- state
    def _sim_entries(self) -> dict[str, Any]:
        """Internal model simulators (``DiscreteFOPDT``) saved in the state, by entry name (``None``: absent)."""
        return {}

    def state(self, *, arrays: bool = False) -> dict[str, Any]:
        """Everything needed to continue exactly, as plain JSON data (see :meth:`load_state`).

        ``json.loads(json.dumps(c.state()))`` loads back into the same
        continuation, bit for bit (:mod:`papercd._state` gives the encoding:
        arrays as ``{"dtype", "shape", "data"}``, non-finite numbers as the
        strings ``"nan"``, ``"inf"``, ``"-inf"``; strict JSON).

        Parameters
        ----------
        arrays : bool
            Give numpy arrays (copies) instead of their JSON encoding: the same
            entries, for in-process use (what ``simulate``'s ``final_state``
            and the compiled path use; a large delay line costs more to
            encode than to copy).

        Returns
        -------
        dict
            ``format``, ``cls``, ``batch_size``, the base entries (``_u_last``,
            ``_y_last``, ``_r_last``, ``nan_count``, ``recovery_count``,
            ``_manual``, ``_u_manual``), the class's :attr:`state_names` and
            its internal models' states.
        """
        st: dict[str, Any] = {"format": STATE_FORMAT, "cls": type(self).__name__, "batch_size": self.batch_size}
        for n in self.state_names:
            st[n] = encode(getattr(self, n), arrays)
        for n in ("_u_last", "_y_last", "nan_count", "recovery_count", "_manual", "_u_manual"):
            st[n] = encode(getattr(self, n), arrays)
        st["_r_last"] = encode(np.array(np.broadcast_to(np.asarray(self._r_last, dtype=float), (self.batch_size,))),
                               arrays)
        for n, sim in self._sim_entries().items():
            st[n] = None if sim is None else encode(sim.state(), arrays)
        return st

    def _base_state_keys(self) -> tuple[str, ...]:
        return ("format", "cls", "batch_size", "_u_last", "_y_last", "_r_last", "nan_count", "recovery_count",
                "_manual", "_u_manual")

    def load_state(self, state: dict[str, Any], *, copy: bool = True) -> None:
        """Restore a state from :meth:`state` (or its JSON round trip) of a controller of the same kind.

        Every entry is checked (present, known, of the right type, shape and
        range) before any is set, so a refused state leaves the controller as
        it was.

        Parameters
        ----------
        state : dict
            From :meth:`state`, either form.
        copy : bool
            ``False`` takes the numpy arrays of ``state`` over instead of
            copying them (the caller gives them up; the compiled engine hands
            its fresh arrays back so, without a second copy of the delay lines).

        Raises
        ------
        StateError
            A ``ValueError`` naming the missing, unknown or malformed entry.
        """
        if not isinstance(state, dict):
            raise StateError(f"state must be a dict from {type(self).__name__}.state(), got {type(state).__name__}")
        name = type(self).__name__
        if state.get("cls") != name or state.get("batch_size") != self.batch_size:
            raise StateError(f"state is of a {state.get('cls')} with batch size {state.get('batch_size')}, "
                             f"not of this {name} with batch size {self.batch_size}")
        sims = self._sim_entries()
        expected = (*self._base_state_keys(), *self.state_names, *sims)
        missing = [k for k in expected if k not in state]
        if missing:
            raise StateError(f"state has no entry {', '.join(repr(k) for k in missing)} (a {name} state has "
                             f"{', '.join(expected)})")
        unknown = [k for k in state if k not in expected]
        if unknown:
            raise StateError(f"state has unknown entry {', '.join(repr(k) for k in unknown)} (a {name} state has "
                             f"{', '.join(expected)})")
        if state["format"] != STATE_FORMAT:
            raise StateError(f"state entry 'format' must be {STATE_FORMAT}, got {state['format']!r}")
        b = self.batch_size
        new: dict[str, Any] = {}
        for n in self.state_names:
            new[n] = self._decode(n, self._state_kind(n), state[n], copy)
        for n in ("_u_last", "_y_last"):
            new[n] = decode_array(n, state[n], (b,), copy=copy)
        new["_r_last"] = decode_array("_r_last", state["_r_last"], (b,), copy=copy)
        for n in ("nan_count", "recovery_count"):
            v = decode_array(n, state[n], (b,), "int64")
            if np.any(v < 0):
                raise StateError(f"state entry {n!r} must count (>= 0), got {v.tolist()[:5]}")
            new[n] = v
        new["_manual"] = self._decode("_manual", "bool", state["_manual"])
        um = state["_u_manual"]
        new["_u_manual"] = None if um is None else decode_array("_u_manual", um, (b,))
        loaded = {}
        for n, sim in sims.items():
            if (sim is None) != (state[n] is None):
                raise StateError(f"state entry {n!r} does not match this controller's internal model "
                                 f"({'none' if sim is None else 'a simulator'})")
            if sim is not None:
                loaded[n] = sim.check_state(state[n], n, copy=copy)
        # everything checked: set it
        for n, v in new.items():
            setattr(self, n, v)
        for n, v in loaded.items():
            sims[n].load_state(v, copy=False)  # checked and copied (if asked) above
        self._state_loaded()

    def _state_kind(self, name: str) -> str:
        """What entry ``name`` holds (:attr:`state_kinds`; else inferred from the attribute's current value)."""
        kind = self.state_kinds.get(name)
        if kind is not None:
            return kind
        v = getattr(self, name)
        if isinstance(v, (bool, np.bool_)):
            return "bool"
        if isinstance(v, (int, np.integer)):
            return "count"
        if isinstance(v, np.ndarray) and v.shape not in ((self.batch_size,), (1,)):
            return "ring"  # any other array: the shape it has
        return "vec1" if isinstance(v, np.ndarray) and v.shape == (1,) else "vec"

    def _decode(self, name: str, kind: str, value: Any, copy: bool = True) -> Any:
        """One :attr:`state_names` entry checked against its kind (see :attr:`state_kinds`)."""
        b = self.batch_size
        if kind == "vec":
            return decode_array(name, value, (b,))
        if kind == "vec1":
            return decode_array(name, value, (b,), shapes=((1,),))
        if kind == "bool":
            if not isinstance(value, (bool, np.bool_)):
                raise StateError(f"state entry {name!r} must be true or false, got {value!r}")
            return bool(value)
        if kind == "count":
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < 0:
                raise StateError(f"state entry {name!r} must be an integer >= 0, got {value!r}")
            return int(value)
        if kind == "speed":
            if isinstance(value, (dict, np.ndarray)):
                v = decode_array(name, value, (b,))
                ok = bool(np.all(v > 0))
            else:
                v = decode_float(name, value)
                ok = v > 0
            if not ok:
                raise StateError(f"state entry {name!r} must be a speed > 0, got {value!r}")
            return v
        if kind == "gains":
            if not isinstance(value, (list, tuple)) or len(value) != 3:
                raise StateError(f"state entry {name!r} must hold three gains, got {value!r}")
            out = tuple(decode_array(f"{name}[{i}]", g, (b,), shapes=((1,),)) for i, g in enumerate(value))
            if any(np.any(g < 0) for g in out):
                raise StateError(f"state entry {name!r} must hold gains >= 0")
            return out
        if kind == "ring":
            return decode_array(name, value, getattr(self, name).shape, copy=copy)
        raise ValueError(f"unknown state kind {kind!r} of entry {name!r}")  # pragma: no cover - class definition

    def _state_loaded(self) -> None:
        """Recompute what depends on loaded state (subclasses override)."""

    # ------------------------------------------------------- subclass hooks
    # Abstract: a controller class that misses one cannot be instantiated at all.
    @abstractmethod
    def _reset_states(self, batch_size: int) -> None:
        """Create the internal states for ``batch_size`` loops."""

    @abstractmethod
    def _control(self, r: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Observer correction with ``y(k)`` and the raw command ``u(k)``."""

    @abstractmethod
    def _commit(self, u: np.ndarray) -> None:
        """Propagate every internal state and model with the applied command."""

    @abstractmethod
    def _bumpless(self, r: np.ndarray, y: np.ndarray, u: np.ndarray) -> None:
        """Set internal states so that the next command equals ``u``."""

    @abstractmethod
    def linear_form(self, index: int = 0) -> LinearForm:
        """Linear structure of loop ``index`` (see :class:`LinearForm`)."""

    # ------------------------------------------------------------ helpers
    def _p(self, name: str, index: int) -> float:
        """Scalar value of parameter ``name`` for batch element ``index``."""
        v = getattr(self, name)
        return float(v[index] if v.size > 1 else v[0])

    def params(self, index: int | None = None) -> dict[str, Any]:
        """Tuning parameters as plain values (lists for batched ones unless ``index`` is given)."""
        out: dict[str, Any] = {}
        for n in self.param_names:
            v = getattr(self, n)
            if isinstance(v, np.ndarray):
                out[n] = self._p(n, index) if index is not None else (float(v[0]) if v.size == 1 else v.tolist())
            else:
                out[n] = v
        return out

    def __repr__(self) -> str:
        inner = ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}=[{len(v)}]" if isinstance(v, list)
                          else f"{k}={v!r}" for k, v in self.params().items())
        return f"{type(self).__name__}({inner}, ts={self.ts:g})"
