"""The CD closed-loop engine, its result and metrics, and the TOML-config entry point.

:func:`simulate_cd` runs a :class:`~papercd.plant.cd.CDProcess` with a
scanning gauge and (optionally) a CD controller:

* the zone outputs are the shared FOPDT simulated by the existing exact plant
  code, ``process.dynamics.discretize(dt, batch_size=N, speed=...)`` (the batch
  axis is the zone axis; the dead time follows machine speed exactly as in
  the single loop);
* during scan ``k`` the gauge measures bin ``j`` at ``k S + offset_j``; the
  zone outputs at that instant are linearly interpolated between the two
  neighbouring simulation steps (exact when the offsets fall on the grid,
  e.g. ``dt = S / M``; otherwise an ``O(dt^2 / T^2)`` interpolation error,
  ``2e-4`` relative at ``dt = 0.1 s`` for the paper's ``T``), and the
  measured bin is ``G_true[j] . x(t) + d_CD(j, t) + d_MD(t) + noise``;
* at the end of each scan the separated CD profile goes to the controller,
  whose new actuator profile is held over the next scan.

:func:`cd_metrics` compares an open-loop and a closed-loop run of the same
disturbance realisation (scenarios spec, CD quality metrics), and
:func:`run_cd_config` does everything from a parsed TOML dict (the CLI's
``papercd cd CONFIG.toml --out DIR``).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from .._validation import check_multiple, check_no_kwargs, check_scalar_positive
from ..plant.cd import CDDisturbance, CDProcess
from ..plant.disturbances import as_signal
from ..plant.scanner import MDCDSeparator, ScanningGauge

__all__ = ["CDResult", "simulate_cd", "cd_metrics", "profile_spectrum", "two_sigma", "CDConfig", "CDSetup",
           "build_cd", "run_cd_config", "GRADE_BASIS_WEIGHT"]

#: The paper's grade (g/m^2), the reference of CD 2-sigma in percent.
GRADE_BASIS_WEIGHT = 66.0


def two_sigma(profiles: Any) -> np.ndarray:
    """CD 2-sigma of each row: ``2 * std over bins of (profile - its mean)``."""
    p = np.atleast_2d(np.asarray(profiles, dtype=float))
    return 2.0 * p.std(axis=1)


@dataclass
class CDResult:
    """Scan-by-scan record of a CD simulation.

    Attributes
    ----------
    t : numpy.ndarray (K,)
        End time of each scan, seconds.
    u : numpy.ndarray (K, N)
        Actuator profile in force during each scan.
    profile : numpy.ndarray (K, M)
        True basis-weight profile across the sheet at the end of each scan
        (``G x + d_CD``, g/m^2; MD is uniform across the sheet and left out).
    scan : numpy.ndarray (K, M)
        What the gauge measured (diagonal path, MD, noise).
    cd_raw : numpy.ndarray (K, M)
        Separated CD profile before the exponential filter.
    cd : numpy.ndarray (K, M)
        Separated, filtered CD profile (what the controller used).
    md_estimate : numpy.ndarray (K,)
        Scan means.
    zone : numpy.ndarray (K, N) or None
        Zone values the controller saw (decentralised controllers).
    bin_width_mm, zone_spacing_mm, scan_time : float
        Geometry and timing.
    control_start : int or None
        First scan at whose end the controller acted (None: open loop).
    u_next : numpy.ndarray (N,)
        The command computed at the end of the last scan (to be held over the
        next one; ``u[-1]`` for an open-loop run).
    meta : dict
        Descriptions.
    """

    t: np.ndarray
    u: np.ndarray
    profile: np.ndarray
    scan: np.ndarray
    cd_raw: np.ndarray
    cd: np.ndarray
    md_estimate: np.ndarray
    zone: np.ndarray | None
    bin_width_mm: float
    zone_spacing_mm: float
    scan_time: float
    control_start: int | None
    u_next: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def n_scans(self) -> int:
        """Number of scans ``K``."""
        return self.t.size

    @property
    def positions_mm(self) -> np.ndarray:
        """Bin centres across the sheet, mm."""
        return (np.arange(self.profile.shape[1]) + 0.5) * self.bin_width_mm

    def two_sigma(self, kind: str = "true") -> np.ndarray:
        """CD 2-sigma per scan of the true profile (``"true"``) or of the separated measurement (``"measured"``)."""
        if kind not in ("true", "measured"):
            raise ValueError(f"kind must be 'true' or 'measured', got {kind!r}")
        return two_sigma(self.profile if kind == "true" else self.cd_raw)

    def picketing(self) -> np.ndarray:
        """Actuator picketing per scan: 2-sigma of the actuator profile's second difference."""
        if self.u.shape[1] < 3:
            return np.zeros(self.n_scans)
        return 2.0 * np.diff(self.u, 2, axis=1).std(axis=1)

    def to_pandas(self):
        """Per-scan trend table: time, 2-sigma (true, measured), picketing, MD estimate, actuator 2-sigma."""
        import pandas as pd

        return pd.DataFrame({"scan": np.arange(self.n_scans), "t": self.t,
                             "two_sigma_true": self.two_sigma("true"),
                             "two_sigma_measured": self.two_sigma("measured"),
                             "picketing": self.picketing(), "actuator_two_sigma": two_sigma(self.u),
                             "md_estimate": self.md_estimate})

    def profiles_frame(self):
        """Long table of the profiles: one row per scan and bin."""
        import pandas as pd

        k, m = self.profile.shape
        return pd.DataFrame({"scan": np.repeat(np.arange(k), m), "t": np.repeat(self.t, m),
                             "position_mm": np.tile(self.positions_mm, k), "profile": self.profile.ravel(),
                             "scan_measured": self.scan.ravel(), "cd": self.cd.ravel()})

    def actuators_frame(self):
        """Long table of the actuator profiles: one row per scan and zone."""
        import pandas as pd

        k, n = self.u.shape
        return pd.DataFrame({"scan": np.repeat(np.arange(k), n), "t": np.repeat(self.t, n),
                             "zone": np.tile(np.arange(n), k), "u": self.u.ravel()})


