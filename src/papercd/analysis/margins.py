"""Gain, phase and delay margins, Ms and Mt of a loop with exact dead times.

The loop transfer function ``L(jw) = C_fb(jw) G(jw)`` (``C_fb = -C_y`` of the
controller's linear form, ``G`` the FOPDT process with its exact dead time)
is evaluated on a grid fine enough for the dead times (see
:func:`papercd.analysis._core.frequency_grid`, refined where the Nyquist
curve turns fast), and every crossing or peak is then refined on the exact
response: crossings by bisection (60 halvings: the bracket shrinks below
double precision), peaks by golden-section search. Bisection is written
out here instead of calling ``scipy.optimize.brentq`` once per crossing
because all crossings of all plants of a batch are refined at once, one
vectorised evaluation per halving.

Conventions follow ``control.stability_margins``: the gain margin is the
one closest to 1 (in log) among the phase crossovers (``L`` real and
negative), the phase margin the smallest in magnitude among the gain
crossovers (``|L| = 1``), in ``[-180, 180)`` degrees. The delay margin is
the smallest extra plant dead time that destabilises a stable loop,
``min_i phi_i / w_i`` over the gain crossovers with ``phi_i = angle L(j w_i)
+ pi`` wrapped to ``[0, 2 pi)``; it is 0 for an unstable loop and infinite
when there is no gain crossover. ``Ms = max |1 / (1 + L)|`` and
``Mt = max |L / (1 + L)|`` are reported as ``inf`` for an unstable loop (a
peak of the sensitivity of an unstable loop says nothing about robustness).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..control.base import Controller
from ._core import EPS_SHIFT, ControllerEval, PlantSet, as_plantset, frequency_grid, plant_response
from .stability import _count

__all__ = ["Margins", "margins"]

#: Loop gain below which phase crossovers are not reported (a gain margin above 50 is reported as inf).
_GM_CAP_GAIN = 0.02

_FIELDS = ("gm", "pm", "dm", "ms", "mt", "w_pc", "w_gc", "w_dm", "w_ms", "w_mt", "stable", "n_unstable")


@dataclass
class Margins:
    """Robustness figures of one loop (scalars) or a batch of plants (``(B,)`` arrays).

    Attributes
    ----------
    gm : float
        Gain margin (ratio, not dB); ``inf`` without a phase crossover where
        ``|L| >= 0.02`` (a gain margin above 50 is not resolved: with a dead
        time there are infinitely many phase crossovers of vanishing gain).
    pm : float
        Phase margin in degrees; ``inf`` without a gain crossover.
    dm : float
        Delay margin in seconds (extra plant dead time that destabilises).
    ms, mt : float
        Peak sensitivity ``max |1/(1+L)|`` and complementary sensitivity
        ``max |L/(1+L)|``; ``inf`` for an unstable loop.
    w_pc, w_gc, w_dm, w_ms, w_mt : float
        Frequencies (rad/s) of the gain margin (phase crossover), the phase
        margin (gain crossover), the crossover that sets the delay margin,
        and of the two peaks; ``nan`` when undefined.
    stable : bool
        Closed-loop stability with the exact dead times (argument principle).
    n_unstable : int
        Number of closed-loop roots in the right half plane.
    gain_crossovers, phase_crossovers : list of numpy.ndarray
        All gain crossovers, and the phase crossovers with ``|L| >= 0.02``,
        one array per plant.
    discrete : bool
        Whether the sampled loop (discrete controller, ZOH process) was analysed.
    """

    gm: Any
    pm: Any
    dm: Any
    ms: Any
    mt: Any
    w_pc: Any
    w_gc: Any
    w_dm: Any
    w_ms: Any
    w_mt: Any
    stable: Any
    n_unstable: Any
    gain_crossovers: list = field(default_factory=list, repr=False)
    phase_crossovers: list = field(default_factory=list, repr=False)
    discrete: bool = False

    def to_dict(self) -> dict[str, Any]:
        """The scalar figures as a dict (lists for a batch)."""
        out: dict[str, Any] = {}
        for k in _FIELDS:
            v = getattr(self, k)
            out[k] = v.tolist() if isinstance(v, np.ndarray) else v
        return out

    def to_pandas(self):
        """One row per plant with the figures of :data:`_FIELDS`."""
        import pandas as pd

        return pd.DataFrame({k: np.atleast_1d(getattr(self, k)) for k in _FIELDS})


class _Loop:
    """Exact ``L`` of a controller and a batch of plants, at grid points or (plant, frequency) pairs."""

    def __init__(self, ctrl: ControllerEval, plants: PlantSet) -> None:
        self.ctrl, self.plants = ctrl, plants

    def grid(self, w: np.ndarray) -> np.ndarray:
        _, cy, _ = self.ctrl.response(1j * w)
        return -cy[None, :] * plant_response(self.plants, 1j * w, self.ctrl.ts)

    def pairs(self, idx: np.ndarray, w: np.ndarray) -> np.ndarray:
        if idx.size == 0:
            return np.zeros(0, dtype=complex)
        _, cy, _ = self.ctrl.response(1j * w)
        return -cy * plant_response(self.plants.take(idx), 1j * w, self.ctrl.ts, pairs=True)


def _bisect(fun, idx: np.ndarray, lo: np.ndarray, hi: np.ndarray, n_iter: int = 40) -> np.ndarray:
    """Vectorised Illinois (modified regula falsi) root of ``fun(idx, w)`` on brackets with a sign change.

    Every bracket keeps a sign change, so the iteration cannot leave it; the
    Illinois halving makes it converge superlinearly. It stops once every
    bracket is below 1e-12 relative width or its residual below 1e-13 of the
    initial one.
    """
    a, b = lo.astype(float).copy(), hi.astype(float).copy()
    fa, fb = fun(idx, a), fun(idx, b)
    scale = np.maximum(np.abs(fa), np.abs(fb))
    for _ in range(n_iter):
        with np.errstate(invalid="ignore", divide="ignore"):
            c = b - fb * (b - a) / (fb - fa)
        bad = ~np.isfinite(c) | (c <= np.minimum(a, b)) | (c >= np.maximum(a, b))
        c = np.where(bad, 0.5 * (a + b), c)
        fc = fun(idx, c)
        same = np.sign(fc) == np.sign(fb)
        a, fa = np.where(same, a, b), np.where(same, 0.5 * fa, fb)
        b, fb = c, fc
        if np.all((np.abs(b - a) <= 1e-12 * np.abs(b)) | (np.abs(fb) <= 1e-13 * scale)):
            break
    return b


def _golden_max(fun, idx: np.ndarray, lo: np.ndarray, hi: np.ndarray, n_iter: int = 30):
    """Vectorised golden-section search for the maximum of ``fun(idx, w)`` on ``[lo, hi]``.

    One evaluation per step for all brackets at once (each needs one new point).
    """
    g = (np.sqrt(5.0) - 1.0) / 2.0
    a, b = lo.astype(float).copy(), hi.astype(float).copy()
    c, d = b - g * (b - a), a + g * (b - a)
    f = fun(np.concatenate([idx, idx]), np.concatenate([c, d]))
    fc, fd = f[:idx.size], f[idx.size:]
    for _ in range(n_iter):
        left = fc > fd  # maximum in [a, d]: the old c becomes the new d
        b = np.where(left, d, b)
        a = np.where(left, a, c)
        new = np.where(left, b - g * (b - a), a + g * (b - a))
        fnew = fun(idx, new)
        c, d, fc, fd = (np.where(left, new, d), np.where(left, c, new), np.where(left, fnew, fd),
                        np.where(left, fc, fnew))
    w = np.where(fc > fd, c, d)
    return w, np.maximum(fc, fd)


def _peak(loop: _Loop, w: np.ndarray, vals: np.ndarray, kind: str, n_peaks: int = 3, n_iter: int = 30):
    """Refined maximum over frequency of |S| or |T| per plant: ``(peak, w_peak)``."""
    nb = vals.shape[0]

    def fun(idx: np.ndarray, ww: np.ndarray) -> np.ndarray:
        lv = loop.pairs(idx, ww)
        return np.abs(1.0 / (1.0 + lv)) if kind == "s" else np.abs(lv / (1.0 + lv))

    idx_list, lo_list, hi_list = [], [], []
    n = w.size
    for b in range(nb):
        v = vals[b]
        interior = np.flatnonzero((v[1:-1] >= v[:-2]) & (v[1:-1] >= v[2:])) + 1
        cand = interior[np.argsort(v[interior])[::-1][:n_peaks]] if interior.size else np.zeros(0, int)
        for k in cand:
            idx_list.append(b)
            lo_list.append(w[max(k - 1, 0)])
            hi_list.append(w[min(k + 1, n - 1)])
    best = np.max(vals, axis=1)
    w_best = w[np.argmax(vals, axis=1)]
    if idx_list:
        idx = np.array(idx_list)
        wr, fr = _golden_max(fun, idx, np.array(lo_list), np.array(hi_list), n_iter)
        for j, b in enumerate(idx):
            if fr[j] > best[b]:
                best[b], w_best[b] = fr[j], wr[j]
    return best, w_best


def _margins_core(ctrl: ControllerEval, plants: PlantSet, eps: float = EPS_SHIFT, *, only_ms: bool = False,
                  peak_iter: int = 30) -> dict[str, Any]:
    """All figures per plant as arrays; ``only_ms`` computes just stability and Ms (the tuner's constraints).

    ``peak_iter`` golden-section steps refine each peak of ``|S|`` from its grid bracket (30: the
    bracket shrinks by 1e-6; the tuner's search uses fewer, its final check the full 30).
    """
    grid = frequency_grid(ctrl, plants, eps=eps)
    n_unst, resolved, w = _count(ctrl, plants, grid, eps)
    stable = (n_unst == 0) & resolved
    w = w[w > 0]
    loop = _Loop(ctrl, plants)
    lv = loop.grid(w)
    nb = plants.size
    if only_ms:
        with np.errstate(divide="ignore", invalid="ignore"):
            ms, w_ms = _peak(loop, w, np.abs(1.0 / (1.0 + lv)), "s", n_iter=peak_iter)
        return {"ms": np.where(stable, ms, np.inf), "w_ms": w_ms, "stable": stable, "n_unstable": n_unst}

    # --- gain crossovers |L| = 1
    with np.errstate(divide="ignore"):
        h = np.log(np.abs(lv))
    sb, sk = np.nonzero(np.sign(h[:, :-1]) != np.sign(h[:, 1:]))
    wg = _bisect(lambda i, x: np.log(np.abs(loop.pairs(i, x))), sb, w[sk], w[sk + 1]) if sb.size else np.zeros(0)
    lg = loop.pairs(sb, wg)
    # --- phase crossovers: Im L = 0 with Re L < 0
    im = lv.imag
    pb, pk = np.nonzero((np.sign(im[:, :-1]) != np.sign(im[:, 1:]))
                        & ((lv.real[:, :-1] < 0) | (lv.real[:, 1:] < 0)))
    wp = _bisect(lambda i, x: loop.pairs(i, x).imag, pb, w[pk], w[pk + 1]) if pb.size else np.zeros(0)
    lp = loop.pairs(pb, wp)
    # phase crossovers with |L| < 0.02 (GM > 50) are not searched for: a dead time makes infinitely many
    keep = (lp.real < 0) & (np.abs(lp) >= _GM_CAP_GAIN)
    pb, wp, lp = pb[keep], wp[keep], lp[keep]

    out = {k: np.full(nb, np.nan) for k in ("gm", "pm", "dm", "w_pc", "w_gc", "w_dm")}
    out["gm"][:] = np.inf
    out["pm"][:] = np.inf
    out["dm"][:] = np.inf
    gcs, pcs = [], []
    for b in range(nb):
        sel = pb == b
        pcs.append(np.sort(wp[sel]))
        if sel.any():
            with np.errstate(divide="ignore"):
                gms = 1.0 / np.abs(lp[sel])
            j = int(np.argmin(np.abs(np.log(gms))))
            out["gm"][b], out["w_pc"][b] = gms[j], wp[sel][j]
        sel = sb == b
        gcs.append(np.sort(wg[sel]))
        if sel.any():
            ang = np.angle(lg[sel])
            pms = np.remainder(np.degrees(ang), 360.0) - 180.0
            j = int(np.argmin(np.abs(pms)))
            out["pm"][b], out["w_gc"][b] = pms[j], wg[sel][j]
            dms = np.remainder(ang + np.pi, 2 * np.pi) / wg[sel]
            j = int(np.argmin(dms))
            out["dm"][b], out["w_dm"][b] = dms[j], wg[sel][j]
    out["dm"] = np.where(stable, out["dm"], 0.0)
    out["w_dm"] = np.where(stable, out["w_dm"], np.nan)

    with np.errstate(divide="ignore", invalid="ignore"):
        sv = np.abs(1.0 / (1.0 + lv))
        tv = np.abs(lv / (1.0 + lv))
    ms, w_ms = _peak(loop, w, sv, "s")
    mt, w_mt = _peak(loop, w, tv, "t")
    out["ms"] = np.where(stable, ms, np.inf)
    out["mt"] = np.where(stable, mt, np.inf)
    out["w_ms"], out["w_mt"] = w_ms, w_mt
    out["stable"], out["n_unstable"] = stable, n_unst
    out["gain_crossovers"], out["phase_crossovers"] = gcs, pcs
    return out


def margins(plant: Any, controller: Controller, index: int = 0, *, discrete: bool = False) -> Margins:
    """Gain, phase and delay margins, Ms, Mt and stability of a loop with exact dead times.

    Parameters
    ----------
    plant : FOPDT
        The process; a batch of plants gives ``(B,)`` arrays.
    controller : Controller
        Any papercd controller (its ``linear_form(index)``).
    index : int
        Which element of a batched controller.
    discrete : bool
        Analyse the sampled loop the engine runs (discrete controller at
        ``z = e^{j w ts}``, exact ZOH process) instead of the continuous
        equivalent; frequencies then stop at ``pi / ts``.

    Returns
    -------
    Margins

    Examples
    --------
    >>> import papercd as pc
    >>> from papercd.analysis import margins
    >>> m = margins(pc.FOPDT(1.14, 2.43, 8.0), pc.PI(0.133, 0.133 / 2.43, ts=0.01))
    >>> round(m.pm, 1), round(m.dm, 1), bool(m.stable)
    (61.4, 17.2, True)
    """
    ps = as_plantset(plant)
    ctrl = ControllerEval.of(controller, index, discrete)
    out = _margins_core(ctrl, ps)
    if ps.size == 1:
        scal = {k: (bool(out[k][0]) if k == "stable" else int(out[k][0]) if k == "n_unstable"
                    else float(out[k][0])) for k in _FIELDS}
        return Margins(**scal, gain_crossovers=out["gain_crossovers"], phase_crossovers=out["phase_crossovers"],
                       discrete=discrete)
    return Margins(**{k: out[k] for k in _FIELDS}, gain_crossovers=out["gain_crossovers"],
                   phase_crossovers=out["phase_crossovers"], discrete=discrete)
