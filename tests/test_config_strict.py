"""One configuration mechanism: every table of every configuration is strict, and every error is one line.

The schemas are walked, not listed: a table added later is checked too.
"""

from __future__ import annotations

import copy
import math
import typing
from pathlib import Path

import pytest
from pydantic import BaseModel

from papercd.app import _schema
from papercd.app.cd import CDConfig, build_cd
from papercd.app.config import ConfigError, SimulationConfig, build_simulation, load_config, validate_config
from papercd.app.sweep import SweepTable, sweep_runs, sweep_table
from papercd.app.view import load_view_config
from papercd.runtime.config import (CDRunConfig, CDTwinConfig, LoopRunConfig, LoopTwinConfig, load_run_config,
                                    load_twin_config)
from papercd.tuning.robust import DEFAULT_UNCERTAINTY

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
ROOTS = (SimulationConfig, CDConfig, SweepTable, LoopTwinConfig, CDTwinConfig, LoopRunConfig, CDRunConfig)


def _tables(root: type[BaseModel]) -> set[type[BaseModel]]:
    seen: set[type[BaseModel]] = set()
    stack = [root]
    while stack:
        m = stack.pop()
        if m in seen:
            continue
        seen.add(m)
        for f in m.model_fields.values():
            inner = [f.annotation]
            while inner:
                a = inner.pop()
                if isinstance(a, type) and issubclass(a, BaseModel):
                    stack.append(a)
                inner.extend(typing.get_args(a))
    return seen


@pytest.mark.parametrize("root", ROOTS, ids=lambda r: r.__name__)
def test_every_table_is_strict(root):
    tables = _tables(root)
    assert len(tables) >= (3 if root is SweepTable else 9)
    for t in tables:
        assert issubclass(t, _schema.Table), t
        cfg = t.model_config
        assert (cfg["strict"], cfg["extra"], cfg["allow_inf_nan"]) == (True, "forbid", False), t


# ------------------------------------------------------------------- CD: every numeric key of every table
def _cd_numeric_fields():
    out = []
    for name, f in CDConfig.model_fields.items():
        if not (isinstance(f.annotation, type) and issubclass(f.annotation, BaseModel)):
            continue
        for key, g in f.annotation.model_fields.items():
            default = g.get_default(call_default_factory=True)
            if isinstance(default, (int, float)) and not isinstance(default, bool):
                out.append((name, key, default))
    return out


CD_NUMERIC = _cd_numeric_fields()


def test_the_cd_walk_finds_the_numbers():
    keys = {f"{t}.{k}" for t, k, _ in CD_NUMERIC}
    assert {"machine.n_zones", "scanner.scan_time", "control.ms_max", "run.n_scans", "limits.u_min"} <= keys
    assert len(keys) > 40


@pytest.mark.parametrize("table, key, default", CD_NUMERIC, ids=[f"{t}.{k}" for t, k, _ in CD_NUMERIC])
def test_cd_numbers_refuse_strings_bools_and_non_finite(table, key, default):
    for bad, what in ((str(default), "must be a number"), (True, "must be a number (got true)"),
                      (math.inf, "must be finite (got inf)"), (math.nan, "must be finite (got nan)")):
        if isinstance(default, int) and what.startswith("must be a number"):
            what = what.replace("a number", "an integer")
        with pytest.raises(ConfigError) as err:
            build_cd({table: {key: bad}})
        text = str(err.value)
        if isinstance(default, int) and bad in (math.inf, math.nan):
            what = "must be an integer"
        if key == "speed" and what.startswith("must be a number"):  # a number or a {times, values} table
            what = "must be a relative speed > 0 or a table {times, values}"
        assert text.startswith(f"config error: {table}.{key}: {what}"), text