def _speed_samples(speed: Any, t: np.ndarray) -> tuple[Any, np.ndarray | None]:
    if speed is None:
        return None, None
    v = np.asarray(as_signal(speed).sample(t), dtype=float)
    if v.ndim != 1:
        raise ValueError("speed must be one signal (the whole machine moves at one speed)")
    if not np.all(np.isfinite(v)) or np.any(v <= 0):
        raise ValueError("speed must be finite and > 0 (relative to nominal) at every step")
    if np.all(v == v[0]):
        return float(v[0]), None
    return v, v


def simulate_cd(process: CDProcess, controller: Any, n_scans: int, *, gauge: ScanningGauge | None = None,
                separator: MDCDSeparator | None = None, disturbance: CDDisturbance | None = None,
                dt: float = 0.1, speed: Any = None, u0: Any = 0.0, control_start: int = 0,
                **kwargs: Any) -> CDResult:
    """Simulate a CD process scanned by a gauge, open loop (``controller=None``) or closed loop.

    Parameters
    ----------
    process : CDProcess
        The process (true map and ``G_true`` are used here).
    controller : object or None
        A CD controller (:class:`~papercd.control.cd.DecentralisedCD`,
        :class:`~papercd.control.cd.SteadyStateCDMPC` or anything with
        ``ts``, ``reset(u0)`` and ``step(cd_profile) -> u``); its ``ts`` must
        be the scan time. None holds ``u0``.
    n_scans : int
        Number of scans ``K`` (``>= 1``).
    gauge : ScanningGauge, optional
        Default: 20 s scans over the process's bins, no noise. It is reset, so
        two runs with the same gauge see the same noise.
    separator : MDCDSeparator, optional
        Default: ``"trend"``, no filter. It is reset.
    disturbance : CDDisturbance, optional
        Default: none.
    dt : float
        Simulation step (the scan time must be a whole multiple).
    speed : None, number, array or Signal
        Relative machine speed on the simulation grid (``K S / dt + 1`` samples).
    u0 : float or array_like
        Actuator profile before the start (the process starts at steady state).
    control_start : int
        First scan at whose end the controller acts (earlier scans are open loop).

    Returns
    -------
    CDResult
    """
    check_no_kwargs("simulate_cd()", kwargs, ("gauge", "separator", "disturbance", "dt", "speed", "u0",
                                              "control_start"))
    if not isinstance(process, CDProcess):
        raise TypeError(f"process must be a CDProcess, got {type(process).__name__}")
    if isinstance(n_scans, bool) or int(n_scans) != n_scans or int(n_scans) < 1:
        raise ValueError(f"n_scans must be an integer >= 1, got {n_scans!r}")
    k_scans = int(n_scans)
    m, n = process.n_bins, process.n_zones
    gauge = ScanningGauge(m) if gauge is None else gauge
    if gauge.n_bins != m:
        raise ValueError(f"the gauge has {gauge.n_bins} bins, the process {m}")
    s = gauge.scan_time
    separator = MDCDSeparator(scan_time=s) if separator is None else separator
    if abs(separator.scan_time - s) > 1e-9 * s:
        raise ValueError(f"separator scan_time={separator.scan_time!r} differs from the gauge's {s!r}")
    disturbance = CDDisturbance() if disturbance is None else disturbance
    dt = check_scalar_positive("dt", dt)
    ns = check_multiple("scan_time", s, "dt", dt)
    if controller is not None and abs(controller.ts - s) > 1e-9 * s:
        raise ValueError(f"the controller's ts={controller.ts!r} must equal the scan time {s!r} "
                         "(one update per scan)")
    if isinstance(control_start, bool) or int(control_start) != control_start or control_start < 0:
        raise ValueError(f"control_start must be an integer >= 0, got {control_start!r}")
    control_start = int(control_start)

    n_steps = k_scans * ns
    t_grid = dt * np.arange(n_steps + 1)
    speed_arg, v = _speed_samples(speed, t_grid)
    u = np.broadcast_to(np.asarray(u0, dtype=float), (n,)).astype(float)
    sim = process.dynamics.discretize(dt, batch_size=n, speed=speed_arg, n_steps=n_steps + 1, u0=u)
    if controller is not None:
        controller.reset(u)
    gauge.reset()
    separator.reset()

    g = process.G_true
    tmap = process.true_map
    d_static = disturbance.static_profile(tmap)
    drift = disturbance.drift_profiles(tmap, s * np.arange(k_scans + 1))
    md = disturbance.md_samples(t_grid)

    rec_u = np.empty((k_scans, n))
    rec_p = np.empty((k_scans, m))
    rec_scan = np.empty((k_scans, m))
    rec_cdr = np.empty((k_scans, m))
    rec_cd = np.empty((k_scans, m))
    rec_md = np.empty(k_scans)
    rec_zone = np.full((k_scans, n), np.nan) if controller is not None else None
    x_scan = np.empty((ns + 1, n))
    for k in range(k_scans):
        off = gauge.sample_offsets(k)
        pos = off / dt
        idx = np.minimum(np.floor(pos + 1e-9).astype(np.int64), ns - 1)
        frac = np.clip(pos - idx, 0.0, 1.0)[:, None]
        x_scan[0] = sim.output()
        base = k * ns
        for j in range(ns):
            sim.advance(u, None if v is None else v[base + j])
            x_scan[j + 1] = sim.output()
        xb = x_scan[idx] * (1.0 - frac) + x_scan[idx + 1] * frac
        y = np.einsum("ij,ij->i", g, xb) + d_static
        if drift is not None:
            w = off / s
            y += (1.0 - w) * drift[k] + w * drift[k + 1]
        if md is not None:
            y += np.interp(k * s + off, t_grid, md)
        y += gauge.noise()
        true = g @ x_scan[ns] + d_static + (drift[k + 1] if drift is not None else 0.0)
        cd, _ = separator.update(y, off)
        cd_raw, mean = separator.last_raw, separator.last_mean
        rec_u[k] = u
        rec_p[k] = true
        rec_scan[k] = y
        rec_cdr[k] = cd_raw
        rec_cd[k] = cd
        rec_md[k] = mean
        if controller is not None and k >= control_start:
            u = np.asarray(controller.step(cd), dtype=float).copy()
            zm = getattr(controller, "last_zone_measurement", None)
            if zm is not None:
                rec_zone[k] = zm
    meta = {"process": process.to_dict(), "controller": None if controller is None else (
        controller.describe() if hasattr(controller, "describe") else repr(controller)),
        "dt": dt, "n_scans": k_scans}
    return CDResult(t=s * np.arange(1, k_scans + 1), u=rec_u, profile=rec_p, scan=rec_scan, cd_raw=rec_cdr,
                    cd=rec_cd, md_estimate=rec_md, zone=rec_zone, bin_width_mm=process.bin_width_mm,
                    zone_spacing_mm=process.model_map.mean_spacing * process.bin_width_mm, scan_time=s,
                    control_start=None if controller is None else control_start, u_next=u.copy(), meta=meta)


