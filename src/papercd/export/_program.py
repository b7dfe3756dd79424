"""The discrete controller as a program: declarations and step sections, written once for every target.

:func:`build_program` reads a papercd controller (its parameters, limits and
the coefficients of its internal-model simulators, after ``reset()``) and
writes the arithmetic of its ``step`` in the statement language of
:mod:`._ir`, operation for operation in the order the Python code evaluates
it, so that a C or Structured Text build of the program reproduces the
Python step to rounding.

A program runs ``N`` loops (the controller's batch axis; the zones of a CD
beam). Per-loop variables are arrays over the loop axis; with ``N = 1`` they
are scalars. The step is

1. mode: leaving manual makes a bumpless transfer (the controller's
   ``_bumpless`` on the last setpoint, measurement and command), entering
   it latches the manual command;
2. loop 1, per loop: setpoint and measurement checks (a value outside the
   measurement range ``[y_min, y_max]``, NaN and inf included, is replaced
   by the last valid one and counted), observer correction and the raw
   command, or the manual command;
3. (CD only) the joint move projection over all zones;
4. loop 2, per loop: non-finite hold, rate limit (the exact window of
   :func:`papercd.control.base.rate_bounds`), range (and, for a CD beam,
   the box of range and maximum move), then the internal states and model
   delay lines are advanced with the *applied* command; last the fault check:
   a loop whose raw command plus states is not finite is re-initialised as
   the controller's ``_recover`` does, and counted in ``recovery_count``.

The delay line of an internal model is a ring of ``n_max + 2`` commands; the
read ``u[k - n]`` and, when any loop's delay has a fractional part, the second
tap ``u[k - n - 1]`` with its own weight (the exact sampled form that
:class:`papercd.plant.fopdt.DiscreteFOPDT` uses) are taken from it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import _ir as ir
from .._validation import MAX_ABS
from ._ir import Comment, Decl, For, If, Int, Num, Var, assign, exp, fmax, fmin, not_

__all__ = ["Program", "build_program", "KINDS", "kind_of"]

def _exportable() -> dict[type, str]:
    """The classes whose arithmetic this module writes (exact classes: a subclass may compute otherwise)."""
    from ..control import LADRC, MPADRC, PADRC, PI, DelayedInputADRC, FilteredSmithPI

    return {cls: cls.kind for cls in (PI, LADRC, PADRC, MPADRC, FilteredSmithPI, DelayedInputADRC)}


#: kind names of the exportable controllers (each class's ``kind``)
KINDS = ("pi", "ladrc", "padrc", "mpadrc", "filtered_smith_pi", "delayed_input_adrc")


def kind_of(controller: Any) -> str:
    """Kind name of an exportable controller (its class's ``kind``); a clear error for any other object."""
    known = _exportable()
    cls = type(controller)
    if cls not in known:
        names = ", ".join(sorted(c.__name__ for c in known))
        raise TypeError(f"controller must be one of {names} (or a DecentralisedCD of one), got {cls.__name__}")
    return known[cls]


@dataclass
class CDPart:
    """The beam around the zone controllers: mapping, move projection, box limits."""

    n_bins: int
    matrix: np.ndarray  # (N, M), off-sheet rows zero
    offsheet: np.ndarray  # (N,) bool
    target: np.ndarray  # (M,)
    projection: np.ndarray | None  # (N, N) or None
    box_min: np.ndarray | None
    box_max: np.ndarray | None
    max_move: float | None
    max_diff1: float | None = None
    max_diff2: float | None = None
    tol: float = 0.0


@dataclass
class Program:
    """A controller's declarations and the sections of its step (see the module docstring)."""

    name: str
    kind: str
    n: int
    ts: float
    decls: list[Decl]
    params: list[str]
    limits: list[str]
    checks: list[tuple[str, ir.Expr, str]]  # (parameter, condition that must hold per loop, allowed range)
    coeffs: list  # per loop
    reset: list  # per loop
    reset_once: list  # once
    bumpless: list  # per loop; reads rb, yb, ub
    control: list  # per loop; reads ri, yi, writes uraw
    after_control: list  # once
    commit: list  # per loop; reads ua
    after_commit: list  # once
    fault_terms: list = field(default_factory=list)  # per loop: the states the fault check adds to uq, in order
    recover: list = field(default_factory=list)  # per loop; reads rb, yb, ub (re-initialise a faulted loop)
    cd: CDPart | None = None
    info: dict[str, Any] = field(default_factory=dict)

    def decl(self, name: str) -> Decl:
        for d in self.decls:
            if d.name == name:
                return d
        raise KeyError(name)


# ----------------------------------------------------------------------------- helpers
_I = Var("i")


class _Ctx:
    """Builds per-loop references: ``z("xp1")`` is ``xp1[i]`` for N > 1 and ``xp1`` for N = 1."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.decls: list[Decl] = []

    def z(self, name: str) -> Var:
        return Var(name)[_I] if self.n > 1 else Var(name)

    def ring(self, name: str, j: ir.Expr) -> Var:
        return Var(name)[_I, j] if self.n > 1 else Var(name)[j]

    def add(self, name: str, kind: str, where: str, *, per_loop: bool = True, init: Any = None, doc: str = "",
            dims: tuple[int, ...] = ()) -> None:
        d = ((self.n,) if per_loop and self.n > 1 else ()) + dims
        if init is not None and not dims:
            init = _per_loop(init, self.n) if per_loop else init
        self.decls.append(Decl(name, kind, where, d, init, doc))


def _per_loop(value: Any, n: int) -> Any:
    a = np.broadcast_to(np.asarray(value, dtype=float if not isinstance(value, (bool, np.bool_)) else bool), (n,))
    vals = [x.item() for x in a]
    return vals if n > 1 else vals[0]


def _finite(x: ir.Expr) -> ir.Expr:
    # |x| <= the largest real: false for NaN (every comparison with NaN is) and for +-inf.
    return ir.fabs(x).le(Var("REAL_MAX"))


def _param_ok(x: ir.Expr) -> ir.Expr:
    # papercd's parameter range: |x| <= sqrt(largest real) (false for NaN and inf too)
    return ir.fabs(x).le(Var("PARAM_MAX"))


def _arr(value: Any, n: int) -> np.ndarray:
    return np.broadcast_to(np.asarray(value, dtype=float), (n,)).astype(float)


# ----------------------------------------------------------------------------- common parts
def _common_decls(c: _Ctx, ctrl: Any) -> list[str]:
    n = c.n
    lims = []
    for name, doc in (("u_min", "lower command limit"), ("u_max", "upper command limit"),
                      ("rate_limit", "largest |du/dt| of the command")):
        v = getattr(ctrl, name)
        if v is not None:
            c.add(name, "real", "limit", init=_arr(v, n), doc=doc)
            lims.append(name)
    c.add("u0", "real", "const", init=_arr(ctrl.u0, n), doc="command before the first sample")
    # The measurement range: the default +-sqrt(DBL_MAX) is PARAM_MAX of the build (a bound of the number
    # format, not of a process); a range the controller was given is a constant per loop.
    for name, default, doc in (("y_min", -MAX_ABS, "lowest valid measurement"),
                               ("y_max", MAX_ABS, "highest valid measurement")):
        v = _arr(getattr(ctrl, name), n)
        if not np.all(v == default):
            c.add(name, "real", "const", init=v, doc=doc)
    hold = _arr(np.where(ctrl.y_min > 0.0, ctrl.y_min, np.where(ctrl.y_max < 0.0, ctrl.y_max, 0.0)), n)
    if np.any(hold != 0.0):
        c.add("y_hold", "real", "const", init=hold, doc="hold value before any valid sample (0 clipped into range)")
    c.add("u_last", "real", "state", doc="command applied last")
    c.add("y_last", "real", "state", doc="last valid measurement")
    c.add("r_last", "real", "state", doc="last valid setpoint")
    c.add("nan_count", "int", "state", doc="measurements replaced by the last valid one")
    c.add("recovery_count", "int", "state", doc="samples after which non-finite states were re-initialised")
    c.add("held", "bool", "state", doc="this sample's measurement was invalid and held")
    c.add("u_manual", "real", "state", doc="latched manual command")
    c.add("manual", "bool", "state", per_loop=False, doc="manual mode")
    return lims


def _clip_range(c: _Ctx, x: ir.Expr, lims: list[str]) -> ir.Expr:
    if "u_min" in lims:
        x = fmax(x, c.z("u_min"))
    if "u_max" in lims:
        x = fmin(x, c.z("u_max"))
    return x


def _measurement_ok(c: _Ctx, x: ir.Expr, have: set[str]) -> ir.Expr:
    # papercd.control.base.measurement_ok: y_min <= x <= y_max (false for NaN; the default bounds are
    # -+PARAM_MAX, the build's sqrt of the largest real); ``have``: the program's declared names
    lo = c.z("y_min") if "y_min" in have else -Var("PARAM_MAX")
    hi = c.z("y_max") if "y_max" in have else Var("PARAM_MAX")
    return x.ge(lo).and_(x.le(hi))


def _select_limits(c: _Ctx, ua: Var, lims: list[str], ts: float) -> list:
    # Controller._limit after the non-finite hold: the exact rate window of control.base.rate_bounds,
    # then the range, as selects with the same comparisons (fmin/fmax may return either zero of a tie)
    out: list = []
    ul = c.z("u_last")
    if "rate_limit" in lims:
        du, a, st = Var("dumax"), Var("rb_a"), Var("rb_s")
        out.append(assign(du, c.z("rate_limit") * Num(ts)))
        for sign in (-1, 1):
            bound = ul - du if sign < 0 else ul + du
            past = (ul - a).gt(du) if sign < 0 else (a - ul).gt(du)
            out += [assign(a, bound), assign(st, ir.fabs(a) * Var("REAL_EPS")),
                    If(not_(st.gt(Var("REAL_TINY"))), [assign(st, Var("REAL_TINY"))]),
                    If(past, [assign(a, a + st if sign < 0 else a - st)]),
                    If(a.gt(ul) if sign < 0 else a.lt(ul), [assign(a, ul)]),
                    If(a.gt(ua) if sign < 0 else a.lt(ua), [assign(ua, a)])]
    if "u_min" in lims:
        out.append(If(c.z("u_min").gt(ua), [assign(ua, c.z("u_min"))]))
    if "u_max" in lims:
        out.append(If(c.z("u_max").lt(ua), [assign(ua, c.z("u_max"))]))
    return out


def _left_sum(terms: list) -> ir.Expr:
    total = terms[0]
    for t in terms[1:]:
        total = total + t
    return total


class _Model:
    """An internal FOPDT simulator (``DiscreteFOPDT``) of the controller, as constants and state."""

    def __init__(self, c: _Ctx, prefix: str, sim: Any, doc: str) -> None:
        n = c.n
        if getattr(sim, "transport", None) is not None:
            raise ValueError("a speed-scheduled internal model (position-indexed transport delay) cannot be "
                             "exported; build the controller with speed_scheduled=False")
        self.c, self.p = c, prefix
        lag = sim._lag
        steps = np.broadcast_to(sim.n, (n,)).astype(int)
        self.delayed = bool(np.any(steps > 0) or sim._fractional)
        self.fractional = bool(sim._fractional)
        self.size = int(sim._size)
        c.add(f"{prefix}_gain", "real", "const", init=_arr(sim.gain, n), doc=f"{doc}: gain")
        c.add(f"{prefix}_phi", "real", "const", init=_arr(lag.phi, n), doc=f"{doc}: exp(-ts/T)")
        c.add(f"{prefix}_cnew", "real", "const", init=_arr(lag.c_new, n), doc=f"{doc}: weight of u[k-n]")
        c.add(f"{prefix}_x", "real", "state", doc=f"{doc}: output")
        if self.delayed:
            c.add(f"{prefix}_n", "int", "const", init=[int(v) for v in steps] if n > 1 else int(steps[0]),
                  doc=f"{doc}: whole samples of delay")
            if self.fractional:
                c.add(f"{prefix}_cold", "real", "const", init=_arr(lag.c_old, n),
                      doc=f"{doc}: weight of u[k-n-1] (fractional delay)")
            c.add(f"{prefix}_buf", "real", "state", dims=(self.size,), doc=f"{doc}: delay line of applied commands")
            c.add(f"{prefix}_k", "int", "state", per_loop=False, doc=f"{doc}: write position in the delay line")
            c.decls.append(Decl(f"{prefix.upper()}_SIZE", "int", "const", (), self.size, f"{doc}: delay line length"))

    def reset(self) -> list:
        c, p = self.c, self.p
        out = [assign(c.z(f"{p}_x"), c.z(f"{p}_gain") * c.z("u_last"))]
        if self.delayed:
            out.append(For("j", Int(0), Int(self.size - 1), [assign(c.ring(f"{p}_buf", Var("j")), c.z("u_last"))]))
        return out

    def reset_once(self) -> list:
        return [assign(Var(f"{self.p}_k"), Int(0))] if self.delayed else []

    def reinit(self, u: ir.Expr) -> list:
        """``DiscreteFOPDT.reinit``: this loop at the steady state of ``u`` (output ``K u``, the line full of ``u``)."""
        c, p = self.c, self.p
        out = [assign(c.z(f"{p}_x"), c.z(f"{p}_gain") * u)]
        if self.delayed:
            out.append(For("j", Int(0), Int(self.size - 1), [assign(c.ring(f"{p}_buf", Var("j")), u)]))
        return out

    def advance(self, u: ir.Expr) -> list:
        c, p = self.c, self.p
        x = c.z(f"{p}_x")
        if not self.delayed:
            return [assign(x, c.z(f"{p}_phi") * x + c.z(f"{p}_cnew") * u)]
        size = Var(f"{p.upper()}_SIZE")
        k = Var(f"{p}_k")
        new = c.ring(f"{p}_buf", (k + size - c.z(f"{p}_n")).mod(size))
        out = [assign(c.ring(f"{p}_buf", k), u), assign(x, c.z(f"{p}_phi") * x + c.z(f"{p}_cnew") * new)]
        if self.fractional:
            old = c.ring(f"{p}_buf", (k + size - c.z(f"{p}_n") - Int(1)).mod(size))
            out.append(assign(x, x + c.z(f"{p}_cold") * old))
        return out

    def after(self) -> list:
        if not self.delayed:
            return []
        k = Var(f"{self.p}_k")
        return [assign(k, (k + Int(1)).mod(Var(f"{self.p.upper()}_SIZE")))]


# ----------------------------------------------------------------------------- kinds
def _pi(c: _Ctx, ctrl: Any, smith: Any = None) -> dict:
    n, ts = c.n, ctrl.ts
    z = c.z
    c.add("kp", "real", "param", init=_arr(ctrl.kp, n), doc="proportional gain")
    c.add("ki", "real", "param", init=_arr(ctrl.ki, n), doc="integral gain, 1/s")
    params = ["kp", "ki"]
    c.add("c_track", "real", "state", doc="ki ts - kp (tracking anti-windup)")
    c.add("integral", "real", "state", doc="integral term")
    c.add("e", "real", "state", doc="error of this sample")
    coeffs = [assign(z("c_track"), z("ki") * Num(ts) - z("kp"))]
    checks = [("kp", _param_ok(z("kp")), "[-PARAM_MAX, PARAM_MAX]"),
              ("ki", z("ki").ge(0.0).and_(_param_ok(z("ki"))), "[0, PARAM_MAX]")]
    yv = Var("yi")
    out: dict = dict(reset_once=[], after_control=[], after_commit=[])
    reset = [assign(z("integral"), z("u_last")), assign(z("e"), 0.0)]
    control: list = []
    commit: list = []
    yb: ir.Expr = Var("yb")
    if smith is not None:
        c.add("tf", "real", "param", init=_arr(ctrl.tf, n), doc="robustness filter time constant T_f, s")
        params.append("tf")
        checks[0] = ("kp", z("kp").ge(0.0).and_(_param_ok(z("kp"))), "[0, PARAM_MAX]")
        checks.append(("tf", z("tf").ge(0.0).and_(_param_ok(z("tf"))), "[0, PARAM_MAX]"))
        c.add("phi", "real", "state", doc="filter pole exp(-ts/T_f)")
        c.add("omp", "real", "state", doc="1 - phi")
        c.add("xf", "real", "state", doc="filtered model mismatch")
        c.add("yhat", "real", "state", doc="prediction the PI sees")
        c.add("first", "bool", "state", per_loop=False, doc="no sample taken since reset")
        free = _Model(c, "mf", smith.free, "model G_m")
        dly = _Model(c, "md", smith.delayed, "model G_m e^(-l_m s)")
        coeffs += [If(z("tf").gt(0.0), [assign(z("phi"), exp(Num(-ts) / z("tf")))], [assign(z("phi"), 0.0)]),
                   assign(z("omp"), Num(1.0) - z("phi"))]
        reset += free.reset() + dly.reset() + [assign(z("xf"), 0.0), assign(z("yhat"), z("mf_x"))]
        out["reset_once"] = free.reset_once() + dly.reset_once() + [assign(Var("first"), True)]
        mismatch = Var("mismatch")
        control += [assign(mismatch, yv - z("md_x")),
                    If(Var("first"), [assign(z("xf"), mismatch)],
                       [assign(z("xf"), z("phi") * z("xf") + z("omp") * mismatch)]),
                    assign(z("yhat"), z("mf_x") + z("xf"))]
        yv = z("yhat")
        yb = z("yhat")
        out["after_control"] = [assign(Var("first"), False)]
        commit_models = free.advance(Var("ua")) + dly.advance(Var("ua"))
        out["after_commit"] = free.after() + dly.after()
        out["locals"] = [("mismatch", "real")]
        # FilteredSmithPI._fault_sum and _recover: models at the steady state of u, the filter at the
        # steady state of its input, PI's bumpless rule on the prediction
        fault_terms = [z("integral"), z("xf"), z("mf_x"), z("md_x")]
        recover = free.reinit(Var("ub")) + dly.reinit(Var("ub")) + [
            assign(z("xf"), Var("yb") - z("md_x")), assign(z("yhat"), z("mf_x") + z("xf"))]
    else:
        commit_models = []
        fault_terms, recover = [z("integral")], []
    control += [assign(z("e"), Var("ri") - yv), assign(Var("uraw"), z("kp") * z("e") + z("integral"))]
    commit += [assign(z("integral"), Var("ua") + z("c_track") * z("e"))] + commit_models
    eb = Var("eb")
    bumpless = [assign(eb, Var("rb") - yb),
                assign(z("integral"), Var("ub") - z("kp") * eb + z("ki") * Num(ts) * eb)]
    recover += bumpless  # PI._recover: the bumpless integral
    out.update(params=params, checks=checks, coeffs=coeffs, reset=reset, control=control, commit=commit,
               bumpless=bumpless, fault_terms=fault_terms, recover=recover)
    out.setdefault("locals", [])
    out["locals"] = out["locals"] + [("eb", "real")]
    return out


def _adrc(c: _Ctx, ctrl: Any, variant: str) -> dict:
    n, ts = c.n, ctrl.ts
    z = c.z
    for name, doc in (("b0", "input gain estimate b0"), ("wc", "controller bandwidth, rad/s"),
                      ("wo", "observer bandwidth, rad/s")):
        c.add(name, "real", "param", init=_arr(getattr(ctrl, name), n), doc=doc)
    params = ["b0", "wc", "wo"]
    # b0 is divided by: at least PARAM_TINY = 1 / PARAM_MAX, as papercd requires
    checks = [("b0", z("b0").ge(Var("PARAM_TINY")).and_(_param_ok(z("b0"))), "[PARAM_TINY, PARAM_MAX]")]
    checks += [(p, z(p).gt(0.0).and_(_param_ok(z(p))), "(0, PARAM_MAX]") for p in ("wc", "wo")]
    for name, doc in (("l1", "observer gain 1 - beta^2"), ("l2", "observer gain (1 - beta)^2 / ts"),
                      ("kr", "wc / b0"), ("k2", "1 / b0"), ("b0ts", "b0 ts"),
                      ("xp1", "predicted observer state 1"), ("xp2", "predicted observer state 2 (total disturbance)"),
                      ("z1", "corrected observer state 1"), ("z2", "corrected observer state 2")):
        c.add(name, "real", "state", doc=doc)
    c.add("started", "bool", "state", per_loop=False, doc="observer initialised from a first measurement")
    beta = Var("beta")
    coeffs = [assign(beta, exp(-z("wo") * Num(ts))),
              assign(z("l1"), Num(1.0) - beta * beta),
              assign(z("l2"), (Num(1.0) - beta) * (Num(1.0) - beta) / Num(ts)),
              assign(z("kr"), z("wc") / z("b0")), assign(z("k2"), Num(1.0) / z("b0")),
              assign(z("b0ts"), z("b0") * Num(ts))]
    reset = [assign(z(v), 0.0) for v in ("xp1", "xp2", "z1", "z2")]
    reset_once = [assign(Var("started"), False)]
    after_commit: list = []
    locals_ = [("beta", "real"), ("yfb", "real"), ("ee", "real"), ("ue", "real")]
    models: list[_Model] = []
    recover_models: list = []
    ua = Var("ua")
    ue_stmts: list = [assign(Var("ue"), ua)]

    def feedback(y: ir.Expr, update: bool) -> list:
        return [assign(Var("yfb"), y)]

    if variant == "delayed":
        c.add("ue_n", "int", "const", init=[int(v) for v in np.broadcast_to(ctrl._n, (n,))] if n > 1
              else int(np.ravel(ctrl._n)[0]), doc="ESO input delay, samples")
        size = int(ctrl._size)
        c.decls.append(Decl("UE_SIZE", "int", "const", (), size, "ESO input delay line length"))
        c.add("ue_buf", "real", "state", dims=(size,), doc="delay line of applied commands")
        c.add("ue_k", "int", "state", per_loop=False, doc="write position")
        reset.append(For("j", Int(0), Int(size - 1), [assign(c.ring("ue_buf", Var("j")), z("u_last"))]))
        # DelayedInputADRC._reinit_models: the delay line as if u had always been applied
        recover_models.append(For("j", Int(0), Int(size - 1), [assign(c.ring("ue_buf", Var("j")), Var("ub"))]))
        reset_once.append(assign(Var("ue_k"), Int(0)))
        k, sz = Var("ue_k"), Var("UE_SIZE")
        ue_stmts = [assign(c.ring("ue_buf", k), ua), assign(Var("ue"), c.ring("ue_buf", (k + sz - z("ue_n")).mod(sz)))]
        if ctrl._fractional:
            # a fractional delay (n + f) ts: ue = (1 - f) u[k-n] + f u[k-n-1], control._model.delayed_input
            c.add("ue_wnew", "real", "const", init=_arr(ctrl._w_new, n), doc="weight 1 - f of u[k-n]")
            c.add("ue_wold", "real", "const", init=_arr(ctrl._w_old, n), doc="weight f of u[k-n-1] (fractional delay)")
            old = c.ring("ue_buf", (k + sz - z("ue_n") - Int(1)).mod(sz))
            ue_stmts.append(assign(Var("ue"), z("ue_wnew") * Var("ue") + z("ue_wold") * old))
        after_commit.append(assign(k, (k + Int(1)).mod(sz)))
    elif variant in ("padrc", "filtered", "weighted"):
        mp = _Model(c, "mp", ctrl._sim_p, "model G_m")
        models.append(mp)
        if variant != "weighted":
            models.append(_Model(c, "mm", ctrl._sim_m, "model G_m e^(-l_m s)"))
        if variant == "padrc":
            def feedback(y: ir.Expr, update: bool) -> list:  # noqa: F811
                return [assign(Var("yfb"), z("mp_x") + (y - z("mm_x")))]
        else:
            c.add("pm", "real", "param", init=_arr(ctrl.pm, n), doc="Pade parameter p_m")
            c.add("tf", "real", "param", init=_arr(ctrl.tf, n), doc="mismatch filter time constant T_f, s")
            params += ["pm", "tf"]
            checks += [("pm", z("pm").ge(1.0).and_(_param_ok(z("pm"))), "[1, PARAM_MAX]"),
                       ("tf", z("tf").ge(0.0).and_(_param_ok(z("tf"))), "[0, PARAM_MAX]")]
            c.add("lm", "real", "const", init=_arr(ctrl.model.delay, n), doc="model delay l_m, s")
            for name, doc in (("gw", "DC gain of W, (p_m - 1)/p_m"), ("phw", "pole of W"),
                              ("cw", "input weight of W"), ("phd", "pole of the mismatch filter"),
                              ("cd", "input weight of the mismatch filter"), ("xw", "state of W"),
                              ("xd", "state of the mismatch filter")):
                c.add(name, "real", "state", doc=doc)
            coeffs += [assign(z("gw"), (z("pm") - Num(1.0)) / z("pm")),
                       If(z("lm").gt(0.0), [assign(z("phw"), exp(Num(-2.0) * z("pm") * Num(ts) / z("lm")))],
                          [assign(z("phw"), 0.0)]),
                       assign(z("cw"), (Num(1.0) - z("phw")) * z("gw")),
                       If(z("tf").gt(0.0), [assign(z("phd"), exp(Num(-ts) / z("tf")))], [assign(z("phd"), 0.0)]),
                       assign(z("cd"), (Num(1.0) - z("phd")) * Num(1.0))]
            reset += [assign(z("xw"), 0.0), assign(z("xd"), 0.0)]
            locals_ += [("dw", "real"), ("dd", "real"), ("xwn", "real"), ("xdn", "real")]
            dw, dd, xwn, xdn = Var("dw"), Var("dd"), Var("xwn"), Var("xdn")
            if variant == "filtered":
                def feedback(y: ir.Expr, update: bool) -> list:  # noqa: F811
                    s = [assign(dw, z("mp_x") - z("mm_x")), assign(dd, y - z("mm_x"))]
                    if update:
                        s.append(If(not_(Var("started")), [assign(z("xw"), z("gw") * dw), assign(z("xd"), dd)]))
                    s += [assign(xwn, z("phw") * z("xw") + z("cw") * dw), assign(xdn, z("phd") * z("xd") + z("cd") * dd)]
                    if update:
                        s += [assign(z("xw"), xwn), assign(z("xd"), xdn)]
                    return s + [assign(Var("yfb"), z("mm_x") + xwn + xdn)]
            else:
                def feedback(y: ir.Expr, update: bool) -> list:  # noqa: F811
                    s = [assign(dw, z("mp_x") - y)]
                    if update:
                        s.append(If(not_(Var("started")), [assign(z("xw"), z("gw") * dw)]))
                    s.append(assign(xwn, z("phw") * z("xw") + z("cw") * dw))
                    if update:
                        s.append(assign(z("xw"), xwn))
                    return s + [assign(Var("yfb"), y + xwn)]
        for m in models:
            reset += m.reset()
            reset_once += m.reset_once()
            ue_stmts += m.advance(ua)
            after_commit += m.after()
            recover_models += m.reinit(Var("ub"))
        if variant == "filtered":  # filters_start_filtered on the re-initialised models
            recover_models += [assign(z("xw"), z("gw") * (z("mp_x") - z("mm_x"))), assign(z("xd"), Var("yb") - z("mm_x"))]
        elif variant == "weighted":  # filters_start_weighted
            recover_models.append(assign(z("xw"), z("gw") * (z("mp_x") - Var("yb"))))
    yfb = Var("yfb")
    ee = Var("ee")
    control = feedback(Var("yi"), True) + [
        If(not_(Var("started")), [assign(z("xp1"), yfb), assign(z("xp2"), -z("b0") * z("u_last"))]),
        assign(ee, yfb - z("xp1")),
        assign(z("z1"), z("xp1") + z("l1") * ee),
        assign(z("z2"), z("xp2") + z("l2") * ee),
        assign(Var("uraw"), z("kr") * (Var("ri") - z("z1")) - z("k2") * z("z2"))]
    commit = ue_stmts + [assign(z("xp1"), z("z1") + Num(ts) * z("z2") + z("b0ts") * Var("ue")),
                         assign(z("xp2"), z("z2"))]
    bumpless = [If(Var("started"), feedback(Var("yb"), False) + [
        assign(z("xp1"), yfb), assign(z("xp2"), z("wc") * (Var("rb") - yfb) - z("b0") * Var("ub"))])]
    # _ADRCCore._fault_sum (ESO, models, filters in this order) and _recover (models and filters, then the
    # bumpless ESO: the same statements as the transfer from manual, the observer being started)
    fault_terms = [z("xp1"), z("xp2")] + [z(f"{m.p}_x") for m in models]
    if variant in ("filtered", "weighted"):
        fault_terms += [z("xw"), z("xd")]
    return dict(params=params, checks=checks, coeffs=coeffs, reset=reset, reset_once=reset_once, control=control,
                after_control=[assign(Var("started"), True)], commit=commit, after_commit=after_commit,
                bumpless=bumpless, locals=locals_, fault_terms=fault_terms, recover=recover_models + bumpless)


# ----------------------------------------------------------------------------- the program
def _cd_part(cd: Any) -> CDPart:
    mapper, lim = cd.mapper, cd.limits
    if getattr(lim, "has_average_limits", False):
        raise ValueError("limits.average_min/average_max: the generated code does not honour the beam-average "
                         "limit; export the controller without it")
    n = cd.n_zones
    m = np.array(mapper.matrix, dtype=float)
    off = ~np.all(np.isfinite(m), axis=1)
    m[off] = 0.0
    return CDPart(n_bins=m.shape[1], matrix=m, offsheet=off, target=np.asarray(cd.target, dtype=float),
                  projection=np.array(mapper.move_projection, dtype=float) if cd.project_moves else None,
                  box_min=None if lim.u_min is None else _arr(lim.u_min, n),
                  box_max=None if lim.u_max is None else _arr(lim.u_max, n), max_move=lim.max_move,
                  max_diff1=lim.max_diff1, max_diff2=lim.max_diff2, tol=float(cd.projector._tol))


def build_program(controller: Any, name: str | None = None) -> Program:
    """The :class:`Program` of a papercd controller or a :class:`~papercd.control.cd.DecentralisedCD`.

    Parameters
    ----------
    controller : Controller or DecentralisedCD
        PI, LADRC, PADRC, MPADRC (either feedback reading), FilteredSmithPI,
        DelayedInputADRC, or a decentralised CD controller of one of them.
    name : str, optional
        Identifier base of the generated code (default: the kind name, with
        ``_cd`` for a beam).

    Returns
    -------
    Program
    """
    from ..control.cd import DecentralisedCD

    cdpart = None
    if isinstance(controller, DecentralisedCD):
        cdpart = _cd_part(controller)
        ctrl = controller.controller
    else:
        ctrl = controller
    kind = kind_of(ctrl)
    if getattr(ctrl, "limit_hook", None) is not None and cdpart is None:
        raise ValueError("the controller has a joint limit hook installed; export the DecentralisedCD that owns it")
    if getattr(ctrl, "speed_scheduled", False):
        raise ValueError("a speed-scheduled MPADRC (speed_scheduled=True) cannot be exported: its position-indexed "
                         "transport delay line needs the machine speed as an input; export it with "
                         "speed_scheduled=False")
    if not np.isfinite(ctrl.ts):
        raise ValueError(f"ts must be finite, got {ctrl.ts!r}")
    # The exported state is the state right after reset(): build from a fresh copy, never the running one.
    import copy

    fresh = copy.deepcopy(ctrl)
    fresh.set_limit_hook(None)
    fresh.reset()
    n = fresh.batch_size
    c = _Ctx(n)
    c.decls.append(Decl("N", "int", "const", (), n, "number of loops (zones)"))
    lims = _common_decls(c, fresh)
    if kind == "pi":
        parts = _pi(c, fresh)
    elif kind == "filtered_smith_pi":
        parts = _pi(c, fresh, smith=fresh._smith)
    elif kind == "ladrc":
        parts = _adrc(c, fresh, "ladrc")
    elif kind == "delayed_input_adrc":
        parts = _adrc(c, fresh, "delayed")
    elif kind == "padrc":
        parts = _adrc(c, fresh, "padrc")
    else:
        parts = _adrc(c, fresh, fresh.feedback)
    if cdpart is not None:
        m = cdpart.n_bins
        c.decls.append(Decl("M", "int", "const", (), m, "number of profile bins"))
        c.decls.append(Decl("map", "real", "const", (n, m), cdpart.matrix.tolist(), "bins-to-zones map"))
        c.decls.append(Decl("offsheet", "bool", "const", (n,), [bool(v) for v in cdpart.offsheet],
                            "zone wholly off the sheet (never measured)"))
        c.decls.append(Decl("target", "real", "const", (m,), cdpart.target.tolist(), "target profile"))
        if cdpart.projection is not None:
            c.decls.append(Decl("proj", "real", "const", (n, n), cdpart.projection.tolist(),
                                "projection onto the controllable actuator directions"))
        if cdpart.box_min is not None:
            c.decls.append(Decl("box_min", "real", "const", (n,), cdpart.box_min.tolist(), "actuator lower limit"))
        if cdpart.box_max is not None:
            c.decls.append(Decl("box_max", "real", "const", (n,), cdpart.box_max.tolist(), "actuator upper limit"))
        if cdpart.max_move is not None:
            c.decls.append(Decl("max_move", "real", "const", (), float(cdpart.max_move),
                                "largest actuator move per scan"))
        if cdpart.max_diff1 is not None or cdpart.max_diff2 is not None:
            from ._qp import projection_decls

            c.decls += projection_decls(n, cdpart.box_min is not None or cdpart.max_move is not None,
                                        cdpart.box_max is not None or cdpart.max_move is not None,
                                        cdpart.max_diff1, cdpart.max_diff2, cdpart.tol)
    base = name or (kind + ("_cd" if cdpart is not None else ""))
    prog = Program(name=base, kind=kind, n=n, ts=float(fresh.ts), decls=c.decls, params=parts["params"],
                   limits=lims, checks=parts["checks"], coeffs=parts["coeffs"], reset=parts["reset"],
                   reset_once=parts["reset_once"], bumpless=parts["bumpless"], control=parts["control"],
                   after_control=parts["after_control"], commit=parts["commit"], after_commit=parts["after_commit"],
                   fault_terms=parts["fault_terms"], recover=parts["recover"], cd=cdpart, info={"locals": parts["locals"], "class": type(ctrl).__name__,
                                    "feedback": getattr(fresh, "feedback", None)})
    return prog


# ----------------------------------------------------------------------------- the step, assembled
def loop(prog: Program, body: list) -> list:
    """``body`` for every loop (a FOR over ``i`` when N > 1)."""
    if not body:
        return []
    return [For("i", Int(0), Int(prog.n - 1), body)] if prog.n > 1 else list(body)


def step_sections(prog: Program) -> dict[str, list]:
    """The step's statement lists, shared by both targets (see the module docstring).

    Returns ``reset`` (the controller's ``reset()``), ``coeffs`` (derived
    coefficients), ``bumpless`` (on the last setpoint, measurement and
    command) and ``step`` (one sample; reads the inputs ``r``, ``y``,
    ``manual_in``, ``u_manual_in``, writes ``u``).
    """
    c = _Ctx(prog.n)
    z = c.z
    lims = prog.limits
    have = {d.name for d in prog.decls}
    hold: ir.Expr = z("y_hold") if "y_hold" in have else Num(0.0)
    reset = loop(prog, [assign(z("u_last"), _clip_range(c, z("u0"), lims)), assign(z("y_last"), hold),
                        assign(z("r_last"), hold), assign(z("nan_count"), Int(0)),
                        assign(z("recovery_count"), Int(0)), assign(z("held"), False)]
                 + prog.reset) + prog.reset_once
    used = ir.names_used(prog.bumpless)
    bumpless = loop(prog, [assign(Var(b), z(last)) for b, last in (("rb", "r_last"), ("yb", "y_last"),
                                                                     ("ub", "u_last")) if b in used]
                    + prog.bumpless)
    coeffs = loop(prog, prog.coeffs)
    # --- one sample
    step: list = [If(Var("manual").and_(not_(Var("manual_in"))), [assign(Var("manual"), False)] + bumpless),
                  If(Var("manual_in"), [assign(Var("manual"), True)]
                     + loop(prog, [assign(z("u_manual"), z("u_manual_in"))]))]
    cd = prog.cd
    if cd is not None:
        # zone measurements: the map applied to the profile less the target
        acc = Var("acc")
        step += loop(prog, [assign(acc, 0.0),
                            For("j", Int(0), Int(cd.n_bins - 1),
                                [assign(acc, acc + Var("map")[_I if prog.n > 1 else Int(0), Var("j")]
                                        * (Var("profile")[Var("j")] - Var("target")[Var("j")]))]),
                            assign(z("yz"), acc)])
        y_in: ir.Expr = z("yz")
        r_in: ir.Expr = Num(0.0)
    else:
        y_in, r_in = z("y"), z("r")
    first = [assign(Var("ri"), r_in)]
    if cd is None:  # a setpoint that is not a valid measurement is held (Controller.step)
        first.append(If(not_(_measurement_ok(c, Var("ri"), have)), [assign(Var("ri"), z("r_last"))]))
    valid = _measurement_ok(c, Var("yi"), have)
    if cd is not None:
        valid = valid.and_(not_(z("offsheet")))
    first += [assign(Var("yi"), y_in), assign(z("held"), False),
              If(not_(valid), [assign(z("nan_count"), z("nan_count") + Int(1)), assign(Var("yi"), z("y_last")),
                               assign(z("held"), True)])]
    first += prog.control
    first += [If(Var("manual"), [assign(z("uw"), z("u_manual"))], [assign(z("uw"), Var("uraw"))]),
              assign(z("uq"), Var("uraw")), assign(z("ye"), Var("yi")), assign(z("re"), Var("ri"))]
    step += loop(prog, first) + prog.after_control
    if cd is not None and cd.projection is not None:
        acc = Var("acc")
        step += loop(prog, [If(_finite(z("uw")), [assign(z("du"), z("uw") - z("u_last"))], [assign(z("du"), 0.0)])])
        zi = _I if prog.n > 1 else Int(0)
        step += loop(prog, [assign(acc, 0.0),
                            For("j", Int(0), Int(prog.n - 1),
                                [assign(acc, acc + Var("proj")[zi, Var("j")] * (Var("du")[Var("j")] if prog.n > 1
                                                                               else Var("du")))]),
                            assign(z("uw"), z("u_last") + acc)])
    ua = Var("ua")
    second = [assign(ua, z("uw")), If(not_(_finite(ua)), [assign(ua, z("u_last"))])]
    second += _select_limits(c, ua, lims, prog.ts)
    neighbour = cd is not None and (cd.max_diff1 is not None or cd.max_diff2 is not None)
    if neighbour:
        from ._qp import projection_stmts

        big = Var("REAL_MAX")
        lo = z("box_min") if cd.box_min is not None else None
        hi = z("box_max") if cd.box_max is not None else None
        if cd.max_move is not None:
            lo = z("u_last") - Var("max_move") if lo is None else fmax(lo, z("u_last") - Var("max_move"))
            hi = z("u_last") + Var("max_move") if hi is None else fmin(hi, z("u_last") + Var("max_move"))
        second += [assign(z("ureq"), ua), assign(z("blo"), -big if lo is None else lo),
                   assign(z("bhi"), big if hi is None else hi),
                   assign(z("uc"), fmin(fmax(ua, z("blo")), z("bhi")))]
        step += loop(prog, second)
        step += projection_stmts(prog.n, lo is not None, hi is not None, cd.max_diff1, cd.max_diff2)
        second = [assign(ua, z("uc"))]
    elif cd is not None:
        lo = hi = None
        if cd.box_min is not None:
            lo = z("box_min")
        if cd.box_max is not None:
            hi = z("box_max")
        if cd.max_move is not None:
            lo = z("u_last") - Var("max_move") if lo is None else fmax(lo, z("u_last") - Var("max_move"))
            hi = z("u_last") + Var("max_move") if hi is None else fmin(hi, z("u_last") + Var("max_move"))
        if lo is not None:
            second.append(assign(ua, fmax(ua, lo)))
        if hi is not None:
            second.append(assign(ua, fmin(ua, hi)))
    second += prog.commit
    # Controller.step_array's fault check: the raw command plus the committed states, in the class's order
    second.append(If(not_(_finite(_left_sum([z("uq"), *prog.fault_terms]))),
                     [assign(z("recovery_count"), z("recovery_count") + Int(1)), assign(Var("rb"), z("re")),
                      assign(Var("yb"), z("ye")), assign(Var("ub"), ua)] + prog.recover))
    second += [assign(z("u_last"), ua), assign(z("y_last"), z("ye")), assign(z("r_last"), z("re")),
               assign(z("u"), ua)]
    step += loop(prog, second) + prog.after_commit
    return {"reset": reset, "coeffs": coeffs, "bumpless": bumpless, "step": step}


def step_locals(prog: Program) -> list[tuple[str, str, tuple[int, ...]]]:
    """Temporaries of the step: ``(name, kind, dims)``."""
    per = (prog.n,) if prog.n > 1 else ()
    out = [("ri", "real", ()), ("yi", "real", ()), ("uraw", "real", ()), ("ua", "real", ()), ("rb", "real", ()),
           ("yb", "real", ()), ("ub", "real", ()), ("uw", "real", per), ("uq", "real", per), ("ye", "real", per),
           ("re", "real", per)]
    if "rate_limit" in prog.limits:
        out += [("dumax", "real", ()), ("rb_a", "real", ()), ("rb_s", "real", ())]
    if prog.cd is not None:
        out += [("acc", "real", ()), ("yz", "real", per)]
        if prog.cd.max_diff1 is not None or prog.cd.max_diff2 is not None:
            from ._qp import projection_locals

            out += projection_locals(prog.n)
        if prog.cd.projection is not None:
            out.append(("du", "real", per))
    out += [(nm, k, ()) for nm, k in prog.info["locals"]]
    return out
