"""The CD closed-loop engine, its result and metrics.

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
disturbance realisation (the CD quality metrics). The TOML configuration of
``papercd cd`` and its runner are :mod:`papercd.app.cd`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._validation import check_multiple, check_scalar_positive
from ..plant.cd import CDDisturbance, CDProcess, MultiBeamCDProcess
from ..plant.disturbances import as_signal
from ..plant.scanner import MDCDSeparator, ScanningGauge
from .memory import check_memory, estimate_cd_memory

__all__ = ["CDResult", "simulate_cd", "cd_metrics", "max_limit_violation", "profile_spectrum", "two_sigma",
           "GRADE_BASIS_WEIGHT"]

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
    beam_sizes : tuple of int, optional
        Zones per actuator beam when several beams act on the profile
        (:class:`~papercd.plant.cd.MultiBeamCDProcess`); ``u`` holds them beam
        after beam. None: one beam.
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
    beam_sizes: tuple[int, ...] | None = None

    def beam_slices(self) -> list[slice]:
        """The columns of ``u`` of each beam."""
        sizes = self.beam_sizes or (self.u.shape[1],)
        edges = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]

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
        """Actuator picketing per scan: 2-sigma of the actuator profile's second difference.

        With several beams the second differences are taken within each beam
        and pooled.
        """
        d2 = _second_differences(self.u, self.beam_slices())
        if d2.shape[1] == 0:
            return np.zeros(self.n_scans)
        return 2.0 * d2.std(axis=1)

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

    def _table(self, table: str):
        tables = {"trend": self.to_pandas, "profiles": self.profiles_frame, "actuators": self.actuators_frame}
        if table not in tables:
            raise ValueError(f"table must be one of {', '.join(map(repr, tables))}, got {table!r}")
        return tables[table]()

    def to_parquet(self, path: str | Path, *, table: str = "trend") -> Path:
        """Write a table of the run to a Parquet file (via pyarrow) and return its path.

        Parameters
        ----------
        path : str or pathlib.Path
            The file.
        table : {"trend", "profiles", "actuators"}
            :meth:`to_pandas` (per scan), :meth:`profiles_frame` (per scan and bin) or
            :meth:`actuators_frame` (per scan and zone). The run's ``meta`` is stored
            in the file's schema metadata under ``papercd``.

        Returns
        -------
        pathlib.Path
        """
        import pyarrow as pa
        import pyarrow.parquet as pq

        path = Path(path)
        t = pa.Table.from_pandas(self._table(table), preserve_index=False)
        t = t.replace_schema_metadata({**(t.schema.metadata or {}), b"papercd": repr(self.meta).encode()})
        pq.write_table(t, path)
        return path

    def to_csv(self, path: str | Path, *, table: str = "trend") -> Path:
        """Write a table of the run (as :meth:`to_parquet`) to a CSV file and return its path."""
        path = Path(path)
        self._table(table).to_csv(path, index=False)
        return path

    def plot(self, *, kind: str = "true"):
        """The run at a glance: profile heat map, CD 2-sigma, last actuator profile.

        See :func:`papercd.sim.cd_plots.plot_result`.

        Parameters
        ----------
        kind : {"true", "measured"}
            The true profile or the separated scanned one.

        Returns
        -------
        matplotlib.figure.Figure
        """
        from .cd_plots import plot_result

        return plot_result(self, kind=kind)


def _second_differences(u: np.ndarray, slices: list[slice]) -> np.ndarray:
    """Second differences of each row of ``u`` within each beam, side by side."""
    parts = [np.diff(u[:, sl], 2, axis=1) for sl in slices if sl.stop - sl.start >= 3]
    return np.hstack(parts) if parts else np.zeros((u.shape[0], 0))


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
                dt: float = 0.1, speed: Any = None, u0: Any = 0.0, control_start: int = 0) -> CDResult:
    """Simulate a CD process scanned by a gauge, open loop (``controller=None``) or closed loop.

    Parameters
    ----------
    process : CDProcess or MultiBeamCDProcess
        The process (true map and ``G_true`` are used here); with several
        beams, ``u`` holds every beam's actuators, beam after beam.
    controller : CDController or None
        A CD controller (:class:`~papercd.control.cd.CDController`:
        :class:`~papercd.control.cd.DecentralisedCD`,
        :class:`~papercd.control.cd.SteadyStateCDMPC` or a class of your own with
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
    if not isinstance(process, (CDProcess, MultiBeamCDProcess)):
        raise TypeError(f"process must be a CDProcess or a MultiBeamCDProcess, got {type(process).__name__}")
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
    # the memory, before any of it is allocated (one line naming what sizes it, not an OOM kill halfway)
    check_memory(estimate_cd_memory(process, k_scans, dt=dt, scan_time=s, speed=speed,
                                    md=getattr(disturbance, "md", None) is not None), "simulate_cd()")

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
                    zone_spacing_mm=process.zone_spacing_mm, scan_time=s,
                    control_start=None if controller is None else control_start, u_next=u.copy(), meta=meta,
                    beam_sizes=None if len(process.beam_sizes) == 1 else tuple(process.beam_sizes))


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
    limits : ActuatorLimits or sequence of ActuatorLimits, optional
        Checked on every closed-loop profile (``max_limit_violation``); one per
        beam when several beams act on the profile.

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
    d2 = lambda uu: _second_differences(uu, closed_loop.beam_slices())  # noqa: E731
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
        out["max_limit_violation"] = max_limit_violation(closed_loop, limits)
    return out


def max_limit_violation(result: CDResult, limits: Any) -> float:
    """Largest violation of any actuator limit over a run's profiles (0: every profile was feasible).

    Parameters
    ----------
    result : CDResult
        The run; the first profile is checked without a move limit (its predecessor is not recorded), every
        later one against the one before it.
    limits : ActuatorLimits or sequence of ActuatorLimits
        The limits, one per beam when the run has several beams.

    Returns
    -------
    float
    """
    slices = result.beam_slices()
    lims = list(limits) if isinstance(limits, (list, tuple)) else [limits]
    if len(lims) != len(slices):
        raise ValueError(f"limits has {len(lims)} entries, the run has {len(slices)} beam(s)")
    u = result.u
    viol = 0.0
    for i in range(u.shape[0]):
        for lim, sl in zip(lims, slices):
            viol = max(viol, lim.max_violation(u[i, sl], u[i - 1, sl] if i else None))
    return viol
