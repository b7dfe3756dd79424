"""The stepping processes reproduce the batch engines bit for bit (the twin's foundation)."""

import numpy as np
import pytest

import papercd as pc
from papercd.control.cd import ActuatorLimits, DecentralisedCD, ZoneMapper, design_zone_mpadrc
from papercd.plant.cd import CDDisturbance, CDProcess
from papercd.plant.disturbances import FilteredNoise, Sine, Step, WhiteNoise
from papercd.plant.scanner import MDCDSeparator, ScanningGauge
from papercd.sim.cd_sim import simulate_cd
from papercd.sim.stepper import CDStepper, Stepper


def _loop(stepper, controller, n, setpoint):
    ys, us = [], []
    m = round(controller.ts / stepper.dt)
    controller.reset()
    u = 0.0
    for k in range(n):
        y = stepper.measure()
        if k % m == 0:
            if controller.uses_speed:
                controller.set_speed(stepper.speed())
            u = controller.step(setpoint, float(y[0]))
        ys.append(float(y[0]))
        us.append(u)
        if k < n - 1:
            stepper.advance(u)
    return np.array(ys), np.array(us)


@pytest.mark.parametrize("backend", ["numpy", "auto"])
def test_stepper_equals_simulate_with_noise_and_disturbances(backend):
    plant = pc.FOPDT(1.14, 2.43, 8.0)
    ctrl = pc.PI(0.133, 0.0547, ts=0.1, u_min=-5, u_max=5)
    kw = dict(disturbance=Step(20.0, -0.5), output_disturbance=Sine(0.05, 7.0), noise=WhiteNoise(0.01, seed=4))
    res = pc.simulate(plant, ctrl, t_end=40.0, dt=0.01, setpoint=1.0, backend=backend, **kw)
    y, u = _loop(Stepper(plant, 0.01, **kw), ctrl, res.t.size, 1.0)
    np.testing.assert_array_equal(y, res.y)
    np.testing.assert_array_equal(u, res.u)


def test_stepper_transport_delay_equals_simulate_with_a_speed_profile():
    plant = pc.FOPDT(1.14, 2.43, 8.0)
    ctrl = pc.PI(0.133, 0.0547, ts=0.1)
    speed = lambda t: np.where(t < 15.0, 1.0, 0.7)  # noqa: E731 - a speed drop at 15 s
    res = pc.simulate(plant, ctrl, t_end=40.0, dt=0.01, speed=speed, noise=FilteredNoise(0.01, 1.0, seed=2),
                      backend="numpy")
    st = Stepper(plant, 0.01, speed=speed, min_speed=0.5, noise=FilteredNoise(0.01, 1.0, seed=2))
    y, u = _loop(st, ctrl, res.t.size, 1.0)
    np.testing.assert_array_equal(y, res.y)
    np.testing.assert_array_equal(u, res.u)


def test_stepper_speed_override_equals_the_same_speed_as_a_profile():
    plant = pc.FOPDT(1.14, 2.43, 8.0)
    ctrl = pc.PI(0.133, 0.0547, ts=0.1)
    res = pc.simulate(plant, ctrl, t_end=30.0, dt=0.01, speed=lambda t: np.where(t < 10.0 - 1e-9, 1.0, 0.8),
                      backend="numpy")
    st = Stepper(plant, 0.01, min_speed=0.5)
    ctrl.reset()
    ys = []
    for k in range(res.t.size):
        if k == 1000:
            st.set_speed(0.8)  # a speed-change fault injected at 10 s
        y = st.measure()
        u = ctrl.step(1.0, float(y[0])) if k % 10 == 0 else u
        ys.append(float(y[0]))
        st.advance(u)
    np.testing.assert_array_equal(np.array(ys), res.y)


def test_stepper_rejects_bad_arguments():
    plant = pc.FOPDT(1.14, 2.43, 8.0)
    with pytest.raises(ValueError, match="min_speed is required"):
        Stepper(plant, 0.01, speed=lambda t: 1.0 + 0 * t)
    with pytest.raises(ValueError, match="constant speed"):
        Stepper(plant, 0.01).set_speed(0.9)
    with pytest.raises(ValueError, match="min_speed=0.5"):
        Stepper(plant, 0.01, min_speed=0.5).set_speed(0.4)
    with pytest.raises(TypeError, match="unexpected keyword"):
        Stepper(plant, 0.01, nosie=1.0)