# =========================================================================== metrics
def profile_spectrum(profiles: Any, bin_width_mm: float, *, window: str = "hann") -> tuple[np.ndarray, np.ndarray]:
    """Mean power spectrum over rows of ``profile - its mean``.

    Each row is multiplied by a window (scipy's, scaled to unit mean square
    so white noise keeps its power) before the DFT: a profile with heavy
    edges is not periodic, and without a window its wrap-around jump leaks
    power into every frequency. ``window="boxcar"`` gives the raw
    periodogram.

    Parameters
    ----------
    profiles : array_like (K, M) or (M,)
        Profiles, one per row.
    bin_width_mm : float
        Bin width.
    window : str
        scipy window name.

    Returns
    -------
    freq : numpy.ndarray
        Spatial frequency, cycles per metre.
    power : numpy.ndarray
        Mean ``|DFT(w p)|^2 / M`` per frequency (one-sided bins, not doubled).
    """
    from scipy.signal import get_window

    p = np.atleast_2d(np.asarray(profiles, dtype=float))
    p = p - p.mean(axis=1, keepdims=True)
    m = p.shape[1]
    w = get_window(window, m, fftbins=True) if m > 1 else np.ones(1)
    w = w / np.sqrt(np.mean(w * w))
    spec = np.abs(np.fft.rfft(p * w, axis=1)) ** 2 / m
    return np.fft.rfftfreq(m, d=bin_width_mm / 1000.0), spec.mean(axis=0)


