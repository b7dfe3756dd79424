"""Bins to zones: the controller's map of a measured CD profile onto its actuator zones.

:class:`ZoneMapper` first projects the profile onto the *controllable
subspace* (the left singular vectors of the mean-removed model ``G`` whose
right singular vectors have a dominant spatial frequency below
``cutoff / (2 actuator spacings)``) and then maps it to zones, ``"average"``
(overlap average of the bins in each zone) or ``"least_squares"``
(truncated-SVD pseudo-inverse of ``G``). What is left out (streaks, aliasing,
the mean) keeps the actuators from picketing.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ...plant.cd import PADDING_MODES, ZoneMap
from ...plant.scanner import zone_average_matrix

__all__ = ["ZoneMapper", "MAPPING_MODES"]

#: Bins-to-zones mappings.
MAPPING_MODES = ("average", "least_squares")


def _dominant_frequency(vectors: np.ndarray) -> np.ndarray:
    """Dominant spatial frequency (cycles per element) of each column, from its DFT magnitude."""
    n = vectors.shape[0]
    spec = np.abs(np.fft.rfft(vectors, axis=0))
    return np.argmax(spec, axis=0) / n


class ZoneMapper:
    """Map a separated CD profile (bins) to zone values, inside the controllable subspace.

    Parameters
    ----------
    G : array_like (M, N)
        The controller's interaction matrix.
    zone_map : ZoneMap
        The controller's map (for the ``"average"`` weights).
    mode : {"average", "least_squares"}
        ``"average"``: each zone value is the overlap-weighted mean of the
        (filtered) profile over the zone's bins; the zone then sees its own
        response *and its neighbours'*. ``"least_squares"``: the zone values
        are the truncated-SVD least-squares estimate of the zone outputs,
        ``V_r S_r^-1 U_r^T y`` (spatially decoupled inside the band).
    cutoff : float
        Controllable band as a fraction of ``1 / (2 actuator spacings)``
        (in ``(0, 1]``): singular vectors whose dominant spatial frequency is
        above ``cutoff / 2`` cycles per zone are dropped.
    padding : {"none", "mean", "linear", "reflection"}
        Profile padding for the average of edge zones that run off the sheet.
    control_mean : bool
        Keep the actuator-average mode (default False, see Notes).

    Attributes
    ----------
    matrix : numpy.ndarray (N, M)
        The linear map ``y_zone = matrix @ y_bins``.
    zone_matrix : numpy.ndarray (N, N)
        ``matrix @ G``: the zone-space interaction the controller sees (model).
    zone_gain : numpy.ndarray (N,)
        Each zone's own static spatial gain in zone space (multiply by the
        FOPDT gain ``K`` for the zone model): the zone-average of its own
        response for ``"average"``, 1 for ``"least_squares"`` (decoupled).
    rank : int
        Dimension of the controllable subspace kept.
    move_projection : numpy.ndarray (N, N)
        Orthogonal projection onto the kept actuator (zone-space) directions,
        ``V_r V_r^T``.

    Notes
    -----
    The actuator-average mode (a right singular vector close to uniform) is
    not kept by default: once the scan mean is removed it shows only at the
    edges and its singular value is tiny (0.06 of the largest in the pilot
    example), so decentralised integrators drive it with almost no feedback;
    together with unprojected moves this gives a slow picketing growth. The
    mean is MD control's business.
    """

    def __init__(self, G: Any, zone_map: ZoneMap, *, mode: str = "average", cutoff: float = 0.8,
                 padding: str = "none", control_mean: bool = False) -> None:
        self.control_mean = bool(control_mean)
        g = np.asarray(G, dtype=float)
        if g.ndim != 2 or g.shape != (zone_map.n_bins, zone_map.n_zones):
            raise ValueError(f"G must have shape (n_bins, n_zones) = {(zone_map.n_bins, zone_map.n_zones)}, "
                             f"got {g.shape}")
        if mode not in MAPPING_MODES:
            raise ValueError(f"mode must be one of {', '.join(MAPPING_MODES)}, got {mode!r}")
        c = float(cutoff)
        if not (math.isfinite(c) and 0 < c <= 1):
            raise ValueError(f"cutoff must be in (0, 1] (fraction of 1/(2 actuator spacings)), got {cutoff!r}")
        if padding not in PADDING_MODES:
            raise ValueError(f"padding must be one of {', '.join(PADDING_MODES)}, got {padding!r}")
        self.mode, self.cutoff, self.padding = mode, c, padding
        self.G = g
        # The separated profile has its mean removed, so the model does too (the mean is MD's business).
        gt = g - g.mean(axis=0, keepdims=True)
        u_, s, vt = np.linalg.svd(gt, full_matrices=False)
        freq = _dominant_frequency(vt.T)
        keep = (freq <= 0.5 * c + 1e-12) & (s > 1e-9 * s[0])
        # The actuator-average mode (right vector ~ uniform) only shows at the edges once the scan
        # mean is removed: badly conditioned and MD control's business, so it is not controlled.
        n_z = g.shape[1]
        if not self.control_mean:
            keep &= np.abs(vt.sum(axis=1)) / math.sqrt(n_z) <= 0.9
        self.singular_values = s
        self.frequencies = freq
        self.keep = keep
        ur, sr, vr = u_[:, keep], s[keep], vt[keep].T
        self.rank = int(keep.sum())
        self.basis = ur
        if mode == "average":
            w = zone_average_matrix(zone_map, padding)
            self._offsheet = ~np.all(np.isfinite(w), axis=1)
            w = np.nan_to_num(w, nan=0.0)
            self.matrix = (w @ ur) @ ur.T
            own = np.einsum("ij,ji->i", w, g)
            fallback = np.median(own[~self._offsheet]) if np.any(~self._offsheet) else 1.0
            self.zone_gain = np.where(self._offsheet | (own <= 0), fallback, own)
            self.matrix[self._offsheet] = np.nan
        else:
            self._offsheet = np.zeros(zone_map.n_zones, dtype=bool)
            self.matrix = (vr / sr) @ ur.T
            self.zone_gain = np.ones(zone_map.n_zones)
        self.zone_matrix = np.nan_to_num(self.matrix) @ g
        self._vr = vr
        self.move_projection = vr @ vr.T

    def __call__(self, profile: Any) -> np.ndarray:
        """Zone values of a bin profile (NaN for zones wholly off the sheet with ``padding="none"``)."""
        y = np.asarray(profile, dtype=float)
        if y.shape != (self.matrix.shape[1],):
            raise ValueError(f"profile must have shape ({self.matrix.shape[1]},), got {y.shape}")
        return self.matrix @ y

    def mode_gains(self) -> np.ndarray:
        """Gains of the kept spatial modes relative to each zone's own gain (the tuning's gain range).

        Eigenvalues of ``V_r^T diag(1/zone_gain) zone_matrix V_r``: a
        decentralised zone controller designed for the zone's own gain sees
        the spatial mode with eigenvalue ``gamma`` as a plant with gain
        ``gamma`` times its model's. Complex eigenvalues (non-symmetric maps)
        are returned as they are.
        """
        zm = self.zone_matrix / self.zone_gain[:, None]
        return np.linalg.eigvals(self._vr.T @ zm @ self._vr)
