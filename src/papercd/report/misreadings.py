"""Numbers an engineer would otherwise misread in the report, each computed and shown, not asserted.

* :func:`controller_alone`: a loop marked unstable although its gain and
  phase margins are positive: the controller's own loop (its ESO, internal
  model and weighting, through the model's dead time) is unstable with the
  process disconnected.
* :func:`gain_crossings`: a loop marked stable with a negative phase margin:
  ``|L| = 1`` at many frequencies (the dead time makes the Nyquist curve wind),
  and the phase margin is the one of smallest magnitude among them.
* :func:`weighted_offset`: the literal eq. (14) reading of M-PADRC does not
  reject a load step: its steady state, in closed form and from a long run.
* :func:`eq18_check`: the paper's eq. (18) against the algebra of eqs. (5),
  (14), (16), (17), numerically (the tests repeat it symbolically).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..plant.fopdt import FOPDT
from .specs import ControllerSpec

__all__ = ["controller_alone", "gain_crossings", "weighted_offset", "weighted_steady_state", "eq18_check"]


def controller_alone(spec: ControllerSpec, t_end: float = 60.0, dt: float = 0.01, r: float = 1.0) -> dict[str, Any]:
    """The controller's command with the measurement held at 0 (the process disconnected), setpoint ``r``.

    Parameters
    ----------
    spec : ControllerSpec
        The controller.
    t_end, dt : float
        Length and step of the run in seconds.
    r : float
        Setpoint.

    Returns
    -------
    dict
        ``t`` and ``u`` (arrays), ``u_at`` (the command at 10, 20, 40 s and at
        the end), and ``grows`` (the command's last-10-s peak over its 10-20 s
        peak exceeds 10).
    """
    ctrl = spec.build(dt)
    n = int(round(t_end / dt)) + 1
    u = np.empty(n)
    for k in range(n):  # a single loop stepped by hand: no process, y = 0
        u[k] = float(np.ravel(ctrl.step(r, 0.0))[0])
    t = np.arange(n) * dt
    at = {float(s): float(u[min(n - 1, int(round(s / dt)))]) for s in (10.0, 20.0, 40.0, t_end)}
    early = np.max(np.abs(u[int(10 / dt):int(20 / dt)]))
    late = np.max(np.abs(u[-int(10 / dt):]))
    return {"t": t, "u": u, "u_at": at, "grows": bool(late > 10.0 * early)}


def gain_crossings(spec: ControllerSpec, plant: FOPDT) -> dict[str, Any]:
    """Every gain crossover of ``L`` (exact delay) with the phase margin there, and the stability verdict.

    Parameters
    ----------
    spec : ControllerSpec
        The controller.
    plant : FOPDT
        The process (one loop).

    Returns
    -------
    dict
        ``w`` (the crossover frequencies), ``pm`` (the phase margin at each), ``reported_pm`` (the one
        :func:`papercd.analysis.margins` reports), ``stable``, ``n_unstable`` and ``dm``.
    """
    from ..analysis import margins
    from ..analysis.loop import loop_response

    ctrl = spec.build()
    m = margins(plant, ctrl)
    wg = np.asarray(m.gain_crossovers[0], float) if m.gain_crossovers else np.zeros(0)
    lv = np.asarray(loop_response(plant, spec.build(), omega=wg).L).reshape(-1) if wg.size else np.zeros(0)
    pm = np.remainder(np.degrees(np.angle(lv)), 360.0) - 180.0
    return {"w": wg, "pm": pm, "reported_pm": float(m.pm), "stable": bool(m.stable), "dm": float(m.dm),
            "n_unstable": int(m.n_unstable)}


def weighted_steady_state(k: float, k_m: float, pm: float, r: float = 1.0, w: float = 0.0) -> float:
    """Steady output of the ``weighted`` reading: ``y = K (r p_m + (p_m - 1) K_m w) / (K + (p_m - 1) K_m)``.

    Parameters
    ----------
    k, k_m : float
        Process and model gains.
    pm : float
        The approximation parameter ``p_m``.
    r, w : float
        Setpoint, and the steady load at the process input.

    At rest the ESO's integral action makes ``y_fb = r`` with ``y_fb = y_p + W(0) (y_p' - y_p)``,
    ``W(0) = (p_m - 1) / p_m``, ``y_p = K (u + w)`` and ``y_p' = K_m u``; solving for ``u`` gives it.
    """
    return k * (r * pm + (pm - 1.0) * k_m * w) / (k + (pm - 1.0) * k_m)


def weighted_offset(spec: ControllerSpec, plant: FOPDT, r: float = 1.0, w: float = -0.5, t_load: float = 80.0,
                    t_end: float = 3000.0) -> dict[str, Any]:
    """The ``weighted`` reading of a (tuned) M-PADRC on ``plant``: closed-form and simulated steady states.

    Parameters
    ----------
    spec : ControllerSpec
        An M-PADRC (its ``feedback`` is switched to ``"weighted"``).
    plant : FOPDT
        The process (one loop).
    r, w : float
        Setpoint, and the load step at the process input.
    t_load, t_end : float
        Time of the load step and length of the run in seconds.

    Returns
    -------
    dict
        ``pm``, ``predicted`` (:func:`weighted_steady_state` after the load), ``simulated`` (the mean of
        ``y`` over the run's last 100 s), ``at_rest`` (its peak-to-peak there below 1e-4), and the same
        for the setpoint alone before the load (``predicted_r``, which is ``r`` exactly on the
        nominal plant).
    """
    from ..plant.disturbances import Step
    from ..sim.engine import simulate

    s = ControllerSpec(spec.label, spec.kind, dict(spec.params, feedback="weighted"), spec.source, ts=spec.ts)
    ts = s.ts if s.ts is not None else 0.01
    res = simulate(plant, s.build(), t_end=t_end, dt=ts, setpoint=r, disturbance=Step(t_load, w))
    y = np.ravel(res.y)
    tail = y[-int(round(100.0 / ts)):]
    k, k_m, pm = float(plant.gain[0]), float(spec.params["model"]["gain"]), float(spec.params["pm"])
    return {"pm": pm, "predicted": weighted_steady_state(k, k_m, pm, r, w), "simulated": float(np.mean(tail)),
            "at_rest": bool(np.ptp(tail) < 1e-4), "predicted_r": weighted_steady_state(k, k_m, pm, r, 0.0),
            "error": float(r - weighted_steady_state(k, k_m, pm, r, w))}


def eq18_check(b0: float, wc: float, wo: float, pm: float, model: FOPDT, s: complex = 0.3 + 0.7j) -> dict[str, Any]:
    """Eq. (18) as printed against the algebra it comes from, at one complex frequency.

    From the control law (5), ``b0 u = k1 (r - z1) - z2``, and the LESO's
    responses (16), (17) to ``y_fb`` and ``u`` (with ``z2``'s ``u`` term
    ``-wo^2 b0 u / (s + wo)^2``, the sign the observer has and the one under
    which eq. (18)'s denominator comes out; eq. (17) prints ``+``), with the
    weighted feedback of eq. (14), ``y_fb = y_p / (P_m + 1) + P_m / (P_m + 1)
    G_m1 u``:

        u = D / {b0 s (s + k1 + 2 wo) (P_m + 1) + N P_m G_m1} * [(P_m + 1) k1 r - N / D y_p]

    with ``D = (s + wo)^2``, ``N = (2 k1 wo + wo^2) s + k1 wo^2``. Eq. (18)
    prints the same fraction times ``[k1 r - N / (D (P_m + 1)) y_p - ...]``:
    its bracket lacks the factor ``P_m + 1`` that its denominator carries.

    Parameters
    ----------
    b0, wc, wo, pm : float
        The M-PADRC's ``b0``, ``w_c = k1``, ``w_o`` and ``p_m``.
    model : FOPDT
        Its internal model (``G_m1`` is the delay-free part).
    s : complex
        The frequency at which both sides are evaluated.

    Returns
    -------
    dict
        The ``r`` and ``y_p`` coefficients of ``u`` both ways and their ratios
        (printed / derived; ``1 / (P_m + 1)`` when the slip is there).
    """
    k, t = float(model.gain[0]), float(model.time_constant[0])
    l = float(model.delay[0])
    bm, am = k / t, 1.0 / t
    g_m1 = bm / (s + am)
    p = (2 * pm - 2) / (l * s + 2)  # fig. 4's P_m
    d = (s + wo) ** 2
    n = (2 * wc * wo + wo**2) * s + wc * wo**2
    # derived: solve b0 u = k1 (r - z1) - z2 for u, z1 = (2 wo s + wo^2)/D yfb + b0 s/D u,
    # z2 = wo^2 s/D yfb - wo^2 b0/D u, yfb = y_p/(P+1) + P/(P+1) G_m1 u; coefficients of r and y_p
    n1 = 2 * wo * s + wo**2
    a_u = b0 + wc * b0 * s / d - wo**2 * b0 / d + (wc * n1 + wo**2 * s) / d * p / (p + 1) * g_m1
    der_r = wc / a_u
    der_y = -(wc * n1 + wo**2 * s) / d / (p + 1) / a_u
    frac = d / (b0 * (s**2 + (wc + 2 * wo) * s) * (p + 1) + n * p * g_m1)
    pr_r = frac * wc
    pr_y = -frac * n / (d * (p + 1))
    return {"derived_r": complex(der_r), "printed_r": complex(pr_r), "derived_y": complex(der_y),
            "printed_y": complex(pr_y), "ratio_r": complex(pr_r / der_r), "ratio_y": complex(pr_y / der_y),
            "one_over_p1": complex(1.0 / (p + 1))}