def _pooled_two_sigma(rows: np.ndarray) -> float:
    """2-sigma pooled over rows: ``2 sqrt(mean of the per-row variances)``."""
    return float(2.0 * math.sqrt(np.mean(np.var(rows, axis=1)))) if rows.size else float("nan")


def cd_metrics(open_loop: CDResult, closed_loop: CDResult, *, window_start: int | None = None,
               basis_weight: float = GRADE_BASIS_WEIGHT, limits: Any = None) -> dict[str, float]:
    """CD quality metrics of a closed-loop run against the open-loop run of the same disturbance.

    Over the window ``[window_start, K)`` (default: the second half):

    * ``two_sigma_before`` / ``two_sigma_after`` (g/m^2; pooled over scans,
      ``2 sqrt(mean variance)``) of the true profile, the same in percent of
      ``basis_weight``, and ``reduction_ratio = before / after``; the
      measured-profile versions (``*_measured``) include scanner noise and
      separation residue;
    * ``band_attenuation_db``: ``10 log10`` of the closed/open power of the
      profile inside the controllable band (``0 < nu < 1/(2 actuator
      spacings)``), and ``out_of_band_ratio_db`` above it (0 dB: left alone);
    * ``picketing_before`` / ``picketing_after``: pooled 2-sigma of the
      actuator profile's second difference; ``actuator_two_sigma``; and the
      largest limit violation when ``limits`` is given.

    Parameters
    ----------
    open_loop, closed_loop : CDResult
        Runs of the same disturbance, gauge and separation.
    window_start : int, optional
        First scan of the window (default ``K // 2``).
    basis_weight : float
        Grade (g/m^2) for the percentages.
    limits : ActuatorLimits, optional
        Checked on every closed-loop profile (``max_limit_violation``).

    Returns
    -------
    dict
        Metric name to value.
    """
    k = closed_loop.n_scans
    if open_loop.n_scans != k or open_loop.profile.shape != closed_loop.profile.shape:
        raise ValueError("open and closed loop runs must have the same scans and bins")
    w0 = k // 2 if window_start is None else int(window_start)
    if not 0 <= w0 < k:
        raise ValueError(f"window_start must be in [0, {k - 1}], got {window_start!r}")
    bw = check_scalar_positive("basis_weight", basis_weight)
    po, pc_ = open_loop.profile[w0:], closed_loop.profile[w0:]
    before, after = _pooled_two_sigma(po), _pooled_two_sigma(pc_)
    bm, am = _pooled_two_sigma(open_loop.cd_raw[w0:]), _pooled_two_sigma(closed_loop.cd_raw[w0:])
    f, s_open = profile_spectrum(po, open_loop.bin_width_mm)
    _, s_closed = profile_spectrum(pc_, closed_loop.bin_width_mm)
    nu_c = 1000.0 / (2.0 * closed_loop.zone_spacing_mm)  # cycles per metre
    band = (f > 0) & (f < nu_c)
    above = f >= nu_c
    db = lambda a, b: float(10 * np.log10(a / b)) if b > 0 and a > 0 else float("nan")  # noqa: E731
    d2 = lambda uu: np.diff(uu, 2, axis=1) if uu.shape[1] >= 3 else np.zeros((uu.shape[0], 0))  # noqa: E731
    out = {
        "two_sigma_before": before, "two_sigma_after": after,
        "two_sigma_before_pct": 100 * before / bw, "two_sigma_after_pct": 100 * after / bw,
        "reduction_ratio": before / after if after > 0 else float("inf"),
        "two_sigma_before_measured": bm, "two_sigma_after_measured": am,
        "band_attenuation_db": db(s_closed[band].sum(), s_open[band].sum()),
        "out_of_band_ratio_db": db(s_closed[above].sum(), s_open[above].sum()) if above.any() else float("nan"),
        "controllable_band_cycles_per_m": nu_c,
        "picketing_before": _pooled_two_sigma(d2(open_loop.u[w0:])),
        "picketing_after": _pooled_two_sigma(d2(closed_loop.u[w0:])),
        "actuator_two_sigma": _pooled_two_sigma(closed_loop.u[w0:]),
        "window_start_scan": float(w0), "n_scans": float(k),
    }
    if limits is not None:
        viol = 0.0
        for i in range(k):
            viol = max(viol, limits.max_violation(closed_loop.u[i], closed_loop.u[i - 1] if i else None))
        out["max_limit_violation"] = viol
    return out


