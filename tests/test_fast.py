"""The compiled closed-loop path (papercd.sim.fast) against the numpy engine and python-control.

The numpy engine is the reference: the kernels mirror it operation by
operation, so the records must agree to 1e-12 (they agree bit for bit in
practice). One test checks a compiled loop against an independent model of
the same discrete loop built with python-control. Scenarios are the
paper's (spec: scenarios.md): nominal, mismatch, delay +20 %, with the load
step at the plant input, on shortened horizons to keep the file fast.
"""

from __future__ import annotations

import numpy as np
import pytest

import papercd as pc
from papercd.control.delayed_adrc import DelayedInputADRC
from papercd.control.fuzzy_pid_smith import FuzzyPIDSmith
from papercd.control.ladrc import LADRC
from papercd.control.mpadrc import MPADRC
from papercd.control.padrc import PADRC
from papercd.control.smith_pi import FilteredSmithPI
from papercd.sim import fast

K, T, L = 1.14, 2.43, 8.0
B0 = 2 * K / T
MODEL = pc.FOPDT(K, T, L)
PLANTS = {
    "nominal": pc.FOPDT(K, T, L),
    "mismatch": pc.FOPDT(1.368, 3.159, 7.2),
    "delay+20%": pc.FOPDT(K, T, 9.6),
}
TOL = 1e-12


def _controllers(ts: float, batch: int = 1) -> dict[str, pc.Controller]:
    wc = 0.3 if batch == 1 else np.linspace(0.2, 0.6, batch)
    return {
        "pi": pc.PI(0.133, 0.0547, ts=ts, u_min=-3.0, u_max=3.0),
        "ladrc": LADRC(b0=B0, wc=wc, wo=1.0, ts=ts, u_min=-3.0, u_max=3.0, rate_limit=2.0),
        "delayed": DelayedInputADRC(b0=B0, wc=wc, wo=1.0, delay=8.0, ts=ts),
        "padrc": PADRC(b0=B0, wc=wc, wo=1.6, model=MODEL, ts=ts),
        "mpadrc": MPADRC(b0=B0, wc=wc, wo=1.0, model=MODEL, pm=4.0, tf=8.0, ts=ts, u_max=2.5),
        "mpadrc_weighted": MPADRC(b0=B0, wc=wc, wo=1.0, model=MODEL, pm=4.0, tf=8.0, ts=ts,
                                  feedback="weighted"),
        # Table 1 as printed: unstable (docs/controllers.md); must diverge identically
        "mpadrc_table1": MPADRC(b0=B0, wc=1.96, wo=3.2 * 1.96, model=MODEL, pm=6.58, tf=8.0, ts=ts),
        "smith_pi": FilteredSmithPI(kp=1.0 if batch == 1 else np.linspace(0.5, 1.5, batch), ki=0.41, model=MODEL,
                                    ts=ts, tf=4.0, u_min=-3.0, u_max=3.0),
        # the reference runs the controller's pure-numpy arithmetic (its own per-sample kernels off)
        "fuzzy_pid_smith": FuzzyPIDSmith(kp=2.08, ki=0.55, kd=0.0, model=MODEL, ts=ts, u_max=2.5,
                                         backend="numpy"),
        "fuzzy_pid_smith_exact": FuzzyPIDSmith(kp=2.08 if batch == 1 else np.linspace(1.5, 2.5, batch), ki=0.55,
                                               kd=0.1, model=MODEL, ts=ts, u_max=2.5, fuzzy="exact",
                                               backend="numpy"),
    }


KINDS = list(_controllers(0.1))


def _both(plant, make, t_end, dt, **kw):
    a = pc.simulate(plant, make(), t_end, dt, backend="numpy", **kw)
    b = pc.simulate(plant, make(), t_end, dt, backend="numba", **kw)
    return a, b


