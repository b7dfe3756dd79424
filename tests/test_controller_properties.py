"""Properties every papercd controller must have, checked on every controller in papercd.control.

* the discrete linear form is exactly the update ``step`` runs (a manual
  recursion of the delay-free discrete state space with its ``z^-n`` delay
  lines reproduces the command to rounding);
* the command is always finite and inside its limits, for random valid
  parameters and random finite or non-finite measurements (Hypothesis);
* the observer and internal models see the *applied* command;
* bumpless manual-to-auto transfer and parameter change;
* ``state()`` / ``load_state()`` continue a run exactly;
* a batch of loops is the same as the loops run one at a time;
* a non-finite measurement holds the last valid one;
* bad parameters raise errors that name the parameter; the registry.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import papercd as pc
from lft_reference import run_linear_form
from papercd._validation import MAX_ABS
from papercd.control.registry import CONTROLLERS, make_controller, register_controller

K, T, L = 1.14, 2.43, 8.0
TS = 0.1
DELAY = 0.5  # short model dead time (5 samples) keeps the tests fast


def factories(delay: float = DELAY, ts: float = TS) -> dict:
    """One constructor per controller kind and reading, at stable detuned settings."""
    model = pc.FOPDT(K, T, delay)
    b0 = 2 * K / T
    return {
        "PI": lambda **kw: pc.PI(0.3, 0.2, ts, **kw),
        "LADRC": lambda **kw: pc.LADRC(b0, 0.4, 1.3, ts, **kw),
        "DelayedInputADRC": lambda **kw: pc.DelayedInputADRC(b0, 0.4, 1.3, delay, ts, **kw),
        "PADRC": lambda **kw: pc.PADRC(b0, 0.4, 1.3, model, ts, **kw),
        "MPADRC-filtered": lambda **kw: pc.MPADRC(b0, 0.4, 1.3, model, 3.0, 2.0, ts, **kw),
        "MPADRC-weighted": lambda **kw: pc.MPADRC(b0, 0.4, 1.3, model, 3.0, 2.0, ts, feedback="weighted", **kw),
        # second-order ADRC: b0 = K / (T l) of the second-order model (docs/controllers.md, "LADRC2")
        "LADRC2": lambda **kw: pc.LADRC2(K / (T * delay), 0.4, 1.3, ts, **kw),
        "LADRC2-predictive": lambda **kw: pc.LADRC2(K / (T * delay), 0.4, 1.3, ts, discretization="predictive",
                                                    **kw),
        "LADRC2-euler": lambda **kw: pc.LADRC2(K / (T * delay), 0.4, 1.3, ts, discretization="euler", **kw),
        "NLADRC": lambda **kw: pc.NLADRC(b0, 0.4, 1.3, ts, delta=0.1, **kw),
        "NLADRC-current-td": lambda **kw: pc.NLADRC(b0, 0.4, 1.3, ts, delta=0.1, td=True, discretization="current",
                                                    **kw),
        "NLADRC2-td": lambda **kw: pc.NLADRC(K / (T * delay), 0.4, 1.3, ts, order=2, delta=0.5, td=True, r0=0.1,
                                             **kw),
        "PNLADRC": lambda **kw: pc.PNLADRC(b0, 0.4, 1.3, model, ts, delta=0.1, **kw),
    }


ALL = list(factories())
ADRC = [n for n in ALL if n != "PI"]




@pytest.mark.parametrize("name", ALL)
def test_discrete_linear_form_is_the_step(name):
    rng = np.random.default_rng(1)
    n = 120
    r = rng.normal(size=n)
    y = rng.normal(size=n)
    y[0] = 0.0  # the ADRC observers start from the first measurement; 0 = the linear form's zero state
    if "NLADRC" in name:
        # the linear form of Han's controller is its linearisation at the origin, exact while every
        # error stays inside the linear zones of fal (|e| <= delta) and of the TD's fhan: small signals
        r, y = 1e-6 * r, 1e-6 * y
    ctrl = factories()[name]()
    u = np.array([ctrl.step(r[k], y[k]) for k in range(n)])
    lf = ctrl.linear_form()
    u_lf = run_linear_form(lf, r, y)
    np.testing.assert_allclose(u, u_lf, rtol=1e-9, atol=1e-9 * np.abs(u).max())


@pytest.mark.parametrize("name", ALL)
def test_linear_form_ports(name):
    lf = factories()[name]().linear_form()
    m = len(lf.delays)
    expect = {"PI": 0, "LADRC": 0, "DelayedInputADRC": 1, "PADRC": 1, "MPADRC-filtered": 1, "MPADRC-weighted": 0,
              "PNLADRC": 1}
    assert m == expect.get(name, 0)
    for sys in (lf.continuous, lf.discrete):
        assert sys.ninputs == 2 + m and sys.noutputs == 1 + m
    assert lf.discrete.dt == TS
    if m:
        assert lf.delays == (DELAY,)


@pytest.mark.parametrize("name", ALL)
def test_discrete_form_approaches_continuous_form(name):
    # Small ts: the discrete controller's frequency response is close to the continuous form's
    # (the discretisation error is O(w ts); 1e-3 s and w <= 1 rad/s give well under 1 %).
    ts = 1e-3
    ctrl = factories(delay=0.5, ts=ts)[name]()
    lf = ctrl.linear_form()
    w = np.logspace(-2, 0, 15)
    cr_c, cy_c = lf.frequency_response(w)
    cr_d, cy_d = lf.frequency_response(w, discrete=True)
    np.testing.assert_allclose(cy_d, cy_c, rtol=1e-2)
    np.testing.assert_allclose(cr_d, cr_c, rtol=1e-2)


# ----------------------------------------------------------------- Hypothesis
DBL_MAX = 1.7976931348623157e308
#: measurements: ordinary values, NaN and inf, finite values beyond the default range sqrt(DBL_MAX)
#: (an overflowed or corrupted sample: issue 16's 1e300 spike, DBL_MAX), and huge values inside it
finite_or_not = st.one_of(
    st.floats(min_value=-1e6, max_value=1e6, allow_nan=False),
    st.sampled_from([np.nan, np.inf, -np.inf]),
    st.sampled_from([1e300, -1e300, DBL_MAX, -DBL_MAX, 3e307, np.nextafter(MAX_ABS, np.inf), -1e200]),
    st.floats(min_value=1e100, max_value=MAX_ABS) | st.floats(min_value=-MAX_ABS, max_value=-1e100),
)


#: every controller class papercd.control exports, by the names the strategy below draws
HYPOTHESIS_KINDS = ["PI", "LADRC", "DelayedInputADRC", "PADRC", "MPADRC-filtered", "MPADRC-weighted",
                    "FuzzyPIDSmith", "FilteredSmithPI", "LADRC2", "NLADRC", "PNLADRC"]


def test_hypothesis_covers_every_exported_controller():
    exported = {n for n in pc.control.__all__
                if isinstance(getattr(pc.control, n), type) and issubclass(getattr(pc.control, n), pc.Controller)
                and getattr(pc.control, n) is not pc.Controller}
    assert exported <= {k.split("-")[0] for k in HYPOTHESIS_KINDS}


@st.composite
def controller_case(draw):
    kind = draw(st.sampled_from(HYPOTHESIS_KINDS))
    ts = draw(st.sampled_from([0.01, 0.1, 0.5]))
    pos = st.floats(min_value=1e-3, max_value=1e3)
    b0, wc, wo = draw(pos), draw(pos), draw(pos)
    n_delay = draw(st.integers(min_value=0, max_value=20))
    model = pc.FOPDT(draw(st.floats(min_value=0.05, max_value=20)), draw(st.floats(min_value=0.05, max_value=50)),
                     n_delay * ts)
    u_min = draw(st.floats(min_value=-100, max_value=10))
    u_max = u_min + draw(st.floats(min_value=1e-3, max_value=100))
    rate = draw(st.one_of(st.none(), st.floats(min_value=1e-3, max_value=1e3)))
    common = dict(u_min=u_min, u_max=u_max, rate_limit=rate, u0=draw(st.floats(min_value=-10, max_value=10)))
    if draw(st.booleans()):  # a physical measurement range, so that ordinary finite values fall outside it too
        y_lo = draw(st.floats(min_value=-1e3, max_value=0.0))
        common.update(y_min=y_lo, y_max=y_lo + draw(st.floats(min_value=1.0, max_value=2e4)))
    # Gains of the two Smith-predictor controllers are 0 or >= 1e-9: a subnormal ki makes
    # FuzzyPIDSmith's default-scaling code overflow with a RuntimeWarning at construction (reported).
    gain = st.one_of(st.just(0.0), st.floats(min_value=1e-9, max_value=1e3))
    if kind == "FuzzyPIDSmith":
        c = pc.FuzzyPIDSmith(draw(gain), draw(gain), draw(st.floats(min_value=0, max_value=1e2)), model, ts,
                             **common)
    elif kind == "FilteredSmithPI":
        c = pc.FilteredSmithPI(draw(gain), draw(gain), model, ts, draw(st.floats(min_value=0, max_value=100)),
                               **common)
    elif kind == "PI":
        c = pc.PI(draw(st.floats(min_value=-1e3, max_value=1e3)), draw(st.floats(min_value=0, max_value=1e3)), ts,
                  **common)
    elif kind == "LADRC":
        c = pc.LADRC(b0, wc, wo, ts, **common)
    elif kind == "DelayedInputADRC":
        c = pc.DelayedInputADRC(b0, wc, wo, n_delay * ts, ts, **common)
    elif kind == "PADRC":
        c = pc.PADRC(b0, wc, wo, model, ts, **common)
    elif kind == "LADRC2":
        c = pc.LADRC2(b0, wc, wo, ts, discretization=draw(st.sampled_from(["current", "predictive", "euler"])),
                      **common)
    elif kind in ("NLADRC", "PNLADRC"):
        order = draw(st.sampled_from([1, 2]))
        alpha = tuple(draw(st.floats(min_value=0.05, max_value=2.0)) for _ in range(order + 1))
        nl = dict(order=order, alpha=alpha, delta=draw(st.floats(min_value=1e-4, max_value=1e3)),
                  td=draw(st.booleans()), r0=draw(st.one_of(st.none(), pos)),
                  discretization=draw(st.sampled_from(["current", "predictive", "euler"])))
        c = pc.NLADRC(b0, wc, wo, ts, **nl, **common) if kind == "NLADRC" else \
            pc.PNLADRC(b0, wc, wo, model, ts, **nl, **common)
    else:
        c = pc.MPADRC(b0, wc, wo, model, draw(st.floats(min_value=1, max_value=1e4)),
                      draw(st.floats(min_value=0, max_value=100)), ts, feedback=kind.split("-")[1], **common)
    lo, hi = float(c.y_min[0]), float(c.y_max[0])
    r = draw(st.lists(st.floats(min_value=max(-1e3, lo), max_value=min(1e3, hi)), min_size=30, max_size=30))
    y = draw(st.lists(finite_or_not, min_size=30, max_size=30))
    return c, u_min, u_max, r, y


def _states_finite(st) -> bool:
    """Whether every float of a controller's ``state(arrays=True)`` is finite."""
    if isinstance(st, np.ndarray):
        return st.dtype.kind != "f" or bool(np.isfinite(st).all())
    if isinstance(st, dict):
        return all(_states_finite(v) for v in st.values())
    if isinstance(st, (list, tuple)):
        return all(_states_finite(v) for v in st)
    return not isinstance(st, float) or bool(np.isfinite(st))


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(controller_case())
def test_command_always_finite_and_limited_and_states_stay_finite(case):
    c, u_min, u_max, r, y = case
    u_start = float(c.state(arrays=True)["_u_last"][0])  # u0, limited
    u = []
    for rk, yk in zip(r, y):
        u.append(c.step(rk, yk))
        # issue 16: a sample outside the range left NaN/inf states and a frozen command
        assert _states_finite(c.state(arrays=True)), c
    u = np.array(u)
    assert np.all(np.isfinite(u))
    assert np.all((u_min <= u) & (u <= u_max))
    # the largest move per sample, from the first command on: exact in floating point
    if c.rate_limit is not None:
        assert np.all(np.abs(np.diff(np.r_[u_start, u])) <= float(c.rate_limit[0]) * c.ts)
    # every invalid sample (NaN, inf, or outside [y_min, y_max]) is held and counted
    lo, hi = float(c.y_min[0]), float(c.y_max[0])
    assert int(c.nan_count[0]) == sum(not (lo <= v <= hi) for v in y)


