"""CD control as its own subpackage: the CDController protocol, CD kinds in one file, CDResult's plot and export."""

from __future__ import annotations

import importlib.util
import textwrap

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from papercd.app.cd import build_cd, run_cd_config
from papercd.app.config import ConfigError
from papercd.control import cd
from papercd.sim.cd_sim import CDResult, simulate_cd

MODULE = '''
import numpy as np

from papercd.control.cd import ZoneMapper, cd_kind


class IntegralCD:
    """u[k+1] = u[k] - gain * zones(profile), clipped to the range limits."""

    def __init__(self, mapper, limits, scan_time, gain):
        self.mapper, self.limits, self.ts, self.gain = mapper, limits, scan_time, gain
        self.reset()

    def reset(self, u0=0.0):
        self._u = np.broadcast_to(np.asarray(u0, float), (self.mapper.matrix.shape[0],)).copy()

    @property
    def last_u(self):
        return self._u.copy()

    def step(self, cd_profile):
        lo, hi = self.limits.u_min, self.limits.u_max
        self._u = np.clip(self._u - self.gain * self.mapper(cd_profile), lo, hi)
        return self._u.copy()

    def describe(self):
        return {"kind": "integral_cd", "gain": self.gain}


@cd_kind("integral_cd")
def design(process, limits, scan_time, *, filter_factor, gain=0.3, mapping="average"):
    mapper = ZoneMapper(process.G_model, process.model_map, mode=mapping, padding=process.model_padding)
    return IntegralCD(mapper, limits, scan_time, gain), {"gain": gain, "mapping": mapping}
'''

SMALL = {"machine": {"n_zones": 16, "zone_width_mm": 60.0, "n_bins": 96},
         "disturbance": {"seed": 1, "smooth_std": 0.5, "smooth_correlation": 3.0},
         "run": {"n_scans": 12, "dt": 1.0}, "control": {"start_scan": 2}}