# =========================================================================== configuration (TOML -> objects)

_PAD = Literal["none", "mean", "linear", "reflection"]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid")


class MachineConfig(_Section):
    """``[machine]``: beam, sheet and edges."""

    n_zones: int = Field(64, ge=1, le=300, description="actuator zones")
    zone_width_mm: float = Field(70.0, gt=0, description="actuator spacing at the headbox")
    n_bins: int = Field(400, ge=1, le=2000, description="measurement bins")
    sheet_width_mm: float | None = Field(None, gt=0, description="scanned sheet width (default 96 % of the span)")
    low_offset_mm: float = Field(0.0, ge=0)
    high_offset_mm: float = Field(0.0, ge=0)
    edge_shrinkage_ratio: float = Field(1.0, ge=1, description="edge / centre local shrinkage")
    padding: _PAD = "none"
    model_padding: _PAD | None = None
    grade_basis_weight: float = Field(GRADE_BASIS_WEIGHT, gt=0, description="g/m^2, reference of 2-sigma in %")


class ResponseConfig(_Section):
    """``[response]``: Gorinevsky shape (width in actuator spacings)."""

    width: float = Field(2.2, gt=0)
    attenuation: float = Field(7.0, ge=0)
    divergence: float = Field(0.15, ge=0, lt=0.5)


class SpeedTable(_Section):
    """Piecewise-linear relative machine speed."""

    times: list[float] = Field(min_length=1)
    values: list[float] = Field(min_length=1)

    @model_validator(mode="after")
    def _check(self) -> "SpeedTable":
        if len(self.times) != len(self.values):
            raise ValueError("speed.times and speed.values must have the same length")
        if any(b <= a for a, b in zip(self.times, self.times[1:])):
            raise ValueError("speed.times must be strictly increasing")
        if any(not (v > 0 and math.isfinite(v)) for v in self.values):
            raise ValueError("speed.values must be finite and > 0 (relative to nominal)")
        return self


class DynamicsConfig(_Section):
    """``[dynamics]``: the FOPDT shared by all zones (default: the paper's)."""

    gain: float = 1.14
    time_constant: float = Field(2.43, gt=0)
    delay: float = Field(8.0, ge=0)
    speed: float | SpeedTable = 1.0

    @model_validator(mode="after")
    def _check(self) -> "DynamicsConfig":
        if self.gain == 0 or not math.isfinite(self.gain):
            raise ValueError("dynamics.gain must be finite and non-zero")
        if isinstance(self.speed, float) and not (self.speed > 0 and math.isfinite(self.speed)):
            raise ValueError("dynamics.speed must be finite and > 0")
        return self


class MisalignmentConfig(_Section):
    """``[misalignment]``: how the true map differs from the controller's."""

    shift_mm: float = 0.0
    shrinkage_error: float = Field(0.0, gt=-0.5, lt=0.5)


class ScannerConfig(_Section):
    """``[scanner]``: gauge and MD/CD separation."""

    scan_time: float = Field(20.0, gt=0)
    noise_std: float = Field(0.0, ge=0)
    bidirectional: bool = False
    seed: int = 0
    separation: Literal["mean", "trend"] = "trend"
    filter_factor: float = Field(0.6, gt=0, le=1)


class DisturbanceConfig(_Section):
    """``[disturbance]``: CD profile, drift and MD variation (g/m^2)."""

    seed: int = 0
    smooth_std: float = Field(0.0, ge=0)
    smooth_correlation: float = Field(3.0, gt=0)
    streaks: int = Field(0, ge=0)
    streak_amplitude: float = Field(0.0, ge=0)
    streak_width_mm: float = Field(15.0, gt=0)
    edge_amplitude: float = 0.0
    edge_width_mm: float = Field(100.0, gt=0)
    drift_std: float = Field(0.0, ge=0)
    drift_time_constant: float = Field(1800.0, gt=0)
    md_amplitude: float = Field(0.0, ge=0)
    md_period: float = Field(300.0, gt=0)
    md_noise_std: float = Field(0.0, ge=0)
    md_noise_time_constant: float = Field(60.0, gt=0)