# ----------------------------------------------------------------- applied command
@pytest.mark.parametrize("name", ADRC)
def test_observer_and_models_see_the_applied_command(name):
    # A limited controller and an unlimited one driven in manual mode with the first's applied
    # commands must end in the same internal state: only the applied command reaches the observer.
    plant = pc.FOPDT(K, T, DELAY)
    limited = factories()[name](u_min=0.0, u_max=0.9)
    # numpy backend: this compares the internal states the controller's own step code leaves
    res = pc.simulate(plant, limited, 30, TS, setpoint=pc.Step(0, 1.0), disturbance=pc.Step(15, -0.5),
                      backend="numpy")
    assert np.any(res.u == 0.9)  # the limit was active
    replay = factories()[name]()
    for k in range(res.t.size):
        replay.set_manual(res.u[k])
        assert replay.step(res.r[k], res.y[k]) == pytest.approx(res.u[k], abs=0)
    s1, s2 = limited.state(), replay.state()
    for key in s1:
        if key.startswith("_sim"):
            assert (s1[key] is None) == (s2[key] is None)
            for kk in s1[key] or {}:
                np.testing.assert_array_equal(s1[key][kk], s2[key][kk])
        elif key not in ("_manual", "_u_manual", "cls", "batch_size"):
            np.testing.assert_array_equal(np.asarray(s1[key]), np.asarray(s2[key]), err_msg=key)


