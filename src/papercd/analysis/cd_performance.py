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
  :class:`~papercd.control.cd.SteadyStateProblem` with no penalties: the
  *static* limit, an oracle that knows each scan's disturbance), plus, with a
  :class:`TemporalLimit`, what a causal controller cannot know when it must
  act (:func:`unpredictable_variance`: the drift over the loop's delay and the
  scanner noise it must average), plus the measurement error for the
  measured profile.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from .._validation import check_scalar_positive

__all__ = ["VariancePartition", "variance_partition", "BandSplit", "band_split", "BestAchievable",
           "best_achievable", "TemporalLimit", "unpredictable_variance", "ideal_causal", "NominalPrediction",
           "predict_nominal_run"]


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
class TemporalLimit:
    """What a causal controller cannot know when it acts: the disturbance's time statistics and the loop's delay.

    The disturbance is taken as ``d_k = s + w_k``: ``s`` a static profile
    about which nothing is known beforehand (a diffuse prior), ``w_k`` a
    stationary first-order drift ``w_{k+1} = phi w_k + e_k`` with innovation
    covariance ``Q`` per scan; the controller observes ``d_j + v_j``, ``v_j``
    white scanner noise of ``noise_std`` per bin, from record
    ``first_scan`` on, and what it decides after observing record ``j``
    first shows in record ``j + lead``.

    Attributes
    ----------
    innovation_covariance : numpy.ndarray (M, M) or None
        ``Q`` (None: no drift, the disturbance is static).
    phi : float
        The drift's AR(1) coefficient per scan, in ``[0, 1]``.
    noise_std : float
        Scanner noise per bin (``>= 0``).
    lead : int
        Scans from the last observation a decision can use to the first
        profile it changes (``>= 1``): ``1 + floor(dead time / scan time)``.
    first_scan : int
        Record index of the first observation.
    """

    innovation_covariance: np.ndarray | None
    phi: float
    noise_std: float
    lead: int = 1
    first_scan: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.phi) and 0.0 <= self.phi <= 1.0):
            raise ValueError(f"phi must be in [0, 1], got {self.phi!r}")
        if not (math.isfinite(self.noise_std) and self.noise_std >= 0):
            raise ValueError(f"noise_std must be finite and >= 0, got {self.noise_std!r}")
        if isinstance(self.lead, bool) or int(self.lead) != self.lead or self.lead < 1:
            raise ValueError(f"lead must be an integer >= 1, got {self.lead!r}")
        if isinstance(self.first_scan, bool) or int(self.first_scan) != self.first_scan or self.first_scan < 0:
            raise ValueError(f"first_scan must be an integer >= 0, got {self.first_scan!r}")
        if self.innovation_covariance is not None:
            q = np.asarray(self.innovation_covariance, dtype=float)
            if q.ndim != 2 or q.shape[0] != q.shape[1] or not np.all(np.isfinite(q)):
                raise ValueError(f"innovation_covariance must be a finite square matrix, got shape {q.shape}")
            self.innovation_covariance = 0.5 * (q + q.T)
        self._modes: tuple[np.ndarray, np.ndarray] | None = None

    def modes(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Eigenvalues (clipped at 0) and eigenvectors of ``Q``, computed once (None without drift)."""
        if self.innovation_covariance is None:
            return None
        if self._modes is None:
            q, v = np.linalg.eigh(self.innovation_covariance)
            self._modes = (np.maximum(q, 0.0), v)
        return self._modes


def _reachable_basis(g: np.ndarray) -> np.ndarray:
    """Orthonormal basis of the mean-free profiles the actuators reach, ``range(J G)`` (M, r)."""
    jg = g - g.mean(axis=0, keepdims=True)
    u, sv, _ = np.linalg.svd(jg, full_matrices=False)
    keep = sv > (sv[0] * 1e-9 if sv.size and sv[0] > 0 else np.inf)
    return u[:, keep]


def unpredictable_variance(G: Any, temporal: TemporalLimit, scans: Any) -> np.ndarray:
    """The reachable part of the best causal controller's prediction error, per record (mean per bin).

    With the disturbance model of :class:`TemporalLimit`, the minimum of
    ``E ||J (d_k + G u_k)||^2`` over controllers whose ``u_k`` depends on
    the observations up to record ``k - lead`` is, without actuator limits,
    the static residual ``||(I - P) d_k||^2`` plus ``tr(P Sigma_k)``: ``P``
    the orthogonal projector onto the mean-free reachable profiles
    ``range(J G)``, ``Sigma_k`` the covariance of the error of the best
    (Kalman) prediction of ``d_k`` from those observations (a minimum-variance
    bound in the sense of Harris's performance index, for a whole profile).
    ``Q = (1 - phi^2) Sigma_w`` and the white noise share eigenvectors, so the
    Kalman filter splits into one two-state filter (``z = s + w`` and ``w``)
    per eigenvector ``v_i`` of ``Q``; the diffuse prior of ``s`` is exact
    (the first observation leaves ``Var z = noise^2``, ``Cov(z, w) = 0``).
    This function returns ``tr(P Sigma_k) / M = sum_i ||P v_i||^2 e_i(k) / M``.

    Closed forms it reduces to: no drift, ``n`` observations: ``e = noise^2 /
    n`` (averaging); no noise, a long record: ``e = q (1 - phi^(2 lead)) /
    (1 - phi^2)`` (the unpredictable innovations over the lead); ``phi = 1``,
    a long record, lead 1: ``e = (q + sqrt(q^2 + 4 q noise^2)) / 2`` (the
    local-level model).

    Parameters
    ----------
    G : array_like (M, N)
        The true process's gains times interaction matrix, every beam side by side.
    temporal : TemporalLimit
        The disturbance's time statistics and the loop's delay.
    scans : array_like of int (K,)
        Record indices, each ``>= first_scan + lead``.

    Returns
    -------
    numpy.ndarray (K,)
        Variance per bin of the unpredictable reachable part at each record.
    """
    from ..control.cd.disturbance_model import kalman_predict_cov, kalman_update_cov

    g = np.asarray(G, dtype=float)
    if g.ndim != 2 or not np.all(np.isfinite(g)):
        raise ValueError(f"G must be a finite 2-D matrix, got shape {g.shape}")
    m = g.shape[0]
    ks = np.atleast_1d(np.asarray(scans))
    if ks.size == 0:
        return np.zeros(0)
    if ks.dtype.kind not in "iu":
        raise ValueError("scans must be integer record indices")
    first, lead = int(temporal.first_scan), int(temporal.lead)
    if ks.min() < first + lead:
        raise ValueError(f"every record must come at least lead={lead} scans after the first observation "
                         f"(record {first}); got record {int(ks.min())}")
    basis = _reachable_basis(g)
    r = temporal.noise_std ** 2
    phi = float(temporal.phi)
    if temporal.innovation_covariance is None:
        q_i = np.zeros(1)
        rho = np.array([float(basis.shape[1])])  # every reachable direction, averaging only
    else:
        qm = np.asarray(temporal.innovation_covariance, dtype=float)
        if qm.shape != (m, m):
            raise ValueError(f"innovation_covariance is {qm.shape}, G has {m} rows")
        q_i, vec = temporal.modes()
        rho = np.sum((basis.T @ vec) ** 2, axis=0)  # ||P v_i||^2
    c_i = q_i / (1.0 - phi * phi) if phi < 1.0 else np.zeros_like(q_i)  # stationary; unused for phi = 1
    n_last = int(ks.max()) - lead
    # filtered covariance of (z, w) after each observation j = first .. n_last (diffuse s: exact start), the
    # covariance recursion of the CD-MPC's estimator (papercd.control.cd.disturbance_model)
    p = (np.full_like(q_i, r), np.zeros_like(q_i), c_i.copy())
    filt = {first: p}
    for j in range(first + 1, n_last + 1):
        p, _, _ = kalman_update_cov(kalman_predict_cov(p, q_i, phi), r)
        filt[j] = p
    out = np.empty(ks.size)
    for idx, k in enumerate(ks):
        pk = filt[int(k) - lead]
        for _ in range(lead):  # predict lead scans ahead, no observation
            pk = kalman_predict_cov(pk, q_i, phi)
        zz = pk[0]
        out[idx] = float(np.sum(rho * zz)) / m
    return out


def ideal_causal(disturbance: Any, observations: Any, G: Any, temporal: TemporalLimit, window_start: int) -> float:
    """The 2-sigma the ideal causal controller reaches on a record: a reference for what a loop can do with its data.

    The controller of :func:`unpredictable_variance`'s bound, run on a record:
    the Kalman filter of the disturbance model
    (:class:`~papercd.control.cd.disturbance_model.ModalKalman`, the
    statistics of ``temporal``) takes in each observation; at record ``k`` the
    actuators remove the reachable part of its prediction made ``lead``
    scans before, exactly and without limits (by superposition, the closed
    loop of that controller on the linear process). With observations that are
    the true profiles plus white noise it reaches the bound (in expectation);
    with what a gauge and separation gave (each bin sampled at its own time,
    MD variation left in the CD profile), it shows what that information
    allows. Not a bound: it knows the disturbance's statistics but not, for
    example, the MD variation's.

    Parameters
    ----------
    disturbance : array_like (K, M)
        The true profiles with the actuators at 0, records ``0 .. K-1``.
    observations : array_like (K, M)
        What the controller observes at each record.
    G : array_like (M, N)
        The true process's gains times interaction matrix.
    temporal : TemporalLimit
        The disturbance's statistics and the loop's lead (``first_scan`` is taken as 0).
    window_start : int
        First record of the pooled window (``>= lead``).

    Returns
    -------
    float
        Pooled CD 2-sigma over the window.
    """
    from ..control.cd.disturbance_model import ModalKalman

    d = np.atleast_2d(np.asarray(disturbance, dtype=float))
    y = np.atleast_2d(np.asarray(observations, dtype=float))
    if y.shape != d.shape:
        raise ValueError(f"observations have shape {y.shape}, the disturbance {d.shape}")
    k_all, m = d.shape
    lead = int(temporal.lead)
    if not lead <= window_start < k_all:
        raise ValueError(f"window_start must be in [{lead}, {k_all - 1}], got {window_start!r}")
    basis = _reachable_basis(np.asarray(G, dtype=float))
    kf = ModalKalman(temporal.innovation_covariance, temporal.phi, temporal.noise_std, m, modes=temporal.modes())
    pred = np.empty_like(d)  # made after observation j, for record j + lead
    for j in range(k_all - lead):
        kf.update(y[j])
        pred[j] = kf.predict([lead])[0]
    e = d[window_start:] - (pred[window_start - lead:k_all - lead] @ basis) @ basis.T
    return 2.0 * math.sqrt(float(np.mean(np.var(e, axis=1))))


@dataclass
class BestAchievable:
    """The best CD 2-sigma the actuators can reach on a disturbance, per scan and pooled.

    Attributes
    ----------
    two_sigma : float
        The physical limit of a causal controller, pooled: ``2 sqrt(mean (static
        residual variance + unpredictable variance))`` (true profile). Without
        a :class:`TemporalLimit` it equals ``two_sigma_static``.
    two_sigma_static : float
        The static limit, pooled: ``2 sqrt(mean residual variance)`` of the
        best feasible profile for each scan's disturbance known exactly (an
        oracle; the strict bound of each realisation).
    two_sigma_unpredictable : float
        ``2 sqrt(mean unpredictable variance)`` (:func:`unpredictable_variance`; 0 without a temporal limit).
    two_sigma_measured : float
        ``two_sigma`` with the measurement error added in quadrature:
        ``2 sqrt(var + noise_std^2)``.
    per_profile : numpy.ndarray (K,)
        2-sigma of each profile's static residual.
    per_profile_causal : numpy.ndarray (K,)
        2-sigma of each profile's static residual plus its unpredictable part.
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
    two_sigma_static: float = float("nan")
    two_sigma_unpredictable: float = 0.0
    per_profile_causal: np.ndarray | None = None


def best_achievable(disturbance: Any, G: Any, gains: Any = 1.0, limits: Any = None, *,
                    beam_sizes: Sequence[int] | None = None, noise_std: float = 0.0,
                    temporal: TemporalLimit | None = None, scans: Any = None,
                    eps: float = 1e-9) -> BestAchievable:
    """The part of a disturbance no feasible actuator profile can remove (projection on the reachable set).

    For each profile ``d`` the QP ``min ||G K u + d - mu 1||^2`` over the
    actuator limits that hold in steady state (range, first and second
    differences, the average; a move limit does not limit a steady state) is
    solved with OSQP (:class:`~papercd.control.cd.SteadyStateProblem` without
    penalties, warm-started from one profile to the next). ``mu`` is free:
    the mean is not CD's. Whatever a controller does, its profile's CD
    variance is at least the residual's (on the same process and limits):
    the static limit. With ``temporal``, the variance a causal controller
    cannot remove either (:func:`unpredictable_variance`) is added to each
    profile's: the drift over the loop's delay, the noise it must average.
    That sum is exact in expectation for the unconstrained linear loop; where
    limits bind it adds the two parts as if they were orthogonal. The
    measured profile adds ``noise_std`` on top.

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
        Measurement error per bin (for ``two_sigma_measured``).
    temporal : TemporalLimit, optional
        The disturbance's time statistics and the loop's delay.
    scans : array_like of int (K,), optional
        Record index of each profile (needed with ``temporal``).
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
    gk = g * k[None, :]
    prob = SteadyStateProblem(gk, slices, limits, eps=eps)
    res, us, sig = np.empty_like(d), np.empty((d.shape[0], n)), np.empty(d.shape[0])
    for i, row in enumerate(d):
        ss = prob.solve(row)
        res[i], us[i], sig[i] = ss.profile, ss.u, ss.two_sigma
    var = float(np.mean(np.var(res, axis=1)))
    unpred_k = np.zeros(d.shape[0])
    if temporal is not None:
        if scans is None or np.size(scans) != d.shape[0]:
            raise ValueError(f"scans must give the record index of each of the {d.shape[0]} profiles "
                             "when a temporal limit is given")
        unpred_k = unpredictable_variance(gk, temporal, scans)
    unpred = float(np.mean(unpred_k))
    total = var + unpred
    return BestAchievable(two_sigma=2.0 * math.sqrt(total), two_sigma_measured=2.0 * math.sqrt(total + noise_std ** 2),
                          per_profile=sig, residual=res, u=us, two_sigma_static=2.0 * math.sqrt(var),
                          two_sigma_unpredictable=2.0 * math.sqrt(unpred),
                          per_profile_causal=np.sqrt(sig ** 2 + 4.0 * unpred_k))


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
