"""A run's memory is estimated before it is allocated, and a run beyond the limit is refused in one line."""

from __future__ import annotations

import pickle
import tracemalloc

import numpy as np
import pytest

import papercd as pc
from papercd.sim import set_record_cache
from papercd.sim.memory import (RunTooLargeError, estimate_memory, memory_limit, set_memory_limit, steps_of,
                                _parse_limit)

MODEL = pc.FOPDT(1.14, 2.43, 8.0)


@pytest.fixture
def limit():
    """Restore the memory limit after a test changes it."""
    old = set_memory_limit("default")
    yield set_memory_limit
    set_memory_limit(old)


def _traced_peak(plant, controller, **kw) -> int:
    """Peak bytes numpy allocates during one run (tracemalloc sees numpy's allocations)."""
    # compile and warm up outside the measurement: a 1 s run of the same loop (the same kernels and lazily built
    # tables; the records are sized by the run itself) -- the peaks measured after it equal those after a full
    # run to 1 % in every case below, at a quarter less CPU for the test
    pc.simulate(plant, controller, **{**kw, "t_end": kw.get("t_start", 0.0) + 1.0})
    tracemalloc.start()
    try:
        res = pc.simulate(plant, controller, **kw)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    del res
    return peak


CASES = {
    "PI, 1000 loops": (pc.FOPDT(np.linspace(1.0, 1.3, 1000), 2.43, 8.0), pc.PI(0.1, 0.05, 0.1), {}),
    "PI, long delay": (pc.FOPDT(1.14, 2.43, 8000.0), pc.PI(0.1, 0.05, 0.1), {}),
    "M-PADRC, 200 loops": (pc.FOPDT(np.linspace(1.0, 1.3, 200), 2.43, 8.0),
                           pc.MPADRC(0.94, 0.3, 1.0, MODEL, 4.0, 8.0, 0.1), {}),
    "delayed-input ADRC, long delay line": (pc.FOPDT(np.linspace(1.0, 1.3, 50), 2.43, 8.0),
                                            pc.DelayedInputADRC(0.94, 0.3, 1.0, 800.0, 0.1), {}),
    "varying speed, 100 loops": (pc.FOPDT(np.linspace(1.0, 1.3, 100), 2.43, 8.0), pc.PI(0.1, 0.05, 0.1),
                                 {"speed": lambda t: 1.0 - 0.5 * (t > 50.0)}),
    "per-loop noise": (pc.FOPDT(np.linspace(1.0, 1.3, 50), 2.43, 8.0), pc.LADRC(0.94, 0.3, 1.0, 0.1),
                       {"noise": pc.WhiteNoise(0.1, 0, 50)}),
    # its fuzzy table (7 MB) is shared by the loops: counted per loop, the estimate was 13.2 GiB for this
    # batch and refused the reproduction's Monte Carlo run
    "FuzzyPID-Smith, 1000 loops": (pc.FOPDT(np.linspace(1.0, 1.3, 1000), 2.43, 8.0),
                                   pc.FuzzyPIDSmith(0.1, 0.05, 0.0, MODEL, 0.1), {}),
}


#: long enough that every case's peak is over 12 MB (the records dominate), the speed case's step at 50 s inside:
#: 160 s gave the same ratios within 0.04 at 1.6 times the CPU (the numpy backend's cost is per step).
#: (numba's own allocations inside a kernel are not traced: its ratio carries their ~1-12 MB the estimate counts)
T_END = 100.0