@pytest.mark.parametrize("name", ALL)
def test_limit_hook_couples_the_loops_and_is_what_the_controller_commits(name):
    # Three loops share a budget: the hook scales the limited commands so that sum(u) <= 1.2.
    plant = pc.FOPDT(np.array([K, 1.2 * K, 0.8 * K]), T, DELAY)
    seen = []

    def budget(u_raw, limit):
        u = limit(u_raw)  # the controller's own range limit (u_max = 0.9) first
        seen.append(u_raw.copy())
        total = u.sum()
        return u * (1.2 / total) if total > 1.2 else u

    hooked = factories()[name](u_max=0.9)
    hooked.set_limit_hook(budget)
    res = pc.simulate(plant, hooked, 20, TS, setpoint=1.0)  # auto backend: falls back to numpy
    assert len(seen) == res.t.size
    assert np.all(res.u.sum(axis=1) <= 1.2 * (1 + 1e-12)) and np.all(res.u <= 0.9)
    assert np.any(np.abs(res.u.sum(axis=1) - 1.2) < 1e-9)  # the budget was active
    # the observers and models followed the applied (budgeted) commands: a replay in manual
    # mode with those commands ends in the same state
    replay = factories()[name]()
    replay.reset(batch_size=3)
    for k in range(res.t.size):
        replay.set_manual(res.u[k])
        np.testing.assert_array_equal(replay.step(res.r[k], res.y[k]), res.u[k])
    s1, s2 = hooked.state(), replay.state()
    for key in s1:
        if key.startswith("_sim"):
            for kk in s1[key] or {}:
                np.testing.assert_array_equal(s1[key][kk], s2[key][kk])
        elif key not in ("_manual", "_u_manual", "cls", "batch_size"):
            np.testing.assert_array_equal(np.asarray(s1[key]), np.asarray(s2[key]), err_msg=key)
    with pytest.raises(ValueError, match="limit hook"):
        pc.simulate(plant, hooked, 1, TS, backend="numba")
    # removing the hook gives the plain controller back (on either backend)
    hooked.set_limit_hook(None)
    plain = factories()[name](u_max=0.9)
    np.testing.assert_array_equal(pc.simulate(plant, hooked, 20, TS).u, pc.simulate(plant, plain, 20, TS).u)


