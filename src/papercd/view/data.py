"""What the page draws, computed from the loop's arrays, and the compact binary frames it receives.

* :func:`two_sigma` -- the CD 2-sigma of a profile against its target;
* :func:`variance_partition` -- total, MD, CD and residual variance of a
  window of scans (the paper-industry partition: MD = the variance of the
  scan means, CD = the variance of the average profile, residual = the rest);
* :func:`limit_flags` -- which actuator zones are at a range or bend limit;
* :func:`block_mean` -- a wide profile averaged in blocks of neighbouring bins
  for the heat map (the screen has fewer columns than a 2000-bin gauge);
* :func:`pack` / :func:`unpack` -- a JSON header and float32 arrays in one
  binary body (a 2000-bin profile is 8 kB instead of about 40 kB of JSON
  text, and the browser reads it without parsing numbers).
"""

from __future__ import annotations

import json
import math
import struct
from typing import Any

import numpy as np

__all__ = ["two_sigma", "variance_partition", "limit_flags", "block_edges", "block_mean", "pack", "unpack",
           "AT_RANGE", "AT_DIFF1", "AT_DIFF2", "MAGIC"]

#: flag bits of :func:`limit_flags`
AT_RANGE, AT_DIFF1, AT_DIFF2 = 1, 2, 4
#: first four bytes of a packed body
MAGIC = b"PCDV"


def two_sigma(profile: Any, target: Any = None) -> float:
    """``2 * std`` over the finite bins of ``profile - target`` (NaN when no bin is finite).

    Parameters
    ----------
    profile : array_like (M,)
        A CD profile.
    target : array_like (M,) or float, optional
        Its target (default 0).

    Returns
    -------
    float
    """
    e = np.asarray(profile, dtype=float) - (0.0 if target is None else np.asarray(target, dtype=float))
    e = e[np.isfinite(e)]
    return float(2.0 * e.std()) if e.size else math.nan


def variance_partition(scans: Any) -> dict[str, float]:
    """Variance partition of a window of scans (rows: scans, columns: bins).

    ``total`` is the variance of every finite value about their mean; ``md``
    the variance of the scan means; ``cd`` the variance of the average profile
    (the column means, each bin's mean removed from the grand mean); and
    ``residual = total - md - cd`` (never below 0), what neither explains.
    With one scan ``md`` is 0 and ``cd`` is that scan's own variance.

    Parameters
    ----------
    scans : array_like (K, M)
        The scans; NaN bins are left out.

    Returns
    -------
    dict
        ``total``, ``md``, ``cd``, ``residual`` (NaN when nothing is finite).
    """
    x = np.atleast_2d(np.asarray(scans, dtype=float))
    ok = np.isfinite(x)
    if not ok.any():
        return {"total": math.nan, "md": math.nan, "cd": math.nan, "residual": math.nan}
    xz = np.where(ok, x, 0.0)
    total = float(np.mean((x[ok] - x[ok].mean()) ** 2))
    n_row = ok.sum(axis=1)
    rows = n_row > 0
    row_mean = xz.sum(axis=1)[rows] / n_row[rows]
    md = float(np.mean((row_mean - row_mean.mean()) ** 2))
    # the average profile of the scans with their scan means (MD) removed
    dev = np.where(ok[rows], x[rows] - row_mean[:, None], 0.0)
    n_col = ok[rows].sum(axis=0)
    cols = n_col > 0
    col_mean = dev.sum(axis=0)[cols] / n_col[cols]
    cd = float(np.mean((col_mean - col_mean.mean()) ** 2))
    return {"total": total, "md": md, "cd": cd, "residual": max(total - md - cd, 0.0)}


