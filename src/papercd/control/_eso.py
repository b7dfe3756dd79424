"""The extended state observer (ESO) and state error feedback of the ADRC family, written once.

The second-order linear ADRC (:mod:`papercd.control.ladrc2`) and Han's nonlinear
ADRC (:mod:`papercd.control.nladrc`) share the arithmetic here, for an ESO of
order ``n = 1`` (two states: output and total disturbance) or ``n = 2`` (three
states: output, its rate, total disturbance), in each of three discretisations
(docs/controllers.md, "ESO discretisations"):

* ``"current"`` (default): the zero-order-hold (ZOH) model of the extended
  plant with a *current* observer, corrected with ``y(k)`` before ``u(k)`` is
  computed; the control law uses the corrected estimate ``z(k)``;
* ``"predictive"``: the same observer, but the control law uses the
  prediction ``xp(k)`` made at ``k - 1`` (the estimate *before* ``y(k)``): one
  sample less of information, one sample more of delay in the loop;
* ``"euler"``: the continuous ESO integrated by forward Euler, the form many
  papers simulate; the law uses ``xp(k)`` as well.

The functions below are the *scalar step functions*: each is plain arithmetic
that works element by element on numpy arrays (the controller classes call it
on ``(B,)`` batches) and on scalars (the compiled kernels inline it), with the
same IEEE operations in the same order either way. Two operations need care to
give the same bits on both paths, and have their own function here:

* a select, :func:`select` (``np.where`` on arrays, a branch in a kernel);
* a power, :func:`power`: numpy's ``np.power`` on arrays uses SIMD code that
  differs from the C library's ``pow`` in the last bit for about 5 % of
  arguments (measured on AVX-512), while a compiled kernel calls ``pow``; the
  array path therefore calls ``pow`` too (through a numba ufunc, or through
  :func:`math.pow` without numba).

Nonlinear corrections use the *normalised* ``fal`` (:func:`nfal`),
``nfal(e, alpha, delta) = delta^(1 - alpha) fal(e, alpha, delta)``, which is
``e`` itself for ``|e| <= delta`` and ``delta^(1 - alpha) |e|^alpha sign(e)``
beyond: Han's ``beta_i fal(e, alpha_i, delta)`` is ``g_i nfal(e, alpha_i, delta)``
with ``g_i = beta_i delta^(alpha_i - 1)`` the gain in the linear zone, so the
bandwidth gains of the linear ESO are exactly the linear-zone gains, and
``alpha = 1`` *is* the linear ESO, to the bit.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .._jit import HAVE_NUMBA, njit

__all__ = ["DISCRETIZATIONS", "shared", "select", "power", "sign", "nfal", "fal", "fhan", "td_step", "eso_gains",
           "check_discretization"]

#: The ESO discretisations (module docstring; docs/controllers.md, "ESO discretisations").
DISCRETIZATIONS = ("current", "predictive", "euler")
#: Integer codes of :data:`DISCRETIZATIONS` for the compiled kernels.
CURRENT, PREDICTIVE, EULER = 0, 1, 2


def check_discretization(value: Any) -> int:
    """The code of a discretisation name, or a ``ValueError`` naming ``discretization`` and the choices."""
    if not isinstance(value, str) or value not in DISCRETIZATIONS:
        raise ValueError(f"discretization must be one of {', '.join(repr(d) for d in DISCRETIZATIONS)}, "
                         f"got {value!r}")
    return DISCRETIZATIONS.index(value)


# --------------------------------------------------------------------------- sharing
def shared(f):
    """Make ``f`` a scalar step function: called as itself on arrays, inlined as compiled code in a kernel.

    Inside a numba kernel a call of ``f`` compiles ``f`` for the scalar
    arguments and inlines it (``numba.extending.overload``); calls of other
    shared functions inside ``f`` resolve the same way, so on the array path
    they run as Python on arrays and in a kernel as inlined scalar code.
    Without numba, ``f`` is returned unchanged.
    """
    if HAVE_NUMBA:
        import inspect

        from numba.extending import overload

        def typing(*args):  # pragma: no cover - numba's typing
            return f

        typing.__signature__ = inspect.signature(f)
        overload(f, inline="always")(typing)
    return f


# --------------------------------------------------------------------------- select and power
def select(c, a, b):
    """``a`` where ``c`` else ``b`` (``np.where`` on arrays; a branch in a compiled kernel)."""
    return np.where(c, a, b)


def _safe_pow(x: float, a: float) -> float:
    # math.pow is the C library's pow, but raises where C returns inf/nan (overflow, domain)
    try:
        return math.pow(x, a)
    except OverflowError:
        return math.inf
    except ValueError:
        return math.nan


if HAVE_NUMBA:
    from numba.extending import overload

    # not inline="always": numba's IR inlining of the conditional expression warns
    # (NumbaIRAssumptionWarning, 'not in scope') at every use; LLVM inlines it anyway
    @overload(select)
    def _select_scalar(c, a, b):  # pragma: no cover - compiled
        def impl(c, a, b):
            return a if c else b

        return impl

    @njit
    def _pow_loop(x, a, out):  # pragma: no cover - compiled
        for i in range(x.size):
            out[i] = x[i] ** a[i]

    def power(x, a):
        """``x ** a`` with the C library's ``pow`` on every element (the bits a compiled kernel gets)."""
        x, a = np.asarray(x, dtype=float), np.asarray(a, dtype=float)
        shape = np.broadcast_shapes(x.shape, a.shape)
        # C-contiguous, writeable copies at the common shape (a broadcast view is neither)
        xb, ab = (np.array(np.broadcast_to(v, shape), dtype=float, order="C") for v in (x, a))
        out = np.empty(shape)
        _pow_loop(xb.reshape(-1), ab.reshape(-1), out.reshape(-1))
        return out

    @overload(power, inline="always")
    def _power_scalar(x, a):  # pragma: no cover - compiled
        def impl(x, a):
            return x ** a

        return impl
