"""The scanning gauge, MD/CD separation and the bins-to-zones average.

A scanning sensor crosses the sheet in one scan time while the sheet moves,
so each scan samples a diagonal path across the sheet: bin ``j`` of a scan
starting at ``t0`` is measured at ``t0 + j/M * scan_time`` (reversed on every
other scan for a bidirectional gauge). An MD (machine-direction) variation
therefore appears as a tilt across the scanned profile. The controller acts
on a CD profile from which the MD part has been separated
(docs/cd-process.md):

* :class:`ScanningGauge` -- sample times of each bin, white scanner noise;
* :class:`MDCDSeparator` -- per-scan mean removal (``"mean"``), mean
  removal plus the causal MD trend within the scan (``"trend"``, removes the
  tilt of a linear MD change exactly) or a joint least-squares fit of a
  polynomial MD trend and a fixed CD profile over the last few scans, each
  bin at its own sample time (``"fit"``, removes an MD polynomial of the
  fit's degree exactly), then exponential filtering across scans;
* :func:`zone_average_matrix` -- the bins-to-zones *average* (bin overlap
  weights on the controller's map, with edge padding for zones that run
  off the sheet).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._validation import check_scalar_positive
from .cd import PADDING_MODES, ZoneMap, padding_matrix

__all__ = ["ScanningGauge", "MDCDSeparator", "zone_average_matrix", "SEPARATION_METHODS"]

#: MD/CD separation methods.
SEPARATION_METHODS = ("mean", "trend", "fit")


@dataclass
class ScanningGauge:
    """A scanning basis-weight gauge.

    Parameters
    ----------
    n_bins : int
        Measurement bins ``M`` across the sheet.
    scan_time : float
        Time for one crossing, seconds (default 20 s).
    noise_std : float
        Standard deviation of the white measurement noise per bin (g/m^2).
    bidirectional : bool
        Alternate the scan direction (real gauges scan back and forth);
        ``False`` scans every time from bin 0 to bin ``M - 1``.
    seed : int
        Seed of the noise.
    """

    n_bins: int
    scan_time: float = 20.0
    noise_std: float = 0.0
    bidirectional: bool = False
    seed: int = 0
    _rng: np.random.Generator = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if isinstance(self.n_bins, bool) or int(self.n_bins) != self.n_bins or not 1 <= int(self.n_bins) <= 100_000:
            raise ValueError(f"n_bins must be an integer in [1, 100000], got {self.n_bins!r}")
        self.n_bins = int(self.n_bins)
        self.scan_time = check_scalar_positive("scan_time", self.scan_time)
        if not (np.isfinite(self.noise_std) and self.noise_std >= 0):
            raise ValueError(f"noise_std must be a finite value in [0, inf), got {self.noise_std!r}")
        self.noise_std = float(self.noise_std)
        self.bidirectional = bool(self.bidirectional)
        self.reset()

    def reset(self) -> None:
        """Restart the noise sequence (the same seed gives the same noise)."""
        self._rng = np.random.default_rng(self.seed)

    def sample_offsets(self, scan_index: int) -> np.ndarray:
        """Time of each bin's measurement after the scan's start, seconds, shape (M,).

        Bin ``j`` is measured at ``j/M * scan_time`` (forward scans) or
        ``(M - 1 - j)/M * scan_time`` (reverse scans of a bidirectional gauge).
        """
        j = np.arange(self.n_bins, dtype=float)
        if self.bidirectional and scan_index % 2 == 1:
            j = j[::-1]
        return j / self.n_bins * self.scan_time

    def noise(self) -> np.ndarray:
        """White noise of the next scan, shape (M,)."""
        if self.noise_std == 0:
            return np.zeros(self.n_bins)
        return self.noise_std * self._rng.standard_normal(self.n_bins)


@dataclass
class MDCDSeparator:
    """Separate a scanned profile into its MD value and CD profile, and filter the CD part.

    Parameters
    ----------
    method : {"mean", "trend", "fit"}
        ``"mean"``: the MD estimate of a scan is its mean, constant over the
        scan; a change of the MD level *during* the scan leaks into the CD
        profile as a tilt. ``"trend"``: the MD estimate varies linearly within
        the scan, ``md(t) = m_k + (m_k - m_{k-1}) / scan_time (t - tbar)``
        (``tbar`` the scan's mean sample time), the causal extrapolation from
        the last two scan means; it removes the tilt of a linear MD change
        exactly and most of a slow one. ``"fit"``: the MD/CD separation with
        time alignment, by least squares over the last ``fit_scans`` scans
        (this one included): every valid bin ``j`` of scan ``i`` is modelled
        as ``c_j + md(t_ij)``, ``c`` a CD profile fixed over those scans and
        ``md`` a polynomial of degree ``fit_degree`` in time, ``t_ij`` the
        bin's own sample time; the CD profile of this scan is the scan minus
        the fitted ``md`` at its bins' times (then mean-free). It removes an
        MD polynomial of that degree exactly, whatever the CD profile; the
        CD profile must not change much over the window (a CD change that is
        tilted across the scan's path is partly taken for MD).
    filter_factor : float
        Exponential filter across scans, ``cd_f = cd_f + alpha (cd - cd_f)``,
        ``alpha`` in ``(0, 1]`` (1: no filtering). Its mean delay is
        ``(1 - alpha)/alpha`` scans.
    scan_time : float
        Scan time, seconds (for the trend's slope; with ``"fit"``, scan ``i``
        scans ago started ``i scan_time`` before this one).
    fit_scans : int
        ``"fit"``: scans in the least-squares window, in ``[2, 50]``
        (fewer while the separator has seen fewer). Default 3 with degree 2:
        the smallest window that removes a curving (quadratic) MD exactly.
    fit_degree : int
        ``"fit"``: degree of the MD polynomial, in ``[1, 5]`` (at most
        ``fit_scans - 1``; lower while the window holds fewer scans).

    Notes
    -----
    The per-scan mean of the CD profile is indistinguishable from MD and is
    removed: CD control does not control the mean (MD control does).

    Bins without a valid measurement (NaN, inf: a dropout of part of the
    sheet) take no part: the scan's mean and mean sample time are those of the
    valid bins, such a bin's CD value is NaN, and the filter keeps its last
    value there (a bin with no value yet takes the first valid one). A scan
    with no valid bin leaves the trend and the filter as they were (with
    ``"fit"`` it takes its place in the window, contributing nothing).
    """

    method: str = "trend"
    filter_factor: float = 1.0
    scan_time: float = 20.0
    fit_scans: int = 3
    fit_degree: int = 2
    _prev_mean: float | None = field(default=None, init=False, repr=False)
    _filtered: np.ndarray | None = field(default=None, init=False, repr=False)
    # "fit": the last scans (rows, oldest first) and their bins' sample offsets within their own scan
    _hist_y: np.ndarray | None = field(default=None, init=False, repr=False)
    _hist_t: np.ndarray | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.method not in SEPARATION_METHODS:
            raise ValueError(f"method must be one of {', '.join(SEPARATION_METHODS)}, got {self.method!r}")
        a = float(self.filter_factor)
        if not (math.isfinite(a) and 0 < a <= 1):
            raise ValueError(f"filter_factor must be in (0, 1], got {self.filter_factor!r}")
        self.filter_factor = a
        self.scan_time = check_scalar_positive("scan_time", self.scan_time)
        for name, lo, hi in (("fit_scans", 2, 50), ("fit_degree", 1, 5)):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or not lo <= int(v) <= hi:
                raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {v!r}")
            setattr(self, name, int(v))
        if self.fit_degree > self.fit_scans - 1:
            raise ValueError(f"fit_degree must be at most fit_scans - 1 = {self.fit_scans - 1}, "
                             f"got {self.fit_degree!r}")

    @property
    def filter_delay_scans(self) -> float:
        """Mean delay of the exponential filter, in scans: ``(1 - alpha) / alpha``."""
        return (1.0 - self.filter_factor) / self.filter_factor

    def reset(self) -> None:
        """Forget past scans."""
        self._prev_mean = None
        self._filtered = None
        self._hist_y = None
        self._hist_t = None

    def _fit_md(self, y: np.ndarray, t: np.ndarray) -> np.ndarray:
        """``"fit"``: the polynomial MD trend at this scan's sample times (up to a constant)."""
        s = self.scan_time
        if self._hist_y is None:
            ys, ts = y[None, :], t[None, :]
        else:
            n_old = self._hist_y.shape[0]
            ys = np.vstack([self._hist_y, y[None, :]])
            # scan i scans ago started i scan times before this one
            ts = np.vstack([self._hist_t - s * np.arange(n_old, 0, -1)[:, None], t[None, :]])
        n_sc = ys.shape[0]
        deg = min(self.fit_degree, n_sc - 1)
        if deg < 1:
            return np.zeros_like(y)
        ok = np.isfinite(ys)
        # time scaled to the window, centred on this scan: a well-conditioned monomial basis
        tc = float(np.mean(t[ok[-1]])) if ok[-1].any() else float(np.mean(t))
        tau = (ts - tc) / (s * n_sc)
        phi = tau[..., None] ** np.arange(1, deg + 1)  # (scans, bins, degree)
        # the fixed CD profile eliminated exactly: each bin's deviations from its mean over its valid scans
        use = ok & (ok.sum(axis=0) >= 2)[None, :]
        if not use.any():
            return np.zeros_like(y)
        w = use.astype(float)
        nb = np.maximum(w.sum(axis=0), 1.0)
        y0 = np.where(use, ys, 0.0)
        ybar = y0.sum(axis=0) / nb
        phibar = (phi * w[..., None]).sum(axis=0) / nb[:, None]
        # a small least squares in the polynomial's coefficients (numpy's SVD solver: rank-safe)
        beta, *_ = np.linalg.lstsq((phi - phibar[None, :, :])[use], (y0 - ybar[None, :])[use], rcond=None)
        return phi[-1] @ beta

    def separate(self, scan: Any, offsets: Any) -> tuple[np.ndarray, np.ndarray, float]:
        """Split one scan without updating any state.

        Parameters
        ----------
        scan : array_like, shape (M,)
            Scanned profile (bin ``j`` measured at ``offsets[j]`` into the scan).
        offsets : array_like, shape (M,)
            Sample times after the scan's start (:meth:`ScanningGauge.sample_offsets`).

        Returns
        -------
        cd : numpy.ndarray
            Unfiltered CD profile (zero mean).
        md : numpy.ndarray
            MD estimate at each bin's sample time.
        mean : float
            The scan's mean (the MD value at the mean sample time).
        """
        y = np.asarray(scan, dtype=float)
        t = np.asarray(offsets, dtype=float)
        if y.ndim != 1 or t.shape != y.shape:
            raise ValueError(f"scan and offsets must be 1-D of the same length, got {y.shape} and {t.shape}")
        ok = np.isfinite(y)
        whole = bool(ok.all())
        if not whole:  # the valid bins alone (the same arithmetic, so the same bits, as a scan of just them)
            if not ok.any():
                return np.full(y.shape, np.nan), np.full(y.shape, np.nan), math.nan
            y_ok, t_ok = y[ok], t[ok]
        else:
            y_ok, t_ok = y, t
        mean = float(np.mean(y_ok))
        md = np.full(y.shape, mean)
        if self.method == "trend" and self._prev_mean is not None:
            slope = (mean - self._prev_mean) / self.scan_time
            md = md + slope * (t - t_ok.mean())
        elif self.method == "fit":
            trend = self._fit_md(y, t)
            # the constant: the fitted MD averaged over the valid bins is the scan's mean
            md = md + trend - float(np.mean(trend[ok]))
        cd = y - md
        if not whole:
            cd[~ok] = np.nan
        # A trend over a bidirectional or uneven path can leave a small mean: CD stays zero-mean.
        return cd - (cd.mean() if whole else np.mean(cd[ok])), md, mean

    def update(self, scan: Any, offsets: Any) -> tuple[np.ndarray, np.ndarray]:
        """Separate the next scan and advance the filter.

        Returns
        -------
        cd_filtered : numpy.ndarray, shape (M,)
            Exponentially filtered CD profile (what the controller uses).
        md : numpy.ndarray, shape (M,)
            MD estimate at each bin's sample time.

        The unfiltered CD profile and the scan mean are kept in
        :attr:`last_raw` and :attr:`last_mean`.
        """
        cd, md, mean = self.separate(scan, offsets)
        self.last_raw, self.last_mean = cd, mean
        if self.method == "fit":
            y = np.asarray(scan, dtype=float)[None, :]
            t = np.asarray(offsets, dtype=float)[None, :]
            if self._hist_y is None or self._hist_y.shape[1] != y.shape[1]:
                self._hist_y, self._hist_t = y.copy(), t.copy()
            else:
                keep = self.fit_scans - 1
                self._hist_y = np.vstack([self._hist_y, y])[-keep:]
                self._hist_t = np.vstack([self._hist_t, t])[-keep:]
        if math.isfinite(mean):
            self._prev_mean = mean
        if self._filtered is None:
            self._filtered = cd.copy()
        else:
            new = self._filtered + self.filter_factor * (cd - self._filtered)
            if not np.isfinite(new).all():  # a missing bin keeps its value; one without a value takes cd
                new = np.where(np.isfinite(cd), np.where(np.isfinite(self._filtered), new, cd), self._filtered)
            self._filtered = new
        return self._filtered.copy(), md


def zone_average_matrix(zone_map: ZoneMap, padding: str = "none") -> np.ndarray:
    """Weights ``W`` (N, M) that average the bins falling into each zone: ``y_zone = W y_bins``.

    Each bin ``[j, j + 1)`` contributes in proportion to its overlap with the
    zone ``[b_i, b_{i+1})`` of ``zone_map`` (bin coordinates), so a zone that
    covers 6.25 bins gets six whole bins and a quarter of a seventh.

    Parameters
    ----------
    zone_map : ZoneMap
        The controller's map.
    padding : {"none", "mean", "linear", "reflection"}
        How the part of an edge zone beyond the sheet is filled: ``"none"``
        averages only the on-sheet part (a zone wholly off the sheet gets a
        row of NaN: no measurement); otherwise the profile is padded
        (:func:`~papercd.plant.cd.pad_profile`) and the padded bins are
        averaged too, i.e. ``W = W_padded E``.

    Returns
    -------
    numpy.ndarray, shape (N, M)
    """
    if padding not in PADDING_MODES:
        raise ValueError(f"padding must be one of {', '.join(PADDING_MODES)}, got {padding!r}")
    m = zone_map.n_bins
    b = zone_map.boundaries
    n_pad = 0
    if padding != "none":
        n_pad = int(max(0.0, math.ceil(-b[0]), math.ceil(b[-1] - m)))
        if padding == "reflection":
            n_pad = min(n_pad, m - 1)
    j = np.arange(-n_pad, m + n_pad, dtype=float)
    lo = np.maximum(b[:-1, None], j[None, :])
    hi = np.minimum(b[1:, None], j[None, :] + 1.0)
    w = np.clip(hi - lo, 0.0, None)
    tot = w.sum(axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(tot > 0, w / np.where(tot > 0, tot, 1.0), np.nan)
    if n_pad:
        w = w @ padding_matrix(m, n_pad, padding)
    return w