def test_limit_hook_must_be_callable():
    with pytest.raises(TypeError, match="hook must be callable"):
        pc.PI(0.3, 0.2, TS).set_limit_hook(1.0)


# ----------------------------------------------------------------- bumpless
class _Naive:
    """Mixin: switch without the bumpless initialisation (what a naive implementation does)."""

    def _bumpless(self, r, y, u):
        return None


def _naive(ctrl):
    cls = type(ctrl)
    # a direct subclass with the same metaclass keeps the instance layout, so __class__ can be swapped
    obj = type(cls)("Naive" + cls.__name__, (cls,), {"_bumpless": _Naive._bumpless})
    ctrl.__class__ = obj
    return ctrl


def _manual_to_auto(ctrl, n_manual=300, n_auto=50):
    plant = pc.FOPDT(K, T, DELAY).discretize(TS)
    us = []
    ctrl.set_manual(0.3)
    for k in range(n_manual + n_auto):
        if k == n_manual:
            ctrl.set_auto()
        u = ctrl.step(1.0, float(plant.output()[0]))  # setpoint 1, process at 0.342: a large error
        us.append(u)
        plant.advance(np.array([u]))
    return np.array(us)


@pytest.mark.parametrize("name", ALL)
def test_bumpless_manual_to_auto(name):
    f = factories()[name]
    u = _manual_to_auto(f())
    jump = abs(u[300] - u[299])
    if name == "PI":
        # PI's integrator tracks the manual command: the proportional kick kp * e remains by design
        # of back-calculation; only check it does not jump by more than that.
        assert jump <= 0.3 * (1.0 - K * 0.3) * (1 + 1e-9)
        return
    naive = _manual_to_auto(_naive(f()))
    naive_jump = abs(naive[300] - naive[299])
    assert naive_jump > 0.1  # the naive switch does kick (wc (r - y) / b0 ~ 0.43)
    assert jump < 1e-3 * naive_jump
    # and no delayed kick on the sample after (only the observer's small correction for y; an order-2
    # ESO also corrects its rate estimate, whose model predicted the acceleration f + b0 u = wc^2 e)
    assert abs(u[301] - u[300]) < (0.1 if "2" in name else 0.05) * naive_jump


