"""TOML output: the writer behind every file papercd saves as TOML (configurations, identified models).

Python's standard library reads TOML (:mod:`tomllib`) but cannot write it.
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np

__all__ = ["dump_toml"]

# Python's standard library reads TOML (tomllib) but cannot write it. tomli-w would, but it
# writes [[disturbance]] arrays as inline tables; this short writer keeps the layout of the
# documented schema (one [table] / [[array]] per section) so a saved config reads like an
# input file. The tests round-trip it through tomllib.
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def _key(k: str) -> str:
    # fullmatch, not match with "$": "$" also matches before a trailing newline, and "0\n" is no bare key
    return k if _BARE_KEY.fullmatch(k) else _string(k)


def _string(s: str) -> str:
    out = ['"']
    for ch in s:
        code = ord(ch)
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\t":
            out.append("\\t")
        elif code < 0x20 or code == 0x7F:
            out.append(f"\\u{code:04X}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        x = float(v)
        if math.isnan(x):
            return "nan"
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        return repr(x)  # shortest round-trip repr, always has '.' or 'e': a TOML float
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items() if x is not None) + "}"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def _emit(lines: list[str], prefix: list[str], table: dict[str, Any]) -> None:
    plain = {k: v for k, v in table.items() if v is not None and not isinstance(v, dict) and not _is_table_array(v)}
    for k, v in plain.items():
        lines.append(f"{_key(k)} = {_value(v)}")
    for k, v in table.items():
        if isinstance(v, dict):
            lines.append("")
            lines.append("[" + ".".join(_key(p) for p in prefix + [k]) + "]")
            _emit(lines, prefix + [k], v)
        elif _is_table_array(v):
            for item in v:
                lines.append("")
                lines.append("[[" + ".".join(_key(p) for p in prefix + [k]) + "]]")
                _emit(lines, prefix + [k], item)


def dump_toml(data: dict[str, Any]) -> str:
    """Write a dict of tables, arrays of tables and plain values as TOML text.

    ``None`` values are left out (TOML has no null). Floats are written with
    ``repr`` so that they read back bit for bit.
    """
    lines: list[str] = []
    _emit(lines, [], data)
    return "\n".join(lines).lstrip("\n") + "\n"