else:  # pragma: no cover - exercised only without numba
    _pow_py = np.frompyfunc(_safe_pow, 2, 1)

    def power(x, a):
        """``x ** a`` with the C library's ``pow`` on every element (the bits a compiled kernel gets)."""
        out = _pow_py(x, a)
        return out.astype(float) if isinstance(out, np.ndarray) else float(out)


@shared
def sign(x):
    """``1``, ``-1`` or ``0`` (also for NaN), as selects."""
    return select(x > 0.0, 1.0, select(x < 0.0, -1.0, 0.0))


# --------------------------------------------------------------------------- Han's functions
@shared
def nfal(e, am1, inv_delta):
    """Normalised ``fal``: ``e (max(|e|, delta) / delta)^(alpha - 1)``, given ``am1 = alpha - 1`` and ``1 / delta``.

    Equal to ``e`` for ``|e| <= delta`` (exactly: ``pow(1, a) = 1``), and to
    ``delta^(1 - alpha) |e|^alpha sign(e)`` beyond (module docstring).
    """
    m = np.abs(e) * inv_delta
    return e * power(select(m > 1.0, m, 1.0), am1)


def fal(e: Any, alpha: float, delta: float) -> Any:
    """Han's ``fal(e, alpha, delta)``: ``e / delta^(1 - alpha)`` for ``|e| <= delta``, else ``|e|^alpha sign(e)``.

    Parameters
    ----------
    e : float or array_like
        Error.
    alpha : float
        Exponent, ``> 0`` (``1``: linear, ``fal(e) = e``).
    delta : float
        Half width of the linear zone, ``> 0``.

    Returns
    -------
    float or numpy.ndarray
        ``delta^(alpha - 1) nfal(e, alpha, delta)`` (see :func:`nfal`), the same function.

    Examples
    --------
    >>> from papercd.control._eso import fal
    >>> float(fal(4.0, 0.5, 0.1)), float(fal(0.05, 0.5, 0.1))
    (2.0, 0.15811388300841897)
    """
    e = np.asarray(e, dtype=float)
    return nfal(e, alpha - 1.0, 1.0 / delta) * delta ** (alpha - 1.0)


@shared
def fhan(x1, x2, r, d, h):
    """Han's time-optimal synthesis function ``fhan(x1, x2, r, h)`` given ``d = r h^2`` (Han 2009, eq. (14)).

    The discrete-time optimal control that brings the double integrator
    ``x1(k+1) = x1 + h x2, x2(k+1) = x2 + h u``, ``|u| <= r``, to the origin in
    the fewest steps. Written with selects (continuous across the zone
    boundaries, where Han's ``fsg`` weights give the same value).
    """
    a0 = h * x2
    y = x1 + a0
    ay = np.abs(y)
    a1 = np.sqrt(d * (d + 8.0 * ay))
    a2 = a0 + sign(y) * (a1 - d) * 0.5
    a = select(ay <= d, a0 + y, a2)
    return select(np.abs(a) <= d, -r * a / d, -r * sign(a))


@shared
def td_step(v1, v2, ref, r0, d0, h0, ts):
    """One step of Han's tracking differentiator towards ``ref``: ``(v1(k+1), v2(k+1))``.

    ``v1`` tracks the reference with ``|dv2/dt| <= r0`` (speed factor) and ``v2``
    is its rate; ``h0 >= ts`` is the filter factor, ``d0 = r0 h0^2``.
    """
    fh = fhan(v1 - ref, v2, r0, d0, h0)
    return v1 + ts * v2, v2 + ts * fh


# --------------------------------------------------------------------------- the ESO, order 1
@shared
def eso1_correct(xp1, xp2, l1, l2, e1, e2):
    """Correction of the two-state ESO: ``z = xp + l e`` (``e_i`` the, possibly nonlinear, innovations)."""
    return xp1 + l1 * e1, xp2 + l2 * e2


