"""The cross-direction (CD) process: actuator beam, spatial response, mapping, edges and disturbances.

A CD loop is an array (docs/cd-process.md): ``N`` actuator zones
across the headbox act on ``M`` measurement bins across the sheet through
the spatial response of each actuator, and the dynamics are separable,
``y(t) = G h(s) u(t) + d(t)``, with one scalar FOPDT ``h(s)`` shared by all
zones (Duncan, Dumont & Gorinevsky, IEEE TCST 8(4), 2000).

Pieces, one topic each:

* :func:`gorinevsky_response` -- the actuator's spatial response shape
  (Gorinevsky's even model, used in industry); :class:`SpatialResponse`
  holds its width, attenuation and divergence and normalises it so that the
  zone's own response *peak* is 1, so the zone output ``h(s) u`` carries the
  paper's gain ``K`` at the zone's centre.
* :class:`ZoneMap` -- the zone-boundary array (where each actuator lands, in
  bins): slope ``1 - shrinkage`` with shrinkage larger at the edges, edge
  offsets, and :meth:`ZoneMap.misaligned` for a true map that differs from
  the controller's (shift, shrinkage error).
* :func:`interaction_matrix` -- ``G`` (bins x actuators), columns ``b_i``,
  with optional edge padding (none, mean, linear, reflection);
  :func:`pad_profile` pads a profile the same ways.
* :class:`CDDisturbance` -- seeded CD profile (smooth random, streaks, edge
  effects, slow drift) and MD variation.
* :class:`CDProcess` -- the whole process configuration: geometry, response,
  shared FOPDT, edge padding, misalignment; builds ``G_true`` and the
  controller's ``G_model``.
* :class:`MultiBeamCDProcess` -- several actuator beams (each a
  :class:`CDProcess` on the same bins, with its own zones, response and
  dynamics) acting on one measured profile, e.g. a dilution beam and a steam
  box; the actuators of all beams are one vector, beam after beam.

Units: positions in mm, bin coordinates in bins (bin ``j`` covers
``[j, j + 1)``, its centre is ``j + 0.5``), basis weight in g/m^2, actuator
commands in the FOPDT's input unit (the paper's "unit of valve opening").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from .._validation import as_param, check_no_kwargs, check_scalar_positive
from .disturbances import as_signal
from .fopdt import FOPDT

__all__ = [
    "gorinevsky_response",
    "SpatialResponse",
    "ZoneMap",
    "interaction_matrix",
    "padding_matrix",
    "pad_profile",
    "CDDisturbance",
    "CDProcess",
    "MultiBeamCDProcess",
    "PADDING_MODES",
    "paper_fopdt",
]

#: Edge padding modes (profile and interaction matrix).
PADDING_MODES = ("none", "mean", "linear", "reflection")

Padding = Literal["none", "mean", "linear", "reflection"]


def paper_fopdt() -> FOPDT:
    """The paper's process ``1.14 / (2.43 s + 1) e^{-8 s}`` (eq. 25), the default zone dynamics."""
    return FOPDT(1.14, 2.43, 8.0)


