"""Signals for setpoints, load disturbances, machine speed and measurement noise.

Every signal is sampled on the simulation grid by :meth:`Signal.sample`,
which returns shape ``(N,)`` (shared by all loops) or ``(N, B)`` (one column
per loop). Signals add: ``Step(0, 1) + Sine(0.1, 30)``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, Callable

import numpy as np

from .._validation import as_param, as_scalar

__all__ = [
    "Signal",
    "Constant",
    "Step",
    "Ramp",
    "Sine",
    "FilteredNoise",
    "WhiteNoise",
    "Samples",
    "as_signal",
]


def _whole(name: str, value: Any, lo: int) -> int:
    """An integer ``>= lo`` (a Python or numpy integer; a float such as 0.5, a bool or a string is refused)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or int(value) < lo:
        raise ValueError(f"{name} must be an integer >= {lo}, got {value!r}")
    return int(value)


class Signal(ABC):
    """Base class: a function of time sampled on the simulation grid."""

    @abstractmethod
    def sample(self, t: np.ndarray) -> np.ndarray:
        """Values at times ``t``, shape ``(N,)`` or ``(N, B)``."""

    def __add__(self, other: Any) -> "Signal":
        return _Sum(self, as_signal(other))

    __radd__ = __add__

    def __neg__(self) -> "Signal":
        return _Scaled(self, -1.0)

    def __mul__(self, k: float) -> "Signal":
        return _Scaled(self, float(k))

    __rmul__ = __mul__


class _Sum(Signal):
    def __init__(self, a: Signal, b: Signal) -> None:
        self.a, self.b = a, b

    def sample(self, t: np.ndarray) -> np.ndarray:
        x, y = self.a.sample(t), self.b.sample(t)
        if x.ndim != y.ndim:
            x, y = np.atleast_2d(x.T).T, np.atleast_2d(y.T).T
        return x + y

    def __repr__(self) -> str:
        return f"{self.a!r} + {self.b!r}"


class _Scaled(Signal):
    def __init__(self, a: Signal, k: float) -> None:
        self.a, self.k = a, k

    def sample(self, t: np.ndarray) -> np.ndarray:
        return self.k * self.a.sample(t)


class Constant(Signal):
    """A constant value (scalar or one per loop)."""

    def __init__(self, value: Any) -> None:
        self.value = as_param("value", value)

    def sample(self, t: np.ndarray) -> np.ndarray:
        if self.value.size == 1:
            return np.full(t.shape, float(self.value[0]))
        return np.broadcast_to(self.value, (t.size, self.value.size)).copy()

    def __repr__(self) -> str:
        return f"Constant({self.value.tolist() if self.value.size > 1 else float(self.value[0])})"


class Step(Signal):
    """A step of ``size`` at ``time``: ``size`` for ``t >= time``, else 0.

    Parameters
    ----------
    time : float
        Switching time in seconds (finite).
    size : float or array_like
        Step height; an array gives one height per loop.

    Examples
    --------
    The paper's load disturbance, a negative half-unit step at 80 s:

    >>> import papercd as pc
    >>> d = pc.Step(80.0, -0.5)
    """

    def __init__(self, time: float, size: Any = 1.0) -> None:
        self.time = as_scalar("time", time)
        self.size = as_param("size", size)

    def sample(self, t: np.ndarray) -> np.ndarray:
        on = (t >= self.time - 1e-9).astype(float)
        if self.size.size == 1:
            return on * float(self.size[0])
        return on[:, None] * self.size[None, :]

    def __repr__(self) -> str:
        s = float(self.size[0]) if self.size.size == 1 else self.size.tolist()
        return f"Step(time={self.time:g}, size={s})"


class Ramp(Signal):
    """A ramp of ``slope`` per second starting at ``time``, held after ``until`` (if given)."""

    def __init__(self, time: float, slope: float, until: float | None = None) -> None:
        self.time = as_scalar("time", time)
        self.slope = as_scalar("slope", slope)
        self.until = None if until is None else as_scalar("until", until, lo=self.time)

    def sample(self, t: np.ndarray) -> np.ndarray:
        end = np.inf if self.until is None else self.until
        return self.slope * (np.clip(t, self.time, end) - self.time)

    def __repr__(self) -> str:
        return f"Ramp(time={self.time:g}, slope={self.slope:g}, until={self.until})"


