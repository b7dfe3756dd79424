"""Tuning the zone controllers of a decentralised CD controller at scan rate.

:func:`simc_zone_pi` is SIMC PI on each zone's model; :func:`tune_zone_mpadrc`
and :func:`design_zone_mpadrc` are a stated robust tuning procedure for
M-PADRC in this discrete, scan-rate setting, checked on the scan-rate loop
response (:func:`scan_loop_response`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..._validation import as_param, check_scalar_positive
from ...plant.cd import ZoneMap
from ...plant.fopdt import FOPDT
from ..base import Controller
from .mapping import ZoneMapper
from .zone_model import measurement_delay, whole_scan_delay, zone_model

__all__ = ["simc_zone_pi", "scan_loop_response", "tune_zone_mpadrc", "design_zone_mpadrc"]


def simc_zone_pi(model: FOPDT, ts: float, *, tau_c: Any = None, sampled: bool = True):
    """Per-zone SIMC PI (Skogestad 2003) on the zone model: ``kp = T / (K (tau_c + theta))``.

    ``tau_I = min(T, 4 (tau_c + theta))``, ``ki = kp / tau_I``, ``tau_c = theta``
    by default, with ``theta = l`` (+ ``ts / 2`` when ``sampled``: Skogestad's
    allowance for a sampled controller's zero-order hold).

    Parameters
    ----------
    model : FOPDT
        Zone models (batch of ``N``).
    ts : float
        Controller sample time (the scan time).
    tau_c : float or array_like, optional
        Closed-loop time constant (default ``theta``).
    sampled : bool
        Add half a sample to the delay.

    Returns
    -------
    PI
        A PI controller with one loop per zone.
    """
    from ..pi import PI

    ts = check_scalar_positive("ts", ts)
    theta = model.delay + (0.5 * ts if sampled else 0.0)
    tc = theta if tau_c is None else as_param("tau_c", tau_c, lo=0.0, lo_open=True)
    kp = model.time_constant / (model.gain * (tc + theta))
    ti = np.minimum(model.time_constant, 4.0 * (tc + theta))
    return PI(kp=kp, ki=kp / ti, ts=ts)


def scan_loop_response(controller: Controller, plant: FOPDT, ts: float, n_scans: int, *,
                       filter_factor: float = 1.0, n_pre: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Output of a zone loop after a unit step output disturbance, at scan rate.

    The loop is the discrete one the CD system runs: the plant (a batch of
    FOPDT, simulated exactly at ``dt = ts`` with its fractional delay), a unit
    step added to its output, the exponential filter of the MD/CD
    separation, and the controller (setpoint 0). The loop runs ``n_pre``
    samples at rest before the step, so that a controller which initialises
    its observer from the first measurement (bumpless start) has started at
    zero and the response is the linear loop's step response.

    Parameters
    ----------
    controller : Controller
        Zone controller(s), ``ts`` = the scan time; it is reset.
    plant : FOPDT
        Sampled zones (a batch).
    ts : float
        Sample time.
    n_scans : int
        Samples recorded after the step.
    filter_factor : float
        Exponential filter factor.
    n_pre : int
        Samples at rest before the step.

    Returns
    -------
    y : numpy.ndarray (n_scans, B)
        Process output plus disturbance (``y = S d``: its first difference is
        the impulse response of the sensitivity ``S``).
    y_filtered : numpy.ndarray (n_scans, B)
        The filtered measurement the controller saw.
    """
    b = max(plant.batch_size, controller.batch_size)
    controller.reset(batch_size=b)
    sim = plant.discretize(ts, batch_size=b)
    a = float(filter_factor)
    yf = None
    out = np.empty((n_scans, b))
    outf = np.empty((n_scans, b))
    with np.errstate(all="ignore"):
        for k in range(-int(n_pre), n_scans):
            y = sim.output() + (1.0 if k >= 0 else 0.0)
            yf = y.copy() if yf is None else yf + a * (y - yf)
            if k >= 0:
                out[k] = y
                outf[k] = yf
            u = controller.step_array(0.0, yf)
            sim.advance(u)
    return out, outf


def _sensitivity_peak(y: np.ndarray, n_fft: int = 1024) -> np.ndarray:
    """Peak ``|S(e^jw)|`` from the step response ``y`` (columns) of ``y_meas = S d``.

    The impulse response of ``S`` is the first difference of its step
    response; for a stable loop that has settled inside the window its DTFT,
    sampled densely by a zero-padded FFT, is ``S(e^jw)``.
    """
    h = np.diff(np.vstack([np.zeros((1, y.shape[1])), y]), axis=0)
    return np.max(np.abs(np.fft.rfft(h, n=n_fft, axis=0)), axis=0)


def tune_zone_mpadrc(model_gain: float, time_constant: float, model_delay: float, ts: float, *,
                     plant_delays: Any, gain_ratios: Any, filter_factor: float = 1.0, ms_max: float = 1.6,
                     feedback: str = "filtered", n_scans: int = 150,
                     grid: dict[str, Any] | None = None) -> dict[str, Any]:
    """Robust tuning of the per-zone M-PADRC for the scan-rate CD loop (a stated procedure).

    The paper's Table 1 is for a continuous loop sampled at 0.01 s; a CD
    zone loop is sampled once per scan (``ts`` = 20 s, more than the plant's
    ``T`` and ``l``), so nothing of that tuning transfers. Instead:

    1. ``b0 = c K_m / ts`` with ``c`` in ``{1, 2}``: with ``c = 1`` the ESO's
       integrator model ``z1(k+1) = z1(k) + ts b0 u(k)`` matches the zone's
       static gain per sample, which is what the sampled zone is
       (``exp(-ts/T)`` is ``3e-4`` for the paper's plant); ``c = 2`` halves the
       loop gain.
    2. The internal model is ``K_m / (T s + 1) e^{-l_m s}`` with ``l_m`` the
       zone's delay in whole scans (``model_delay``).
    3. A grid over ``wc ts``, ``wo / wc``, ``p_m`` and ``T_f / ts`` is run on the
       exact scan-rate loop (:func:`scan_loop_response`) against every plant of
       a set: delays ``plant_delays`` (scan path: a zone measured early or late
       in the scan) times gains ``gain_ratios * K_m`` (the spatial modes a
       decentralised zone controller meets, from :meth:`ZoneMapper.mode_gains`).
    4. Among the settings whose worst-case peak sensitivity ``Ms`` over the set
       is at most ``ms_max`` (and whose responses settle in the window), the
       one with the least IAE of the unit output-disturbance response of the
       nominal plant (gain ratio 1, delay ``plant_delays`` median) wins.

    Parameters
    ----------
    model_gain, time_constant, model_delay : float
        ``K_m``, ``T_m``, ``l_m`` (any ``l_m >= 0``; the zone designs give whole scans).
    ts : float
        Scan time.
    plant_delays : array_like
        Delays (s) of the plants of the robustness set.
    gain_ratios : array_like
        Gain factors of the plants of the robustness set (real, ``> 0``).
    filter_factor : float
        Exponential filter of the separation (part of the loop).
    ms_max : float
        Robustness bound on ``max |S|``.
    feedback : str
        M-PADRC reading.
    n_scans : int
        Length of the responses.
    grid : dict, optional
        Override of the grid: keys ``wc_ts``, ``wo_wc``, ``pm``, ``tf_ts``, ``b0_factor``.

    Returns
    -------
    dict
        ``b0, wc, wo, pm, tf`` (for ``K_m``), ``ms`` (worst case), ``iae``
        (nominal), ``candidates`` (grid size) and ``feasible`` (count).
    """
    from ..mpadrc import MPADRC

    ts = check_scalar_positive("ts", ts)
    km = float(model_gain)
    g = {"wc_ts": [0.03, 0.05, 0.07, 0.1, 0.15, 0.2, 0.3, 0.5, 0.7, 1.0, 1.5], "wo_wc": [1.0, 1.5, 2.0, 3.0, 5.0],
         "pm": [1.0, 2.0, 4.0, 8.0], "tf_ts": [0.0, 0.5, 1.0, 2.0], "b0_factor": [1.0, 2.0]}
    if grid:
        unknown = set(grid) - set(g)
        if unknown:
            raise ValueError(f"grid keys must be among {sorted(g)}, got {sorted(unknown)}")
        g.update({k: list(np.atleast_1d(v).astype(float)) for k, v in grid.items()})
    mesh = np.array(np.meshgrid(g["wc_ts"], g["wo_wc"], g["pm"], g["tf_ts"], g["b0_factor"],
                                indexing="ij")).reshape(5, -1)
    wc = mesh[0] / ts
    wo = mesh[1] * wc
    pm, tf = mesh[2], mesh[3] * ts
    b0 = mesh[4] * km / ts
    nc = wc.size
    delays = np.atleast_1d(np.asarray(plant_delays, dtype=float))
    gains = np.atleast_1d(np.asarray(gain_ratios, dtype=float))
    if np.any(gains <= 0):
        raise ValueError("gain_ratios must all be > 0 (a non-positive modal gain cannot be tuned for)")
    pd, pg = np.meshgrid(delays, gains, indexing="ij")
    pd, pg = pd.ravel(), pg.ravel()
    nplants = pd.size
    # One batch: every candidate against every plant of the set.
    rep = lambda x: np.repeat(x, nplants)  # noqa: E731
    model = FOPDT(np.full(nc * nplants, km), time_constant, model_delay)
    ctrl = MPADRC(b0=rep(b0), wc=rep(wc), wo=rep(wo), model=model, pm=rep(pm), tf=rep(tf), ts=ts,
                  feedback=feedback)
    plant = FOPDT(np.tile(pg, nc) * km, time_constant, np.tile(pd, nc))
    y, _ = scan_loop_response(ctrl, plant, ts, n_scans, filter_factor=filter_factor)
    finite = np.all(np.isfinite(y), axis=0) & np.all(np.abs(y) < 1e3, axis=0)
    settled = finite & (np.max(np.abs(y[-10:]), axis=0) < 1e-3)
    ms = np.where(settled, _sensitivity_peak(np.nan_to_num(y)), np.inf).reshape(nc, nplants)
    worst = ms.max(axis=1)
    nominal = int(np.argmin(np.abs(pg - 1.0) + np.abs(pd - np.median(delays)) / max(ts, 1.0)))
    iae = (np.abs(y).sum(axis=0) * ts).reshape(nc, nplants)[:, nominal]
    ok = worst <= ms_max
    if not np.any(ok):
        raise ValueError(f"no M-PADRC setting of the grid reaches Ms <= {ms_max:g} over the plant set "
                         f"(best worst-case Ms {float(np.min(worst)):.3g}); widen the grid or relax ms_max")
    best = int(np.flatnonzero(ok)[np.argmin(iae[ok])])
    return {"b0": float(b0[best]), "wc": float(wc[best]), "wo": float(wo[best]), "pm": float(pm[best]),
            "tf": float(tf[best]), "ms": float(worst[best]), "iae": float(iae[best]), "candidates": int(nc),
            "feasible": int(ok.sum()), "model_delay": float(model_delay)}


def _runs(idx: np.ndarray) -> list[list[int]]:
    """Consecutive runs ``[first, last]`` of sorted zone indices (compact, readable design reports)."""
    out: list[list[int]] = []
    for i in idx.tolist():
        if out and i == out[-1][1] + 1:
            out[-1][1] = i
        else:
            out.append([i, i])
    return out


def _robust_gain_set(mapper: ZoneMapper) -> list[float]:
    """Gain factors for the robustness set: smallest and largest kept modal gain, and 1."""
    g = mapper.mode_gains()
    re = g.real[g.real > 1e-6]
    if re.size == 0:
        return [1.0]
    vals = sorted({round(float(re.min()), 6), 1.0, round(float(re.max()), 6)})
    return vals


def design_zone_mpadrc(dynamics: FOPDT, mapper: ZoneMapper, zone_map: ZoneMap, scan_time: float, *,
                       filter_factor: float = 1.0, scan_delay: str = "per_zone", ms_max: float = 1.6,
                       feedback: str = "filtered", grid: dict[str, Any] | None = None):
    """Per-zone M-PADRC for a CD beam, tuned by :func:`tune_zone_mpadrc` (one batch, zone axis).

    1. Zone models: :func:`zone_model` with whole-scan delays
       (:func:`whole_scan_delay`), gains ``K * mapper.zone_gain``.
    2. Zones are grouped by their model delay; for each group the robustness
       set is the group's true measurement delays (smallest, median, largest
       ``l + scan path``; with ``scan_delay="uniform"`` every zone is assumed
       to be anywhere in the scan, ``l`` to ``l + scan_time``) times the
       kept spatial modes' gain range (:meth:`ZoneMapper.mode_gains`: one
       decentralised design must hold for every spatial mode).
    3. Each group gets the grid's best setting with worst-case ``Ms <= ms_max``,
       scaled to each zone's gain (``b0`` and the model gain are per zone).

    Parameters
    ----------
    dynamics : FOPDT
        The shared zone dynamics.
    mapper : ZoneMapper
        Bins to zones (zone gains, modal gain range).
    zone_map : ZoneMap
        The controller's map.
    scan_time : float
        Scan time (the controllers' ``ts``).
    filter_factor : float
        Exponential filter of the separation.
    scan_delay : {"per_zone", "uniform"}
        Scan-path model (:func:`measurement_delay`).
    ms_max : float
        Robustness bound of the tuning.
    feedback : {"filtered", "weighted"}
        M-PADRC reading.
    grid : dict, optional
        Tuning grid override (:func:`tune_zone_mpadrc`).

    Returns
    -------
    controller : MPADRC
        Batch of ``N`` loops, ``ts = scan_time``.
    info : dict
        Per group: model delay, zones (runs ``[first, last]``), robustness set and the tuning result.
    """
    from ..mpadrc import MPADRC

    s = check_scalar_positive("scan_time", scan_time)
    model = zone_model(dynamics, mapper, zone_map, s, filter_factor=filter_factor, scan_delay=scan_delay,
                       whole_scans=True)
    l0 = float(dynamics.delay[0])
    n = zone_map.n_zones
    if scan_delay == "per_zone":
        true_delay = l0 + (1.0 - np.clip(zone_map.centres / zone_map.n_bins, 0.0, 1.0)) * s
    else:
        true_delay = None
    gains = _robust_gain_set(mapper)
    tau = float(dynamics.time_constant[0])
    params = {k: np.empty(n) for k in ("b0", "wc", "wo", "pm", "tf")}
    groups = []
    for lm in np.unique(model.delay):
        zones = np.flatnonzero(model.delay == lm)
        if true_delay is None:
            delays = [l0, l0 + 0.5 * s, l0 + s]
        else:
            td = true_delay[zones]
            delays = sorted({float(td.min()), float(np.median(td)), float(td.max())})
        try:
            res = tune_zone_mpadrc(1.0, tau, float(lm), s, plant_delays=delays, gain_ratios=gains,
                                   filter_factor=filter_factor, ms_max=ms_max, feedback=feedback, grid=grid)
        except ValueError as exc:
            raise ValueError(f"zones {_runs(zones)} (model delay {lm:g} s, plant delays "
                             f"{[round(x, 1) for x in delays]} s, modal gains {gains}): {exc}") from exc
        for k in ("wc", "wo", "pm", "tf"):
            params[k][zones] = res[k]
        params["b0"][zones] = res["b0"] * model.gain[zones]  # tuned for K_m = 1: b0 scales with the gain
        groups.append({"model_delay": float(lm), "zones": _runs(zones), "plant_delays": delays,
                       "gain_ratios": gains, **{k: v for k, v in res.items() if k != "model_delay"}})
    ctrl = MPADRC(b0=params["b0"], wc=params["wc"], wo=params["wo"], model=model, pm=params["pm"],
                  tf=params["tf"], ts=s, feedback=feedback)
    return ctrl, {"groups": groups, "scan_delay": scan_delay, "ms_max": ms_max}
