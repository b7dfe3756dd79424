"""The compiled kernel of LADRC2 / NLADRC / PNLADRC (papercd.sim.fast_eso) against the numpy classes, bit for bit.

The records (``y``, ``u``, the observer's rows), the hold counts, the final
state and the controller objects after a run must be the same bits on both
backends, for every variant the one kernel runs: ESO order 1 and 2, the three
discretisations, ``fal`` and linear corrections and laws, the tracking
differentiator, the Smith predictor; with limits, a rate limit, NaN
measurements, per-loop plants with fractional delays and a controller sample
time of several steps. Short horizons keep the file fast (one kernel compile).
"""

from __future__ import annotations

import numpy as np
import pytest

import papercd as pc
from papercd.sim import fast

K, T, L = 1.14, 2.43, 8.0
PLANT = pc.FOPDT(K, T, L)
MODEL = pc.FOPDT(1.3, 2.8, 8.0)  # a mismatched internal model: the Smith correction is not zero


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


VARIANTS = {
    "ladrc2": lambda wc: pc.LADRC2(0.06, wc, 1.0, 0.1, u_min=-3.0, u_max=3.0, rate_limit=2.0, u0=-0.0),
    "ladrc2-predictive": lambda wc: pc.LADRC2(0.06, wc, 1.0, 0.1, discretization="predictive"),
    "ladrc2-euler": lambda wc: pc.LADRC2(0.06, wc, 1.0, 0.1, discretization="euler", u_max=0.0),
    "nladrc": lambda wc: pc.NLADRC(0.94, wc, 1.0, 0.1, delta=0.1),
    "nladrc-current-td": lambda wc: pc.NLADRC(0.94, wc, 1.0, 0.1, delta=0.1, td=True, discretization="current",
                                              u0=0.3),
    "nladrc2-td": lambda wc: pc.NLADRC(0.06, wc, 1.0, 0.1, order=2, delta=0.1, td=True, h0=0.3, u_max=2.5,
                                       rate_limit=1.0),
    "pnladrc": lambda wc: pc.PNLADRC(0.94, wc, 1.0, MODEL, 0.1, delta=0.2, discretization="predictive"),
    "pnladrc2-euler": lambda wc: pc.PNLADRC(0.06, wc, 1.0, MODEL, 0.1, order=2, delta=0.2, alpha_law=(1.0, 1.0)),
}


def _same(a: pc.SimResult, b: pc.SimResult) -> None:
    for name in ("y", "u"):
        assert np.array_equal(_bits(getattr(a, name)), _bits(getattr(b, name))), name
    assert np.array_equal(_bits(a.observer.values), _bits(b.observer.values))
    assert np.array_equal(np.atleast_1d(a.nan_count), np.atleast_1d(b.nan_count))


def _same_state(sa: dict, sb: dict) -> None:
    assert sa.keys() == sb.keys()
    for key in sa:
        va, vb = sa[key], sb[key]
        if isinstance(va, dict):
            _same_state(va, vb)
        elif isinstance(va, np.ndarray) or np.ndim(va):
            assert np.array_equal(_bits(np.asarray(va, dtype=float)), _bits(np.asarray(vb, dtype=float))), key
        else:
            assert va == vb, key


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_variant_matches_numpy_bit_for_bit(variant):
    # unit step, load step at the input, output disturbance, noise with dropouts; ts = 2 dt
    dt, t_end = 0.05, 30.0
    n = int(round(t_end / dt)) + 1
    noise = 0.01 * np.random.default_rng(4).standard_normal(n)
    noise[::37] = np.nan
    kw = dict(disturbance=pc.Step(15.0, -0.5), output_disturbance=pc.Sine(0.02, 9.0), noise=noise, observer=True)
    ca, cb = VARIANTS[variant](0.3), VARIANTS[variant](0.3)
    a = pc.simulate(PLANT, ca, t_end, dt, backend="numpy", **kw)
    b = pc.simulate(PLANT, cb, t_end, dt, backend="numba", **kw)
    _same(a, b)
    assert int(np.sum(a.nan_count)) > 0
    _same_state(a.final_state, b.final_state)
    _same_state(ca.state(), cb.state())
    assert np.array_equal(_bits(ca.observer_record()), _bits(cb.observer_record()))


@pytest.mark.parametrize("variant", ["ladrc2", "nladrc2-td", "pnladrc"])
def test_batch_of_per_loop_plants_and_signals(variant):
    # 5 loops with their own gains, fractional and different delays, setpoints and loads; ts = 5 dt
    nb, dt, t_end = 5, 0.02, 12.0
    n = int(round(t_end / dt)) + 1
    plant = pc.FOPDT(np.linspace(1.0, 1.4, nb), np.linspace(2.0, 3.0, nb), np.linspace(6.93, 9.61, nb))
    setpoint = np.where(np.arange(n)[:, None] * dt >= 1.0, np.linspace(-0.5, 1.5, nb)[None, :], 0.0)
    kw = dict(setpoint=setpoint, disturbance=pc.Step(6.0, np.linspace(-0.6, 0.2, nb)), observer=True)
    wc = np.linspace(0.2, 0.5, nb)
    a = pc.simulate(plant, VARIANTS[variant](wc), t_end, dt, backend="numpy", **kw)
    b = pc.simulate(plant, VARIANTS[variant](wc), t_end, dt, backend="numba", **kw)
    _same(a, b)