@pytest.mark.parametrize("backend", ["numba", "numpy"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_estimate_matches_what_the_run_allocates(case, backend):
    plant, controller, kw = CASES[case]
    old = set_record_cache(0)  # records from np.empty, so that tracemalloc sees them
    try:
        peak = _traced_peak(plant, controller, t_end=T_END, dt=0.01, backend=backend, **kw)
    finally:
        set_record_cache(old)
    batch = max(plant.batch_size, controller.batch_size)
    est = estimate_memory(plant, controller, steps_of(T_END, 0.01), batch, dt=0.01,
                          signals={"setpoint": 1.0, "noise": kw.get("noise")}, speed=kw.get("speed"),
                          compiled=backend != "numpy")
    assert peak > 10 << 20  # large enough that the counted parts dominate
    assert 0.9 * peak <= est.total <= 1.1 * peak, (est.total / 2**20, peak / 2**20)


def test_huge_plant_delay_is_refused_before_any_allocation():
    # was: a RuntimeWarning of the int64 cast, then "negative dimensions are not allowed"
    plant = pc.FOPDT(1.14, 2.43, 9223372036854775807)
    with pytest.raises(RunTooLargeError) as info:
        pc.simulate(plant, pc.PI(0.1, 0.05, 0.01), t_end=30.0, dt=0.01)
    err = info.value
    assert err.parameters[0] == "plant.delay"
    text = str(err)
    assert "\n" not in text and "plant delay line" in text and "9.22e+20 steps" in text


def test_controller_sample_time_beyond_any_count_is_refused():
    # was: a numba TypingError dump ("Int value is too large")
    with pytest.raises(RunTooLargeError, match=r"controller ts / dt = 9.22e\+20 steps") as info:
        pc.simulate(MODEL, pc.PI(0.1, 0.05, 9223372036854775807.0), t_end=30.0, dt=0.01)
    assert info.value.parameters == ("controller.ts", "dt")


def test_a_run_over_the_limit_is_refused_naming_what_sizes_it(limit):
    plant = pc.FOPDT(np.linspace(1.0, 1.3, 100), 2.43, 8.0)
    kw = dict(t_end=160.0, dt=0.01)
    need = estimate_memory(plant, pc.PI(0.1, 0.05, 0.01), steps_of(160.0, 0.01), 100, dt=0.01,
                           signals={"setpoint": 1.0}).total
    limit(int(need * 0.5))
    with pytest.raises(RunTooLargeError) as info:
        pc.simulate(plant, pc.PI(0.1, 0.05, 0.01), **kw)
    assert info.value.parameters[:3] == ("t_end", "dt", "batch")
    assert "records y and u" in str(info.value) and "2 x 16,001 steps x 100 loops" in str(info.value)
    limit(int(need * 1.5))
    assert pc.simulate(plant, pc.PI(0.1, 0.05, 0.01), **kw).y.shape == (16001, 100)
    limit(None)  # no limit at all
    assert memory_limit()[0] is None


def test_given_records_are_not_counted(limit):
    plant = pc.FOPDT(np.linspace(1.0, 1.3, 100), 2.43, 8.0)
    out = (np.empty((16001, 100)), np.empty((16001, 100)))
    limit(4 << 20)  # records alone are 25.6 MB; everything else well under 4 MiB
    res = pc.simulate(plant, pc.PI(0.1, 0.05, 0.01), t_end=160.0, dt=0.01, out=out)
    assert res.y is out[0]
    with pytest.raises(RunTooLargeError):
        pc.simulate(plant, pc.PI(0.1, 0.05, 0.01), t_end=160.0, dt=0.01)


def test_a_slow_speed_function_is_checked_once_sampled(limit):
    # a function's minimum is unknown before it is sampled; its floor 3.2e-4 asks for 2.5e6 rows
    # (about 200 MB of transport delay line), four times the limit
    limit(50 << 20)
    with pytest.raises(RunTooLargeError, match="plant delay line") as info:
        pc.simulate(MODEL, pc.PI(0.1, 0.05, 0.01), t_end=20.0, dt=0.01,
                    speed=lambda t: np.where(t > 10.0, 3.2e-4, 1.0))
    assert "speed" in info.value.parameters


def test_limit_settings(limit, monkeypatch):
    monkeypatch.setenv("PAPERCD_MEMORY_LIMIT", "3GiB")
    assert memory_limit() == (3 * 2**30, "PAPERCD_MEMORY_LIMIT=3GiB")
    monkeypatch.setenv("PAPERCD_MEMORY_LIMIT", "off")
    assert memory_limit()[0] is None
    limit(12345)  # an explicit setting wins over the environment
    assert memory_limit() == (12345.0, "set_memory_limit(12345)")
    assert limit("default") == 12345
    assert _parse_limit("50%") == 0.5 and _parse_limit("500MB") == 500_000_000 and _parse_limit("2kib") == 2048
    for bad in ("-1", "lots", "150%"):
        with pytest.raises(ValueError, match="PAPERCD_MEMORY_LIMIT"):
            _parse_limit(bad)
    for bad in (0, -5, 1.5, 0.0, True, "half"):
        with pytest.raises(ValueError, match="limit"):
            limit(bad)


def test_the_error_survives_a_process_pool():
    err = RunTooLargeError("simulate(): too big", ("plant.delay", "dt"))
    back = pickle.loads(pickle.dumps(err))
    assert type(back) is RunTooLargeError and str(back) == str(err) and back.parameters == err.parameters


# ------------------------------------------------ after the run: metrics of a large batch
def test_numpy_metrics_of_a_large_batch_take_a_bounded_block_not_the_batch_again(monkeypatch):
    # was: compute_metrics' numpy path (the default install has no numba) made (N, B) temporaries, twice
    # the records: a batch that fit for its run could be killed computing its metrics. The block size is
    # made small here so that a small record stands for a large one.
    from papercd.sim import metrics as M

    rng = np.random.default_rng(0)
    n, b = 2001, 160
    t = np.arange(n) * 0.04
    y = 1.0 - np.exp(-t[:, None] / rng.uniform(1.0, 5.0, b)) + 0.01 * rng.standard_normal((n, b))
    u = np.cumsum(rng.standard_normal((n, b)), axis=0) * 0.01
    y[5, 7], u[100, 20] = np.nan, 1e9  # two unstable loops in different blocks
    r = np.ones((n, 1))
    one_pass = M.compute_metrics(t, r, y, u, windows=[(0.0, 40.0), (40.0, 80.0)], backend="numpy")
    unstable = M.is_unstable(y, u, r)
    monkeypatch.setattr(M, "_NUMPY_BLOCK", 4 * n)  # blocks of 4 loops
    tracemalloc.start()
    try:
        blocked = M.compute_metrics(t, r, y, u, windows=[(0.0, 40.0), (40.0, 80.0)], backend="numpy")
        peak_metrics = tracemalloc.get_traced_memory()[1]
        tracemalloc.reset_peak()
        unstable_blocked = M.is_unstable(y, u, r)
        peak_unstable = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    record = y.nbytes  # 2.6 MB; the result table itself is about 40 kB
    assert peak_metrics < 0.2 * record and peak_unstable < 0.1 * record  # one pass: 2x and 1.1x the record
    np.testing.assert_array_equal(unstable_blocked, unstable)
    assert unstable.sum() == 2 and unstable[[7, 20]].all()
    assert blocked[["loop", "window", "t0", "t1", "unstable"]].equals(
        one_pass[["loop", "window", "t0", "t1", "unstable"]])
    exact = ["overshoot_pct", "peak_dev", "max_abs_u", "max_abs_du", "rise_time"]  # no sums: the same bits
    np.testing.assert_array_equal(blocked[exact].to_numpy(), one_pass[exact].to_numpy())
    np.testing.assert_allclose(blocked[list(M.METRIC_NAMES)].to_numpy(), one_pass[list(M.METRIC_NAMES)].to_numpy(),
                               rtol=1e-12, atol=1e-15)  # the sums, to their rounding


# ------------------------------------------------------------------ the CD process
def _cd_setup(n_scans: int):
    import tomllib
    from pathlib import Path

    from papercd.app.cd import build_cd

    cfg = tomllib.loads((Path(__file__).resolve().parents[1] / "examples" / "cd_pilot_64.toml").read_text())
    cfg["run"]["n_scans"] = n_scans
    cfg["control"] = {"kind": "none"}  # no controller design: the process and its records are what is sized
    return cfg, build_cd(cfg)


def test_cd_estimate_matches_what_a_cd_run_allocates():
    from papercd.sim.cd_sim import simulate_cd
    from papercd.sim.memory import estimate_cd_memory

    _, setup = _cd_setup(300)
    kw = dict(gauge=setup.gauge, separator=setup.separator, disturbance=setup.disturbance, dt=0.1, speed=setup.speed)
    simulate_cd(setup.process, None, 2, **kw)  # imports and first calls outside the measurement
    tracemalloc.start()
    try:
        simulate_cd(setup.process, None, 300, **kw)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    est = estimate_cd_memory(setup.process, 300, dt=0.1, scan_time=20.0, speed=setup.speed, md=True)
    assert peak > 5 << 20 and est.parts[0][0] == "scan records"
    assert 0.9 * peak <= est.total <= 1.35 * peak, (est.total / 2**20, peak / 2**20)


def test_a_cd_run_over_the_limit_is_refused_before_it_allocates(limit):
    # was: no estimate at all; n_scans = 1e8 asked numpy for 149 GiB (a MemoryError, or an OOM kill for less)
    from papercd.sim.cd_sim import simulate_cd

    _, setup = _cd_setup(90)
    limit(1 << 30)
    tracemalloc.start()
    try:
        with pytest.raises(RunTooLargeError) as info:
            simulate_cd(setup.process, None, 10**8, gauge=setup.gauge, dt=0.1)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1 << 20  # refused before any record
    text = str(info.value)
    assert text.startswith("simulate_cd(): the run needs about") and "\n" not in text
    assert info.value.parameters[:2] in (("n_scans", "scan_time"), ("n_scans", "n_bins"))


def test_papercd_cd_over_the_limit_is_a_config_error_naming_n_scans(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from papercd.app import cd as app_cd
    from papercd.app.config import dump_toml
    from papercd.cli import app

    cfg, _ = _cd_setup(20_000)  # the open run and its outputs: about 1.4 GiB (a limit of 512 MiB)
    path = tmp_path / "cd.toml"
    path.write_text(dump_toml(cfg))
    calls = []
    monkeypatch.setattr(app_cd, "simulate_cd", lambda *a, **k: calls.append(1))
    monkeypatch.setenv("PAPERCD_MEMORY_LIMIT", "512MiB")
    old = set_memory_limit("default")  # the environment decides
    try:
        res = CliRunner().invoke(app, ["cd", str(path), "--out", str(tmp_path / "out")])
    finally:
        set_memory_limit(old)
    assert res.exit_code == 2, res.output
    line = " ".join(res.stderr.split())
    assert line.startswith("config error: run.n_scans: papercd cd: the runs and their outputs need about")
    assert "profiles table" in line and "PAPERCD_MEMORY_LIMIT" in line
    assert calls == [] and not (tmp_path / "out").exists()
