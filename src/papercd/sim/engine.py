"""The closed-loop engine: one code path for one loop, many CD zones or a Monte Carlo batch."""

from __future__ import annotations

from typing import Any

import numpy as np

from .._validation import check_multiple, check_scalar_positive
from ..control.base import Controller
from ..plant.disturbances import Signal, as_signal
from ..plant.fopdt import FOPDT
from .result import SimResult
from ._records import empty_record
from .memory import RunTooLargeError, check_memory, estimate_memory, steps_of

__all__ = ["simulate", "time_grid"]

#: Most steps a run (or a controller's sample period) may have: counters and ring indices are
#: int64, and step counts beyond 2**53 are no longer exact in the float arithmetic of the grid.
_MAX_STEPS = float(2**53)


def time_grid(t_end: float, dt: float, t_start: float = 0.0) -> np.ndarray:
    """Uniform grid ``t_start, t_start + dt, ..., t_end`` (``t_end - t_start`` a multiple of ``dt``).

    When ``t_start`` is itself a multiple of ``dt`` the grid is ``dt * k``: the
    same numbers as the grid of a run that started at 0.
    """
    dt = check_scalar_positive("dt", dt)
    span = float(t_end) - float(t_start)
    if not np.isfinite(span) or span <= 0:
        raise ValueError(f"t_end must be a finite time after t_start={t_start!r}, got {t_end!r}")
    n = int(round(span / dt))
    if abs(n * dt - span) > 1e-9 * max(1.0, span):
        raise ValueError(f"t_end - t_start = {span!r} must be an integer multiple of dt={dt!r}")
    k0 = round(float(t_start) / dt)
    if abs(k0 * dt - float(t_start)) <= 1e-9 * max(1.0, abs(float(t_start))):
        # t_start on the dt grid: the same floats as a run from 0 (dt * k), so a continued run
        # samples time-dependent signals (a speed profile, a callable setpoint) at exactly the
        # times the uninterrupted run does and joins it bit for bit
        return dt * np.arange(k0, k0 + n + 1)
    return t_start + dt * np.arange(n + 1)


def _sampled(sig: Any, t: np.ndarray, name: str, batch: int, allow_nonfinite: bool = False) -> np.ndarray | None:
    if sig is None:
        return None
    try:
        v = as_signal(sig).sample(t)
    except ValueError as exc:
        raise ValueError(f"{name}: {exc}") from exc
    if v.ndim == 2 and v.shape[1] not in (1, batch):
        raise ValueError(f"{name} has {v.shape[1]} columns but the run has {batch} loops")
    if not allow_nonfinite and not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite")
    return v


def _signal_batch(sig: Any) -> int:
    if isinstance(sig, Signal):
        for attr in ("size", "value"):
            v = getattr(sig, attr, None)
            if isinstance(v, np.ndarray) and v.size > 1:
                return v.size
        return getattr(sig, "batch_size", 1)
    arr = None if callable(sig) or sig is None else np.asarray(sig)
    return arr.shape[1] if arr is not None and arr.ndim == 2 else 1


def _check_setpoint_range(r: np.ndarray, controller: Controller) -> None:
    """A setpoint outside the controller's measurement range ``[y_min, y_max]`` can never be tracked: refuse it."""
    lo, hi = controller.y_min, controller.y_max
    r2 = r if r.ndim == 2 else r[:, None]
    bad = (r2 < lo) | (r2 > hi)
    if bad.any():
        k, j = np.argwhere(bad)[0]
        raise ValueError(f"setpoint {float(r2[k, j])!r} (step {int(k)}) is outside the controller's measurement range "
                         f"[y_min, y_max] = [{float(np.broadcast_to(lo, r2.shape[1:])[j])!r}, "
                         f"{float(np.broadcast_to(hi, r2.shape[1:])[j])!r}]")


#: entries of :attr:`SimResult.final_state`
_STATE_KEYS = ("plant", "controller", "u", "phase")


def _check_state(state: Any) -> None:
    """A ``state=`` argument must be a :attr:`SimResult.final_state`: a dict with its four entries."""
    if not isinstance(state, dict):
        raise TypeError(f"state must be the final_state dict of an earlier SimResult, got {type(state).__name__}")
    missing = [k for k in _STATE_KEYS if k not in state]
    if missing:
        raise ValueError(f"state has no entry {', '.join(repr(k) for k in missing)}: pass the final_state of an "
                         f"earlier SimResult (entries {', '.join(_STATE_KEYS)})")