@shared
def eso1_zoh(z1, z2, ue, ts, b0ts):
    """ZOH prediction of the two-state ESO: ``xp(k+1) = Ad z(k) + Bd u_eso(k)``."""
    return z1 + ts * z2 + b0ts * ue, z2


@shared
def eso1_euler(xp1, xp2, ue, ts, b0ts, g1, g2, e1, e2):
    """Forward-Euler step of the two-state ESO: ``xp + ts (A xp + B u_eso + g e)`` (``g_i`` premultiplied by ts)."""
    return xp1 + g1 * e1 + ts * xp2 + b0ts * ue, xp2 + g2 * e2


# --------------------------------------------------------------------------- the ESO, order 2
@shared
def eso2_correct(xp1, xp2, xp3, l1, l2, l3, e1, e2, e3):
    """Correction of the three-state ESO: ``z = xp + l e``."""
    return xp1 + l1 * e1, xp2 + l2 * e2, xp3 + l3 * e3


@shared
def eso2_zoh(z1, z2, z3, ue, ts, ts2, b0ts, b0ts2):
    """ZOH prediction of the three-state ESO (``ts2 = ts^2 / 2``, ``b0ts2 = b0 ts^2 / 2``, ``b0ts = b0 ts``)."""
    return z1 + ts * z2 + ts2 * z3 + b0ts2 * ue, z2 + ts * z3 + b0ts * ue, z3


@shared
def eso2_euler(xp1, xp2, xp3, ue, ts, b0ts, g1, g2, g3, e1, e2, e3):
    """Forward-Euler step of the three-state ESO (``g_i`` premultiplied by ts)."""
    return xp1 + g1 * e1 + ts * xp2, xp2 + g2 * e2 + ts * xp3 + b0ts * ue, xp3 + g3 * e3


# --------------------------------------------------------------------------- state error feedback
@shared
def law1(ref1, z1, z2, kr, k2, nl, am1, inv_d):
    """Order-1 law ``(wc E1 - z2) / b0`` as ``kr E1 - k2 z2``, ``E1 = ref1 - z1`` or its ``nfal`` (``nl``)."""
    e1 = ref1 - z1
    if nl:
        e1 = nfal(e1, am1, inv_d)
    return kr * e1 - k2 * z2


@shared
def law2(ref1, ref2, z1, z2, z3, kp, kd, k3, nl1, nl2, am1, am2, inv_d):
    """Order-2 law ``(wc^2 E1 + 2 wc E2 - z3) / b0`` as ``kp E1 + kd E2 - k3 z3``, ``E_i = ref_i - z_i`` or ``nfal``."""
    e1 = ref1 - z1
    e2 = ref2 - z2
    if nl1:
        e1 = nfal(e1, am1, inv_d)
    if nl2:
        e2 = nfal(e2, am2, inv_d)
    return kp * e1 + kd * e2 - k3 * z3


# --------------------------------------------------------------------------- gains
def eso_gains(order: int, wo: np.ndarray, ts: float, discretization: str) -> tuple[np.ndarray, ...]:
    """Observer gains placing every ESO pole at the image of ``-wo`` (arrays, one per state).

    * ``"current"`` / ``"predictive"``: the current observer's ``l`` with every
      eigenvalue of ``(I - l C) Ad`` at ``beta = exp(-wo ts)`` (Herbst 2013):
      order 1 ``l = [1 - beta^2, (1 - beta)^2 / ts]``, order 2
      ``l = [1 - beta^3, 3 (1 - beta)^2 (1 + beta) / (2 ts), (1 - beta)^3 / ts^2]``;
    * ``"euler"``: ``ts`` times the continuous bandwidth gains, order 1
      ``ts [2 wo, wo^2]``, order 2 ``ts [3 wo, 3 wo^2, wo^3]`` (poles at ``1 - wo ts``).
    """
    if discretization == "euler":
        if order == 1:
            return ts * (2.0 * wo), ts * (wo * wo)
        return ts * (3.0 * wo), ts * (3.0 * wo * wo), ts * (wo * wo * wo)
    beta = np.exp(-wo * ts)
    if order == 1:
        return 1.0 - beta * beta, (1.0 - beta) ** 2 / ts
    return 1.0 - beta ** 3, 1.5 * (1.0 - beta) ** 2 * (1.0 + beta) / ts, (1.0 - beta) ** 3 / (ts * ts)


def continuous_gains(order: int, wo: Any) -> tuple[Any, ...]:
    """The continuous bandwidth gains ``[2 wo, wo^2]`` or ``[3 wo, 3 wo^2, wo^3]`` (Gao 2003)."""
    if order == 1:
        return 2.0 * wo, wo * wo
    return 3.0 * wo, 3.0 * wo * wo, wo * wo * wo

