"""docs/configuration.md is generated from the configuration models, is up to date, and lists every key of
every shipped example under the table where the example uses it."""

import re
import tomllib
from pathlib import Path

import pytest

from papercd.app.docs import configuration_reference, main

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "configuration.md"
EXAMPLES = sorted((ROOT / "examples").glob("*.toml"))
# the tables a twin or runtime file shares with a simulation (loop) or CD configuration
LOOP_TABLES = ("plant", "disturbance", "output_disturbance", "noise", "controller")
CD_TABLES = ("machine", "response", "dynamics", "misalignment", "scanner", "disturbance", "control", "limits")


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


def _own(part: str, path: str, data: dict) -> list[tuple[str, str]]:
    """(section heading, key) pairs of a twin's or runtime's own tables (``part``: "twin" or "runtime")."""
    pairs = []
    for key, value in data.items():
        where = f"{path}.{key}" if path else key
        if path == "nodes" and isinstance(value, dict):  # a node as a table
            pairs.append((f"{part}: `[nodes]`", key))
            pairs += [(f"{part}: `[nodes.NAME]`", k) for k in value]
        elif isinstance(value, dict):
            pairs += _own(part, where, value)
        elif isinstance(value, list) and value and isinstance(value[0], dict):
            pairs.append((f"{part}: `[{path}]`" if path else f"{part}: Top level", key))
            for item in value:
                pairs += [(f"{part}: `[[{where}]]`", k) for k in item]
        else:
            pairs.append((f"{part}: `[{path}]`" if path else f"{part}: Top level", key))
    return pairs


def _expected_runtime(data: dict) -> list[tuple[str, str]]:
    """A twin or runtime file: its own tables under its part, the shared ones where simulate / cd list them."""
    part = "twin" if "twin" in data else "runtime"
    kind = data[part]["kind"]
    shared = CD_TABLES if kind == "cd" else LOOP_TABLES
    pairs = _own(part, "", {k: v for k, v in data.items() if k not in shared})
    return pairs + _expected("", {k: v for k, v in data.items() if k in shared}, "cd" if kind == "cd" else "simulation")


def test_the_runtime_mapping_reaches_every_kind_of_table():
    # the checker itself: own tables, arrays of tables, nodes as tables, shared loop and CD tables
    twin = _expected_runtime(tomllib.loads((ROOT / "examples" / "twin_loop.toml").read_text()))
    run = _expected_runtime(tomllib.loads((ROOT / "examples" / "run_cd_64.toml").read_text()))
    assert {("twin: `[twin]`", "dt"), ("twin: `[[security.users]]`", "password_env"),
            ("simulation: `[plant]`", "delay"), ('simulation: `type = "step"`', "size")} <= set(twin)
    assert {("runtime: `[nodes.NAME]`", "scale"), ("runtime: `[[control_server.security.users]]`", "name"),
            ("cd: `[limits]`", "max_move"), ("runtime: `[runtime]`", "auto_recover")} <= set(run)


@pytest.mark.parametrize("example", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_every_key_of_a_shipped_example_is_in_the_reference(example):
    sections = _sections(DOC.read_text())
    data = tomllib.loads(example.read_text())
    if "twin" in data or "runtime" in data:
        pairs = _expected_runtime(data)
    else:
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