@pytest.mark.parametrize("variant", ["nladrc-current-td", "pnladrc"])
def test_state_continues_across_backends(variant):
    # one 20 s run equals 8 s on one backend continued for 12 s on the other, both ways
    d = pc.Step(10.0, -0.5)
    full = pc.simulate(PLANT, VARIANTS[variant](0.3), 20.0, 0.05, backend="numpy", disturbance=d)
    for first, second in (("numba", "numpy"), ("numpy", "numba")):
        c = VARIANTS[variant](0.3)
        h1 = pc.simulate(PLANT, c, 8.0, 0.05, backend=first, disturbance=d)
        h2 = pc.simulate(PLANT, c, 20.0, 0.05, t_start=8.0, state=h1.final_state, backend=second, disturbance=d)
        assert np.array_equal(_bits(np.concatenate([h1.u[:-1], h2.u])), _bits(full.u))
        assert np.array_equal(_bits(np.concatenate([h1.y[:-1], h2.y])), _bits(full.y))


def test_runs_compiled_and_records_without_the_observer():
    calls = []
    orig = fast.run_prefix

    def spy(*a, **k):
        calls.append("obs_rec" in k)
        return orig(*a, **k)

    fast.run_prefix = spy
    try:
        res = pc.simulate(PLANT, pc.NLADRC(0.94, 0.3, 1.0, 0.1), 5.0, 0.1)
        res_obs = pc.simulate(PLANT, pc.LADRC2(0.06, 0.3, 1.0, 0.1), 5.0, 0.1, observer=True)
    finally:
        fast.run_prefix = orig
    assert calls == [False, True]
    assert res.observer is None and res_obs.observer is not None
    assert fast.unsupported_reason(PLANT.discretize(0.1), pc.PNLADRC(0.94, 0.3, 1.0, MODEL, 0.1),
                                   observer=True) is None


FIRST_ORDER = {
    "ladrc": lambda: pc.LADRC(2 * K / T, 0.3, 1.0, 0.1, u_max=2.0, rate_limit=1.0),
    "delayed": lambda: pc.DelayedInputADRC(2 * K / T, 0.3, 1.0, 8.0, 0.1),
    "padrc": lambda: pc.PADRC(2 * K / T, 0.5, 1.6, MODEL, 0.1),
    "mpadrc": lambda: pc.MPADRC(2 * K / T, 0.3, 1.0, MODEL, 4.0, 8.0, 0.1),
    "mpadrc-weighted": lambda: pc.MPADRC(2 * K / T, 0.3, 1.0, MODEL, 4.0, 8.0, 0.1, feedback="weighted"),
}


@pytest.mark.parametrize("kind", list(FIRST_ORDER))
def test_first_order_family_records_the_observer_compiled(kind):
    # the first-order kernel (papercd.sim.fast) records z1, z2, y_fb, u_eso as the numpy engine does;
    # 3 loops with their own plants, ts = 2 dt, dropouts
    dt, t_end, nb = 0.05, 24.0, 3
    n = int(round(t_end / dt)) + 1
    noise = np.zeros((n, nb))
    noise[::29, 1] = np.nan
    plant = pc.FOPDT([K, 1.1 * K, 0.9 * K], T, [8.0, 7.7, 8.3])
    kw = dict(disturbance=pc.Step(12.0, -0.5), noise=noise, observer=True)
    a = pc.simulate(plant, FIRST_ORDER[kind](), t_end, dt, backend="numpy", **kw)
    b = pc.simulate(plant, FIRST_ORDER[kind](), t_end, dt, backend="numba", **kw)
    _same(a, b)
    assert np.isfinite(a.observer.values[0]).all()  # sampled at step 0


def test_observer_at_a_varying_speed_runs_on_numpy():
    speed = lambda t: 1.0 - 0.1 * np.clip((t - 2.0) / 5.0, 0.0, 1.0)  # noqa: E731
    with pytest.raises(ValueError, match="does not record the observer at a varying speed"):
        pc.simulate(PLANT, pc.LADRC(2 * K / T, 0.3, 1.0, 0.1), 10.0, 0.1, speed=speed, observer=True,
                    backend="numba")
    res = pc.simulate(PLANT, pc.LADRC(2 * K / T, 0.3, 1.0, 0.1), 10.0, 0.1, speed=speed, observer=True)
    assert np.isfinite(res.eso).all()