class ControlConfig(_Section):
    """``[control]``: which CD controller and how it maps and is tuned."""

    kind: Literal["mpadrc", "pi", "qp", "none"] = "mpadrc"
    mapping: Literal["average", "least_squares"] = "average"
    cutoff: float = Field(0.8, gt=0, le=1)
    scan_delay: Literal["uniform", "per_zone"] = "per_zone"
    start_scan: int = Field(3, ge=0)
    project_moves: bool = True
    # M-PADRC: tuned by the procedure unless all five normalised parameters are given
    feedback: Literal["filtered", "weighted"] = "filtered"
    ms_max: float = Field(1.6, gt=1)
    wc_ts: float | None = Field(None, gt=0)
    wo_wc: float | None = Field(None, gt=0)
    pm: float | None = Field(None, ge=1)
    tf_ts: float | None = Field(None, ge=0)
    b0_factor: float | None = Field(None, gt=0)
    # PI
    tau_c: float | None = Field(None, gt=0)
    # steady-state CD-MPC
    weight_u: float = Field(1e-3, ge=0)
    weight_bend: float = Field(1e-2, ge=0)
    move_filter: float = Field(0.5, gt=0, le=1)

    @model_validator(mode="after")
    def _check(self) -> "ControlConfig":
        given = [getattr(self, k) is not None for k in ("wc_ts", "wo_wc", "pm", "tf_ts", "b0_factor")]
        if any(given) and not all(given):
            raise ValueError("control: give all of wc_ts, wo_wc, pm, tf_ts, b0_factor (explicit M-PADRC "
                             "tuning) or none of them (the robust tuning procedure)")
        return self


class LimitsConfig(_Section):
    """``[limits]``: actuator limits (None: unlimited)."""

    u_min: float | None = -20.0
    u_max: float | None = 20.0
    max_move: float | None = Field(2.0, gt=0)
    max_diff1: float | None = Field(None, gt=0)
    max_diff2: float | None = Field(None, gt=0)

    @model_validator(mode="after")
    def _check(self) -> "LimitsConfig":
        if self.u_min is not None and self.u_max is not None and self.u_min >= self.u_max:
            raise ValueError(f"limits.u_min={self.u_min} must be < limits.u_max={self.u_max}")
        if self.u_min is not None and self.u_min > 0 or self.u_max is not None and self.u_max < 0:
            raise ValueError("limits must contain the operating point u = 0 (the runs start there)")
        return self


class RunConfig(_Section):
    """``[run]``: length, simulation step and evaluation window."""

    n_scans: int = Field(90, ge=2)
    dt: float = Field(0.1, gt=0)
    eval_start_scan: int | None = Field(None, ge=0)


class CDConfig(_Section):
    """A CD simulation configuration (one TOML file; every table optional)."""

    description: str = ""
    machine: MachineConfig = Field(default_factory=MachineConfig)
    response: ResponseConfig = Field(default_factory=ResponseConfig)
    dynamics: DynamicsConfig = Field(default_factory=DynamicsConfig)
    misalignment: MisalignmentConfig = Field(default_factory=MisalignmentConfig)
    scanner: ScannerConfig = Field(default_factory=ScannerConfig)
    disturbance: DisturbanceConfig = Field(default_factory=DisturbanceConfig)
    control: ControlConfig = Field(default_factory=ControlConfig)
    limits: LimitsConfig = Field(default_factory=LimitsConfig)
    run: RunConfig = Field(default_factory=RunConfig)

    @model_validator(mode="after")
    def _check(self) -> "CDConfig":
        s, dt = self.scanner.scan_time, self.run.dt
        ratio = s / dt
        if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
            raise ValueError(f"scanner.scan_time={s} must be a whole multiple of run.dt={dt}")
        if self.control.start_scan >= self.run.n_scans:
            raise ValueError(f"control.start_scan={self.control.start_scan} must be < run.n_scans={self.run.n_scans}")
        if self.run.eval_start_scan is not None and self.run.eval_start_scan >= self.run.n_scans:
            raise ValueError(f"run.eval_start_scan={self.run.eval_start_scan} must be < run.n_scans")
        if self.scanner.bidirectional and self.control.scan_delay == "per_zone" and self.control.kind != "none":
            raise ValueError("control.scan_delay='per_zone' assumes forward scans; with scanner.bidirectional = "
                             "true a zone's path delay alternates, use control.scan_delay = 'uniform'")
        return self


@dataclass
class CDSetup:
    """Objects built from a :class:`CDConfig` (see :func:`build_cd`)."""

    config: CDConfig
    process: CDProcess
    gauge: ScanningGauge
    separator: MDCDSeparator
    disturbance: CDDisturbance
    limits: Any
    controller: Any
    speed: Any
    info: dict[str, Any]


