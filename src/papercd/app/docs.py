"""Generated documentation: the configuration reference and the API reference.

Run from the repository's root::

    python -m papercd.app.docs config         # docs/configuration.md, from the configuration models
    python -m papercd.app.docs config --check # exit 1 when docs/configuration.md is out of date
    python -m papercd.app.docs api            # the API reference (HTML) into docs/api/

The configuration reference is written from the pydantic models of every
configuration (:mod:`papercd.app.config`, :mod:`papercd.app.cd`,
:mod:`papercd.app.sweep`, :mod:`papercd.app.runtime_config`): each key's type and
allowed range from its value type (or pydantic's ``Field`` bounds), its default
from the model, its unit and meaning from the field's docstring (a string
literal under the field that starts with ``[unit]``), a field-specific input
check's accepted form from its docstring when that starts with ``TOML:``, and
the controller parameters from each controller class's signature and numpydoc
``Parameters`` section. It is committed, and a test checks that it is up to
date. The API reference is rendered by pdoc (a maintained generator that
reads numpydoc sections; in the ``dev`` extra) from the docstrings, and is not
committed: generate it when you need it.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path
from typing import Any

__all__ = ["configuration_reference", "write_api_reference", "main"]


# ============================================================================ configuration reference
_NO_DEFAULT = "required"


def _closure(func: Any) -> dict[str, Any]:
    """The variables a value type's check function closes over (its bounds or options)."""
    names = getattr(getattr(func, "__code__", None), "co_freevars", ())
    cells = getattr(func, "__closure__", None) or ()
    return {n: c.cell_contents for n, c in zip(names, cells)}


def _bounds(v: dict[str, Any]) -> str:
    from ._schema import _allowed

    if v.get("nonzero"):
        return "non-zero"
    text = _allowed(v.get("gt"), v.get("ge"), v.get("lt"), v.get("le"))
    return text or "any finite"


def _field_bounds(metadata: list[Any]) -> str | None:
    """The allowed range that pydantic ``Field`` constraints (``gt``, ``ge``, ``lt``, ``le``) give."""
    import annotated_types as at

    from ._schema import _allowed

    b = {k: getattr(m, k) for m in metadata if isinstance(m, (at.Gt, at.Ge, at.Lt, at.Le))
         for k in ("gt", "ge", "lt", "le") if hasattr(m, k)}
    return _allowed(b.get("gt"), b.get("ge"), b.get("lt"), b.get("le"))


def _min_length(metadata: list[Any]) -> int:
    import annotated_types as at

    return max([m.min_length for m in metadata if isinstance(m, at.MinLen)] or [0])