@pytest.mark.parametrize("name", ADRC)
def test_bumpless_parameter_change(name):
    def run(ctrl):
        plant = pc.FOPDT(K, T, DELAY).discretize(TS)
        us = []
        for k in range(400):
            if k == 300:
                ctrl.set_params(b0=2 * float(ctrl.b0[0]), wc=0.6)  # retune while running
            u = ctrl.step(1.0 if k < 250 else 1.5, float(plant.output()[0]))
            us.append(u)
            plant.advance(np.array([u]))
        return np.array(us)

    f = factories()[name]
    u = run(f())
    naive = run(_naive(f()))
    jump, naive_jump = abs(u[300] - u[299]), abs(naive[300] - naive[299])
    assert naive_jump > 0.1
    assert jump < 0.02 * naive_jump
    ctrl = f()
    ctrl.set_params(wc=0.5)
    assert float(ctrl.wc[0]) == 0.5
    with pytest.raises(ValueError, match="wc"):
        ctrl.set_params(wc=-1.0)
    assert float(ctrl.wc[0]) == 0.5  # a rejected change leaves the controller as it was
    with pytest.raises(TypeError, match="bogus"):
        ctrl.set_params(bogus=1.0)


# ----------------------------------------------------------------- state, batch, nan
@pytest.mark.parametrize("name", ALL)
def test_state_round_trip_continues_exactly(name):
    plant = pc.FOPDT(K * 1.1, T, DELAY * 1.2)  # mismatched: every internal signal is non-trivial
    f = factories()[name]
    full = pc.simulate(plant, f(u_min=-2, u_max=2), 40, TS, disturbance=pc.Step(20, 0.3))
    first = pc.simulate(plant, f(u_min=-2, u_max=2), 20, TS, disturbance=pc.Step(20, 0.3))
    second = pc.simulate(plant, f(u_min=-2, u_max=2), 40, TS, disturbance=pc.Step(20, 0.3), t_start=20,
                         state=first.final_state)
    np.testing.assert_array_equal(second.u, full.u[200:])
    np.testing.assert_array_equal(second.y, full.y[200:])
    # and the state dict is a copy: stepping the controller does not change a saved state
    c = f()
    c.step(1.0, 0.0)
    st1 = c.state()
    u_a = c.step(1.0, 0.1)
    c.step(1.0, 0.2)
    c.load_state(st1)
    assert c.step(1.0, 0.1) == u_a


