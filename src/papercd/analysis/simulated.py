"""Gain and delay margins found by simulation: the margins of a nonlinear controller at a given signal size.

For a linear controller :func:`papercd.analysis.margins` gives exact margins
from the frequency response. A nonlinear one (Han's ``fal``/``fhan`` ADRC,
:class:`papercd.NLADRC`) has a linear form only for small signals, and its
stability depends on the size of the signals. :func:`simulated_margins`
answers the question the margins answer, "how much more process gain, or
dead time, before the loop stops settling?", by simulating the loop with the
test signals the user chooses:

* the **gain margin** is the largest factor ``g >= 1`` on the process gain
  for which the loop still settles;
* the **delay margin** is the smallest extra process dead time for which it
  does not (the search scans upwards from 0, so a stable region beyond an
  unstable one is not counted, as for the frequency-domain delay margin).

A loop *does not settle* when the run is flagged unstable
(:attr:`papercd.SimResult.unstable`), or when the peak-to-peak of ``y`` over
the last quarter of the horizon is at least 0.99 times that of the quarter
before and above ``1e-6`` times the test amplitude: a growing oscillation, or
a sustained one (a limit cycle, which is what a nonlinear loop shows at its
stability limit). Each search first scans its whole range on ``scan``
process variants (one batched :func:`papercd.simulate` call), then narrows
the bracket on ``points`` variants per round, so the margins are resolved
to about ``range / (scan points^(rounds - 1))``; a decay slower than the horizon can resolve counts
as not settling, so the result errs on the safe side near the limit. For a
linear controller the simulated margins approach the frequency-domain ones
(``tests/test_nladrc_analysis.py``).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validation import as_scalar
from ..control.base import Controller
from ..plant.fopdt import FOPDT

__all__ = ["SimulatedMargins", "simulated_margins", "settles"]


@dataclass
class SimulatedMargins:
    """Margins of a loop decided by simulation (:func:`simulated_margins`).

    Attributes
    ----------
    gm : float
        Gain margin: the largest process-gain factor for which the loop settles
        (``inf`` if it settles up to ``gain_max``; 0 if the nominal loop does not).
    dm : float
        Delay margin in seconds: the extra process dead time at which the loop
        stops settling (``inf`` beyond ``delay_max``; 0 if the nominal loop does not).
    stable : bool
        Whether the nominal loop settles.
    amplitude : float
        Size of the setpoint step the loop was tested with.
    load : float
        Size of the load step at the process input (at half the horizon).
    gain_bracket, delay_bracket : tuple of float
        The last settling and the first non-settling value of each search.
    method : str
        ``"simulation"``.
    """

    gm: float
    dm: float
    stable: bool
    amplitude: float
    load: float
    gain_bracket: tuple[float, float]
    delay_bracket: tuple[float, float]
    method: str = "simulation"


def settles(y: np.ndarray, unstable: np.ndarray, amplitude: float) -> np.ndarray:
    """Per loop (columns of ``y``): whether the response settles (module docstring's rule).

    Parameters
    ----------
    y : numpy.ndarray, shape (N, B)
        Outputs.
    unstable : numpy.ndarray of bool, shape (B,)
        The run's :attr:`papercd.SimResult.unstable` flags.
    amplitude : float
        Test amplitude (scale of the ``1e-6`` floor).
    """
    n = y.shape[0]
    with np.errstate(invalid="ignore", over="ignore"):
        p3 = np.ptp(y[n // 2: 3 * n // 4], axis=0)
        p4 = np.ptp(y[3 * n // 4:], axis=0)
        growth = p4 / np.maximum(p3, 1e-300)
    bad = np.asarray(unstable).reshape(-1) | ~np.isfinite(p4) | ((p4 > 1e-6 * abs(amplitude)) & (growth >= 0.99))
    return ~bad


def _settle_batch(plants: FOPDT, controller: Controller, t_end: float, dt: float, amplitude: float,
                  load: float) -> np.ndarray:
    from ..plant.disturbances import Step
    from ..sim.engine import simulate

    dist = Step(t_end / 2, load) if load else None
    # a copy per batch: simulate resets a scalar controller to the batch's size, once
    res = simulate(plants, copy.deepcopy(controller), t_end=t_end, dt=dt, setpoint=amplitude, disturbance=dist)
    y = res.y if res.y.ndim == 2 else res.y[:, None]
    return settles(y, res.unstable, amplitude)


def _search(make: Any, lo: float, hi: float, scan: int, points: int, rounds: int, log: bool,
            run: Any) -> tuple[float, float]:
    """First non-settling value scanning up from ``lo`` (settling) to ``hi``: ``(last settling, first not)``.

    The first round scans the whole range on ``scan`` points (one batch), fine enough not to
    step over a narrow band of instability (a Smith predictor's loop, for one, is unstable for
    a band of extra dead time and stable again beyond it); each later round refines the
    bracket on ``points``.
    """
    for j in range(rounds):
        count = scan if j == 0 else points
        grid = np.geomspace(lo, hi, count + 1)[1:] if log else np.linspace(lo, hi, count + 1)[1:]
        ok = run(make(grid))
        if ok.all():
            return grid[-1], np.inf
        i = int(np.argmin(ok))  # the first that does not settle
        lo, hi = (grid[i - 1] if i > 0 else lo), grid[i]
    return float(lo), float(hi)


def simulated_margins(plant: FOPDT, controller: Controller, *, amplitude: float = 1.0, load: float = 0.0,
                      gain_max: float = 20.0, delay_max: float | None = None, t_end: float | None = None,
                      dt: float | None = None, scan: int = 100, points: int = 12, rounds: int = 3
                      ) -> SimulatedMargins:
    """Gain and delay margins of a loop, decided by simulating it (module docstring).

    Parameters
    ----------
    plant : FOPDT
        Nominal process (single).
    controller : Controller
        Any controller with scalar parameters (it is reset to each batch); it
        keeps its own internal model while the process is varied.
    amplitude : float
        Size of the setpoint step at ``t = 0`` (nonzero): the signal size the
        margins are for.
    load : float
        Size of a load step at the process input at ``t_end / 2`` (0: none).
    gain_max : float
        Largest gain factor searched (``> 1``).
    delay_max : float, optional
        Largest extra dead time searched, seconds; default ``5 (T + l)``.
    t_end : float, optional
        Horizon; default ``40 (T + l + delay_max / 2)`` rounded up to a
        multiple of ``4 ts``.
    dt : float, optional
        Simulation step; default the controller's ``ts``.
    scan : int
        Process variants of each search's first round, spread over the whole
        range (one batch): fine enough not to miss a band of instability.
    points, rounds : int
        Process variants of each later round (one batch each, inside the last
        bracket) and the number of rounds.

    Returns
    -------
    SimulatedMargins
    """
    if not isinstance(plant, FOPDT) or plant.batch_size != 1:
        raise ValueError("plant must be a single papercd FOPDT (the nominal process)")
    if not isinstance(controller, Controller) or controller.batch_size != 1:
        raise ValueError("controller must be a papercd Controller with scalar parameters (batch size 1)")
    amplitude = as_scalar("amplitude", amplitude)
    if amplitude == 0.0:
        raise ValueError("amplitude must be nonzero (the size of the test's setpoint step)")
    load = as_scalar("load", load)
    gain_max = as_scalar("gain_max", gain_max, lo=1.0, lo_open=True)
    for name, v in (("scan", scan), ("points", points), ("rounds", rounds)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
    k, tau, l = float(plant.gain[0]), float(plant.time_constant[0]), float(plant.delay[0])
    delay_max = 5.0 * (tau + l) if delay_max is None else as_scalar("delay_max", delay_max, lo=0.0, lo_open=True)
    ts = controller.ts
    dt = ts if dt is None else as_scalar("dt", dt, lo=0.0, lo_open=True)
    if t_end is None:
        horizon = 40.0 * (tau + l + delay_max / 2)
        t_end = float(np.ceil(horizon / (4 * ts)) * 4 * ts)

    def run(p: FOPDT) -> np.ndarray:
        return _settle_batch(p, controller, t_end, dt, amplitude, load)

    nominal = bool(run(plant)[0])
    if not nominal:
        return SimulatedMargins(0.0, 0.0, False, amplitude, load, (np.nan, 1.0), (np.nan, 0.0))
    g = _search(lambda f: FOPDT(k * f, tau, l), 1.0, gain_max, scan, points, rounds, True, run)
    d = _search(lambda f: FOPDT(k, tau, l + f), 0.0, delay_max, scan, points, rounds, False, run)
    gm = g[0] if np.isfinite(g[1]) else np.inf
    dm = d[0] if np.isfinite(d[1]) else np.inf
    return SimulatedMargins(float(gm), float(dm), True, amplitude, load, (float(g[0]), float(g[1])),
                            (float(d[0]), float(d[1])))
