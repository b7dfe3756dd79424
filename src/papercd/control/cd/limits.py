"""Actuator limits of a CD beam and the projection of a requested profile onto them.

:class:`ActuatorLimits` holds the range, the largest move per interval, the
largest first and second difference between neighbouring zones (bending,
picketing) and the band of the beam's average. :class:`ConstraintProjector`
returns the nearest profile that honours them all: a clip when the clipped
profile already does, else a QP over the constraint polytope (OSQP), so every
applied profile is feasible.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..._validation import as_param

__all__ = ["ActuatorLimits", "ConstraintProjector"]


def _opt_positive(name: str, value: Any) -> float | None:
    if value is None:
        return None
    v = np.asarray(value, dtype=float)
    if v.ndim != 0 or not np.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be a finite scalar in (0, inf) or None (unlimited), got {value!r}")
    return float(v)


def _opt_finite(name: str, value: Any) -> float | None:
    if value is None:
        return None
    if isinstance(value, (bool, np.bool_, str, bytes)):
        raise TypeError(f"{name} must be a real number or None, got {value!r}")
    v = np.asarray(value, dtype=float)
    if v.ndim != 0 or not np.isfinite(v):
        raise ValueError(f"{name} must be a finite scalar or None (unlimited), got {value!r}")
    return float(v)


def _diff2(u: np.ndarray) -> np.ndarray:
    return u[2:] - 2.0 * u[1:-1] + u[:-2]


@dataclass
class ActuatorLimits:
    """Limits of a CD actuator beam, honoured every control interval.

    Parameters
    ----------
    u_min, u_max : float or array_like (N,), optional
        Range of each actuator (``None``: unlimited on that side).
    max_move : float, optional
        Largest ``|u_i(k) - u_i(k-1)|`` per control interval (``> 0``).
    max_diff1 : float, optional
        Largest ``|u_{i+1} - u_i|`` between neighbours (``> 0``).
    max_diff2 : float, optional
        Largest ``|u_{i+1} - 2 u_i + u_{i-1}|`` (bending / picketing, ``> 0``).
    average_min, average_max : float, optional
        Band of the beam's average ``mean(u)`` (``average_min < average_max``;
        ``None``: unlimited on that side). A dilution beam whose total flow must
        not change, or a steam box with a fixed total steam, has a narrow band
        around its operating point.
    """

    u_min: Any = None
    u_max: Any = None
    max_move: float | None = None
    max_diff1: float | None = None
    max_diff2: float | None = None
    average_min: float | None = None
    average_max: float | None = None

    def __post_init__(self) -> None:
        self.u_min = as_param("u_min", self.u_min, allow_none=True)
        self.u_max = as_param("u_max", self.u_max, allow_none=True)
        if self.u_min is not None and self.u_max is not None and np.any(
                np.broadcast_to(self.u_min, np.broadcast_shapes(self.u_min.shape, self.u_max.shape))
                >= self.u_max):
            raise ValueError(f"u_min must be < u_max for every actuator, got u_min={self.u_min.tolist()[:5]}, "
                             f"u_max={self.u_max.tolist()[:5]}")
        self.max_move = _opt_positive("max_move", self.max_move)
        self.max_diff1 = _opt_positive("max_diff1", self.max_diff1)
        self.max_diff2 = _opt_positive("max_diff2", self.max_diff2)
        self.average_min = _opt_finite("average_min", self.average_min)
        self.average_max = _opt_finite("average_max", self.average_max)
        if self.average_min is not None and self.average_max is not None and self.average_min >= self.average_max:
            raise ValueError(f"average_min must be < average_max, got average_min={self.average_min!r}, "
                             f"average_max={self.average_max!r}")

    @property
    def has_neighbour_limits(self) -> bool:
        """Whether a first- or second-difference limit is set (clipping alone cannot honour those)."""
        return self.max_diff1 is not None or self.max_diff2 is not None

    @property
    def has_average_limits(self) -> bool:
        """Whether the beam's average is limited (clipping alone cannot honour that either)."""
        return self.average_min is not None or self.average_max is not None

    @property
    def has_coupling_limits(self) -> bool:
        """Whether any limit couples the actuators (neighbour differences or the average)."""
        return self.has_neighbour_limits or self.has_average_limits

    def range_bounds(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Range of each of ``n`` actuators (``-inf``/``inf`` where unlimited)."""
        lo = np.full(n, -np.inf) if self.u_min is None else np.broadcast_to(self.u_min, (n,)).astype(float)
        hi = np.full(n, np.inf) if self.u_max is None else np.broadcast_to(self.u_max, (n,)).astype(float)
        return lo, hi

    def coupling_rows(self, n: int):
        """The limits that couple actuators as ``lo <= A u <= hi`` (sparse ``A``).

        Rows, in order: first differences (``max_diff1``), second differences
        (``max_diff2``), the average (``average_min``/``average_max``). Absent
        limits contribute no rows.

        Returns
        -------
        A : scipy.sparse.csc_matrix (R, n)
        lo, hi : numpy.ndarray (R,)
        """
        from scipy import sparse

        rows, lo, hi = [], [], []
        if self.max_diff1 is not None and n >= 2:
            rows.append(sparse.diags([-np.ones(n - 1), np.ones(n - 1)], [0, 1], shape=(n - 1, n)))
            lo.append(np.full(n - 1, -self.max_diff1))
            hi.append(np.full(n - 1, self.max_diff1))
        if self.max_diff2 is not None and n >= 3:
            rows.append(sparse.diags([np.ones(n - 2), -2 * np.ones(n - 2), np.ones(n - 2)], [0, 1, 2],
                                     shape=(n - 2, n)))
            lo.append(np.full(n - 2, -self.max_diff2))
            hi.append(np.full(n - 2, self.max_diff2))
        if self.has_average_limits:
            rows.append(sparse.csr_matrix(np.full((1, n), 1.0 / n)))
            lo.append(np.array([-np.inf if self.average_min is None else self.average_min]))
            hi.append(np.array([np.inf if self.average_max is None else self.average_max]))
        if not rows:
            return sparse.csc_matrix((0, n)), np.zeros(0), np.zeros(0)
        return sparse.vstack(rows, format="csc"), np.concatenate(lo), np.concatenate(hi)

    def box(self, u_prev: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Per-actuator bounds of this interval: the range intersected with ``u_prev +/- max_move``."""
        lo, hi = self.range_bounds(n)
        if self.max_move is not None:
            lo = np.maximum(lo, u_prev - self.max_move)
            hi = np.minimum(hi, u_prev + self.max_move)
        return lo, hi

    def violations(self, u: Any, u_prev: Any = None) -> dict[str, float]:
        """How far ``u`` exceeds each limit (0 where it is honoured).

        Parameters
        ----------
        u : array_like (N,)
            Actuator profile.
        u_prev : array_like (N,), optional
            Previous profile (for ``max_move``; ignored when None).
        """
        u = np.asarray(u, dtype=float)
        n = u.size
        out = {"range": 0.0, "move": 0.0, "diff1": 0.0, "diff2": 0.0, "average": 0.0}
        if self.u_min is not None:
            out["range"] = max(out["range"], float(np.max(np.broadcast_to(self.u_min, (n,)) - u, initial=0.0)))
        if self.u_max is not None:
            out["range"] = max(out["range"], float(np.max(u - np.broadcast_to(self.u_max, (n,)), initial=0.0)))
        if self.max_move is not None and u_prev is not None:
            out["move"] = float(np.max(np.abs(u - np.asarray(u_prev, dtype=float)) - self.max_move, initial=0.0))
        if self.max_diff1 is not None and n >= 2:
            out["diff1"] = float(np.max(np.abs(np.diff(u)) - self.max_diff1, initial=0.0))
        if self.max_diff2 is not None and n >= 3:
            out["diff2"] = float(np.max(np.abs(_diff2(u)) - self.max_diff2, initial=0.0))
        if self.has_average_limits and n:
            avg = float(np.mean(u))
            if self.average_min is not None:
                out["average"] = max(out["average"], self.average_min - avg)
            if self.average_max is not None:
                out["average"] = max(out["average"], avg - self.average_max)
        return {k: max(v, 0.0) for k, v in out.items()}

    def max_violation(self, u: Any, u_prev: Any = None) -> float:
        """Largest entry of :meth:`violations`."""
        return max(self.violations(u, u_prev).values())

    def scale(self) -> float:
        """A magnitude for relative tolerances (the largest finite limit, at least 1)."""
        vals = [1.0]
        for v in (self.u_min, self.u_max):
            if v is not None:
                vals.append(float(np.max(np.abs(v))))
        for v in (self.max_move, self.max_diff1, self.max_diff2):
            if v is not None:
                vals.append(v)
        for v in (self.average_min, self.average_max):
            if v is not None:
                vals.append(abs(v))
        return max(vals)

    def to_dict(self) -> dict[str, Any]:
        """Limits as plain values."""
        c = lambda v: None if v is None else (float(v[0]) if v.size == 1 else v.tolist())  # noqa: E731
        return {"u_min": c(self.u_min), "u_max": c(self.u_max), "max_move": self.max_move,
                "max_diff1": self.max_diff1, "max_diff2": self.max_diff2, "average_min": self.average_min,
                "average_max": self.average_max}



# --------------------------------------------------------------------------- QP warm starts as explicit state
def _osqp_rho(solver: Any) -> float:
    """The step size ``rho`` an OSQP solver holds now (adaptive rho changes it between solves)."""
    # osqp >= 1.0 keeps its settings in the compiled solver; the Python wrapper has no public getter.
    return float(solver._solver.get_settings().rho)


def _solve_warm(solver: Any, warm: tuple[np.ndarray, np.ndarray, float] | None):
    """Solve with the warm start ``warm = (x, y, rho)`` of the previous solution set explicitly.

    OSQP carries its last iterates and its adapted ``rho`` from one solve to
    the next. Setting both before every solve makes each solution a function
    of ``warm`` and the data only, so a controller restored from its
    ``state()`` (a fresh solver given the same ``warm``) continues bit for
    bit. Returns the result and the warm start for the next solve.
    """
    if warm is not None:
        x, y, rho = warm
        if _osqp_rho(solver) != rho:
            solver.update_settings(rho=rho)
        solver.warm_start(x=x, y=y)
    res = solver.solve(raise_error=False)
    if res.x is not None and res.y is not None and np.all(np.isfinite(res.x)) and np.all(np.isfinite(res.y)):
        warm = (np.array(res.x, dtype=float), np.array(res.y, dtype=float), _osqp_rho(solver))
    return res, warm


def _copy_warm(warm: Any) -> Any:
    return None if warm is None else (np.array(warm[0], dtype=float), np.array(warm[1], dtype=float),
                                      float(warm[2]))


class ConstraintProjector:
    """Nearest feasible actuator profile: ``argmin ||u - u_req||^2`` over the limits of this interval.

    The box part (range and move) is a clip, which is the exact projection
    when the clipped profile also honours the neighbour and average limits; otherwise
    the QP over the whole polytope is solved with OSQP (set up once, updated
    each call). The QP is first solved on the exact limits: OSQP's polished
    answer meets the active limits to rounding, so it is the nearest profile
    itself. Only when that answer fails the feasibility check (polishing
    failed and the ADMM answer sits a solver tolerance outside) is the QP
    solved again with the coupling limits (neighbour differences, average) tightened by a relative margin
    (``1e-9``, raised tenfold up to ``1e-6`` until the answer is inside),
    which costs about that margin times the limits' multipliers in
    ``||u - u_req||^2``. Each result is clipped to the box
    and checked, and should every check fail (solver failure) the previous
    profile, which is feasible, is held. :attr:`counts` records how often
    each path was taken.

    Parameters
    ----------
    limits : ActuatorLimits
        The limits.
    n : int
        Number of actuators.
    """

    #: Relative tightenings of the neighbour limits, tried in turn until the answer is feasible.
    _MARGINS = (0.0, 1e-9, 1e-8, 1e-7, 1e-6)

    def __init__(self, limits: ActuatorLimits, n: int) -> None:
        if not isinstance(limits, ActuatorLimits):
            raise TypeError(f"limits must be ActuatorLimits, got {type(limits).__name__}")
        self.limits = limits
        self.n = int(n)
        self.counts = {"clip": 0, "qp": 0, "hold": 0}
        self._solver = None
        self._warm: tuple[np.ndarray, np.ndarray, float] | None = None
        # Floating-point slack only: |u - u_prev| of a profile clipped to u_prev +/- max_move is exact
        # to a few ulps, not to the bit.
        self._tol = 1e-12 * limits.scale()

    def _setup(self) -> None:
        import osqp
        from scipy import sparse

        n = self.n
        rows, self._c_lo, self._c_hi = self.limits.coupling_rows(n)
        a = sparse.vstack([sparse.identity(n, format="csc"), rows], format="csc")
        self._solver = osqp.OSQP()
        self._solver.setup(sparse.identity(n, format="csc"), np.zeros(n), a,
                           np.concatenate([np.full(n, -np.inf), self._c_lo]),
                           np.concatenate([np.full(n, np.inf), self._c_hi]),
                           verbose=False, eps_abs=1e-9, eps_rel=1e-9, polishing=True, max_iter=50000,
                           warm_starting=True)

    def _tightened(self, margin: float) -> tuple[np.ndarray, np.ndarray]:
        """The coupling limits shrunk by the relative ``margin``: a two-sided band by that fraction of its
        half-width about its centre, a one-sided bound by that fraction of its magnitude (at least 1)."""
        lo, hi = self._c_lo.copy(), self._c_hi.copy()
        both = np.isfinite(lo) & np.isfinite(hi)
        c, h = 0.5 * (lo + hi), 0.5 * (hi - lo)
        lo[both] = c[both] - h[both] * (1.0 - margin)
        hi[both] = c[both] + h[both] * (1.0 - margin)
        only_lo = np.isfinite(lo) & ~both
        only_hi = np.isfinite(hi) & ~both
        lo[only_lo] += margin * np.maximum(np.abs(lo[only_lo]), 1.0)
        hi[only_hi] -= margin * np.maximum(np.abs(hi[only_hi]), 1.0)
        return lo, hi

    def project(self, u_req: Any, u_prev: Any) -> np.ndarray:
        """The applied profile for request ``u_req`` after ``u_prev`` (assumed feasible).

        Parameters
        ----------
        u_req : array_like (N,)
            Requested profile (non-finite entries are replaced by ``u_prev``).
        u_prev : array_like (N,)
            Profile applied in the previous interval.

        Returns
        -------
        numpy.ndarray (N,)
            A profile honouring every limit.
        """
        u_prev = np.asarray(u_prev, dtype=float)
        u_req = np.asarray(u_req, dtype=float)
        u_req = np.where(np.isfinite(u_req), u_req, u_prev)
        lo, hi = self.limits.box(u_prev, self.n)
        u = np.clip(u_req, lo, hi)
        if self.limits.max_violation(u) <= self._tol:
            self.counts["clip"] += 1
            return u
        if self._solver is None:
            self._setup()
        # Exact limits first; a margin only when the answer is outside them. A fixed 1e-6 margin cost up
        # to 4e-5 in ||u - u_req||^2 at large requests (the multipliers times the margin).
        for margin in self._MARGINS:
            c_lo, c_hi = self._tightened(margin)
            # The box bounds stay finite-or-infinite as given; OSQP accepts +/-inf.
            self._solver.update(q=-u_req, l=np.concatenate([lo, c_lo]), u=np.concatenate([hi, c_hi]))
            # whatever the status, x is checked below
            res, self._warm = _solve_warm(self._solver, self._warm)
            x = None if res.x is None else np.asarray(res.x, dtype=float)
            if x is not None and np.all(np.isfinite(x)):
                x = np.clip(x, lo, hi)
                if self.limits.max_violation(x, u_prev) <= self._tol:
                    self.counts["qp"] += 1
                    return x
        self.counts["hold"] += 1
        return u_prev.copy()

    def state(self) -> dict[str, Any]:
        """The solver's warm start and the path counts (see :meth:`load_state`)."""
        return {"warm": _copy_warm(self._warm), "counts": dict(self.counts)}

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state`: the next projection equals the one the saved projector would give."""
        self._warm = _copy_warm(state["warm"])
        self.counts = dict(state["counts"])
        if self._warm is not None and self._solver is None:
            self._setup()