@pytest.mark.parametrize("name", ALL)
def test_batch_equals_separate_loops(name):
    plants = pc.FOPDT([1.0, 1.14, 1.3], [2.0, 2.43, 3.0], DELAY)
    f = factories()[name]
    batch = pc.simulate(plants, f(u_min=-3, u_max=3), 20, TS)
    for i in range(3):
        one = pc.simulate(plants[i], f(u_min=-3, u_max=3), 20, TS)
        np.testing.assert_allclose(batch.y[:, i], one.y, rtol=0, atol=1e-12)


def test_batched_parameters():
    b0 = np.array([0.5, 0.94, 1.5])
    batch = pc.simulate(pc.FOPDT(K, T, DELAY), pc.MPADRC(b0, 0.4, 1.3, pc.FOPDT(K, T, DELAY), [1.0, 3.0, 10.0],
                                                         2.0, TS), 20, TS)
    for i, (b, pm) in enumerate(zip(b0, [1.0, 3.0, 10.0])):
        one = pc.simulate(pc.FOPDT(K, T, DELAY), pc.MPADRC(b, 0.4, 1.3, pc.FOPDT(K, T, DELAY), pm, 2.0, TS), 20, TS)
        np.testing.assert_allclose(batch.u[:, i], one.u, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="batch sizes"):
        pc.LADRC([1.0, 2.0], [1.0, 2.0, 3.0], 1.0, TS)


@pytest.mark.parametrize("name", ALL)
def test_non_finite_measurement_holds_last_valid(name):
    f = factories()[name]
    a, b = f(), f()
    ys = [0.0, 0.2, 0.3, np.nan, np.inf, 0.5]
    held = [0.0, 0.2, 0.3, 0.3, 0.3, 0.5]
    ua = [a.step(1.0, v) for v in ys]
    ub = [b.step(1.0, v) for v in held]
    assert ua == ub
    assert int(a.nan_count[0]) == 2


# ----------------------------------------------------------------- validation
def _changed_delay(value):
    # a model whose delay was changed after FOPDT checked it (FOPDT itself refuses such a delay)
    m = pc.FOPDT(1, 1, 0.25)
    m.delay = np.array([value])
    return m