def _describe(annotation: Any, metadata: list[Any] | None = None) -> tuple[str, str]:
    """``(type, allowed)`` of a field, in TOML's words."""
    import types
    import typing

    from pydantic import BaseModel, BeforeValidator

    metadata = list(metadata or [])
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        base, *extra = typing.get_args(annotation)
        return _describe(base, extra + metadata)
    checks = [m for m in metadata if isinstance(m, BeforeValidator)]
    if checks and all(getattr(m.func, "__qualname__", "").split(".")[0] not in ("number", "param", "integer", "choice")
                      for m in checks):
        # a field-specific check (e.g. a number or a table): its rule is in the description, the form it
        # accepts in its docstring when that says "TOML: ..."
        forms = [(m.func.__doc__ or "").strip() for m in checks]
        forms = [f[5:].strip() for f in forms if f.startswith("TOML:")]
        typ = forms[0] if forms else _describe(annotation)[0]
        return typ, "see description"
    for m in checks:
        if isinstance(m, BeforeValidator):
            owner = getattr(m.func, "__qualname__", "").split(".")[0]
            v = _closure(m.func)
            if owner == "number":
                return "number", _bounds(v)
            if owner == "param":
                return "number, or a list of numbers (one per loop)", _bounds(v)
            if owner == "integer":
                return "integer", _bounds(v).replace("any finite", "any")
            if owner == "choice":
                return "string", "one of " + ", ".join(f'`"{o}"`' for o in v["options"])
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if len(args) == 1:
            return _describe(args[0], metadata)
        bare = [typing.get_args(a)[0] if typing.get_origin(a) is typing.Annotated else a for a in args]
        if all(isinstance(a, type) and issubclass(a, BaseModel) for a in bare):
            return "table", "one of the kinds below"
        parts = [_describe(a) for a in args]
        return " or ".join(p[0] for p in parts), "; ".join(p[1] for p in parts if p[1] not in ("", "any"))
    if origin is typing.Literal:
        opts = typing.get_args(annotation)
        return "string", "one of " + ", ".join(f'`"{o}"`' for o in opts)
    if origin in (list, tuple):
        args = [a for a in typing.get_args(annotation) if a is not Ellipsis]
        inner, allowed = _describe(args[0]) if args else ("value", "")
        if _min_length(metadata):
            allowed = "; ".join(a for a in (allowed, f"at least {_min_length(metadata)}") if a)
        if origin is tuple and len(args) == 2:
            return f"pair of {inner}s", allowed
        if inner.startswith("pair of"):
            return "list of pairs `[a, b]` of numbers", allowed
        return ("list of tables" if inner == "table" else f"list of {inner}s"), allowed
    if annotation is bool:
        return "boolean", "`true`, `false`"
    if annotation is str:
        return "string", "non-empty" if _min_length(metadata) else "any"
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return "table", ""
    if annotation is float:
        return "number", _field_bounds(metadata) or "any finite"
    if annotation is int:
        return "integer", _field_bounds(metadata) or "any"
    return getattr(annotation, "__name__", str(annotation)), ""


def _unit_and_text(description: str | None) -> tuple[str, str]:
    """Split ``"[s] End of the run."`` into its unit and its text (no unit: "-")."""
    text = " ".join((description or "").split())
    if text.startswith("["):
        unit, _, rest = text[1:].partition("]")
        return unit.strip() or "-", rest.strip()
    return "-", text


def _default(field: Any) -> str:
    from pydantic_core import PydanticUndefined

    if field.default_factory is not None:
        try:
            value = field.default_factory()
        except TypeError:  # a factory that needs the validated data
            return "computed"
    elif field.default is PydanticUndefined:
        return _NO_DEFAULT
    else:
        value = field.default
    if value is None:
        return "none (see description)"
    if isinstance(value, (list, tuple)) and not value:
        return "none"
    if hasattr(value, "model_dump"):
        return "see description"
    return f"`{_toml(value)}`"


