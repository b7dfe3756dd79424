"""The compiled and numpy backends agree to the bit, signs of zero included (issue 16), and the rate limit is exact.

``tests/test_fast.py`` compares the backends on the paper's scenarios to
1e-12; here random cases per controller class are compared bit for bit
(``float64`` records viewed as integers, so ``-0.0`` differs from ``0.0``).
The cases favour what produces signed zeros: limits at ``-0.0`` or ``0.0``,
zero gains, zero and negative setpoints, a delay-free plant.
"""

from __future__ import annotations

import numpy as np
import pytest

import papercd as pc

KINDS = ["PI", "LADRC", "DelayedInputADRC", "PADRC", "MPADRC-filtered", "MPADRC-weighted", "FilteredSmithPI",
         "FuzzyPIDSmith", "LADRC2", "NLADRC", "PNLADRC"]
N_CASES = 25


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


def _case(kind: str, rng: np.random.Generator, frac: bool = False):
    ts = float(rng.choice([0.5, 1.0]))
    m = int(rng.choice([1, 2]))
    dt = ts / m
    n_delay = int(rng.integers(0, 4))
    if frac:  # a fractional model delay (n + f) ts, as an identified one is
        n_delay = n_delay + float(rng.choice([0.3, 0.77]))
    model = pc.FOPDT(float(rng.choice([0.5, 1.0, 2.0])), float(rng.choice([0.5, 1.0, 3.0])), n_delay * ts)
    plant = pc.FOPDT(float(rng.choice([0.5, 1.0, 2.0])), float(rng.choice([0.5, 1.0, 3.0])),
                     float(rng.choice([0.0, n_delay * ts, 0.7 * ts])))
    lo = float(rng.choice([-0.0, 0.0, -1.0, -3.0]))
    hi = float(rng.choice([0.0, 1.0, 2.0])) if lo < 0 else float(rng.choice([1.0, 2.0]))
    if lo >= hi:
        hi = lo + 1.0
    common = dict(u_min=lo, u_max=hi, rate_limit=None if rng.random() < 0.5 else float(rng.choice([0.1, 1.0])),
                  u0=float(rng.choice([0.0, -0.0, 0.5])) if lo < 0.5 else lo)
    gain = lambda: float(rng.choice([0.0, 0.3, 1.0, 2.0]))  # noqa: E731
    b0, wc, wo = float(rng.choice([0.5, 1.0])), float(rng.choice([0.2, 0.5])), float(rng.choice([0.5, 1.5]))
    if kind == "PI":
        c = pc.PI(gain(), gain(), ts, **common)
    elif kind == "LADRC":
        c = pc.LADRC(b0, wc, wo, ts, **common)
    elif kind == "DelayedInputADRC":
        c = pc.DelayedInputADRC(b0, wc, wo, n_delay * ts, ts, **common)
    elif kind == "PADRC":
        c = pc.PADRC(b0, wc, wo, model, ts, **common)
    elif kind.startswith("MPADRC"):
        c = pc.MPADRC(b0, wc, wo, model, float(rng.choice([1.0, 3.0])), float(rng.choice([0.0, 2.0])), ts,
                      feedback=kind.split("-")[1], **common)
    elif kind == "FilteredSmithPI":
        c = pc.FilteredSmithPI(gain(), gain(), model, ts, float(rng.choice([0.0, 1.0])), **common)
    elif kind == "LADRC2":
        c = pc.LADRC2(b0, wc, wo, ts, discretization=str(rng.choice(["current", "predictive", "euler"])), **common)
    elif kind in ("NLADRC", "PNLADRC"):
        nl = dict(order=int(rng.choice([1, 2])), delta=float(rng.choice([0.05, 0.5])), td=bool(rng.random() < 0.5),
                  discretization=str(rng.choice(["current", "predictive", "euler"])), **common)
        c = pc.NLADRC(b0, wc, wo, ts, **nl) if kind == "NLADRC" else pc.PNLADRC(b0, wc, wo, model, ts, **nl)
    else:
        c = pc.FuzzyPIDSmith(gain(), gain(), float(rng.choice([0.0, 0.1])), model, ts, backend="numpy",
                             fuzzy=str(rng.choice(["table", "exact"])), **common)
    t_end = float(rng.choice([4, 10])) * ts
    n = int(round(t_end / dt)) + 1
    kw = dict(setpoint=float(rng.choice([-1.0, 0.0, -0.0, 1.0])))
    if rng.random() < 0.4:
        kw["disturbance"] = pc.Step(float(rng.choice([0.0, 2 * ts])), float(rng.choice([-0.5, 0.5, -0.0])))
    if rng.random() < 0.3:
        noise = np.where(rng.random(n) < 0.2, -0.0, 0.0)
        noise[rng.random(n) < 0.1] = np.nan
        kw["noise"] = noise
    return plant, c, t_end, dt, kw