def _records(out: Any, n: int, batch: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``(n, batch)`` records for y and u: fresh, or the caller's ``out`` pair after checking it."""
    if out is None:
        # large records reuse the pages of dropped results (papercd.sim._records says why)
        return empty_record((n, batch)), empty_record((n, batch))
    if not isinstance(out, (tuple, list)) or len(out) != 2:
        raise TypeError(f"out must be a pair of arrays (y, u), got {type(out).__name__}")
    for name, a in zip(("out[0] (y)", "out[1] (u)"), out):
        if not isinstance(a, np.ndarray):
            raise TypeError(f"{name} must be a numpy array, got {type(a).__name__}")
        if a.dtype != np.float64 or a.shape != (n, batch) or not a.flags.c_contiguous or not a.flags.writeable:
            raise ValueError(f"{name} must be a writeable C-contiguous float64 array of shape ({n}, {batch}), "
                             f"got {a.dtype} {a.shape}"
                             f"{'' if a.flags.c_contiguous else ', not C-contiguous'}"
                             f"{'' if a.flags.writeable else ', read-only'}")
    if np.shares_memory(out[0], out[1]):
        raise ValueError("out[0] (y) and out[1] (u) must not share memory")
    return out[0], out[1]


def simulate(
    plant: FOPDT,
    controller: Controller,
    t_end: float,
    dt: float,
    *,
    setpoint: Any = 1.0,
    disturbance: Any = None,
    output_disturbance: Any = None,
    speed: Any = None,
    noise: Any = None,
    t_start: float = 0.0,
    state: dict[str, Any] | None = None,
    u0: Any = 0.0,
    backend: str = "auto",
    out: tuple[np.ndarray, np.ndarray] | None = None,
    observer: bool = False,
) -> SimResult:
    """Simulate a closed loop of a FOPDT process and a discrete controller.

    At each step ``k`` the measurement ``y[k] = x[k] + output_disturbance[k] +
    noise[k]`` is read; every ``ts / dt`` steps the controller computes a new
    command, held in between (zero-order hold). The process then advances
    with ``u + disturbance`` applied *before* the dead time (the paper's
    eq. (9), ``b w(t - l)``).

    Parameters
    ----------
    plant : FOPDT
        The process (a batch of plants gives a batch of loops).
    controller : Controller
        Any papercd controller; its sample time ``ts`` must be a whole
        multiple of ``dt``.
    t_end, dt : float
        End time and simulation step, seconds.
    setpoint, disturbance, output_disturbance, noise : number, array, callable or Signal
        Setpoint (default: unit step at ``t = 0``), input load disturbance,
        output disturbance, measurement noise (NaN or inf samples in the noise
        model sensor dropouts). Arrays are per step, shape
        ``(N,)`` or ``(N, B)``.
    speed : None, number, array, callable or Signal
        Relative machine speed (1.0 nominal). A constant scales the dead
        time by ``1/speed``; a time-varying speed makes the dead time follow
        the material (transport delay). Controllers with
        ``uses_speed = True`` receive the measured speed every sample.
    t_start : float
        Start time (for continuing a run).
    state : dict, optional
        :attr:`SimResult.final_state` of an earlier run: continue it exactly.
    u0 : float or array_like
        Steady input before the start: the process starts at ``K u0``.
    backend : {"auto", "numpy", "numba"}
        ``"auto"`` (default) runs the loop compiled (:mod:`papercd.sim.fast`)
        when numba is installed and the loop is supported, else on numpy;
        ``"numba"`` requires the compiled path (ImportError without numba,
        ValueError for an unsupported loop). Both give the same result.
    out : (numpy.ndarray, numpy.ndarray), optional
        Arrays to write the ``y`` and ``u`` records into: float64,
        C-contiguous, writeable, shape ``(N, B)`` (``N`` steps including both
        ends, ``B`` loops), not sharing memory. The result's ``y`` and ``u``
        are these arrays. For repeated batches of the same size (Monte
        Carlo, sweeps, tuning) reusing them saves the first touch of fresh
        memory: 10-40 % of a compiled run's time at batch 1000, depending on
        the machine (``benchmarks/bench_fast.py``, ``docs/performance-diary.md``).
        Without ``out``, records of 4 MiB and more reuse the pages of
        earlier results once those (and every view of them) are dropped,
        within a budget set by :func:`papercd.sim.set_record_cache`.
    observer : bool
        Record the controller's observer at every step (the ADRC family:
        its ESO estimates, the ESO's measurement and input;
        :mod:`papercd.sim.observer`) into :attr:`SimResult.observer`, read
        through ``res.eso``, ``res.disturbance_estimate`` and
        ``res.total_disturbance``, drawn by ``res.plot(observer=True)``. Off by
        default: it costs ``8 (n + 3)`` bytes per loop-step and the time to
        write them.

    Returns
    -------
    SimResult
        Time series ``t, r, y, u`` (one column per loop for a batch), with
        ``.metrics()``, ``.to_pandas()``, ``.to_parquet()`` and ``.plot()``.

    Examples
    --------
    >>> import papercd as pc
    >>> plant = pc.FOPDT(1.14, 2.43, 8.0)
    >>> res = pc.simulate(plant, pc.PI(0.133, 0.0547, ts=0.1), t_end=160, dt=0.01,
    ...                   disturbance=pc.Step(80, -0.5))
    >>> abs(res.y[7990] - 1.0) < 0.01
    True
    """
    if backend not in ("auto", "numpy", "numba"):
        raise ValueError(f"backend must be 'auto', 'numpy' or 'numba', got {backend!r}")
    if not isinstance(plant, FOPDT):
        raise TypeError(f"plant must be a papercd FOPDT, got {type(plant).__name__}")
    if not isinstance(controller, Controller):
        raise TypeError(f"controller must be a papercd Controller, got {type(controller).__name__}")
    if not isinstance(observer, (bool, np.bool_)):
        raise TypeError(f"observer must be True or False, got {observer!r}")
    n_obs = len(controller.observer_names) + 2 if observer else 0
    if observer and n_obs == 2:
        raise ValueError(f"observer=True: {type(controller).__name__} has no observer to record (the ADRC "
                         "family has one)")
    # Sizes first, memory next, allocation last: a run too large for the machine fails here
    # with one line naming what makes it large (papercd.sim.memory), not in the OOM killer.
    dt = check_scalar_positive("dt", dt)
    span = float(t_end) - float(t_start)
    if not np.isfinite(span) or span <= 0:
        raise ValueError(f"t_end must be a finite time after t_start={t_start!r}, got {t_end!r}")
    n = steps_of(t_end, dt, t_start)
    if n > _MAX_STEPS:
        raise RunTooLargeError(f"simulate(): (t_end - t_start) / dt = {n - 1:.3g} steps is beyond what a run can "
                               f"count (at most {_MAX_STEPS:.3g})", ("t_end", "dt"))
    m = check_multiple("controller ts", controller.ts, "dt", dt)
    if m > _MAX_STEPS:
        raise RunTooLargeError(f"simulate(): controller ts / dt = {float(controller.ts) / dt:.3g} steps is beyond "
                               f"what a run can count (at most {_MAX_STEPS:.3g}); controller.ts must be at most "
                               f"{_MAX_STEPS * dt:.3g} s for dt = {dt!r} s", ("controller.ts", "dt"))
    n = int(n)
    batch_candidates = [plant.batch_size, controller.batch_size] + [
        _signal_batch(s) for s in (setpoint, disturbance, output_disturbance, noise, speed)]
    batch = max(batch_candidates)
    bad = [c for c in batch_candidates if c not in (1, batch)]
    if bad:
        raise ValueError(f"batch sizes do not match: plant {plant.batch_size}, controller "
                         f"{controller.batch_size}, signals {batch_candidates[2:]}")
    signals = {"setpoint": setpoint, "disturbance": disturbance, "output_disturbance": output_disturbance,
               "noise": noise}
    check_memory(estimate_memory(plant, controller, n, batch, dt=dt, signals=signals, speed=speed,
                                 records=out is None, compiled=backend != "numpy", observer=n_obs))
    t = time_grid(t_end, dt, t_start)

    r = _sampled(setpoint, t, "setpoint", batch)
    if r is not None:
        _check_setpoint_range(r, controller)
    d_in = _sampled(disturbance, t, "disturbance", batch)
    d_out = _sampled(output_disturbance, t, "output_disturbance", batch)
    # Non-finite noise samples model sensor dropouts: the controller must ride through them.
    nz = _sampled(noise, t, "noise", batch, allow_nonfinite=True)
    v = _sampled(speed, t, "speed", batch)
    speed_arg: Any = None
    if v is not None:
        if np.any(v <= 0):
            raise ValueError("speed must be > 0 (relative to nominal) at every step")
        speed_arg = float(v.flat[0]) if np.all(v == v.flat[0]) else v
        if not isinstance(speed_arg, float):
            # the lowest speed of a function or Signal (it sizes the delay line) is known only now
            check_memory(estimate_memory(plant, controller, n, batch, dt=dt, signals=signals, speed=v,
                                         records=out is None, compiled=backend != "numpy", observer=n_obs))

    if state is not None:
        _check_state(state)
    sim = plant.discretize(dt, batch_size=batch, speed=speed_arg, n_steps=n, u0=u0)
    if state is None:
        controller.reset(batch_size=batch)
    else:
        sim.load_state(state["plant"])
        controller.load_state(state["controller"])

    def col(a: np.ndarray | None, k: int):
        if a is None:
            return 0.0
        return a[k]

    y_rec, u_rec = _records(out, n, batch)
    # observer rows (n_obs per loop) held between samples, NaN before the run's first sample
    obs_rec = np.empty((n, batch, n_obs)) if n_obs else None
    if state is None:
        u = np.broadcast_to(np.asarray(u0, dtype=float), (batch,)).astype(float)
        phase0 = 0
    else:
        u = np.asarray(state["u"], dtype=float).copy()
        phase0 = int(state["phase"])
    speed_ctrl = controller.uses_speed
    final_state: dict[str, Any] = {}
    k_first = 0
    # --- compiled path (papercd.sim.fast, issue #7): steps 0..n-2 in a numba kernel, which
    # leaves sim and controller as the loop below would; the loop then does the last sample.
    if backend != "numpy":
        from . import fast

        if backend == "numba":
            fast.require_numba()
        why = fast.unsupported_reason(sim, controller, observer=bool(n_obs))
        if why is not None and backend == "numba":
            raise ValueError(f"backend='numba' cannot run this loop: {why}")
        if why is None:
            kw_obs = {"obs_rec": obs_rec} if n_obs else {}
            u_fast = fast.run_prefix(sim, controller, r=r, d_in=d_in, d_out=d_out, noise=nz, u=u, phase0=phase0,
                                     m=m, n_run=n - 1, y_rec=y_rec, u_rec=u_rec, speed=v, **kw_obs)
            if u_fast is not None:  # None: a loop faulted in a kernel that leaves recovery to numpy
                u, k_first = u_fast, n - 1
    # --- end of compiled path
    if obs_rec is not None:
        held = obs_rec[k_first - 1].copy() if k_first > 0 else np.full((batch, n_obs), np.nan)
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(k_first, n):
            if k == n - 1:
                # Snapshot before the last sample: a run continued from t_end re-does
                # exactly this sample, so the two halves join without a seam.
                final_state = {"plant": sim.state(), "controller": controller.state(arrays=True), "u": u.copy(),
                               "phase": (k + phase0) % m}
            y = sim.output()
            if d_out is not None:
                y = y + d_out[k]
            if nz is not None:
                y = y + nz[k]
            if (k + phase0) % m == 0:
                if speed_ctrl:
                    controller.set_speed(1.0 if v is None else v[k])
                u = controller.step_array(col(r, k), y)
                if obs_rec is not None:
                    held = controller.observer_record().T
            y_rec[k] = y
            u_rec[k] = u
            if obs_rec is not None:
                obs_rec[k] = held
            if k < n - 1:
                ui = u + d_in[k] if d_in is not None else u
                sim.advance(ui, None if v is None else v[k])

    def full(a: np.ndarray | None, default: float = 0.0) -> np.ndarray:
        # Shared signals stay (N,) in memory: a read-only broadcast view, not a (N, B) copy.
        if a is None:
            return np.broadcast_to(np.full((n, 1), default), (n, batch))
        return np.broadcast_to(a if a.ndim == 2 else a[:, None], (n, batch))

    obs = None
    if obs_rec is not None:
        from .observer import ObserverRecord

        samples = np.flatnonzero((np.arange(n) + phase0) % m == 0)
        obs = ObserverRecord(obs_rec, tuple(controller.observer_names),
                             np.broadcast_to(np.asarray(controller.b0, dtype=float), (batch,)).copy(), samples,
                             float(controller.ts))
    return SimResult(
        t=t, r=full(r), y=y_rec, u=u_rec, disturbance=full(d_in), speed=full(v, 1.0),
        nan_count=controller.nan_count.copy(), recovery_count=controller.recovery_count.copy(), dt=dt,
        ts=controller.ts,
        squeeze=batch == 1, final_state=final_state,
        meta={"plant": repr(plant), "controller": repr(controller)}, observer=obs,
    )
