"""First-order-plus-dead-time process with an exact transport delay.

The paper's process (eq. 8, eq. 25) is ``G(s) = K / (T s + 1) e^{-l s}``. Here
the lag is discretised by zero-order hold (exact for a piecewise-constant
input) and the dead time is a real delay line, never a Pade approximation.

Two delay paths share one interface:

* **constant speed** (the fast path): the delay ``l / v`` is split into
  ``n`` whole steps and a fraction ``f``. Over one step the delayed input
  is ``u[k-n-1]`` for the first ``f dt`` and ``u[k-n]`` for the rest; the
  ZOH integral of that two-piece input is exact (a modified z-transform), so
  fractional delays are simulated *exactly*, not interpolated.
* **varying speed** (transport): the web moves at ``v(t)`` (relative to
  nominal) everywhere at once, so material leaving the actuator at ``tau``
  reaches the gauge at ``t`` when ``X(t) - X(tau) = l_nom`` with
  ``X(t) = integral of v``. The delay line is indexed by *position*, not
  time: the lag is fed the exact mean of the transported input over each
  step (the integral of a piecewise-constant-in-position signal), so nothing
  is lost or duplicated and a speed step never makes the delay jump.
  Within a step the switching instant is represented by that mean; this is
  the one approximation (``O(dt/T)`` in the timing of an edge, zero for
  delays that stay whole multiples of ``dt``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .._jit import inline, py_func
from .._state import StateError, decode_array
from .._validation import as_param, check_scalar_positive, named_batch_size

__all__ = ["FOPDT", "DiscreteFOPDT", "TransportDelay", "delay_split", "lag_coefficients", "lag_step", "lag_step_frac",
           "ring_taps"]


@inline
def lag_step(x, phi, c_new, new):
    """One ZOH step of the lag with a whole-sample delay: ``phi x + c_new u[k-n]``.

    The simulator's arithmetic, shared with the compiled kernels (``papercd.sim.fast``).
    """
    return phi * x + c_new * new


@inline
def lag_step_frac(x, phi, c_new, new, c_old, old):
    """:func:`lag_step` plus the fractional delay's share ``c_old u[k-n-1]``, added last."""
    return phi * x + c_new * new + c_old * old


_lag, _lag_frac = py_func(lag_step), py_func(lag_step_frac)


def _check_keys(name: str, state: Any, keys: tuple[str, ...]) -> None:
    if not isinstance(state, dict):
        raise StateError(f"state entry {name!r} must be a dict with {', '.join(keys)}, got {type(state).__name__}")
    missing = [k for k in keys if k not in state]
    unknown = [k for k in state if k not in keys]
    if missing or unknown:
        raise StateError(f"state entry {name!r} must have the entries {', '.join(keys)}"
                         + (f"; missing {', '.join(missing)}" if missing else "")
                         + (f"; unknown {', '.join(unknown)}" if unknown else ""))


def _count(name: str, v: Any) -> int:
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < 0:
        raise StateError(f"state entry {name!r} must be an integer >= 0, got {v!r}")
    return int(v)


