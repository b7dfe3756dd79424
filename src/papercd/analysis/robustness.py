"""Robustness maps: stability, delay margin and Ms over a grid of multiplicative model errors.

:func:`robustness_map` answers from the frequency domain (exact dead times,
argument principle, :func:`~papercd.analysis.margins`); the same grid is
checked in the time domain by :func:`robustness_map_simulated`, which
simulates every grid point as one batch with :func:`papercd.simulate`.
The controller always keeps its own (nominal) model; only the process is
perturbed: gain ``K * g``, time constant ``T * t``, dead time ``l * d``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._validation import as_param
from ..control.base import Controller
from ..plant.fopdt import FOPDT
from .margins import margins

__all__ = ["RobustnessMap", "robustness_map", "robustness_map_simulated", "DEFAULT_FACTORS", "grid_plants"]

#: Default multiplicative errors per axis (coarse: 5 x 5 x 5 plants).
DEFAULT_FACTORS = (0.5, 0.75, 1.0, 1.25, 1.5)


@dataclass
class RobustnessMap:
    """Figures per grid point, arrays of shape ``(n_gain, n_time_constant, n_delay)``.

    Attributes
    ----------
    gain, time_constant, delay : numpy.ndarray
        Multiplicative errors of each axis.
    stable : numpy.ndarray
        Closed-loop stability (bool).
    dm : numpy.ndarray
        Delay margin in seconds (0 where unstable; NaN in a simulated map).
    ms : numpy.ndarray
        Peak sensitivity (inf where unstable; NaN in a simulated map).
    method : str
        ``"frequency"`` or ``"simulation"``.
    nominal : FOPDT
        The unperturbed process.
    extra : dict
        Method-specific data (``growth``: ratio of the output's peak-to-peak in
        the last quarter to the one before, for a simulated map).
    """

    gain: np.ndarray
    time_constant: np.ndarray
    delay: np.ndarray
    stable: np.ndarray
    dm: np.ndarray
    ms: np.ndarray
    method: str
    nominal: FOPDT
    extra: dict = field(default_factory=dict, repr=False)

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(n_gain, n_time_constant, n_delay)``."""
        return self.stable.shape

    def plants(self) -> FOPDT:
        """The grid's processes as one batch (C order: gain slowest, delay fastest)."""
        return grid_plants(self.nominal, self.gain, self.time_constant, self.delay)

    def plot(self, quantity: str = "dm", *, fix: str = "time_constant", at: float = 1.0, ax: Any = None):
        """Heat map of a 2-D slice (see :func:`papercd.analysis.plots.robustness_heatmap`)."""
        from .plots import robustness_heatmap

        return robustness_heatmap(self, quantity, fix=fix, at=at, ax=ax)


def _factors(name: str, value: Any) -> np.ndarray:
    f = as_param(name, DEFAULT_FACTORS if value is None else value, lo=0.0, lo_open=name != "delay")
    return np.asarray(f, dtype=float)


def grid_plants(nominal: FOPDT, gain: Any, time_constant: Any, delay: Any) -> FOPDT:
    """Processes ``K g, T t, l d`` for every combination of the factors (C order), as one batch.

    Parameters
    ----------
    nominal : FOPDT
        A single process.
    gain, time_constant, delay : array_like
        Multiplicative factors (gain and time constant ``> 0``, delay ``>= 0``).

    Returns
    -------
    FOPDT
        A batch of ``len(gain) * len(time_constant) * len(delay)`` plants.
    """
    if not isinstance(nominal, FOPDT) or nominal.batch_size != 1:
        raise ValueError("plant must be a single papercd FOPDT (the nominal process)")
    g, t, d = _factors("gain", gain), _factors("time_constant", time_constant), _factors("delay", delay)
    gg, tt, dd = np.meshgrid(g, t, d, indexing="ij")
    return FOPDT(float(nominal.gain[0]) * gg.ravel(), float(nominal.time_constant[0]) * tt.ravel(),
                 float(nominal.delay[0]) * dd.ravel())