def test_the_issue_cases():
    with pytest.raises(ConfigError, match=r"^config error: machine\.n_zones: must be an integer \(got '64'\)$"):
        build_cd({"machine": {"n_zones": "64"}})
    with pytest.raises(ConfigError, match=r"^config error: control\.ms_max: must be finite \(got inf\)$"):
        build_cd({"control": {"ms_max": math.inf}})
    with pytest.raises(ConfigError, match=r"^config error: scanner\.bidirectional: must be true or false \(got 1\)$"):
        build_cd({"scanner": {"bidirectional": 1}})
    sim = load_config(EXAMPLES / "simulate_pi.toml")
    bad = copy.deepcopy(sim)
    bad["controller"]["kp"] = True
    with pytest.raises(ConfigError, match=r"^config error: controller\.kp: must be a number or a list of numbers "
                                          r"\(got true\)$"):
        validate_config(bad)
    bad = copy.deepcopy(sim)
    bad["tuning"] = {"ms_max": math.inf}
    with pytest.raises(ConfigError, match=r"^config error: tuning\.ms_max: must be finite \(got inf\)$"):
        validate_config(bad)
    bad = copy.deepcopy(sim)
    bad["plant"]["gain"] = "1.14"
    with pytest.raises(ConfigError, match=r"^config error: plant\.gain: must be a number \(got '1.14'\)$"):
        validate_config(bad)


def test_controller_parameters_take_the_type_of_their_default():
    mp = load_config(EXAMPLES / "simulate_mpadrc.toml")
    for key, bad, what in (("feedback", 1, "must be a string (got 1)"),
                           ("speed_scheduled", "yes", "must be true or false (got 'yes')"),
                           ("speed_scheduled", 1, "must be true or false (got 1)"),
                           ("pm", "2", "must be a number or a list of numbers (got '2')")):
        bad_cfg = copy.deepcopy(mp)
        bad_cfg["controller"][key] = bad
        with pytest.raises(ConfigError) as err:
            validate_config(bad_cfg)
        assert str(err.value) == f"config error: controller.{key}: {what}"
    ok = copy.deepcopy(mp)
    ok["controller"].update(feedback="weighted", speed_scheduled=False)
    assert build_simulation(ok)["controller"].feedback == "weighted"


@pytest.mark.parametrize("sweep, message", [
    ({"mode": "grid", "chunk_size": "10", "params": {"plant.gain": [1.0]}}, "sweep.chunk_size: must be an integer"),
    ({"mode": "random", "runs": 2, "params": {"plant.gain": {"low": 1.0, "high": math.inf}}},
     "sweep.params.plant.gain.high: must be finite (got inf)"),
    ({"mode": "grid", "params": {"plant": {"gain": [1.0, True]}}}, "sweep.params.plant.gain.values[1]: must be a number"),
    ({"mode": "random", "runs": 2, "params": {"plant.gain": {"mean": 1.0, "std": -1.0}}},
     "sweep.params.plant.gain.std: must be >= 0 (got -1.0)"),
])
def test_sweep_tables_are_strict(sweep, message):
    with pytest.raises(ConfigError) as err:
        sweep_runs({"sweep": sweep})
    assert str(err.value).startswith(f"config error: {message}")


# ------------------------------------------------------------------- one copy of the shared defaults
def test_defaults_are_the_library_ones():
    import inspect

    from papercd.sim.metrics import compute_metrics
    from papercd.tuning import tune

    cfg = validate_config(load_config(EXAMPLES / "simulate_pi.toml"))
    from papercd.app.config import MetricsTable, TuningTable

    t, m = TuningTable(), MetricsTable()
    assert t.uncertainty.model_dump() == DEFAULT_UNCERTAINTY
    sig = inspect.signature(tune).parameters
    assert (t.ms_max, t.objective, t.budget, t.seed) == tuple(sig[k].default for k in ("ms_max", "objective",
                                                                                         "budget", "seed"))
    msig = inspect.signature(compute_metrics).parameters
    assert (m.band, m.bound, m.ss_span) == tuple(msig[k].default for k in ("band", "bound", "ss_span"))
    assert cfg.simulation.dt > 0


# ------------------------------------------------------------------- every shipped example still validates
@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.toml")), ids=lambda p: p.name)
def test_every_example_is_valid(path):
    data = load_config(path)
    if path.name.startswith("cd_"):
        setup = build_cd(data)
        assert setup.config.machine.n_zones >= 1
    elif path.name.startswith("twin_"):
        assert load_twin_config(data).twin.endpoint.startswith("opc.tcp://127.0.0.1:")
    elif path.name.startswith("run_"):
        assert load_run_config(data).server.user
    elif path.name.startswith("view_"):
        assert load_view_config(data).view.host == "127.0.0.1"
    elif path.name.startswith("sweep_"):
        assert sweep_table(data).params
        names, values = sweep_runs(data)
        assert names and all(v.size == next(iter(values.values())).size for v in values.values())
        build_simulation({k: v for k, v in data.items() if k != "sweep"})
    else:
        assert build_simulation(data)["controller"] is not None
