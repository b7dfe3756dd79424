"""The industrial-style CD baseline: a steady-state QP every scan (OSQP).

``min ||y_ss(u) - r||^2 + w_u ||u - u_ref||^2 + w_b ||D2 u||^2`` subject to the
actuator constraints, with a dead-time-aware prediction of the moves still in
transit and a move filter.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..._validation import as_param, check_scalar_positive
from ...plant.fopdt import FOPDT
from ._internal_model import InternalModelLoop
from .base import cd_kind
from .limits import ActuatorLimits, ConstraintProjector, _copy_warm, _solve_warm

__all__ = ["SteadyStateCDMPC", "design_steady_state_mpc"]


class SteadyStateCDMPC(InternalModelLoop):
    """Steady-state constrained QP controller in the style of industrial CD-MPC.

    Every interval (scan):

    1. An internal model of the zone outputs (the shared FOPDT with the
       zone's measurement delay, exact at ``ts``, driven by the applied
       profile and passed through the same exponential filter as the
       measurement) says how much of the applied profile the measured
       profile already shows; the rest is *in transit* (dead-time aware).
    2. The predicted steady-state profile for a new profile ``u`` is
       ``y_ss(u) = y_meas + G (K u - x_f)``, and the QP

       ``min ||y_ss(u) - r - mu 1||^2 + w_u s ||u - u_ref||^2 + w_b s ||D2 u||^2``

       (``mu`` free: the mean is MD's business; ``s`` the mean diagonal of
       ``K^2 G^T G`` so the weights are dimensionless) is solved subject to
       range, neighbour first and second difference limits and
       ``|u - u_now| <= max_move / alpha`` with OSQP.
    3. The move filter applies ``u_now + alpha (u* - u_now)``: a convex
       combination of two feasible profiles, so still feasible, and a move
       no larger than ``max_move``.

    Parameters
    ----------
    G : array_like (M, N)
        The controller's interaction matrix (unit peak).
    model : FOPDT
        Zone dynamics as the controller sees them: gain ``K``, ``T`` and the
        measurement delay (:func:`zone_model` with the least-squares gain 1,
        i.e. ``K`` itself); a batch of ``N`` or one shared.
    ts : float
        Control interval (scan time).
    limits : ActuatorLimits, optional
        Beam limits.
    weight_u, weight_bend : float
        Dimensionless weights of actuator deviation from ``u_ref`` and of
        bending (``>= 0``).
    move_filter : float
        ``alpha`` in ``(0, 1]``.
    filter_factor : float
        The separation's exponential filter factor (replicated on the model).
    u_ref : array_like, optional
        Reference actuator profile for the ``w_u`` term (default ``u0``).
    target : array_like (M,), optional
        Target CD profile (default flat).
    """

    def __init__(self, G: Any, model: FOPDT, ts: float, limits: ActuatorLimits | None = None, *,
                 weight_u: float = 1e-3, weight_bend: float = 1e-2, move_filter: float = 0.5,
                 filter_factor: float = 1.0, u_ref: Any = None, target: Any = None) -> None:
        self.G = np.asarray(G, dtype=float)
        if self.G.ndim != 2:
            raise ValueError(f"G must be a 2-D (bins x zones) matrix, got shape {self.G.shape}")
        m, n = self.G.shape
        self.n_zones, self.n_bins = n, m
        if not isinstance(model, FOPDT) or model.batch_size not in (1, n):
            raise ValueError(f"model must be a FOPDT with batch size 1 or {n}")
        self.model = model
        self.ts = check_scalar_positive("ts", ts)
        self.limits = limits if limits is not None else ActuatorLimits()
        self.weight_u = float(as_param("weight_u", weight_u, lo=0.0)[0])
        self.weight_bend = float(as_param("weight_bend", weight_bend, lo=0.0)[0])
        self.move_filter = float(as_param("move_filter", move_filter, lo=0.0, hi=1.0, lo_open=True)[0])
        self.filter_factor = float(as_param("filter_factor", filter_factor, lo=0.0, hi=1.0, lo_open=True)[0])
        self.target = np.zeros(m) if target is None else np.asarray(target, dtype=float)
        if self.target.shape != (m,):
            raise ValueError(f"target must have shape ({m},), got {self.target.shape}")
        self._u_ref_arg = u_ref
        self.projector = ConstraintProjector(self.limits, n)
        self.counts = {"solved": 0, "failed": 0}
        self._setup_qp()
        self.reset()

    def _setup_qp(self) -> None:
        import osqp
        from scipy import sparse

        m, n = self.n_bins, self.n_zones
        k = np.broadcast_to(self.model.gain, (n,)).astype(float)
        gk = self.G * k[None, :]
        self._gk = gk
        h = gk.T @ gk
        s = float(np.mean(np.diag(h)))
        self._lam_u = self.weight_u * s
        d2 = np.diff(np.eye(n), 2, axis=0) if n >= 3 else np.zeros((0, n))
        hu = h + self._lam_u * np.eye(n) + self.weight_bend * s * (d2.T @ d2)
        ones = gk.sum(axis=0)  # 1^T G K
        p = np.zeros((n + 1, n + 1))
        p[:n, :n] = hu
        p[:n, n] = -ones
        p[n, :n] = -ones
        p[n, n] = m
        self._P = 2.0 * p
        rows = [sparse.hstack([sparse.identity(n), sparse.csc_matrix((n, 1))])]
        lo_d, hi_d = [], []
        lim = self.limits
        if lim.max_diff1 is not None and n >= 2:
            rows.append(sparse.hstack([sparse.csc_matrix(np.diff(np.eye(n), 1, axis=0)),
                                       sparse.csc_matrix((n - 1, 1))]))
            lo_d.append(np.full(n - 1, -lim.max_diff1 * (1 - 1e-6)))
            hi_d.append(np.full(n - 1, lim.max_diff1 * (1 - 1e-6)))
        if lim.max_diff2 is not None and n >= 3:
            rows.append(sparse.hstack([sparse.csc_matrix(d2), sparse.csc_matrix((n - 2, 1))]))
            lo_d.append(np.full(n - 2, -lim.max_diff2 * (1 - 1e-6)))
            hi_d.append(np.full(n - 2, lim.max_diff2 * (1 - 1e-6)))
        self._lo_d = np.concatenate(lo_d) if lo_d else np.zeros(0)
        self._hi_d = np.concatenate(hi_d) if hi_d else np.zeros(0)
        a = sparse.vstack(rows, format="csc")
        self._qp = osqp.OSQP()
        self._qp.setup(sparse.csc_matrix(np.triu(self._P)), np.zeros(n + 1), a,
                       np.concatenate([np.full(n, -np.inf), self._lo_d]),
                       np.concatenate([np.full(n, np.inf), self._hi_d]),
                       # No polishing: OSQP prints a line whenever polishing finds no active set (an
                       # unconstrained optimum), and 1e-8 is far inside the 1e-6 tightening margin.
                       verbose=False, eps_abs=1e-8, eps_rel=1e-8, polishing=False, max_iter=20000,
                       warm_starting=True)

    def reset(self, u0: Any = 0.0) -> None:
        """Start again from the feasible actuator profile ``u0``."""
        n = self.n_zones
        u0 = np.broadcast_to(as_param("u0", u0), (n,)).astype(float)
        viol = self.limits.max_violation(u0)
        if viol > 0:
            raise ValueError(f"the initial actuator profile u0 violates the limits by {viol:g}")
        self._u = u0.copy()
        self.u_ref = u0.copy() if self._u_ref_arg is None else np.broadcast_to(
            as_param("u_ref", self._u_ref_arg), (n,)).astype(float)
        self._sim = self.model.discretize(self.ts, batch_size=n, u0=u0)
        self._xf: np.ndarray | None = None
        self._warm: tuple[np.ndarray, np.ndarray, float] | None = None
        self._u_manual: np.ndarray | None = None

    @property
    def _projectors(self) -> list[ConstraintProjector]:
        return [self.projector]

    @property
    def _slices(self) -> list[slice]:
        return [slice(None)]

    def step(self, cd_profile: Any) -> np.ndarray:
        """One scan: the separated CD profile (M,) in, the applied actuator profile (N,) out."""
        y = np.asarray(cd_profile, dtype=float)
        n = self.n_zones
        self._filter_model()
        if self._u_manual is not None:
            # manual: the operator's profile through the limits; the internal model follows it
            return self._manual_step()
        c = y - self.target - self.G @ self._xf
        q = np.zeros(n + 1)
        q[:n] = 2.0 * (self._gk.T @ c - self._lam_u * self.u_ref)
        q[n] = -2.0 * c.sum()
        lo, hi = self.limits.box(self._u, n)
        if self.limits.max_move is not None:
            # the move filter scales the move down by alpha, so the QP may ask for max_move / alpha
            wide = ActuatorLimits(self.limits.u_min, self.limits.u_max, self.limits.max_move / self.move_filter)
            lo, hi = wide.box(self._u, n)
        self._qp.update(q=q, l=np.concatenate([lo, self._lo_d]), u=np.concatenate([hi, self._hi_d]))
        res, self._warm = _solve_warm(self._qp, self._warm)  # a failure holds the profile (below)
        ok = int(res.info.status_val) in (1, 2)  # OSQP_SOLVED, OSQP_SOLVED_INACCURATE
        x = None if res.x is None or not ok else np.asarray(res.x[:n], dtype=float)
        if x is None or not np.all(np.isfinite(x)):
            self.counts["failed"] += 1
            u_new = self._u.copy()
        else:
            self.counts["solved"] += 1
            u_new = self._u + self.move_filter * (x - self._u)
        # Numerical safety net: the filtered QP solution is feasible in exact arithmetic.
        return self._apply(self._project(u_new))

    def state(self) -> dict[str, Any]:
        """Everything needed to continue exactly: applied profile, internal model, filter, QP warm start."""
        return {"u": self._u.copy(), "u_ref": self.u_ref.copy(), "sim": self._sim.state(),
                "xf": None if self._xf is None else self._xf.copy(), "warm": _copy_warm(self._warm),
                "u_manual": None if self._u_manual is None else self._u_manual.copy(),
                "counts": dict(self.counts), "projector": self.projector.state(),
                "cls": type(self).__name__, "n_zones": self.n_zones}

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state` of a controller built the same way."""
        if state.get("cls") != type(self).__name__ or state.get("n_zones") != self.n_zones:
            raise ValueError(f"state is of a {state.get('cls')} with {state.get('n_zones')} zones, not of this "
                             f"{type(self).__name__} with {self.n_zones} zones")
        self._u = np.array(state["u"], dtype=float)
        self.u_ref = np.array(state["u_ref"], dtype=float)
        self._sim.load_state(state["sim"])
        self._xf = None if state["xf"] is None else np.array(state["xf"], dtype=float)
        self._warm = _copy_warm(state["warm"])
        self._u_manual = None if state["u_manual"] is None else np.array(state["u_manual"], dtype=float)
        self.counts = dict(state["counts"])
        self.projector.load_state(state["projector"])

    def describe(self) -> dict[str, Any]:
        """Settings as plain values."""
        return {"kind": "steady-state CD-MPC (OSQP)", "weight_u": self.weight_u, "weight_bend": self.weight_bend,
                "move_filter": self.move_filter, "limits": self.limits.to_dict(), "model": repr(self.model)}


