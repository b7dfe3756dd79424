"""Classic tuning rules for the FOPDT process ``K / (T s + 1) e^{-l s}``.

* :func:`simc_params`, :func:`simc` — Skogestad's SIMC PI rule (Skogestad,
  "Simple analytic rules for model reduction and PID controller tuning",
  J. Process Control 13, 2003): ``Kc = T / (K (tau_c + l))``,
  ``tau_I = min(T, 4 (tau_c + l))``, ``ki = Kc / tau_I``; ``tau_c = l`` is the
  "tight but robust" default.
* :func:`dahlin` — the Dahlin (lambda) PI rule the paper cites for the
  FuzzyPID-FSmith initial gains: ``Kp0 = T / (K lambda)``,
  ``Ki0 = 1 / (K lambda)``, ``Kd0 = 0`` (docs/controllers.md, "Tuning rules").
* :func:`paper_rules` — the paper's section 3.3 starting values for
  (M-)PADRC: ``b0 = (2..5) b``, ``wo = (2..5) wc``, ``p_m = 2 l_m / T``,
  ``T_f = l_m`` (the paper calls the filter constant ``T_m``).

Each function takes one plant (a batched plant gives arrays of values).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._validation import as_param
from ..control.pi import PI
from ..plant.fopdt import FOPDT

__all__ = ["simc_params", "simc", "dahlin", "paper_rules"]


def _check_plant(plant: Any) -> FOPDT:
    if not isinstance(plant, FOPDT):
        raise TypeError(f"plant must be a papercd FOPDT, got {type(plant).__name__}")
    return plant


def _out(a: np.ndarray) -> float | np.ndarray:
    """Plain float for a single plant, array for a batch."""
    return float(a[0]) if a.size == 1 else a


def simc_params(plant: FOPDT, tau_c: Any = None) -> dict[str, Any]:
    """SIMC PI parameters (Skogestad 2003) for a FOPDT process.

    Parameters
    ----------
    plant : FOPDT
        The process model.
    tau_c : float or array_like, optional
        Desired closed-loop time constant in seconds, ``> 0``. Default: the
        plant's delay ``l`` (Skogestad's recommendation for tight, robust
        control).

    Returns
    -------
    dict
        ``kp`` (= ``Kc``), ``ki`` (= ``Kc / tau_I``, 1/s), ``tau_i`` and
        ``tau_c``; floats for a single plant, arrays for a batch.

    Raises
    ------
    ValueError
        If ``tau_c <= 0`` (or the default ``tau_c = l`` is 0 for a delay-free
        plant).

    Examples
    --------
    >>> import papercd as pc
    >>> p = pc.tuning.simc_params(pc.FOPDT(1.14, 2.43, 8.0))
    >>> round(p["kp"], 4), round(p["tau_i"], 2)
    (0.1332, 2.43)
    """
    plant = _check_plant(plant)
    k, t, l = plant.gain, plant.time_constant, plant.delay
    if tau_c is None:
        if np.any(l <= 0):
            raise ValueError("tau_c defaults to the plant delay, which is 0 here; give tau_c in (0, inf)")
        tc = l.copy()
    else:
        tc = as_param("tau_c", tau_c, lo=0.0, lo_open=True)
    kc = t / (k * (tc + l))
    tau_i = np.minimum(t, 4.0 * (tc + l))
    return {"kp": _out(kc), "ki": _out(kc / tau_i), "tau_i": _out(tau_i),
            "tau_c": _out(np.broadcast_to(tc, kc.shape).astype(float))}


def simc(plant: FOPDT, tau_c: Any = None, ts: float = 0.1, *, u_min: Any = None, u_max: Any = None,
         rate_limit: Any = None, u0: Any = 0.0) -> PI:
    """A :class:`~papercd.control.pi.PI` controller tuned by SIMC.

    Parameters
    ----------
    plant : FOPDT
        The process model; its gain must be positive (PI needs ``ki >= 0``;
        for a reverse-acting process feed ``-y`` and ``-r``).
    tau_c : float or array_like, optional
        Closed-loop time constant, default ``l`` (see :func:`simc_params`).
    ts : float
        Controller sample time in seconds, default 0.1 (small against the
        paper's ``T = 2.43 s`` and ``l = 8 s``).
    u_min, u_max, rate_limit, u0
        Passed to the PI (see :class:`~papercd.control.base.Controller`).

    Returns
    -------
    PI

    Examples
    --------
    >>> import papercd as pc
    >>> pi = pc.tuning.simc(pc.FOPDT(1.14, 2.43, 8.0), ts=0.1, u_min=-5, u_max=5)
    >>> round(float(pi.kp[0]), 4)
    0.1332
    """
    plant = _check_plant(plant)
    if np.any(plant.gain < 0):
        raise ValueError("simc() needs a positive plant gain (PI's ki must be >= 0); "
                         "for a reverse-acting process control -y")
    p = simc_params(plant, tau_c)
    return PI(p["kp"], p["ki"], ts, u_min=u_min, u_max=u_max, rate_limit=rate_limit, u0=u0)


def dahlin(plant: FOPDT, lam: Any) -> dict[str, Any]:
    """Dahlin (lambda) PI gains for a FOPDT process (the rule as docs/controllers.md states it).

    ``Kp0 = T / (K lambda)``, ``Ki0 = 1 / (K lambda)`` (so ``Ti = T``, the
    lag is cancelled), ``Kd0 = 0``.

    Parameters
    ----------
    plant : FOPDT
        The process model.
    lam : float or array_like
        Desired closed-loop time constant ``lambda`` in seconds, ``> 0``.

    Returns
    -------
    dict
        ``kp``, ``ki``, ``kd`` and ``lam``.

    Notes
    -----
    The paper's Table 1 gives ``Kp0 = 2.08, Ki0 = 0.55`` "via the Dahlin
    method"; for its plant ``Kp0 = 2.08`` needs ``lambda = T / (K Kp0) = 1.025``,
    and that ``lambda`` gives ``Ki0 = 0.856``, not 0.55: the table's pair is
    not exactly this rule.

    Examples
    --------
    >>> import papercd as pc
    >>> g = pc.tuning.dahlin(pc.FOPDT(1.14, 2.43, 8.0), lam=2.43 / (1.14 * 2.08))
    >>> round(g["kp"], 2), round(g["ki"], 2)
    (2.08, 0.86)
    """
    plant = _check_plant(plant)
    lam_a = as_param("lam", lam, lo=0.0, lo_open=True)
    k, t = plant.gain, plant.time_constant
    kp = t / (k * lam_a)
    return {"kp": _out(kp), "ki": _out(1.0 / (k * lam_a)), "kd": _out(np.zeros_like(kp)),
            "lam": _out(np.broadcast_to(lam_a, kp.shape).astype(float))}


def paper_rules(plant: FOPDT) -> dict[str, Any]:
    """The paper's section 3.3 starting values for (M-)PADRC, the plant taken as the model.

    Parameters
    ----------
    plant : FOPDT
        The process model (``b = K / T``, ``l_m = l``).

    Returns
    -------
    dict
        ``b0_range = (2 b, 5 b)`` and ``b0 = 2 b`` (its lower end, what
        Table 1 uses); ``wo_over_wc_range = (2, 5)`` and ``wo_over_wc = 2``
        (``wo = (2..5) wc``; ``wc`` itself is tuned by hand in the paper);
        ``pm = 2 l_m / T`` and ``tf = l_m`` (the paper's ``T_m``).

    Examples
    --------
    >>> import papercd as pc
    >>> r = pc.tuning.paper_rules(pc.FOPDT(1.14, 2.43, 8.0))
    >>> round(r["pm"], 2), r["tf"]
    (6.58, 8.0)
    """
    plant = _check_plant(plant)
    b = plant.gain / plant.time_constant
    l = plant.delay
    return {"b0": _out(2.0 * b), "b0_range": (_out(2.0 * b), _out(5.0 * b)), "wo_over_wc": 2.0,
            "wo_over_wc_range": (2.0, 5.0), "pm": _out(2.0 * l / plant.time_constant), "tf": _out(l.copy())}
