"""The FOPDT process: exact lag, exact dead time, transport delay under speed changes."""

import numpy as np
import pytest

import papercd as pc
from papercd.plant.fopdt import TransportDelay


def open_loop(plant, u, dt, speed=None):
    """Drive a discretised plant with the input sequence u (shape (N,) or (N, B))."""
    n = len(u)
    sim = plant.discretize(dt, speed=speed, n_steps=n)
    ys = np.empty((n, sim.batch_size))
    for k in range(n):
        ys[k] = sim.output()
        sim.advance(np.broadcast_to(u[k], (sim.batch_size,)), None if np.ndim(speed) == 0 else speed[k])
    return ys


@pytest.mark.parametrize("delay", [8.0, 0.0, 0.37])
def test_step_response_matches_closed_form(delay):
    k, T, dt = 1.14, 2.43, 0.01
    t = np.arange(0, 30 + dt / 2, dt)
    y = open_loop(pc.FOPDT(k, T, delay), np.ones(t.size), dt)[:, 0]
    expected = np.where(t >= delay, k * (1 - np.exp(-(t - delay) / T)), 0.0)
    # Exact at the grid points when the delay is a multiple of dt (0.37 = 37 dt).
    np.testing.assert_allclose(y, expected, atol=1e-9, rtol=0)


@pytest.mark.parametrize("delay", [8.004, 0.0025, 7.9999])
def test_fractional_delay_is_exact(delay):
    """Fractional delays use the exact ZOH integral of the two-piece delayed input."""
    k, T, dt = 2.0, 1.5, 0.01
    t = np.arange(0, 20 + dt / 2, dt)
    y = open_loop(pc.FOPDT(k, T, delay), np.ones(t.size), dt)[:, 0]
    expected = np.where(t >= delay, k * (1 - np.exp(-(t - delay) / T)), 0.0)
    np.testing.assert_allclose(y, expected, atol=1e-12, rtol=0)


def test_pulse_response_fractional_delay_exact():
    """A one-step pulse through a fractional delay: analytic piecewise answer."""
    k, T, dt, l = 1.0, 0.8, 0.1, 0.43
    n = 40
    u = np.zeros(n)
    u[0] = 1.0  # on over [0, dt)
    t = dt * np.arange(n)
    y = open_loop(pc.FOPDT(k, T, l), u, dt)[:, 0]
    # Continuous response to a pulse of width dt delayed by l.
    on = np.clip(t - l, 0, dt)
    expected = np.where(t <= l, 0.0, k * (np.exp(-(t - l - on) / T) - np.exp(-(t - l) / T)))
    np.testing.assert_allclose(y, expected, atol=1e-12)


def test_constant_speed_scales_the_delay():
    dt = 0.01
    t = np.arange(0, 30 + dt / 2, dt)
    y = open_loop(pc.FOPDT(1.0, 1.0, 8.0), np.ones(t.size), dt, speed=1.25)[:, 0]
    expected = np.where(t >= 6.4, 1 - np.exp(-(t - 6.4)), 0.0)
    np.testing.assert_allclose(y, expected, atol=1e-9)


def transport_run(length, dt, speed, u):
    line = TransportDelay(np.array([length]), dt, speed, n_steps=len(u))
    return np.array([line.push(np.array([u[k]]), speed[k])[0] for k in range(len(u))])


def test_speed_step_doubles_dead_time_for_material_after_the_step():
    """Half speed from t0 on: material leaving after t0 arrives 2 l later; earlier material in between."""
    dt, l, t0 = 0.01, 8.0, 5.0
    n = 4000
    t = dt * np.arange(n)
    speed = np.where(t >= t0 - 1e-9, 0.5, 1.0)
    for tau in (2.0, 4.0, 6.0, 9.5):  # material leaving at tau, before and after the speed step
        u = (t >= tau - 1e-9).astype(float)  # an edge leaving the actuator at tau
        out = transport_run(l, dt, speed, u)
        if tau >= t0:
            arrival = tau + 2 * l
        else:  # (t0 - tau) at full speed, the remaining distance at half speed
            arrival = t0 + 2 * (l - (t0 - tau))
        k = int(round(arrival / dt))
        assert np.all(np.abs(out[: k - 1]) < 1e-12), tau
        assert np.all(np.abs(out[k + 1:] - 1.0) < 1e-9), tau


