"""A controller kind is one class: defined in a new module, it is known to the registry, the
configuration schema, the tuner and the engine without another file being edited."""

from __future__ import annotations

import importlib.util
import textwrap

import numpy as np
import pytest

import papercd as pc
from papercd.app.config import ConfigError, build_simulation, controller_kinds, validate_config
from papercd.control import registry
from papercd.sim import fast
from papercd.tuning import tune
from papercd.tuning.robust import search_box

# An integral-only controller u = ki * integral(e), written as a user would write a new kind.
MODULE = '''
import numpy as np

import control as ct

from papercd.control.base import Controller, LinearForm


class IntegralOnly(Controller):
    """u[k] = ki ts sum e (forward Euler), tracking anti-windup on the applied command."""

    kind = "integral_only"
    param_names = ("ki",)
    state_names = ("integral",)

    def __init__(self, ki, ts, *, u_min=None, u_max=None, rate_limit=None, u0=0.0):
        super().__init__(ts, u_min=u_min, u_max=u_max, rate_limit=rate_limit, u0=u0)
        self.ki = np.atleast_1d(np.asarray(ki, dtype=float))
        self._finish_init()

    @classmethod
    def search_space(cls, K, T, l):
        return [("ki", 0.05 / (K * (T + l)), 5.0 / (K * (T + l)))]

    def _reset_states(self, batch_size):
        self.integral = np.broadcast_to(self._u_last, (batch_size,)).astype(float).copy()
        self._e = np.zeros(batch_size)

    def _control(self, r, y):
        self._e = r - y
        return self.integral

    def _commit(self, u):
        self.integral = u + self.ki * self.ts * self._e

    def _bumpless(self, r, y, u):
        self.integral = u.copy()

    def linear_form(self, index=0):
        ki, ts = self._p("ki", index), self.ts
        cont = ct.ss([[0.0]], [[1.0, -1.0]], [[ki]], [[0.0, 0.0]])
        disc = ct.ss([[1.0]], [[ki * ts, -ki * ts]], [[1.0]], [[0.0, 0.0]], ts)
        return LinearForm(cont, disc)


class UnnamedSubclass(IntegralOnly):
    """Sets no kind of its own: not registered."""
'''


@pytest.fixture
def new_kind(tmp_path, monkeypatch):
    """Import MODULE from a fresh file; the registry is restored afterwards."""
    monkeypatch.setattr(registry, "CONTROLLERS", dict(registry.CONTROLLERS))
    path = tmp_path / "my_controllers.py"
    path.write_text(textwrap.dedent(MODULE))
    spec = importlib.util.spec_from_file_location("my_controllers_for_test", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


CONFIG = {
    "simulation": {"t_end": 120.0, "dt": 0.1},
    "plant": {"gain": 1.14, "time_constant": 2.43, "delay": 8.0},
    "controller": {"kind": "integral_only", "ki": 0.02, "u_max": 5.0},
    "disturbance": [{"type": "step", "time": 60.0, "size": -0.5}],
}


def test_definition_registers_the_kind(new_kind):
    cls = new_kind.IntegralOnly
    assert registry.CONTROLLERS["integral_only"] is cls
    assert registry.controller_class("integral_only") is cls
    assert "integral_only" in registry.tunable_kinds()
    assert new_kind.UnnamedSubclass not in registry.CONTROLLERS.values()
    c = registry.make_controller("integral_only", ki=0.1, ts=0.5)
    assert isinstance(c, cls) and c.step(1.0, 0.0) == 0.0 and c.step(1.0, 0.0) == pytest.approx(0.05)


def test_the_configuration_schema_accepts_the_new_kind(new_kind):
    assert controller_kinds()["integral_only"] is new_kind.IntegralOnly
    setup = build_simulation(CONFIG)
    assert type(setup["controller"]) is new_kind.IntegralOnly and setup["controller"].ts == 0.1
    with pytest.raises(ConfigError, match=r"controller\.kp: unknown parameter for controller kind 'integral_only' "
                                          r"\(allowed: ki, u0, ts, u_min, u_max, rate_limit\)"):
        validate_config({**CONFIG, "controller": {"kind": "integral_only", "ki": 0.02, "kp": 1.0}})
    with pytest.raises(ConfigError, match=r"controller\.ki: required by controller kind 'integral_only'"):
        validate_config({**CONFIG, "controller": {"kind": "integral_only"}})
    # it runs on the numpy engine: a class with no registered compiled kernel (subclasses neither)
    res = pc.simulate(**setup)
    # the same loop with papercd's PI at kp = 0 (the same integrator and anti-windup)
    ref = pc.simulate(**{**setup, "controller": pc.PI(kp=0.0, ki=0.02, ts=0.1, u_max=5.0)})
    np.testing.assert_allclose(res.y, ref.y, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.u, ref.u, rtol=0, atol=1e-12)
    assert not res.unstable and res.u.max() > 0.5
    ctl = setup["controller"]
    assert fast.unsupported_reason(None, ctl) in (
        "no compiled kernel for controller IntegralOnly",
        'numba is not installed (pip install ".[fast]" in the source folder, or "papercd[fast]")')


def test_the_tuner_searches_the_class_box(new_kind):
    plant = pc.FOPDT(1.14, 2.43, 8.0)
    box = search_box("integral_only", plant)
    assert box == new_kind.IntegralOnly.search_space(1.14, 2.43, 8.0)
    res = tune("integral_only", plant, budget=8, ms_max=2.0)
    assert res.settings["search_box"] == {"ki": box[0][1:]}
    lo, hi = box[0][1:]
    assert lo <= res.params["ki"] <= hi
    assert res.feasible and isinstance(res.controller, new_kind.IntegralOnly)
    # the margins the tuner reports are those of the class's own linear form
    m = pc.analysis.margins(plant, res.controller, discrete=True)
    centre = int(np.argmin(np.abs(res.plants.gain - 1.14) + np.abs(res.plants.delay - 8.0)
                           + np.abs(res.plants.time_constant - 2.43)))
    assert res.report.ms[centre] == pytest.approx(m.ms, rel=1e-6)


def test_a_taken_kind_is_refused_at_definition(new_kind):
    src = MODULE.replace('kind = "integral_only"', 'kind = "pi"')
    ns: dict = {}
    with pytest.raises(ValueError, match="controller kind 'pi' is already registered for PI"):
        exec(compile(src, "clash.py", "exec"), ns)  # noqa: S102 - the test's own module text
    assert registry.CONTROLLERS["pi"] is pc.PI


def test_kind_names_are_checked():
    with pytest.raises(ValueError, match="kind must be a lower-case name"):
        registry.register_controller("Integral Only", pc.PI)
