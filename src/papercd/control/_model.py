"""The internal process model of every model-based controller, with the process's exact fractional delay.

A Smith predictor (PADRC, M-PADRC, PNLADRC, FilteredSmithPI, FuzzyPIDSmith)
runs the model ``K_m / (T_m s + 1) e^{-l_m s}`` twice, driven by the applied
command: ``y_p' = G_m u`` (delay free) and ``y_m1 = e^{-l_m s} G_m u``. Both are
:class:`~papercd.plant.fopdt.DiscreteFOPDT` simulators, the process's own
code: an identified dead time ``l_m = (n + f) ts`` (never a whole number of
samples) is represented *exactly* for the piecewise-constant command, as the
modified z-transform of the lag,

    x[k+1] = phi x[k] + c_new u[k-n] + c_old u[k-n-1]

(:func:`~papercd.plant.fopdt.lag_coefficients`; the scalar step
:func:`~papercd.plant.fopdt.lag_step_frac` is what the numpy classes call on
``(B,)`` arrays and what the compiled kernels inline). A whole-sample delay is
the case ``c_old = 0``, run by :func:`~papercd.plant.fopdt.lag_step` as before.

:class:`PredictorModel` is that pair; :class:`PredictorHooks` are the
ADRC-family hooks (PADRC, PNLADRC) built on it; the ``*_block`` /
``*_port`` functions give the linear forms' model parts, continuous with the
exact ``e^{-l_m s}`` and discrete with the fraction carried by an extra state,
so the discrete delay port is the whole part ``n``
(:meth:`~papercd.control.base.LinearForm.discrete_steps`).
:func:`delayed_input` is the delayed-input ADRC's exact fractional delay of
the ESO's input (the ESO integrates its input, so the two-piece input's
integral is the weighted sum of the two samples).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._jit import inline, py_func
from .._memory import check_allocation
from ..plant.fopdt import FOPDT, delay_split, lag_coefficients

__all__ = ["PredictorModel", "PredictorHooks", "check_model", "check_model_delay", "check_model_lines",
           "delayed_input", "model_lag_block", "fractional_model_block", "fractional_model_port",
           "smith_feedback"]


@inline
def smith_feedback(y, ypm, ym1):
    """The Smith predictor's signal ``y_p' + (y - y_m1)``, in this order: a bit-exact model gives ``y_p'``."""
    return ypm + (y - ym1)


@inline
def delayed_input(new, old, w_new, w_old):
    """``u`` delayed by ``(n + f) ts`` as an integrator sees it over a step: ``(1 - f) u[k-n] + f u[k-n-1]``."""
    return w_new * new + w_old * old


_smith_fb = py_func(smith_feedback)


def check_model(model: Any) -> FOPDT:
    """``model`` if it is a :class:`~papercd.plant.fopdt.FOPDT`, else a ``TypeError``.

    Parameters
    ----------
    model : Any
        The controller's ``model`` argument.
    """
    if not isinstance(model, FOPDT):
        raise TypeError(f"model must be a papercd FOPDT (K_m, T_m, l_m), got {type(model).__name__}")
    return model


