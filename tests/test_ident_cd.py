"""CD identification (papercd.ident.identify_cd): bump tests simulated by papercd's CD engine.

The records come from :func:`papercd.sim.simulate_cd` (the scanning gauge's
diagonal path, MD variation, a static CD profile and gauge noise), with a
true map that differs from the nominal one (shift and edge shrinkage), so the
identified response, mapping and dynamics are checked against the process
the simulator ran.
"""

from __future__ import annotations

import tomllib

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from papercd.app.cd import CDConfig, build_cd
from papercd.app.identify_cd import write_bump_test
from papercd.cli import app
from papercd.ident import BumpTest, IdentificationError, identify_cd
from papercd.plant import FOPDT, Sine
from papercd.plant.cd import CDDisturbance, CDProcess, SpatialResponse
from papercd.plant.scanner import ScanningGauge
from papercd.sim.cd_sim import simulate_cd


def bump_record(*, noise=0.05, dynamics=(1.14, 2.43, 8.0), zones=None, n_scans=30, bidirectional=False,
                start=5, seed=3, n_zones=64, n_bins=400, response=SpatialResponse(), amplitude=2.0):
    proc = CDProcess(n_zones=n_zones, n_bins=n_bins, edge_shrinkage_ratio=1.5, shift_mm=12.0,
                     dynamics=FOPDT(*dynamics), response=response)
    zones = np.arange(3, n_zones, 6) if zones is None else np.asarray(zones)
    bump = BumpTest(n_zones, zones, amplitude * np.where(np.arange(zones.size) % 2, -1.0, 1.0), start, 20.0)
    res = simulate_cd(proc, bump, n_scans, gauge=ScanningGauge(n_bins, 20.0, noise_std=noise, seed=seed,
                                                               bidirectional=bidirectional),
                      disturbance=CDDisturbance(smooth_std=0.5, md=Sine(0.3, 300.0), seed=1), dt=0.1,
                      control_start=0)
    return proc, zones, res


def check_recovered(r, proc, dynamics):
    true = {"gain": dynamics[0], "time_constant": dynamics[1], "delay": dynamics[2],
            "width": proc.response.width * proc.model_map.mean_spacing / proc.true_map.mean_spacing,
            "attenuation": proc.response.attenuation, "divergence": proc.response.divergence}
    for k, v in true.items():
        lo, hi = r.ci[k]
        assert lo <= v <= hi, f"{k}: true {v} outside [{lo}, {hi}]"
    c_true = proc.true_map.centres[r.zones]
    inside = (r.centres_ci[:, 0] <= c_true) & (c_true <= r.centres_ci[:, 1])
    assert inside.mean() >= 0.8, (r.centres - c_true, r.centres_se)
    # the identified map of every zone, bumped or not, is the true one within a tenth of a bin
    assert np.max(np.abs(np.asarray(r.mapping["boundaries"]) - proc.true_map.boundaries)) < 0.1


def test_bump_test_schedule():
    b = BumpTest(8, [2, 5], [1.0, -0.5], 3, 20.0, end_scan=6)
    b.reset(np.zeros(8))
    profiles = [b.profile(0)] + [b.step(None) for _ in range(7)]
    assert [p[2] for p in profiles] == [0, 0, 0, 1, 1, 1, 0, 0]
    assert [p[5] for p in profiles] == [0, 0, 0, -0.5, -0.5, -0.5, 0, 0]
    assert all(np.count_nonzero(p) in (0, 2) for p in profiles)
    with pytest.raises(ValueError, match="zones"):
        BumpTest(8, [9], 1.0, 3, 20.0)


@pytest.mark.parametrize("noise", [0.02, 0.1])
def test_paper_process_response_mapping_and_dynamics(noise):
    proc, zones, res = bump_record(noise=noise)
    r = identify_cd(res.scan, res.u, scan_time=20.0, nominal_map=proc.model_map, zone_width_mm=proc.zone_width_mm,
                    bin_width_mm=proc.bin_width_mm)
    check_recovered(r, proc, (1.14, 2.43, 8.0))
    assert list(r.zones) == list(zones)
    mp = r.mapping
    # shrinkage with its edge profile and the offset of the true map (12 mm shift, edge/centre 1.5)
    assert mp["mean_shrinkage"] == pytest.approx(proc.mean_shrinkage, abs=0.003)
    assert mp["edge_shrinkage_ratio"] == pytest.approx(1.5, abs=0.15)
    assert mp["shift_mm"] == pytest.approx(12.0, abs=1.5)
    # each bumped zone's alignment against the controller's (nominal) map: the 12 mm shift, in bins
    true_align = proc.true_map.centres[zones] - proc.model_map.centres[zones]
    assert np.max(np.abs(r.alignment - true_align)) < 0.15
    assert r.noise_std == pytest.approx(noise, rel=0.15)


