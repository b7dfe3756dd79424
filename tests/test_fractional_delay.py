"""Fractional model delays in every model-based controller (issue 17), against closed forms.

An identified dead time is no whole number of samples (9.277 s at ts = 0.05 s). The controllers'
internal models take it exactly: checked here against

* the closed-form ZOH response of ``K / (T s + 1) e^{-l s}`` to the controller's own applied
  commands, per sample (the delayed model of every predictor, a scan-rate M-PADRC with 8 s of
  delay at 20 s scans included);
* the Smith property with a perfect model on a fractional plant delay: the feedback signal is the
  undelayed model output, to the bit, on both backends;
* the linear forms: continuous with the exact ``e^{-l s}`` against python-control's responses of
  the delay-free parts; discrete against an independently built modified-z system; and the discrete
  form closed with its port delays, simulated, against the controller's own step;
* the tuner with a fractional model delay.

The compiled backend on fractional model delays, bit for bit: ``tests/test_backend_bits.py``; the
exported C and ST: ``tests/test_export.py``.
"""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

import papercd as pc
from papercd.analysis.cd_spatial import _linear_form_ss

K, T = 1.14, 2.43


def _zoh_delayed_lag(u: np.ndarray, u0: float, k: float, t: float, delay: float, ts: float) -> np.ndarray:
    """Closed form: output at ``t_j = j ts`` of ``k / (t s + 1) e^{-delay s}`` driven by the held ``u`` (steady at ``u0``).

    The input is a sum of steps ``(u_i - u_{i-1})`` at ``i ts``; each reaches the output ``delay``
    later and then rises as ``1 - exp(-(t_j - i ts - delay) / t)``.
    """
    du = np.diff(np.concatenate([[u0], u]))
    tj = ts * np.arange(u.size + 1)[:, None]
    since = tj - (ts * np.arange(u.size)[None, :] + delay)
    rise = np.where(since > 0, -np.expm1(-np.maximum(since, 0.0) / t), 0.0)
    return k * u0 + k * (rise * du[None, :]).sum(axis=1)


def _controller(kind: str, model: pc.FOPDT, ts: float):
    return {"padrc": lambda: pc.PADRC(0.47, 0.3, 1.2, model, ts, u_min=-2.0, u_max=2.0, u0=0.2),
            "mpadrc": lambda: pc.MPADRC(0.47, 0.3, 1.2, model, 4.0, 3.0, ts, u_min=-2.0, u_max=2.0, u0=0.2),
            "pnladrc": lambda: pc.PNLADRC(0.47, 0.3, 1.2, model, ts, delta=0.2, u0=0.2),
            "filtered_smith_pi": lambda: pc.FilteredSmithPI(0.8, 0.3, model, ts, tf=1.0, u_max=2.0, u0=0.2),
            "fuzzy_pid_smith": lambda: pc.FuzzyPIDSmith(0.8, 0.3, 0.0, model, ts, u0=0.2, fuzzy="exact")}[kind]()


def _delayed_model(c) -> np.ndarray:
    return (c._smith.delayed if hasattr(c, "_smith") else c._sim_m).x[0]


@pytest.mark.parametrize("kind", ["padrc", "mpadrc", "pnladrc", "filtered_smith_pi", "fuzzy_pid_smith"])
def test_internal_delayed_model_is_the_exact_zoh_response(kind):
    # 3.277 s at ts = 0.05: 65 samples and a fraction 0.54; the controller runs on a measurement
    # it does not control (a sine), so its applied commands vary every sample
    ts, delay = 0.05, 3.277
    c = _controller(kind, pc.FOPDT(K, T, delay), ts)
    n = 160
    ys = 0.5 * np.sin(0.03 * np.arange(n))
    us, ym1 = [], [_delayed_model(c)]
    for y in ys:
        us.append(c.step(1.0, float(y)))
        ym1.append(_delayed_model(c))
    ref = _zoh_delayed_lag(np.array(us), 0.2, K, T, delay, ts)
    assert np.max(np.abs(np.array(ym1) - ref)) < 1e-12
    # the fraction matters: a model rounded to 185 or 186 samples is far from it
    for whole in (65 * ts, 66 * ts):
        assert np.max(np.abs(_zoh_delayed_lag(np.array(us), 0.2, K, T, whole, ts) - ref)) > 1e-3