# --------------------------------------------------------------------------- the kind "qp"
@cd_kind("qp")
def design_steady_state_mpc(process: Any, limits: ActuatorLimits, scan_time: float, *, filter_factor: float,
                            scan_delay: str = "per_zone", weight_u: float = 1e-3, weight_bend: float = 1e-2,
                            move_filter: float = 0.5) -> tuple[SteadyStateCDMPC, dict[str, Any]]:
    """The steady-state CD-MPC on the process model, with the measurement delay of the scan path.

    Parameters
    ----------
    process : CDProcess
        The process (its model side).
    limits : ActuatorLimits
        The actuator limits.
    scan_time : float
        Update interval.
    filter_factor : float
        The separation filter's factor (the QP's model replicates the filter).
    scan_delay : {"per_zone", "uniform"}
        How the scan path's delay is counted (:func:`~papercd.control.cd.measurement_delay`).
    weight_u, weight_bend, move_filter : float
        See :class:`SteadyStateCDMPC`.

    Returns
    -------
    SteadyStateCDMPC, dict
    """
    from .zone_model import measurement_delay

    dyn = process.dynamics
    # The QP's model replicates the separation filter exactly, so only the measurement delay goes in.
    delay = measurement_delay(dyn, process.model_map, scan_time, scan_delay=scan_delay)
    ctrl = SteadyStateCDMPC(process.G_model, FOPDT(dyn.gain[0], dyn.time_constant[0], delay), scan_time, limits,
                            weight_u=weight_u, weight_bend=weight_bend, move_filter=move_filter,
                            filter_factor=filter_factor)
    return ctrl, dict(weight_u=weight_u, weight_bend=weight_bend, move_filter=move_filter)