class Sine(Signal):
    """``amplitude * sin(2 pi (t - time) / period + phase)`` for ``t >= time``."""

    def __init__(self, amplitude: float, period: float, phase: float = 0.0, time: float = 0.0) -> None:
        self.amplitude = as_scalar("amplitude", amplitude)
        self.period = as_scalar("period", period, lo=0.0, lo_open=True)
        self.phase = as_scalar("phase", phase)
        self.time = as_scalar("time", time)

    def sample(self, t: np.ndarray) -> np.ndarray:
        x = self.amplitude * np.sin(2 * np.pi * (t - self.time) / self.period + self.phase)
        return np.where(t >= self.time, x, 0.0)

    def __repr__(self) -> str:
        return f"Sine(amplitude={self.amplitude:g}, period={self.period:g}, phase={self.phase:g})"


class WhiteNoise(Signal):
    """Seeded Gaussian white noise of standard deviation ``std`` per sample.

    Parameters
    ----------
    std : float
        Standard deviation, ``>= 0``.
    seed : int
        Seed of ``numpy.random.default_rng``; the same seed gives the same noise.
    batch_size : int
        Number of independent columns (1 gives one shared sequence).
    """

    def __init__(self, std: float, seed: int = 0, batch_size: int = 1) -> None:
        self.std = as_scalar("std", std, lo=0.0)
        self.seed = _whole("seed", seed, 0)
        self.batch_size = _whole("batch_size", batch_size, 1)

    def _white(self, n: int) -> np.ndarray:
        rng = np.random.default_rng(self.seed)
        shape = (n,) if self.batch_size == 1 else (n, self.batch_size)
        return rng.standard_normal(shape)

    def sample(self, t: np.ndarray) -> np.ndarray:
        return self.std * self._white(t.size)

    def __repr__(self) -> str:
        return f"WhiteNoise(std={self.std:g}, seed={self.seed})"


class FilteredNoise(WhiteNoise):
    """Seeded white noise through a first-order low-pass ``1/(tau s + 1)``.

    The discrete filter is the exact discretisation of the continuous one
    (``phi = exp(-dt/tau)``) scaled so that the stationary standard deviation
    equals ``std``; it starts in its stationary distribution.
    """

    def __init__(self, std: float, time_constant: float, seed: int = 0, batch_size: int = 1) -> None:
        super().__init__(std, seed, batch_size)
        self.time_constant = as_scalar("time_constant", time_constant, lo=0.0, lo_open=True)

    def sample(self, t: np.ndarray) -> np.ndarray:
        from scipy.signal import lfilter

        w = self._white(t.size + 1)
        dt = float(t[1] - t[0]) if t.size > 1 else 1.0
        phi = np.exp(-dt / self.time_constant)
        # x[n] = phi x[n-1] + sqrt(1 - phi^2) w[n], started from x[-1] = w[0] ~ N(0, 1): stationary.
        zi = (phi * w[0])[None, ...] if w.ndim == 2 else np.array([phi * w[0]])
        x, _ = lfilter([np.sqrt(1 - phi**2)], [1.0, -phi], w[1:], axis=0, zi=zi)
        return self.std * x

    def __repr__(self) -> str:
        return f"FilteredNoise(std={self.std:g}, time_constant={self.time_constant:g}, seed={self.seed})"


class Samples(Signal):
    """A signal given as samples on the simulation grid, shape ``(N,)`` or ``(N, B)``."""

    def __init__(self, values: Any) -> None:
        v = np.asarray(values, dtype=float)
        if v.ndim not in (1, 2):
            raise ValueError(f"a sampled signal must have shape (N,) or (N, B), got {v.shape}")
        # Finiteness is checked by the user of the signal: a NaN in measurement noise models
        # a sensor dropout on purpose, a NaN in a setpoint is an error.
        self.values = v

    def sample(self, t: np.ndarray) -> np.ndarray:
        if self.values.shape[0] != t.size:
            raise ValueError(f"sampled signal has {self.values.shape[0]} samples, the grid has {t.size}")
        return self.values


class _Function(Signal):
    def __init__(self, f: Callable[[np.ndarray], Any]) -> None:
        self.f = f

    def sample(self, t: np.ndarray) -> np.ndarray:
        v = np.asarray(self.f(t), dtype=float)
        if v.shape == ():
            v = np.full(t.shape, float(v))
        if v.shape[0] != t.size:
            raise ValueError("a signal function must return values of shape (N,) or (N, B) for t of shape (N,)")
        return v

    def __repr__(self) -> str:
        return f"function({getattr(self.f, '__name__', 'f')})"


def as_signal(x: Any) -> Signal:
    """Turn a number, array, callable ``f(t)`` or :class:`Signal` into a :class:`Signal`."""
    if isinstance(x, Signal):
        return x
    if callable(x):
        return _Function(x)
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 0 or (arr.ndim == 1 and arr.size == 1):
        return Constant(float(arr.reshape(-1)[0]))
    return Samples(arr)
