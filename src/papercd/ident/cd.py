"""CD identification: a bump test on the actuator beam to the spatial response, the mapping and the dynamics.

The scanned profiles of a bump test (scans x bins, as the scanning gauge
gives them: each bin measured at its own time within the scan, MD variation,
a static CD profile and gauge noise) and the actuator commands in force
during each scan are explained by the separable CD model
(``shared dynamics x spatial response``)::

    y_k(j) = d_j + m_k + s_k o_j
             + K sum_i phi(x_j - c_i; w, a, div) sum_c du_ic r(t_kj - t_c - L; T) + e_kj

* ``phi`` is Gorinevsky's even response shape normalised to a unit peak
  (:func:`papercd.plant.cd.gorinevsky_response`, as
  :class:`papercd.plant.SpatialResponse` uses it), ``K`` the zone's peak gain,
  width ``w`` (bins), attenuation ``a`` and divergence ``div``;
* ``c_i`` the centre (bins) of each bumped zone: its alignment;
* ``r`` the FOPDT unit step response with time constant ``T`` and dead time
  ``L``, evaluated at each bin's own sample time ``t_kj = k S + o_j``
  (forward scans, or alternating for a bidirectional gauge): the dynamics
  *as seen through the scan*; ``du_ic`` the command changes of zone ``i``
  at the scan boundaries ``t_c``;
* ``d_j`` the static CD profile, ``m_k + s_k o_j`` the MD level of each scan
  with its change during the scan (the tilt MD variation leaves), all
  projected out exactly (they enter linearly, as does ``K``).

The nonlinear parameters ``(T, L, w, a, div, c_1..c_P)`` are fitted by
``scipy.optimize.least_squares`` on the projected residual (variable
projection), after initial estimates from the settled bump profile. The
covariance of the projected problem gives 95 % intervals. The mapping of every
zone then comes from the bumped zones' centres: a weighted least-squares fit
of ``c(xi) = a0 + a1 xi + a3 xi^3`` over the beam coordinate
``xi = 2 (i + 1/2)/N - 1`` (offset, mean shrinkage and the symmetric edge
profile of :meth:`papercd.plant.ZoneMap.from_geometry`; a straight line with
fewer than four bumped zones), which gives the zone boundaries of every zone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np

from ..plant.cd import SpatialResponse, ZoneMap, gorinevsky_response, interaction_matrix
from ._record import IdentificationError

__all__ = ["identify_cd", "CDIdentResult", "BumpTest"]

CONFIDENCE = 0.95


@lru_cache(maxsize=4096)
def _peak(attenuation: float, divergence: float) -> float:
    return SpatialResponse(1.0, attenuation, divergence).peak()


def _shape(x: np.ndarray, centre: float, width: float, attenuation: float, divergence: float) -> np.ndarray:
    """Unit-peak Gorinevsky shape at bins ``x`` (width in bins)."""
    return gorinevsky_response(x, centre, 1.0 / _peak(float(attenuation), float(divergence)), width, attenuation,
                               divergence)


class BumpTest:
    """An open-loop bump schedule that :func:`papercd.sim.simulate_cd` runs like a controller.

    Zones ``zones`` move by ``amplitude`` (one value or one per zone) for the
    scans from ``start_scan`` on (until ``end_scan``, if given); the other
    zones hold. Run it with ``control_start=0``.

    Parameters
    ----------
    n_zones : int
        Actuator zones of the beam.
    zones : sequence of int
        Bumped zones.
    amplitude : float or sequence of float
        Move of each bumped zone (actuator units).
    start_scan : int
        First scan during which the bump is in force.
    scan_time : float
        Scan time (the schedule's ``ts``).
    end_scan : int, optional
        First scan after the bump (the zones return).
    """

    def __init__(self, n_zones: int, zones: Any, amplitude: Any, start_scan: int, scan_time: float,
                 end_scan: int | None = None) -> None:
        self.n_zones = int(n_zones)
        self.zones = np.asarray(zones, dtype=int)
        if self.zones.ndim != 1 or self.zones.size == 0 or self.zones.min() < 0 or self.zones.max() >= self.n_zones:
            raise ValueError(f"zones must be a non-empty list of zone indices in [0, {self.n_zones - 1}]")
        self.amplitude = np.broadcast_to(np.asarray(amplitude, dtype=float), self.zones.shape).copy()
        if int(start_scan) < 1:
            raise ValueError(f"start_scan must be >= 1 (scans before the bump give the reference), got {start_scan}")
        self.start_scan, self.end_scan = int(start_scan), None if end_scan is None else int(end_scan)
        self.ts = float(scan_time)
        self.reset()

    def reset(self, u0: Any = 0.0) -> None:
        """Start again from the actuator profile ``u0``."""
        self.base = np.broadcast_to(np.asarray(u0, dtype=float), (self.n_zones,)).copy()
        self.k = 0

    def profile(self, scan: int) -> np.ndarray:
        """The actuator profile in force during ``scan``."""
        u = self.base.copy()
        if scan >= self.start_scan and (self.end_scan is None or scan < self.end_scan):
            u[self.zones] += self.amplitude
        return u

    def step(self, cd_profile: Any) -> np.ndarray:
        """Called at the end of each scan: the profile for the next scan (the measurement is ignored)."""
        self.k += 1
        return self.profile(self.k)

    def describe(self) -> dict[str, Any]:
        """What the schedule does."""
        return {"kind": "bump test", "zones": self.zones.tolist(), "amplitude": self.amplitude.tolist(),
                "start_scan": self.start_scan, "end_scan": self.end_scan}


@dataclass
class _Test:
    scans: np.ndarray  # (K, M)
    times: np.ndarray  # (K, M) sample time of each bin
    changes: dict[int, tuple[np.ndarray, np.ndarray]]  # zone -> (change times, sizes)
    first_change: float
    span: float


def _prepare_test(scans: Any, u: Any, scan_time: float, bidirectional: bool, n_zones: int | None) -> _Test:
    y = np.asarray(scans, dtype=float)
    uu = np.asarray(u, dtype=float)
    if y.ndim != 2 or uu.ndim != 2:
        raise IdentificationError(f"scans (scans x bins) and u (scans x zones) must be 2-D, got {y.shape} and {uu.shape}")
    if y.shape[0] != uu.shape[0]:
        raise IdentificationError(f"scans has {y.shape[0]} scans but u has {uu.shape[0]} rows (one per scan)")
    if n_zones is not None and uu.shape[1] != n_zones:
        raise IdentificationError(f"u has {uu.shape[1]} zones, the first test {n_zones}")
    bad = ~np.isfinite(y)
    if bad.any():
        k, j = map(int, np.argwhere(bad)[0])
        raise IdentificationError(f"scans must be finite: scan {k}, bin {j} is not ({int(bad.sum())} values)")
    if not np.all(np.isfinite(uu)):
        raise IdentificationError("u must be finite (the command in force during every scan)")
    k_scans, m = y.shape
    if k_scans < 4:
        raise IdentificationError(f"a bump test needs at least 4 scans, got {k_scans}")
    off = np.arange(m) / m * scan_time
    times = np.empty((k_scans, m))
    for k in range(k_scans):
        times[k] = k * scan_time + (off[::-1] if bidirectional and k % 2 else off)
    du = np.diff(uu, axis=0)
    moved = np.flatnonzero(np.any(np.abs(du) > 1e-12 * max(1.0, float(np.abs(uu).max())), axis=0))
    if moved.size == 0:
        raise IdentificationError("no excitation: no actuator command changes during the test")
    changes = {}
    first = math.inf
    for i in moved:
        rows = np.flatnonzero(du[:, i] != 0)
        t_c = (rows + 1) * scan_time  # the command of row k is held over scan k, [k S, (k + 1) S)
        changes[int(i)] = (t_c, du[rows, i])
        first = min(first, float(t_c[0]))
    return _Test(scans=y, times=times, changes=changes, first_change=first, span=k_scans * scan_time - first)


def _project(x: np.ndarray, trend: bool) -> np.ndarray:
    """Remove per-bin constants and per-scan levels (and tilts): the exact orthogonal projection.

    The per-scan space (``1`` and the bin index across the scan, the same span
    for forward and reverse scans) and the per-bin space commute on a full
    grid, so the projection is ``X - P_row X - P_col X + P_row P_col X``.
    """
    m = x.shape[1]
    j = np.arange(m) - 0.5 * (m - 1)
    jj = float(j @ j)

    def row(z: np.ndarray) -> np.ndarray:
        out = np.broadcast_to(z.mean(axis=1, keepdims=True), z.shape).copy()
        if trend and m > 1:
            out += np.outer(z @ j / jj, j)
        return out

    pr = row(x)
    col = x.mean(axis=0, keepdims=True)
    return x - pr - col + row(np.broadcast_to(col, x.shape))


@dataclass
class CDIdentResult:
    """Identified CD model: spatial response, mapping and shared dynamics, with 95 % intervals.

    Attributes
    ----------
    params : dict
        ``gain`` (peak gain ``K``), ``time_constant``, ``delay``,
        ``width_bins``, ``attenuation``, ``divergence``; and
        ``width`` (actuator spacings of the identified map) and
        ``gorinevsky_gain`` (``K / peak``: the ``g`` of Gorinevsky's formula).
    ci, stderr : dict
        95 % intervals and standard errors of the same names.
    zones : numpy.ndarray
        Bumped zones.
    centres, centres_ci : numpy.ndarray
        Fitted centre (bins) of each bumped zone and its interval ``(P, 2)``.
    nominal_centres : numpy.ndarray or None
        Their centres on the nominal map (when one was given); ``alignment`` is the difference.
    mapping : dict
        Coefficients ``a0, a1, a3`` (bins) with intervals, ``boundaries`` of every zone,
        ``mean_spacing`` (bins), and when the geometry is known ``shift_mm``,
        ``mean_shrinkage``, ``edge_shrinkage_ratio``.
    noise_std, fit_percent : float
        Residual std and fit % over the bins the bumps reach (after the MD and static profile are removed).
    """

    params: dict[str, float]
    ci: dict[str, tuple[float, float]]
    stderr: dict[str, float]
    zones: np.ndarray
    centres: np.ndarray
    centres_se: np.ndarray
    centres_ci: np.ndarray
    nominal_centres: np.ndarray | None
    mapping: dict[str, Any]
    n_zones: int
    n_bins: int
    bin_width_mm: float
    scan_time: float
    noise_std: float
    fit_percent: float
    n_obs: int
    covariance: np.ndarray
    param_names: list[str]
    data: list[Any] = field(default_factory=list, repr=False)
    model: list[Any] = field(default_factory=list, repr=False)

    @property
    def alignment(self) -> np.ndarray | None:
        """Fitted minus nominal centre of each bumped zone (bins), or None without a nominal map."""
        return None if self.nominal_centres is None else self.centres - self.nominal_centres

    def zone_map(self) -> ZoneMap:
        """The identified map of every zone (its boundaries in bins)."""
        return ZoneMap(boundaries=np.asarray(self.mapping["boundaries"]), n_bins=self.n_bins,
                       bin_width_mm=self.bin_width_mm)

    def spatial_response(self) -> SpatialResponse:
        """The identified unit-peak response shape (width in spacings of :meth:`zone_map`)."""
        return SpatialResponse(self.params["width"], self.params["attenuation"], self.params["divergence"])

    def dynamics(self):
        """The identified shared FOPDT (gain at the response peak)."""
        from ..plant.fopdt import FOPDT

        return FOPDT(self.params["gain"], self.params["time_constant"], self.params["delay"])

    def interaction_matrix(self, padding: str = "none") -> np.ndarray:
        """The controller's interaction matrix (bins x zones) from the identified map and response."""
        return interaction_matrix(self.zone_map(), self.spatial_response(), padding=padding)

    def model_table(self) -> dict[str, Any]:
        """The ``[model]`` table a CD configuration takes as the controller's model (plain values)."""
        p = self.params
        return {"gain": p["gain"], "time_constant": p["time_constant"], "delay": p["delay"], "width": p["width"],
                "attenuation": p["attenuation"], "divergence": p["divergence"],
                "boundaries": [float(b) for b in self.mapping["boundaries"]]}

    def to_dict(self) -> dict[str, Any]:
        """The model table and the identification's details, as plain values."""
        m = {k: (v if not isinstance(v, np.ndarray) else v.tolist()) for k, v in self.mapping.items()
             if k != "boundaries"}
        ident: dict[str, Any] = {
            "confidence": CONFIDENCE, "noise_std": float(self.noise_std), "fit_percent": float(self.fit_percent),
            "n_obs": int(self.n_obs), "n_zones": self.n_zones, "n_bins": self.n_bins, "scan_time": self.scan_time,
            "params": {k: float(v) for k, v in self.params.items()},
            "stderr": {k: float(v) for k, v in self.stderr.items()},
            "ci95": {k: [float(a), float(b)] for k, (a, b) in self.ci.items()},
            "mapping": m,
            "bumps": {"zones": self.zones.tolist(), "centres": self.centres.tolist(),
                      "centres_ci95": self.centres_ci.tolist()},
        }
        if self.nominal_centres is not None:
            ident["bumps"]["nominal_centres"] = self.nominal_centres.tolist()
            ident["bumps"]["alignment"] = self.alignment.tolist()
        return {"model": self.model_table(), "identification": ident}

    def summary(self) -> str:
        """A few lines for a terminal or a report."""
        lines = [f"CD model from {self.zones.size} bumped zones ({self.n_zones} zones, {self.n_bins} bins): "
                 f"noise std {self.noise_std:.4g}, fit {self.fit_percent:.1f} % over the bumps"]
        for k in ("gain", "time_constant", "delay", "width", "attenuation", "divergence", "gorinevsky_gain"):
            lo, hi = self.ci[k]
            lines.append(f"  {k:<16} {self.params[k]: .5g}   95 % [{lo:.5g}, {hi:.5g}]")
        mp = self.mapping
        lines.append(f"  mapping: centre(xi) = {mp['a0']:.4g} + {mp['a1']:.4g} xi + {mp['a3']:.4g} xi^3 bins; "
                     f"mean spacing {mp['mean_spacing']:.4g} bins")
        if "mean_shrinkage" in mp:
            lines.append(f"  shrinkage {100 * mp['mean_shrinkage']:.2f} % (edge/centre {mp['edge_shrinkage_ratio']:.3g}),"
                         f" shift {mp['shift_mm']:.3g} mm")
        if self.alignment is not None:
            worst = int(np.argmax(np.abs(self.alignment)))
            lines.append(f"  alignment: largest {self.alignment[worst]:+.3g} bins at zone {int(self.zones[worst])}")
        return "\n".join(lines)

    def plot_bumps(self, fig: Any = None):
        """Each bump's settled response: measured and fitted (see :mod:`papercd.ident.plots`)."""
        from .plots import plot_cd_bumps

        return plot_cd_bumps(self, fig=fig)

    def plot_mapping(self, fig: Any = None):
        """Bumped zones' centres with intervals and the fitted mapping across the sheet."""
        from .plots import plot_cd_mapping

        return plot_cd_mapping(self, fig=fig)


class _CDProblem:
    """The variable-projection problem over all tests (bumped bins gathered into one array per test)."""

    def __init__(self, tests: list[_Test], zones: np.ndarray, windows: list[np.ndarray], trend: bool) -> None:
        self.tests, self.zones, self.windows, self.trend = tests, zones, windows, trend
        self.yp = [_project(t.scans, trend) for t in tests]
        self.m = tests[0].scans.shape[1]
        self.x = np.arange(self.m) + 0.5
        self.cols = np.concatenate(windows)
        self.owner = np.concatenate([np.full(w.size, p) for p, w in enumerate(windows)])
        # windows of neighbouring bumps may overlap: passes of bumps whose windows do not (fancy-index
        # assignment instead of the much slower np.add.at)
        self.passes: list[np.ndarray] = []
        left = list(range(len(windows)))
        while left:
            used: set[int] = set()
            take = []
            for p in left:
                cols = set(windows[p].tolist())
                if not cols & used:
                    take.append(p)
                    used |= cols
            self.passes.append(np.flatnonzero(np.isin(self.owner, take)))
            left = [p for p in left if p not in take]
        self.plan = []
        for test in tests:
            # every distinct change time, with the size of each bumped zone's change at it
            times = sorted({float(tc) for z in zones if int(z) in test.changes for tc in test.changes[int(z)][0]})
            sizes = np.zeros((len(times), zones.size))
            for p, z in enumerate(zones):
                for tc, du in zip(*test.changes.get(int(z), ((), ()))):
                    sizes[times.index(float(tc)), p] += du
            self.plan.append((np.array(times), sizes, test.times[:, self.cols]))

    @staticmethod
    def split(theta: np.ndarray) -> tuple[float, float, float, float, float, np.ndarray]:
        return (float(np.exp(theta[0])), float(theta[1]), float(np.exp(theta[2])), float(np.exp(theta[3])),
                float(theta[4]), theta[5:])

    def unit(self, theta: np.ndarray) -> list[np.ndarray]:
        """Unit-gain model profiles of every test (before the projection)."""
        tau, delay, w, a, div, c = self.split(theta)
        phi = _shape(self.x[self.cols], c[self.owner], w, a, div)
        out = []
        for test, (times, sizes, tt) in zip(self.tests, self.plan):
            g = np.zeros(tt.shape)
            for t_c, size in zip(times, sizes):
                g += size[self.owner] * -np.expm1(-np.maximum(tt - t_c - delay, 0.0) / tau)
            f = np.zeros_like(test.scans)
            v = g * phi
            for sel in self.passes:
                f[:, self.cols[sel]] += v[:, sel]
            out.append(f)
        return out

    def gain_and_residual(self, theta: np.ndarray) -> tuple[float, np.ndarray, list[np.ndarray]]:
        fp = [_project(f, self.trend) for f in self.unit(theta)]
        num = sum(float(np.sum(a * b)) for a, b in zip(fp, self.yp))
        den = sum(float(np.sum(a * a)) for a in fp)
        k = num / den if den > 0 else 0.0
        r = np.concatenate([(y - k * f).ravel() for y, f in zip(self.yp, fp)])
        return k, r, fp

    def residual(self, theta: np.ndarray) -> np.ndarray:
        return self.gain_and_residual(theta)[1]


def _settled_profile(test: _Test, trend: bool) -> np.ndarray:
    """The settled bump profile of a test: the mean of its last half after the first bump minus before it."""
    k_scans = test.scans.shape[0]
    yp = _project(test.scans, trend)
    k0 = int(round(test.first_change / (test.times[1, 0] - test.times[0, 0])))
    late = max(k0 + (k_scans - k0) // 2, k0 + 1)
    return yp[late:].mean(axis=0) - yp[:k0].mean(axis=0)


def _initial(tests: list[_Test], zones: np.ndarray, guess: np.ndarray, spacing: float,
             trend: bool) -> tuple[float, float, float, float, np.ndarray]:
    """Spatial estimate from the settled bump profiles: ``(K, w, a, div, centres)``.

    Each zone's centre starts at the peak (of its bump's sign) of the profile
    of the test that bumped it, near its nominal place; the shape is then
    fitted to the first test's profile.
    """
    from scipy.optimize import least_squares

    m = tests[0].scans.shape[1]
    x = np.arange(m) + 0.5
    profiles = [_settled_profile(t, trend) for t in tests]
    owner = np.array([next(i for i, t in enumerate(tests) if int(z) in t.changes) for z in zones])
    sizes = np.array([tests[o].changes[int(z)][1][0] for o, z in zip(owner, zones)])
    centres = guess.astype(float).copy()
    for p in range(zones.size):
        lo, hi = int(max(0, guess[p] - 1.5 * spacing)), int(min(m, guess[p] + 1.5 * spacing + 1))
        if hi - lo >= 1:
            seg = np.sign(sizes[p]) * profiles[owner[p]][lo:hi]
            centres[p] = lo + 0.5 + float(np.argmax(seg))
    xc = x - x.mean()

    def row(z: np.ndarray) -> np.ndarray:  # one profile's level (and tilt) removed, as from each scan
        return z - z.mean() - ((z @ xc) / (xc @ xc) * xc if trend else 0.0)

    first = owner == 0
    prof = profiles[0]

    def model(th: np.ndarray) -> np.ndarray:
        w, a, div, c = math.exp(th[0]), math.exp(th[1]), th[2], th[3:]
        f = np.zeros(m)
        for p, q in enumerate(np.flatnonzero(first)):
            f += sizes[q] * _shape(x, c[p], w, a, div)
        return row(f)

    def res(th: np.ndarray) -> np.ndarray:
        f = model(th)
        den = float(f @ f)
        return prof - (float(f @ prof) / den if den > 0 else 0.0) * f

    c1 = centres[first]
    th0 = np.concatenate([[math.log(2.2 * spacing), math.log(7.0), 0.15], c1])
    lo = np.concatenate([[math.log(0.3 * spacing), math.log(0.5), 0.0], c1 - spacing])
    hi = np.concatenate([[math.log(8.0 * spacing), math.log(60.0), 0.45], c1 + spacing])
    fit = least_squares(res, np.clip(th0, lo, hi), bounds=(lo, hi), x_scale="jac")
    w, a, div = math.exp(fit.x[0]), math.exp(fit.x[1]), float(fit.x[2])
    centres[first] = fit.x[3:]
    f = model(fit.x)
    return float(f @ prof) / float(f @ f), w, a, div, centres


def identify_cd(scans: Any, u: Any, *, scan_time: float = 20.0, bidirectional: bool = False,
                nominal_map: ZoneMap | None = None, zone_width_mm: float | None = None,
                bin_width_mm: float | None = None, md_trend: bool = True) -> CDIdentResult:
    """Identify the CD process from one or two bump tests.

    Parameters
    ----------
    scans : array_like (K, M) or list of them
        Scanned profiles as the gauge measured them (raw: MD, static profile and noise included).
    u : array_like (K, N) or list of them
        Actuator profile in force during each scan (commands change at scan boundaries).
    scan_time : float
        Scan time ``S`` (bin ``j`` of scan ``k`` is measured at ``k S + j S / M``).
    bidirectional : bool
        Alternate scan direction (odd scans run from bin ``M - 1`` to 0).
    nominal_map : ZoneMap, optional
        The map the controller uses now: the initial centres and the reference of the
        alignment (default: zones spread uniformly over the bins).
    zone_width_mm, bin_width_mm : float, optional
        Actuator spacing at the headbox and bin width: with both, the mapping is also
        reported as shift (mm), mean shrinkage and edge/centre shrinkage ratio.
        ``bin_width_mm`` defaults to the nominal map's (or 1 mm).
    md_trend : bool
        Remove a per-scan MD tilt as well as the per-scan mean.

    Returns
    -------
    CDIdentResult

    Raises
    ------
    IdentificationError
        Mismatched shapes, non-finite data, no bump, no reference scans, fewer than two bumped zones.
    """
    from scipy.optimize import least_squares
    from scipy.stats import t as t_dist

    from .._validation import check_scalar_positive

    s = check_scalar_positive("scan_time", scan_time)
    scan_list = scans if isinstance(scans, (list, tuple)) else [scans]
    u_list = u if isinstance(u, (list, tuple)) else [u]
    if len(scan_list) != len(u_list):
        raise IdentificationError(f"{len(scan_list)} scan records but {len(u_list)} actuator records")
    tests: list[_Test] = []
    for sc, uu in zip(scan_list, u_list):
        tests.append(_prepare_test(sc, uu, s, bidirectional, np.asarray(u_list[0]).shape[1] if tests else None))
        if tests[-1].scans.shape[1] != tests[0].scans.shape[1]:
            raise IdentificationError("every test must have the same number of bins")
    k0, m = tests[0].scans.shape
    n = int(np.asarray(u_list[0]).shape[1])
    if nominal_map is not None and (nominal_map.n_zones != n or nominal_map.n_bins != m):
        raise IdentificationError(f"nominal_map has {nominal_map.n_zones} zones and {nominal_map.n_bins} bins, the "
                                  f"data {n} zones and {m} bins")
    bw = float(bin_width_mm) if bin_width_mm is not None else (nominal_map.bin_width_mm if nominal_map else 1.0)
    zones = np.array(sorted({z for t in tests for z in t.changes}))
    if zones.size < 2:
        raise IdentificationError(f"only {zones.size} zone was bumped: the mapping needs at least two well-separated "
                                  "bumped zones")
    nominal = nominal_map.centres[zones] if nominal_map is not None else (zones + 0.5) * m / n
    spacing = float(np.mean(nominal_map.widths)) if nominal_map is not None else m / n
    k_init, w0, a0, d0, c0 = _initial(tests, zones, nominal, spacing, md_trend)
    # fixed windows (bins) around each bumped zone, wide enough for any shape near the initial one
    support = SpatialResponse(1.0, max(a0, 1.0), min(d0, 0.45)).support(1.0, tol=1e-9)
    windows = [np.flatnonzero(np.abs(np.arange(m) + 0.5 - c) < 1.25 * support * w0 + 2) for c in c0]
    prob = _CDProblem(tests, zones, windows, md_trend)
    # dynamics: a scan over the delay and the time constant with the spatial estimate fixed
    span = min(t.span for t in tests)
    best = (math.inf, None)
    for tau in s * np.array([0.03, 0.1, 0.3, 1.0, 3.0]):
        for delay in np.linspace(0.0, 0.6 * span, 25):
            th = np.concatenate([[math.log(tau), delay, math.log(w0), math.log(a0), d0], c0])
            r = prob.residual(th)
            v = float(r @ r)
            if v < best[0]:
                best = (v, th)
    th0 = best[1]
    lo = np.concatenate([[math.log(1e-3 * s), 0.0, math.log(0.3 * spacing), math.log(0.5), 0.0], c0 - spacing])
    hi = np.concatenate([[math.log(50.0 * span), 0.9 * span, math.log(8.0 * spacing), math.log(60.0), 0.45],
                         c0 + spacing])
    fit = least_squares(prob.residual, np.clip(th0, lo, hi), bounds=(lo, hi), x_scale="jac", xtol=1e-10,
                        ftol=1e-10)
    theta = fit.x
    gain, resid, fp = prob.gain_and_residual(theta)
    # covariance of (K, T, L, w, a, div, c) from the projected Jacobian (natural parameters)
    tau, delay, w, a, div, c = prob.split(theta)
    nat = np.concatenate([[tau, delay, w, a, div], c])

    def model(natural: np.ndarray, k: float) -> np.ndarray:
        th = np.concatenate([[math.log(natural[0]), natural[1], math.log(natural[2]), math.log(natural[3]),
                              natural[4]], natural[5:]])
        return np.concatenate([_project(f, md_trend).ravel() for f in prob.unit(th)]) * k

    base = np.concatenate([f.ravel() for f in fp])
    cols = [base]
    for i in range(nat.size):
        step = 1e-6 * max(abs(nat[i]), 1e-2 if i != 1 else s * 1e-2)
        up, dn = nat.copy(), nat.copy()
        up[i] += step
        dn[i] -= step
        if i == 1 and dn[i] < 0:
            dn[i] = nat[i]
            cols.append((model(up, gain) - model(dn, gain)) / step)
        else:
            cols.append((model(up, gain) - model(dn, gain)) / (2 * step))
    jac = np.stack(cols, axis=1)
    n_obs = resid.size
    n_nuis = sum(t.scans.shape[1] + (2 if md_trend else 1) * t.scans.shape[0] - (2 if md_trend else 1)
                 for t in tests)
    dof = max(n_obs - jac.shape[1] - n_nuis, 1)
    rss = float(resid @ resid)
    s2 = rss / dof
    _, sv, vt = np.linalg.svd(jac, full_matrices=False)
    inv = np.where(sv > 1e-12 * sv[0], 1.0 / np.where(sv > 0, sv, 1.0) ** 2, 0.0)
    cov = s2 * (vt.T * inv) @ vt
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    q = float(t_dist.ppf(0.5 + CONFIDENCE / 2, dof))
    names = ["gain", "time_constant", "delay", "width_bins", "attenuation", "divergence"]
    values = np.concatenate([[gain], nat[:5]])
    stderr = dict(zip(names, (float(x) for x in se[:6])))
    params = dict(zip(names, (float(x) for x in values)))
    c_se = se[6:]
    # mapping over the beam coordinate from the bumped zones' centres (weighted least squares)
    xi = 2.0 * (zones + 0.5) / n - 1.0
    cov_c = cov[6:, 6:]
    basis = [np.ones_like(xi), xi] + ([xi ** 3] if zones.size >= 4 else [])
    xmat = np.stack(basis, axis=1)
    wts = 1.0 / np.maximum(c_se, 1e-9) ** 2
    coef = np.linalg.solve(xmat.T @ (wts[:, None] * xmat), xmat.T @ (wts * c))
    lack = c - xmat @ coef
    # the mapping's covariance: the centres' covariance propagated, widened by any lack of fit
    gmat = np.linalg.solve(xmat.T @ (wts[:, None] * xmat), (xmat * wts[:, None]).T)
    cov_map = gmat @ cov_c @ gmat.T
    if zones.size > xmat.shape[1]:
        chi = float(np.sum(wts * lack ** 2)) / (zones.size - xmat.shape[1])
        cov_map = cov_map * max(chi, 1.0)
    a_coef = [float(coef[0]), float(coef[1]), float(coef[2]) if xmat.shape[1] == 3 else 0.0]
    a_se = [float(np.sqrt(cov_map[i, i])) if i < xmat.shape[1] else 0.0 for i in range(3)]
    xi_e = 2.0 * np.arange(n + 1) / n - 1.0
    bounds = a_coef[0] + a_coef[1] * xi_e + a_coef[2] * xi_e ** 3
    if np.any(np.diff(bounds) <= 0):
        raise IdentificationError("the fitted mapping is not increasing across the beam; bump zones spread over the "
                                  "whole beam (and check the zone order)")
    mean_spacing = float((bounds[-1] - bounds[0]) / n)
    params["width"] = params["width_bins"] / mean_spacing
    stderr["width"] = stderr["width_bins"] / mean_spacing
    pk = _peak(params["attenuation"], params["divergence"])
    params["gorinevsky_gain"] = gain / pk
    stderr["gorinevsky_gain"] = stderr["gain"] / pk  # the peak's own uncertainty is second order here
    ci = {k: (params[k] - q * stderr[k], params[k] + q * stderr[k]) for k in params}
    mapping: dict[str, Any] = {"a0": a_coef[0], "a1": a_coef[1], "a3": a_coef[2], "a0_se": a_se[0],
                               "a1_se": a_se[1], "a3_se": a_se[2], "mean_spacing": mean_spacing,
                               "lack_of_fit_bins": float(np.sqrt(np.mean(lack ** 2))), "boundaries": bounds,
                               "model": "cubic" if xmat.shape[1] == 3 else "linear"}
    if zone_width_mm is not None:
        zw = check_scalar_positive("zone_width_mm", zone_width_mm)
        # local zone width at the scanner (mm) over the headbox spacing: 1 - shrinkage
        local = lambda x: (a_coef[1] + 3 * a_coef[2] * x * x) * (2.0 / n) * bw / zw  # noqa: E731
        s_mean = 1.0 - mean_spacing * bw / zw
        s_c, s_e = 1.0 - local(0.0), 1.0 - local(1.0)
        mapping.update(mean_shrinkage=float(s_mean), centre_shrinkage=float(s_c), edge_shrinkage=float(s_e),
                       edge_shrinkage_ratio=float(s_e / s_c) if s_c > 0 else float("nan"),
                       shift_mm=float((a_coef[0] - 0.5 * m) * bw))
    # fit % over the bins the bumps reach, after the projection
    mask = np.zeros(m, dtype=bool)
    for jw in windows:
        mask[jw] = True
    yy = np.concatenate([y[:, mask].ravel() for y in prob.yp])
    ee = np.concatenate([(y - gain * f)[:, mask].ravel() for y, f in zip(prob.yp, fp)])
    fitp = 100.0 * (1.0 - float(np.linalg.norm(ee)) / float(np.linalg.norm(yy - yy.mean())))
    cc = np.stack([c - q * c_se, c + q * c_se], axis=1)
    return CDIdentResult(params=params, ci=ci, stderr=stderr, zones=zones, centres=np.asarray(c, dtype=float),
                         centres_se=c_se, centres_ci=cc,
                         nominal_centres=None if nominal_map is None else nominal_map.centres[zones],
                         mapping=mapping, n_zones=n, n_bins=m, bin_width_mm=bw, scan_time=s,
                         noise_std=math.sqrt(s2), fit_percent=fitp, n_obs=n_obs, covariance=cov,
                         param_names=names + [f"centre_{int(z)}" for z in zones],
                         data=prob.yp, model=[gain * f for f in fp])
