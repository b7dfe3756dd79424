"""Every public callable of papercd has a numpydoc-style docstring (as python-control checks its own)."""

import importlib
import inspect
import pkgutil

import pytest

import papercd

MODULES = sorted(m.name for m in pkgutil.walk_packages(papercd.__path__, "papercd.")
                 if not m.name.split(".")[-1].startswith("_"))


def _public(module):
    names = getattr(module, "__all__", None)
    if names is None:
        return []
    out = []
    for n in names:
        obj = getattr(module, n, None)
        if (inspect.isfunction(obj) or inspect.isclass(obj)) and getattr(obj, "__module__", "") == module.__name__:
            out.append((n, obj))
    return out


@pytest.mark.parametrize("modname", MODULES)
def test_module_has_all_and_docstrings(modname):
    module = importlib.import_module(modname)
    assert module.__doc__, f"{modname} has no module docstring"
    if modname.endswith("cli"):
        return  # Typer commands are documented through --help
    assert hasattr(module, "__all__"), f"{modname} has no __all__"
    for name, obj in _public(module):
        doc = inspect.getdoc(obj)
        assert doc and len(doc.strip()) > 10, f"{modname}.{name} has no docstring"
        if inspect.isfunction(obj):
            params = [p for p in inspect.signature(obj).parameters.values()
                      if p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL)]
            if len(params) >= 2:
                # Functions with several parameters document them (numpydoc 'Parameters' section).
                assert "Parameters" in doc or "----------" in doc or all(p.name in doc for p in params), \
                    f"{modname}.{name} does not document its parameters"
