"""The steady state of a CD beam: the profile an actuator setting leaves, best or under a tuning's penalties.

:class:`SteadyStateProblem` is one quadratic program (OSQP, sparse, set up
once and re-solved with warm start for each disturbance profile):

``min_u  1/2 ||sum_b G_b K_b u_b + d - r - mu 1||^2
+ 1/2 sum_b s_b (w_u,b ||u_b - u_ref,b||^2 + w_bend,b ||D2 u_b||^2)``

over every beam's *static* limits (range, first and second differences,
average; a move limit does not bind in steady state), with ``mu`` free (the
profile's mean is MD control's business, so it is not counted) and ``s_b``
the mean diagonal of ``K_b^2 G_b^T G_b`` (dimensionless weights).

With zero weights on the true process it is the *best achievable* profile:
what remains of a disturbance after the best feasible actuator setting, the
physical limit of any CD controller (:func:`papercd.analysis.cd_performance.best_achievable`).
With a CD-MPC's weights on its model it is that controller's steady state
(:meth:`papercd.control.cd.CDMPC.predict_steady_state`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from .limits import ActuatorLimits

__all__ = ["SteadyStateProblem", "SteadyState", "beam_scales"]


def beam_scales(gk: Any, slices: Sequence[slice]) -> np.ndarray:
    """``s_b``: the mean diagonal of ``(G_b K_b)^T (G_b K_b)`` per beam (at least a tiny positive number).

    Parameters
    ----------
    gk : array_like or sparse matrix (M, N)
        Interaction matrix with each column multiplied by its zone's gain.
    slices : sequence of slice
        Columns of each beam.

    Returns
    -------
    numpy.ndarray (n_beams,)
    """
    from scipy import sparse

    g = sparse.csc_matrix(gk)
    diag = np.asarray(g.multiply(g).sum(axis=0)).ravel()
    out = np.array([float(np.mean(diag[sl])) if sl.stop > sl.start else 1.0 for sl in slices])
    return np.where(out > 0, out, 1e-300)


@dataclass
class SteadyState:
    """A steady state: the actuator profile, the profile it leaves, its CD 2-sigma.

    Attributes
    ----------
    u : numpy.ndarray (N,)
        Actuator profile (every beam, beam after beam).
    profile : numpy.ndarray (M,)
        ``G K u + d`` with its mean removed.
    two_sigma : float
        ``2 std(profile)``.
    status : str
        OSQP's status of the solve.
    """

    u: np.ndarray
    profile: np.ndarray
    two_sigma: float
    status: str


class SteadyStateProblem:
    """The steady-state QP of a set of beams on one profile (module docstring).

    Parameters
    ----------
    gk : array_like or sparse matrix (M, N)
        Interaction matrix (unit peak) with each column multiplied by its
        zone's static gain ``K``.
    slices : sequence of slice, optional
        Columns of each beam (default: one beam).
    limits : ActuatorLimits or sequence of them, optional
        One per beam (default unlimited).
    weight_u, weight_bend : float or sequence of float
        Dimensionless penalties per beam on ``||u_b - u_ref,b||^2`` and
        ``||D2 u_b||^2`` (``>= 0``; 0 and 0: the best achievable).
    u_ref : array_like (N,), optional
        Actuator setpoints (default 0, the operating point).
    ridge : float
        A relative ridge ``ridge * s_b`` on every actuator, so the problem
        stays strictly convex when the weights are zero and a zone has no
        response (off the sheet); ``1e-9`` changes a profile by far less than
        the solver's tolerance.
    eps : float
        OSQP's absolute and relative tolerance.
    """

    def __init__(self, gk: Any, slices: Sequence[slice] | None = None, limits: Any = None, *,
                 weight_u: Any = 0.0, weight_bend: Any = 0.0, u_ref: Any = None, ridge: float = 1e-9,
                 eps: float = 1e-9) -> None:
        import osqp
        from scipy import sparse

        g = sparse.csc_matrix(gk, dtype=float)
        m, n = g.shape
        self.n_bins, self.n_zones = m, n
        self.slices = [slice(0, n)] if slices is None else list(slices)
        nb = len(self.slices)
        if sum(sl.stop - sl.start for sl in self.slices) != n:
            raise ValueError(f"the beams' slices cover {sum(sl.stop - sl.start for sl in self.slices)} columns, "
                             f"gk has {n}")
        self.limits = _per_beam("limits", limits, nb, ActuatorLimits())
        wu = _per_beam("weight_u", weight_u, nb, 0.0)
        wb = _per_beam("weight_bend", weight_bend, nb, 0.0)
        for name, vals in (("weight_u", wu), ("weight_bend", wb)):
            if any(not np.isfinite(v) or v < 0 for v in vals):
                raise ValueError(f"{name} must be finite and >= 0 for every beam, got {vals}")
        s = beam_scales(g, self.slices)
        self.scales = s
        self.u_ref = np.zeros(n) if u_ref is None else np.broadcast_to(np.asarray(u_ref, dtype=float), (n,)).copy()
        self._g = g
        # Penalties: diagonal (u_ref, ridge) and the bending term per beam.
        blocks, diag_w = [], np.empty(n)
        for b, sl in enumerate(self.slices):
            nz = sl.stop - sl.start
            diag_w[sl] = (wu[b] + ridge) * s[b]
            if nz >= 3 and wb[b] > 0:
                d2 = sparse.diags([np.ones(nz - 2), -2 * np.ones(nz - 2), np.ones(nz - 2)], [0, 1, 2],
                                  shape=(nz - 2, nz))
                blocks.append(wb[b] * s[b] * (d2.T @ d2))
            else:
                blocks.append(sparse.csc_matrix((nz, nz)))
        self._wdiag = diag_w
        r = sparse.block_diag(blocks, format="csc") + sparse.diags(diag_w)
        ones = np.asarray(g.sum(axis=0)).ravel()  # 1^T G K
        p = sparse.bmat([[g.T @ g + r, sparse.csc_matrix(-ones[:, None])],
                         [sparse.csc_matrix(-ones[None, :]), sparse.csc_matrix([[float(m)]])]], format="csc")
        rows, lo, hi = [sparse.identity(n, format="csc")], [], []
        box_lo, box_hi = np.empty(n), np.empty(n)
        for b, sl in enumerate(self.slices):
            box_lo[sl], box_hi[sl] = self.limits[b].range_bounds(sl.stop - sl.start)
        lo.append(box_lo)
        hi.append(box_hi)
        for b, sl in enumerate(self.slices):
            a_b, l_b, h_b = self.limits[b].coupling_rows(sl.stop - sl.start)
            if a_b.shape[0]:
                rows.append(sparse.hstack([sparse.csc_matrix((a_b.shape[0], sl.start)), a_b,
                                           sparse.csc_matrix((a_b.shape[0], n - sl.stop))]))
                lo.append(l_b)
                hi.append(h_b)
        a = sparse.hstack([sparse.vstack(rows), sparse.csc_matrix((sum(r_.shape[0] for r_ in rows), 1))],
                          format="csc")
        self._l, self._u = np.concatenate(lo), np.concatenate(hi)
        self._solver = osqp.OSQP()
        self._solver.setup(sparse.triu(p, format="csc"), np.zeros(n + 1), a, self._l, self._u, verbose=False,
                           eps_abs=eps, eps_rel=eps, polishing=False, max_iter=200000, warm_starting=True)

    def solve(self, disturbance: Any, target: Any = None) -> SteadyState:
        """The steady state for one disturbance profile.

        Parameters
        ----------
        disturbance : array_like (M,)
            The profile with every actuator at its operating point (0).
        target : array_like (M,), optional
            Target profile (default flat).

        Returns
        -------
        SteadyState
        """
        d = np.asarray(disturbance, dtype=float)
        if d.shape != (self.n_bins,) or not np.all(np.isfinite(d)):
            raise ValueError(f"disturbance must be a finite profile of {self.n_bins} bins, got shape {d.shape}")
        c = d - (0.0 if target is None else np.asarray(target, dtype=float))
        n = self.n_zones
        q = np.empty(n + 1)
        q[:n] = self._g.T @ c - self._wdiag * self.u_ref
        q[n] = -c.sum()
        self._solver.update(q=q)
        res = self._solver.solve(raise_error=False)
        status = str(res.info.status)
        if res.x is None or not np.all(np.isfinite(res.x[:n])):
            raise RuntimeError(f"the steady-state QP failed ({status})")
        u = np.asarray(res.x[:n], dtype=float)
        prof = self._g @ u + d
        prof = prof - prof.mean()
        return SteadyState(u=u, profile=prof, two_sigma=float(2.0 * prof.std()), status=status)


def _per_beam(name: str, value: Any, nb: int, default: Any) -> list[Any]:
    """A value per beam from one value or a sequence of ``nb``."""
    if value is None:
        return [default] * nb
    if isinstance(value, (list, tuple)):
        if len(value) != nb:
            raise ValueError(f"{name} must have one entry per beam ({nb}), got {len(value)}")
        return [default if v is None else v for v in value]
    return [value] * nb
