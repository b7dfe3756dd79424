"""Controller state as JSON data (issue 16): a runtime checkpoints it, and a bad one is refused whole.

* ``json.dumps(c.state(), allow_nan=False)`` works for every class, and a new
  controller loaded from ``json.loads`` of it continues bit for bit;
* ``load_state`` refuses a state with a missing, unknown or malformed entry,
  naming the entry, and a refused state leaves the controller as it was (the
  old code set any key it was given, ``ts = -5`` included, and stopped half
  way at a bad one).
"""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

import papercd as pc
from papercd.control.base import StateError

K, T = 1.14, 2.43
MODEL = pc.FOPDT(K, T, 0.5)
B0 = 2 * K / T


def _make():
    """One controller per class and reading, two loops each (a batch), with limits and a rate limit."""
    lim = dict(u_min=-3.0, u_max=3.0, rate_limit=2.0)
    return {
        "PI": lambda: pc.PI([0.3, 0.4], 0.2, 0.1, **lim),
        "LADRC": lambda: pc.LADRC(B0, [0.4, 0.5], 1.3, 0.1, **lim),
        "DelayedInputADRC": lambda: pc.DelayedInputADRC(B0, 0.4, 1.3, [0.5, 0.3], 0.1, **lim),
        "PADRC": lambda: pc.PADRC(B0, [0.4, 0.5], 1.3, MODEL, 0.1, **lim),
        "MPADRC": lambda: pc.MPADRC(B0, [0.4, 0.5], 1.3, MODEL, 3.0, 2.0, 0.1, **lim),
        "MPADRC-weighted": lambda: pc.MPADRC(B0, [0.4, 0.5], 1.3, MODEL, 3.0, 2.0, 0.1, feedback="weighted",
                                             **lim),
        "MPADRC-speed": lambda: pc.MPADRC(B0, [0.4, 0.5], 1.3, MODEL, 3.0, 2.0, 0.1, speed_scheduled=True, **lim),
        "FilteredSmithPI": lambda: pc.FilteredSmithPI([1.0, 0.8], 0.41, MODEL, 0.1, 1.0, **lim),
        # numpy backend: the same state entries as the compiled one, without its compile time here
        "FuzzyPIDSmith": lambda: pc.FuzzyPIDSmith([1.0, 0.8], 0.4, 0.05, MODEL, 0.1, backend="numpy", **lim),
        "LADRC2": lambda: pc.LADRC2(B0, [0.4, 0.5], 1.3, 0.1, **lim),
        "NLADRC-td": lambda: pc.NLADRC(B0, [0.4, 0.5], 1.3, 0.1, order=2, td=True, **lim),
        "PNLADRC": lambda: pc.PNLADRC(B0, [0.4, 0.5], 1.3, MODEL, 0.1, **lim),
    }


NAMES = list(_make())


def _drive(c, k0: int, n: int) -> np.ndarray:
    out = []
    for k in range(k0, k0 + n):
        c.set_speed(1.0 - 0.002 * k)
        y = np.array([0.3 * np.sin(0.1 * k), np.nan if k % 17 == 0 else 0.2 * np.cos(0.07 * k)])
        out.append(c.step(1.0, y))
    return np.array(out)


def _bits(a):
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


@pytest.mark.parametrize("name", NAMES)
def test_state_is_strict_json_and_continues_bit_for_bit(name):
    a = _make()[name]()
    _drive(a, 0, 30)
    text = json.dumps(a.state(), allow_nan=False)  # strict JSON: no NaN literals, no numpy objects
    b = _make()[name]()
    b.load_state(json.loads(text))
    assert json.loads(json.dumps(b.state())) == json.loads(text)
    ua, ub = _drive(a, 30, 40), _drive(b, 30, 40)
    assert np.array_equal(_bits(ua), _bits(ub))
    assert a.state() == b.state()
    # the in-process form holds the same entries, as arrays
    arr = a.state(arrays=True)
    assert arr.keys() == a.state().keys()
    c = _make()[name]()
    c.load_state(arr)
    assert np.array_equal(_bits(_drive(a, 70, 5)), _bits(_drive(c, 70, 5)))


def _entries(state, path=()):
    """(path, value) of every leaf entry of a JSON state."""
    if isinstance(state, dict) and set(state) != {"dtype", "shape", "data"}:
        for k, v in state.items():
            yield from _entries(v, (*path, k))
    else:
        yield path, state


def _set(state, path, value):
    st = copy.deepcopy(state)
    d = st
    for p in path[:-1]:
        d = d[p]
    d[path[-1]] = value
    return st


@pytest.mark.parametrize("name", ["PI", "MPADRC", "FuzzyPIDSmith", "MPADRC-speed"])
def test_load_state_refuses_a_bad_state_naming_the_entry_and_changes_nothing(name):
    c = _make()[name]()
    _drive(c, 0, 12)
    good = c.state()
    before = json.dumps(good)

    def refused(state, match):
        with pytest.raises(StateError, match=match):
            c.load_state(state)
        assert json.dumps(c.state()) == before  # nothing was set

    # missing and unknown entries
    refused({k: v for k, v in good.items() if k != "_u_last"}, r"state has no entry '_u_last'")
    refused({**good, "ts": -5}, r"state has unknown entry 'ts'")
    refused({**good, "cls": "LADRC"} if name != "LADRC" else {**good, "cls": "PI"}, r"state is of a")
    refused({**good, "batch_size": 3}, r"batch size 3")
    refused({**good, "format": 99}, r"'format' must be 1")
    # malformed entries, each named (nested ones by their path), every one refused before anything is set
    for path, value in _entries(good):
        if isinstance(value, dict):  # an array encoding
            data = value["data"]
            if value["dtype"] == "float64" and data:
                refused(_set(good, path, {**value, "data": ["nan", *data[1:]]}), "must be finite")
                refused(_set(good, path, {**value, "data": ["66.1", *data[1:]]}), r"must be a number or 'nan'")
            refused(_set(good, path, {**value, "shape": [len(data) + 1]}), r"data must be a list of|must have shape")
            refused(_set(good, path, {**value, "dtype": "float32"}), r"must have dtype|must be an array")
            refused(_set(good, path, "1.0"), r"must be|state entry")
        elif isinstance(value, bool):
            refused(_set(good, path, 1), r"must be true or false|state entry")
    # a negative count and a state that is not a dict
    refused({**good, "nan_count": {**good["nan_count"], "data": [-1, 0]}}, r"'nan_count' must count")
    with pytest.raises(StateError, match=r"state must be a dict"):
        c.load_state([good])


def test_step_refuses_a_string_measurement():
    c = pc.PI(0.3, 0.2, 0.1)
    with pytest.raises(TypeError, match=r"^y must be a real number"):
        c.step(1.0, "66.1")
    with pytest.raises(TypeError, match=r"^r must be a real number"):
        c.step("1", 0.0)
