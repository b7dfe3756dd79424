"""docs/configuration.md is generated from the configuration models, is up to date, and lists every key of
every shipped example under the table where the example uses it."""

import re
import tomllib
from pathlib import Path

import pytest

from papercd.app.docs import configuration_reference, main

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "configuration.md"
# The OPC UA twin/runtime files (twin_*, run_*) have their own models (papercd.runtime.config), checked
# by tests/test_config_strict.py and described in docs/runtime.md; this reference does not cover them yet.
# The operator view's files (view_*) are covered: their keys are under "View configuration".
EXAMPLES = sorted(p for p in (ROOT / "examples").glob("*.toml") if not p.name.startswith(("twin_", "run_")))


def _sections(text: str) -> dict[str, set[str]]:
    """Heading text (under its '## ' part: simulation, sweep, CD) -> the keys its table lists."""
    out: dict[str, set[str]] = {}
    part, head = "", ""
    for line in text.splitlines():
        if line.startswith("## "):
            part = line[3:].split()[0].lower()  # "simulation", "sweep", "cd"
        elif line.startswith("### ") or line.startswith("#### "):
            head = f"{part}: {line.lstrip('#').strip()}"
            out.setdefault(head, set())
        elif line.startswith("| `") and head:
            out[head].add(line.split("`")[1])
    return out


def test_committed_reference_is_up_to_date():
    assert DOC.read_text() == configuration_reference(), "run: python -m papercd.app.docs config"
    assert main(["config", "--check"]) == 0


def _expected(path: str, data: dict, kind: str) -> list[tuple[str, str]]:
    """(section heading, key) pairs of one example's keys."""
    pairs = []
    for key, value in data.items():
        where = f"{path}.{key}" if path else key
        if kind == "view":  # [view], [[view.users]], [source], [replay]
            if isinstance(value, dict):
                pairs += _expected(where, value, kind)
            elif isinstance(value, list) and value and isinstance(value[0], dict):
                for item in value:
                    pairs += [(f"view: `[[{where}]]`", k) for k in item]
            else:
                pairs.append((f"view: `[{path}]`" if path else "view: Top level", key))
            continue
        if kind == "cd":
            if isinstance(value, list) and value and isinstance(value[0], dict):  # an array of tables, [[beam]]
                for item in value:
                    pairs += [(h.replace(f"`[{where}]`", f"`[[{where}]]`"), k) for h, k in _expected(where, item, kind)]
            elif isinstance(value, dict):
                pairs += _expected(where, value, kind)
            elif path == "dynamics.speed":
                pairs.append(("simulation: `[speed]`", key))
            else:
                pairs.append((f"cd: `[{path}]`" if path else "cd: Top level", key))
            continue
        if path in ("setpoint",) or path.startswith(("disturbance", "output_disturbance")):
            pairs.append((f'simulation: `type = "{data["type"]}"`', key)) if key != "type" else None
        elif path == "controller" and not isinstance(value, dict):
            common = {"kind", "ts", "u_min", "u_max", "rate_limit"}
            head = "simulation: `[controller]`" if key in common - {"kind"} else \
                f'simulation: `kind = "{data["kind"]}"`: ' if key != "kind" else None
            if head is not None:
                pairs.append((head, key))
        elif path == "controller.model":
            pairs.append(("simulation: `[plant]`", key))
        elif path == "sweep.params":
            spec = value if isinstance(value, dict) else {"values": value}
            for k in spec:
                pairs.append(("sweep: spec", k))
        elif isinstance(value, dict):
            pairs += _expected(where, value, kind)
        elif isinstance(value, list) and value and isinstance(value[0], dict):
            for item in value:
                pairs += _expected(where, item, kind)
        elif path == "sweep":
            pairs.append(("sweep: `[sweep]`", key))
        elif not path:
            pairs.append(("simulation: Top level", key))
        else:
            pairs.append((f"simulation: `[{path}]`", key))
    return pairs


@pytest.mark.parametrize("example", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_every_key_of_a_shipped_example_is_in_the_reference(example):
    sections = _sections(DOC.read_text())
    data = tomllib.loads(example.read_text())
    kind = "view" if "view" in data else "cd" if "machine" in data or "scanner" in data else "simulation"
    pairs = _expected("", data, kind)
    assert pairs
    missing = []
    for head, key in pairs:
        if head == "sweep: spec":
            found = any(key in keys for h, keys in sections.items() if h.startswith("sweep: `") and "Spec" in h)
        elif head.endswith(": "):  # a controller kind's own table
            found = any(key in keys for h, keys in sections.items() if h.startswith(head))
        else:
            found = key in sections.get(head, set())
        if not found:
            missing.append(f"{head} {key}")
    assert not missing, missing