@pytest.fixture
def new_kind(tmp_path, monkeypatch):
    monkeypatch.setattr(cd.base, "CD_KINDS", dict(cd.base.CD_KINDS))
    path = tmp_path / "my_cd_kind.py"
    path.write_text(textwrap.dedent(MODULE))
    spec = importlib.util.spec_from_file_location("my_cd_kind_for_test", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _config(**control):
    return {**SMALL, "control": {**SMALL["control"], **control}}


def test_builtin_controllers_are_cd_controllers():
    for kind in ("mpadrc", "pi", "qp", "mpc"):
        ctrl = build_cd(_config(kind=kind)).controller
        assert isinstance(ctrl, cd.CDController), kind
    assert build_cd(_config(kind="none")).controller is None
    assert not isinstance(object(), cd.CDController)
    assert sorted(cd.cd_kinds()) == ["mpadrc", "mpc", "none", "pi", "qp"]
    assert set(cd.cd_kind_options("qp")) == {"scan_delay", "weight_u", "weight_bend", "move_filter"}


def test_a_cd_kind_in_one_module_is_known_to_the_configuration(new_kind):
    setup = build_cd(_config(kind="integral_cd", gain=0.5))
    assert isinstance(setup.controller, new_kind.IntegralCD) and isinstance(setup.controller, cd.CDController)
    assert setup.info == {"kind": "integral_cd", "gain": 0.5, "mapping": "average"}
    assert build_cd(_config(kind="integral_cd")).controller.gain == 0.3  # the design function's default
    with pytest.raises(ConfigError, match=r"^config error: control\.gain: must be a number \(got '0.5'\)$"):
        build_cd(_config(kind="integral_cd", gain="0.5"))
    with pytest.raises(ConfigError, match=r"control\.prediction: unknown key \(allowed in \[control\]: kind, "
                                          r"start_scan, .*move_filter, .*, gain\)"):
        build_cd(_config(kind="integral_cd", prediction=3))
    with pytest.raises(ConfigError, match=r"control\.gain: unknown key"):
        build_cd(_config(kind="qp", gain=0.5))  # an option of another kind


def test_the_new_kind_runs_in_closed_loop(new_kind, tmp_path):
    setup = build_cd(_config(kind="integral_cd", gain=0.5))
    res = simulate_cd(setup.process, setup.controller, 12, gauge=setup.gauge, separator=setup.separator,
                      disturbance=setup.disturbance, dt=1.0, control_start=2)
    # the command after scan k is the controller's law on the profile it was given (independently recomputed)
    mapper = setup.controller.mapper
    u = np.zeros(16)
    for k in range(2, 11):
        u = np.clip(u - 0.5 * mapper(res.cd[k]), -20.0, 20.0)
        np.testing.assert_allclose(res.u[k + 1], u, rtol=0, atol=1e-12)
    m = run_cd_config(_config(kind="integral_cd", gain=0.5), tmp_path / "out")
    assert m["reduction_ratio"] > 1.0
    summary = pd.read_json(tmp_path / "out" / "summary.json", typ="series")
    assert summary["config"]["control"]["gain"] == 0.5 and summary["controller"]["kind"] == "integral_cd"


def test_a_taken_cd_kind_and_a_wrong_signature_are_refused(new_kind):
    with pytest.raises(ValueError, match="CD kind 'qp' is already registered"):
        cd.cd_kind("qp")(lambda process, limits, scan_time, *, filter_factor: (None, {}))
    with pytest.raises(ValueError, match="must take \\(process, limits, scan_time, \\*, filter_factor"):
        cd.cd_kind("other")(lambda process, scan_time: (None, {}))
    with pytest.raises(TypeError, match="unknown option\\(s\\) gian"):
        cd.design_cd("integral_cd", build_cd(SMALL).process, None, 20.0, filter_factor=0.6, gian=1.0)


# ----------------------------------------------------------------------------- CDResult: plot and export
@pytest.fixture(scope="module")
def run():
    setup = build_cd(_config(kind="pi"))
    return simulate_cd(setup.process, setup.controller, 12, gauge=setup.gauge, separator=setup.separator,
                       disturbance=setup.disturbance, dt=1.0, control_start=2)


def test_cdresult_exports_its_tables(run, tmp_path):
    assert isinstance(run, CDResult)
    for table, frame, rows in (("trend", run.to_pandas(), 12), ("profiles", run.profiles_frame(), 12 * 96),
                               ("actuators", run.actuators_frame(), 12 * 16)):
        p = run.to_parquet(tmp_path / f"{table}.parquet", table=table)
        back = pd.read_parquet(p)
        assert len(back) == rows
        pd.testing.assert_frame_equal(back, frame)
        c = run.to_csv(tmp_path / f"{table}.csv", table=table)
        pd.testing.assert_frame_equal(pd.read_csv(c), frame, check_exact=False, rtol=1e-12)
    meta = pq.read_schema(tmp_path / "trend.parquet").metadata[b"papercd"].decode()
    assert meta == repr(run.meta)
    with pytest.raises(ValueError, match="table must be one of 'trend', 'profiles', 'actuators'"):
        run.to_parquet(tmp_path / "x.parquet", table="zones")


def test_cdresult_plot(run):
    from papercd._plotting import pyplot

    fig = run.plot()
    try:
        image = next(a for a in fig.axes if a.images).images[0].get_array()
        dev = run.profile - run.profile.mean(axis=1, keepdims=True)
        np.testing.assert_allclose(np.asarray(image), dev)  # the heat map shows the profile deviation
        lines = [ln for a in fig.axes for ln in a.get_lines() if len(ln.get_xdata()) == run.n_scans]
        np.testing.assert_allclose(lines[0].get_ydata(), run.two_sigma("true"))
    finally:
        pyplot().close(fig)
    with pytest.raises(ValueError, match="kind must be 'true' or 'measured'"):
        run.plot(kind="raw")
