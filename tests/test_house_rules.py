"""House rules read from the code: ``import control as ct``, one pyplot import point, ``**kwargs`` only to pass through."""

from __future__ import annotations

import ast
import functools
import importlib
import inspect
import pkgutil
from pathlib import Path

import pytest

import papercd as pc

ROOT = Path(__file__).resolve().parents[1]
SOURCES = sorted((ROOT / "src").rglob("*.py")) + sorted((ROOT / "tests").rglob("*.py")) \
    + sorted((ROOT / "benchmarks").rglob("*.py"))


@functools.lru_cache(maxsize=None)
def _imports(path: Path) -> tuple:
    """(line, imported name, alias) of every absolute import in a file (parsed once for both tests below)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name, a.asname) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and not node.level:
            found += [(node.lineno, f"{node.module}.{a.name}", a.asname) for a in node.names]
    return tuple(found)


def test_python_control_is_imported_as_ct():
    bad = [f"{p.relative_to(ROOT)}:{line}" for p in SOURCES for line, name, asname in _imports(p)
           if name == "control" and asname != "ct"]
    assert len(SOURCES) > 60
    assert not bad, "import control as ct: " + ", ".join(bad)


def test_pyplot_has_one_import_point():
    src = [p for p in SOURCES if p.is_relative_to(ROOT / "src")]
    where = {str(p.relative_to(ROOT / "src")) for p in src for _, name, _ in _imports(p)
             if name in ("matplotlib.pyplot", "matplotlib.pylab")}
    assert where == {"papercd/_plotting.py"}


# --------------------------------------------------------------------------- **kwargs
#: the public callables that take **name, and why: each passes names on to something that checks them
PASS_THROUGH = {
    "papercd.control.registry.make_controller": "the kind's constructor arguments",
    "papercd.control.base.Controller.set_params": "the controller's parameter names",
    "papercd.control.cd.base.design_cd": "the CD kind's options",
    "papercd.tuning.robust.tune": "constructor arguments held fixed",
    "papercd.tuning.front.tune_front": "tune()'s arguments, the same at every point of the front",
    "papercd.plant.cd.CDProcess.replace": "the process's fields",
    "papercd.plant.cd.MultiBeamCDProcess.replace": "every beam's CDProcess.replace",
    "papercd.runtime.browse.browse_sync": "browse()'s options",
    "papercd.view.sources.RuntimeSource": "its base class's constructor arguments",
}
#: the public callables whose **name is free-form data by design (every name is a field of a record)
FREE_FORM = {
    "papercd.runtime.loop.AuditLog.write": "the event's fields",
    "papercd.runtime.loop.ControlLoop.raise_fault": "the fault's details",
    "papercd.view.store.state_header": "further keys of the page's state record",
}


def _public_callables():
    for m in pkgutil.walk_packages(pc.__path__, "papercd."):
        if any(part.startswith("_") for part in m.name.split(".")) or m.name.endswith("cli"):
            continue
        module = importlib.import_module(m.name)
        for name in getattr(module, "__all__", []):
            obj = getattr(module, name, None)
            if getattr(obj, "__module__", "") != module.__name__:
                continue
            if inspect.isfunction(obj):
                yield f"{module.__name__}.{name}", obj
            elif inspect.isclass(obj) and not getattr(obj, "_is_protocol", False):
                for attr, member in vars(obj).items():
                    if attr.startswith("_") and attr != "__init__":
                        continue
                    fn = member.__func__ if isinstance(member, (classmethod, staticmethod)) else member
                    if inspect.isfunction(fn):
                        yield f"{module.__name__}.{name}.{attr}".replace(".__init__", ""), fn


def test_kwargs_only_where_names_are_passed_on():
    found = {qual for qual, fn in _public_callables()
             if any(p.kind is p.VAR_KEYWORD for p in inspect.signature(fn).parameters.values())}
    assert found == set(PASS_THROUGH) | set(FREE_FORM), sorted(found ^ (set(PASS_THROUGH) | set(FREE_FORM)))


def _unknown_keyword_calls():
    plant = pc.FOPDT(1.14, 2.43, 8.0)
    from papercd.app.cd import build_cd
    from papercd.control.cd import design_cd
    from papercd.control.registry import make_controller

    # the process only: without kind "none" every case paid for the default controller's design (~1 s of CPU)
    proc = build_cd({"machine": {"n_zones": 8, "n_bins": 40}, "control": {"kind": "none"}}).process
    return {
        "papercd.control.registry.make_controller": lambda: make_controller("pi", kp=1.0, ki=0.1, ts=0.1, kq=1),
        "papercd.control.base.Controller.set_params": lambda: pc.PI(1.0, 0.1, ts=0.1).set_params(kq=1.0),
        "papercd.control.cd.base.design_cd": lambda: design_cd("qp", proc, None, 20.0, filter_factor=0.6, kq=1),
        "papercd.tuning.robust.tune": lambda: pc.tune("pi", plant, budget=8, kq=1.0),
        "papercd.tuning.front.tune_front": lambda: __import__("papercd.tuning", fromlist=["tune_front"]).tune_front(
            "pi", plant, "ms_max", [1.6], budget=8, kq=1.0),
        "papercd.plant.cd.CDProcess.replace": lambda: proc.replace(kq=1),
        "papercd.plant.cd.MultiBeamCDProcess.replace": lambda: pc.plant.cd.MultiBeamCDProcess([proc, proc]).replace(kq=1),
        "papercd.runtime.browse.browse_sync": lambda: importlib.import_module("papercd.runtime.browse").browse_sync(
            "opc.tcp://127.0.0.1:1", kq=1),
        # the base's signature refuses the name before anything is read from the (absent) config
        "papercd.view.sources.RuntimeSource": lambda: importlib.import_module("papercd.view.sources").RuntimeSource(
            None, None, kq=1),
    }


@pytest.mark.parametrize("qual", sorted(PASS_THROUGH))
def test_pass_through_rejects_an_unknown_keyword_naming_it(qual):
    with pytest.raises(TypeError, match="kq"):
        _unknown_keyword_calls()[qual]()


@pytest.mark.parametrize("make", [
    lambda: pc.PI(1.0, 0.1, ts=0.1, kd=1.0),
    lambda: pc.FOPDT(1.0, 1.0, 1.0, lag=2.0),
    lambda: pc.Step(1.0, size=1.0, height=2.0),
    lambda: pc.simulate(pc.FOPDT(1.0, 1.0, 1.0), pc.PI(1.0, 0.1, ts=0.1), 1.0, 0.1, setpiont=1.0),
    lambda: pc.ZoneMapper(None, None, modes="average"),
    lambda: importlib.import_module("papercd.sim.stepper").Stepper(pc.FOPDT(1.0, 1.0, 1.0), 0.1, nosie=0.1),
], ids=["PI", "FOPDT", "Step", "simulate", "ZoneMapper", "Stepper"])
def test_unknown_keywords_are_type_errors(make):
    with pytest.raises(TypeError, match="unexpected keyword argument"):
        make()
