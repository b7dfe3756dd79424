"""The library layers never import the application layer, and the layers form no cycle.

Every module of ``plant``, ``control``, ``analysis``, ``tuning``, ``sim``, ``ident``
and the private helpers beside them is parsed, and every import in it (at the top,
inside a function, relative or absolute, and ``importlib.import_module`` /
``__import__`` calls with a literal name) is resolved to a dotted module name.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "papercd"
LIBRARY = ("plant", "control", "analysis", "tuning", "sim", "ident")
# the private helpers beside the packages (_validation, _jit, _plotting, _memory, ...) belong to the library
PRIVATE_HELPERS = tuple(sorted(p.stem for p in PACKAGE.glob("_*.py") if p.stem != "__init__"))
APPLICATION = ("app", "cli", "report", "runtime", "view", "export", "config")


def _module_name(path: Path, root: Path = PACKAGE) -> tuple[str, bool]:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    is_package = parts[-1] == "__init__"
    if is_package:
        parts = parts[:-1]
    return ".".join(parts), is_package


def imports_of(path: Path, root: Path = PACKAGE) -> list[tuple[int, str]]:
    """``(line, dotted name)`` of every module ``path`` imports (names imported from a package included)."""
    name, is_package = _module_name(path, root)
    package = name if is_package else name.rpartition(".")[0]
    found: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            found.append((node.lineno, module))
            # `from papercd import app` imports papercd.app
            found += [(node.lineno, f"{module}.{a.name}") for a in node.names]
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            f = node.func
            callee = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            if callee in ("import_module", "__import__"):
                found.append((node.lineno, node.args[0].value))
    return found


def _layer(dotted: str) -> str | None:
    parts = dotted.split(".")
    return parts[1] if parts[0] == "papercd" and len(parts) > 1 else None


def library_files() -> list[Path]:
    files = [p for layer in LIBRARY if (PACKAGE / layer).is_dir() for p in sorted((PACKAGE / layer).rglob("*.py"))]
    files += [PACKAGE / f"{h}.py" for h in PRIVATE_HELPERS if (PACKAGE / f"{h}.py").exists()]
    return files


def test_every_package_is_in_a_layer():
    # a package added later is checked too: it must be declared library or application here
    found = {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").exists()}
    found |= {p.stem for p in PACKAGE.glob("*.py") if not p.stem.startswith("_")}
    assert set(LIBRARY) <= found, set(LIBRARY) - found
    assert {"app", "cli", "report", "runtime", "export"} <= found
    assert found <= set(LIBRARY) | set(APPLICATION), f"not in a layer: {sorted(found - set(LIBRARY) - set(APPLICATION))}"
    assert {"_validation", "_jit", "_plotting", "_memory"} <= set(PRIVATE_HELPERS)


def test_the_walk_sees_every_kind_of_import(tmp_path):
    # the checker itself, on a module (in a scratch package) that imports the app layer every way
    src = ("import papercd.cli\n"
           "from .. import app\n"
           "def f():\n"
           "    from ..report.plots import plot_comparison\n"
           "    import importlib\n"
           "    importlib.import_module('papercd.runtime')\n"
           "    __import__('papercd.config')\n"
           "from ..plant.fopdt import FOPDT\n")
    probe = tmp_path / "papercd" / "sim" / "probe.py"
    probe.parent.mkdir(parents=True)
    probe.write_text(src)
    found = imports_of(probe, root=tmp_path / "papercd")
    assert {_layer(name) for _, name in found} - {None} == {"cli", "app", "report", "runtime", "config", "plant"}
    assert (4, "papercd.report.plots") in found and (2, "papercd.app") in found


def test_library_never_imports_the_application_layer():
    files = library_files()
    assert len(files) > 30  # the walk really found the library
    bad = [f"{p.relative_to(PACKAGE.parent)}:{line} imports {name}"
           for p in files for line, name in imports_of(p) if _layer(name) in APPLICATION]
    assert not bad, "library -> application imports:\n" + "\n".join(bad)


def _layer_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for p in sorted(PACKAGE.rglob("*.py")):
        name, _ = _module_name(p)
        src = _layer(name) if "." in name else None
        if src is None or src.startswith("_"):
            continue
        for _, target in imports_of(p):
            dst = _layer(target)
            if dst and dst != src and not dst.startswith("_"):
                graph.setdefault(src, set()).add(dst)
    return graph


def test_the_layers_form_no_import_cycle():
    graph = _layer_graph()
    assert "app" in graph and "sim" in graph["app"]  # the graph is built from real imports
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(n: str) -> None:
        state[n] = 1
        path.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                pytest.fail("import cycle between layers: " + " -> ".join(path[path.index(m):] + [m]))
            if m not in state:
                visit(m)
        path.pop()
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n)


def test_importing_the_library_loads_no_application_module():
    code = ("import sys, papercd, papercd.plant, papercd.control, papercd.control.registry, papercd.analysis, "
            "papercd.tuning, papercd.sim, papercd.sim.cd_sim, papercd.sim.batch, papercd.ident\n"
            "print(' '.join(m for m in sys.modules if m.split('.')[:2][-1] in "
            f"{APPLICATION!r} and m.startswith('papercd.')))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert proc.stdout.strip() == ""
