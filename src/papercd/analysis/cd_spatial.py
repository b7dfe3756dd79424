"""Two-dimensional (spatial and temporal) frequency analysis of a CD loop, and its robustness.

A CD beam's interaction is nearly Toeplitz, and approximating it by a
circulant matrix diagonalises the loop by spatial frequency (Stewart,
Gorinevsky & Dumont, IEEE TCST 11(5), 2003; Fan, Stewart & Dumont,
Automatica 40, 2004): every spatial Fourier mode ``nu`` (cycles per actuator
spacing, ``0 < nu <= 1/2``) is a scalar loop of its own,

    plant ``g(nu) h(z)``, separation filter ``F(z)``, controller ``C_nu(z)``,

with ``g(nu)`` the circulant symbol (gain per spatial frequency) of the
zone-space interaction, ``h`` the zone dynamics sampled at the scan time
(exact, fractional delay included) and ``F(z) = alpha z / (z - 1 + alpha)``.

* :func:`circulant_symbol` -- the gain per spatial frequency of a nearly
  Toeplitz zone-space matrix (the DFT of its central row);
* :func:`mode_controllers` -- the per-mode controller as a discrete
  state-space: for :class:`~papercd.control.cd.CDMPC` its unconstrained
  law in mode coordinates (exactly the QP's, with the circulant symbols of
  ``K^2 G^T G`` and of the bending penalty), for
  :class:`~papercd.control.cd.DecentralisedCD` the zone controller's own
  linear form (the same for every mode, zero above the mapping's band);
* :class:`ModelUncertainty` -- uncertainty in the response's gain, width and
  alignment: a grid of perturbed true processes, each a complex gain ratio
  per mode ``g_true(nu) / g(nu)``;
* :func:`predicted_variance` -- the closed-loop profile's variance over a
  window for a sequence of disturbance profiles and the scanner noise,
  mode by mode (the objective of a tuning for a given scenario);
* :func:`spatial_analysis` -- the gain per spatial frequency, the
  sensitivity ``S_nu(e^{j w})`` and complementary sensitivity over both
  frequencies, the closed-loop spatial bandwidth (where the steady-state
  sensitivity crosses -3 dB), the peak sensitivities (nominal and worst over
  the uncertainty grid), exact stability of every perturbed loop (closed-loop
  eigenvalues), the small-gain robust stability margin
  ``1 / max_nu (rho_nu max_w |T_nu|)`` (``rho_nu`` the largest relative
  model error of the mode over the uncertainty set; ``> 1``: every process
  of the set is stable), and the variance the scanner noise adds to the
  profile (each mode's ``H2`` norm of ``T``).

The analysis is linear: the limits are not in it (they only slow a loop
down) and the edges are treated as the sheet's middle. One beam.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["circulant_symbol", "sampled_lag", "ModelUncertainty", "ModeControllers", "mode_controllers",
           "true_mode_gains", "SpatialAnalysis", "spatial_analysis", "analyse_modes", "mode_loop",
           "mode_step_response", "ModalModel", "modal_model", "predicted_variance"]


# ============================================================================ building blocks
def circulant_symbol(matrix: Any, nu: Any = None, *, centre: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Gain per spatial frequency of a nearly Toeplitz ``N x N`` matrix (its circulant approximation).

    The central row ``A[c, c + j]`` (``j`` from ``-c`` to ``N - 1 - c``) is
    taken as the Toeplitz sequence; its DTFT ``sum_j A[c, c + j] e^{-2 pi i nu j}``
    at ``nu`` is what a profile ``u_i = e^{2 pi i nu i}`` is multiplied by in
    the middle of the beam (exactly, for a circulant matrix at ``nu = k/N``).

    Parameters
    ----------
    matrix : array_like (N, N)
        The zone-space matrix (``K^2 G^T G`` for a CD-MPC, ``W G K`` for a
        decentralised controller).
    nu : array_like, optional
        Spatial frequencies in cycles per actuator spacing (default
        ``k / N``, ``k = 0 .. N // 2``).
    centre : int, optional
        Row to take (default ``N // 2``).

    Returns
    -------
    nu : numpy.ndarray
    symbol : numpy.ndarray (complex)
    """
    a = np.asarray(matrix, dtype=float)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f"matrix must be square, got shape {a.shape}")
    n = a.shape[0]
    c = n // 2 if centre is None else int(centre)
    nu = np.arange(n // 2 + 1) / n if nu is None else np.asarray(nu, dtype=float)
    j = np.arange(n) - c
    row = np.nan_to_num(a[c])
    return nu, np.exp(-2j * np.pi * np.outer(nu, j)) @ row


def sampled_lag(time_constant: float, delay: float, ts: float) -> tuple[float, float, float, int]:
    """Unit-gain FOPDT sampled exactly at ``ts`` with zero-order hold: ``(phi, c_old, c_new, n)``.

    ``x(k+1) = phi x(k) + c_old u(k - n - 1) + c_new u(k - n)`` for the delay
    ``(n + f) ts``; the pulse transfer function is
    ``h(z) = (c_new z^-n + c_old z^-n-1) / (z - phi)`` (the plant model
    :class:`~papercd.plant.fopdt.DiscreteFOPDT` simulates at ``dt = ts``).

    Parameters
    ----------
    time_constant, delay : float
        The lag ``T`` and the dead time ``l`` (s).
    ts : float
        Sample time (s).

    Returns
    -------
    tuple of (float, float, float, int)
    """
    steps = float(delay) / ts
    n = int(math.floor(steps + 1e-9))
    f = min(max(steps - n, 0.0), 1.0)
    if f < 1e-9:
        f = 0.0
    phi = math.exp(-ts / time_constant)
    tail = math.exp(-(1.0 - f) * ts / time_constant)
    return phi, tail - phi, 1.0 - tail, n


def _lag_ss(time_constant: float, delay: float, ts: float) -> tuple[np.ndarray, ...]:
    """The sampled unit-gain lag as a state-space ``(A, B, C, D)``, states ``[x, u(k-1) .. u(k-n-1)]``."""
    phi, c_old, c_new, n = sampled_lag(time_constant, delay, ts)
    nr = n + 1
    a = np.zeros((1 + nr, 1 + nr))
    b = np.zeros((1 + nr, 1))
    a[0, 0] = phi
    # v_j = u(k - j): v_0 is the input, v_j (j >= 1) the register j - 1
    for coef, j in ((c_new, n), (c_old, n + 1)):
        if j == 0:
            b[0, 0] += coef
        else:
            a[0, j] += coef
    b[1, 0] = 1.0
    for j in range(2, 1 + nr):
        a[j, j - 1] = 1.0
    c = np.zeros((1, 1 + nr))
    c[0, 0] = 1.0
    return a, b, c, np.zeros((1, 1))


def _lag_response(time_constant: float, delay: float, ts: float, z: np.ndarray) -> np.ndarray:
    phi, c_old, c_new, n = sampled_lag(time_constant, delay, ts)
    return (c_new * z ** (-n) + c_old * z ** (-n - 1)) / (z - phi)


def _linear_form_ss(form: Any) -> tuple[np.ndarray, ...]:
    """A controller's discrete :class:`~papercd.control.base.LinearForm` as one state-space from ``y`` to ``u``.

    The delay ports ``w_i = z_i`` delayed by ``n_i`` samples are closed with
    shift registers (``n_i = 0``: the algebraic loop is solved); the setpoint
    input is dropped (CD control regulates to the target).
    """
    sys = form.discrete
    a0, b0, c0, d0 = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    ts = float(sys.dt)
    delays = list(form.discrete_steps())  # whole samples; a fraction is in the discrete z itself
    m = len(delays)
    nx = a0.shape[0]
    if m == 0:
        return a0, b0[:, [1]], c0[[0], :], d0[[0], [1]].reshape(1, 1)
    # states: x_P, then for each port i a register of n_i samples (newest first)
    sizes = delays
    offs = np.concatenate([[nx], nx + np.cumsum(sizes)]).astype(int)
    ns = int(offs[-1])
    # w = R s + Sz z  (R reads the oldest register sample, Sz passes z for n_i = 0)
    r = np.zeros((m, ns))
    sz = np.zeros((m, m))
    for i, ni in enumerate(sizes):
        if ni == 0:
            sz[i, i] = 1.0
        else:
            r[i, offs[i] + ni - 1] = 1.0
    bw, by = b0[:, 2:], b0[:, [1]]
    cu, cz = c0[[0], :], c0[1:, :]
    duy, duw = d0[[0], [1]].reshape(1, 1), d0[[0], 2:]
    dzy, dzw = d0[1:, [1]], d0[1:, 2:]
    # z = cz x + dzy y + dzw w,  w = r s + sz z  ->  z = M (cz x + dzy y + dzw r s)
    mz = np.linalg.inv(np.eye(m) - dzw @ sz)
    ex = np.zeros((nx, ns))
    ex[:, :nx] = np.eye(nx)
    z_s = mz @ (cz @ ex + dzw @ r)
    z_y = mz @ dzy
    w_s = r + sz @ z_s
    w_y = sz @ z_y
    a = np.zeros((ns, ns))
    b = np.zeros((ns, 1))
    a[:nx] = a0 @ ex + bw @ w_s
    b[:nx] = by + bw @ w_y
    for i, ni in enumerate(sizes):
        if ni == 0:
            continue
        a[offs[i]] = z_s[i]
        b[offs[i], 0] = z_y[i, 0]
        for j in range(1, ni):
            a[offs[i] + j, offs[i] + j - 1] = 1.0
    c = cu @ ex + duw @ w_s
    d = duy + duw @ w_y
    return a, b, c, d


# ============================================================================ per-mode controllers
@dataclass
class ModeControllers:
    """The controller of each spatial mode as a discrete state-space from the filtered measurement to ``u``.

    Attributes
    ----------
    A, B, C, D : numpy.ndarray
        Shapes ``(K, n, n)``, ``(K, n, 1)``, ``(K, 1, n)``, ``(K, 1, 1)`` for
        ``K`` modes.
    model_gain : numpy.ndarray (K,)
        The mode's gain in the controller's model (``g(nu)``, complex for a
        non-symmetric map).
    active : numpy.ndarray of bool (K,)
        Modes the controller acts on.
    time_constant, delay : float
        The zone dynamics the loop is analysed with (the beam's central zone).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    model_gain: np.ndarray
    active: np.ndarray
    time_constant: float
    delay: float

    def frequency_response(self, z: np.ndarray) -> np.ndarray:
        """``C_nu(z)`` for every mode and every ``z`` (K, len(z))."""
        k, n = self.A.shape[0], self.A.shape[1]
        eye = np.eye(n)
        zz = np.asarray(z, dtype=complex)
        m = zz[None, :, None, None] * eye[None, None] - self.A[:, None].astype(complex)
        x = np.linalg.solve(m, np.broadcast_to(self.B[:, None].astype(complex), (k, zz.size, n, 1)))
        out = (self.C[:, None].astype(complex) @ x)[..., 0, 0] + self.D[:, :, 0]
        return np.where(self.active[:, None], out, 0.0)


def _mpc_mode_law(ctrl: Any, gamma: np.ndarray, lam_bend: np.ndarray, beam: int, time_constant: float,
                  delay: float, weights: tuple[float, float, float] | None = None) -> tuple[np.ndarray, ...]:
    """The unconstrained CD-MPC of each mode as ``(A, B, C, D)``: the QP of :class:`CDMPC` in mode coordinates.

    Mode coordinates: the profile's component along the mode's left singular
    vector of ``G K`` (gain ``gamma``, real), the zones' unit-gain outputs
    along the right one. The mean (``mu``) does not enter a mode ``nu > 0``.
    The controller's state is ``[x, u(k-1) .. u(k-L), x_f(k-1)]`` (model
    output, the inputs its delay line needs, the filtered model output); the
    matrices are read off the law by applying it to unit vectors (it is
    linear). ``weights`` (dimensionless move, setpoint and bending weights)
    replaces the controller's own (a tuner evaluates candidates this way).
    """
    a_pm = ctrl._a[:, :, beam]  # (hp, hc)
    sfree = ctrl._sfree[:, beam]
    cm = ctrl.effective_weight[:, beam]
    s = float(ctrl.scales[beam])
    if weights is None:
        weights = tuple(float(w[beam]) for w in (ctrl.weight_move, ctrl.weight_u, ctrl.weight_bend))
    wm, wu, wb = (float(w) * s for w in weights)
    hp, hc = a_pm.shape
    alpha = ctrl.filter_factor
    phi, c_old, c_new, n = sampled_lag(time_constant, delay, ctrl.ts)
    nl = n + 1
    ns = nl + 2
    k = gamma.size
    tmove = np.diag(np.r_[np.full(hc - 1, 2.0), 1.0]) - np.eye(hc, k=1) - np.eye(hc, k=-1)
    h = (gamma[:, None, None] ** 2) * (a_pm.T @ a_pm)[None] + wm * tmove[None] \
        + np.einsum("m,k,mq->kmq", cm, wu + wb * lam_bend, np.eye(hc))
    hinv_row0 = np.linalg.inv(h)[:, 0, :]  # (k, hc)

    def law(state: np.ndarray, yf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # state (k, ns), yf (k,) -> u (k,), next state (k, ns)
        x, hist, xf = state[:, 0], state[:, 1:1 + nl], state[:, 1 + nl]
        xf_new = xf + alpha * (x - xf)
        dhat = yf - gamma * xf_new
        u_prev = hist[:, 0]

        def u_at(j: int, future: np.ndarray | None) -> np.ndarray:
            # u(k + j): history for j < 0, the held (or given) value for j >= 0
            if j < 0:
                return hist[:, -j - 1]
            return u_prev if future is None else future

        xs = np.empty((k, hp))
        xp = x.copy()
        for p in range(1, hp + 1):
            j_new, j_old = p - 1 - n, p - 2 - n
            xp = phi * xp + c_new * u_at(j_new, None) + c_old * u_at(j_old, None)
            xs[:, p - 1] = xp
        cvec = gamma[:, None] * (xs - sfree[None, :] * u_prev[:, None]) + dhat[:, None]
        q = gamma[:, None] * (cvec @ a_pm)
        q[:, 0] -= wm * u_prev
        u = -np.einsum("km,km->k", hinv_row0, q)
        x_next = phi * x + c_new * u_at(-n, u) + c_old * u_at(-n - 1, u)
        hist_next = np.concatenate([u[:, None], hist[:, :-1]], axis=1)
        return u, np.column_stack([x_next, hist_next, xf_new])

    zero = np.zeros((k, ns))
    a = np.empty((k, ns, ns))
    c = np.empty((k, 1, ns))
    for i in range(ns):
        e = zero.copy()
        e[:, i] = 1.0
        u, nxt = law(e, np.zeros(k))
        a[:, :, i] = nxt
        c[:, 0, i] = u
    u, nxt = law(zero, np.ones(k))
    return a, nxt[:, :, None], c, u[:, None, None]


def zone_delays(controller: Any, process: Any) -> np.ndarray:
    """Each zone's measurement delay in the loop (dead time plus scan path), seconds (N,)."""
    from ..control.cd import CDMPC
    from ..control.cd.zone_model import measurement_delay

    n = process.n_zones
    if isinstance(controller, CDMPC):
        return np.broadcast_to(controller.model.delay, (n,)).astype(float)
    return np.asarray(measurement_delay(process.dynamics, process.model_map, controller.ts, scan_delay="per_zone"),
                      dtype=float)


