"""The observer record: the ADRC family's ESO estimates on every result, against the true signals.

* on a delay-free process the recorded total-disturbance estimate converges
  to the true total disturbance (the exact sample-interval average of
  ``y_fb^(n) - b0 u_eso``, papercd.sim.observer), which is itself checked
  against the process equation ``f = (-y + K (u + d)) / T - b0 u``;
* ``z1`` converges to the ESO's measurement (the output, or a predictor's
  signal);
* recording changes nothing in the run, holds between samples, is NaN before
  a run's first sample, continues across ``state=``, and carries the batch axis;
* ``res.plot(observer=True)`` draws the estimates against the truth.
"""

from __future__ import annotations

import numpy as np
import pytest

import papercd as pc

K, T, L = 1.14, 2.43, 8.0
DT = 0.01


def _first_order(**kw):
    return {
        "LADRC": pc.LADRC(0.94, 1.0, 5.0, DT, **kw),
        "NLADRC": pc.NLADRC(0.94, 1.0, 5.0, DT, delta=0.05, **kw),
        "NLADRC-current-td": pc.NLADRC(0.94, 1.0, 5.0, DT, delta=0.05, td=True, discretization="current", **kw),
        "DelayedInputADRC": pc.DelayedInputADRC(0.94, 1.0, 5.0, 0.0, DT, **kw),
    }


def _second_order(**kw):
    b0 = K / (T * 0.5)
    return {
        "LADRC2": pc.LADRC2(b0, 1.0, 5.0, DT, **kw),
        "LADRC2-euler": pc.LADRC2(b0, 1.0, 5.0, DT, discretization="euler", **kw),
        "NLADRC2": pc.NLADRC(b0, 1.0, 5.0, DT, order=2, delta=0.05, **kw),
    }


CASES = {**_first_order(), **_second_order()}


def _run(ctrl, **kw):
    return pc.simulate(pc.FOPDT(K, T, 0.0), ctrl, 40.0, DT, disturbance=pc.Step(20.0, -0.5), observer=True,
                       backend="numpy", **kw)


@pytest.mark.parametrize("name", list(CASES))
def test_disturbance_estimate_converges_to_the_true_total_disturbance(name):
    res = _run(CASES[name])
    est, true = res.disturbance_estimate, res.total_disturbance
    t = res.t
    err = np.abs(est - true)
    scale = np.nanmax(np.abs(true[(t > 1.0) & (t < 19.0)]))
    after = (t > 20.5) & (t < 21.0)  # just after the load step: the estimate lags
    late = (t > 35.0) & (t < 39.9)
    assert np.nanmax(err[late]) < 1e-3 * scale
    assert np.nanmax(err[late]) < 0.01 * np.nanmax(err[after])  # it converged, it did not start there
    # at rest the process does not move, so f = -b0 u (the input the ESO's model expects is cancelled)
    b0 = float(np.asarray(CASES[name].b0)[0])
    np.testing.assert_allclose(true[-2], -b0 * res.u[-2], rtol=1e-4)
    # and z1 is the output
    assert np.nanmax(np.abs(res.eso[late, 0] - res.y[late])) < 1e-4


def test_true_total_disturbance_is_the_process_equation():
    # order 1, delay-free process: f(t) = y' - b0 u = (-y + K (u + d)) / T - b0 u at each sample,
    # against the record's interval average (they differ by O(ts) where f moves)
    ctrl = pc.LADRC(0.94, 1.0, 5.0, DT)
    res = _run(ctrl)
    f_eq = (-res.y + K * (res.u + res.disturbance)) / T - 0.94 * res.u
    true = res.total_disturbance
    ok = np.isfinite(true)
    assert ok.sum() == res.t.size - 1  # every sample but the last has a next sample
    np.testing.assert_allclose(true[ok], f_eq[ok], rtol=0, atol=0.02 * np.abs(f_eq).max())
    quiet = (res.t > 30) & (res.t < 39)
    np.testing.assert_allclose(true[quiet], f_eq[quiet], rtol=1e-4)


def test_predictor_signals_are_what_the_eso_sees():
    # PADRC: the ESO's measurement is y_p' + (y - y_m1), not y; z1 follows it, and with a perfect
    # model (no load) it is the delay-free model output, which leads y by the dead time
    plant = pc.FOPDT(K, T, L)
    res = pc.simulate(plant, pc.PADRC(0.94, 0.3, 1.0, plant, 0.1), 80.0, 0.1, observer=True)
    n = int(round(L / 0.1))
    np.testing.assert_allclose(res.eso_measurement[:-n], res.y[n:], rtol=0, atol=1e-12)
    assert np.max(np.abs(res.eso[-100:, 0] - res.eso_measurement[-100:])) < 1e-4
    # DelayedInputADRC: the ESO's input is the command delayed by its delay
    dres = pc.simulate(plant, pc.DelayedInputADRC(0.94, 0.3, 1.0, L, 0.1), 40.0, 0.1, observer=True)
    np.testing.assert_array_equal(dres.eso_input[n:], dres.u[:-n])
    np.testing.assert_array_equal(dres.eso_input[:n], 0.0)  # u0 before the start


