"""Dynamic CD-MPC: a model predictive controller over the whole beam (or several beams), OSQP every scan.

The model is separable (docs/cd-process.md): each beam ``b`` acts on the
profile through its interaction matrix ``G_b`` and its own first-order
dynamics with dead time, the scan path's delay included, sampled exactly at
the scan time. Every scan:

1. An internal model of every zone's output (the zone's FOPDT with its own
   measurement delay, exact at ``ts``, driven by the applied profile)
   passed through the separation's exponential filter is compared with the
   measured (filtered) profile: ``d = y_f - G x_f`` is the disturbance
   estimate (an output step, as in DMC, held over the horizon), which gives
   the integral action. With ``disturbance_model = "kalman"`` the estimate
   is instead the Kalman filter of a static-plus-drift disturbance model
   (:class:`~papercd.control.cd.disturbance_model.ModalKalman`, one filter
   per spatial mode of the drift) on the unfiltered profile (recovered from
   the filtered one by inverting the separation's filter) minus the
   unfiltered model, and its prediction for every scan of the horizon.
2. The zone outputs are predicted over ``Hp`` scans: the *free* response of
   the internal model (the moves still in transit), plus the effect of the
   ``Hc`` future actuator profiles ``U_0 .. U_{Hc-1}`` (held after the
   last) through each beam's step response ``S_b`` (the mean of its zones'
   sampled step responses).
3. The quadratic program

   ``min sum_p 1/2 ||y(k+p) - r - mu_p 1||^2``
   ``+ sum_m 1/2 s_b [w_move ||U_m - U_{m-1}||^2 + c_b(m) (w_u ||U_m - u_ref||^2 + w_bend ||D2 U_m||^2)]``

   is solved by OSQP subject to every beam limit on every ``U_m`` (range,
   move, first and second difference, average). ``mu_p`` is free (the
   profile's mean is MD control's business), ``s_b`` the mean diagonal of
   ``K_b^2 G_b^T G_b`` makes the weights dimensionless, and
   ``c_b(m) = sum_p a_b(p, m)`` (how much of ``U_m`` the error terms see)
   weights the actuator penalties of each planned profile so that the
   closed loop's steady state is exactly the steady-state QP with the same
   weights (:meth:`CDMPC.predict_steady_state`): a plan that holds the
   steady-state profile then satisfies every optimality condition.
4. ``U_0`` is applied (after a projection onto the limits that only mends
   the solver's tolerance); a failed solve or a non-finite measurement holds
   the profile.

The matrices of the QP do not change from scan to scan: OSQP factors them
once, and each scan updates the linear term and the bounds and starts from the
previous plan shifted by one scan (warm start). Two formulations:
``"condensed"`` (the outputs eliminated, the plan's profiles are the
variables) and ``"sparse"`` (the predicted zone outputs kept as variables,
linked to the plan by equality constraints: a block-diagonal Hessian with
more variables). ``benchmarks/bench_cd.py`` measures both.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from ..._validation import as_param, check_scalar_positive
from ...plant.fopdt import FOPDT
from ._internal_model import InternalModelLoop
from .base import cd_kind
from .disturbance_model import ModalKalman
from .limits import ActuatorLimits, ConstraintProjector, _copy_warm, _osqp_rho
from .steady_state import SteadyState, SteadyStateProblem, _per_beam, beam_scales

__all__ = ["CDMPC", "design_cd_mpc", "FORMULATIONS", "step_response"]

#: QP formulations of :class:`CDMPC`.
FORMULATIONS = ("condensed", "sparse")
#: Disturbance estimates of :class:`CDMPC`.
DISTURBANCE_MODELS = ("step", "kalman")


def step_response(model: FOPDT, ts: float, n: int) -> np.ndarray:
    """Sampled unit-gain step responses ``S(p)``, ``p = 0 .. n``, of each plant of a batch (n + 1, B).

    The input steps at ``t = 0`` and is held (zero-order hold); sample ``p``
    is the output at ``p ts``: ``1 - exp(-(p ts - l) / T)`` once the dead
    time ``l`` has passed, else 0 (exact, fractional delays included).

    Parameters
    ----------
    model : FOPDT
        The plants (their time constants and delays; the gain is not used).
    ts : float
        Sample time.
    n : int
        Last sample.

    Returns
    -------
    numpy.ndarray (n + 1, B)
    """
    t = ts * np.arange(n + 1)[:, None] - np.asarray(model.delay, dtype=float)[None, :]
    tau = np.asarray(model.time_constant, dtype=float)[None, :]
    with np.errstate(over="ignore"):
        return np.where(t > 0, 1.0 - np.exp(-np.maximum(t, 0.0) / tau), 0.0)


def _int_option(name: str, value: Any, lo: int, hi: int) -> int:
    if isinstance(value, (bool, np.bool_)) or not float(value).is_integer() or not lo <= int(value) <= hi:
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
    return int(value)


class CDMPC(InternalModelLoop):
    """Dynamic CD model predictive controller over one or several actuator beams (module docstring).

    Parameters
    ----------
    G : array_like (M, N)
        The controller's interaction matrix, unit peak, every beam side by
        side (``N`` = all zones).
    model : FOPDT
        Each zone's dynamics as the controller sees them: gain ``K``, ``T``
        and the measurement delay (dead time plus scan path), a batch of
        ``N`` or one shared by every zone.
    ts : float
        Control interval (the scan time).
    limits : ActuatorLimits or sequence of ActuatorLimits, optional
        One per beam.
    beam_sizes : sequence of int, optional
        Zones per beam (default: one beam of ``N``).
    horizon : int
        Prediction horizon in scans *after the dead time*: the predicted
        scans are ``1 .. n_dead + horizon`` with ``n_dead`` the longest
        measurement delay in whole scans (``>= 1``).
    control_horizon : int
        Planned actuator profiles ``Hc`` (``1 <= Hc <= horizon``).
    weight_move, weight_u, weight_bend : float or sequence of float
        Dimensionless penalties per beam on moves, on the distance from the
        actuator setpoints ``u_ref`` and on picketing (second differences);
        ``>= 0``, and ``weight_move + weight_u > 0`` for every beam (so the
        QP is strictly convex in every direction the profile cannot see).
    filter_factor : float
        The separation's exponential filter factor (replicated on the model).
    u_ref : array_like (N,), optional
        Actuator setpoints (default the reset profile).
    target : array_like (M,), optional
        Target profile (default flat).
    formulation : {"condensed", "sparse"}
        QP formulation (module docstring).
    eps : float
        OSQP's absolute and relative tolerance (``> 0``).
    max_iter : int
        OSQP's iteration limit per scan; a solve that stops there still returns
        the best plan found (``counts["inaccurate"]``).
    disturbance_model : {"step", "kalman"}
        The disturbance estimate (module docstring).
    drift_covariance : array_like (M, M), optional
        ``"kalman"``: the stationary covariance of the drift on the bins
        (e.g. :meth:`papercd.plant.cd.CDDisturbance.drift_covariance` on the
        model map); None: a static disturbance.
    drift_time_constant : float
        ``"kalman"``: the drift's time constant in seconds (``> 0``).
    noise_std : float
        ``"kalman"``: the measurement noise per bin the filter assumes (``>= 0``).
    """

    #: The robust tuning's search space (:func:`papercd.tuning.cd_tuning.tune_cd`): move weights (temporal
    #: tuning) times bending weights (spatial tuning), dimensionless; the other settings are kept.
    search_space = {"weight_move": [1e-4, 3e-4, 1e-3, 3e-3, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0],
                    "weight_bend": [0.0, 1e-3, 1e-2, 0.1, 1.0]}

    def __init__(self, G: Any, model: FOPDT, ts: float, limits: Any = None, *, beam_sizes: Any = None,
                 horizon: int = 4, control_horizon: int = 1, weight_move: Any = 0.02, weight_u: Any = 1e-3,
                 weight_bend: Any = 1e-2, filter_factor: float = 1.0, u_ref: Any = None, target: Any = None,
                 formulation: str = "condensed", eps: float = 1e-5, max_iter: int = 4000,
                 disturbance_model: str = "step", drift_covariance: Any = None, drift_time_constant: float = 1800.0,
                 noise_std: float = 0.0) -> None:
        from scipy import sparse

        g = np.asarray(G.toarray() if sparse.issparse(G) else G, dtype=float)
        if g.ndim != 2 or not np.all(np.isfinite(g)):
            raise ValueError(f"G must be a finite 2-D (bins x zones) matrix, got shape {g.shape}")
        m, n = g.shape
        self.n_bins, self.n_zones = m, n
        self.G = g
        sizes = (n,) if beam_sizes is None else tuple(_int_option("beam_sizes[i]", b, 1, n) for b in beam_sizes)
        if sum(sizes) != n:
            raise ValueError(f"beam_sizes {list(sizes)} add up to {sum(sizes)}, G has {n} zones")
        self.beam_sizes = sizes
        edges = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        self.slices = [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]
        nb = len(sizes)
        self._beam_of = np.repeat(np.arange(nb), sizes)
        if not isinstance(model, FOPDT) or model.batch_size not in (1, n):
            raise ValueError(f"model must be a FOPDT with batch size 1 or {n}")
        self.model = model
        self.ts = check_scalar_positive("ts", ts)
        lims = _per_beam("limits", limits, nb, ActuatorLimits())
        for i, lim in enumerate(lims):
            if not isinstance(lim, ActuatorLimits):
                raise TypeError(f"limits[{i}] must be ActuatorLimits, got {type(lim).__name__}")
        self.limits = lims
        self.horizon = _int_option("horizon", horizon, 1, 200)
        self.control_horizon = _int_option("control_horizon", control_horizon, 1, self.horizon)
        w = {}
        for name, val in (("weight_move", weight_move), ("weight_u", weight_u), ("weight_bend", weight_bend)):
            vals = _per_beam(name, val, nb, 0.0)
            w[name] = [float(as_param(f"{name}", v, lo=0.0)[0]) for v in vals]
        for b in range(nb):
            if w["weight_move"][b] + w["weight_u"][b] <= 0:
                raise ValueError(f"weight_move + weight_u must be > 0 for every beam (beam {b + 1} has both 0): "
                                 "without them the directions the profile cannot see are not determined")
        self.weight_move, self.weight_u, self.weight_bend = w["weight_move"], w["weight_u"], w["weight_bend"]
        self.filter_factor = float(as_param("filter_factor", filter_factor, lo=0.0, hi=1.0, lo_open=True)[0])
        if formulation not in FORMULATIONS:
            raise ValueError(f"formulation must be one of {', '.join(FORMULATIONS)}, got {formulation!r}")
        self.formulation = formulation
        if disturbance_model not in DISTURBANCE_MODELS:
            raise ValueError(f"disturbance_model must be one of {', '.join(DISTURBANCE_MODELS)}, "
                             f"got {disturbance_model!r}")
        self.disturbance_model = disturbance_model
        self.estimator: ModalKalman | None = None
        if disturbance_model == "kalman":
            tau = check_scalar_positive("drift_time_constant", drift_time_constant)
            phi = float(np.exp(-self.ts / tau))
            cov = None if drift_covariance is None else (1.0 - phi * phi) * np.asarray(drift_covariance, dtype=float)
            noise = float(as_param("noise_std", noise_std, lo=0.0)[0])
            self.estimator = ModalKalman(cov, phi, noise, m)
        self.eps = float(as_param("eps", eps, lo=0.0, lo_open=True)[0])
        self.max_iter = _int_option("max_iter", max_iter, 1, 10_000_000)
        self.target = np.zeros(m) if target is None else np.asarray(target, dtype=float)
        if self.target.shape != (m,):
            raise ValueError(f"target must have shape ({m},), got {self.target.shape}")
        self._u_ref_arg = u_ref
        self.projectors = [ConstraintProjector(lim, sl.stop - sl.start) for lim, sl in zip(lims, self.slices)]
        self.counts = {"solved": 0, "inaccurate": 0, "failed": 0, "held": 0}
        self.last_iterations = 0
        self.last_solve_time = 0.0
        self._setup_model()
        self._setup_qp()
        self.reset()

    # ------------------------------------------------------------------ model and QP
    def _setup_model(self) -> None:
        n = self.n_zones
        k = np.broadcast_to(self.model.gain, (n,)).astype(float)
        delay = np.broadcast_to(self.model.delay, (n,)).astype(float)
        self._k = k
        self.n_dead = int(np.floor(delay.max() / self.ts + 1e-9))
        self.hp = self.n_dead + self.horizon
        hp, hc = self.hp, self.control_horizon
        zone_s = step_response(FOPDT(1.0, np.broadcast_to(self.model.time_constant, (n,)), delay), self.ts, hp)
        # One step response per beam (the mean of its zones'): a shared S_b keeps the steady state of the loop
        # exactly the steady-state QP (module docstring); the internal model keeps each zone's own delay.
        sb = np.stack([zone_s[:, sl].mean(axis=1) for sl in self.slices], axis=1)  # (hp + 1, nb)
        self.beam_step = sb
        # a[p - 1, m, b]: effect of U_m on the zone outputs at scan k + p (unit gain), p = 1 .. hp
        s_at = lambda j: np.where(j[:, None] >= 0, sb[np.clip(j, 0, hp)], 0.0)  # noqa: E731
        p = np.arange(1, hp + 1)
        a = np.empty((hp, hc, sb.shape[1]))
        for mm in range(hc):
            a[:, mm] = s_at(p - mm) - (s_at(p - mm - 1) if mm < hc - 1 else 0.0)
        self._a = a
        self._sfree = sb[1:]  # S_b(p), p = 1 .. hp: the part of the free response the plan replaces
        self.effective_weight = a.sum(axis=0)  # c_b(m), (hc, nb)
        if np.any(self.effective_weight <= 0):
            raise ValueError("the prediction horizon does not see every planned profile; increase horizon")

    def _setup_qp(self) -> None:
        import osqp
        from scipy import sparse

        m, n, hp, hc = self.n_bins, self.n_zones, self.hp, self.control_horizon
        gk = sparse.csc_matrix(self.G * self._k[None, :])
        self._gk = gk
        self._gk_t = gk.T.tocsr()
        self._ones_gk = np.asarray(gk.sum(axis=0)).ravel()  # 1^T G K
        s = beam_scales(gk, self.slices)
        self.scales = s
        bz = self._beam_of
        zs = s[bz]
        wm = np.array(self.weight_move)[bz] * zs
        wu = np.array(self.weight_u)[bz] * zs
        self._wm, self._wu = wm, wu
        bend = []
        for b, sl in enumerate(self.slices):
            nz = sl.stop - sl.start
            if nz >= 3 and self.weight_bend[b] > 0:
                d2 = sparse.diags([np.ones(nz - 2), -2 * np.ones(nz - 2), np.ones(nz - 2)], [0, 1, 2],
                                  shape=(nz - 2, nz))
                bend.append(self.weight_bend[b] * s[b] * (d2.T @ d2))
            else:
                bend.append(sparse.csc_matrix((nz, nz)))
        c = self.effective_weight  # (hc, nb)
        ubl = [[None] * hc for _ in range(hc)]
        for mm in range(hc):
            cz = c[mm][bz]
            pen = sparse.diags(cz) @ sparse.block_diag(bend, format="csc") + sparse.diags(cz * wu)
            ubl[mm][mm] = pen + sparse.diags(wm * (2.0 if mm < hc - 1 else 1.0))
            if mm + 1 < hc:
                ubl[mm][mm + 1] = sparse.diags(-wm)
                ubl[mm + 1][mm] = sparse.diags(-wm)
        p_pen = sparse.bmat(ubl, format="csc")
        ones_col = lambda v: sparse.csc_matrix(v.reshape(-1, 1))  # noqa: E731
        if self.formulation == "condensed":
            bmat = (gk.T @ gk).tocoo()
            blocks = [[None] * (hc + 1) for _ in range(hc + 1)]
            for mm in range(hc):
                for mq in range(hc):
                    coef = np.einsum("pi,pj->ij", self._a[:, mm], self._a[:, mq])  # beam x beam
                    blocks[mm][mq] = sparse.csc_matrix((bmat.data * coef[bz[bmat.row], bz[bmat.col]],
                                                        (bmat.row, bmat.col)), shape=(n, n))
            # mu_p couples to U_m through -(a_pm o 1^T G K); mu_p mu_p: M
            cross = np.stack([np.stack([-(self._a[p, mm][bz] * self._ones_gk) for p in range(hp)], axis=1)
                              for mm in range(hc)])  # (hc, n, hp)
            p_uu = sparse.bmat([row[:hc] for row in blocks[:hc]], format="csc") + p_pen
            p_um = sparse.csc_matrix(cross.reshape(hc * n, hp))
            p_full = sparse.bmat([[p_uu, p_um], [p_um.T, sparse.identity(hp) * float(m)]], format="csc")
            n_var = hc * n + hp
            eq_rows = None
        else:
            btt = (self.G.T @ self.G)
            b_s = sparse.csc_matrix(btt)
            p_x = sparse.block_diag([b_s] * hp, format="csc")
            ones_g = self.G.sum(axis=0)
            p_xm = sparse.block_diag([ones_col(-ones_g)] * hp, format="csc")  # (hp n, hp)
            z_um = sparse.csc_matrix((hc * n, hp * n))
            p_full = sparse.bmat([[p_pen, z_um, None], [z_um.T, p_x, p_xm],
                                  [None, p_xm.T, sparse.identity(hp) * float(m)]], format="csc")
            n_var = hc * n + hp * n + hp
            # X_p - sum_m diag(K a_pm) U_m = 0
            blocks = []
            for p in range(hp):
                row = [sparse.diags(-self._k * self._a[p, mm][bz]) for mm in range(hc)]
                row += [sparse.identity(n) if q == p else None for q in range(hp)]
                blocks.append(row)
            eq = sparse.bmat(blocks, format="csc")
            eq_rows = sparse.hstack([eq, sparse.csc_matrix((hp * n, hp))], format="csc")
        self._n_var = n_var
        # constraint rows on U: box of U_0 (range and move), range of U_m (m >= 1), moves (m >= 1), coupling
        rows, lo, hi = [], [], []
        ident = sparse.identity(n, format="csc")

        def place(blocks_by_m: dict[int, Any], nrow: int):
            parts = [blocks_by_m.get(mm, sparse.csc_matrix((nrow, n))) for mm in range(hc)]
            return sparse.hstack(parts + [sparse.csc_matrix((nrow, n_var - hc * n))], format="csc")

        rng_lo, rng_hi = np.empty(n), np.empty(n)
        for lim, sl in zip(self.limits, self.slices):
            rng_lo[sl], rng_hi[sl] = lim.range_bounds(sl.stop - sl.start)
        self._rng_lo, self._rng_hi = rng_lo, rng_hi
        mv = np.concatenate([np.full(sl.stop - sl.start, np.inf if lim.max_move is None else lim.max_move)
                             for lim, sl in zip(self.limits, self.slices)])
        self._mv = mv
        rows.append(place({0: ident}, n))
        lo.append(rng_lo.copy())
        hi.append(rng_hi.copy())  # U_0's box is updated every scan
        has_move = np.isfinite(mv)
        for mm in range(1, hc):
            rows.append(place({mm: ident}, n))
            lo.append(rng_lo)
            hi.append(rng_hi)
            if np.any(has_move):
                sel = sparse.identity(n, format="csr")[np.flatnonzero(has_move)]
                rows.append(place({mm: sel, mm - 1: -sel}, sel.shape[0]))
                lo.append(-mv[has_move])
                hi.append(mv[has_move])
        coup, clo, chi = [], [], []
        for lim, sl in zip(self.limits, self.slices):
            a_b, l_b, h_b = lim.coupling_rows(sl.stop - sl.start)
            if a_b.shape[0]:
                coup.append(sparse.hstack([sparse.csc_matrix((a_b.shape[0], sl.start)), a_b,
                                           sparse.csc_matrix((a_b.shape[0], n - sl.stop))], format="csc"))
                clo.append(l_b)
                chi.append(h_b)
        if coup:
            cmat = sparse.vstack(coup, format="csc")
            for mm in range(hc):
                rows.append(place({mm: cmat}, cmat.shape[0]))
                lo.append(np.concatenate(clo))
                hi.append(np.concatenate(chi))
        if eq_rows is not None:
            rows.append(eq_rows)
            self._eq_slice = slice(sum(r.shape[0] for r in rows[:-1]), sum(r.shape[0] for r in rows))
            lo.append(np.zeros(eq_rows.shape[0]))
            hi.append(np.zeros(eq_rows.shape[0]))
        a_mat = sparse.vstack(rows, format="csc")
        self._qp_lo, self._qp_hi = np.concatenate(lo), np.concatenate(hi)
        self._P, self._A = p_full, a_mat
        self._solver = osqp.OSQP()
        self._solver.setup(sparse.triu(p_full, format="csc"), np.zeros(n_var), a_mat, self._qp_lo, self._qp_hi,
                           verbose=False, eps_abs=self.eps, eps_rel=self.eps, polishing=False,
                           max_iter=self.max_iter, warm_starting=True)
        self.qp_size = {"variables": int(n_var), "constraints": int(a_mat.shape[0]), "nnz_P": int(p_full.nnz),
                        "nnz_A": int(a_mat.nnz)}

    # ------------------------------------------------------------------ loop
    def reset(self, u0: Any = 0.0) -> None:
        """Start again from the feasible actuator profile ``u0`` (the process at steady state there)."""
        n = self.n_zones
        u0 = np.broadcast_to(as_param("u0", u0), (n,)).astype(float)
        for lim, sl in zip(self.limits, self.slices):
            viol = lim.max_violation(u0[sl])
            if viol > 0:
                raise ValueError(f"the initial actuator profile u0 violates the limits by {viol:g}")
        self._u = u0.copy()
        self.u_ref = u0.copy() if self._u_ref_arg is None else np.broadcast_to(
            as_param("u_ref", self._u_ref_arg), (n,)).astype(float)
        self._sim = FOPDT(self._k, np.broadcast_to(self.model.time_constant, (n,)),
                          np.broadcast_to(self.model.delay, (n,))).discretize(self.ts, batch_size=n, u0=u0)
        self._xf: np.ndarray | None = None
        self.last_plan: np.ndarray | None = None
        self._dual: np.ndarray | None = None
        self._rho: float | None = None
        self._u_manual: np.ndarray | None = None
        self._yf_prev: np.ndarray | None = None
        if self.estimator is not None:
            self.estimator.reset()

    @property
    def _projectors(self) -> list[ConstraintProjector]:
        return self.projectors

    @property
    def _slices(self) -> list[slice]:
        return self.slices

    def _free_response(self) -> np.ndarray:
        """Zone outputs at scans ``k + 1 .. k + Hp`` with the profile held (the moves in transit), (Hp, N)."""
        state = self._sim.state()
        out = np.empty((self.hp, self.n_zones))
        for p in range(self.hp):
            self._sim.advance(self._u)
            out[p] = self._sim.output()
        self._sim.load_state(state)
        return out

    def linear_terms(self, cd_profile: Any) -> np.ndarray:
        """The QP's linear term for a measured (filtered, separated) profile, without advancing (for analysis).

        Returns
        -------
        numpy.ndarray
            ``q`` of OSQP's ``1/2 z^T P z + q^T z``.
        """
        y = np.asarray(cd_profile, dtype=float)
        xm = self._sim.output()
        xf = xm.copy() if self._xf is None else self._xf + self.filter_factor * (xm - self._xf)
        return self._q(y - self.G @ xf)

    def _q(self, dhat: np.ndarray) -> np.ndarray:
        """The linear term for a disturbance estimate: one profile (held) or one per predicted scan (Hp, M)."""
        n, hp, hc = self.n_zones, self.hp, self.control_horizon
        bz = self._beam_of
        xfree = self._free_response()
        base = np.atleast_2d(dhat - self.target)
        # c_p = G x_free(p) + d - r - G K S(p) u_prev, one row per p
        gx = xfree @ self.G.T  # (hp, m)
        gku = self._gk @ (self._u[None, :] * self._sfree[:, bz]).T  # (m, hp)
        cp = gx + base - gku.T
        q = np.zeros(self._n_var)
        if self.formulation == "condensed":
            gtc = (self._gk_t @ cp.T).T  # (hp, n): K G^T c_p
            for mm in range(hc):
                q[mm * n:(mm + 1) * n] = np.einsum("pi,pi->i", self._a[:, mm][:, bz], gtc)
            q[hc * n:] = -cp.sum(axis=1)
        else:
            gtc = (self.G.T @ cp.T).T  # (hp, n)
            q[hc * n:hc * n + hp * n] = gtc.ravel()
            q[hc * n + hp * n:] = -cp.sum(axis=1)
        c = self.effective_weight
        for mm in range(hc):
            q[mm * n:(mm + 1) * n] -= c[mm][bz] * self._wu * self.u_ref
        q[:n] -= self._wm * self._u
        return q

    def step(self, cd_profile: Any) -> np.ndarray:
        """One scan: the separated, filtered CD profile (M,) in, the applied actuator profile (N,) out."""
        import time

        y = np.asarray(cd_profile, dtype=float)
        if y.shape != (self.n_bins,):
            raise ValueError(f"cd_profile must have shape ({self.n_bins},), got {y.shape}")
        n, hc = self.n_zones, self.control_horizon
        xm = self._filter_model()
        finite = bool(np.all(np.isfinite(y)))
        if not finite and self.estimator is not None:
            self.estimator.hold()
        if self._u_manual is not None:
            # manual: the operator's profile through the limits; the internal model (and the Kalman
            # estimate) follow, so the return to automatic is bumpless
            if finite and self.estimator is not None:
                self._disturbance_estimate(y, xm)
            self.last_plan = None
            return self._manual_step()
        if not finite:
            # a non-finite measurement: hold the profile (the model still follows what is applied)
            self.counts["held"] += 1
            return self._apply(self._u.copy())
        q = self._q(self._disturbance_estimate(y, xm))
        lo, hi = self._qp_lo.copy(), self._qp_hi.copy()
        box_lo = np.maximum(self._rng_lo, self._u - self._mv)
        box_hi = np.minimum(self._rng_hi, self._u + self._mv)
        lo[:n], hi[:n] = box_lo, box_hi
        t0 = time.perf_counter()
        self._solver.update(q=q, l=lo, u=hi)
        if self.last_plan is not None:
            # The warm start (previous plan shifted by a scan, its multipliers, OSQP's adapted rho) is set
            # explicitly, so a controller restored from state() continues bit for bit.
            if self._rho is not None and _osqp_rho(self._solver) != self._rho:
                self._solver.update_settings(rho=self._rho)
            self._solver.warm_start(x=self._shifted(self.last_plan), y=self._dual)
        res = self._solver.solve(raise_error=False)
        self.last_solve_time = time.perf_counter() - t0
        status = int(res.info.status_val)
        self.last_iterations = int(res.info.iter)
        x = None if res.x is None else np.asarray(res.x, dtype=float)
        # OSQP_SOLVED (1), OSQP_SOLVED_INACCURATE (2), OSQP_MAX_ITER_REACHED (7): the iterate is usable (projected)
        if x is None or status not in (1, 2, 7) or not np.all(np.isfinite(x[:hc * n])):
            self.counts["failed"] += 1
            u_new = self._u.copy()
            self.last_plan = None
        else:
            self.counts["solved" if status == 1 else "inaccurate"] += 1
            self.last_plan = x
            y_dual = None if res.y is None else np.asarray(res.y, dtype=float)
            self._dual = y_dual.copy() if y_dual is not None and np.all(np.isfinite(y_dual)) else None
            self._rho = _osqp_rho(self._solver)
            u_new = x[:n].copy()
            # The solver's tolerance can leave a limit a hair outside: the exact projection mends it.
            u_new = self._project(u_new)
        return self._apply(u_new)

    def _disturbance_estimate(self, y: np.ndarray, xm: np.ndarray) -> np.ndarray:
        """The disturbance the QP plans against: held (step model) or predicted for each scan (Kalman)."""
        if self.estimator is None:
            return y - self.G @ self._xf
        # the separation's filter inverted: y_f,k = y_f,k-1 + alpha (raw_k - y_f,k-1); before the first
        # call the filter has run alone, so the first profile is taken as it is
        a = self.filter_factor
        raw = y if self._yf_prev is None else self._yf_prev + (y - self._yf_prev) / a
        self._yf_prev = y.copy()
        self.estimator.update(raw - self.G @ xm)
        return self.estimator.predict(np.arange(1, self.hp + 1))

    def state(self) -> dict[str, Any]:
        """Everything needed to continue exactly: applied profile, internal model, filter, the QP's warm start."""
        cp = lambda a: None if a is None else np.array(a, dtype=float)  # noqa: E731
        return {"u": self._u.copy(), "u_ref": self.u_ref.copy(), "sim": self._sim.state(), "xf": cp(self._xf),
                "plan": cp(self.last_plan), "dual": cp(self._dual), "rho": self._rho,
                "u_manual": cp(self._u_manual), "counts": dict(self.counts), "yf_prev": cp(self._yf_prev),
                "estimator": None if self.estimator is None else self.estimator.state(),
                "projectors": [pr.state() for pr in self.projectors], "cls": type(self).__name__,
                "n_zones": self.n_zones}

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state` of a controller built the same way."""
        if state.get("cls") != type(self).__name__ or state.get("n_zones") != self.n_zones:
            raise ValueError(f"state is of a {state.get('cls')} with {state.get('n_zones')} zones, not of this "
                             f"{type(self).__name__} with {self.n_zones} zones")
        cp = lambda a: None if a is None else np.array(a, dtype=float)  # noqa: E731
        self._u = np.array(state["u"], dtype=float)
        self.u_ref = np.array(state["u_ref"], dtype=float)
        self._sim.load_state(state["sim"])
        self._xf = cp(state["xf"])
        self.last_plan, self._dual = cp(state["plan"]), cp(state["dual"])
        self._rho = None if state["rho"] is None else float(state["rho"])
        self._u_manual = cp(state["u_manual"])
        self.counts = dict(state["counts"])
        for pr, st in zip(self.projectors, state["projectors"]):
            pr.load_state(st)
        self._yf_prev = cp(state.get("yf_prev"))
        if self.estimator is not None and state.get("estimator") is not None:
            self.estimator.load_state(state["estimator"])

    def _shifted(self, x: np.ndarray) -> np.ndarray:
        """The previous plan one scan on: ``U_1 .. U_{Hc-1}, U_{Hc-1}`` (and the rest as it was)."""
        n, hc = self.n_zones, self.control_horizon
        out = x.copy()
        if hc > 1:
            out[:(hc - 1) * n] = x[n:hc * n]
        return out

    # ------------------------------------------------------------------ analysis
    def steady_state_problem(self, gk: Any = None) -> SteadyStateProblem:
        """The steady-state QP whose solution is this controller's steady state (module docstring).

        Parameters
        ----------
        gk : array_like (M, N), optional
            Interaction matrix times the zone gains to evaluate on (default the controller's own model).
        """
        return SteadyStateProblem(self._gk.toarray() if gk is None else gk, self.slices, self.limits,
                                  weight_u=self.weight_u, weight_bend=self.weight_bend, u_ref=self.u_ref,
                                  ridge=0.0 if all(w > 0 for w in self.weight_u) else 1e-9)

    def predict_steady_state(self, disturbance: Any) -> SteadyState:
        """The steady state the closed loop reaches on a static disturbance profile (fast performance prediction).

        The closed loop settles where a plan that holds the profile is optimal
        for the controller's own QP; with the penalties weighted by ``c_b(m)``
        that is the solution of :meth:`steady_state_problem` on the
        disturbance (module docstring). On the nominal process (true
        interaction and gains equal to the model's) without noise the
        simulated loop converges to it.

        Parameters
        ----------
        disturbance : array_like (M,)
            The profile the actuators at their operating point (0) would leave.

        Returns
        -------
        SteadyState
        """
        return self.steady_state_problem().solve(disturbance, self.target)

    def describe(self) -> dict[str, Any]:
        """Settings as plain values."""
        return {"kind": "dynamic CD-MPC (OSQP)", "horizon": self.horizon, "control_horizon": self.control_horizon,
                "prediction_scans": self.hp, "dead_time_scans": self.n_dead, "beam_sizes": list(self.beam_sizes),
                "weight_move": self.weight_move, "weight_u": self.weight_u, "weight_bend": self.weight_bend,
                "formulation": self.formulation, "qp": self.qp_size, "disturbance_model": self.disturbance_model,
                "limits": [lim.to_dict() for lim in self.limits], "model": repr(self.model)}


# --------------------------------------------------------------------------- the kind "mpc"
def mpc_zone_model(process: Any, scan_time: float, *, scan_delay: str = "per_zone") -> FOPDT:
    """Each zone's dynamics as a CD-MPC sees them: its beam's FOPDT with the measurement delay (N zones).

    Parameters
    ----------
    process : CDProcess or MultiBeamCDProcess
        The process (its model side).
    scan_time : float
        Scan time.
    scan_delay : {"per_zone", "uniform"}
        Scan-path model (:func:`~papercd.control.cd.measurement_delay`).

    Returns
    -------
    FOPDT
        A batch of ``N`` (every beam, beam after beam).
    """
    from .zone_model import measurement_delay

    gains, taus, delays = [], [], []
    # a controller's own model (the app's [control.model]) is one beam without a ``beams`` attribute
    for beam in getattr(process, "beams", (process,)):
        dyn = beam.dynamics
        nz = np.asarray(beam.G_model).shape[1]
        d = measurement_delay(dyn, beam.model_map, scan_time, scan_delay=scan_delay)
        gains.append(np.full(nz, float(dyn.gain[0])))
        taus.append(np.full(nz, float(dyn.time_constant[0])))
        delays.append(np.broadcast_to(np.asarray(d, dtype=float), (nz,)))
    return FOPDT(np.concatenate(gains), np.concatenate(taus), np.concatenate(delays))


@cd_kind("mpc", multi_beam=True, search_space=CDMPC.search_space)
def design_cd_mpc(process: Any, limits: Any, scan_time: float, *, filter_factor: float,
                  scan_delay: str = "per_zone", horizon: int = 4, control_horizon: int = 1,
                  weight_move: Any = 0.02, weight_u: Any = 1e-3, weight_bend: Any = 1e-2,
                  formulation: str = "condensed", disturbance_model: str = "step", drift_std: float = 0.0,
                  drift_correlation: float = 3.0, drift_time_constant: float = 1800.0,
                  model_noise_std: float = 0.0) -> tuple[CDMPC, dict[str, Any]]:
    """The dynamic CD-MPC on the process model (every beam), with the scan path's measurement delay.

    Parameters
    ----------
    process : CDProcess or MultiBeamCDProcess
        The process (its model side: ``G_model``, the model maps, each beam's dynamics).
    limits : ActuatorLimits or sequence of ActuatorLimits
        The limits, one per beam.
    scan_time : float
        Update interval.
    filter_factor : float
        The separation filter's factor (the model replicates the filter).
    scan_delay : {"per_zone", "uniform"}
        How the scan path's delay is counted in each zone's internal model.
    horizon : int
        Prediction horizon in scans after the dead time (``>= 1``).
    control_horizon : int
        Planned actuator profiles (``1`` to ``horizon``).
    weight_move : float or sequence of float
        Penalty on moves (dimensionless, ``>= 0``; one per beam or one for all).
    weight_u : float or sequence of float
        Penalty on the distance from the actuator setpoints.
    weight_bend : float or sequence of float
        Penalty on picketing (the actuator profile's second differences).
    formulation : {"condensed", "sparse"}
        QP formulation (see :mod:`papercd.control.cd.mpc`).
    disturbance_model : {"step", "kalman"}
        The disturbance estimate (see :mod:`papercd.control.cd.mpc`).
    drift_std, drift_correlation, drift_time_constant : float
        ``"kalman"``: the drift the filter assumes (g/m^2; actuator spacings;
        seconds), the statistics of :class:`~papercd.plant.cd.CDDisturbance`'s
        drift on the model map; ``drift_std = 0``: a static disturbance.
    model_noise_std : float
        ``"kalman"``: the measurement noise per bin the filter assumes.

    Returns
    -------
    CDMPC, dict
    """
    from ...plant.cd import CDDisturbance

    model = mpc_zone_model(process, scan_time, scan_delay=scan_delay)
    sizes = getattr(process, "beam_sizes", (np.asarray(process.G_model).shape[1],))
    cov = None
    if disturbance_model == "kalman":
        cov = CDDisturbance(drift_std=drift_std, smooth_correlation=drift_correlation,
                            drift_time_constant=drift_time_constant).drift_covariance(process.model_map)
    ctrl = CDMPC(process.G_model, model, scan_time, limits, beam_sizes=sizes, horizon=horizon,
                 control_horizon=control_horizon, weight_move=weight_move, weight_u=weight_u,
                 weight_bend=weight_bend, filter_factor=filter_factor, formulation=formulation,
                 disturbance_model=disturbance_model, drift_covariance=cov, drift_time_constant=drift_time_constant,
                 noise_std=model_noise_std)
    info = dict(horizon=ctrl.horizon, control_horizon=ctrl.control_horizon, prediction_scans=ctrl.hp,
                weight_move=ctrl.weight_move, weight_u=ctrl.weight_u, weight_bend=ctrl.weight_bend,
                formulation=formulation, qp=ctrl.qp_size, disturbance_model=disturbance_model)
    if disturbance_model == "kalman":
        info.update(drift_std=drift_std, drift_correlation=drift_correlation,
                    drift_time_constant=drift_time_constant, model_noise_std=model_noise_std)
    return ctrl, info