def test_scan_rate_mpadrc_takes_an_8_s_delay_at_20_s_scans():
    # a CD zone controller sampled once per scan: 8 s of delay is 0.4 of a scan, through the public API
    model = pc.FOPDT(K, T, 8.0)
    c = pc.MPADRC(b0=K / 20.0, wc=0.02, wo=0.04, model=model, pm=2.0, tf=20.0, ts=20.0)
    us, ym1 = [], [c._sim_m.x[0]]
    for _ in range(6):
        us.append(c.step(1.0, 0.0))
        ym1.append(c._sim_m.x[0])
    us = np.array(us)
    assert np.max(np.abs(np.array(ym1) - _zoh_delayed_lag(us, 0.0, K, T, 8.0, 20.0))) < 1e-12
    # and it regulates the scan-rate zone (the plant sampled at the scans, the same delay)
    res = pc.simulate(model, c, t_end=2000.0, dt=20.0, backend="numpy")
    assert abs(res.y[-1] - 1.0) < 1e-3


def test_cd_zone_controller_on_fractional_zone_models():
    # the CD zone models with their fractional delays (transport + scan path + filter, per zone; no
    # rounding to whole scans) as a decentralised M-PADRC's internal models, through the public API:
    # each zone's delayed model is the closed-form response to that zone's applied actuator moves
    from papercd.control.cd import DecentralisedCD, ZoneMapper, zone_model
    from papercd.plant.cd import CDProcess

    s = 20.0
    proc = CDProcess(n_zones=16, n_bins=64, zone_width_mm=60.0)
    mapper = ZoneMapper(proc.G_model, proc.model_map, cutoff=0.8)
    model = zone_model(proc.dynamics, mapper, proc.model_map, s, filter_factor=0.6)
    frac = model.delay / s - np.floor(model.delay / s)
    assert np.all(frac > 0.01)  # no zone a whole number of scans
    beam = DecentralisedCD(pc.MPADRC(2 * model.gain / s, 0.5 / s, 1.5 / s, model, 2.0, 10.0, s), mapper)
    rng = np.random.default_rng(5)
    us = np.array([beam.step(rng.standard_normal(64)) for _ in range(10)])
    got = beam.controller._sim_m.x
    for i in (0, 7, 15):
        ref = _zoh_delayed_lag(us[:, i], 0.0, float(model.gain[i]), T, float(model.delay[i]), s)
        assert abs(got[i] - ref[-1]) < 1e-12


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_perfect_fractional_model_cancels_the_delay_padrc(backend):
    # the Smith property on a fractional plant delay: with the model equal to the plant, y - y_m1 = 0
    # to the bit and the ESO's measurement is the delay-free model output G_m u, on both backends
    plant = pc.FOPDT(K, T, 9.277)
    res = pc.simulate(plant, _controller("padrc", plant, 0.05), t_end=30.0, dt=0.05, backend=backend,
                      observer=True, u0=0.2)
    free = pc.FOPDT(K, T, 0.0).discretize(0.05, u0=0.2)
    ypm = []
    for u in np.ravel(res.u):
        ypm.append(free.output()[0])
        free.advance(np.array([u]))
    yfb = res.observer.values[:, 0, 2]  # (z1, z2, y_fb, u_eso) per step
    assert np.array_equal(yfb, np.array(ypm))
    assert abs(float(np.ravel(res.y)[-1]) - 1.0) < 0.05