class FOPDT:
    """First-order-plus-dead-time process ``K / (T s + 1) e^{-l s}``.

    Parameters
    ----------
    gain : float or array_like
        Static gain ``K`` (finite, non-zero). An array gives a batch of plants.
    time_constant : float or array_like
        Lag ``T`` in seconds, ``> 0``.
    delay : float or array_like
        Dead time ``l`` in seconds at nominal machine speed, ``>= 0``.

    Notes
    -----
    ``a = 1/T`` and ``b = K/T`` as in the paper's eq. (8) are available as
    :attr:`a` and :attr:`b`.

    Examples
    --------
    >>> import papercd as pc
    >>> plant = pc.FOPDT(1.14, 2.43, 8.0)
    >>> round(float(plant.b[0]), 4)
    0.4691
    """

    def __init__(self, gain: Any, time_constant: Any, delay: Any) -> None:
        self.gain = as_param("gain", gain)
        if np.any(self.gain == 0):
            raise ValueError("gain must be non-zero (a zero-gain process cannot be controlled)")
        self.time_constant = as_param("time_constant", time_constant, lo=0.0, lo_open=True)
        self.delay = as_param("delay", delay, lo=0.0)
        self.batch_size = named_batch_size({"gain": self.gain, "time_constant": self.time_constant, "delay": self.delay})

    @property
    def a(self) -> np.ndarray:
        """Pole ``a = 1/T`` of eq. (8)."""
        return 1.0 / self.time_constant

    @property
    def b(self) -> np.ndarray:
        """High-frequency gain ``b = K/T`` of eq. (8)."""
        return self.gain / self.time_constant

    def __getitem__(self, i: int) -> "FOPDT":
        """One plant of a batch."""
        pick = lambda p: float(p[i] if p.size > 1 else p[0])  # noqa: E731
        return FOPDT(pick(self.gain), pick(self.time_constant), pick(self.delay))

    def scaled(self, gain: float = 1.0, time_constant: float = 1.0, delay: float = 1.0) -> "FOPDT":
        """A copy with each parameter multiplied by the given factor (e.g. the paper's mismatch cases)."""
        return FOPDT(self.gain * gain, self.time_constant * time_constant, self.delay * delay)

    def transfer_function(self):
        """The delay-free part as a python-control ``TransferFunction`` (first plant of a batch).

        The dead time is returned separately by :attr:`delay`; python-control has no exact delay.
        """
        import control as ct

        p = self[0]
        return ct.tf([float(p.gain[0])], [float(p.time_constant[0]), 1.0])

    def frequency_response(self, omega: np.ndarray) -> np.ndarray:
        """Exact complex response ``G(j omega)`` including the dead time, shape ``(B, len(omega))``."""
        w = np.asarray(omega, dtype=float)[None, :]
        k, t, l = (np.broadcast_to(p, (self.batch_size,))[:, None] for p in (self.gain, self.time_constant, self.delay))
        return k / (1j * w * t + 1.0) * np.exp(-1j * w * l)

    def discretize(self, dt: float, *, batch_size: int | None = None, speed: Any = None,
                   n_steps: int | None = None, u0: Any = 0.0) -> "DiscreteFOPDT":
        """Build the step-by-step simulator (see :class:`DiscreteFOPDT`)."""
        return DiscreteFOPDT(self, dt, batch_size=batch_size, speed=speed, n_steps=n_steps, u0=u0)

    def __repr__(self) -> str:
        f = lambda p: f"{float(p[0]):g}" if p.size == 1 else f"array({p.size})"  # noqa: E731
        return f"FOPDT(gain={f(self.gain)}, time_constant={f(self.time_constant)}, delay={f(self.delay)})"

    def to_dict(self) -> dict[str, Any]:
        """Parameters as plain Python values (lists for batches)."""
        c = lambda p: float(p[0]) if p.size == 1 else p.tolist()  # noqa: E731
        return {"gain": c(self.gain), "time_constant": c(self.time_constant), "delay": c(self.delay)}