def delay_zones(controller: Any, process: Any, n: int = 5) -> list[int]:
    """Zones whose delays stand for the beam's: the zones at ``n`` quantiles of the delay (distinct).

    The scan path gives the zones delays from ``l`` to ``l + scan_time``; a
    mode's loop depends on where that delay falls against the scan (a response
    that is whole by the next scan, or split over two), so the analysis is
    done for each of these zones' delays (and controllers) and combined.
    """
    d = zone_delays(controller, process)
    order = np.argsort(d, kind="stable")
    picks = [int(order[min(int(q * d.size), d.size - 1)]) for q in (np.arange(n) + 0.5) / n]
    out: list[int] = []
    for z in picks:
        if not any(abs(d[z] - d[o]) < 1e-9 for o in out):
            out.append(z)
    return out


def mode_controllers(controller: Any, process: Any, nu: np.ndarray | None = None, *,
                     weights: tuple[float, float, float] | None = None,
                     zone: int | None = None) -> tuple[np.ndarray, ModeControllers]:
    """The per-mode controllers of a CD controller on its (single-beam) process model.

    Parameters
    ----------
    controller : CDMPC or DecentralisedCD
        The CD controller.
    process : CDProcess
        Its process (the model side: ``G_model``, dynamics, map).
    nu : array_like, optional
        Spatial frequencies, cycles per actuator spacing (default ``k / N``,
        ``k = 1 .. N // 2``).
    weights : tuple of float, optional
        A CD-MPC's ``(weight_move, weight_u, weight_bend)`` to analyse instead
        of its own.
    zone : int, optional
        The zone whose delay (and, for a decentralised controller, whose zone
        controller) stands for every zone (default the central one; see
        :func:`delay_zones`).

    Returns
    -------
    nu : numpy.ndarray
    ModeControllers
    """
    from ..control.cd import CDMPC, DecentralisedCD

    if len(getattr(process, "beam_sizes", (1,))) != 1:
        raise ValueError("the spatial frequency analysis is for one actuator beam")
    n = process.n_zones
    nu = np.arange(1, n // 2 + 1) / n if nu is None else np.asarray(nu, dtype=float)
    dyn = process.dynamics
    tau = float(dyn.time_constant[0])
    centre = n // 2 if zone is None else int(zone)
    delay = float(zone_delays(controller, process)[centre])
    if isinstance(controller, CDMPC):
        gk = controller.G * controller._k[None, :]
        _, sym = circulant_symbol(gk.T @ gk, nu)
        gamma = np.sqrt(np.maximum(sym.real, 0.0))
        lam = 16.0 * np.sin(np.pi * nu) ** 4  # symbol of D2^T D2
        a, b, c, d = _mpc_mode_law(controller, gamma, lam, 0, tau, delay, weights)
        return nu, ModeControllers(a, b, c, d, gamma.astype(complex), gamma > 0, tau, delay)
    if isinstance(controller, DecentralisedCD):
        # the central zone's controller stands for every zone
        form = controller.controller.linear_form(min(centre, controller.controller.batch_size - 1))
        a0, b0, c0, d0 = _linear_form_ss(form)
        mapper = controller.mapper
        k_zone = np.broadcast_to(dyn.gain, (n,)).astype(float)
        zm = np.nan_to_num(mapper.matrix) @ (process.G_model * k_zone[None, :])
        _, sym = circulant_symbol(zm, nu)
        active = nu <= 0.5 * mapper.cutoff + 1e-12
        kk = nu.size
        rep = lambda m: np.broadcast_to(m, (kk,) + m.shape).copy()  # noqa: E731
        return nu, ModeControllers(rep(a0), rep(b0), rep(c0), rep(d0), sym, active, tau, delay)
    raise TypeError(f"no spatial frequency analysis for {type(controller).__name__} "
                    "(CDMPC and DecentralisedCD have one)")


# ============================================================================ uncertainty
@dataclass(frozen=True)
class ModelUncertainty:
    """Uncertainty of the spatial response: relative gain and width, and misalignment.

    Parameters
    ----------
    gain : float
        Relative error of the response gain (``0.2``: the true gain is
        0.8 to 1.2 times the model's), in ``[0, 1)``.
    width : float
        Relative error of the response width, in ``[0, 1)``.
    shift : float
        Misalignment, in actuator spacings (``>= 0``): the true map is
        shifted by up to this much either way.
    """

    gain: float = 0.2
    width: float = 0.1
    shift: float = 0.2

    def __post_init__(self) -> None:
        for name, lo, hi in (("gain", 0.0, 1.0), ("width", 0.0, 1.0), ("shift", 0.0, 10.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v < hi:
                raise ValueError(f"uncertainty {name} must be a number in [{lo:g}, {hi:g}), got {v!r}")

    def corners(self) -> list[tuple[float, float, float]]:
        """The grid of perturbed processes: ``(gain factor, width factor, shift)`` for -, 0, + of each."""
        g = sorted({1.0 - self.gain, 1.0, 1.0 + self.gain})
        w = sorted({1.0 - self.width, 1.0, 1.0 + self.width})
        s = sorted({-self.shift, 0.0, self.shift})
        return [(a, b, c) for a in g for b in w for c in s]

    def to_dict(self) -> dict[str, float]:
        """The three numbers."""
        return {"gain": self.gain, "width": self.width, "shift": self.shift}


def _true_processes(process: Any, unc: ModelUncertainty) -> list[tuple[tuple[float, float, float], Any, float]]:
    from ..plant.cd import SpatialResponse

    out = []
    spacing_mm = process.model_map.mean_spacing * process.bin_width_mm
    for gf, wf, sh in unc.corners():
        r = process.response
        resp = SpatialResponse(r.width * wf, r.attenuation, r.divergence)
        proc = process.replace(response=resp, shift_mm=process.shift_mm + sh * spacing_mm)
        out.append(((gf, wf, sh), proc, gf))
    return out


def true_mode_gains(controller: Any, process: Any, nu: np.ndarray, unc: ModelUncertainty,
                    mc: ModeControllers) -> tuple[np.ndarray, list[tuple[float, float, float]]]:
    """``g_true(nu)`` of every perturbed process of the uncertainty grid (P, K), as the controller's loop sees it.

    For a CD-MPC the loop sees ``K^2 G^T G_true`` through its model's
    ``G^T``, so the true gain of a mode is that matrix's symbol over the
    model's ``g(nu)``; for a decentralised controller it is the symbol of
    ``W G_true K`` (the zone-space interaction through the mapping).

    Parameters
    ----------
    controller : CDMPC or DecentralisedCD
        The controller.
    process : CDProcess
        Its (nominal) process; the grid perturbs its response and map.
    nu : numpy.ndarray (K,)
        Spatial frequencies, cycles per actuator spacing.
    unc : ModelUncertainty
        The uncertainty set.
    mc : ModeControllers
        The controller's per-mode form (:func:`mode_controllers`; its model gains).

    Returns
    -------
    gains : numpy.ndarray (P, K), complex
    labels : list of (gain factor, width factor, shift)
    """
    from ..control.cd import CDMPC

    n = process.n_zones
    k_zone = np.broadcast_to(process.dynamics.gain, (n,)).astype(float)
    rows, labels = [], []
    for label, proc, gf in _true_processes(process, unc):
        gt = proc.G_true * (gf * k_zone)[None, :]
        if isinstance(controller, CDMPC):
            gk = controller.G * controller._k[None, :]
            _, cross = circulant_symbol(gk.T @ gt, nu)
            gm = mc.model_gain.real
            rows.append(np.where(gm > 0, cross / np.where(gm > 0, gm, 1.0), 0.0))
        else:
            _, sym = circulant_symbol(np.nan_to_num(controller.mapper.matrix) @ gt, nu)
            rows.append(sym)
        labels.append(label)
    return np.array(rows), labels


# ============================================================================ the analysis
def _closed_loop(mc: ModeControllers, plant_gain: np.ndarray, ts: float, filter_factor: float):
    """Every mode's closed loop as a state-space: ``(A, B, C)`` from a disturbance at the gauge to the profile.

    States ``[controller, plant (lag and its delay line), y_f(k-1)]``; the
    disturbance ``d`` (or the scanner noise) enters the measurement
    ``y_m = g x + d``, ``y_f = (1 - alpha) y_f(k-1) + alpha y_m``,
    ``u = C_c x_c + D_c y_f``. The profile is ``g x + d`` for a disturbance
    (``S = 1 + C (zI - A)^-1 B``) and ``g x`` for noise (``S - 1``).
    """
    ap, bp, cp, _ = _lag_ss(mc.time_constant, mc.delay, ts)
    k, nc = mc.A.shape[0], mc.A.shape[1]
    npl = ap.shape[0]
    g = np.asarray(plant_gain, dtype=complex)
    dim = nc + npl + 1
    yf_x = np.zeros((k, 1, dim), dtype=complex)  # y_f as a function of the state (and alpha d)
    yf_x[:, 0, nc:nc + npl] = filter_factor * g[:, None] * cp[0][None, :]
    yf_x[:, 0, -1] = 1.0 - filter_factor
    act = mc.active[:, None, None]
    cc = np.where(act, mc.C, 0.0)
    dc = np.where(act, mc.D, 0.0)
    ac = np.where(act, mc.A, 0.0)
    bc = np.where(act, mc.B, 0.0)
    u_x = np.zeros((k, 1, dim), dtype=complex)
    u_x[:, :, :nc] = cc
    u_x = u_x + dc * yf_x
    a = np.zeros((k, dim, dim), dtype=complex)
    a[:, :nc, :nc] = ac
    a[:, :nc] += bc * yf_x
    a[:, nc:nc + npl, nc:nc + npl] = ap
    a[:, nc:nc + npl] += bp[None] * u_x
    a[:, -1:, :] = yf_x
    b = np.zeros((k, dim, 1), dtype=complex)
    b[:, :nc, 0] = bc[:, :, 0] * filter_factor
    b[:, nc:nc + npl, 0] = bp[None, :, 0] * (dc[:, 0, 0] * filter_factor)[:, None]
    b[:, -1, 0] = filter_factor
    c = np.zeros((k, 1, dim), dtype=complex)
    c[:, 0, nc:nc + npl] = g[:, None] * cp[0][None, :]
    return a, b, c


def mode_step_response(mc: ModeControllers, plant_gain: np.ndarray, ts: float, filter_factor: float,
                       n: int) -> np.ndarray:
    """Profile of every mode's loop after a unit step disturbance of the mode, scans ``0 .. n - 1`` (K, n).

    Parameters
    ----------
    mc : ModeControllers
        The per-mode controllers.
    plant_gain : numpy.ndarray (K,)
        Each mode's plant gain.
    ts, filter_factor : float
        Scan time and separation filter.
    n : int
        Scans.

    Returns
    -------
    numpy.ndarray (K, n), complex
    """
    a, b, c = _closed_loop(mc, plant_gain, ts, filter_factor)
    x = np.zeros(b.shape[:2], dtype=complex)
    out = np.empty((a.shape[0], n), dtype=complex)
    for k in range(n):
        out[:, k] = np.einsum("kj,kj->k", c[:, 0], x) + 1.0
        x = np.einsum("kij,kj->ki", a, x) + b[:, :, 0]
    return out


def mode_loop(mc: ModeControllers, plant_gain: np.ndarray, z: np.ndarray, ts: float,
              filter_factor: float, *, radius: bool = True) -> dict[str, np.ndarray]:
    """Sensitivities of every mode's loop with the plant gains ``plant_gain`` at the points ``z``.

    ``plant_gain`` is ``(K,)`` or ``(P, K)`` (``P`` processes). The loop
    without the plant gain, ``C_nu(z) F(z) h(z)``, is evaluated once; then
    ``S = 1 / (1 - g C F h)`` (disturbance to profile) and ``T = 1 - S``
    (scanner noise to profile, up to its sign). ``radius`` is the spectral
    radius of each closed loop (``< 1``: stable; an unstable loop's ``S``
    and ``T`` are not a response; ``radius=False`` leaves it out). Shapes
    ``(..., K, len(z))`` and ``(..., K)``.

    Parameters
    ----------
    mc : ModeControllers
        The per-mode controllers.
    plant_gain : numpy.ndarray (K,) or (P, K)
        Plant gains of the modes, for one or ``P`` processes.
    z : numpy.ndarray
        Points of the complex plane (``e^{j w ts}``).
    ts, filter_factor : float
        Scan time and separation filter.
    radius : bool
        Also the closed loops' spectral radii.

    Returns
    -------
    dict
        ``S``, ``T`` and (with ``radius``) ``radius``.
    """
    zz = np.asarray(z, dtype=complex)
    c = mc.frequency_response(zz)
    f = filter_factor * zz / (zz - (1.0 - filter_factor))
    h = _lag_response(mc.time_constant, mc.delay, ts, zz)
    lbar = c * (f * h)[None, :]
    g = np.asarray(plant_gain, dtype=complex)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = 1.0 / (1.0 - g[..., None] * lbar)
    if not radius:
        return {"S": s, "T": 1.0 - s}
    gk = g.reshape(-1, g.shape[-1])
    a = np.concatenate([_closed_loop(mc, row, ts, filter_factor)[0] for row in gk])
    rad = np.max(np.abs(np.linalg.eigvals(a)), axis=1)
    return {"S": s, "T": 1.0 - s, "radius": rad.reshape(g.shape)}


@dataclass
class SpatialAnalysis:
    """Result of :func:`spatial_analysis` (mode axis first, temporal frequency second).

    Attributes
    ----------
    nu : numpy.ndarray (K,)
        Spatial frequencies, cycles per actuator spacing.
    nu_per_m : numpy.ndarray (K,)
        The same in cycles per metre at the scanner.
    band_edge_per_m : float
        ``1 / (2 actuator spacing)``, cycles per metre.
    omega : numpy.ndarray (W,)
        Temporal frequencies, rad/s (0 to the scan rate's Nyquist ``pi / ts``).
    gain : numpy.ndarray (K,)
        ``|g(nu)|`` of the model (the gain per spatial frequency).
    gain_band : numpy.ndarray (K, 2)
        Smallest and largest ``|g_true(nu)|`` over the uncertainty grid.
    S, T : numpy.ndarray (K, W)
        Nominal sensitivity and complementary sensitivity (magnitudes).
    S_worst : numpy.ndarray (K, W)
        Largest ``|S|`` over the uncertainty grid.
    steady_state_sensitivity : numpy.ndarray (K,)
        ``|S_nu(1)|``: the part of a static disturbance of each mode the loop leaves.
    spatial_bandwidth : float
        Largest ``nu`` (cycles per spacing) up to which ``|S_nu(1)| <= 1/sqrt(2)``
        (0 if none).
    ms_nominal, ms_worst : float
        Peak of ``|S|`` nominally and over the grid (every mode, every ``w``).
    stable_nominal, stable_all : bool
        Every mode's loop stable (closed-loop eigenvalues) nominally / for every process of the grid.
    rs_margin : float
        Small-gain robust stability margin ``1 / max_nu (rho_nu max_w |T_nu|)``.
    noise_gain : numpy.ndarray (K,)
        ``||T_nu||_2^2``: the variance one unit of white measurement noise in the mode puts into the profile.
    step_cost : float
        Mean over the modes the controller acts on, and over the ``n_step``
        scans after a unit step disturbance of the mode, of the squared
        profile (1: nothing removed): the performance a robust tuning
        minimises (speed of the response and the offset it leaves).
    uncertainty : ModelUncertainty
    spacing_mm : float
        Actuator spacing at the scanner.
    """

    nu: np.ndarray
    nu_per_m: np.ndarray
    band_edge_per_m: float
    omega: np.ndarray
    gain: np.ndarray
    gain_band: np.ndarray
    S: np.ndarray
    T: np.ndarray
    S_worst: np.ndarray
    steady_state_sensitivity: np.ndarray
    spatial_bandwidth: float
    ms_nominal: float
    ms_worst: float
    stable_nominal: bool
    stable_all: bool
    rs_margin: float
    noise_gain: np.ndarray
    step_cost: float = float("nan")
    uncertainty: ModelUncertainty = field(default_factory=ModelUncertainty)
    spacing_mm: float = 1.0

    def noise_variance(self, noise_std: float, n_bins: int) -> float:
        """Variance per bin the white scanner noise ``noise_std`` adds to the true profile.

        The noise of each bin is independent, so each of the ``N`` zone-space
        modes carries ``noise_std^2`` of it; mode ``nu`` passes
        ``||T_nu||_2^2`` of that into the profile (both signs of ``nu`` but 0
        and Nyquist), spread over the ``M`` bins.
        """
        k = self.nu.size
        w = np.full(k, 2.0)
        if k and abs(self.nu[-1] - 0.5) < 1e-12:
            w[-1] = 1.0
        return float(noise_std ** 2 * np.sum(w * self.noise_gain) / n_bins)

    def summary(self) -> dict[str, float]:
        """The scalar results as plain values (for metrics and reports)."""
        return {"spatial_bandwidth": self.spatial_bandwidth,
                "spatial_bandwidth_per_m": self.spatial_bandwidth / (self.spacing_mm / 1000.0),
                "ms_nominal": self.ms_nominal, "ms_worst": self.ms_worst,
                "stable_nominal": float(self.stable_nominal), "stable_all": float(self.stable_all),
                "rs_margin": self.rs_margin, "step_cost": self.step_cost}


def spatial_analysis(controller: Any, process: Any, uncertainty: ModelUncertainty | None = None, *,
                     filter_factor: float | None = None, n_omega: int = 256) -> SpatialAnalysis:
    """Two-dimensional frequency analysis of a CD loop and its robustness (module docstring).

    Parameters
    ----------
    controller : CDMPC or DecentralisedCD
        The controller (designed on ``process``).
    process : CDProcess
        One beam; its model side is the nominal process.
    uncertainty : ModelUncertainty, optional
        The uncertainty set (default ``ModelUncertainty()``).
    filter_factor : float, optional
        The separation's exponential filter factor (default: the controller's
        ``filter_factor``; required for a controller that does not carry one).
    n_omega : int
        Temporal frequencies from 0 to ``pi / ts`` (``>= 8``).

    Returns
    -------
    SpatialAnalysis
    """
    unc = ModelUncertainty() if uncertainty is None else uncertainty
    if not isinstance(unc, ModelUncertainty):
        raise TypeError(f"uncertainty must be a ModelUncertainty, got {type(unc).__name__}")
    if isinstance(n_omega, bool) or int(n_omega) != n_omega or n_omega < 8:
        raise ValueError(f"n_omega must be an integer >= 8, got {n_omega!r}")
    ts = float(controller.ts)
    if filter_factor is None:
        filter_factor = getattr(controller, "filter_factor", None)
        if filter_factor is None:
            raise ValueError(f"give filter_factor: {type(controller).__name__} does not carry the separation's")
    alpha = float(filter_factor)
    if not (math.isfinite(alpha) and 0 < alpha <= 1):
        raise ValueError(f"filter_factor must be in (0, 1], got {filter_factor!r}")
    mcs = [mode_controllers(controller, process, zone=z)[1] for z in delay_zones(controller, process)]
    nu = mode_controllers(controller, process)[0]
    gt, _ = true_mode_gains(controller, process, nu, unc, mcs[0])
    spacing_mm = process.model_map.mean_spacing * process.bin_width_mm
    return analyse_modes(mcs, nu, gt, ts, alpha, uncertainty=unc, spacing_mm=spacing_mm, n_omega=n_omega)


def analyse_modes(mcs: Any, nu: np.ndarray, gt: np.ndarray, ts: float, filter_factor: float, *,
                  uncertainty: ModelUncertainty, spacing_mm: float, n_omega: int = 256,
                  n_step: int = 30) -> SpatialAnalysis:
    """The analysis of :func:`spatial_analysis` from per-mode controllers and the true mode gains.

    The loop is analysed for each zone delay of ``mcs`` (:func:`delay_zones`):
    sensitivities, stability and margins are the worst over them, the noise
    gains and the step cost their mean (the zones' delays are spread evenly
    over the quantiles).

    Parameters
    ----------
    mcs : ModeControllers or list of ModeControllers
        The controllers (:func:`mode_controllers`), one per zone delay.
    nu : numpy.ndarray (K,)
        Their spatial frequencies (cycles per spacing).
    gt : numpy.ndarray (P, K)
        True mode gains of the uncertainty grid (:func:`true_mode_gains`).
    ts, filter_factor : float
        Scan time and separation filter.
    uncertainty : ModelUncertainty
        The set ``gt`` comes from (reported).
    spacing_mm : float
        Actuator spacing at the scanner.
    n_omega : int
        Temporal frequencies.
    n_step : int
        Scans of the step responses of :attr:`SpatialAnalysis.step_cost`.

    Returns
    -------
    SpatialAnalysis
    """
    alpha = filter_factor
    unc = uncertainty
    mcs = [mcs] if isinstance(mcs, ModeControllers) else list(mcs)
    # 0 itself is left out: an integrating controller's C(z) has its pole there (|S| at 1e-6 of the scan
    # rate's Nyquist frequency is the steady state to that order)
    omega = np.linspace(0.0, math.pi / ts, int(n_omega))
    omega[0] = 1e-6 * math.pi / ts
    z = np.exp(1j * omega * ts)
    wts = omega * ts
    wts[0] = 0.0
    g0 = mcs[0].model_gain
    active = mcs[0].active
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(np.abs(g0)[None, :] > 0, np.abs(gt / np.where(np.abs(g0) > 0, g0, 1.0)[None, :] - 1.0), 0.0)
    rho = np.where(active, rel.max(axis=0), 0.0)
    s_nom = t_nom = s_worst = None
    stable_nominal = stable_all = True
    noise_gain, steps = [], []
    perts = []
    for mc in mcs:
        nom = mode_loop(mc, g0, z, ts, alpha)
        pert = mode_loop(mc, gt, z, ts, alpha, radius=False)
        perts.append((mc, pert))
        sa_, ta_ = np.abs(nom["S"]), np.abs(nom["T"])
        sw = np.maximum(sa_, np.abs(pert["S"]).max(axis=0))
        s_nom = sa_ if s_nom is None else np.maximum(s_nom, sa_)
        t_nom = ta_ if t_nom is None else np.maximum(t_nom, ta_)
        s_worst = sw if s_worst is None else np.maximum(s_worst, sw)
        stable_nominal &= bool(np.all(nom["radius"] < 1.0 - 1e-12))
        # H2 norm over [0, pi/ts]: (1/pi) int_0^pi |T|^2 dw (trapezoid on the grid)
        noise_gain.append(np.trapezoid(ta_ ** 2, wts, axis=1) / math.pi)
        step = mode_step_response(mc, g0, ts, alpha, n_step)
        steps.append(float(np.mean(np.abs(step[active]) ** 2)) if np.any(active) else 1.0)
    peak_t = np.nanmax(t_nom, axis=1)
    with np.errstate(divide="ignore"):
        worst = np.max(rho * peak_t)
    rs = float(1.0 / worst) if worst > 0 else math.inf
    # A small-gain margin above 1 proves every process of the set stable (the grid's model errors are within
    # rho); only below it are the grid's closed loops checked one by one.
    stable_all = stable_nominal
    if stable_nominal and rs <= 1.0:
        for mc, _ in perts:
            stable_all &= bool(np.all(mode_loop(mc, gt, z[:1], ts, alpha)["radius"] < 1.0 - 1e-12))
    sss = s_nom[:, 0]
    ok = sss <= 1.0 / math.sqrt(2.0)
    first_bad = int(np.argmin(ok)) if not ok.all() else ok.size
    bw = float(nu[first_bad - 1]) if first_bad > 0 else 0.0
    noise_gain = np.mean(noise_gain, axis=0)
    integ = float(np.mean(steps))
    t_abs = t_nom
    return SpatialAnalysis(nu=nu, nu_per_m=nu / (spacing_mm / 1000.0), band_edge_per_m=1000.0 / (2.0 * spacing_mm),
                           omega=omega, gain=np.abs(g0),
                           gain_band=np.column_stack([np.abs(gt).min(axis=0), np.abs(gt).max(axis=0)]),
                           S=s_nom, T=t_abs, S_worst=s_worst, steady_state_sensitivity=sss,
                           spatial_bandwidth=bw, ms_nominal=float(np.nanmax(s_nom)),
                           ms_worst=float(np.nanmax(s_worst)), stable_nominal=stable_nominal,
                           stable_all=bool(stable_all), rs_margin=rs, noise_gain=noise_gain,
                           step_cost=integ, uncertainty=unc, spacing_mm=spacing_mm)



# ============================================================================ predicted closed-loop variance
@dataclass
class ModalModel:
    """A CD loop split into scalar mode loops in a basis of actuator profiles (:func:`modal_model`).

    Attributes
    ----------
    nu : numpy.ndarray (N,)
        Dominant spatial frequency of each mode (cycles per spacing).
    V : numpy.ndarray (N, N)
        The modes' actuator profiles (orthonormal columns).
    E : numpy.ndarray (N, M)
        What each mode's loop reads of a profile (its scalar measurement ``E y``).
    R : numpy.ndarray (M, N)
        The profile a zone-output vector makes: ``P G K`` (``P`` removes the mean).
    controllers : list of ModeControllers
        Each mode's controller and model gain, one set per zone delay of
        :func:`delay_zones` (a prediction averages over them).
    """

    nu: np.ndarray
    V: np.ndarray
    E: np.ndarray
    R: np.ndarray
    controllers: list[ModeControllers]


#: eigenvectors of a CD-MPC's steady-state Hessian by (controller, bending weight): a tuner asks for the same
#: few again and again
_EIG_CACHE: dict[tuple[int, float], np.ndarray] = {}


def modal_model(controller: Any, process: Any, *,
                weights: tuple[float, float, float] | None = None) -> ModalModel:
    """The loop mode by mode in a basis of the actual model (edges and a non-uniform map included).

    * CD-MPC: the eigenvectors ``v`` of ``A + w_bend s D2^T D2`` with
      ``A = (G K)^T P (G K)`` (``P`` removes the mean, which MD control
      owns): the basis in which the controller's steady state (the
      steady-state QP) is diagonal. A mode's gain is ``sqrt(v^T A v)``, its
      bending symbol ``v^T D2^T D2 v``, and it reads ``v^T (G K)^T P y /
      gain`` (the law depends on the profile only through ``(G K)^T``).
    * Decentralised: the mapping's own singular vectors of the mean-removed
      ``G`` (its kept modes act); a mode reads ``v^T W y`` and its gain is
      ``v^T W G K v`` (the zone-space interaction through the mapping ``W``).

    The coupling between modes that the basis leaves (off-diagonal terms of
    ``A`` for the MPC, of ``W G K`` for the mapping) is neglected; the profile
    is rebuilt from every mode's zone output through ``P G K``. Each mode's
    loop is built for every zone delay of :func:`delay_zones`.

    Parameters
    ----------
    controller : CDMPC or DecentralisedCD
        The controller.
    process : CDProcess
        Its process (one beam).
    weights : tuple of float, optional
        A CD-MPC's ``(weight_move, weight_u, weight_bend)`` instead of its own.

    Returns
    -------
    ModalModel
    """
    from ..control.cd import CDMPC, DecentralisedCD

    if len(getattr(process, "beam_sizes", (1,))) != 1:
        raise ValueError("the mode analysis is for one actuator beam")
    n = process.n_zones
    k = np.broadcast_to(process.dynamics.gain, (n,)).astype(float)
    gk = process.G_model * k[None, :]
    pgk = gk - gk.mean(axis=0, keepdims=True)
    tau = float(process.dynamics.time_constant[0])
    zones = delay_zones(controller, process)
    delays = zone_delays(controller, process)
    d2 = np.diff(np.eye(n), 2, axis=0)
    bend = d2.T @ d2
    if isinstance(controller, CDMPC):
        a = pgk.T @ pgk
        wb = (float(controller.weight_bend[0]) if weights is None else float(weights[2])) * float(controller.scales[0])
        key = (id(controller), wb)
        v = _EIG_CACHE.get(key)
        if v is None:
            v = np.linalg.eigh(a + wb * bend)[1][:, ::-1]
            _EIG_CACHE.clear() if len(_EIG_CACHE) > 32 else None
            _EIG_CACHE[key] = v
        gam2 = np.einsum("ij,ij->j", v, a @ v)
        gamma = np.sqrt(np.maximum(gam2, 0.0))
        lam = np.einsum("ij,ij->j", v, bend @ v)
        active = gamma > 1e-9 * max(float(gamma.max()), 1e-300)
        e = (v.T @ pgk.T) / np.where(active, gamma, 1.0)[:, None]
        mcs = []
        for z in zones:
            ma, mb, mcc, md = _mpc_mode_law(controller, gamma, lam, 0, tau, float(delays[z]), weights)
            mcs.append(ModeControllers(ma, mb, mcc, md, gamma.astype(complex), active, tau, float(delays[z])))
    elif isinstance(controller, DecentralisedCD):
        mapper = controller.mapper
        gm = process.G_model - process.G_model.mean(axis=0, keepdims=True)
        _, _, vt = np.linalg.svd(gm, full_matrices=False)
        v = vt.T
        w = np.nan_to_num(mapper.matrix)
        gain = np.einsum("ij,ij->j", v, (w @ gk) @ v)
        kept = np.abs(vt @ mapper._vr).max(axis=1) > 0.5 if mapper.rank else np.zeros(n, dtype=bool)
        rep = lambda m_: np.broadcast_to(m_, (n,) + m_.shape).copy()  # noqa: E731
        mcs = []
        for z in zones:
            form = controller.controller.linear_form(min(z, controller.controller.batch_size - 1))
            a0, b0, c0, d0 = _linear_form_ss(form)
            mcs.append(ModeControllers(rep(a0), rep(b0), rep(c0), rep(d0), gain.astype(complex), kept, tau,
                                       float(delays[z])))
        e = v.T @ w
    else:
        raise TypeError(f"no mode analysis for {type(controller).__name__} (CDMPC and DecentralisedCD have one)")
    nu = np.argmax(np.abs(np.fft.rfft(v, axis=0)), axis=0) / n
    return ModalModel(nu=nu, V=v, E=e, R=pgk, controllers=mcs)


def predicted_variance(model: ModalModel, disturbance: Any, ts: float, filter_factor: float, *,
                       window_start: int = 0, noise_std: float = 0.0) -> dict[str, float]:
    """Variance per bin of the closed-loop profile over a window, predicted mode by mode (a linear prediction).

    Each disturbance profile (what the sheet shows with the actuators at 0,
    one per scan from the start of control; a static profile is a step at
    scan 0) is read by every mode's loop (``E d``); each mode's closed loop
    gives its zone output, and the profile is ``P d + P G K V x``. The scanner
    noise ``n`` (white, per bin) reaches the profile through the same loops:
    its variance is ``noise_std^2 sum_i ||E_i||^2 ||(R V)_i||^2 ||T_x,i||_2^2 / M``
    with ``T_x`` the mode's response from measurement to zone output. The
    limits are not in it.

    Parameters
    ----------
    model : ModalModel
        The loop's modes (:func:`modal_model`).
    disturbance : array_like (T, M)
        Disturbance profiles, one per scan.
    ts, filter_factor : float
        Scan time and separation filter.
    window_start : int
        First scan of the window the variance is pooled over.
    noise_std : float
        White scanner noise per bin.

    Returns
    -------
    dict
        ``total``, ``disturbance``, ``noise`` (variances per bin) and ``two_sigma``.
    """
    d = np.atleast_2d(np.asarray(disturbance, dtype=float))
    m = model.R.shape[0]
    if d.shape[1] != m:
        raise ValueError(f"disturbance has {d.shape[1]} bins, the model {m}")
    if not 0 <= window_start < d.shape[0]:
        raise ValueError(f"window_start must be in [0, {d.shape[0] - 1}], got {window_start!r}")
    d = d - d.mean(axis=1, keepdims=True)
    inp = (d @ model.E.T).astype(complex)  # (T, K) what each mode reads
    rv = model.R @ model.V  # (M, K)
    gain_e = np.sum(model.E ** 2, axis=1)
    gain_r = np.sum(rv ** 2, axis=0)
    var_ds, var_ns = [], []
    for mc in model.controllers:
        a, b, c = _closed_loop(mc, mc.model_gain, ts, filter_factor)
        g = mc.model_gain
        cx = c[:, 0] / np.where(np.abs(g) > 0, g, 1.0)[:, None]  # zone output of the mode
        x = np.zeros(b.shape[:2], dtype=complex)
        var = []
        for k in range(d.shape[0]):
            if k >= window_start:
                y = d[k] + rv @ np.einsum("kj,kj->k", cx, x).real
                var.append(np.mean((y - y.mean()) ** 2))
            x = np.einsum("kij,kj->ki", a, x) + b[:, :, 0] * inp[k][:, None]
        var_ds.append(float(np.mean(var)))
        if noise_std > 0:
            # impulse response of measurement -> zone output, long enough for a stable loop to decay
            h2 = np.zeros(mc.A.shape[0])
            xi = b[:, :, 0].copy()
            start = np.linalg.norm(xi)
            for k in range(1, 2000):
                h2 += np.abs(np.einsum("kj,kj->k", cx, xi).real) ** 2
                xi = np.einsum("kij,kj->ki", a, xi)
                if k > 20 and np.linalg.norm(xi) < 1e-9 * start:
                    break
            var_ns.append(float(noise_std ** 2 * np.sum(gain_e * gain_r * h2) / m))
    var_d = float(np.mean(var_ds))
    var_n = float(np.mean(var_ns)) if var_ns else 0.0
    return {"total": var_d + var_n, "disturbance": var_d, "noise": var_n,
            "two_sigma": 2.0 * math.sqrt(var_d + var_n)}
