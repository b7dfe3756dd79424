"""Performance assessment of CD control: variance partition, controllable band, best achievable 2-sigma.

* :func:`variance_partition` -- the scanned data (scans x bins) split into its
  machine-direction part (the scan means), its cross-direction part (the mean
  profile over the scans) and the residual, as TAPPI TIP 1101 does; the
  parts are orthogonal, so their variances add up to the total.
* :func:`band_split` -- a profile's variance split by spatial frequency into
  the controllable band (below ``1 / (2 actuator spacings)``) and the rest
  (Parseval: the two parts add up to the profile's variance).
* :func:`best_achievable` -- the best CD 2-sigma any controller can reach on a
  disturbance: what remains after the feasible actuator profile that removes
  most of it (a QP over the actuator limits on the true process,
  :class:`~papercd.control.cd.SteadyStateProblem` with no penalties), plus
  the scanner noise for the measured profile.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from .._validation import check_scalar_positive

__all__ = ["VariancePartition", "variance_partition", "BandSplit", "band_split", "BestAchievable",
           "best_achievable", "NominalPrediction", "predict_nominal_run"]


@dataclass
class VariancePartition:
    """The parts of the variance of scanned data (units of the data, squared).

    Attributes
    ----------
    total, md, cd, residual : float
        Variances: of every value about the grand mean; of the scan means (MD);
        of the mean profile over the scans (CD); of what is left. ``total = md
        + cd + residual`` exactly.
    md_profile : numpy.ndarray (K,)
        Scan means minus the grand mean.
    cd_profile : numpy.ndarray (M,)
        Mean profile over the scans minus the grand mean.
    """

    total: float
    md: float
    cd: float
    residual: float
    md_profile: np.ndarray
    cd_profile: np.ndarray

    @property
    def two_sigma(self) -> dict[str, float]:
        """``2 sqrt(variance)`` of each part: ``total``, ``md``, ``cd`` (the CD 2-sigma), ``residual``."""
        return {k: 2.0 * math.sqrt(max(getattr(self, k), 0.0)) for k in ("total", "md", "cd", "residual")}

    def to_dict(self) -> dict[str, float]:
        """Variances and 2-sigmas as plain floats."""
        out = {f"variance_{k}": float(getattr(self, k)) for k in ("total", "md", "cd", "residual")}
        out.update({f"two_sigma_{k}": v for k, v in self.two_sigma.items()})
        return out


def variance_partition(scans: Any) -> VariancePartition:
    """Split scanned data into MD, CD and residual variance (TAPPI TIP 1101 style).

    With ``Y`` the data (K scans x M bins), ``g`` its grand mean,
    ``r_k`` the scan means and ``c_j`` the bin means over the scans:

    * MD: ``var_md = mean_k (r_k - g)^2``;
    * CD: ``var_cd = mean_j (c_j - g)^2`` (the CD 2-sigma is ``2 sqrt(var_cd)``);
    * residual: ``var_res = mean_kj (Y_kj - r_k - c_j + g)^2``.

    The three deviation arrays are orthogonal (a two-way analysis of
    variance without replication), so ``var_md + var_cd + var_res`` is the
    total variance ``mean_kj (Y_kj - g)^2``.

    Parameters
    ----------
    scans : array_like (K, M)
        One scan per row (at least one scan and one bin, finite).

    Returns
    -------
    VariancePartition
    """
    y = np.asarray(scans, dtype=float)
    if y.ndim != 2 or y.size == 0:
        raise ValueError(f"scans must be a 2-D array (scans x bins), got shape {y.shape}")
    if not np.all(np.isfinite(y)):
        raise ValueError("scans must be finite (a missing bin has no place in the partition)")
    g = float(y.mean())
    r = y.mean(axis=1) - g
    c = y.mean(axis=0) - g
    res = y - g - r[:, None] - c[None, :]
    return VariancePartition(total=float(np.mean((y - g) ** 2)), md=float(np.mean(r * r)),
                             cd=float(np.mean(c * c)), residual=float(np.mean(res * res)), md_profile=r,
                             cd_profile=c)


@dataclass
class BandSplit:
    """A profile's variance inside and outside the controllable band.

    Attributes
    ----------
    total, controllable, rest : float
        Variance of the profile (mean removed) and its parts below and at or
        above the band edge; ``controllable + rest = total``.
    band_edge : float
        ``1 / (2 actuator spacing)``, cycles per metre.
    frequencies, power : numpy.ndarray
        One-sided frequencies (cycles per metre) and each frequency's share of
        the variance (they add up to ``total``).
    """

    total: float
    controllable: float
    rest: float
    band_edge: float
    frequencies: np.ndarray
    power: np.ndarray

    @property
    def controllable_fraction(self) -> float:
        """Share of the variance inside the band."""
        return self.controllable / self.total if self.total > 0 else float("nan")


def band_split(profiles: Any, bin_width_mm: float, zone_spacing_mm: float) -> BandSplit:
    """Split the variance of CD profiles between the controllable band and the rest.

    The periodogram of each mean-removed profile (no window: Parseval must
    hold exactly, ``sum of the shares = variance``) is split at
    ``nu_c = 1 / (2 zone spacing)``; one-sided shares count the two sides of
    every frequency except 0 and Nyquist. With several profiles (rows) the
    variances are pooled (mean over the rows).

    Parameters
    ----------
    profiles : array_like (K, M) or (M,)
        Profiles.
    bin_width_mm : float
        Bin width.
    zone_spacing_mm : float
        Actuator spacing at the scanner (the finest beam's, with several).

    Returns
    -------
    BandSplit
    """
    bw = check_scalar_positive("bin_width_mm", bin_width_mm)
    zs = check_scalar_positive("zone_spacing_mm", zone_spacing_mm)
    p = np.atleast_2d(np.asarray(profiles, dtype=float))
    if not np.all(np.isfinite(p)):
        raise ValueError("profiles must be finite")
    p = p - p.mean(axis=1, keepdims=True)
    m = p.shape[1]
    spec = np.abs(np.fft.rfft(p, axis=1)) ** 2 / (m * m)
    two_sided = np.full(spec.shape[1], 2.0)
    two_sided[0] = 1.0
    if m % 2 == 0:
        two_sided[-1] = 1.0
    share = (spec * two_sided).mean(axis=0)
    freq = np.fft.rfftfreq(m, d=bw / 1000.0)
    nu_c = 1000.0 / (2.0 * zs)
    inside = freq < nu_c
    total = float(np.mean(np.var(p, axis=1)))
    return BandSplit(total=total, controllable=float(share[inside].sum()), rest=float(share[~inside].sum()),
                     band_edge=nu_c, frequencies=freq, power=share)


@dataclass
class BestAchievable:
    """The best CD 2-sigma the actuators can reach on a disturbance, per scan and pooled.

    Attributes
    ----------
    two_sigma : float
        Pooled over the profiles, ``2 sqrt(mean residual variance)`` (true profile).
    two_sigma_measured : float
        The same with the scanner's white noise added (what the gauge would
        show): ``2 sqrt(mean residual variance + noise_std^2)``.
    per_profile : numpy.ndarray (K,)
        2-sigma of each profile's residual.
    residual : numpy.ndarray (K, M)
        The profiles the best feasible actuator settings leave (mean removed).
    u : numpy.ndarray (K, N)
        Those settings.
    """

    two_sigma: float
    two_sigma_measured: float
    per_profile: np.ndarray
    residual: np.ndarray
    u: np.ndarray


def best_achievable(disturbance: Any, G: Any, gains: Any = 1.0, limits: Any = None, *,
                    beam_sizes: Sequence[int] | None = None, noise_std: float = 0.0,
                    eps: float = 1e-9) -> BestAchievable:
    """The part of a disturbance no feasible actuator profile can remove (projection on the reachable set).

    For each profile ``d`` the QP ``min ||G K u + d - mu 1||^2`` over the
    actuator limits that hold in steady state (range, first and second
    differences, the average; a move limit does not limit a steady state) is
    solved with OSQP (:class:`~papercd.control.cd.SteadyStateProblem` without
    penalties, warm-started from one profile to the next). ``mu`` is free:
    the mean is not CD's. Whatever a controller does, its profile's CD
    variance is at least the residual's (on the same process and limits);
    the measured profile adds the scanner noise on top.

    Parameters
    ----------
    disturbance : array_like (K, M) or (M,)
        Disturbance profiles (what the sheet shows with the actuators at 0),
        e.g. the open-loop run's profiles over the evaluation window.
    G : array_like (M, N)
        The *true* process's interaction matrix (unit peak), every beam side by side.
    gains : float or array_like (N,)
        Static gain of each zone's dynamics.
    limits : ActuatorLimits or sequence of them, optional
        One per beam.
    beam_sizes : sequence of int, optional
        Zones per beam (default one beam).
    noise_std : float
        Scanner noise per bin (for ``two_sigma_measured``).
    eps : float
        OSQP tolerance.

    Returns
    -------
    BestAchievable
    """
    from ..control.cd.steady_state import SteadyStateProblem

    d = np.atleast_2d(np.asarray(disturbance, dtype=float))
    g = np.asarray(G, dtype=float)
    if g.ndim != 2 or d.shape[1] != g.shape[0]:
        raise ValueError(f"disturbance has {d.shape[1]} bins, G has {g.shape[0] if g.ndim == 2 else '?'} rows")
    n = g.shape[1]
    k = np.broadcast_to(np.asarray(gains, dtype=float), (n,))
    sizes = (n,) if beam_sizes is None else tuple(int(b) for b in beam_sizes)
    edges = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
    slices = [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]
    if not (math.isfinite(noise_std) and noise_std >= 0):
        raise ValueError(f"noise_std must be finite and >= 0, got {noise_std!r}")
    prob = SteadyStateProblem(g * k[None, :], slices, limits, eps=eps)
    res, us, sig = np.empty_like(d), np.empty((d.shape[0], n)), np.empty(d.shape[0])
    for i, row in enumerate(d):
        ss = prob.solve(row)
        res[i], us[i], sig[i] = ss.profile, ss.u, ss.two_sigma
    var = float(np.mean(np.var(res, axis=1)))
    return BestAchievable(two_sigma=2.0 * math.sqrt(var), two_sigma_measured=2.0 * math.sqrt(var + noise_std ** 2),
                          per_profile=sig, residual=res, u=us)


@dataclass
class NominalPrediction:
    """A CD-MPC's closed loop predicted on its own model at the scan rate (:func:`predict_nominal_run`).

    Attributes
    ----------
    two_sigma : float
        Pooled CD 2-sigma of the predicted true profile over the window.
    two_sigma_measured : float
        The same of the predicted separated (unfiltered) measurement.
    profile : numpy.ndarray (K, M)
        The predicted true profile at the end of every scan.
    u : numpy.ndarray (K, N)
        The actuator profile in force during every scan.
    """

    two_sigma: float
    two_sigma_measured: float
    profile: np.ndarray
    u: np.ndarray


def predict_nominal_run(controller: Any, process: Any, open_run: Any, gauge: Any, separator: Any, *,
                        control_start: int, window_start: int, u0: Any = 0.0) -> NominalPrediction:
    """The closed loop a controller will reach on a recorded open-loop run, on its own model at the scan rate.

    The process is taken to be the controller's model (``G_model`` and each
    beam's FOPDT): the closed loop's scans are the open-loop scans (the
    disturbance, its drift, the MD variation, the scanner's noise, exactly as
    recorded) plus what the actuator moves add, ``G_model (x - x0)``, with
    ``x`` every zone's output sampled exactly at the scan time (at the zone's
    point of the scan for the measurement, with the controller's own
    measurement delays; at the scan's end, with the dynamics' dead time, for
    the true profile). Each scan goes through the separator (reset) and the
    controller, as in the closed loop, so the limits, the noise the loop passes
    on, the tracking of a drifting disturbance and the MD variation the
    separation leaves in the CD profile are all in the prediction; only the
    model error and the plant's continuous-time details (interpolation along
    the scan, speed changes) are not. Several beams are handled alike. The
    controller's state is restored afterwards (it needs ``state()`` and
    ``load_state()``).

    This is a prediction for a time-varying disturbance, where the steady
    state (:meth:`~papercd.control.cd.CDMPC.predict_steady_state`) alone
    misses the tracking error and the noise; it costs one controller step per
    scan (no fine-step plant simulation).

    Parameters
    ----------
    controller : CDMPC
        The controller (its ``model``: each zone's FOPDT with the measurement delay).
    process : CDProcess or MultiBeamCDProcess
        Its process (``G_model`` and each beam's ``dynamics`` are used).
    open_run : CDResult
        An open-loop run (``scan`` and ``profile``) with the actuators at ``u0``.
    gauge : ScanningGauge
        The run's gauge (its sample offsets).
    separator : MDCDSeparator
        The run's separator (reset here).
    control_start : int
        First scan the controller acts on.
    window_start : int
        First scan of the window the 2-sigma is pooled over.
    u0 : float or array_like (N,)
        Actuator profile of the open-loop run.

    Returns
    -------
    NominalPrediction
    """
    from ..plant.fopdt import FOPDT

    scans = np.asarray(open_run.scan, dtype=float)
    true0 = np.asarray(open_run.profile, dtype=float)
    k_scans = scans.shape[0]
    if not 0 <= window_start < k_scans:
        raise ValueError(f"window_start must be in [0, {k_scans - 1}], got {window_start!r}")
    g = np.asarray(process.G_model, dtype=float)
    n = g.shape[1]
    mdl = controller.model
    k = np.broadcast_to(np.asarray(mdl.gain, dtype=float), (n,))
    tau = np.broadcast_to(np.asarray(mdl.time_constant, dtype=float), (n,))
    dead = np.concatenate([np.broadcast_to(np.asarray(b.dynamics.delay, dtype=float),
                                           (np.asarray(b.G_model).shape[1],))
                           for b in getattr(process, "beams", (process,))])
    u = np.broadcast_to(np.asarray(u0, dtype=float), (n,)).astype(float)
    ts = controller.ts
    meas = FOPDT(k, tau, np.broadcast_to(np.asarray(mdl.delay, dtype=float), (n,))).discretize(
        ts, batch_size=n, u0=u)
    end = FOPDT(k, tau, dead).discretize(ts, batch_size=n, u0=u)
    x0 = k * u
    saved = controller.state()
    controller.reset(u)
    separator.reset()
    prof = np.empty_like(true0)
    meas_cd = np.empty_like(true0)
    rec_u = np.empty((k_scans, n))
    try:
        for i in range(k_scans):
            rec_u[i] = u
            end.advance(u)
            y = scans[i] + g @ (meas.output() - x0)
            prof[i] = true0[i] + g @ (end.output() - x0)
            cd, _ = separator.update(y, gauge.sample_offsets(i))
            meas_cd[i] = separator.last_raw
            if i >= control_start:
                u = np.asarray(controller.step(cd), dtype=float).copy()
            meas.advance(u)
    finally:
        controller.load_state(saved)
    pooled = lambda a: 2.0 * math.sqrt(float(np.mean(np.var(a[window_start:], axis=1))))  # noqa: E731
    return NominalPrediction(two_sigma=pooled(prof), two_sigma_measured=pooled(meas_cd), profile=prof, u=rec_u)