def _same(a, b):
    for name in ("y", "u"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape
        fin = np.isfinite(x)
        assert np.array_equal(fin, np.isfinite(y)), name
        assert np.all(np.abs(x[fin] - y[fin]) <= TOL * np.maximum(1.0, np.abs(x[fin]))), name
    assert np.array_equal(np.atleast_1d(a.nan_count), np.atleast_1d(b.nan_count))


@pytest.mark.parametrize("case", list(PLANTS))
@pytest.mark.parametrize("kind", KINDS)
def test_paper_scenarios_match_numpy(kind, case):
    # the paper's protocol shortened: unit step, -0.5 load step at the input, dt = 0.01
    a, b = _both(PLANTS[case], lambda: _controllers(0.01)[kind], 40.0, 0.01, disturbance=pc.Step(20.0, -0.5))
    _same(a, b)


@pytest.mark.parametrize("kind", KINDS)
def test_batch_signals_limits_and_sample_time(kind):
    # batch of 70 (more than one block, a partial last block), per-loop plants with fractional
    # and different delays, per-loop setpoint and disturbance arrays, noise with dropouts,
    # output disturbance, controller ts = 5 dt
    n_b = 70
    dt, t_end = 0.02, 30.0
    n = int(round(t_end / dt)) + 1
    plant = pc.FOPDT(np.linspace(1.0, 1.4, n_b), np.linspace(2.0, 3.0, n_b), np.linspace(6.93, 9.61, n_b))
    rng = np.random.default_rng(1)
    noise = 0.01 * rng.standard_normal((n, n_b))
    noise[rng.random((n, n_b)) < 0.01] = np.nan  # sensor dropouts
    setpoint = np.where(np.arange(n)[:, None] * dt >= 1.0, np.linspace(0.5, 1.5, n_b)[None, :], 0.0)
    kw = dict(setpoint=setpoint, disturbance=pc.Step(15.0, np.linspace(-0.6, 0.2, n_b)),
              output_disturbance=pc.Sine(0.05, 7.0), noise=noise)
    a, b = _both(plant, lambda: _controllers(0.1, n_b)[kind], t_end, dt, **kw)
    _same(a, b)
    assert np.atleast_1d(a.nan_count).sum() > 0


@pytest.mark.parametrize("kind", ["pi", "mpadrc", "smith_pi"])
def test_read_only_signals(kind):
    # the kernels index their four signals as one tuple, which needs one array type: a
    # read-only setpoint and noise (e.g. memory-mapped data) next to writeable internal ones
    n_b, dt, t_end = 3, 0.05, 20.0
    n = int(round(t_end / dt)) + 1
    setpoint = np.ones((n, n_b))
    noise = 0.01 * np.random.default_rng(2).standard_normal((n, n_b))
    for a in (setpoint, noise):
        a.setflags(write=False)
    a, b = _both(pc.FOPDT(K, T, L), lambda: _controllers(0.05, n_b)[kind], t_end, dt, setpoint=setpoint,
                 noise=noise, disturbance=pc.Step(10.0, -0.5))
    _same(a, b)


@pytest.mark.parametrize("kind", ["pi", "ladrc", "delayed", "padrc", "mpadrc", "mpadrc_weighted", "smith_pi",
                                  "fuzzy_pid_smith"])
def test_state_continues_across_backends(kind):
    # one run of 30 s equals 12 s compiled + 18 s numpy, and 12 s numpy + 18 s compiled
    plant = PLANTS["mismatch"]
    nz = pc.WhiteNoise(0.01, seed=3).sample(0.01 * np.arange(3001))
    d = pc.Step(15.0, -0.5)
    full = pc.simulate(plant, _controllers(0.05)[kind], 30.0, 0.01, backend="numpy", disturbance=d, noise=nz)
    for first, second in (("numba", "numpy"), ("numpy", "numba")):
        c = _controllers(0.05)[kind]
        h1 = pc.simulate(plant, c, 12.0, 0.01, backend=first, disturbance=d, noise=nz[:1201])
        h2 = pc.simulate(plant, c, 30.0, 0.01, t_start=12.0, state=h1.final_state, backend=second,
                         disturbance=d, noise=nz[1200:])
        y = np.concatenate([h1.y[:-1], h2.y])
        u = np.concatenate([h1.u[:-1], h2.u])
        assert np.max(np.abs(y - full.y)) <= TOL
        assert np.max(np.abs(u - full.u)) <= TOL


@pytest.mark.parametrize("kind", ["pi", "ladrc", "delayed", "padrc", "mpadrc", "mpadrc_weighted", "smith_pi",
                                  "fuzzy_pid_smith"])
def test_final_state_and_controller_match_numpy(kind):
    # every state attribute, including those a reading does not use (weighted M-PADRC's _xd)
    a_c = _controllers(0.1)[kind]
    b_c = _controllers(0.1)[kind]
    pc.simulate(PLANTS["nominal"], a_c, 20.0, 0.01, backend="numpy")
    res = pc.simulate(PLANTS["nominal"], b_c, 20.0, 0.01, backend="numba")
    st_a, st_b = a_c.state(), b_c.state()
    assert st_a.keys() == st_b.keys()
    for key in st_a:
        va, vb = st_a[key], st_b[key]
        if isinstance(va, dict):  # internal model simulators
            for kk in va:
                assert np.array_equal(np.asarray(va[kk]), np.asarray(vb[kk])), (key, kk)
        elif isinstance(va, np.ndarray) or np.ndim(va):
            assert np.array_equal(np.asarray(va), np.asarray(vb)), key
        else:
            assert va == vb, key
    assert set(res.final_state) == {"plant", "controller", "u", "phase"}


def test_matches_python_control_discrete_loop():
    """Independent reference: LADRC + FOPDT as python-control discrete LTI systems.

    The plant is the exact ZOH lag with the dead time as a z^-n shift chain
    (n = l / dt = 80 at dt = 0.1), the controller its own discrete linear form;
    the closed loop is solved by ``control.forced_response``.
    """
    import control as ct

    dt, n_d = 0.1, 80
    c = LADRC(b0=B0, wc=0.3, wo=1.0, ts=dt)
    phi = np.exp(-dt / T)
    lag = ct.ss([[phi]], [[K * (1 - phi)]], [[1.0]], [[0.0]], dt)
    shift = ct.ss(np.eye(n_d, k=-1), np.eye(n_d, 1), np.eye(1, n_d, n_d - 1), [[0.0]], dt)
    plant = ct.series(shift, lag)  # y[k] = lag(u[k - n])
    ctrl = c.linear_form().discrete  # inputs r, y; output u
    ctrl_io = ct.ss(ctrl.A, ctrl.B, ctrl.C, ctrl.D, dt, inputs=["r", "y"], outputs=["u"], name="c")
    plant_io = ct.ss(plant.A, plant.B, plant.C, plant.D, dt, inputs=["u"], outputs=["y"], name="p")
    loop = ct.interconnect([ctrl_io, plant_io], inputs=["r"], outputs=["y", "u"])
    t = dt * np.arange(601)
    ref = ct.forced_response(loop, t, np.ones_like(t))
    # the controller's first sample initialises the observer from y(0) = 0 (bumpless start),
    # which the zero initial state of the linear form reproduces
    res = pc.simulate(pc.FOPDT(K, T, L), c, 60.0, dt, backend="numba")
    assert np.max(np.abs(res.y - ref.outputs[0])) < 1e-9
    assert np.max(np.abs(res.u - ref.outputs[1])) < 1e-9


def test_auto_uses_numba_and_falls_back():
    calls = []
    orig = fast.run_prefix

    def spy(*a, **k):
        calls.append(1)
        return orig(*a, **k)

    fast.run_prefix = spy
    try:
        pc.simulate(PLANTS["nominal"], pc.PI(0.1, 0.05, ts=0.1), 5.0, 0.1)
        assert calls == [1]
        # an unsupported loop on a time-varying speed (sim/fast_transport.py compiles the others):
        # a controller with a joint limit hook runs on numpy, same answer as backend="numpy"
        speed = lambda t: np.where(t < 2.0, 1.0, 0.9)  # noqa: E731

        def hooked():
            c = pc.PI(0.1, 0.05, ts=0.1)
            c.set_limit_hook(lambda u, limit: np.minimum(limit(u), 0.3))
            return c

        a = pc.simulate(PLANTS["nominal"], hooked(), 5.0, 0.1, speed=speed)
        b = pc.simulate(PLANTS["nominal"], hooked(), 5.0, 0.1, speed=speed, backend="numpy")
        assert calls == [1]  # fast.run_prefix is not called for it
        assert np.array_equal(a.y, b.y)
        assert np.max(a.u) == 0.3  # the hook acted
    finally:
        fast.run_prefix = orig


def test_constant_speed_runs_compiled():
    # a constant relative speed is a scaled delay: compiled, and equal to numpy
    a, b = _both(PLANTS["nominal"], lambda: _controllers(0.01)["mpadrc"], 20.0, 0.01, speed=0.9)
    _same(a, b)


def test_backend_errors(monkeypatch):
    plant, c = PLANTS["nominal"], pc.PI(0.1, 0.05, ts=0.1)
    with pytest.raises(ValueError, match="backend must be"):
        pc.simulate(plant, c, 1.0, 0.1, backend="cuda")
    c.set_manual(0.5)
    with pytest.raises(ValueError, match="manual"):
        pc.simulate(plant, c, 1.0, 0.1, backend="numba")
    monkeypatch.setattr(fast, "_HAVE_NUMBA", False)
    with pytest.raises(ImportError, match=r"pip install \"\.\[fast\]\" in the source folder"):
        pc.simulate(plant, pc.PI(0.1, 0.05, ts=0.1), 1.0, 0.1, backend="numba")
    # auto without numba: the numpy path
    res = pc.simulate(plant, pc.PI(0.1, 0.05, ts=0.1), 1.0, 0.1)
    assert np.all(np.isfinite(res.y))


def test_fuzzy_exact_inference_runs_compiled(monkeypatch):
    # the exact centroid is compiled too (papercd.control.fuzzy.infer_one), the same bits as numpy's
    c = FuzzyPIDSmith(kp=1.0, ki=0.4, kd=0.0, model=MODEL, ts=0.1, fuzzy="exact")
    assert fast.unsupported_reason(PLANTS["nominal"].discretize(0.1), c) is None
    calls = []
    orig = fast._smith_kernel

    def spy(*a):
        calls.append(a[3])  # the kernel's `fuzzy` flag
        return orig(*a)

    monkeypatch.setattr(fast, "_smith_kernel", spy)
    make = lambda: FuzzyPIDSmith(kp=[2.08, 1.0], ki=0.55, kd=0.2, model=MODEL, ts=0.05, u_min=-0.5,  # noqa: E731
                                 u_max=1.8, fuzzy="exact", backend="numpy")
    noise = 0.01 * np.random.default_rng(3).standard_normal((6001, 2))
    a, b = _both(PLANTS["mismatch"], make, 60.0, 0.01, disturbance=pc.Step(30.0, -0.5), noise=noise)
    assert calls == [True]
    np.testing.assert_array_equal(a.y, b.y)
    np.testing.assert_array_equal(a.u, b.u)


def test_subclass_is_not_compiled():
    class MyPI(pc.PI):
        def _commit(self, u):
            super()._commit(u)

    assert fast.unsupported_reason(PLANTS["nominal"].discretize(0.1), MyPI(0.1, 0.05, ts=0.1)) is not None