def robustness_map(plant: FOPDT, controller: Controller, gain: Any = None, time_constant: Any = None,
                   delay: Any = None, *, index: int = 0, discrete: bool = False) -> RobustnessMap:
    """Stability, delay margin and Ms over a grid of process errors (frequency domain).

    Parameters
    ----------
    plant : FOPDT
        Nominal process (single).
    controller : Controller
        Controller under test (keeps its own model).
    gain, time_constant, delay : array_like, optional
        Multiplicative errors per axis; default :data:`DEFAULT_FACTORS` (0.5 ... 1.5).
    index : int
        Which element of a batched controller.
    discrete : bool
        Analyse the sampled loop (discrete controller, ZOH process).

    Returns
    -------
    RobustnessMap

    Examples
    --------
    >>> import papercd as pc
    >>> from papercd.analysis import robustness_map
    >>> rm = robustness_map(pc.FOPDT(1.14, 2.43, 8.0), pc.PI(0.133, 0.0547, ts=0.01), delay=[1.0, 3.5])
    >>> rm.shape, bool(rm.stable[2, 2, 0]), bool(rm.stable[2, 2, 1])
    ((5, 5, 2), True, False)
    """
    g, t, d = _factors("gain", gain), _factors("time_constant", time_constant), _factors("delay", delay)
    batch = grid_plants(plant, g, t, d)
    m = margins(batch, controller, index, discrete=discrete)
    shape = (g.size, t.size, d.size)
    rs = lambda a: np.asarray(a).reshape(shape)  # noqa: E731
    return RobustnessMap(g, t, d, rs(m.stable).astype(bool), rs(m.dm).astype(float), rs(m.ms).astype(float),
                         "frequency", plant, extra={"gm": rs(m.gm), "pm": rs(m.pm)})


def robustness_map_simulated(plant: FOPDT, controller: Controller, gain: Any = None, time_constant: Any = None,
                             delay: Any = None, *, t_end: float | None = None, dt: float | None = None) -> RobustnessMap:
    """Stability over the same grid as :func:`robustness_map`, decided by simulation.

    Every grid point is one loop of a single batched :func:`papercd.simulate`
    run (unit setpoint step at ``t = 0``). A loop is classified unstable when
    the run is flagged (:attr:`SimResult.unstable`: non-finite or beyond 1e3
    times the setpoint) or when the peak-to-peak of ``y`` over the last
    quarter of the horizon is not smaller than over the quarter before (and
    above 1e-6): a decaying transient shrinks, a growing one does not.
    Peak-to-peak rather than ``|y - r|`` so that a controller that settles
    with an offset (no integral action under model error) is not called
    unstable.

    Parameters
    ----------
    plant : FOPDT
        Nominal process (single).
    controller : Controller
        Controller under test; its parameters must be scalars (it is reset to
        the grid's batch size).
    gain, time_constant, delay : array_like, optional
        Multiplicative errors per axis; default :data:`DEFAULT_FACTORS`.
    t_end : float, optional
        Horizon in seconds (a multiple of ``dt``); default
        ``50 * (largest delay + largest time constant)`` of the grid, rounded up.
    dt : float, optional
        Simulation step; default the controller's ``ts``.

    Returns
    -------
    RobustnessMap
        ``dm`` and ``ms`` are NaN; ``extra["growth"]`` holds the quarter-to-quarter
        peak-to-peak ratios.
    """
    from ..sim.engine import simulate

    g, t, d = _factors("gain", gain), _factors("time_constant", time_constant), _factors("delay", delay)
    batch = grid_plants(plant, g, t, d)
    if controller.batch_size != 1:
        raise ValueError(f"controller must have scalar parameters (batch size 1), got {controller.batch_size}")
    dt = controller.ts if dt is None else float(dt)
    if t_end is None:
        horizon = 50.0 * float(batch.delay.max() + batch.time_constant.max())
        t_end = float(np.ceil(horizon / (controller.ts * 4)) * controller.ts * 4)
    res = simulate(batch, controller, t_end=t_end, dt=dt)
    y = res.y if res.y.ndim == 2 else res.y[:, None]
    n = y.shape[0]
    q3 = y[n // 2: 3 * n // 4]
    q4 = y[3 * n // 4:]
    with np.errstate(invalid="ignore", over="ignore"):
        p3 = np.ptp(q3, axis=0)
        p4 = np.ptp(q4, axis=0)
        growth = p4 / np.maximum(p3, 1e-300)
    unstable = np.asarray(res.unstable).reshape(-1) | ~np.isfinite(p4) | ((p4 > 1e-6) & (growth >= 1.0))
    shape = (g.size, t.size, d.size)
    nan = np.full(shape, np.nan)
    return RobustnessMap(g, t, d, (~unstable).reshape(shape), nan, nan.copy(), "simulation", plant,
                         extra={"growth": growth.reshape(shape), "t_end": t_end, "dt": dt})