@pytest.mark.parametrize("kind", KINDS)
def test_backends_agree_bit_for_bit_on_random_cases(kind):
    rng = np.random.default_rng(KINDS.index(kind) + 16)
    for i in range(N_CASES):
        plant, c, t_end, dt, kw = _case(kind, rng)
        a = pc.simulate(plant, c, t_end, dt, backend="numpy", **kw)
        b = pc.simulate(plant, c, t_end, dt, backend="numba", **kw)
        for name in ("y", "u"):
            assert np.array_equal(_bits(getattr(a, name)), _bits(getattr(b, name))), (kind, i, name, repr(c))


FRACTIONAL_KINDS = ["DelayedInputADRC", "PADRC", "MPADRC-filtered", "FilteredSmithPI", "FuzzyPIDSmith", "PNLADRC"]


@pytest.mark.parametrize("kind", FRACTIONAL_KINDS)
def test_backends_agree_bit_for_bit_with_fractional_model_delays(kind):
    # the internal model's delay line with the exact fractional delay (and the delayed-input ADRC's
    # weighted ESO input), and a continuation across backends from the numpy run's final state
    rng = np.random.default_rng(FRACTIONAL_KINDS.index(kind) + 117)
    for i in range(4):
        plant, c, t_end, dt, kw = _case(kind, rng, frac=True)
        a = pc.simulate(plant, c, t_end, dt, backend="numpy", **kw)
        b = pc.simulate(plant, c, t_end, dt, backend="numba", **kw)
        for name in ("y", "u"):
            assert np.array_equal(_bits(getattr(a, name)), _bits(getattr(b, name))), (kind, i, name, repr(c))
        if i < 2:
            a2 = pc.simulate(plant, c, t_end, dt, backend="numpy", state=a.final_state)
            b2 = pc.simulate(plant, c, t_end, dt, backend="numba", state=a.final_state)
            assert np.array_equal(_bits(a2.u), _bits(b2.u)), (kind, i, "continued")


def test_signed_zero_reproducer_of_the_issue():
    # numba gave u = [-0.0, 0.0, 0.0, -0.0] and numpy all -0.0
    res = {be: pc.simulate(pc.FOPDT(1, 1, 0), pc.PI(1.0, 0.0, 1.0, u_min=-0.0, u_max=1.0), t_end=3, dt=1,
                           setpoint=-1, backend=be) for be in ("numpy", "numba")}
    assert np.array_equal(_bits(res["numpy"].u), _bits(res["numba"].u))
    # the lower limit is -0.0 and the first command hits it; later commands are 0.0 from -1 + 1
    assert np.signbit(res["numpy"].u[0]) and not np.signbit(res["numpy"].u[1:]).any()


def test_rate_limit_holds_exactly_in_floating_point():
    # issue 16: 100 + 1e-9 rounds to 1.0000036e-9 above 100
    du = 1e-6 * 0.001
    c = pc.PI(1.0, 0.0, 0.001, rate_limit=1e-6, u0=100.0)
    u = c.step(-1000.0, 0.0)
    assert abs(u - 100.0) <= du and u < 100.0
    c = pc.PI(1.0, 0.0, 0.001, rate_limit=1e-6, u0=100.0)
    u = c.step(1000.0, 0.0)
    assert abs(u - 100.0) <= du and u > 100.0
    # random magnitudes and rates, both directions: never one ulp over, and the bound is tight
    # (the move is within two ulps of u_last of the allowed step)
    rng = np.random.default_rng(5)
    for _ in range(2000):
        u0 = float(rng.choice([-1, 1]) * 10.0 ** rng.uniform(-8, 8))
        rate = float(10.0 ** rng.uniform(-9, 3))
        ts = float(rng.choice([0.001, 0.01, 0.1]))
        c = pc.PI(1.0, 0.0, ts, rate_limit=rate, u0=u0)
        ulast = c._u_last[0]
        step = rate * ts
        for r in (u0 - 1e9, u0 + 1e9):
            c2 = pc.PI(1.0, 0.0, ts, rate_limit=rate, u0=u0)
            u = c2.step(r, 0.0)
            assert abs(u - ulast) <= step, (u0, rate, ts)
            assert abs(u - ulast) >= step - 2 * np.spacing(abs(ulast)) - 2 * np.spacing(step)


def test_rate_limit_is_the_same_bits_on_both_backends():
    # the compiled limiter reproduces the exact window, including the one-step correction
    plant = pc.FOPDT(1.0, 1.0, 0.0)
    for u0 in (100.0, -100.0, 1e8, 3.0):
        res = [pc.simulate(plant, pc.PI(1.0, 0.0, 0.001, rate_limit=1e-6, u0=u0), 0.05, 0.001, setpoint=-1e3,
                           u0=u0, backend=be) for be in ("numpy", "numba")]
        assert np.array_equal(_bits(res[0].u), _bits(res[1].u))
        assert np.all(np.abs(np.diff(np.r_[u0, res[0].u])) <= 1e-6 * 0.001)