@pytest.mark.parametrize("name", ["LADRC", "NLADRC-current-td", "LADRC2"])
def test_recording_changes_nothing_in_the_run(name):
    a = pc.simulate(pc.FOPDT(K, T, 0.5), CASES[name], 10.0, DT, disturbance=pc.Step(5.0, -0.5))
    b = pc.simulate(pc.FOPDT(K, T, 0.5), CASES[name], 10.0, DT, disturbance=pc.Step(5.0, -0.5), observer=True)
    np.testing.assert_array_equal(a.y, b.y)
    np.testing.assert_array_equal(a.u, b.u)
    assert a.observer is None and b.observer is not None


def test_hold_between_samples_nan_before_the_first_and_continuation():
    ctrl = pc.LADRC2(0.94, 0.5, 2.0, 0.05)  # ts = 5 dt
    plant = pc.FOPDT(K, T, 0.5)
    full = pc.simulate(plant, ctrl, 20.0, DT, observer=True)
    v = full.observer.values
    for k in range(1, 50):
        if k % 5:
            np.testing.assert_array_equal(v[k], v[k - 1])  # held between samples
    assert np.array_equal(full.observer.samples, np.arange(0, full.t.size, 5))
    # continue from a state in the middle of a sample period: rows before the second run's first
    # sample are NaN (this run has not sampled yet), then the rows equal the one-run record
    first = pc.simulate(plant, pc.LADRC2(0.94, 0.5, 2.0, 0.05), 10.02, DT, observer=True)
    second = pc.simulate(plant, pc.LADRC2(0.94, 0.5, 2.0, 0.05), 20.0, DT, t_start=10.02, state=first.final_state,
                         observer=True)
    k0 = int(np.argmax(np.isfinite(second.eso[:, 0])))
    assert k0 == 3 and np.all(np.isnan(second.eso[:k0]))
    np.testing.assert_array_equal(second.observer.values[k0:], v[1002 + k0:])
    np.testing.assert_array_equal(second.u, full.u[1002:])


def test_batch_axis_and_loop():
    plants = pc.FOPDT([1.0, 1.14, 1.3], T, 0.5)
    res = pc.simulate(plants, pc.NLADRC([0.5, 0.94, 1.5], 0.5, 2.0, 0.05, delta=0.1), 10.0, 0.05, observer=True)
    n = res.t.size
    assert res.eso.shape == (n, 3, 2) and res.disturbance_estimate.shape == (n, 3)
    assert res.total_disturbance.shape == (n, 3) and res.eso_measurement.shape == (n, 3)
    one = res.loop(1)
    assert one.eso.shape == (n, 2)
    np.testing.assert_array_equal(one.disturbance_estimate, res.disturbance_estimate[:, 1])
    np.testing.assert_array_equal(one.total_disturbance, res.total_disturbance[:, 1])
    alone = pc.simulate(plants[1], pc.NLADRC(0.94, 0.5, 2.0, 0.05, delta=0.1), 10.0, 0.05, observer=True)
    np.testing.assert_allclose(alone.eso, one.eso, rtol=0, atol=1e-12)


def test_plot_draws_estimates_against_the_truth():
    import matplotlib

    matplotlib.use("Agg")
    res = _run(pc.LADRC2(K / (T * 0.5), 1.0, 5.0, DT))
    fig = res.plot(observer=True)
    axes = fig.axes
    assert len(axes) == 3
    labels = [[ln.get_label() for ln in ax.get_lines()] for ax in axes]
    assert labels[0] == ["output y", "estimate z1"]
    assert labels[1] == ["rate of y_fb over each sample", "estimate z2"]
    assert labels[2] == ["true total disturbance f", "estimate z3"]
    np.testing.assert_array_equal(axes[2].get_lines()[1].get_ydata(), res.disturbance_estimate)
    one = pc.simulate(pc.FOPDT(K, T, L), pc.PADRC(0.94, 0.3, 1.0, pc.FOPDT(K, T, L), 0.1), 20.0, 0.1,
                      observer=True)
    fig1 = one.plot(observer=True)
    assert len(fig1.axes) == 2
    assert [ln.get_label() for ln in fig1.axes[0].get_lines()] == ["output y", "ESO measurement y_fb",
                                                                   "estimate z1"]
    with pytest.raises(ValueError, match="loop must be an integer in"):
        one.plot(observer=True, loop=1)
    import matplotlib.pyplot as plt

    plt.close("all")


def test_errors_name_what_is_missing():
    plant = pc.FOPDT(K, T, 0.5)
    with pytest.raises(ValueError, match="PI has no observer"):
        pc.simulate(plant, pc.PI(0.3, 0.2, 0.1), 1.0, 0.1, observer=True)
    with pytest.raises(TypeError, match="observer must be True or False"):
        pc.simulate(plant, pc.LADRC(1, 1, 1, 0.1), 1.0, 0.1, observer="yes")
    res = pc.simulate(plant, pc.LADRC(1, 1, 1, 0.1), 1.0, 0.1)
    with pytest.raises(ValueError, match=r"observer=True"):
        res.eso
    with pytest.raises(ValueError, match=r"observer=True"):
        res.plot(observer=True)
    with pytest.raises(TypeError, match="PI has no observer"):
        pc.PI(0.3, 0.2, 0.1).observer_record()


def test_memory_estimate_counts_the_record():
    from papercd.sim.memory import estimate_memory

    c = pc.LADRC2(1.0, 1.0, 1.0, 0.1)
    base = estimate_memory(pc.FOPDT(K, T, L), c, 1001, 100, dt=0.1)
    rec = estimate_memory(pc.FOPDT(K, T, L), c, 1001, 100, dt=0.1, observer=5)
    assert rec.total - base.total == 8 * 1001 * 100 * 5
