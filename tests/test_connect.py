"""papercd's matrix interconnect against python-control's ``interconnect`` (the independent reference)."""

import warnings

import control as ct
import numpy as np
import pytest

import papercd as pc
from papercd.control._connect import interconnect
from papercd.control.registry import make_controller

PLANT = pc.FOPDT(1.14, 2.43, 8.0)
CASES = {
    "ladrc": dict(b0=4.5, wc=0.4, wo=1.1),
    "delayed_input_adrc": dict(b0=4.5, wc=0.4, wo=1.1, delay=8.0),
    "padrc": dict(b0=2.0, wc=0.43, wo=0.98, model=PLANT),
    "mpadrc": dict(b0=2.1, wc=0.55, wo=0.8, pm=20.0, tf=0.77, model=PLANT),
    "mpadrc_weighted": dict(b0=2.1, wc=0.55, wo=0.8, pm=20.0, tf=0.77, model=PLANT, feedback="weighted"),
    "mpadrc_tf0": dict(b0=2.1, wc=0.55, wo=0.8, pm=6.58, tf=0.0, model=PLANT),
}


@pytest.mark.parametrize("name", sorted(CASES))
@pytest.mark.parametrize("discrete", [False, True])
def test_same_matrices_as_python_control(name, discrete):
    kind = name.split("_weighted")[0].split("_tf0")[0]
    c = make_controller(kind, ts=0.05, **CASES[name])
    eso = c._eso_blocks(0)[int(discrete)]
    blocks, znames, _ = c._linear_blocks(0, discrete)
    inputs = ["r", "y", *[f"w{i + 1}" for i in range(len(znames))]]
    outputs = ["u", *znames]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = ct.interconnect([eso, *blocks], inputs=inputs, outputs=outputs)
    mine = interconnect([eso, *blocks], inputs, outputs, dt=c.ts if discrete else 0)
    assert mine.nstates == ref.nstates
    for m in "ABCD":  # python-control stacks the states in block order, as papercd does
        np.testing.assert_allclose(np.asarray(getattr(mine, m)), np.asarray(getattr(ref, m)), rtol=0, atol=1e-12)
    assert list(mine.input_labels) == inputs and list(mine.output_labels) == outputs


def _sj(ins, out):
    return ct.summing_junction(ins, out, name=out)


def test_algebraic_loop_is_solved():
    # y = u + 0.5 y  =>  y = 2 u
    blocks = [_sj(["u", "yh"], "y"), ct.ss([], [], [], [[0.5]], inputs=["y"], outputs=["yh"], name="g")]
    sys = interconnect(blocks, ["u"], ["y"])
    np.testing.assert_allclose(np.asarray(sys.D), [[2.0]])


def test_bad_wiring_is_refused():
    with pytest.raises(ValueError, match="neither a block output nor an external input"):
        interconnect([_sj(["a", "b"], "c")], ["a"], ["c"])
    with pytest.raises(ValueError, match="output of two blocks"):
        interconnect([_sj(["a"], "c"), _sj(["a"], "c")], ["a"], ["c"])
    with pytest.raises(ValueError, match="not block outputs"):
        interconnect([_sj(["a"], "c")], ["a"], ["d"])
    loop = [_sj(["u", "y"], "y2"), ct.ss([], [], [], [[1.0]], inputs=["y2"], outputs=["y"], name="g")]
    with pytest.raises(ValueError, match="singular algebraic loop"):
        interconnect(loop, ["u"], ["y"])