def test_transport_conserves_material():
    """Nothing lost or duplicated: the position-integral of what arrives equals what left, shifted by L."""
    rng = np.random.default_rng(3)
    dt, l = 0.01, 3.0
    n = 3000
    t = dt * np.arange(n)
    speed = 1.0 + 0.4 * np.sin(2 * np.pi * t / 7.0)
    u = rng.standard_normal(n)
    out = transport_run(l, dt, speed, u)
    pos = np.concatenate([[0.0], np.cumsum(speed * dt)])
    arrived = np.cumsum(out * speed * dt)  # material through the gauge up to t_{k+1}
    left = np.concatenate([[0.0], np.cumsum(u * speed * dt)])  # material leaving up to t_j
    # What has arrived by position p left the actuator up to position p - L.
    for k in range(600, n, 377):
        p = pos[k + 1] - l
        j = np.searchsorted(pos, p, side="right") - 1
        expected = left[j] + u[j] * (p - pos[j])
        assert arrived[k] == pytest.approx(expected, abs=1e-9)


def test_transport_with_unit_speed_equals_fast_path():
    dt = 0.01
    rng = np.random.default_rng(0)
    u = rng.standard_normal(2500)
    plant = pc.FOPDT(1.3, 2.0, 8.0)
    fast = open_loop(plant, u, dt)
    slow = open_loop(plant, u, dt, speed=np.ones(u.size))
    np.testing.assert_allclose(slow, fast, atol=1e-12)


def test_speed_ramp_arrival_time_matches_integral():
    """Linear speed ramp: the edge arrives when the distance travelled equals the path length."""
    dt, l = 0.01, 8.0
    n = 3000
    t = dt * np.arange(n)
    speed = 1.0 + 0.02 * t  # v(t) = 1 + 0.02 t
    tau = 3.0
    u = (t >= tau - 1e-9).astype(float)
    out = transport_run(l, dt, speed, u)
    # X(t) = t + 0.01 t^2 (piecewise-constant speed per step is what the engine applies: integrate that)
    pos = np.concatenate([[0.0], np.cumsum(speed * dt)])
    target = pos[int(round(tau / dt))] + l
    k_arrive = np.searchsorted(pos, target)  # first grid point at or past the target
    first = np.argmax(out > 1e-12)
    assert abs(first - k_arrive) <= 1
    assert out[k_arrive + 1] == pytest.approx(1.0)


def test_batch_of_plants_equals_each_alone():
    dt = 0.05
    u = np.sin(np.arange(600) * 0.05)
    gains, taus, delays = np.array([1.0, 2.0, 0.5]), np.array([1.0, 3.0, 2.43]), np.array([8.0, 0.0, 2.025])
    batch = open_loop(pc.FOPDT(gains, taus, delays), u, dt)
    for i in range(3):
        alone = open_loop(pc.FOPDT(gains[i], taus[i], delays[i]), u, dt)[:, 0]
        np.testing.assert_allclose(batch[:, i], alone, rtol=0, atol=1e-15)


def test_frequency_response_is_exact():
    p = pc.FOPDT(1.14, 2.43, 8.0)
    w = np.array([0.01, 0.1, 1.0])
    g = p.frequency_response(w)[0]
    np.testing.assert_allclose(np.abs(g), 1.14 / np.sqrt(1 + (2.43 * w) ** 2))
    np.testing.assert_allclose(np.angle(g * np.exp(8j * w)), -np.arctan(2.43 * w))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(gain=1.0, time_constant=0.0, delay=1.0), "time_constant"),
        (dict(gain=1.0, time_constant=-2.43, delay=1.0), "time_constant"),
        (dict(gain=1.0, time_constant=2.0, delay=-1.0), "delay"),
        (dict(gain=np.nan, time_constant=2.0, delay=1.0), "gain"),
        (dict(gain=1.0, time_constant=np.inf, delay=1.0), "time_constant"),
        (dict(gain=0.0, time_constant=1.0, delay=1.0), "gain"),
        (dict(gain=[1.0, 2.0], time_constant=[1.0, 2.0, 3.0], delay=1.0), "batch"),
    ],
)
def test_bad_plant_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        pc.FOPDT(**kwargs)


def test_unknown_keyword_rejected():
    with pytest.raises(TypeError, match="dead_time"):
        pc.FOPDT(1.0, 2.0, 3.0, dead_time=4.0)


def test_bad_dt_and_speed():
    with pytest.raises(ValueError, match="dt"):
        pc.FOPDT(1, 1, 1).discretize(0.0)
    with pytest.raises(ValueError, match="speed"):
        pc.FOPDT(1, 1, 1).discretize(0.1, speed=-1.0)
    with pytest.raises(ValueError, match="speed"):
        pc.FOPDT(1, 1, 1).discretize(0.1, speed=np.array([1.0, 0.0, 1.0]), n_steps=3)