def delay_split(delay: Any, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Split a dead time ``l = (n + f) dt`` into whole steps ``n >= 0`` and the fraction ``f`` in ``[0, 1)``.

    A delay within ``1e-9`` steps of a whole number is that whole number
    (``f = 0`` exactly), so ``8.0 / 0.1 = 79.99999999999999`` is 80 steps. The
    one split every delay line of papercd uses (the process, the controllers'
    internal models, the linear forms' delay ports).

    Parameters
    ----------
    delay : float or array_like
        Dead time(s) in seconds, ``>= 0``.
    dt : float
        Step in seconds, ``> 0``.

    Returns
    -------
    n : numpy.ndarray of int64
    f : numpy.ndarray of float
    """
    steps = np.asarray(delay, dtype=float) / dt
    n = np.floor(steps + 1e-9)
    frac = np.clip(steps - n, 0.0, 1.0)
    frac = np.where(frac < 1e-9, 0.0, frac)
    return n.astype(np.int64), frac


def lag_coefficients(gain: Any, tau: Any, dt: float, frac: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ZOH-exact ``(phi, c_old, c_new)`` of ``K / (T s + 1)`` behind a delay with fraction ``frac`` of a step.

    Over a step the delayed input is ``u[k-n-1]`` for the first ``f dt`` and
    ``u[k-n]`` for the rest; integrating the lag over the two pieces gives
    ``x[k+1] = phi x[k] + c_new u[k-n] + c_old u[k-n-1]`` with ``phi = e^{-dt/T}``,
    ``c_new = K (1 - e^{-(1-f) dt/T})``, ``c_old = K (e^{-(1-f) dt/T} - phi)``
    (the modified z-transform; ``c_old = 0`` for ``f = 0``).

    Parameters
    ----------
    gain, tau : float or array_like
        ``K`` and ``T`` (``T > 0``).
    dt : float
        Step in seconds.
    frac : float or array_like
        The delay's fraction ``f`` of a step, in ``[0, 1)`` (:func:`delay_split`).

    Returns
    -------
    phi, c_old, c_new : numpy.ndarray
    """
    lag = _lag_coefficients(np.asarray(gain, dtype=float), np.asarray(tau, dtype=float), dt,
                            np.asarray(frac, dtype=float))
    return lag.phi, lag.c_old, lag.c_new


def ring_taps(buf: np.ndarray, k: int, n: np.ndarray, cols: np.ndarray, uniform: bool,
              fractional: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """The delay line's reads at step ``k`` (``u[k]`` written): ``(u[k-n], u[k-n-1])``.

    Parameters
    ----------
    buf : numpy.ndarray, shape (size, B)
        The ring of inputs, ``u[j]`` at row ``j % size``.
    k : int
        The current step.
    n : numpy.ndarray of int, shape (B,)
        Whole steps of delay per loop.
    cols : numpy.ndarray
        ``arange(B)``.
    uniform : bool
        One delay ``n[0]`` for every loop (a row read, not a gather).
    fractional : bool
        Also read ``u[k-n-1]``; otherwise the second value is ``None``.

    Returns
    -------
    tuple
        ``(u[k-n], u[k-n-1] or None)``, each ``(B,)``.
    """
    size = buf.shape[0]
    if uniform:
        n0 = int(n[0])
        return buf[(k - n0) % size], (buf[(k - n0 - 1) % size] if fractional else None)
    return buf[(k - n) % size, cols], (buf[(k - n - 1) % size, cols] if fractional else None)


@dataclass
class _Lag:
    """ZOH coefficients of the lag for a delay split ``l = (n + f) dt``."""

    phi: np.ndarray
    c_old: np.ndarray  # weight of u[k-n-1] (first f*dt of the step)
    c_new: np.ndarray  # weight of u[k-n]


def _lag_coefficients(gain: np.ndarray, tau: np.ndarray, dt: float, frac: np.ndarray) -> _Lag:
    phi = np.exp(-dt / tau)
    tail = np.exp(-(1.0 - frac) * dt / tau)  # decay over the part of the step after the switch
    return _Lag(phi=phi, c_old=gain * (tail - phi), c_new=gain * (1.0 - tail))


class DiscreteFOPDT:
    """Step-by-step simulator of a (batch of) FOPDT process(es).

    Call :meth:`output` for ``y[k]`` (it does not depend on ``u[k]``), then
    :meth:`advance` with the input held over ``[t_k, t_k + dt)``.

    Parameters
    ----------
    plant : FOPDT
        Process parameters.
    dt : float
        Simulation step in seconds.
    batch_size : int, optional
        Number of loops; defaults to the plant's own batch size.
    speed : None, float or array_like
        ``None`` or a scalar: constant relative machine speed (the delay is
        ``delay / speed``, simulated exactly). An array of shape ``(n_steps,)``
        or ``(n_steps, B)``: relative speed per step, with the dead time
        following transport (see the module docstring).
    n_steps : int, optional
        Number of steps (required with a speed array).
    u0 : float or array_like
        Input before ``t = 0``; the process starts at its steady state ``K u0``.
    """

    def __init__(self, plant: FOPDT, dt: float, *, batch_size: int | None = None, speed: Any = None,
                 n_steps: int | None = None, u0: Any = 0.0) -> None:
        self.dt = check_scalar_positive("dt", dt)
        b = plant.batch_size if batch_size is None else int(batch_size)
        if plant.batch_size not in (1, b):
            raise ValueError(f"plant batch size {plant.batch_size} does not match batch_size={b}")
        self.batch_size = b
        bc = lambda p: np.broadcast_to(p, (b,)).astype(float)  # noqa: E731
        self.gain, self.tau, self.delay_nominal = bc(plant.gain), bc(plant.time_constant), bc(plant.delay)
        u0 = bc(as_param("u0", u0))
        self.x = self.gain * u0
        self.transport: TransportDelay | None = None
        speed_arr = None if speed is None else np.asarray(speed, dtype=float)
        if speed_arr is not None and speed_arr.ndim == 0:
            v = float(speed_arr)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"speed must be a finite relative speed in (0, inf), got {speed!r}")
            speed_arr = None
            self.delay = self.delay_nominal / v
        else:
            self.delay = self.delay_nominal.copy()
        if speed_arr is not None:
            self.transport = TransportDelay(self.delay_nominal, dt, speed_arr, n_steps=n_steps, u0=u0)
            self._lag = _lag_coefficients(self.gain, self.tau, self.dt, np.zeros(b))
            return
        self.n, frac = delay_split(self.delay, self.dt)
        self.frac = frac
        self._lag = _lag_coefficients(self.gain, self.tau, self.dt, frac)
        self._fractional = bool(np.any(frac > 0))
        self._size = int(self.n.max()) + 2
        self.buffer = np.tile(u0, (self._size, 1))
        self.k = 0
        self._cols = np.arange(b)
        self._uniform = bool(np.all(self.n == self.n[0]))

    def output(self) -> np.ndarray:
        """Process output ``y[k]`` (before any output disturbance or noise), shape ``(B,)``."""
        return self.x

    def advance(self, u: np.ndarray, speed: Any = None) -> None:
        """Apply input ``u[k]`` (held over the step, before the dead time) and move to ``k+1``.

        ``speed`` is the relative machine speed over the step; it is used (and
        required) only by a simulator built with a time-varying speed.
        """
        lag = self._lag
        if self.transport is not None:
            if speed is None:
                raise ValueError("speed is required at every step for a time-varying-speed plant")
            self.x = lag.phi * self.x + lag.c_new * self.transport.push(u, speed)
            return
        k = self.k
        self.buffer[k % self._size] = u
        new, old = ring_taps(self.buffer, k, self.n, self._cols, self._uniform, self._fractional)
        # the whole simulator has one form: with a fractional delay anywhere, every loop adds its
        # c_old term (0 for a whole delay), as the compiled kernels do
        self.x = _lag(self.x, lag.phi, lag.c_new, new) if old is None else \
            _lag_frac(self.x, lag.phi, lag.c_new, new, lag.c_old, old)
        self.k = k + 1

    def state(self) -> dict[str, Any]:
        """A deep copy of the simulator state (for :meth:`load_state`)."""
        if self.transport is not None:
            return {"x": self.x.copy(), "transport": self.transport.state()}
        return {"x": self.x.copy(), "buffer": self.buffer.copy(), "k": self.k}

    @property
    def coefficients(self) -> dict[str, Any]:
        """What one step computes with: ``gain``, the lag's ``phi``, ``c_new``, ``c_old`` (all ``(B,)``), and
        ``n`` (whole steps of delay) and ``fractional`` at constant speed, or ``transport`` (the
        :class:`TransportDelay`) at a varying speed. For the compiled kernels, which use exactly these numbers.
        """
        lag = self._lag
        out: dict[str, Any] = {"gain": self.gain, "phi": lag.phi, "c_new": lag.c_new, "c_old": lag.c_old}
        if self.transport is not None:
            out["transport"] = self.transport
        else:
            out.update(n=self.n, fractional=self._fractional)
        return out

    def check_state(self, state: Any, name: str = "plant", *, copy: bool = True) -> dict[str, Any]:
        """:meth:`state` (or its JSON encoding, :mod:`papercd._state`) checked against this simulator.

        ``copy=False`` takes numpy arrays of ``state`` over instead of copying them.

        Returns
        -------
        dict
            The state with fresh arrays, for :meth:`load_state`.

        Raises
        ------
        StateError
            A ``ValueError`` naming the entry (``name.x``, ``name.buffer``, ...) that does not fit.
        """
        b = self.batch_size
        if self.transport is not None:
            _check_keys(name, state, ("x", "transport"))
            return {"x": decode_array(f"{name}.x", state["x"], (b,), copy=copy),
                    "transport": self.transport.check_state(state["transport"], f"{name}.transport", copy=copy)}
        _check_keys(name, state, ("x", "buffer", "k"))
        return {"x": decode_array(f"{name}.x", state["x"], (b,), copy=copy),
                "buffer": decode_array(f"{name}.buffer", state["buffer"], self.buffer.shape, copy=copy),
                "k": _count(f"{name}.k", state["k"])}

    def load_state(self, state: dict[str, Any], *, copy: bool = True) -> None:
        """Restore a state returned by :meth:`state` (every entry checked first, see :meth:`check_state`).

        ``copy=False``: numpy arrays of ``state`` become the simulator's own (the caller gives them up).
        """
        st = self.check_state(state, copy=copy)
        self.x = st["x"]
        if self.transport is not None:
            self.transport.load_state(st["transport"], copy=False)
        else:
            self.buffer = st["buffer"]
            self.k = st["k"]

    def reinit(self, bad: np.ndarray, u: np.ndarray) -> None:
        """Put the loops ``bad`` (a ``(B,)`` mask) at the steady state of input ``u``, as if it had always been applied.

        ``x = K u``, the delay line full of ``u`` (:meth:`TransportDelay.reinit` for a
        varying speed). A controller's fault recovery re-initialises its internal models so.
        """
        self.x = np.where(bad, self.gain * u, self.x)
        if self.transport is not None:
            self.transport.reinit(bad, u)
        else:
            self.buffer[:, bad] = u[bad]


class TransportDelay:
    """Delay line indexed by web position, for a time-varying machine speed.

    Parameters
    ----------
    delay : array_like, shape (B,)
        Dead time at nominal speed: the path length in "nominal seconds".
    dt : float
        Step.
    speed : array_like, shape (n_steps,) or (n_steps, B)
        Relative machine speed over the run, ``> 0``: its first value is the
        speed before ``t = 0`` and its minimum sizes the delay line. The speed
        of each step is passed to :meth:`push`.
    n_steps : int, optional
        Checked against ``speed``.
    u0 : array_like, shape (B,)
        Input before ``t = 0`` (the web already carries it).

    Notes
    -----
    ``X_j`` is the web position at ``t_j`` and ``C_j`` the integral of the
    input over position up to ``X_j``; ``U(p)`` is piecewise linear between
    them, so the mean of the transported input over step ``k``,
    ``(U(X_{k+1} - L) - U(X_k - L)) / (X_{k+1} - X_k)``, is exact.
    """

    def __init__(self, delay: np.ndarray, dt: float, speed: np.ndarray, *, n_steps: int | None = None,
                 u0: np.ndarray | float = 0.0) -> None:
        self.length = np.asarray(delay, dtype=float)
        b = self.length.size
        v = np.asarray(speed, dtype=float)
        if v.ndim == 1:
            v = v[:, None]
        if v.ndim != 2 or v.shape[1] not in (1, b):
            raise ValueError(f"speed must have shape (n_steps,) or (n_steps, {b}), got {np.shape(speed)}")
        if n_steps is not None and v.shape[0] < n_steps:
            raise ValueError(f"speed has {v.shape[0]} samples but the run needs {n_steps}")
        if not np.all(np.isfinite(v)) or np.any(v <= 0):
            raise ValueError("speed must be finite and in (0, inf) at every step (relative to nominal)")
        self.dt = dt
        self.min_speed = float(v.min())
        # Ring sized for the slowest web: the oldest material still in transit.
        self._size = int(np.ceil(self.length.max() / (self.min_speed * dt))) + 4
        size = self._size
        u0 = np.broadcast_to(np.asarray(u0, dtype=float), (b,))
        self.cols = np.arange(b)
        self.k = 0  # X_k is at slot k % size
        # Shared web: one path length and one speed for every loop (a single loop, or the
        # zones of a CD beam). Then positions and the read pointer are scalars, which is
        # several times cheaper per step than tracking them per loop.
        self.shared = bool(v.shape[1] == 1 and np.all(self.length == self.length[0]))
        v0 = float(v[0, 0]) if self.shared else np.broadcast_to(v[0], (b,))
        # Virtual past at the initial speed and input, so t < 0 behaves like steady running.
        j = np.arange(-size + 1, 1)  # absolute indices of the ring's initial contents, ending at 0
        pos = (j * v0 * dt) if self.shared else j[:, None] * v0 * dt
        self.X = np.zeros(size) if self.shared else np.zeros((size, b))
        self.X[j % size] = pos
        self.C = np.zeros((size, b))
        self.C[j % size] = u0 * (pos[:, None] if self.shared else pos)
        self.U = np.tile(u0, (size, 1))
        target = -self.length
        if self.shared:
            self.ptr = int(np.floor(float(target[0]) / (v0 * dt) + 1e-12))
        else:
            self.ptr = np.floor(target / (v0 * dt) + 1e-12).astype(np.int64)
        self.U_prev = u0 * target

    def _to_per_loop(self) -> None:
        """Leave the shared mode (a per-loop speed arrived): positions and pointers per loop."""
        b = self.cols.size
        self.X = np.repeat(self.X[:, None], b, axis=1)
        self.ptr = np.full(b, self.ptr, dtype=np.int64)
        self.shared = False

    def push(self, u: np.ndarray, speed: Any) -> np.ndarray:
        """Append ``u[k]``, move the web at ``speed`` for one step, return the mean arriving input."""
        size, k = self._size, self.k
        s0, s1 = k % size, (k + 1) % size
        v = np.asarray(speed, dtype=float)
        if v.ndim and self.shared:
            if np.all(v == v.flat[0]):
                v = np.asarray(v.flat[0])
            else:
                self._to_per_loop()
        if np.any(v < self.min_speed * (1 - 1e-12)):
            raise ValueError(f"speed {float(np.min(v)):g} is below the minimum {self.min_speed:g} "
                             "this delay line was sized for")
        vdt = v * self.dt
        self.U[s0] = u
        self.C[s1] = self.C[s0] + u * vdt
        if self.shared:
            X = self.X
            vdt = float(vdt)
            X[s1] = X[s0] + vdt
            target = X[s1] - float(self.length[0])
            ptr = self.ptr
            # Advance the pointer to the interval [X_j, X_{j+1}) that holds the target position.
            while ptr + 1 <= k and X[(ptr + 1) % size] <= target:
                ptr += 1
            self.ptr = ptr
            slot = ptr % size
            U_new = self.C[slot] + self.U[slot] * (target - X[slot])
        else:
            cols = self.cols
            self.X[s1] = self.X[s0] + vdt
            target = self.X[s1] - self.length
            ptr = self.ptr
            while True:
                ahead = self.X[(ptr + 1) % size, cols] <= target
                ahead &= ptr + 1 <= k
                if not ahead.any():
                    break
                ptr = ptr + ahead
            self.ptr = ptr
            slot = ptr % size
            U_new = self.C[slot, cols] + self.U[slot, cols] * (target - self.X[slot, cols])
        mean = (U_new - self.U_prev) / vdt
        self.U_prev = U_new
        self.k = k + 1
        return mean

    def state(self) -> dict[str, Any]:
        """Deep copy of the delay line."""
        return {k: (v.copy() if isinstance(v, np.ndarray) else v)
                for k, v in {"X": self.X, "C": self.C, "U": self.U, "k": self.k, "ptr": self.ptr,
                             "U_prev": self.U_prev, "shared": self.shared}.items()}

    def check_state(self, state: Any, name: str = "transport", *, copy: bool = True) -> dict[str, Any]:
        """:meth:`state` (or its JSON encoding) checked against this delay line; fresh arrays, or :class:`StateError`."""
        _check_keys(name, state, ("X", "C", "U", "k", "ptr", "U_prev", "shared"))
        shared = state["shared"]
        if not isinstance(shared, (bool, np.bool_)):
            raise StateError(f"state entry {name + '.shared'!r} must be true or false, got {shared!r}")
        size, b = self.C.shape
        out: dict[str, Any] = {"shared": bool(shared), "k": _count(f"{name}.k", state["k"])}
        out["X"] = decode_array(f"{name}.X", state["X"], (size,) if shared else (size, b), copy=copy)
        for n in ("C", "U"):
            out[n] = decode_array(f"{name}.{n}", state[n], (size, b), copy=copy)
        out["U_prev"] = decode_array(f"{name}.U_prev", state["U_prev"], (b,), copy=copy)
        if shared:
            p = state["ptr"]
            if isinstance(p, (bool, np.bool_)) or not isinstance(p, (int, np.integer)):
                raise StateError(f"state entry {name + '.ptr'!r} must be an integer, got {p!r}")
            out["ptr"] = int(p)
        else:
            out["ptr"] = decode_array(f"{name}.ptr", state["ptr"], (b,), "int64", copy=copy)
        return out

    def load_state(self, state: dict[str, Any], *, copy: bool = True) -> None:
        """Restore :meth:`state` (every entry checked first, see :meth:`check_state`; ``copy`` as there)."""
        st = self.check_state(state, copy=copy)
        for name in ("X", "C", "U", "U_prev", "shared", "ptr", "k"):
            setattr(self, name, st[name])

    def reinit(self, bad: np.ndarray, u: np.ndarray) -> None:
        """The loops ``bad`` at the steady state of input ``u``: ``C = u X``, ``U = u``, the last read consistent.

        The web positions and read pointers stay; the transported input is ``u``
        everywhere, so the next mean arriving input is ``u`` (to rounding).
        """
        X = self.X if not self.shared else self.X[:, None]
        pos = np.broadcast_to(X, self.C.shape)
        self.C[:, bad] = u[bad] * pos[:, bad]
        self.U[:, bad] = u[bad]
        last = self.X[self.k % self._size] if self.shared else self.X[self.k % self._size, :]
        self.U_prev = np.where(bad, u * (last - self.length), self.U_prev)
