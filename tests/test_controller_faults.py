"""A controller never freezes silently (issue 16): invalid measurements are held, faulted states recovered.

* a measurement outside the physical range ``[y_min, y_max]`` (default
  ``+/- sqrt(DBL_MAX)``) is invalid like a NaN: held, counted in
  ``nan_count``; the issue's reproducers (a sample of DBL_MAX into LADRC,
  3e307 into FuzzyPIDSmith, a 1e300 spike into the filtered M-PADRC) froze
  the command before;
* a loop whose states become non-finite is re-initialised from the last valid
  measurement and the applied command, counted in ``recovery_count`` (on the
  controller and in ``SimResult``), and the next command continues bumplessly;
* the compiled path does both bit for bit as numpy does (constant speed and
  the varying-speed kernels).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import papercd as pc
from papercd._validation import MAX_ABS

DBL_MAX = 1.7976931348623157e308
K, T = 1.14, 2.43
MODEL = pc.FOPDT(K, T, 0.5)
B0 = 2 * K / T


def _kinds(**kw):
    """One stable constructor per controller class (and M-PADRC reading), with extra keyword arguments."""
    return {
        "PI": lambda **k: pc.PI(0.3, 0.2, 0.1, **kw, **k),
        "LADRC": lambda **k: pc.LADRC(B0, 0.4, 1.3, 0.1, **kw, **k),
        "DelayedInputADRC": lambda **k: pc.DelayedInputADRC(B0, 0.4, 1.3, 0.5, 0.1, **kw, **k),
        "PADRC": lambda **k: pc.PADRC(B0, 0.4, 1.3, MODEL, 0.1, **kw, **k),
        "MPADRC-filtered": lambda **k: pc.MPADRC(B0, 0.4, 1.3, MODEL, 3.0, 2.0, 0.1, **kw, **k),
        "MPADRC-weighted": lambda **k: pc.MPADRC(B0, 0.4, 1.3, MODEL, 3.0, 2.0, 0.1, feedback="weighted", **kw, **k),
        "FilteredSmithPI": lambda **k: pc.FilteredSmithPI(1.0, 0.41, MODEL, 0.1, 1.0, **kw, **k),
        "FuzzyPIDSmith": lambda **k: pc.FuzzyPIDSmith(1.0, 0.4, 0.05, MODEL, 0.1, **kw, **k),
        "LADRC2": lambda **k: pc.LADRC2(B0, 0.4, 1.3, 0.1, **kw, **k),
        "NLADRC": lambda **k: pc.NLADRC(B0, 0.4, 1.3, 0.1, **kw, **k),
        "PNLADRC": lambda **k: pc.PNLADRC(B0, 0.4, 1.3, MODEL, 0.1, td=True, **kw, **k),
    }


KINDS = list(_kinds())
#: the order-n ESO family (LADRC2, NLADRC, PNLADRC): its kernel leaves a faulted run to numpy
ESO_KINDS = ("LADRC2", "NLADRC", "PNLADRC")


def _bits(a):
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


def _floats_of(state):
    """Every float a JSON state holds (array data and numbers; the strings 'nan'/'inf' stand for non-finite ones)."""
    if isinstance(state, dict):
        if set(state) == {"dtype", "shape", "data"}:
            return [float(v) if not isinstance(v, bool) else 0.0 for v in state["data"]]
        return [x for v in state.values() for x in _floats_of(v)]
    if isinstance(state, list):
        return [x for v in state for x in _floats_of(v)]
    if isinstance(state, str) and state in ("nan", "inf", "-inf"):
        return [float(state)]
    if isinstance(state, float):
        return [state]
    return []


def _states_finite(c) -> bool:
    return all(math.isfinite(v) for v in _floats_of(c.state()))


# ----------------------------------------------------------------- the reproducers
def test_ladrc_fed_dbl_max_holds_the_sample_and_keeps_controlling():
    # before: the states went inf, u stuck at 6.2e307 for ever with nan_count 0
    c, twin = pc.LADRC(1.0, 1.0, 6.0, 0.001), pc.LADRC(1.0, 1.0, 6.0, 0.001)
    ys = 0.5 * np.sin(0.01 * np.arange(300))
    u = [c.step(0.0, DBL_MAX)] + [c.step(0.0, y) for y in ys]
    ref = [twin.step(0.0, 0.0)] + [twin.step(0.0, y) for y in ys]  # 0: the hold value before any valid sample
    assert u == ref
    assert int(c.nan_count[0]) == 1 and int(c.recovery_count[0]) == 0
    assert np.ptp(u[1:]) > 0.1 and np.all(np.abs(u) < 10)  # it controls: no frozen command
    assert _states_finite(c)


def test_fuzzy_pid_smith_fed_3e307_holds_the_sample():
    # before: every later command was 0.0, recoverable only by reset()
    make = lambda: pc.FuzzyPIDSmith(1.0, 0.4, 0.0, pc.FOPDT(1, 1, 0), 0.1)  # noqa: E731
    c, twin = make(), make()
    ys = 0.2 + 0.1 * np.cos(0.05 * np.arange(200))
    u = [c.step(0.0, 3e307)] + [c.step(0.0, y) for y in ys]
    ref = [twin.step(0.0, 0.0)] + [twin.step(0.0, y) for y in ys]
    assert u == ref
    assert int(c.nan_count[0]) == 1
    assert np.ptp(u[1:]) > 1e-3 and all(v != 0.0 for v in u[1:])


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_a_spike_is_held_like_a_dropout_and_the_loop_settles(backend):
    # issue 16: one finite spike of 1e300 kept the filtered M-PADRC out of a 2 % band for 1413 s
    plant = pc.FOPDT(K, T, 8.0)
    make = lambda: pc.MPADRC(B0, 0.3, 1.0, pc.FOPDT(K, T, 8.0), 4.0, 8.0, 0.1)  # noqa: E731
    n = 3001
    spike, dropout = np.zeros(n), np.zeros(n)
    spike[1500], dropout[1500] = 1e300, np.nan
    a = pc.simulate(plant, make(), 300.0, 0.1, noise=spike, backend=backend)
    b = pc.simulate(plant, make(), 300.0, 0.1, noise=dropout, backend=backend)
    assert np.array_equal(_bits(a.u), _bits(b.u))  # the spike is held exactly as a NaN is
    assert a.nan_count == 1 and a.recovery_count == 0
    clean = pc.simulate(plant, make(), 300.0, 0.1, backend=backend)
    late = a.t >= 200.0
    assert np.max(np.abs(a.y[late] - clean.y[late])) < 0.02  # back in the 2 % band well before 200 s


@pytest.mark.parametrize("name", KINDS)
def test_physical_range_holds_a_finite_spike_like_a_nan(name):
    # a basis-weight deviation sensor reads [-10, 10]: 1e3 is a fault, not a measurement
    f = _kinds(y_min=-10.0, y_max=10.0)[name]
    a, b = f(), f()
    ys = [0.0, 0.2, 0.3, 1e3, -11.0, 0.5, 10.0, -10.0]
    held = [0.0, 0.2, 0.3, 0.3, 0.3, 0.5, 10.0, -10.0]
    assert [a.step(1.0, v) for v in ys] == [b.step(1.0, v) for v in held]
    assert int(a.nan_count[0]) == 2 and int(b.nan_count[0]) == 0
    with pytest.raises(ValueError, match=r"y_min must be < y_max"):
        _kinds(y_min=1.0, y_max=1.0)[name]()


def test_default_range_is_sqrt_dbl_max_and_a_setpoint_outside_is_refused():
    c = pc.PI(0.3, 0.2, 0.1)
    assert float(c.y_max[0]) == MAX_ABS == math.sqrt(DBL_MAX) and float(c.y_min[0]) == -MAX_ABS
    c.step(1.0, MAX_ABS)  # the bound itself is a valid measurement
    c.step(1.0, -MAX_ABS)
    assert int(c.nan_count[0]) == 0
    c.step(1.0, np.nextafter(MAX_ABS, np.inf))
    assert int(c.nan_count[0]) == 1
    with pytest.raises(ValueError, match=r"setpoint 20.0 .*outside the controller's measurement range \[y_min, y_max\]"):
        pc.simulate(pc.FOPDT(1, 1, 0), pc.PI(0.3, 0.2, 0.1, y_min=0.0, y_max=10.0), 1.0, 0.1, setpoint=20.0)
    # step() holds such a setpoint (the last valid one, 0 clipped into the range before any)
    c = pc.PI(1.0, 0.0, 0.1, y_min=0.0, y_max=10.0)
    assert c.step(20.0, 1.0) == c.step(0.0, 1.0) == pytest.approx(-1.0)


def test_the_range_comes_from_a_configuration():
    from papercd.app.config import build_simulation

    cfg = {"simulation": {"t_end": 1.0, "dt": 0.1}, "plant": {"gain": 1.0, "time_constant": 1.0, "delay": 0.0},
           "controller": {"kind": "pi", "ts": 0.1, "kp": 0.3, "ki": 0.1, "y_min": -5.0, "y_max": [5.0, 6.0]}}
    c = build_simulation(cfg)["controller"]
    assert float(c.y_min[0]) == -5.0 and c.y_max.tolist() == [5.0, 6.0] and c.batch_size == 2


# ----------------------------------------------------------------- non-finite states: detected, recovered
def _corrupt(c, name):
    # what an overflow leaves (set directly: load_state refuses a non-finite state)
    if name == "PI":
        c.integral[:] = np.inf
    elif name in ("FilteredSmithPI", "FuzzyPIDSmith"):
        c._smith.delayed.x[:] = np.nan
    else:
        c._xp2[:] = np.nan


@pytest.mark.parametrize("name", KINDS)
def test_a_nonfinite_state_is_detected_and_the_loop_restarts_bumplessly(name):
    c = _kinds(u_min=-5.0, u_max=5.0)[name]()
    plant = MODEL.discretize(0.1)
    for _ in range(40):
        u = c.step(1.0, float(plant.output()[0]))
        plant.advance(np.array([u]))
    _corrupt(c, name)
    y = float(plant.output()[0])
    held = c.step(1.0, y)
    assert held == u  # the faulted sample holds the last command
    assert int(c.recovery_count[0]) == 1 and int(c.nan_count[0]) == 0
    assert _states_finite(c)
    # bumpless: with the same measurement and setpoint the next command continues from the held one
    nxt = c.step(1.0, y)
    assert abs(nxt - held) < 0.05
    us = []
    for _ in range(300):
        plant.advance(np.array([nxt]))
        nxt = c.step(1.0, float(plant.output()[0]))
        us.append(nxt)
    assert int(c.recovery_count[0]) == 1  # once
    # and it controls again (towards the setpoint; the second-order ESO of LADRC2 settles slower)
    assert abs(float(plant.output()[0]) - 1.0) < max(0.05, 0.5 * abs(y - 1.0))
    assert np.ptp(us) > 0.01


def _overflow_case(name):
    """A loop whose arithmetic overflows on two opposite in-range spikes of the measurement (huge gains)."""
    big = 1.3e154
    lim = dict(u_min=-5.0, u_max=5.0)
    cases = {
        "PI": lambda: pc.PI(big, 0.1, 0.1, **lim),
        "LADRC": lambda: pc.LADRC(1e-154, 1.0, 100.0, 0.1, **lim),
        "DelayedInputADRC": lambda: pc.DelayedInputADRC(1e-154, 1.0, 100.0, 0.5, 0.1, **lim),
        "PADRC": lambda: pc.PADRC(1e-154, 1.0, 100.0, MODEL, 0.1, **lim),
        "MPADRC-filtered": lambda: pc.MPADRC(1e-154, 1.0, 100.0, MODEL, 3.0, 0.0, 0.1, **lim),  # tf = 0: unfiltered
        "MPADRC-weighted": lambda: pc.MPADRC(1e-154, 1.0, 100.0, MODEL, 3.0, 2.0, 0.1, feedback="weighted", **lim),
        "FilteredSmithPI": lambda: pc.FilteredSmithPI(big, 0.1, MODEL, 0.1, 0.0, **lim),
        "FuzzyPIDSmith": lambda: pc.FuzzyPIDSmith(big, 0.1, 0.0, MODEL, 0.1, backend="numpy", sp=0, si=0, sd=0,
                                                  **lim),
        "LADRC2": lambda: pc.LADRC2(1e-154, 1.0, 100.0, 0.1, **lim),
        "NLADRC": lambda: pc.NLADRC(1e-154, 1.0, 100.0, 0.1, **lim),
        "PNLADRC": lambda: pc.PNLADRC(1e-154, 1.0, 100.0, MODEL, 0.1, **lim),
    }
    return cases[name]


@pytest.mark.parametrize("name", KINDS)
@pytest.mark.parametrize("speed", [None, "ramp"])
def test_recovery_is_the_same_on_both_backends(name, speed):
    if speed == "ramp" and name in ESO_KINDS:
        speed = None  # their compiled kernel runs at constant speed only (a varying one runs on numpy)
    make = _overflow_case(name)
    n = 401
    noise = np.zeros((n, 3))
    noise[100:102, 0] = [1.3e154, -1.3e154]  # loop 0 overflows (twice), loop 1 gets a dropout, loop 2 nothing
    noise[250:252, 0] = [-1.3e154, 1.3e154]
    noise[150, 1] = np.nan
    kw = dict(noise=noise, disturbance=pc.Step(10.0, -0.2))
    if speed == "ramp":
        kw["speed"] = lambda t: 1.0 - 0.1 * np.clip((t - 5.0) / 10.0, 0.0, 1.0)
    plant = pc.FOPDT([K, 1.1 * K, 0.9 * K], T, 0.55)
    a = pc.simulate(plant, make(), 40.0, 0.1, backend="numpy", **kw)
    b = pc.simulate(plant, make(), 40.0, 0.1, backend="numba", **kw)
    # Han's fal multiplies a small error by delta^(alpha - 1) > 1: with 1 / b0 = 1e154 the law of the
    # healthy loops overflows once too (and they recover); the linear laws stay finite there
    healthy = [1, 1] if name in ("NLADRC", "PNLADRC") else [0, 0]
    assert a.recovery_count.tolist()[0] >= 1 and a.recovery_count.tolist()[1:] == healthy
    assert a.nan_count.tolist() == [0, 1, 0]
    assert np.isfinite(a.u).all() and np.all(np.abs(a.u) <= 5.0)
    for name_ in ("y", "u"):
        assert np.array_equal(_bits(getattr(a, name_)), _bits(getattr(b, name_))), name_
    assert a.recovery_count.tolist() == b.recovery_count.tolist()
    assert a.nan_count.tolist() == b.nan_count.tolist()
    sa, sb = a.final_state["controller"], b.final_state["controller"]
    _equal(sa, sb)
    # the recovered loop's controller continues from finite states
    c = make()
    c.reset(batch_size=3)
    c.load_state(sa)
    assert _states_finite(c)


def _equal(a, b, path="state"):
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _equal(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _equal(x, y, f"{path}[{i}]")
    elif isinstance(a, np.ndarray):
        assert a.shape == np.shape(b) and np.array_equal(a.view(np.int64) if a.dtype == float else a,
                                                         np.asarray(b).view(np.int64) if a.dtype == float else b), path
    else:
        assert a == b, (path, a, b)


def test_simulate_reports_recoveries_per_loop():
    res = pc.simulate(pc.FOPDT([K, K], T, 0.5), _overflow_case("PI")(), 30.0, 0.1,
                      noise=np.column_stack([np.r_[np.zeros(100), 1.3e154, -1.3e154, np.zeros(199)], np.zeros(301)]))
    assert res.recovery_count.tolist()[1] == 0 and res.recovery_count.tolist()[0] >= 1
    one = res.loop(0)
    assert one.recovery_count == res.recovery_count.tolist()[0]


# ----------------------------------------------------------------- a new class gets all this without code
class _Watch(pc.Controller):
    """``u = kp (r - y)`` with a monitor state, the energy ``sum y^2``, that is not in the command."""

    param_names = ("kp",)
    state_names = ("_energy", "_samples", "_seen")

    def __init__(self, kp, ts, **kw):
        super().__init__(ts, **kw)
        self.kp = np.atleast_1d(np.asarray(kp, dtype=float))
        self._finish_init()

    def _reset_states(self, batch_size):
        self._energy, self._samples, self._seen = np.zeros(batch_size), 0, False

    def _control(self, r, y):
        self._y = y
        return self.kp * (r - y)

    def _commit(self, u):
        self._energy = self._energy + self._y * self._y
        self._samples += 1
        self._seen = True

    def _bumpless(self, r, y, u):
        self._energy = np.zeros(self.batch_size)

    def linear_form(self, index=0):
        import control as ct

        kp = float(self.kp[index if self.kp.size > 1 else 0])
        d = [[kp, -kp]]
        return pc.control.base.LinearForm(ct.ss(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)), d),
                                          ct.ss(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)), d, self.ts))


def test_a_new_class_is_checked_and_recovered_without_code_of_its_own():
    import json

    c = _Watch([0.5, 0.5], 0.1, u_min=-1.0, u_max=1.0)
    for y in ([0.1, 0.2], [1e154, 0.3], [1e154, 0.1]):  # loop 0's energy overflows; its command stays finite
        c.step(0.0, np.array(y))
    assert c.recovery_count.tolist() == [1, 0]  # the default fault check adds every (B,) float state
    assert c._energy.tolist() == [0.0, 0.2**2 + 0.3**2 + 0.1**2]  # loop 1 kept its state
    # state(): kinds inferred from the attributes (an int count, a bool) and checked on load
    st = json.loads(json.dumps(c.state(), allow_nan=False))
    twin = _Watch([0.5, 0.5], 0.1, u_min=-1.0, u_max=1.0)
    twin.load_state(st)
    assert twin.state() == c.state()
    with pytest.raises(ValueError, match=r"state entry '_samples' must be an integer >= 0"):
        twin.load_state({**st, "_samples": -1})
    with pytest.raises(ValueError, match=r"state entry '_seen' must be true or false"):
        twin.load_state({**st, "_seen": 1})