BAD = [
    (lambda: pc.LADRC(0.0, 1, 1, TS), ValueError, "b0"),
    (lambda: pc.LADRC(1, -1, 1, TS), ValueError, "wc"),
    (lambda: pc.LADRC(1, 1, 0, TS), ValueError, "wo"),
    (lambda: pc.LADRC(1, 1, 1, 0.0), ValueError, "ts"),
    (lambda: pc.LADRC(1, 1, 1, -0.1), ValueError, "ts"),
    (lambda: pc.LADRC(1, 1, 1, TS, u_min=1, u_max=0), ValueError, "u_min"),
    (lambda: pc.LADRC(1, 1, 1, TS, rate_limit=0), ValueError, "rate_limit"),
    (lambda: pc.LADRC(1, 1, 1, TS, gain=2), TypeError, "gain"),
    # fractional delays (0.25 s at ts = 0.1) are exact now; negative or non-finite ones name the range
    (lambda: pc.DelayedInputADRC(1, 1, 1, np.nan, 0.1), ValueError, "delay must be finite"),
    (lambda: pc.DelayedInputADRC(1, 1, 1, -0.1, 0.1), ValueError, r"delay must be in \[0, inf\)"),
    (lambda: pc.PADRC(1, 1, 1, _changed_delay(-0.25), 0.1), ValueError, r"model\.delay=-0\.25 .*\[0, inf\)"),
    (lambda: pc.PADRC(1, 1, 1, (1, 1, 1), 0.1), TypeError, "model"),
    (lambda: pc.PADRC(1, 1, 1, pc.FOPDT(1, 1, 1), 0.1, pm=2), TypeError, "pm"),
    (lambda: pc.MPADRC(1, 1, 1, pc.FOPDT(1, 1, 1), 0.5, 1, 0.1), ValueError, r"pm must be in \[1, inf\)"),
    (lambda: pc.MPADRC(1, 1, 1, pc.FOPDT(1, 1, 1), 2, -1, 0.1), ValueError, r"tf must be in \[0, inf\)"),
    (lambda: pc.MPADRC(-1, 1, 1, pc.FOPDT(1, 1, 1), 2, 1, 0.1), ValueError, "b0"),
    (lambda: pc.MPADRC(1, 1, 1, _changed_delay(np.inf), 2, 1, 0.1), ValueError, r"model\.delay=inf .*\[0, inf\)"),
    (lambda: pc.MPADRC(1, 1, 1, pc.FOPDT(1, 1, 1), 2, 1, 0.1, feedback="smith"), ValueError,
     "feedback must be one of 'filtered', 'weighted'"),
    (lambda: pc.MPADRC(1, 1, 1, pc.FOPDT(1, 1, 1), 2, 1, 0.1, Tm=3), TypeError, "Tm"),
    (lambda: pc.MPADRC(1, 1, 1, pc.FOPDT(1, 1, 1), 2, 1, 0.1, speed_scheduled=True, min_speed=0), ValueError,
     "min_speed"),
    (lambda: pc.MPADRC(1, 1, 1, pc.FOPDT(1, 1, 1), 2, 1, 0.1, speed_scheduled="yes"), TypeError,
     "speed_scheduled"),
]


@pytest.mark.parametrize("make,exc,match", BAD)
def test_bad_parameters_name_the_parameter(make, exc, match):
    with pytest.raises(exc, match=match):
        make()


# ----------------------------------------------------------------- registry
def test_registry():
    assert {"pi", "ladrc", "delayed_input_adrc", "padrc", "mpadrc"} <= set(CONTROLLERS)
    c = make_controller("mpadrc", b0=1, wc=1, wo=2, model=pc.FOPDT(1, 1, 1), pm=2, tf=1, ts=0.1,
                        feedback="weighted")
    assert isinstance(c, pc.MPADRC) and c.feedback == "weighted"
    assert isinstance(make_controller("pi", kp=1, ki=0.1, ts=0.1), pc.PI)
    with pytest.raises(ValueError, match="known kinds: .*delayed_input_adrc.*ladrc.*mpadrc.*padrc.*pi"):
        make_controller("smith")
    with pytest.raises(TypeError, match="wx"):
        make_controller("ladrc", b0=1, wc=1, wo=1, ts=0.1, wx=2)
    with pytest.raises(ValueError, match="already registered"):
        register_controller("ladrc", pc.PADRC)
    with pytest.raises(TypeError, match="Controller subclass"):
        register_controller("thing", dict)