def test_slow_delay_dominant_dynamics_bidirectional_second_test():
    """Another process (slower, delay-dominant, a narrower response), a bidirectional gauge, two tests."""
    dyn = (0.8, 30.0, 45.0)
    resp = SpatialResponse(1.8, 9.0, 0.1)
    proc, z1, res1 = bump_record(dynamics=dyn, zones=np.arange(2, 64, 8), n_scans=40, bidirectional=True,
                                 response=resp, noise=0.03)
    _, z2, res2 = bump_record(dynamics=dyn, zones=np.arange(6, 64, 8), n_scans=40, bidirectional=True,
                              response=resp, noise=0.03, seed=8)
    r = identify_cd([res1.scan, res2.scan], [res1.u, res2.u], scan_time=20.0, bidirectional=True,
                    nominal_map=proc.model_map)
    assert sorted(r.zones) == sorted(set(z1) | set(z2))
    check_recovered(r, proc, dyn)


def test_bad_bump_tests():
    proc, zones, res = bump_record(zones=[10, 30], n_scans=12)
    with pytest.raises(IdentificationError, match="at least two"):
        u = res.u.copy()
        u[:, 30] = 0.0
        identify_cd(res.scan, u)
    with pytest.raises(IdentificationError, match="no excitation"):
        identify_cd(res.scan, np.zeros_like(res.u))
    scans = res.scan.copy()
    scans[4, 7] = np.nan
    with pytest.raises(IdentificationError, match="scan 4, bin 7"):
        identify_cd(scans, res.u)
    with pytest.raises(IdentificationError, match="one per scan"):
        identify_cd(res.scan, res.u[:-1])
    with pytest.raises(TypeError):
        identify_cd(res.scan, res.u, scan=20.0)


def test_identify_cd_command_and_the_model_in_papercd_cd(tmp_path):
    proc, zones, res = bump_record()
    bumps = write_bump_test(tmp_path / "bumps", res, proc, 20.0)
    runner = CliRunner()
    out = tmp_path / "cdid"
    r = runner.invoke(app, ["identify-cd", str(bumps), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert {p.name for p in out.iterdir()} == {"cd_model.toml", "bumps.png", "mapping.png", "report.md"}
    model = tomllib.loads((out / "cd_model.toml").read_text())["model"]
    assert set(model) == {"gain", "time_constant", "delay", "width", "attenuation", "divergence", "boundaries"}
    assert len(model["boundaries"]) == 65
    # a CD configuration with the true (shifted) process takes the file as its controller's model
    cfg = (f'[machine]\nn_zones = 64\nn_bins = 400\nedge_shrinkage_ratio = 1.5\n\n[misalignment]\nshift_mm = 12.0\n\n'
           f'[control]\nkind = "pi"\nmodel = "{out / "cd_model.toml"}"\n\n[run]\nn_scans = 12\n')
    (tmp_path / "cd.toml").write_text(cfg)
    r = runner.invoke(app, ["cd", str(tmp_path / "cd.toml"), "--out", str(tmp_path / "run")])
    assert r.exit_code == 0, r.output
    m = pd.read_csv(tmp_path / "run" / "metrics.csv")
    assert np.isfinite(m["two_sigma_after"].iloc[0])
    # the identified map is the true one: the controller's map moved by the shift the nominal map lacks
    setup = build_cd(CDConfig.model_validate({"machine": {"n_zones": 64, "n_bins": 400, "edge_shrinkage_ratio": 1.5},
                                              "control": {"kind": "pi", "model": model}}))
    assert setup.info["controller_model"] == "control.model"
    # a bad file name or a model of the wrong size: one line naming control.model, exit 2
    (tmp_path / "bad.toml").write_text(cfg.replace(str(out / "cd_model.toml"), "missing.toml"))
    r = runner.invoke(app, ["cd", str(tmp_path / "bad.toml"), "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "control.model" in r.stderr and "file not found" in r.stderr
    small = cfg.replace("n_zones = 64", "n_zones = 32")
    (tmp_path / "small.toml").write_text(small)
    r = runner.invoke(app, ["cd", str(tmp_path / "small.toml"), "--out", str(tmp_path / "y")])
    assert r.exit_code == 2 and "control.model.boundaries has 65 values" in r.stderr


def test_a_model_table_equal_to_the_nominal_model_changes_nothing():
    """[control.model] with the process's own map, response and dynamics gives the default run exactly."""
    base = {"machine": {"n_zones": 24, "n_bins": 120}, "run": {"n_scans": 10},
            "disturbance": {"smooth_std": 0.5, "seed": 2}, "control": {"kind": "pi"}}
    setup = build_cd(CDConfig.model_validate(base))
    proc = setup.process
    model = {"gain": 1.14, "time_constant": 2.43, "delay": 8.0, "width": 2.2, "attenuation": 7.0,
             "divergence": 0.15, "boundaries": proc.model_map.boundaries.tolist()}
    with_model = build_cd({**base, "control": {"kind": "pi", "model": model}})
    assert with_model.info.pop("controller_model") == "control.model"  # the table was taken, not ignored
    assert with_model.info == setup.info  # the same design
    # the closed loop papercd cd runs (its figures and files are tested in test_cd_sim.py): the same bits
    runs = [simulate_cd(s.process, s.controller, 10, gauge=s.gauge, separator=s.separator,
                        disturbance=s.disturbance, dt=s.config.run.dt, speed=s.speed,
                        control_start=s.config.control.start_scan) for s in (setup, with_model)]
    np.testing.assert_array_equal(runs[0].u, runs[1].u)
    np.testing.assert_array_equal(runs[0].scan, runs[1].scan)
    assert np.ptp(runs[0].u) > 0  # the controller acted
