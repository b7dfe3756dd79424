"""CD controllers: manual/auto without a bump, and state() / load_state() that continue bit for bit."""

import copy
import functools

import numpy as np
import pytest

from papercd.control.cd import ActuatorLimits, DecentralisedCD, SteadyStateCDMPC, ZoneMapper, design_zone_mpadrc
from papercd.control.cd import measurement_delay
from papercd.plant.cd import CDDisturbance, CDProcess
from papercd.plant.fopdt import FOPDT
from papercd.plant.scanner import MDCDSeparator, ScanningGauge
from papercd.runtime.codec import dumps_state, loads_state
from papercd.sim.stepper import CDStepper

# tight neighbour limits, so that the projection QP (OSQP) really runs
LIMITS = ActuatorLimits(-3.0, 3.0, 0.5, 0.4, 0.3)


def _proc():
    return CDProcess(n_zones=12, n_bins=48)


@functools.lru_cache(maxsize=2)
def _zone_design(n_zones, n_bins):
    """The per-zone M-PADRC of a CDProcess(n_zones, n_bins) as designed, before any step (its robust tuning
    costs ~0.6 s of CPU)."""
    proc = CDProcess(n_zones=n_zones, n_bins=n_bins)
    mapper = ZoneMapper(proc.G_model, proc.model_map, mode="average", cutoff=0.8)
    zc, _ = design_zone_mpadrc(proc.dynamics, mapper, proc.model_map, 20.0, filter_factor=0.6)
    return zc


def _decentralised(proc):
    mapper = ZoneMapper(proc.G_model, proc.model_map, mode="average", cutoff=0.8)
    # a copy of the fresh design is what designing again gives (the tuning is deterministic); the CD controller
    # around it, with its own OSQP projection, is new every time
    return DecentralisedCD(copy.deepcopy(_zone_design(proc.n_zones, proc.n_bins)), mapper, LIMITS)


def _qp(proc):
    delay = measurement_delay(proc.dynamics, proc.model_map, 20.0)
    return SteadyStateCDMPC(proc.G_model, FOPDT(1.14, 2.43, delay), 20.0, LIMITS, filter_factor=0.6)


def _profiles(proc, n):
    st = CDStepper(proc, gauge=ScanningGauge(48, 20.0, noise_std=0.05, seed=2),
                   disturbance=CDDisturbance(smooth_std=1.0, streaks=2, streak_amplitude=0.5, seed=5), dt=0.5)
    sep = MDCDSeparator("trend", 0.6, 20.0)
    out = []
    for k in range(n):
        rec = st.scan(0.1 * np.sin(np.arange(12) + k))
        out.append(sep.update(rec.scan, rec.offsets)[0])
    return out


@pytest.mark.parametrize("build", [_decentralised, _qp], ids=["decentralised", "qp"])
def test_state_through_json_continues_bit_for_bit(build):
    proc = _proc()
    prof = _profiles(proc, 30)
    a = build(proc)
    for p in prof[:15]:
        a.step(p)
    text = dumps_state(a.state())  # what the runtime's checkpoint holds
    b = build(proc)  # a fresh controller (a restarted process): new OSQP solvers
    b.load_state(loads_state(text))
    for p in prof[15:]:
        np.testing.assert_array_equal(a.step(p), b.step(p))
    if isinstance(a, DecentralisedCD):
        assert a.projector.counts["qp"] > 0  # the neighbour limits were active: the projection QP ran
    else:
        assert a.counts == {"solved": 30, "failed": 0} == b.counts


def test_qp_warm_start_is_explicit_state():
    """Without the saved warm start the same inputs give (slightly) different commands: the state matters."""
    proc = _proc()
    prof = _profiles(proc, 20)
    a = _qp(proc)
    for p in prof[:10]:
        a.step(p)
    st = a.state()
    st["warm"] = None
    b = _qp(proc)
    b.load_state(st)
    diffs = [np.max(np.abs(a.step(p) - b.step(p))) for p in prof[10:]]
    assert max(diffs) > 0.0
    assert max(diffs) < 1e-5  # the solver's tolerance, not a different answer


@pytest.mark.parametrize("build", [_decentralised, _qp], ids=["decentralised", "qp"])
def test_manual_follows_the_operator_within_limits_and_auto_is_bumpless(build):
    proc = _proc()
    prof = _profiles(proc, 40)
    c = build(proc)
    for p in prof[:12]:
        u = c.step(p)
    c.set_manual(u)
    assert c.manual
    np.testing.assert_array_equal(c.step(prof[12]), u)  # manual at the current output: no bump
    target = np.full(12, 1.0)  # a feasible profile, far from u
    assert np.max(np.abs(target - u)) > 1.0
    c.set_manual(target)
    seq = [c.step(p) for p in prof[13:25]]
    for prev, now in zip([u] + seq, seq):
        assert LIMITS.max_violation(now, prev) <= 1e-9  # the operator's profile goes through the limits
    if isinstance(c, DecentralisedCD):
        # the beam's moves stay in the controllable subspace (move projection): towards the target, not onto it
        assert np.linalg.norm(seq[-1] - target) < 0.8 * np.linalg.norm(u - target)
    else:
        np.testing.assert_allclose(seq[-1], target, atol=1e-5)  # reached at 0.5 per scan
    c.set_auto()
    assert not c.manual
    first = c.step(prof[25])
    # bumpless: the first automatic move is a move like any other, within max_move
    assert np.max(np.abs(first - seq[-1])) <= 0.5 + 1e-12