def limit_flags(u: Any, limits: dict[str, Any] | None, *, rel_tol: float = 1e-3) -> np.ndarray:
    """Which zones are at a limit: bit 1 range (``u_min``/``u_max``), 2 first difference, 4 second difference.

    A zone is *at* a limit when it is within ``rel_tol`` times the limits'
    scale (the largest finite limit, at least 1) of it or beyond: the beam's
    projection puts active constraints on the limit up to the solver's
    tolerance. A first-difference limit marks both zones of the pair, a
    second-difference (bend) limit the middle zone.

    Parameters
    ----------
    u : array_like (N,)
        Actuator profile.
    limits : dict, optional
        ``u_min``, ``u_max`` (numbers or one per zone), ``max_diff1``,
        ``max_diff2`` (None: no limit); the runtime's ``Runtime.Limits``.
    rel_tol : float
        Relative closeness that counts as at the limit.

    Returns
    -------
    numpy.ndarray of uint8 (N,)
    """
    u = np.asarray(u, dtype=float)
    n = u.size
    out = np.zeros(n, dtype=np.uint8)
    if not limits or n == 0:
        return out
    vals = [1.0]
    for k in ("u_min", "u_max", "max_diff1", "max_diff2"):
        v = limits.get(k)
        if v is not None:
            a = np.abs(np.asarray(v, dtype=float))
            if np.isfinite(a).any():
                vals.append(float(np.nanmax(a[np.isfinite(a)])))
    tol = rel_tol * max(vals)
    with np.errstate(invalid="ignore"):
        lo, hi = limits.get("u_min"), limits.get("u_max")
        if lo is not None:
            out[u <= np.broadcast_to(np.asarray(lo, dtype=float), (n,)) + tol] |= AT_RANGE
        if hi is not None:
            out[u >= np.broadcast_to(np.asarray(hi, dtype=float), (n,)) - tol] |= AT_RANGE
        d1 = limits.get("max_diff1")
        if d1 is not None and n >= 2:
            hit = np.abs(np.diff(u)) >= float(d1) - tol
            out[:-1][hit] |= AT_DIFF1
            out[1:][hit] |= AT_DIFF1
        d2 = limits.get("max_diff2")
        if d2 is not None and n >= 3:
            hit = np.abs(u[2:] - 2.0 * u[1:-1] + u[:-2]) >= float(d2) - tol
            out[1:-1][hit] |= AT_DIFF2
    return out


def block_edges(n_bins: int, max_bins: int) -> np.ndarray:
    """Edges of the blocks :func:`block_mean` averages: ``ceil(n_bins / max_bins)`` bins each (the last shorter)."""
    k = max(1, math.ceil(n_bins / max_bins))
    return np.append(np.arange(0, n_bins, k), n_bins)


def block_mean(rows: Any, edges: np.ndarray) -> np.ndarray:
    """Mean of each block of columns (NaN-aware; a block without a finite value is NaN).

    Parameters
    ----------
    rows : array_like (K, M) or (M,)
        Profiles.
    edges : numpy.ndarray
        From :func:`block_edges`.

    Returns
    -------
    numpy.ndarray (K, B) or (B,), float64
    """
    x = np.asarray(rows, dtype=float)
    one = x.ndim == 1
    x = np.atleast_2d(x)
    if edges.size - 1 == x.shape[1]:
        return x[0].copy() if one else x.copy()
    ok = np.isfinite(x)
    s = np.add.reduceat(np.where(ok, x, 0.0), edges[:-1], axis=1)
    c = np.add.reduceat(ok.astype(np.int64), edges[:-1], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(c > 0, s / np.maximum(c, 1), np.nan)
    return out[0] if one else out


def _finite_json(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _finite_json(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite_json(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return _finite_json(x.item())
    if isinstance(x, np.ndarray):
        return _finite_json(x.tolist())
    return x


def pack(header: dict[str, Any], arrays: dict[str, np.ndarray] | None = None) -> bytes:
    """One binary body: ``PCDV``, the header length (uint32 LE), the JSON header, then the arrays.

    Each array is stored as float32 (``f4``) or uint8 (``u1``) little-endian,
    padded to 4 bytes; the header's ``arrays`` lists ``[name, dtype, shape]``
    in order. NaN stays NaN in float32 (the JSON header has ``null`` instead).

    Parameters
    ----------
    header : dict
        JSON-ready values (non-finite floats become ``null``).
    arrays : dict of numpy.ndarray, optional
        Float arrays are sent as float32, unsigned bytes as uint8.

    Returns
    -------
    bytes
    """
    parts, layout = [], []
    for name, a in (arrays or {}).items():
        a = np.asarray(a)
        dt = "u1" if a.dtype == np.uint8 else "f4"
        raw = np.ascontiguousarray(a, dtype="<u1" if dt == "u1" else "<f4").tobytes()
        parts.append(raw + b"\0" * (-len(raw) % 4))
        layout.append([name, dt, list(a.shape)])
    head = json.dumps(_finite_json({**header, "arrays": layout}), separators=(",", ":"),
                      allow_nan=False).encode("utf-8")
    head += b" " * (-len(head) % 4)
    return MAGIC + struct.pack("<I", len(head)) + head + b"".join(parts)


def unpack(body: bytes) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Inverse of :func:`pack` (what the page's JavaScript does; for tests and tools)."""
    if body[:4] != MAGIC:
        raise ValueError("not a packed view body (no PCDV magic)")
    (n,) = struct.unpack("<I", body[4:8])
    header = json.loads(body[8:8 + n].decode("utf-8"))
    pos = 8 + n
    arrays = {}
    for name, dt, shape in header["arrays"]:
        size = int(np.prod(shape)) if shape else 1
        nbytes = size * (1 if dt == "u1" else 4)
        arrays[name] = np.frombuffer(body, dtype="<u1" if dt == "u1" else "<f4", count=size,
                                     offset=pos).reshape(shape)
        pos += nbytes + (-nbytes % 4)
    return header, arrays
