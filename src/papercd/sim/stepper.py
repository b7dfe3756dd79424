"""Processes advanced one step (or one scan) at a time, with the arithmetic of the batch engines.

:func:`~papercd.sim.engine.simulate` and :func:`~papercd.sim.cd_sim.simulate_cd`
run a whole closed loop inside one call. A process that runs *against* a
controller living elsewhere (an OPC UA digital twin, a hardware-in-the-loop
rig) needs the same process one step at a time, with the command arriving from
outside. :class:`Stepper` (one FOPDT loop or a batch) and :class:`CDStepper`
(the CD array with its scanning gauge) do that; fed the same commands they
reproduce the engines' records bit for bit (``tests/test_stepper.py``).

Signals (disturbances, noise, MD variation, drift) are sampled on the grid
``t_k = dt k`` exactly as the engines sample them, in windows that double as
the run goes on: papercd's seeded noises are sequences drawn from ``t = 0``,
so a window always starts at 0 (the cost is amortised O(1) per step and the
memory grows with the length of the run).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validation import check_multiple, check_scalar_positive
from ..plant.cd import CDDisturbance, CDProcess
from ..plant.disturbances import as_signal
from ..plant.fopdt import FOPDT
from ..plant.scanner import ScanningGauge

__all__ = ["Stepper", "CDStepper", "ScanRecord"]


class _Feed:
    """Values of a signal at the steps ``k`` of the grid ``dt k``, sampled in doubling windows from 0."""

    def __init__(self, sig: Any, dt: float, name: str, *, allow_nonfinite: bool = False, block: int = 1024,
                 sampler: Any = None) -> None:
        self.sig = None if sig is None else as_signal(sig)
        self.dt = dt
        self.name = name
        self.allow_nonfinite = allow_nonfinite
        self.block = block
        self.sampler = sampler  # a custom f(t) -> values (the CD drift and MD variation)
        self._vals: np.ndarray | None = None
        self._n = 0

    def values(self, k: int, n: int = 1) -> np.ndarray:
        """Samples ``k .. k + n - 1`` (a view)."""
        if k + n > self._n:
            size = max(2 * self._n, k + n, self.block)
            t = self.dt * np.arange(size)
            try:
                v = np.asarray(self.sampler(t) if self.sampler is not None else self.sig.sample(t), dtype=float)
            except ValueError as exc:
                raise ValueError(f"{self.name}: {exc}") from exc
            if not self.allow_nonfinite and not np.all(np.isfinite(v)):
                raise ValueError(f"{self.name} must be finite")
            self._vals, self._n = v, size
        return self._vals[k:k + n]

    def __getitem__(self, k: int) -> Any:
        return self.values(k, 1)[0]


def _transport_speed(v0: float, min_speed: float | None) -> np.ndarray:
    """The two-sample speed history that builds a transport delay line: start speed, slowest speed."""
    lo = v0 if min_speed is None else min(v0, float(min_speed))
    return np.array([v0, lo])


class Stepper:
    """One FOPDT loop (or a batch of loops) advanced one step at a time.

    Each step: read :meth:`measure` (``y[k] = x[k] + output_disturbance[k]
    + noise[k]``), then :meth:`advance` with the command held over the step
    (the load disturbance is added before the dead time), as in
    :func:`~papercd.sim.engine.simulate`.

    Parameters
    ----------
    plant : FOPDT
        The process.
    dt : float
        Step, seconds (``> 0``).
    disturbance, output_disturbance, noise : number, array, callable or Signal, optional
        As in :func:`~papercd.sim.engine.simulate` (NaN noise samples model dropouts).
    speed : None, number, callable or Signal
        Relative machine speed. ``None`` or a number with ``min_speed=None``:
        a constant speed (the exact fixed dead time ``delay / speed``).
        A time-varying signal, or any speed with ``min_speed`` given: the
        dead time follows the material (transport delay), and
        :meth:`set_speed` may change the speed while running.
    min_speed : float, optional
        The slowest speed the run may reach (sizes the delay line), ``> 0``.
    u0 : float or array_like
        Steady input before the start.
    batch_size : int, optional
        Number of loops (default: the plant's).
    """

    def __init__(self, plant: FOPDT, dt: float, *, disturbance: Any = None, output_disturbance: Any = None,
                 noise: Any = None, speed: Any = None, min_speed: float | None = None, u0: Any = 0.0,
                 batch_size: int | None = None) -> None:
        if not isinstance(plant, FOPDT):
            raise TypeError(f"plant must be a papercd FOPDT, got {type(plant).__name__}")
        self.dt = check_scalar_positive("dt", dt)
        if min_speed is not None:
            min_speed = check_scalar_positive("min_speed", min_speed)
        self.plant = plant
        self._d_in = None if disturbance is None else _Feed(disturbance, self.dt, "disturbance")
        self._d_out = None if output_disturbance is None else _Feed(output_disturbance, self.dt, "output_disturbance")
        self._noise = None if noise is None else _Feed(noise, self.dt, "noise", allow_nonfinite=True)
        self._speed = None
        self.speed_override: float | None = None
        constant = speed is None or (not callable(speed) and np.ndim(speed) == 0 and not hasattr(speed, "sample"))
        if constant and min_speed is None:
            self.transport = False
            speed_arg = None if speed is None else float(speed)
            self._v_const = 1.0 if speed is None else float(speed)
        else:
            self.transport = True
            if not constant:
                self._speed = _Feed(speed, self.dt, "speed")
                v0 = float(self._speed[0])
            else:
                v0 = 1.0 if speed is None else float(speed)
                self._v_const = v0
            if min_speed is None:
                raise ValueError("min_speed is required with a time-varying speed (it sizes the delay line)")
            speed_arg = _transport_speed(v0, min_speed)
            self.min_speed = float(speed_arg.min())
        self.sim = plant.discretize(self.dt, batch_size=batch_size, speed=speed_arg, u0=u0)
        self.batch_size = self.sim.batch_size
        self.k = 0

    @property
    def t(self) -> float:
        """Time of the current step, ``dt k`` (the engines' grid)."""
        return self.dt * self.k

    def speed(self) -> float:
        """Relative machine speed over the current step."""
        if self.speed_override is not None:
            return self.speed_override
        if self._speed is not None:
            return float(self._speed[self.k])
        return self._v_const

    def set_speed(self, speed: float | None) -> None:
        """Override the speed from the current step on (``None``: back to the configured speed)."""
        if speed is None:
            self.speed_override = None
            return
        v = check_scalar_positive("speed", speed)
        if not self.transport:
            raise ValueError("this Stepper runs at a constant speed; build it with min_speed to change speed")
        if v < self.min_speed * (1 - 1e-12):
            raise ValueError(f"speed must be >= min_speed={self.min_speed:g}, got {speed!r}")
        self.speed_override = v

    def output(self) -> np.ndarray:
        """Process output ``x[k]`` before the output disturbance and the noise, shape ``(B,)``."""
        return self.sim.output()

    def measure(self) -> np.ndarray:
        """The measurement ``y[k]``, shape ``(B,)`` (a new array)."""
        y = self.sim.output()
        if self._d_out is not None:
            y = y + self._d_out[self.k]
        if self._noise is not None:
            y = y + self._noise[self.k]
        return np.array(y, dtype=float)

    def advance(self, u: Any) -> None:
        """Apply command ``u`` over step ``k`` and move to ``k + 1``."""
        u = np.broadcast_to(np.asarray(u, dtype=float), (self.batch_size,))
        ui = u + self._d_in[self.k] if self._d_in is not None else u
        self.sim.advance(ui, self.speed() if self.transport else None)
        self.k += 1

    def state(self) -> dict[str, Any]:
        """Everything needed to continue exactly (see :meth:`load_state`)."""
        return {"plant": self.sim.state(), "k": self.k, "speed_override": self.speed_override}

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state`."""
        self.sim.load_state(state["plant"])
        self.k = int(state["k"])
        self.speed_override = state["speed_override"]


@dataclass
class ScanRecord:
    """What one scan of a :class:`CDStepper` produced.

    Attributes
    ----------
    index : int
        Scan number ``k`` (from 0).
    t_end : float
        Time at the end of the scan.
    scan : numpy.ndarray (M,)
        What the gauge measured (diagonal path, MD, noise).
    profile : numpy.ndarray (M,)
        True CD profile at the end of the scan (MD left out).
    offsets : numpy.ndarray (M,)
        Sample time of each bin after the scan's start.
    """

    index: int
    t_end: float
    scan: np.ndarray
    profile: np.ndarray
    offsets: np.ndarray


class CDStepper:
    """A CD process scanned by a gauge, advanced one scan at a time.

    :meth:`scan` holds an actuator profile over one scan and returns what the
    gauge measured, with the arithmetic of
    :func:`~papercd.sim.cd_sim.simulate_cd` (which separates each scan with an
    :class:`~papercd.plant.scanner.MDCDSeparator` and steps the controller on
    it: that part belongs to the controller's side of the loop).

    Parameters
    ----------
    process : CDProcess
        The process (``G_true``, the true map).
    gauge : ScanningGauge, optional
        Default: 20 s scans, no noise. It is reset (as ``simulate_cd`` does).
    disturbance : CDDisturbance, optional
        Default: none.
    dt : float
        Simulation step; the scan time must be a whole multiple.
    speed : None, number, callable or Signal
        Relative machine speed (see :class:`Stepper`).
    min_speed : float, optional
        Slowest speed the run may reach; required to change speed while running.
    u0 : float or array_like (N,)
        Actuator profile before the start.
    """

    def __init__(self, process: CDProcess, *, gauge: ScanningGauge | None = None,
                 disturbance: CDDisturbance | None = None, dt: float = 0.1, speed: Any = None,
                 min_speed: float | None = None, u0: Any = 0.0) -> None:
        if not isinstance(process, CDProcess):
            raise TypeError(f"process must be a CDProcess, got {type(process).__name__}")
        self.process = process
        m, n = process.n_bins, process.n_zones
        self.gauge = ScanningGauge(m) if gauge is None else gauge
        if self.gauge.n_bins != m:
            raise ValueError(f"the gauge has {self.gauge.n_bins} bins, the process {m}")
        self.disturbance = CDDisturbance() if disturbance is None else disturbance
        self.dt = check_scalar_positive("dt", dt)
        self.scan_time = self.gauge.scan_time
        self.ns = check_multiple("scan_time", self.scan_time, "dt", self.dt)
        # the zones are a batch of the shared FOPDT, as in simulate_cd
        self.stepper = Stepper(process.dynamics, self.dt, speed=speed, min_speed=min_speed,
                               u0=np.broadcast_to(np.asarray(u0, dtype=float), (n,)).astype(float), batch_size=n)
        self.gauge.reset()
        self._g = process.G_true
        tmap = process.true_map
        self._d_static = self.disturbance.static_profile(tmap)
        s = self.scan_time
        self._drift = None if self.disturbance.drift_std <= 0 else _Feed(
            None, s, "drift", block=64, sampler=lambda t: self.disturbance.drift_profiles(tmap, t))
        self._md = None if self.disturbance.md is None else _Feed(
            None, self.dt, "md", block=4 * self.ns, sampler=self.disturbance.md_samples)
        self._x_scan = np.empty((self.ns + 1, n))
        self.k = 0
        self._j = 0

    @property
    def t(self) -> float:
        """Time now (the start of the current scan plus the steps taken in it)."""
        return self.scan_time * self.k + self.dt * self._j

    def speed(self) -> float:
        """Relative machine speed now."""
        return self.stepper.speed()

    def set_speed(self, speed: float | None) -> None:
        """Override the machine speed from now on (see :meth:`Stepper.set_speed`)."""
        self.stepper.set_speed(speed)

    @property
    def step_in_scan(self) -> int:
        """Simulation steps already taken in the current scan (``0 .. ns``)."""
        return self._j

    def advance(self, u: Any) -> None:
        """One simulation step of the current scan with actuator profile ``u`` (N,) held over it.

        A twin whose commands may arrive within a scan calls this ``ns``
        times, then :meth:`finish_scan`; :meth:`scan` does both for one
        profile held over the whole scan.
        """
        if self._j >= self.ns:
            raise RuntimeError("the scan is complete: call finish_scan() before advancing further")
        u = np.broadcast_to(np.asarray(u, dtype=float), (self.process.n_zones,))
        if self._j == 0:
            self._x_scan[0] = self.stepper.output()
        self.stepper.advance(u)
        self._j += 1
        self._x_scan[self._j] = self.stepper.output()

    def finish_scan(self) -> ScanRecord:
        """What the gauge measured over the scan just simulated; moves to the next scan."""
        if self._j != self.ns:
            raise RuntimeError(f"the scan has {self._j} of its {self.ns} steps; advance() the rest first")
        dt, ns, s, k = self.dt, self.ns, self.scan_time, self.k
        off = self.gauge.sample_offsets(k)
        pos = off / dt
        idx = np.minimum(np.floor(pos + 1e-9).astype(np.int64), ns - 1)
        frac = np.clip(pos - idx, 0.0, 1.0)[:, None]
        x_scan = self._x_scan
        xb = x_scan[idx] * (1.0 - frac) + x_scan[idx + 1] * frac
        y = np.einsum("ij,ij->i", self._g, xb) + self._d_static
        drift = None
        if self._drift is not None:
            drift = self._drift.values(k, 2)
            w = off / s
            y += (1.0 - w) * drift[0] + w * drift[1]
        if self._md is not None:
            base = k * ns
            lo = max(base - 1, 0)
            md = self._md.values(lo, base + ns + 2 - lo)
            y += np.interp(k * s + off, dt * np.arange(lo, lo + md.size), md)
        y += self.gauge.noise()
        true = self._g @ x_scan[ns] + self._d_static + (drift[1] if drift is not None else 0.0)
        self.k = k + 1
        self._j = 0
        return ScanRecord(index=k, t_end=s * (k + 1), scan=y, profile=true, offsets=off)

    def scan(self, u: Any) -> ScanRecord:
        """Hold actuator profile ``u`` (N,) over scan ``k``; return the scan's measurement and move on."""
        for _ in range(self.ns - self._j):
            self.advance(u)
        return self.finish_scan()

    def state(self) -> dict[str, Any]:
        """Everything needed to continue exactly (process, scan count, the gauge's noise generator)."""
        if self._j:
            raise RuntimeError("state() is taken between scans (the scan in progress is not saved)")
        return {"stepper": self.stepper.state(), "k": self.k, "rng": self.gauge._rng.bit_generator.state}

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state`."""
        self.stepper.load_state(state["stepper"])
        self.k = int(state["k"])
        self.gauge._rng.bit_generator.state = state["rng"]