def test_stepper_state_round_trip_continues_exactly():
    plant = pc.FOPDT(1.14, 2.43, 8.0)
    a = Stepper(plant, 0.01, noise=WhiteNoise(0.01, seed=1))
    for k in range(500):
        a.advance(np.sin(k / 50))
    b = Stepper(plant, 0.01, noise=WhiteNoise(0.01, seed=1))
    b.load_state(a.state())
    for k in range(500, 900):
        np.testing.assert_array_equal(a.measure(), b.measure())
        a.advance(np.sin(k / 50))
        b.advance(np.sin(k / 50))


def _cd_setup(n_zones=16, n_bins=64, control=True):
    proc = CDProcess(n_zones=n_zones, n_bins=n_bins, edge_shrinkage_ratio=2.0)
    dist = CDDisturbance(smooth_std=0.5, streaks=1, streak_amplitude=0.2, drift_std=0.2, md=Sine(0.3, 300.0)
                         + FilteredNoise(0.1, 60.0, seed=4), seed=3)
    gauge = ScanningGauge(n_bins, 20.0, noise_std=0.1, seed=1)
    if not control:  # the open-loop tests: no controller to design (its robust tuning is ~0.7 s of CPU)
        return proc, dist, gauge, None
    mapper = ZoneMapper(proc.G_model, proc.model_map, mode="average", cutoff=0.8)
    zc, _ = design_zone_mpadrc(proc.dynamics, mapper, proc.model_map, 20.0, filter_factor=0.6)
    ctrl = DecentralisedCD(zc, mapper, ActuatorLimits(-20, 20, 2.0, 4.0, 4.0))
    return proc, dist, gauge, ctrl


def test_cd_stepper_equals_simulate_cd_closed_loop():
    proc, dist, gauge, ctrl = _cd_setup()
    res = simulate_cd(proc, ctrl, 25, gauge=gauge, separator=MDCDSeparator("trend", 0.6, 20.0), disturbance=dist,
                      dt=0.1, control_start=3)
    st = CDStepper(proc, gauge=gauge, disturbance=dist, dt=0.1)
    sep = MDCDSeparator("trend", 0.6, 20.0)
    ctrl.reset(0.0)
    u = np.zeros(proc.n_zones)
    for k in range(25):
        rec = st.scan(u)
        np.testing.assert_array_equal(u, res.u[k])
        np.testing.assert_array_equal(rec.scan, res.scan[k])
        np.testing.assert_array_equal(rec.profile, res.profile[k])
        cd, _ = sep.update(rec.scan, rec.offsets)
        np.testing.assert_array_equal(cd, res.cd[k])
        if k >= 3:
            u = ctrl.step(cd)
    np.testing.assert_array_equal(u, res.u_next)


def test_cd_stepper_transport_speed_equals_simulate_cd_with_a_speed_profile():
    proc, dist, gauge, _ = _cd_setup(8, 32, control=False)
    speed = lambda t: np.where(t < 100.0, 1.0, 0.75)  # noqa: E731
    u = 0.3 * np.cos(np.arange(8))
    res = simulate_cd(proc, None, 12, gauge=gauge, disturbance=dist, dt=0.1, speed=speed, u0=u)
    st = CDStepper(proc, gauge=gauge, disturbance=dist, dt=0.1, speed=speed, min_speed=0.5, u0=u)
    for k in range(12):
        np.testing.assert_array_equal(st.scan(u).scan, res.scan[k])


def test_cd_stepper_state_restores_the_gauge_noise_too():
    proc, dist, gauge, _ = _cd_setup(8, 32, control=False)
    a = CDStepper(proc, gauge=gauge, disturbance=dist, dt=0.1)
    for _ in range(3):
        a.scan(np.ones(8))
    st = a.state()
    nxt = a.scan(np.zeros(8)).scan
    b = CDStepper(proc, gauge=ScanningGauge(32, 20.0, noise_std=0.1, seed=1), disturbance=dist, dt=0.1)
    b.load_state(st)
    np.testing.assert_array_equal(b.scan(np.zeros(8)).scan, nxt)