def _toml(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return str(value)


def _md(text: str) -> str:
    """A docstring fragment in Markdown: ``code`` to `code`, :role:`target` to `target`."""
    import re

    text = re.sub(r":[a-z]+:`~?([^`]+)`", r"`\1`", text)
    return text.replace("``", "`")


def _cell(text: str) -> str:
    return _md(text).replace("|", "\\|").replace("\n", " ")


def _table_rows(model: type, skip: tuple[str, ...] = ()) -> tuple[list[str], list[tuple[str, type]]]:
    """Markdown rows of a model's plain keys, and the nested tables it holds ``(key, model)``."""
    import typing

    from pydantic import BaseModel

    rows, nested = [], []
    for name, field in model.model_fields.items():
        ann = field.annotation
        if name in skip or typing.get_origin(ann) is dict:  # a container of free keys, documented apart
            continue
        inner = [a for a in (typing.get_args(ann) or (ann,)) if a is not type(None)]
        one = inner[0] if len(inner) == 1 else None  # a plain (or optional) table, not a union of tables
        sub = one if isinstance(one, type) and issubclass(one, BaseModel) else None
        typ, allowed = _describe(ann, field.metadata)
        unit, text = _unit_and_text(field.description)
        if sub is not None and typ in ("table",):
            nested.append((name, sub))
            continue
        item = typing.get_args(ann)[0] if typing.get_origin(ann) is list and not field.metadata else None
        if isinstance(item, type) and issubclass(item, BaseModel):
            nested.append((f"[{name}]", item))  # an array of tables, `[[key]]`
        rows.append(f"| `{name}` | {_cell(typ)} | {_cell(unit)} | {_cell(_default(field))} | {_cell(allowed)} | "
                    f"{_cell(text)} |")
    return rows, nested


_HEADER = ["| key | type | unit | default | allowed | description |", "|---|---|---|---|---|---|"]


def _section(title: str, model: type, intro: str = "", skip: tuple[str, ...] = (), level: int = 3) -> list[str]:
    rows, nested = _table_rows(model, skip)
    doc = _md(" ".join((model.__doc__ or "").split()))
    out = [f"{'#' * level} {title}", ""]
    if doc:
        out += [doc, ""]
    if intro:
        out += [intro, ""]
    out += _HEADER + rows + [""] if rows else []
    prefix = title.strip("`[]")
    for key, sub in nested:
        if key.startswith("["):  # an array of tables
            out += _section(f"`[[{prefix + '.' if prefix else ''}{key.strip('[]')}]]`", sub, level=level)
        else:
            out += _section(f"`[{prefix}.{key}]`", sub, level=level)
    return out


def _numpydoc_params(cls: type) -> dict[str, str]:
    """``{name: description}`` from a class's numpydoc ``Parameters`` section (names joined by ``,`` share one)."""
    import inspect
    import re

    doc = inspect.getdoc(cls) or ""
    m = re.search(r"^Parameters\n-+\n(.*?)(?=^\S[^\n]*\n-+\n|\Z)", doc, flags=re.S | re.M)
    out: dict[str, str] = {}
    if not m:
        return out
    current: list[str] = []
    for line in m.group(1).splitlines():
        if line and not line.startswith(" "):
            names = line.split(":")[0]
            current = [n.strip() for n in names.split(",") if n.strip()]
            for n in current:
                out[n] = ""
        elif current:
            for n in current:
                out[n] = (out[n] + " " + line.strip()).strip()
    return out


def _controller_rows() -> list[str]:
    import inspect

    from ..control.base import Controller
    from .config import _COMMON, controller_kinds

    base = _numpydoc_params(Controller)
    lines = ["The keys of each kind are its constructor's arguments (units and ranges as its docstring "
             "gives them); `u0` is the command before the first sample (every kind).", ""]
    for kind, cls in sorted(controller_kinds().items()):
        docs = _numpydoc_params(cls)
        lines += [f"#### `kind = \"{kind}\"`: `{cls.__name__}`", "",
                  _md(" ".join((inspect.getdoc(cls) or "").split("\n\n")[0].split())), ""]
        lines += ["| key | type | default | description |", "|---|---|---|---|"]
        for p in inspect.signature(cls).parameters.values():
            if p.kind in (p.VAR_KEYWORD, p.VAR_POSITIONAL) or p.name in _COMMON:
                continue
            default = _NO_DEFAULT if p.default is p.empty else (
                "none (see description)" if p.default is None else f"`{_toml(p.default)}`")
            if p.default is p.empty or p.default is None:
                typ = "number, or a list of numbers (one per loop)"
            elif isinstance(p.default, bool):
                typ = "boolean"
            elif isinstance(p.default, str):
                typ = "string"
            else:
                typ = "number, or a list of numbers (one per loop)"
            text = docs.get(p.name, "")
            if not text or text.startswith("See "):  # "See Controller": the base class's own words
                text = base.get(p.name, text)
            lines.append(f"| `{p.name}` | {typ} | {default} | {_cell(text)} |")
        lines.append("")
    return lines


def configuration_reference() -> str:
    """The text of ``docs/configuration.md``, written from the configuration models.

    Returns
    -------
    str
        Markdown: every key of every configuration (``papercd simulate``,
        ``analyze``, ``tune``, ``sweep``, ``cd``, ``twin``, ``run``, ``view``) with
        its type, unit, default, allowed values and meaning.
    """
    from .cd import CDConfig
    import typing

    from .config import (ConstantSignal, ControllerTable, FilteredNoiseSignal, NoiseTable, PlantTable, RampSignal,
                         SimulationConfig, SineSignal, SpeedProfile, StepSignal, WhiteNoiseSignal)
    from .sweep import NormalSpec, RangeSpec, SweepTable, ValuesSpec

    out = ["# Configuration reference", "",
           "<!-- Generated by `python -m papercd.app.docs config` from the configuration models; do not edit. -->",
           "",
           "Every command reads one TOML file. Five kinds of file: a **simulation** configuration "
           "(`papercd simulate`, `analyze`, `tune`, and the base of a sweep), a **sweep** (a simulation "
           "configuration plus a `[sweep]` table), a **CD** configuration (`papercd cd`), and the OPC UA "
           "**twin** (`papercd twin`) and **runtime** (`papercd run`) configurations. Every table "
           "rejects unknown keys and values of the wrong type (`\"1.14\"` or `true` where a number belongs, "
           "`inf`, `nan`) with one line naming the key and what is allowed. \"One per loop\": a list runs a "
           "batch of loops, one value each (all lists of one file have one length). The shipped examples "
           "in `examples/` use these keys; the [user guide](user-guide.md) runs them.", ""]
    out += ["## Simulation configuration", "",
            "`papercd simulate | analyze | tune CONFIG.toml --out DIR`. `[simulation]`, `[plant]` and "
            "`[controller]` are required. Top-level keys must come before the first `[table]` header.", ""]
    out += _section("Top level", SimulationConfig, level=3,
                    skip=("simulation", "plant", "controller", "noise", "metrics", "analysis", "tuning"))
    out += _section("`[simulation]`", SimulationConfig.model_fields["simulation"].annotation)
    out += _section("`[plant]`", PlantTable, intro="`[controller.model]` has the same keys (the internal model "
                    "of a predictive controller; default: the `[plant]`).")
    out += _section("`[controller]`", ControllerTable, skip=("params", "model", "kind"),
                    intro="`kind` (string, required) names the controller; the other keys are the common ones "
                          "below and the kind's own parameters, listed per kind after this table.")
    out += _controller_rows()
    out += ["### Signals: `[setpoint]`, `[[disturbance]]`, `[[output_disturbance]]`", "",
            "A signal table has a `type` and that type's keys. `setpoint` may also be a bare number "
            "(a constant); the default setpoint is a unit step at `t = 0`. `[[disturbance]]` tables are "
            "summed and act at the process input, before the dead time; `[[output_disturbance]]` tables are "
            "added to the measurement.", ""]
    for sig in (StepSignal, RampSignal, SineSignal, ConstantSignal, WhiteNoiseSignal, FilteredNoiseSignal):
        t = sig.model_fields["type"].annotation.__args__[0]
        out += _section(f"`type = \"{t}\"`", sig, skip=("type",), level=4)
    out += _section("`[noise]`", NoiseTable)
    out += _section("`[speed]`", SpeedProfile, intro="`speed` may also be a bare number: a constant relative "
                    "machine speed (1.0 = the speed at which `plant.delay` holds).")
    for key in ("metrics", "analysis", "tuning"):
        ann = SimulationConfig.model_fields[key].annotation
        sub = [a for a in ann.__args__ if a is not type(None)][0]
        out += _section(f"`[{key}]`", sub)
    out += ["## Sweep configuration", "",
            "`papercd sweep CONFIG.toml --out DIR`: a simulation configuration plus:", ""]
    out += _section("`[sweep]`", SweepTable, skip=("params",))
    out += ["### `[sweep.params]`", "",
            "Dotted paths into the configuration (`\"plant.gain\"`, `\"controller.pm\"`, "
            "`\"disturbance.0.size\"`) or `\"speed\"`, each with one of these specs:", ""]
    for spec in (ValuesSpec, RangeSpec, NormalSpec):
        out += _section(f"`{spec.__name__}`", spec, level=4)
    out += ["## CD configuration", "", "`papercd cd CONFIG.toml --out DIR`. Every table is optional.", ""]
    out += _section("Top level", CDConfig, skip=tuple(k for k, f in CDConfig.model_fields.items()
                                                      if f.annotation is not str))
    for key, field in CDConfig.model_fields.items():
        if typing.get_origin(field.annotation) is list:  # an array of tables, [[key]]
            out += _section(f"`[[{key}]]`", typing.get_args(field.annotation)[0])
        elif field.annotation is not str:
            out += _section(f"`[{key}]`", field.annotation)
    out += _runtime_parts()
    out += _view_reference()
    return "\n".join(out).rstrip() + "\n"


def _own_tables(model: type, shared: tuple[str, ...], after: dict[str, list[str]] | None = None) -> list[str]:
    """Sections of a twin or runtime configuration's own tables (not the ``shared`` ones of simulate / cd),
    each followed by the lines ``after[key]``."""
    import typing

    out = []
    for key, field in model.model_fields.items():
        if key in shared:
            continue
        ann = [a for a in (typing.get_args(field.annotation) or (field.annotation,)) if a is not type(None)][0]
        if typing.get_origin(field.annotation) is list:
            out += _section(f"`[[{key}]]`", ann)
        elif isinstance(ann, type) and hasattr(ann, "model_fields"):
            out += _section(f"`[{key}]`", ann)
        out += (after or {}).get(key, [])
    return out


def _top_level(*models: type) -> list[str]:
    """The plain top-level keys of one or more root models (the first one's intro), as one section."""
    from pydantic import BaseModel

    plain = {}
    for m in models:
        for key, field in m.model_fields.items():
            ann = field.annotation
            inner = getattr(ann, "__args__", (ann,))
            if not any(isinstance(a, type) and issubclass(a, BaseModel) for a in inner) and \
                    "list" not in str(ann):
                plain.setdefault(key, m)
    out = ["### Top level", ""] + _HEADER
    for key, m in plain.items():
        rows, _ = _table_rows(m, skip=tuple(k for k in m.model_fields if k != key))
        out += rows
    return out + [""]


def _runtime_parts() -> list[str]:
    from .runtime_config import CDRunConfig, CDTwinConfig, LoopRunConfig, LoopTwinConfig, NodeRef

    loop_tables = ("plant", "disturbance", "output_disturbance", "noise", "controller")
    cd_tables = ("machine", "response", "dynamics", "misalignment", "scanner", "disturbance", "control", "limits")
    out = ["## Twin configuration", "",
           "`papercd twin CONFIG.toml`: the process behind an OPC UA server. `[twin]` is required; its `kind` "
           "says which process tables follow. A loop twin (`kind = \"loop\"`) takes `[plant]` (required), "
           "`[[disturbance]]`, `[[output_disturbance]]` and `[noise]` as in the simulation configuration; a CD "
           "twin (`kind = \"cd\"`) takes `[machine]`, `[response]`, `[dynamics]`, `[misalignment]`, "
           "`[scanner]` and `[disturbance]` as in the CD configuration (`scanner.scan_time` a whole multiple "
           "of `twin.dt`).", ""]
    out += _top_level(LoopTwinConfig, CDTwinConfig)
    out += _own_tables(CDTwinConfig, cd_tables)
    out += ["## Runtime configuration", "",
            "`papercd run CONFIG.toml`: a controller that reads the process and writes its actuators over OPC "
            "UA. `[runtime]`, `[server]` and `[nodes]` are required. A loop runtime (`kind = \"loop\"`) takes "
            "`[controller]` (required; its `ts` is the control interval) and `[plant]` as in the simulation "
            "configuration; a CD runtime (`kind = \"cd\"`) takes `[machine]`, `[response]`, `[dynamics]`, "
            "`[scanner]`, `[control]` (any `kind` but `\"none\"`) and `[limits]` as in the CD configuration: "
            "the controller's model of the machine and its tuning.", ""]
    out += _top_level(LoopRunConfig, CDRunConfig)
    node = _section("`[nodes.NAME]`", NodeRef, intro="A node of `[nodes]` given as a table instead of a node id "
                    "string (`actuator = { id = \"ns=2;s=Actuator.Setpoint\", scale = 1.0, offset = 0.0 }`).")
    out += _own_tables(CDRunConfig, cd_tables + loop_tables, after={"nodes": node})
    return out


def _view_reference() -> list[str]:
    """The operator view's configuration (``papercd view``; the models of :mod:`papercd.app.view`)."""
    from .view import ReplayTable, SourceTable, ViewConfig, ViewTable, ViewUserTable

    out = ["## View configuration", "",
           "`papercd view CONFIG.toml [--replay HISTORY]`: the operator view, a web page on the loopback "
           "interface (see [the operator view](view.md)). `[view]` and exactly one of `[source]` (live) or "
           "`[replay]` (a recording); `--replay` replaces the file's source and turns operator actions off.", ""]
    out += _section("Top level", ViewConfig, skip=("view", "source", "replay"))
    out += _section("`[view]`", ViewTable, skip=("users",))
    out += _section("`[[view.users]]`", ViewUserTable)
    out += _section("`[source]`", SourceTable)
    out += _section("`[replay]`", ReplayTable)
    return out


def write_api_reference(out: str | Path = "docs/api") -> Path:
    """Render the API reference of :mod:`papercd` into ``out`` with pdoc.

    Parameters
    ----------
    out : str or pathlib.Path
        Output directory (created; existing pages are overwritten).

    Returns
    -------
    pathlib.Path
        The reference's entry page, ``out/index.html`` (the package page is
        ``out/papercd.html``, each documented subpackage ``out/papercd/NAME.html``).

    Raises
    ------
    ImportError
        When pdoc is not installed (``pip install "papercd[dev]"``).
    """
    try:
        import pdoc
        import pdoc.render
    except ImportError as exc:  # pragma: no cover - the dev extra installs it
        raise ImportError('the API reference needs pdoc: pip install "papercd[dev]"') from exc
    import matplotlib

    matplotlib.use("Agg")  # importing the plotting modules must not need a display
    import papercd

    # pdoc resolves the names of __all__ from the module's namespace; the application-layer
    # entry papercd.run_cd_config is imported on first use only, so put it there first.
    for name in papercd.__all__:
        if name not in vars(papercd):
            setattr(papercd, name, getattr(papercd, name))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    pdoc.render.configure(docformat="numpy", show_source=False, search=True,
                          footer_text=f"papercd {papercd.__version__}")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a name of __all__ that does not resolve is an error here
        pdoc.pdoc("papercd", output_directory=out)
    return out / "index.html"


def main(argv: list[str] | None = None) -> int:
    """Command line: ``python -m papercd.app.docs api [--out DIR]``."""
    parser = argparse.ArgumentParser(prog="python -m papercd.app.docs", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="what", required=True)
    api = sub.add_parser("api", help="render the API reference (HTML) with pdoc")
    api.add_argument("--out", default="docs/api", help="output directory (default docs/api)")
    cfg = sub.add_parser("config", help="write the configuration reference (Markdown)")
    cfg.add_argument("--out", default="docs/configuration.md", help="output file (default docs/configuration.md)")
    cfg.add_argument("--check", action="store_true", help="do not write; exit 1 if the file is out of date")
    args = parser.parse_args(argv)
    if args.what == "api":
        page = write_api_reference(args.out)
        print(f"wrote {page}")
        return 0
    text = configuration_reference()
    path = Path(args.out)
    if args.check:
        if not path.exists() or path.read_text() != text:
            print(f"{path} is out of date: run python -m papercd.app.docs config", file=sys.stderr)
            return 1
        print(f"{path} is up to date")
        return 0
    path.write_text(text)
    print(f"wrote {path}")
    return 0


def _run() -> Any:  # pragma: no cover - the module's entry point
    sys.exit(main())


if __name__ == "__main__":  # pragma: no cover
    _run()