def _check_int(name: str, value: Any, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not float(value).is_integer():
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
    v = int(value)
    if not lo <= v <= hi:
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
    return v


def _check_float(name: str, value: Any, lo: float | None = None, hi: float | None = None,
                 lo_open: bool = False, hi_open: bool = False) -> float:
    arr = np.asarray(value, dtype=float) if value is not None else None
    if arr is None or arr.ndim != 0:
        raise ValueError(f"{name} must be a finite scalar, got {value!r}")
    return float(as_param(name, float(arr), lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open)[0])


def _check_padding(name: str, mode: str) -> str:
    if mode not in PADDING_MODES:
        raise ValueError(f"{name} must be one of {', '.join(PADDING_MODES)}, got {mode!r}")
    return mode


# --------------------------------------------------------------------------- response shape
def gorinevsky_response(x: Any, centre: Any, gain: float, width: float, attenuation: float,
                        divergence: float) -> np.ndarray:
    """Gorinevsky's even spatial response of one actuator (docs/cd-process.md).

    ``b(x) = g/2 [exp(-a ((x - c - d w)/w)^2) cos(pi (x - c - d w)/w)
    + exp(-a ((x - c + d w)/w)^2) cos(pi (x - c + d w)/w)]``

    Parameters
    ----------
    x : array_like
        Positions (bins), any shape.
    centre : float or array_like
        Response centre(s) ``c`` in the same unit; broadcasts against ``x``.
    gain, width, attenuation, divergence : float
        ``g``, ``w`` (``> 0``), ``a`` (``>= 0``) and ``d`` (``>= 0``).

    Returns
    -------
    numpy.ndarray
        ``b(x)`` broadcast over ``x`` and ``centre``.
    """
    x = np.asarray(x, dtype=float)
    c = np.asarray(centre, dtype=float)
    w, a, d = float(width), float(attenuation), float(divergence)
    z1 = (x - c - d * w) / w
    z2 = (x - c + d * w) / w
    return 0.5 * gain * (np.exp(-a * z1 * z1) * np.cos(np.pi * z1) + np.exp(-a * z2 * z2) * np.cos(np.pi * z2))


@dataclass(frozen=True)
class SpatialResponse:
    """Shape of one actuator's spatial response, normalised to a unit peak.

    Parameters
    ----------
    width : float
        Gorinevsky's width ``w`` in actuator spacings *at the scanner*
        (``> 0``; typical 2 to 2.6). It is converted to bins with the map's
        mean zone width, so it stays a property of the process when the bin
        count changes.
    attenuation : float
        ``a >= 0`` (typical 7).
    divergence : float
        ``d`` in ``[0, 0.5)`` (typical 0.15).

    Notes
    -----
    :meth:`peak` is the maximum of the raw shape with ``g = 1``;
    :meth:`evaluate` divides by it, so ``max_x b(x) = 1`` and the zone
    output of the shared FOPDT carries the paper's gain at the response
    peak (docs/cd-process.md, "The model").
    """

    width: float = 2.2
    attenuation: float = 7.0
    divergence: float = 0.15

    def __post_init__(self) -> None:
        object.__setattr__(self, "width", _check_float("response width (actuator spacings)", self.width,
                                                       lo=0.0, lo_open=True))
        object.__setattr__(self, "attenuation", _check_float("response attenuation", self.attenuation, lo=0.0))
        object.__setattr__(self, "divergence", _check_float("response divergence", self.divergence, lo=0.0,
                                                            hi=0.5, hi_open=True))

    def peak(self) -> float:
        """Maximum over ``x`` of the raw shape with ``g = 1`` and ``w = 1``.

        The shape is even; its maximum is at the centre unless the divergence
        splits it into two humps, so a fine grid on ``[0, 1]`` is refined with
        a bounded scalar search (scipy) around the best grid point.
        """
        from scipy.optimize import minimize_scalar

        f = lambda x: -float(gorinevsky_response(x, 0.0, 1.0, 1.0, self.attenuation, self.divergence))  # noqa: E731
        grid = np.linspace(0.0, 1.0, 2001)
        vals = gorinevsky_response(grid, 0.0, 1.0, 1.0, self.attenuation, self.divergence)
        i = int(np.argmax(vals))
        lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
        best = max(float(vals[i]), -minimize_scalar(f, bounds=(lo, hi), method="bounded",
                                                    options={"xatol": 1e-12}).fun)
        if best <= 0:
            raise ValueError("the spatial response has no positive peak (check attenuation and divergence)")
        return best

    def evaluate(self, x: Any, centre: Any, spacing_bins: float) -> np.ndarray:
        """Unit-peak response at positions ``x`` (bins) for centre(s) ``centre`` (bins)."""
        w = self.width * float(spacing_bins)
        return gorinevsky_response(x, centre, 1.0 / self.peak(), w, self.attenuation, self.divergence)

    def support(self, spacing_bins: float, tol: float = 1e-9) -> float:
        """Half-width (bins) beyond which ``|b| < tol`` (the Gaussian envelope bound)."""
        w = self.width * float(spacing_bins)
        if self.attenuation == 0:
            return math.inf
        # |b| <= exp(-a ((|x| - d w)/w)^2) / peak
        return w * (self.divergence + math.sqrt(max(math.log(1.0 / (tol * self.peak())), 0.0) / self.attenuation))

    def spatial_frequency_response(self, nu: Any, spacing_bins: float) -> np.ndarray:
        """Continuous Fourier transform ``B(nu) = integral b(x) e^{-2 pi j nu x} dx`` of the unit-peak shape.

        Closed form (the shape is a sum of shifted, cosine-modulated
        Gaussians): with ``w`` in bins and ``nu`` in cycles per bin,
        ``B(nu) = (g w / 2) sqrt(pi/a) cos(2 pi nu d w)
        [exp(-pi^2 w^2 (nu - 1/(2w))^2 / a) + exp(-pi^2 w^2 (nu + 1/(2w))^2 / a)]``.
        Used as the independent reference of the interaction matrix's
        spatial-frequency response.
        """
        if self.attenuation <= 0:
            raise ValueError("the closed-form spectrum needs attenuation > 0")
        nu = np.asarray(nu, dtype=float)
        w, a, d = self.width * float(spacing_bins), self.attenuation, self.divergence
        g = 1.0 / self.peak()
        env = lambda f: np.exp(-(np.pi * w * f) ** 2 / a)  # noqa: E731
        return 0.5 * g * w * np.sqrt(np.pi / a) * np.cos(2 * np.pi * nu * d * w) * (
            env(nu - 0.5 / w) + env(nu + 0.5 / w))


# --------------------------------------------------------------------------- mapping
@dataclass(frozen=True)
class ZoneMap:
    """Zone-boundary array: where each actuator zone lands on the measured sheet, in bins.

    Parameters
    ----------
    boundaries : array_like, shape (N + 1,)
        Strictly increasing zone boundaries in bin coordinates (``0`` is the
        low sheet edge, ``n_bins`` the high edge). Zones may extend past the
        sheet edges (edge offsets).
    n_bins : int
        Number of measurement bins ``M``.
    bin_width_mm : float
        Width of one bin at the scanner.

    Use :meth:`from_geometry` to build one from the machine's dimensions.
    """

    boundaries: np.ndarray
    n_bins: int
    bin_width_mm: float

    def __post_init__(self) -> None:
        b = np.asarray(self.boundaries, dtype=float)
        if b.ndim != 1 or b.size < 2:
            raise ValueError(f"boundaries must be a 1-D array of N + 1 >= 2 zone boundaries, got shape {b.shape}")
        if not np.all(np.isfinite(b)) or np.any(np.diff(b) <= 0):
            raise ValueError("boundaries must be finite and strictly increasing (each zone has a positive width)")
        object.__setattr__(self, "boundaries", b)
        object.__setattr__(self, "n_bins", _check_int("n_bins", self.n_bins, 1, 1_000_000))
        object.__setattr__(self, "bin_width_mm", check_scalar_positive("bin_width_mm", self.bin_width_mm))

    @classmethod
    def from_geometry(cls, n_zones: int, zone_width_mm: float, n_bins: int, sheet_width_mm: float, *,
                      low_offset_mm: float = 0.0, high_offset_mm: float = 0.0,
                      edge_shrinkage_ratio: float = 1.0) -> "ZoneMap":
        """Zone boundaries from the machine's dimensions, with shrinkage larger at the edges.

        Parameters
        ----------
        n_zones : int
            Actuator zones ``N`` (1 to 1000).
        zone_width_mm : float
            Actuator spacing at the headbox.
        n_bins : int
            Measurement bins ``M`` across the scanned sheet.
        sheet_width_mm : float
            Scanned (dry) sheet width.
        low_offset_mm, high_offset_mm : float
            Headbox width (mm, ``>= 0``) of the actuated span that lies beyond
            the low / high sheet edge (trimmed or off-sheet): the edge zones
            then land partly off the sheet and see part of their response.
        edge_shrinkage_ratio : float
            Local shrinkage at the sheet edges divided by that at the centre
            (``>= 1``; 1 is uniform shrinkage). The profile is quadratic across
            the sheet.

        Notes
        -----
        The sheet between the edges spans headbox positions ``[p_lo, p_hi]``
        (``p_lo = low_offset``, ``p_hi = N zone_width - high_offset``) and
        dries to ``sheet_width``; the mean shrinkage is therefore
        ``s_mean = 1 - sheet_width / (p_hi - p_lo)`` and the local one
        ``s(xi) = s_c (1 + (r - 1) xi^2)`` with ``xi`` in ``[-1, 1]`` across the
        sheet and ``s_c = s_mean / (1 + (r - 1)/3)``. A headbox position maps to
        the scanner position ``q(p) = integral (1 - s) dp`` (slope
        ``1 - shrinkage``), in closed form; beyond the sheet edges the edge
        slope continues.
        """
        n = _check_int("n_zones", n_zones, 1, 1000)
        m = _check_int("n_bins", n_bins, 1, 100_000)
        zw = check_scalar_positive("zone_width_mm", zone_width_mm)
        sw = check_scalar_positive("sheet_width_mm", sheet_width_mm)
        lo = _check_float("low_offset_mm", low_offset_mm, lo=0.0)
        hi = _check_float("high_offset_mm", high_offset_mm, lo=0.0)
        r = _check_float("edge_shrinkage_ratio", edge_shrinkage_ratio, lo=1.0)
        span = n * zw - lo - hi
        if span <= 0:
            raise ValueError(f"low_offset_mm + high_offset_mm = {lo + hi:g} must be less than the actuated "
                             f"width n_zones * zone_width_mm = {n * zw:g}")
        s_mean = 1.0 - sw / span
        if s_mean < 0:
            raise ValueError(f"sheet_width_mm={sw:g} is wider than the actuated span on the sheet ({span:g} mm): "
                             "the sheet cannot stretch (shrinkage must be >= 0)")
        s_c = s_mean / (1.0 + (r - 1.0) / 3.0)
        if s_c * r >= 0.5:
            raise ValueError(f"edge shrinkage {s_c * r:.3f} must be < 0.5; reduce edge_shrinkage_ratio or "
                             "widen the sheet")
        p = zw * np.arange(n + 1)
        xi = (2.0 * p - lo - (n * zw - hi)) / span
        xi_c = np.clip(xi, -1.0, 1.0)

        def q_inside(x: np.ndarray) -> np.ndarray:
            return 0.5 * span * ((x + 1.0) - s_c * ((x + 1.0) + (r - 1.0) * (x ** 3 + 1.0) / 3.0))

        slope_edge = 1.0 - s_c * r
        q = q_inside(xi_c) + 0.5 * span * (xi - xi_c) * slope_edge
        bw = sw / m
        return cls(boundaries=q / bw, n_bins=m, bin_width_mm=bw)

    @property
    def n_zones(self) -> int:
        """Number of zones ``N``."""
        return self.boundaries.size - 1

    @property
    def centres(self) -> np.ndarray:
        """Zone centres in bins (midpoints of the boundaries)."""
        b = self.boundaries
        return 0.5 * (b[:-1] + b[1:])

    @property
    def widths(self) -> np.ndarray:
        """Zone widths at the scanner, in bins."""
        return np.diff(self.boundaries)

    @property
    def mean_spacing(self) -> float:
        """Mean zone width at the scanner in bins (the actuator spacing used to scale the response)."""
        return float(np.mean(self.widths))

    def misaligned(self, shift_mm: float = 0.0, shrinkage_error: float = 0.0) -> "ZoneMap":
        """A map displaced from this one: the true map when the controller's is wrong.

        Parameters
        ----------
        shift_mm : float
            Displacement of every zone towards the high edge, mm at the scanner.
        shrinkage_error : float
            Extra mean shrinkage (absolute, e.g. 0.01 for one percentage point;
            in ``(-0.5, 0.5)``): zone widths scale by ``1 - shrinkage_error``
            about the sheet centre, so the error grows towards the edges.
        """
        shift = _check_float("shift_mm", shift_mm)
        err = _check_float("shrinkage_error", shrinkage_error, lo=-0.5, hi=0.5, lo_open=True, hi_open=True)
        mid = 0.5 * self.n_bins
        b = mid + (self.boundaries - mid) * (1.0 - err) + shift / self.bin_width_mm
        return ZoneMap(boundaries=b, n_bins=self.n_bins, bin_width_mm=self.bin_width_mm)

    def bin_centres(self) -> np.ndarray:
        """Bin centres ``j + 0.5`` in bins."""
        return np.arange(self.n_bins) + 0.5


# --------------------------------------------------------------------------- padding
def padding_matrix(n: int, n_pad: int, mode: str) -> np.ndarray:
    """Matrix ``E`` of shape ``(n + 2 n_pad, n)`` with ``x_padded = E x`` (see :func:`pad_profile`).

    Modes (virtual elements beyond each edge, index ``m = 1..n_pad`` counted
    outward from the edge element ``x_0``):

    * ``"none"``: zero (no virtual element acts);
    * ``"mean"``: ``x_{-m} = x_0`` (the edge value held, the "average" padding
      of industrial CD packages);
    * ``"linear"``: ``x_{-m} = x_0 + m (x_0 - x_1)`` (linear extrapolation);
    * ``"reflection"``: ``x_{-m} = 2 x_0 - x_m`` (point reflection about the
      edge element; it keeps the slope and the curvature's sign).

    Parameters
    ----------
    n : int
        Number of real elements.
    n_pad : int
        Virtual elements at each end.
    mode : {"none", "mean", "linear", "reflection"}
        Padding mode.

    Returns
    -------
    numpy.ndarray, shape (n + 2 n_pad, n)
    """
    _check_padding("padding", mode)
    n = _check_int("n", n, 1, 10_000_000)
    n_pad = _check_int("n_pad", n_pad, 0, 10_000_000)
    if mode == "linear" and n < 2:
        raise ValueError("linear padding needs at least 2 elements")
    if mode == "reflection" and n_pad >= n:
        raise ValueError(f"reflection padding needs n_pad < n (got n_pad={n_pad}, n={n})")
    e = np.zeros((n + 2 * n_pad, n))
    e[n_pad:n_pad + n] = np.eye(n)
    for m in range(1, n_pad + 1):
        lo, hi = n_pad - m, n_pad + n - 1 + m
        if mode == "mean":
            e[lo, 0] = 1.0
            e[hi, -1] = 1.0
        elif mode == "linear":
            e[lo, 0], e[lo, 1] = 1.0 + m, -float(m)
            e[hi, -1], e[hi, -2] = 1.0 + m, -float(m)
        elif mode == "reflection":
            e[lo, 0], e[lo, m] = 2.0, -1.0
            e[hi, -1], e[hi, -1 - m] = 2.0, -1.0
    return e


def pad_profile(profile: Any, n_pad: int, mode: str) -> np.ndarray:
    """Pad a 1-D profile by ``n_pad`` elements at each edge.

    Parameters
    ----------
    profile : array_like, shape (n,)
        Bin or zone profile.
    n_pad : int
        Elements added at each end.
    mode : {"none", "mean", "linear", "reflection"}
        See :func:`padding_matrix`; ``"none"`` pads with NaN (no data: a
        consumer must ignore those elements).

    Returns
    -------
    numpy.ndarray, shape (n + 2 n_pad,)
    """
    x = np.asarray(profile, dtype=float)
    if x.ndim != 1:
        raise ValueError(f"profile must be 1-D, got shape {x.shape}")
    out = padding_matrix(x.size, n_pad, mode) @ x
    if mode == "none" and n_pad:
        out[:n_pad] = np.nan
        out[-n_pad:] = np.nan
    return out


# --------------------------------------------------------------------------- interaction matrix
def interaction_matrix(zone_map: ZoneMap, response: SpatialResponse, *, padding: str = "none",
                       sparse: bool = False, tol: float = 1e-12):
    """Interaction matrix ``G`` (bins x actuators): column ``i`` is ``b_i`` sampled at the bin centres.

    Parameters
    ----------
    zone_map : ZoneMap
        Where each zone lands (its centre is the response centre ``c_i``).
    response : SpatialResponse
        Unit-peak response shape; its width is in actuator spacings of
        ``zone_map``.
    padding : {"none", "mean", "linear", "reflection"}
        Edge handling. ``"none"``: an edge zone's response is cut at the sheet
        edge (it sees part of its response). Otherwise virtual zones continue
        the beam beyond each edge (boundaries extrapolated at the mean
        spacing) and move as :func:`padding_matrix` says, i.e.
        ``G = G_aug E``: the edge columns absorb the virtual zones' effect.
    sparse : bool
        Return a ``scipy.sparse.csc_matrix``.
    tol : float
        Entries with ``|b| < tol`` (the response peak is 1) are set to zero.
        The Gaussian tails reach ``1e-300``; their products underflow to
        subnormal numbers, which make LAPACK (the SVD of ``G``) hundreds of
        times slower, and they carry no information.

    Returns
    -------
    numpy.ndarray or scipy.sparse.csc_matrix, shape (M, N)
    """
    _check_padding("padding", padding)
    x = zone_map.bin_centres()
    sp = zone_map.mean_spacing
    c = zone_map.centres
    if padding == "none":
        g = response.evaluate(x[:, None], c[None, :], sp)
    else:
        n = zone_map.n_zones
        n_pad = int(min(math.ceil(response.support(sp) / sp), max(n - 1, 0))) if n > 1 else 0
        if padding == "linear" and n < 2:
            raise ValueError("linear edge padding needs at least 2 zones")
        offs = sp * np.arange(1, n_pad + 1)
        c_aug = np.concatenate([c[0] - offs[::-1], c, c[-1] + offs])
        g_aug = response.evaluate(x[:, None], c_aug[None, :], sp)
        g = g_aug @ padding_matrix(n, n_pad, padding)
    g = np.where(np.abs(g) >= tol, g, 0.0)
    if sparse:
        from scipy import sparse as sps

        return sps.csc_matrix(g)
    return g


# --------------------------------------------------------------------------- disturbances
def _smooth_random(rng: np.random.Generator, n: int, corr_bins: float) -> np.ndarray:
    """Unit-std random profile with a Gaussian correlation length ``corr_bins``.

    White noise through a Gaussian kernel (scipy.ndimage, reflected at the
    edges so the edges are not damped), then scaled to unit standard deviation.
    """
    from scipy.ndimage import gaussian_filter1d

    w = rng.standard_normal(n)
    s = gaussian_filter1d(w, sigma=max(corr_bins, 1e-6), mode="reflect") if corr_bins > 0 else w
    s = s - s.mean()
    sd = s.std()
    return s / sd if sd > 0 else s


@dataclass
class CDDisturbance:
    """Seeded disturbances of a CD process: CD profile, slow CD drift and MD variation.

    All amplitudes are in g/m^2. The CD part is fixed by the seed and the
    geometry when :meth:`realise` is called.

    Parameters
    ----------
    smooth_std : float
        Standard deviation of a smooth random CD profile (``>= 0``).
    smooth_correlation : float
        Its correlation length in actuator spacings (Gaussian kernel sigma;
        ``> 0``). Several spacings make it controllable.
    streaks : int
        Number of narrow streaks (Gaussian bumps) at random positions.
    streak_amplitude : float
        Peak of each streak (random sign), ``>= 0``.
    streak_width_mm : float
        Streak standard width (narrow streaks are uncontrollable).
    edge_amplitude : float
        Edge effect: ``edge_amplitude exp(-distance / edge_width_mm)`` added at
        both edges (heavy edges for positive values).
    edge_width_mm : float
        Decay length of the edge effect.
    drift_std : float
        Stationary std of a slowly drifting smooth CD profile (same
        correlation length), ``>= 0``.
    drift_time_constant : float
        Its time constant in seconds (first-order, evaluated exactly at
        the scan boundaries and interpolated linearly within a scan).
    md : Signal, number or None
        MD variation (uniform across the sheet, varying in time): any papercd
        signal, e.g. ``Sine(0.3, 300) + FilteredNoise(0.1, 60, seed=3)``.
    profile : array_like, optional
        An explicit static CD profile (M,) added to the random parts (e.g. a
        test's controllable disturbance ``G v``).
    seed : int
        Seed of every random part.
    """

    smooth_std: float = 0.0
    smooth_correlation: float = 3.0
    streaks: int = 0
    streak_amplitude: float = 0.0
    streak_width_mm: float = 15.0
    edge_amplitude: float = 0.0
    edge_width_mm: float = 100.0
    drift_std: float = 0.0
    drift_time_constant: float = 1800.0
    md: Any = None
    profile: Any = None
    seed: int = 0
    _static: np.ndarray | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self.smooth_std = _check_float("smooth_std", self.smooth_std, lo=0.0)
        self.smooth_correlation = _check_float("smooth_correlation", self.smooth_correlation, lo=0.0, lo_open=True)
        self.streaks = _check_int("streaks", self.streaks, 0, 100_000)
        self.streak_amplitude = _check_float("streak_amplitude", self.streak_amplitude, lo=0.0)
        self.streak_width_mm = _check_float("streak_width_mm", self.streak_width_mm, lo=0.0, lo_open=True)
        self.edge_amplitude = _check_float("edge_amplitude", self.edge_amplitude)
        self.edge_width_mm = _check_float("edge_width_mm", self.edge_width_mm, lo=0.0, lo_open=True)
        self.drift_std = _check_float("drift_std", self.drift_std, lo=0.0)
        self.drift_time_constant = _check_float("drift_time_constant", self.drift_time_constant, lo=0.0,
                                                lo_open=True)
        if self.md is not None:
            self.md = as_signal(self.md)
        if self.profile is not None:
            p = np.asarray(self.profile, dtype=float)
            if p.ndim != 1 or not np.all(np.isfinite(p)):
                raise ValueError("profile must be a finite 1-D array of one value per bin")
            self.profile = p
        self.seed = int(self.seed)

    def _rngs(self) -> list[np.random.Generator]:
        # Independent streams, so adding streaks does not change the smooth profile.
        return [np.random.default_rng(s) for s in np.random.SeedSequence(self.seed).spawn(4)]

    def static_profile(self, zone_map: ZoneMap) -> np.ndarray:
        """The time-invariant CD disturbance on the bins of ``zone_map`` (M,), in g/m^2."""
        m = zone_map.n_bins
        rng_s, rng_k, _, _ = self._rngs()
        x_mm = zone_map.bin_centres() * zone_map.bin_width_mm
        d = np.zeros(m)
        if self.profile is not None:
            if self.profile.size != m:
                raise ValueError(f"profile has {self.profile.size} values but the sheet has {m} bins")
            d += self.profile
        if self.smooth_std > 0:
            d += self.smooth_std * _smooth_random(rng_s, m, self.smooth_correlation * zone_map.mean_spacing)
        if self.streaks and self.streak_amplitude > 0:
            pos = rng_k.uniform(0.0, m * zone_map.bin_width_mm, self.streaks)
            sign = rng_k.choice([-1.0, 1.0], self.streaks)
            for p, s in zip(pos, sign):
                d += s * self.streak_amplitude * np.exp(-0.5 * ((x_mm - p) / self.streak_width_mm) ** 2)
        if self.edge_amplitude != 0:
            width = m * zone_map.bin_width_mm
            d += self.edge_amplitude * (np.exp(-x_mm / self.edge_width_mm)
                                        + np.exp(-(width - x_mm) / self.edge_width_mm))
        return d

    def drift_profiles(self, zone_map: ZoneMap, times: np.ndarray) -> np.ndarray | None:
        """Drifting CD profile at ``times`` (K,) (K, M), or None without drift.

        Each bin follows an exact discretisation of a first-order process
        driven by white noise (``phi = exp(-dt/tau)``), with a spatially
        smooth innovation; it starts stationary.
        """
        if self.drift_std <= 0:
            return None
        times = np.asarray(times, dtype=float)
        m = zone_map.n_bins
        rng = self._rngs()[2]
        corr = self.smooth_correlation * zone_map.mean_spacing
        out = np.empty((times.size, m))
        out[0] = _smooth_random(rng, m, corr)
        for k in range(1, times.size):
            phi = math.exp(-(times[k] - times[k - 1]) / self.drift_time_constant)
            out[k] = phi * out[k - 1] + math.sqrt(1.0 - phi * phi) * _smooth_random(rng, m, corr)
        return self.drift_std * out

    def drift_covariance(self, zone_map: ZoneMap) -> np.ndarray | None:
        """Stationary covariance of the drifting profile on the bins of ``zone_map`` (M, M), or None without drift.

        Each drift innovation is white noise through the Gaussian kernel of
        :meth:`drift_profiles` (reflected edges, matrix ``F``) with its mean
        removed (``J = I - 1 1^T / M``): ``s ~ N(0, C)``, ``C = J F F^T J``,
        then divided by its own spatial standard deviation. That division
        keeps the eigenvectors of ``C`` but changes its eigenvalues: with
        ``s = sum_i sqrt(lambda_i) xi_i v_i``, the covariance of
        ``s / sqrt(s^T s / M)`` is ``sum_i d_i v_i v_i^T`` with ``d_i = M
        E[lambda_i xi_i^2 / sum_j lambda_j xi_j^2] = M int_0^inf lambda_i /
        (1 + 2 t lambda_i) prod_j (1 + 2 t lambda_j)^(-1/2) dt`` (from
        ``1/x = int_0^inf exp(-t x) dt`` and the Gaussian moment generating
        function), by the trapezoidal rule in ``log t`` (exponentially
        convergent for this smooth, decaying integrand); ``sum_i d_i = M``
        exactly. The stationary drift (:meth:`drift_profiles`) has
        ``drift_std^2`` times this covariance at every scan.
        """
        if self.drift_std <= 0:
            return None
        from scipy.ndimage import gaussian_filter1d

        m = zone_map.n_bins
        corr = self.smooth_correlation * zone_map.mean_spacing
        f = gaussian_filter1d(np.eye(m), sigma=max(corr, 1e-6), axis=0, mode="reflect") if corr > 0 else np.eye(m)
        f = f - f.mean(axis=0, keepdims=True)
        lam, vec = np.linalg.eigh(f @ f.T)
        lam = np.maximum(lam, 0.0) / max(float(lam.max()), 1e-300)  # scale-free: the division removes the scale
        # dt = t du on u = log t; the tails beyond are below 1e-9 of the integral (1e-20 with >= 3 modes)
        t = np.exp(np.linspace(-40.0, 40.0, 801))[:, None]
        big = lam > 1e-13  # the rest have d_i ~ 0 and change the product by less than rounding where it matters
        tl = 2.0 * t * lam[None, big]
        w = t[:, 0] * np.exp(-0.5 * np.log1p(tl).sum(axis=1) - t[:, 0] * float(lam[~big].sum()))
        share = np.zeros(m)
        share[big] = w @ (lam[None, big] / (1.0 + tl))
        d = m * share / float(np.sum(share))  # sum_i d_i = M in theory; the normalisation removes rounding
        return self.drift_std ** 2 * (vec * d[None, :]) @ vec.T

    def drift_phi(self, interval: float) -> float:
        """The drift's AR(1) coefficient over ``interval`` seconds, ``exp(-interval / drift_time_constant)``."""
        return math.exp(-check_scalar_positive("interval", interval) / self.drift_time_constant)

    def md_samples(self, t: np.ndarray) -> np.ndarray | None:
        """MD variation on the (uniform) simulation grid ``t``, or None."""
        if self.md is None:
            return None
        v = np.asarray(self.md.sample(np.asarray(t, dtype=float)), dtype=float)
        if v.ndim != 1:
            raise ValueError("the MD variation must be one signal (shared across the sheet), not a batch")
        return v


# --------------------------------------------------------------------------- the process
@dataclass
class CDProcess:
    """A CD basis-weight process: actuator beam, sheet, spatial response, shared dynamics.

    Parameters
    ----------
    n_zones : int
        Actuator zones ``N`` (1 to 300; default 64).
    n_bins : int
        Measurement bins ``M`` (1 to 2000; default 400).
    zone_width_mm : float
        Actuator spacing at the headbox (default 70 mm).
    sheet_width_mm : float, optional
        Scanned sheet width; default ``0.96 n_zones zone_width_mm`` (4 % mean
        shrinkage, no edge offsets).
    low_offset_mm, high_offset_mm, edge_shrinkage_ratio
        See :meth:`ZoneMap.from_geometry`.
    response : SpatialResponse
        Actuator response shape (width in actuator spacings).
    dynamics : FOPDT
        Zone dynamics shared by all zones; default the paper's
        ``1.14/(2.43 s + 1) e^{-8 s}``. Must be a single plant (no batch).
    padding : {"none", "mean", "linear", "reflection"}
        Edge behaviour of the *true* process (``"none"``: edge responses are
        cut at the sheet edge).
    model_padding : str, optional
        Edge padding of the controller's model (default: ``padding``).
    shift_mm : float
        Misalignment: the true map is shifted by this much (mm, at the
        scanner) relative to the controller's map.
    shrinkage_error : float
        Misalignment: the true mean shrinkage exceeds the controller's by this
        much (absolute).
    """

    n_zones: int = 64
    n_bins: int = 400
    zone_width_mm: float = 70.0
    sheet_width_mm: float | None = None
    low_offset_mm: float = 0.0
    high_offset_mm: float = 0.0
    edge_shrinkage_ratio: float = 1.0
    response: SpatialResponse = field(default_factory=SpatialResponse)
    dynamics: FOPDT = field(default_factory=paper_fopdt)
    padding: str = "none"
    model_padding: str | None = None
    shift_mm: float = 0.0
    shrinkage_error: float = 0.0

    def __post_init__(self) -> None:
        self.n_zones = _check_int("n_zones", self.n_zones, 1, 300)
        self.n_bins = _check_int("n_bins", self.n_bins, 1, 2000)
        self.zone_width_mm = check_scalar_positive("zone_width_mm", self.zone_width_mm)
        if self.sheet_width_mm is None:
            self.sheet_width_mm = 0.96 * (self.n_zones * self.zone_width_mm - self.low_offset_mm
                                          - self.high_offset_mm)
        if not isinstance(self.response, SpatialResponse):
            raise TypeError(f"response must be a SpatialResponse, got {type(self.response).__name__}")
        if not isinstance(self.dynamics, FOPDT):
            raise TypeError(f"dynamics must be a papercd FOPDT, got {type(self.dynamics).__name__}")
        if self.dynamics.batch_size != 1:
            raise ValueError("dynamics must be one FOPDT shared by all zones (separable dynamics), not a batch")
        _check_padding("padding", self.padding)
        if self.model_padding is None:
            self.model_padding = self.padding
        _check_padding("model_padding", self.model_padding)
        self.model_map = ZoneMap.from_geometry(self.n_zones, self.zone_width_mm, self.n_bins, self.sheet_width_mm,
                                               low_offset_mm=self.low_offset_mm, high_offset_mm=self.high_offset_mm,
                                               edge_shrinkage_ratio=self.edge_shrinkage_ratio)
        self.true_map = self.model_map.misaligned(self.shift_mm, self.shrinkage_error)
        self._g_true: np.ndarray | None = None
        self._g_model: np.ndarray | None = None

    def replace(self, **changes: Any) -> "CDProcess":
        """A copy with some fields changed (e.g. ``shift_mm`` for a misalignment study)."""
        allowed = tuple(f for f in self.__dataclass_fields__)
        check_no_kwargs("CDProcess.replace()", {k: v for k, v in changes.items() if k not in allowed}, allowed)
        return replace(self, **changes)

    @property
    def bin_width_mm(self) -> float:
        """Bin width at the scanner (mm)."""
        return self.model_map.bin_width_mm

    @property
    def mean_shrinkage(self) -> float:
        """Mean shrinkage of the sheet between its edges (controller's geometry)."""
        span = self.n_zones * self.zone_width_mm - self.low_offset_mm - self.high_offset_mm
        return 1.0 - float(self.sheet_width_mm) / span

    @property
    def G_true(self) -> np.ndarray:
        """The process's interaction matrix (M, N), on the true map with the true edge padding."""
        if self._g_true is None:
            self._g_true = interaction_matrix(self.true_map, self.response, padding=self.padding)
        return self._g_true

    @property
    def G_model(self) -> np.ndarray:
        """The controller's interaction matrix (M, N), on the controller's map with its padding."""
        if self._g_model is None:
            self._g_model = interaction_matrix(self.model_map, self.response, padding=self.model_padding)
        return self._g_model

    @property
    def gain(self) -> float:
        """The shared FOPDT's gain ``K`` (carried by each zone's response peak)."""
        return float(self.dynamics.gain[0])

    @property
    def beams(self) -> tuple["CDProcess", ...]:
        """The actuator beams: this process alone (see :class:`MultiBeamCDProcess`)."""
        return (self,)

    @property
    def beam_sizes(self) -> tuple[int, ...]:
        """Zones per beam: ``(n_zones,)``."""
        return (self.n_zones,)

    @property
    def zone_spacing_mm(self) -> float:
        """Mean actuator spacing at the scanner (mm): the controllable band is below ``1 / (2 spacing)``."""
        return self.model_map.mean_spacing * self.bin_width_mm

    @property
    def zone_gains(self) -> np.ndarray:
        """Static gain ``K`` of each zone's dynamics (N,)."""
        return np.full(self.n_zones, self.gain)

    def to_dict(self) -> dict[str, Any]:
        """Configuration as plain values."""
        return {"n_zones": self.n_zones, "n_bins": self.n_bins, "zone_width_mm": self.zone_width_mm,
                "sheet_width_mm": float(self.sheet_width_mm), "low_offset_mm": self.low_offset_mm,
                "high_offset_mm": self.high_offset_mm, "edge_shrinkage_ratio": self.edge_shrinkage_ratio,
                "response_width": self.response.width, "attenuation": self.response.attenuation,
                "divergence": self.response.divergence, "padding": self.padding,
                "model_padding": self.model_padding, "shift_mm": self.shift_mm,
                "shrinkage_error": self.shrinkage_error, **{f"dynamics_{k}": v for k, v in
                                                            self.dynamics.to_dict().items()}}



# --------------------------------------------------------------------------- several beams
@dataclass
class MultiBeamCDProcess:
    """Several actuator beams acting on one measured profile.

    Each beam is a :class:`CDProcess` on the same measurement bins and sheet
    width, with its own zones, spatial response, dynamics, edge padding and
    misalignment, e.g. a dilution beam of many narrow zones and a steam box of
    fewer, wider ones. The profile is

        ``y(t) = sum_b G_b h_b(s) u_b(t) + d(t)``

    and the actuators of all beams form one vector, beam after beam
    (:attr:`beam_slices`). The dynamics of each beam stay separable; the
    process as a whole is a batch FOPDT with one set of parameters per zone
    (:attr:`dynamics`), which is how :func:`papercd.simulate_cd` simulates it.

    Parameters
    ----------
    beams : sequence of CDProcess
        The beams (at least one). The first is the *primary* beam: disturbances
        measure their correlation length in its actuator spacings.
    names : sequence of str, optional
        A name per beam (default ``"beam 1"``, ``"beam 2"``, ...).
    """

    beams: Any
    names: Any = None

    def __post_init__(self) -> None:
        beams = tuple(self.beams)
        if not beams:
            raise ValueError("beams must hold at least one CDProcess")
        for i, b in enumerate(beams):
            if not isinstance(b, CDProcess):
                raise TypeError(f"beams[{i}] must be a CDProcess, got {type(b).__name__}")
        m0, w0 = beams[0].n_bins, float(beams[0].sheet_width_mm)
        for i, b in enumerate(beams[1:], start=1):
            if b.n_bins != m0:
                raise ValueError(f"beams[{i}] has {b.n_bins} bins, beams[0] {m0}: every beam acts on the same bins")
            if abs(float(b.sheet_width_mm) - w0) > 1e-9 * w0:
                raise ValueError(f"beams[{i}] has sheet_width_mm={float(b.sheet_width_mm):g}, beams[0] {w0:g}: "
                                 "every beam acts on the same sheet")
        names = tuple(f"beam {i + 1}" for i in range(len(beams))) if self.names is None else tuple(self.names)
        if len(names) != len(beams) or not all(isinstance(n, str) and n for n in names):
            raise ValueError(f"names must be {len(beams)} non-empty strings, got {self.names!r}")
        if len(set(names)) != len(names):
            raise ValueError(f"names must be distinct, got {list(names)}")
        self.beams, self.names = beams, names
        sizes = [b.n_zones for b in beams]
        self.n_bins = m0
        self.n_zones = int(sum(sizes))
        edges = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        self.beam_slices = tuple(slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]))
        rep = lambda f: np.concatenate([np.full(b.n_zones, float(f(b))) for b in beams])  # noqa: E731
        self.dynamics = FOPDT(rep(lambda b: b.dynamics.gain[0]), rep(lambda b: b.dynamics.time_constant[0]),
                              rep(lambda b: b.dynamics.delay[0]))
        self._g_true: np.ndarray | None = None
        self._g_model: np.ndarray | None = None

    @property
    def beam_sizes(self) -> tuple[int, ...]:
        """Zones per beam."""
        return tuple(b.n_zones for b in self.beams)

    @property
    def model_map(self) -> ZoneMap:
        """The primary beam's map (controller side)."""
        return self.beams[0].model_map

    @property
    def true_map(self) -> ZoneMap:
        """The primary beam's true map (the disturbances' geometry)."""
        return self.beams[0].true_map

    @property
    def bin_width_mm(self) -> float:
        """Bin width at the scanner (mm)."""
        return self.beams[0].bin_width_mm

    @property
    def sheet_width_mm(self) -> float:
        """Scanned sheet width (mm)."""
        return float(self.beams[0].sheet_width_mm)

    @property
    def zone_spacing_mm(self) -> float:
        """The finest beam's mean actuator spacing at the scanner (mm): the controllable band."""
        return min(b.zone_spacing_mm for b in self.beams)

    @property
    def zone_gains(self) -> np.ndarray:
        """Static gain ``K`` of each zone's dynamics (N,), beam after beam."""
        return np.asarray(self.dynamics.gain, dtype=float).copy()

    @property
    def G_true(self) -> np.ndarray:
        """The process's interaction matrix (M, N): the beams' true matrices side by side."""
        if self._g_true is None:
            self._g_true = np.hstack([b.G_true for b in self.beams])
        return self._g_true

    @property
    def G_model(self) -> np.ndarray:
        """The controller's interaction matrix (M, N): the beams' model matrices side by side."""
        if self._g_model is None:
            self._g_model = np.hstack([b.G_model for b in self.beams])
        return self._g_model

    def replace(self, **changes: Any) -> "MultiBeamCDProcess":
        """A copy with the same fields of every beam changed (e.g. ``shift_mm`` for a misalignment study)."""
        return MultiBeamCDProcess([b.replace(**changes) for b in self.beams], self.names)

    def to_dict(self) -> dict[str, Any]:
        """Configuration as plain values: one entry per beam."""
        return {"n_bins": self.n_bins, "n_zones": self.n_zones,
                "beams": [{"name": n, **b.to_dict()} for n, b in zip(self.names, self.beams)]}