def check_model_delay(name: str, delay: Any, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Validate a model delay (seconds, any real ``>= 0``: fractional delays are exact) and split it at ``ts``.

    Parameters
    ----------
    name : str
        The parameter's name in messages (``"model.delay"``, ``"delay"``).
    delay : float or array_like
        The delay(s) in seconds.
    ts : float
        The controller's sample time.

    Raises
    ------
    ValueError
        Naming ``name``: a delay that is not finite, negative, or more than
        ``2**53`` samples of ``ts`` (beyond any delay line).

    Returns
    -------
    n, f : numpy.ndarray
        Whole samples and the fraction, :func:`~papercd.plant.fopdt.delay_split`.
    """
    d = np.asarray(delay, dtype=float)
    bad = ~np.isfinite(d) | (d < 0)
    if np.any(bad):
        i = int(np.argmax(bad))
        raise ValueError(f"{name}={float(np.ravel(d)[i])!r} must be a finite delay in [0, inf) seconds "
                         f"(any real value: a fractional number of samples of ts={ts!r} is exact)")
    ratio = d / ts
    if np.any(ratio > 2.0**53):
        i = int(np.argmax(ratio))
        raise ValueError(f"{name}={float(np.ravel(d)[i])!r} is {float(np.ravel(ratio)[i]):.3g} samples of "
                         f"ts={ts!r}: more than 2**53, beyond any delay line")
    return delay_split(d, ts)


def _loops(b: int) -> str:
    return "1 loop" if b == 1 else f"{b} loops"


def check_model_lines(where: str, model: FOPDT, ts: float, batch: int, min_speed: float | None = None) -> None:
    """Refuse, before it is allocated, an internal model whose delay line would not fit in memory.

    The delay line of ``model`` sampled at ``ts`` holds ``floor(delay / ts) + 2``
    rows of ``batch`` floats; a speed-scheduled one (:class:`~papercd.plant.fopdt.TransportDelay`,
    sized for the slowest speed ``min_speed``) three arrays of
    ``ceil(delay / (min_speed ts)) + 4`` rows. The limit is papercd's memory
    limit (:func:`papercd.sim.set_memory_limit`).

    Parameters
    ----------
    where : str
        The caller, for the message (``"PADRC()"``).
    model : FOPDT
        The internal model.
    ts : float
        Sample time.
    batch : int
        Loops.
    min_speed : float, optional
        The slowest relative speed of a transport-following line.

    Raises
    ------
    papercd.sim.RunTooLargeError
        A ``ValueError`` naming the parameters that size the line and the estimate.
    """
    steps = float(np.max(model.delay)) / ts  # a float: an absurd delay may exceed any integer type
    if min_speed is None:
        rows = np.floor(steps + 1e-9) + 2.0
        check_allocation(where, rows * batch * 8.0,
                         f"(model.delay / ts + 2) = {rows:.4g} samples x {_loops(batch)} x 8 B",
                         ("model.delay", "ts"))
    else:
        rows = np.ceil(steps / min_speed) + 4.0
        check_allocation(where, 3.0 * rows * batch * 8.0,
                         f"3 arrays of (model.delay / (min_speed ts) + 4) = {rows:.4g} samples x {_loops(batch)} "
                         "x 8 B", ("model.delay", "min_speed", "ts"))


def _pick(model: FOPDT, index: int) -> tuple[float, float, float]:
    m = model[index] if model.batch_size > 1 else model
    return float(m.gain[0]), float(m.time_constant[0]), float(m.delay[0])


class PredictorModel:
    """The internal model of a Smith predictor: ``free = G_m u`` and ``delayed = e^{-l_m s} G_m u``.

    Two exact simulators from :meth:`FOPDT.discretize`, ``FOPDT(K_m, T_m, 0)``
    and ``FOPDT(K_m, T_m, l_m)``, sampled at the controller's ``ts`` and
    advanced with the applied command; ``l_m`` is any delay ``>= 0`` (a
    fractional number of samples is simulated exactly, as the process is).

    Parameters
    ----------
    model : FOPDT
        The process model (may be a batch).
    ts : float
        Controller sample time.
    owner : str
        The controller's class name, for error messages.
    """

    #: keys of the two simulators' states in a controller's state dict
    state_keys = ("_sim_p", "_sim_m")

    def __init__(self, model: FOPDT, ts: float, owner: str = "PredictorModel") -> None:
        from .._validation import check_scalar_positive

        self.owner = owner
        self.model = check_model(model)
        self.ts = check_scalar_positive("ts", ts)
        self.delay_steps, self.delay_frac = check_model_delay("model.delay", model.delay, self.ts)
        self.batch_size = model.batch_size
        self.free: Any = None
        self.delayed: Any = None

    def reset(self, batch_size: int, u0: np.ndarray, *, delayed: bool = True,
              min_speed: float | None = None) -> tuple[Any, Any]:
        """Both simulators at the steady state of input ``u0``; returns ``(free, delayed)``.

        ``delayed=False``: no delayed model (``None``). ``min_speed``: the
        delayed model follows transport (a position-indexed delay line sized
        for that relative speed, :class:`~papercd.plant.fopdt.TransportDelay`).
        """
        m = self.model
        self.free = FOPDT(m.gain, m.time_constant, 0.0).discretize(self.ts, batch_size=batch_size, u0=u0)
        if not delayed:
            self.delayed = None
        else:
            check_model_lines(f"{self.owner}()", m, self.ts, batch_size, min_speed)
            speed = None if min_speed is None else np.array([1.0, min_speed])
            self.delayed = m.discretize(self.ts, batch_size=batch_size, u0=u0, speed=speed)
        return self.free, self.delayed

    def outputs(self) -> tuple[np.ndarray, np.ndarray]:
        """``(G_m u, e^{-l_m s} G_m u)`` at the current sample."""
        return self.free.x, self.delayed.x

    def advance(self, u: np.ndarray, speed: Any = None) -> None:
        """Apply the command held over the coming sample (``speed``: a transport-following delayed model's)."""
        self.free.advance(u)
        if self.delayed is not None:
            if speed is None:
                self.delayed.advance(u)
            else:
                self.delayed.advance(u, speed=speed)

    def reinit(self, bad: np.ndarray, u: np.ndarray) -> None:
        """Both simulators of the loops ``bad`` at the steady state of ``u`` (a controller's fault recovery)."""
        self.free.reinit(bad, u)
        if self.delayed is not None:
            self.delayed.reinit(bad, u)

    def sims(self) -> dict[str, Any]:
        """The simulators under :attr:`state_keys` (``Controller._sim_entries``)."""
        return {"_sim_p": self.free, "_sim_m": self.delayed}

    def parameters(self, index: int) -> tuple[float, float, float]:
        """``(K_m, T_m, l_m)`` of batch element ``index`` (the delay in seconds)."""
        return _pick(self.model, index)

    def port_delay(self, index: int) -> float:
        """The delay of a linear form's model port: ``n ts`` for a whole-sample delay (as it always was), else ``l_m``."""
        n, f = self.delay_steps, self.delay_frac
        i = index if n.size > 1 else 0
        return float(n[i]) * self.ts if float(f[i]) == 0.0 else self.parameters(index)[2]


def model_lag_block(model: FOPDT, index: int, ts: float, discrete: bool, out: str, inp: str = "u"):
    """The delay-free model ``G_m``: input ``inp``, output ``out`` (the simulator's ``x``, no feedthrough).

    Parameters
    ----------
    model : FOPDT
        The internal model (element ``index`` of a batch).
    index : int
        Which loop.
    ts : float
        Sample time.
    discrete : bool
        The ZOH form at ``ts`` (else continuous).
    out, inp : str
        Signal names of the python-control block.
    """
    import control as ct

    k, t, _ = _pick(model, index)
    if discrete:
        phi = np.exp(-ts / t)  # the same ZOH coefficients as DiscreteFOPDT
        return ct.ss([[phi]], [[k * (1 - phi)]], [[1.0]], [[0.0]], ts, inputs=[inp], outputs=[out], name="model")
    return ct.ss([[-1 / t]], [[k / t]], [[1.0]], [[0.0]], inputs=[inp], outputs=[out], name="model")


def fractional_model_block(gain: float, time_constant: float, delay: float, ts: float, out: str, inp: str = "u"):
    """The discrete model lag behind the *fraction* of its delay, or ``None`` for a whole-sample delay.

    States ``[x, u_prev]``: ``x[k+1] = phi x + c_new u[k] + c_old u[k-1]`` (the
    modified z-transform of ``K / (T s + 1) e^{-f ts s}``); delaying its output
    by the whole part ``n`` gives the delayed model ``y_m1`` exactly, which is
    what a discrete delay port of ``n`` samples does
    (:meth:`~papercd.control.base.LinearForm.discrete_steps`).

    Parameters
    ----------
    gain, time_constant, delay : float
        ``K_m``, ``T_m``, ``l_m``.
    ts : float
        Sample time.
    out, inp : str
        Signal names of the python-control block.
    """
    import control as ct

    _, f = delay_split(delay, ts)
    if float(f) == 0.0:
        return None
    phi, c_old, c_new = (float(v) for v in lag_coefficients(gain, time_constant, ts, f))
    return ct.ss([[phi, c_old], [0.0, 0.0]], [[c_new], [1.0]], [[1.0, 0.0]], [[0.0]], ts, inputs=[inp],
                 outputs=[out], name="model_frac")


def fractional_model_port(sys: Any, gain: float, time_constant: float, delay: float, port: int = 1):
    """A discrete ``[u; z] = P [r; y; w]`` whose output ``port`` (the model lag ``G_m u``) becomes the lag behind
    the fraction of the delay (:func:`fractional_model_block`, driven by output 0, ``u``); unchanged for a
    whole-sample delay.

    For the hand-written linear forms (FilteredSmithPI, FuzzyPIDSmith): two
    states are appended, ``x_f`` and ``u_prev``, and ``z`` reads ``x_f``.

    Parameters
    ----------
    sys : control.StateSpace
        The discrete ``P``, output 0 the command ``u``.
    gain, time_constant, delay : float
        ``K_m``, ``T_m``, ``l_m``.
    port : int
        The output that is the model lag.
    """
    import control as ct

    ts = float(sys.dt)
    _, f = delay_split(delay, ts)
    if float(f) == 0.0:
        return sys
    phi, c_old, c_new = (float(v) for v in lag_coefficients(gain, time_constant, ts, f))
    a, b, c, d = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    nx = a.shape[0]
    cu, du = c[0], d[0]
    a2 = np.zeros((nx + 2, nx + 2))
    a2[:nx, :nx] = a
    a2[nx, :nx], a2[nx, nx], a2[nx, nx + 1] = c_new * cu, phi, c_old
    a2[nx + 1, :nx] = cu
    b2 = np.vstack([b, c_new * du, du])
    c2 = np.hstack([c, np.zeros((c.shape[0], 2))])
    c2[port] = 0.0
    c2[port, nx] = 1.0
    d2 = d.copy()
    d2[port] = 0.0
    return ct.ss(a2, b2, c2, d2, ts)


class PredictorHooks:
    """The Smith-predictor hooks of an ESO controller (PADRC, PNLADRC): ``y_fb = y_p' + (y - y_m1)``.

    Put it before the ESO core in the class list; ``__init__`` calls
    :meth:`_init_model` after the core's own initialisation. The simulators
    are ``self._sim_p`` and ``self._sim_m`` (state entries, compiled kernels).
    """

    model_args = ("model",)
    _sim_names = ("_sim_p", "_sim_m")

    def _init_model(self, model: FOPDT) -> None:
        self.model = check_model(model)
        self._line = PredictorModel(self.model, self.ts, type(self).__name__)  # type: ignore[attr-defined]

    def _batch_arrays(self) -> dict[str, Any]:
        m = self.model
        return {**super()._batch_arrays(), "model.gain": m.gain,  # type: ignore[misc]
                "model.time_constant": m.time_constant, "model.delay": m.delay}

    def _reset_models(self, batch_size: int) -> None:
        if self._line.model is not self.model:  # the model was replaced: the line follows it
            self._init_model(self.model)
        self._sim_p, self._sim_m = self._line.reset(batch_size, self._u_last)  # type: ignore[attr-defined]

    def _feedback(self, y: np.ndarray, update: bool) -> np.ndarray:
        # Outputs are read before the step (they do not depend on u(k)); no state changes here.
        return _smith_fb(y, self._sim_p.output(), self._sim_m.output())

    def _fault_models(self) -> list[np.ndarray]:
        return [self._sim_p.x, self._sim_m.x]

    def _reinit_models(self, bad: np.ndarray, y: np.ndarray, u: np.ndarray) -> None:
        self._line.reinit(bad, u)

    def _advance_models(self, u: np.ndarray) -> np.ndarray:
        self._line.advance(u)
        return u

    def _linear_blocks(self, index: int, discrete: bool) -> tuple[list, list[str], list[float]]:
        import control as ct

        ts = self.ts  # type: ignore[attr-defined]
        dt = ts if discrete else 0
        k, t, l = self._line.parameters(index)
        # z1 = y_p' (model output), w1 = y_m1 = y_p'(t - l_m); discrete: z1 the lag behind the fraction of l_m
        frac = fractional_model_block(k, t, l, ts, "ym1f") if discrete else None
        blocks = [model_lag_block(self.model, index, ts, discrete, "ypm"),
                  ct.summing_junction(["ypm", "y", "-w1"], "yfb", dt=dt, name="fb"),
                  ct.summing_junction(["u"], "ueso", dt=dt, name="ue")]
        if frac is None:
            return blocks, ["ypm"], [l]
        return blocks + [frac], ["ym1f"], [l]
