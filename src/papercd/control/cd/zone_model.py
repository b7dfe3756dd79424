"""The per-zone model a zone controller is designed on: the process seen through the scanner.

:func:`zone_model` is the FOPDT of each zone with the scan-path and the
separation filter's delays included; :func:`measurement_delay` and
:func:`whole_scan_delay` are its delay parts.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..._validation import check_scalar_positive
from ...plant.cd import ZoneMap
from ...plant.fopdt import FOPDT
from .mapping import ZoneMapper

__all__ = ["zone_model", "measurement_delay", "whole_scan_delay"]


def zone_model(dynamics: FOPDT, mapper: ZoneMapper, zone_map: ZoneMap, scan_time: float, *,
               filter_factor: float = 1.0, scan_delay: str = "uniform", speed: float = 1.0,
               whole_scans: bool = False) -> FOPDT:
    """The FOPDT a zone controller is designed on, one per zone (a batch of ``N``).

    ``K_i = K * mapper.zone_gain[i]`` (the zone's own response peak gain
    ``K`` times the spatial gain the mapping gives it: 1 for least squares,
    the zone average of its own unit-peak response for averaging), ``T`` of
    the process, and the delay the controller sees at its samples:

    ``l_i = l / v + scan path delay + filter delay``

    * scan path: a zone measured at fraction ``phi_i`` of the scan is
      reported at the scan's end, ``(1 - phi_i) scan_time`` later;
      ``scan_delay="uniform"`` uses the mean, half a scan, for every zone;
      ``"per_zone"`` uses ``phi_i = c_i / M`` of a forward scan.
    * filter: the exponential filter's mean delay ``(1 - alpha)/alpha`` scans
      (not with ``whole_scans``, where the filter is part of the fit).

    Parameters
    ----------
    dynamics : FOPDT
        The process's shared zone dynamics (nominal).
    mapper : ZoneMapper
        The controller's bins-to-zones map.
    zone_map : ZoneMap
        The controller's map (zone centres, for ``"per_zone"``).
    scan_time : float
        Scan time (the controller's sample time).
    filter_factor : float
        Exponential filter factor of the MD/CD separation.
    scan_delay : {"uniform", "per_zone"}
        See above.
    speed : float
        Relative machine speed the model is built for.
    whole_scans : bool
        Give each zone a whole number of scans of delay, chosen by
        :func:`whole_scan_delay` (the decentralised M-PADRC design's zone
        models: its tuning grid is per whole-scan delay group). Without it the
        zone model keeps the fractional delay, which M-PADRC's internal model
        also takes exactly (``MPADRC(model=zone_model(...), ts=scan_time)``).

    Returns
    -------
    FOPDT
        Batch of ``N`` zone models.
    """
    s = check_scalar_positive("scan_time", scan_time)
    v = check_scalar_positive("speed", speed)
    a = float(filter_factor)
    if not 0 < a <= 1:
        raise ValueError(f"filter_factor must be in (0, 1], got {filter_factor!r}")
    if scan_delay not in ("uniform", "per_zone"):
        raise ValueError(f"scan_delay must be 'uniform' or 'per_zone', got {scan_delay!r}")
    tau = float(dynamics.time_constant[0])
    delay = measurement_delay(dynamics, zone_map, s, scan_delay=scan_delay, speed=v)
    if whole_scans:
        delay = s * whole_scan_delay(delay, tau, s, filter_factor=a)
    else:
        delay = delay + s * (1.0 - a) / a
    k = float(dynamics.gain[0]) * mapper.zone_gain
    return FOPDT(k, float(dynamics.time_constant[0]), delay)


def measurement_delay(dynamics: FOPDT, zone_map: ZoneMap, scan_time: float, *, scan_delay: str = "per_zone",
                      speed: float = 1.0) -> np.ndarray:
    """Delay from an actuator move to the zone's value at the controller's next samples, per zone (s).

    ``l / v`` plus the scan path: a zone measured at fraction ``phi_i`` of a
    scan is reported at the scan's end, ``(1 - phi_i) scan_time`` later
    (``"per_zone"``, forward scans, ``phi_i = c_i / M``), or half a scan for
    every zone (``"uniform"``; the right choice for a bidirectional gauge).
    The separation filter is not included.

    Parameters
    ----------
    dynamics : FOPDT
        The shared zone dynamics (its delay ``l`` at nominal speed).
    zone_map : ZoneMap
        The controller's map (zone centres).
    scan_time : float
        Scan time, seconds.
    scan_delay : {"per_zone", "uniform"}
        Scan-path model.
    speed : float
        Relative machine speed (the transport delay is ``l / v``).

    Returns
    -------
    numpy.ndarray (N,)
        Delay per zone, seconds.
    """
    s = check_scalar_positive("scan_time", scan_time)
    v = check_scalar_positive("speed", speed)
    if scan_delay not in ("uniform", "per_zone"):
        raise ValueError(f"scan_delay must be 'uniform' or 'per_zone', got {scan_delay!r}")
    n = zone_map.n_zones
    if scan_delay == "uniform":
        path = np.full(n, 0.5 * s)
    else:
        path = (1.0 - np.clip(zone_map.centres / zone_map.n_bins, 0.0, 1.0)) * s
    return float(dynamics.delay[0]) / v + path


def whole_scan_delay(delay: Any, time_constant: float, ts: float, *, filter_factor: float = 1.0,
                     n_samples: int = 12) -> np.ndarray:
    """Whole number of samples of delay that best matches a sampled zone, per zone.

    The zone as the controller samples it is ``1/(T s + 1) e^{-delay s}``
    (exact at ``ts``, fractional delay included) followed by the exponential
    filter; the model is ``1/(T s + 1) e^{-n ts s}`` at ``ts``. ``n`` minimises
    the squared difference of the two unit step responses over
    ``n_samples`` samples. Rounding ``delay / ts`` instead would be wrong
    when ``T`` is short against ``ts``: a zone with ``delay = 17 s`` at 20 s
    scans has 71 % of its step in the first sample (no extra delay), not
    one whole scan.

    Parameters
    ----------
    delay : float or array_like
        Continuous delay of each zone (measurement delay), seconds.
    time_constant : float
        Zone time constant ``T``.
    ts : float
        Sample time (scan time).
    filter_factor : float
        Exponential filter of the separation (part of the sampled zone).
    n_samples : int
        Length of the compared step responses.

    Returns
    -------
    numpy.ndarray of int
        ``n`` per zone.
    """
    d = np.atleast_1d(np.asarray(delay, dtype=float))
    ts = check_scalar_positive("ts", ts)
    a = float(filter_factor)
    b = d.size

    def step(delays: np.ndarray, filt: float) -> np.ndarray:
        sim = FOPDT(1.0, time_constant, delays).discretize(ts, batch_size=delays.size)
        out = np.empty((n_samples, delays.size))
        yf = None
        for k in range(n_samples):
            y = sim.output()
            yf = y.copy() if yf is None else yf + filt * (y - yf)
            out[k] = yf
            sim.advance(np.ones(delays.size))
        return out

    true = step(d, a)
    n_max = int(np.ceil(d.max() / ts + (1 - a) / a)) + 1
    cands = np.arange(n_max + 1)
    models = step(ts * cands.astype(float), 1.0)  # (n_samples, n_cands)
    err = ((true[:, :, None] - models[:, None, :]) ** 2).sum(axis=0)  # (b, n_cands)
    return cands[np.argmin(err, axis=1)].reshape(b)