def build_cd(config: Any) -> CDSetup:
    """Validate a configuration (dict or :class:`CDConfig`) and build every object of the run."""
    from ..control.cd import (ActuatorLimits, DecentralisedCD, SteadyStateCDMPC, ZoneMapper, design_zone_mpadrc,
                              measurement_delay, simc_zone_pi, zone_model)
    from ..control.mpadrc import MPADRC
    from ..plant.cd import SpatialResponse
    from ..plant.disturbances import FilteredNoise, Sine
    from ..plant.fopdt import FOPDT

    cfg = config if isinstance(config, CDConfig) else CDConfig.model_validate(config)
    mc, dc, sc, cc = cfg.machine, cfg.dynamics, cfg.scanner, cfg.control
    dyn = FOPDT(dc.gain, dc.time_constant, dc.delay)
    proc = CDProcess(n_zones=mc.n_zones, n_bins=mc.n_bins, zone_width_mm=mc.zone_width_mm,
                     sheet_width_mm=mc.sheet_width_mm, low_offset_mm=mc.low_offset_mm,
                     high_offset_mm=mc.high_offset_mm, edge_shrinkage_ratio=mc.edge_shrinkage_ratio,
                     response=SpatialResponse(cfg.response.width, cfg.response.attenuation,
                                              cfg.response.divergence),
                     dynamics=dyn, padding=mc.padding, model_padding=mc.model_padding,
                     shift_mm=cfg.misalignment.shift_mm, shrinkage_error=cfg.misalignment.shrinkage_error)
    gauge = ScanningGauge(mc.n_bins, sc.scan_time, noise_std=sc.noise_std, bidirectional=sc.bidirectional,
                          seed=sc.seed)
    sep = MDCDSeparator(sc.separation, sc.filter_factor, sc.scan_time)
    d = cfg.disturbance
    md = None
    if d.md_amplitude > 0:
        md = Sine(d.md_amplitude, d.md_period)
    if d.md_noise_std > 0:
        noise = FilteredNoise(d.md_noise_std, d.md_noise_time_constant, seed=d.seed + 1)
        md = noise if md is None else md + noise
    dist = CDDisturbance(smooth_std=d.smooth_std, smooth_correlation=d.smooth_correlation, streaks=d.streaks,
                         streak_amplitude=d.streak_amplitude, streak_width_mm=d.streak_width_mm,
                         edge_amplitude=d.edge_amplitude, edge_width_mm=d.edge_width_mm, drift_std=d.drift_std,
                         drift_time_constant=d.drift_time_constant, md=md, seed=d.seed)
    lc = cfg.limits
    limits = ActuatorLimits(lc.u_min, lc.u_max, lc.max_move, lc.max_diff1, lc.max_diff2)
    speed: Any = dc.speed
    if isinstance(speed, SpeedTable):
        times, values = np.asarray(speed.times), np.asarray(speed.values)
        speed = (lambda t: np.interp(t, times, values))  # noqa: E731
    elif speed == 1.0:
        speed = None
    s = sc.scan_time
    info: dict[str, Any] = {"kind": cc.kind}
    ctrl: Any = None
    if cc.kind in ("mpadrc", "pi"):
        mapper = ZoneMapper(proc.G_model, proc.model_map, mode=cc.mapping, cutoff=cc.cutoff,
                            padding=proc.model_padding)
        info.update(mapping=cc.mapping, rank=mapper.rank, mode_gains=[float(np.min(mapper.mode_gains().real)),
                                                                     float(np.max(mapper.mode_gains().real))])
        if cc.kind == "pi":
            model = zone_model(dyn, mapper, proc.model_map, s, filter_factor=sc.filter_factor,
                               scan_delay=cc.scan_delay)
            zc = simc_zone_pi(model, s, tau_c=cc.tau_c)
            info.update(kp=[float(zc.kp.min()), float(zc.kp.max())], ki=[float(zc.ki.min()), float(zc.ki.max())],
                        model_delay=[float(model.delay.min()), float(model.delay.max())])
        elif cc.wc_ts is not None:
            model = zone_model(dyn, mapper, proc.model_map, s, filter_factor=sc.filter_factor,
                               scan_delay=cc.scan_delay, whole_scans=True)
            zc = MPADRC(b0=cc.b0_factor * model.gain / s, wc=cc.wc_ts / s, wo=cc.wo_wc * cc.wc_ts / s, model=model,
                        pm=cc.pm, tf=cc.tf_ts * s, ts=s, feedback=cc.feedback)
            info.update(tuning="explicit", wc_ts=cc.wc_ts, wo_wc=cc.wo_wc, pm=cc.pm, tf_ts=cc.tf_ts,
                        b0_factor=cc.b0_factor)
        else:
            zc, tinfo = design_zone_mpadrc(dyn, mapper, proc.model_map, s, filter_factor=sc.filter_factor,
                                           scan_delay=cc.scan_delay, ms_max=cc.ms_max, feedback=cc.feedback)
            info.update(tuning="robust procedure", **tinfo)
        ctrl = DecentralisedCD(zc, mapper, limits, project_moves=cc.project_moves)
    elif cc.kind == "qp":
        # The QP's model replicates the separation filter exactly, so only the measurement delay goes in.
        delay = measurement_delay(dyn, proc.model_map, s, scan_delay=cc.scan_delay)
        ctrl = SteadyStateCDMPC(proc.G_model, FOPDT(dyn.gain[0], dyn.time_constant[0], delay), s, limits,
                                weight_u=cc.weight_u, weight_bend=cc.weight_bend, move_filter=cc.move_filter,
                                filter_factor=sc.filter_factor)
        info.update(weight_u=cc.weight_u, weight_bend=cc.weight_bend, move_filter=cc.move_filter)
    return CDSetup(cfg, proc, gauge, sep, dist, limits, ctrl, speed, info)


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def run_cd_config(config: dict, out_dir: str | Path) -> dict:
    """Run a CD configuration: open loop and closed loop, figures, tables, metrics.

    Parameters
    ----------
    config : dict
        A parsed TOML document (see :class:`CDConfig`; ``examples/cd_pilot_64.toml``).
        Validation errors are raised as ``pydantic.ValidationError`` (a
        ``ValueError``) naming the field and the allowed range.
    out_dir : str or Path
        Directory for the outputs (created if missing):
        ``heatmap.png``, ``actuators.png``, ``two_sigma.png``, ``spectra.png``,
        ``metrics.csv``/``.parquet`` (one row), ``trend.csv``/``.parquet`` (per
        scan, both runs), ``actuators.csv``/``.parquet`` (closed loop),
        ``profiles.parquet`` (both runs, one row per scan and bin) and
        ``summary.json`` (configuration, controller design, metrics).

    Returns
    -------
    dict
        The metrics of :func:`cd_metrics` (plain floats), plus ``wall_time_s``.
    """
    import json
    import time

    import pandas as pd

    from ..report import cd_figures as fig

    t0 = time.perf_counter()
    setup = build_cd(config)
    cfg = setup.config
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    common = dict(gauge=setup.gauge, separator=setup.separator, disturbance=setup.disturbance, dt=cfg.run.dt,
                  speed=setup.speed)
    open_run = simulate_cd(setup.process, None, cfg.run.n_scans, **common)
    closed_run = open_run
    if setup.controller is not None:
        closed_run = simulate_cd(setup.process, setup.controller, cfg.run.n_scans, control_start=cfg.control.start_scan,
                                 **common)
    metrics = cd_metrics(open_run, closed_run, window_start=cfg.run.eval_start_scan,
                         basis_weight=cfg.machine.grade_basis_weight, limits=setup.limits)
    proj = getattr(setup.controller, "projector", None)
    if proj is not None:
        metrics.update({f"projection_{k}": float(v) for k, v in proj.counts.items()})
    metrics["wall_time_s"] = time.perf_counter() - t0

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # matplotlib's tight-layout chatter on tiny figures
        figures = {"heatmap.png": fig.plot_profile_heatmaps(open_run, closed_run),
                   "actuators.png": fig.plot_actuator_profile(closed_run),
                   "two_sigma.png": fig.plot_two_sigma_trend(open_run, closed_run,
                                                             basis_weight=cfg.machine.grade_basis_weight),
                   "spectra.png": fig.plot_profile_spectra(open_run, closed_run, window_start=cfg.run.eval_start_scan)}
        for name, f in figures.items():
            f.savefig(out / name, dpi=110)
            fig.close(f)
    mdf = pd.DataFrame([metrics])
    mdf.to_csv(out / "metrics.csv", index=False)
    mdf.to_parquet(out / "metrics.parquet", index=False)
    trend = open_run.to_pandas().add_prefix("open_").rename(columns={"open_scan": "scan", "open_t": "t"})
    trend = trend.join(closed_run.to_pandas().drop(columns=["scan", "t"]).add_prefix("closed_"))
    trend.to_csv(out / "trend.csv", index=False)
    trend.to_parquet(out / "trend.parquet", index=False)
    act = closed_run.actuators_frame()
    act.to_csv(out / "actuators.csv", index=False)
    act.to_parquet(out / "actuators.parquet", index=False)
    prof = pd.concat([open_run.profiles_frame().assign(run="open"), closed_run.profiles_frame().assign(run="closed")],
                     ignore_index=True)
    prof.to_parquet(out / "profiles.parquet", index=False)
    summary = {"description": cfg.description, "config": cfg.model_dump(), "controller": setup.info,
               "process": setup.process.to_dict(), "metrics": metrics}
    (out / "summary.json").write_text(json.dumps(_jsonable(summary), indent=2))
    return metrics