def test_perfect_fractional_model_cancels_the_delay_smith_pi():
    # FilteredSmithPI on the same plant: the PI's prediction is G_m u at every sample (the filtered
    # mismatch y - y_m1 is zero to the bit)
    plant = pc.FOPDT(K, T, 9.277)
    c = pc.FilteredSmithPI(0.8, 0.3, plant, 0.05, tf=1.0)
    proc = plant.discretize(0.05)
    for k in range(600):
        y = float(proc.output()[0])
        assert y == c._smith.delayed.x[0]
        ym = c._smith.free.x[0]
        u = c.step(1.0, y)
        assert c._xf[0] == 0.0 and c._yhat[0] == ym
        proc.advance(np.array([u]))


def _modified_z_lag(k: float, t: float, delay: float, ts: float, z: np.ndarray) -> np.ndarray:
    """``K / (T s + 1) e^{-delay s}`` sampled with ZOH, built here from its definition (python-control tf)."""
    n = int(np.floor(delay / ts + 1e-9))
    f = delay / ts - n
    phi = np.exp(-ts / t)
    # over a step the input is u[k-n-1] for f ts, then u[k-n]: the integrals of the lag over the two pieces
    c_new = k * (1.0 - np.exp(-(1.0 - f) * ts / t))
    c_old = k * (np.exp(-(1.0 - f) * ts / t) - phi)
    g = ct.tf([c_new, c_old], [1.0, -phi, 0.0], ts)  # (c_new + c_old z^-1) / (z - phi)
    return np.array([complex(g(zi)) for zi in z]) * z ** (-n)


def _padrc_reference(lad, h: np.ndarray, x: np.ndarray, discrete: bool) -> tuple[np.ndarray, np.ndarray]:
    # PADRC is LADRC on y_fb = y + H u with H = G_m - G_m e^{-l s}: u = C_r r + C_fb (y + H u)
    form = lad.linear_form()
    sys = form.discrete if discrete else form.continuous
    g = np.array([sys(xi) for xi in x]).reshape(x.size, 1, 2)  # python-control's evaluation
    cr, cfb = g[:, 0, 0], g[:, 0, 1]
    return cr / (1.0 - cfb * h), cfb / (1.0 - cfb * h)


def test_padrc_linear_forms_against_python_control():
    ts, delay = 0.05, 9.277
    model = pc.FOPDT(K, T, delay)
    c = pc.PADRC(0.47, 0.3, 1.2, model, ts)
    lad = pc.LADRC(0.47, 0.3, 1.2, ts)
    w = np.logspace(-3, np.log10(0.9 * np.pi / ts), 40)
    # continuous: the exact e^{-l s}
    s = 1j * w
    g = ct.tf([K], [T, 1.0])
    gs = np.array([complex(g(si)) for si in s])
    ref = _padrc_reference(lad, gs * (1.0 - np.exp(-s * delay)), s, False)
    got = c.linear_form().frequency_response(w)
    for a, b in zip(got, ref):
        assert np.max(np.abs(a - b) / np.abs(b)) < 1e-9
    # discrete: the modified z-transform of the delayed model, not round(delay / ts)
    z = np.exp(1j * w * ts)
    phi = np.exp(-ts / T)
    gz = np.array([complex(ct.tf([K * (1 - phi)], [1.0, -phi], ts)(zi)) for zi in z])
    ref = _padrc_reference(lad, gz - _modified_z_lag(K, T, delay, ts, z), z, True)
    got = c.linear_form().frequency_response(w, discrete=True)
    for a, b in zip(got, ref):
        assert np.max(np.abs(a - b) / np.abs(b)) < 1e-9
    rounded = _padrc_reference(lad, gz - _modified_z_lag(K, T, round(delay / ts) * ts, ts, z), z, True)
    assert np.max(np.abs(got[1] - rounded[1]) / np.abs(rounded[1])) > 1e-3


