"""Exact-delay frequency evaluation shared by the analysis modules (internal).

Everything here works on complex frequencies ``s`` (continuous time) so the
same code serves the imaginary axis (margins, Bode, Nyquist) and the shifted
contour ``s = -eps + j w`` of the argument-principle stability test. A
discrete form is evaluated at ``z = exp(s ts)``: its delays ``z^{-n}`` are
then ``exp(-n ts s)``, so the delay formula is the same in both cases.

python-control evaluates one frequency point at a time through its
``__call__`` and has no exact delay, so the (many) grid evaluations here use
a stacked ``numpy.linalg.solve`` over all frequencies at once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from ..control.base import Controller, LinearForm
from ..plant.fopdt import FOPDT

__all__ = ["PlantSet", "ControllerEval", "plant_response", "frequency_grid", "winding", "EPS_SHIFT"]

#: Shift of the Nyquist contour into the left half plane (rad/s): open-loop poles at
#: ``Re s > -EPS_SHIFT`` (integrators) are counted as unstable, closed-loop roots with
#: ``Re s > -EPS_SHIFT`` make the loop "unstable" (a time constant above 1e6 s is not stable
#: in any practical sense).
EPS_SHIFT = 1e-6

#: Loop gain below which the Nyquist curve of ``1 + L`` cannot wind around the origin
#: and the margins cannot change: sets where the dense grid may stop.
_SMALL_GAIN = 0.02


@dataclass
class PlantSet:
    """A batch of FOPDT processes as plain ``(B,)`` arrays."""

    gain: np.ndarray
    time_constant: np.ndarray
    delay: np.ndarray

    @classmethod
    def from_fopdt(cls, plant: FOPDT) -> "PlantSet":
        """Broadcast the parameters of a (batched) :class:`~papercd.plant.fopdt.FOPDT`."""
        if not isinstance(plant, FOPDT):
            raise TypeError(f"plant must be a papercd FOPDT, got {type(plant).__name__}")
        b = plant.batch_size
        bc = lambda p: np.broadcast_to(np.asarray(p, dtype=float), (b,)).copy()  # noqa: E731
        return cls(bc(plant.gain), bc(plant.time_constant), bc(plant.delay))

    @property
    def size(self) -> int:
        """Number of plants."""
        return self.gain.size

    def take(self, idx: np.ndarray) -> "PlantSet":
        """Plants ``idx`` (with repetition)."""
        return PlantSet(self.gain[idx], self.time_constant[idx], self.delay[idx])


def plant_response(plants: PlantSet, s: np.ndarray, ts: float | None = None, *, pairs: bool = False) -> np.ndarray:
    """Exact response of the plants at complex frequencies ``s``.

    Parameters
    ----------
    plants : PlantSet
        ``B`` plants.
    s : numpy.ndarray
        Complex frequencies, shape ``(N,)``.
    ts : float, optional
        If given, the zero-order-hold pulse transfer function at ``z = exp(s ts)``
        (the sampled loop the engine runs: ``x[k+1] = phi x[k] + c_new u[k-n] + c_old u[k-n-1]``
        with the delay split ``l = (n + f) ts`` exactly as :class:`~papercd.plant.fopdt.DiscreteFOPDT`).
    pairs : bool
        If true, ``s`` has shape ``(B,)`` and plant ``i`` is evaluated at ``s[i]`` only.

    Returns
    -------
    numpy.ndarray
        Shape ``(B, N)`` (or ``(B,)`` with ``pairs``).
    """
    s = np.asarray(s, dtype=complex)
    k, t, l = plants.gain, plants.time_constant, plants.delay
    if not pairs:
        k, t, l = k[:, None], t[:, None], l[:, None]
        s = s[None, :]
    if ts is None:
        return k / (t * s + 1.0) * np.exp(-l * s)
    steps = l / ts
    n = np.floor(steps + 1e-9)
    frac = np.clip(steps - n, 0.0, 1.0)
    frac = np.where(frac < 1e-9, 0.0, frac)
    phi = np.exp(-ts / t)
    tail = np.exp(-(1.0 - frac) * ts / t)
    c_old, c_new = k * (tail - phi), k * (1.0 - tail)
    z = np.exp(s * ts)
    zn = np.exp(-n * ts * s)  # z^{-n}, written through s so large n does not overflow
    return (c_new * zn + c_old * zn / z) / (z - phi)


class ControllerEval:
    """Vectorised evaluation of a controller's :class:`~papercd.control.base.LinearForm`.

    Parameters
    ----------
    form : LinearForm
        The controller's linear structure ``[u; z] = P [r; y; w]``, ``w_i = e^{-tau_i s} z_i``.
    discrete : bool
        Use the discrete ``P`` (evaluated at ``z = exp(s ts)``, delays the whole samples of ``tau / ts``
        samples) instead of the continuous one.

    Raises
    ------
    ValueError
        If the form's shapes do not match its delays, a delay is negative, or
        the internal delay loop is of neutral type (``||D_zw|| >= 1``), for
        which the frequency-domain stability test here is not valid.
    """

    def __init__(self, form: LinearForm, discrete: bool = False) -> None:
        if not isinstance(form, LinearForm):
            raise TypeError(f"expected a LinearForm, got {type(form).__name__}")
        sys = form.discrete if discrete else form.continuous
        self.discrete = bool(discrete)
        self.ts: float | None = float(sys.dt) if discrete else None
        if discrete and not (self.ts and self.ts > 0):
            raise ValueError("the discrete linear form has no positive sample time")
        nx, ni, no = int(sys.nstates), int(sys.ninputs), int(sys.noutputs)
        self.A = np.asarray(sys.A, dtype=float).reshape(nx, nx)
        self.B = np.asarray(sys.B, dtype=float).reshape(nx, ni)
        self.C = np.asarray(sys.C, dtype=float).reshape(no, nx)
        self.D = np.asarray(sys.D, dtype=float).reshape(no, ni)
        tau = np.asarray(form.delays, dtype=float).reshape(-1)
        m = tau.size
        if self.D.shape != (1 + m, 2 + m):
            raise ValueError(f"linear form has {self.D.shape[1]} inputs and {self.D.shape[0]} outputs; "
                             f"expected {2 + m} and {1 + m} for {m} delay port(s)")
        if np.any(tau < 0) or not np.all(np.isfinite(tau)):
            raise ValueError(f"internal delays must be finite and >= 0, got {tau.tolist()}")
        if discrete:
            # the whole samples: the discrete z already carries a fraction (LinearForm.discrete_steps)
            self.n_delay = np.array(form.discrete_steps(), dtype=float)
            tau = self.n_delay * self.ts
        self.tau = tau
        self.m = m
        if m:
            dzw = self.D[1:, 2:]
            if np.linalg.norm(dzw, 2) >= 1.0 - 1e-9:
                raise ValueError("the controller's internal delay loop has direct feedthrough ||D_zw|| >= 1 "
                                 "(neutral type); its stability cannot be decided by this test")
        self.nx = nx
        self.poles = np.linalg.eigvals(self.A) if nx else np.zeros(0, dtype=complex)

    @classmethod
    def of(cls, controller: Controller | LinearForm, index: int = 0, discrete: bool = False) -> "ControllerEval":
        """Build from a controller (``linear_form(index)``) or directly from a linear form."""
        if isinstance(controller, LinearForm):
            return cls(controller, discrete)
        if not isinstance(controller, Controller):
            raise TypeError(f"controller must be a papercd Controller, got {type(controller).__name__}")
        return cls(controller.linear_form(index), discrete)

    @property
    def total_delay(self) -> float:
        """Sum of the internal delays in seconds."""
        return float(self.tau.sum())

    def n_unstable_poles(self, eps: float = EPS_SHIFT) -> int:
        """Eigenvalues of ``P``'s state matrix right of the shifted contour (outside radius ``e^{-eps ts}``)."""
        if not self.nx:
            return 0
        if self.discrete:
            return int(np.sum(np.abs(self.poles) > np.exp(-eps * self.ts)))
        return int(np.sum(self.poles.real > -eps))

    def P(self, s: np.ndarray) -> np.ndarray:
        """Delay-free ``P`` at ``s``, shape ``(N, 1 + m, 2 + m)``."""
        s = np.asarray(s, dtype=complex).reshape(-1)
        x = np.exp(s * self.ts) if self.discrete else s
        if not self.nx:
            return np.broadcast_to(self.D.astype(complex), (s.size,) + self.D.shape).copy()
        lhs = x[:, None, None] * np.eye(self.nx) - self.A[None]
        sol = np.linalg.solve(lhs, np.broadcast_to(self.B.astype(complex), (s.size,) + self.B.shape))
        return self.D[None] + np.einsum("ij,njk->nik", self.C, sol)

    def response(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(C_r, C_y, F)`` at ``s``: ``u = C_r r + C_y y`` and ``F = det(I - P_zw diag(e^{-tau s}))``.

        ``F`` is the characteristic function of the controller's internal delay
        loop (identically 1 without internal delays); its zeros are poles of
        the controller.
        """
        s = np.asarray(s, dtype=complex).reshape(-1)
        p = self.P(s)
        if not self.m:
            return p[:, 0, 0], p[:, 0, 1], np.ones(s.size, dtype=complex)
        dly = np.exp(-s[:, None] * self.tau[None, :])  # (N, m)
        mz = np.eye(self.m)[None] - p[:, 1:, 2:] * dly[:, None, :]
        zsol = np.linalg.solve(mz, p[:, 1:, :2])  # (N, m, 2)
        g = p[:, 0, :2] + np.einsum("nm,nm,nmk->nk", p[:, 0, 2:], dly, zsol)
        return g[:, 0], g[:, 1], np.linalg.det(mz)

    def internal_gain(self, s: np.ndarray) -> np.ndarray:
        """Spectral norm of ``P_zw(s)`` (the internal delay loop's gain), shape ``(N,)``; zeros without delays."""
        if not self.m:
            return np.zeros(np.size(s))
        p = self.P(s)
        return np.linalg.norm(p[:, 1:, 2:], ord=2, axis=(1, 2))


def frequency_grid(ctrl: ControllerEval, plants: PlantSet, *, eps: float = EPS_SHIFT, per_cycle: int = 24,
                   per_decade: int = 40, max_points: int = 200_000) -> np.ndarray:
    """A frequency grid (rad/s, starting at 0) fine enough for the loop's dead times.

    Log-spaced points from ``eps / 100`` (so the turn of ``L`` near an
    integrator at ``s = 0`` is resolved on the shifted contour) to the end,
    plus a linear part with ``per_cycle`` points per ``2 pi / tau_total``
    (``tau_total`` = largest plant delay + all internal delays) up to twice
    the highest frequency where the loop gain (or the controller's internal
    delay-loop gain) is above ``0.02``. Beyond that neither ``1 + L`` can
    wind around the origin nor a margin change. The continuous grid ends
    10x above that frequency, the discrete one at the Nyquist frequency
    ``pi / ts``.

    Raises
    ------
    ValueError
        If the loop gain does not roll off (continuous form).
    """
    w_nyq = np.pi / ctrl.ts if ctrl.discrete else None
    w_cap = w_nyq if ctrl.discrete else 1e6
    survey = np.logspace(-6, np.log10(w_cap), 12 * int(np.ceil(np.log10(w_cap) + 6)) + 1)
    _, cy, _ = ctrl.response(1j * survey)
    mag = np.abs(cy)[None, :] * np.abs(plant_response(plants, 1j * survey, ctrl.ts))
    big = (mag > _SMALL_GAIN).any(axis=0) | (ctrl.internal_gain(1j * survey) > _SMALL_GAIN)
    if not ctrl.discrete and big[-1]:
        raise ValueError("the loop gain |L(jw)| does not roll off below 0.02 by 1e6 rad/s; "
                         "cannot bound the frequency range")
    w_top = float(survey[big].max()) if big.any() else float(survey[0])
    # the survey is coarse: the next survey point is an upper bound of the last big one
    w_top = float(survey[min(np.searchsorted(survey, w_top) + 1, survey.size - 1)])
    w_end = w_nyq if ctrl.discrete else min(max(10.0 * w_top, 1.0), w_cap)
    w_lo = eps / 100.0
    n_log = int(per_decade * np.log10(w_end / w_lo)) + 2
    parts = [np.zeros(1), np.logspace(np.log10(w_lo), np.log10(w_end), n_log)]
    tau_tot = float(plants.delay.max()) + ctrl.total_delay
    if tau_tot > 0:
        w_lin = min(2.0 * w_top, w_end)
        dw = 2.0 * np.pi / (tau_tot * per_cycle)
        n_lin = int(np.ceil(w_lin / dw)) + 1
        if n_lin > max_points:
            raise ValueError(f"frequency grid would need {n_lin} points (dead time {tau_tot:g} s up to "
                             f"{w_lin:g} rad/s); the loop is too fast for its dead time to analyse here")
        parts.append(np.linspace(0.0, w_lin, n_lin))
    grid = np.unique(np.concatenate(parts))
    return grid[grid <= w_end]


def winding(fun: Callable[[np.ndarray], np.ndarray], grid: np.ndarray, *, max_step: float = np.pi / 8,
            max_rounds: int = 40) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Unwrapped change of ``arg F`` along a frequency grid, with local refinement.

    Parameters
    ----------
    fun : callable
        ``fun(w) -> F`` of shape ``(B, len(w))``, continuous in ``w``.
    grid : numpy.ndarray
        Increasing frequencies.
    max_step : float
        Largest accepted change of ``arg F`` between neighbours; intervals above
        it are bisected (up to ``max_rounds`` times), so the principal value of
        each increment is the true one.

    Returns
    -------
    dphi : numpy.ndarray
        Total change of ``arg F`` over the grid, shape ``(B,)``.
    resolved : numpy.ndarray
        Per row, whether every increment ended below ``max_step`` and ``F``
        stayed finite and non-zero (false when ``F`` passes through or very
        near the origin: a root on the contour).
    w, values : numpy.ndarray
        The refined grid and ``F`` on it.
    """
    w = np.asarray(grid, dtype=float)
    f = fun(w)
    for _ in range(max_rounds):
        with np.errstate(all="ignore"):
            inc = np.angle(f[:, 1:] / f[:, :-1])
        bad = (~np.isfinite(inc) | (np.abs(inc) > max_step)).any(axis=0)
        # stop refining intervals that are already at floating-point resolution
        bad &= np.diff(w) > 1e-12 * np.maximum(w[1:], 1e-300)
        if not bad.any():
            break
        mid = 0.5 * (w[:-1][bad] + w[1:][bad])
        fm = fun(mid)
        order = np.argsort(np.concatenate([w, mid]), kind="stable")
        w = np.concatenate([w, mid])[order]
        f = np.concatenate([f, fm], axis=1)[:, order]
    with np.errstate(all="ignore"):
        inc = np.angle(f[:, 1:] / f[:, :-1])
    ok_inc = np.isfinite(inc) & (np.abs(inc) <= max_step)
    resolved = ok_inc.all(axis=1) & np.isfinite(f).all(axis=1) & (np.abs(f) > 0).all(axis=1)
    return np.where(np.isfinite(inc), inc, 0.0).sum(axis=1), resolved, w, f


def as_plantset(plant: Any) -> PlantSet:
    """Accept a FOPDT or a PlantSet."""
    return plant if isinstance(plant, PlantSet) else PlantSet.from_fopdt(plant)