def _linear_kinds(model, ts):
    return {"padrc": lambda: pc.PADRC(0.47, 0.3, 1.2, model, ts),
            "mpadrc": lambda: pc.MPADRC(0.47, 0.3, 1.2, model, 4.0, 3.0, ts),
            "pnladrc": lambda: pc.PNLADRC(0.47, 0.3, 1.2, model, ts, alpha=(1.0, 1.0), alpha_law=(1.0,)),
            "filtered_smith_pi": lambda: pc.FilteredSmithPI(0.8, 0.3, model, ts, tf=1.0),
            "fuzzy_pid_smith": lambda: pc.FuzzyPIDSmith(0.8, 0.3, 0.1, model, ts, sp=0.0, si=0.0, sd=0.0,
                                                                fuzzy="exact"),
            "delayed_input_adrc": lambda: pc.DelayedInputADRC(0.47, 0.3, 1.2, float(model.delay[0]), ts)}


@pytest.mark.parametrize("kind", ["padrc", "mpadrc", "pnladrc", "filtered_smith_pi", "fuzzy_pid_smith",
                                  "delayed_input_adrc"])
def test_discrete_linear_form_is_the_step_with_a_fractional_delay(kind):
    # the discrete form with its delay ports closed by n-sample registers (the fraction is in z itself)
    # is what step() runs: driven by the same measurement from rest (r = 0, no limits)
    ts, delay = 0.5, 2.3  # 4 samples and 0.6
    c = _linear_kinds(pc.FOPDT(K, T, delay), ts)[kind]()
    form = c.linear_form()
    assert form.discrete_steps() == (4,)
    a, b, cc, d = _linear_form_ss(form)
    rng = np.random.default_rng(3)
    ys = np.concatenate([[0.0], rng.standard_normal(59)])
    x = np.zeros(a.shape[0])
    ref = []
    for y in ys:
        ref.append(float((cc @ x + d[:, 0] * y)[0]))
        x = a @ x + b[:, 0] * y
    got = [c.step(0.0, float(y)) for y in ys]
    assert np.max(np.abs(np.array(got) - np.array(ref))) < 1e-9 * max(1.0, np.max(np.abs(ref)))


def test_whole_sample_forms_are_unchanged():
    # an integer delay keeps the former forms: no extra states, the port delay n ts
    ts = 0.1
    c = pc.FilteredSmithPI(1.0, 0.41, pc.FOPDT(K, T, 8.0), ts, tf=2.0)
    form = c.linear_form()
    assert form.discrete.nstates == 3 and form.delays == (80 * ts,) and form.discrete_steps() == (80,)
    p = pc.PADRC(0.94, 0.5, 1.6, pc.FOPDT(K, T, 8.0), ts)
    assert p.linear_form().discrete.nstates == 3 and not p._sim_m._fractional


def test_tune_with_a_fractional_model_delay():
    # pc.tune searches with the identified delay unrounded (a tiny budget: the call, not the optimum)
    plant = pc.FOPDT(K, T, 9.277)
    res = pc.tune("padrc", plant, ts=0.05, budget=8, seed=1, t_end=60.0, t_load=30.0)
    assert np.isclose(float(res.controller.model.delay[0]), 9.277)
    assert res.controller._sim_m._fractional


def test_configuration_takes_an_identified_delay_unrounded():
    # a configuration whose [plant] is an identification's (9.277 s at dt = 0.05): the M-PADRC's internal
    # model defaults to it and runs it exactly, no rounding to samples anywhere
    from papercd.app.config import build_simulation

    cfg = {"plant": {"gain": K, "time_constant": T, "delay": 9.277},
           "controller": {"kind": "mpadrc", "b0": 0.47, "wc": 0.3, "wo": 1.2, "pm": 4.0, "tf": 3.0},
           "simulation": {"t_end": 60.0, "dt": 0.05}}
    built = build_simulation(cfg)
    c = built["controller"]
    assert float(c.model.delay[0]) == 9.277 and c._sim_m._fractional
    res = pc.simulate(**built)
    assert abs(float(np.ravel(res.y)[-1]) - 1.0) < 1e-2
