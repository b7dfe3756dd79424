"""Margins of the nonlinear ADRC: simulation-based, checked against the exact margins where the loop is linear.

``papercd.analysis.simulated_margins`` decides stability by simulating the
loop; for linear controllers it must find the frequency-domain gain and delay
margins (exact dead times, ``papercd.analysis.margins``), including a Smith
predictor's delay margin, which bounds a band of instability the loop leaves
again at larger dead times. For Han's NLADRC it shows what the small-signal
linear form cannot: the margins depend on the signal size.
"""

from __future__ import annotations

import numpy as np
import pytest

import papercd as pc
from papercd.analysis import margins, simulated_margins

K, T, L = 1.14, 2.43, 8.0
PLANT = pc.FOPDT(K, T, L)
TS = 0.2
FAST = dict(scan=60, points=10, rounds=2)


@pytest.mark.parametrize("make", [
    lambda: pc.LADRC(0.94, 0.3, 1.0, TS),
    lambda: pc.PADRC(0.94, 0.5, 1.6, PLANT, TS),
    lambda: pc.LADRC2(30 * K / (T * L), 0.3, 2.4, TS),
])
def test_simulated_margins_of_a_linear_loop_are_its_exact_margins(make):
    ctrl = make()
    exact = margins(PLANT, ctrl, discrete=True)
    sim = simulated_margins(PLANT, ctrl, **FAST)
    assert sim.stable and exact.stable
    lo, hi = sim.gain_bracket
    assert lo <= exact.gm * (1 + 1e-3) and exact.gm <= hi * (1 + 1e-3)
    assert sim.gm == pytest.approx(exact.gm, rel=0.01)
    assert sim.dm == pytest.approx(exact.dm, rel=0.03, abs=0.1)


def test_smith_predictor_band_of_instability_is_not_stepped_over():
    # PADRC on the paper's plant: unstable for an extra dead time of about 2.6 .. 8 s, stable again
    # around 9 s; the delay margin is the start of the band
    ctrl = pc.PADRC(0.94, 0.5, 1.6, PLANT, TS)
    res = pc.simulate(pc.FOPDT(K, T, L + np.array([1.0, 5.0, 9.0])), ctrl, 600.0, TS)
    from papercd.analysis.simulated import settles

    assert list(settles(res.y, res.unstable, 1.0)) == [True, False, True]
    assert simulated_margins(PLANT, pc.PADRC(0.94, 0.5, 1.6, PLANT, TS), **FAST).dm < 3.0


def test_nladrc_margins_depend_on_the_signal_size():
    # small signals: inside fal's zones, the small-signal (linear-form) margins
    small = pc.NLADRC(0.94, 0.3, 1.0, TS, delta=0.1, alpha_law=(1.8,))
    lin = margins(PLANT, small, discrete=True)
    s = simulated_margins(PLANT, small, amplitude=0.01, **FAST)
    assert s.gm == pytest.approx(lin.gm, rel=0.01)
    # an exponent above 1 raises the gain for large errors: a unit step makes the loop oscillate
    big = simulated_margins(PLANT, pc.NLADRC(0.94, 0.3, 1.0, TS, delta=0.1, alpha_law=(1.8,)), amplitude=1.0,
                            **FAST)
    assert not big.stable and big.gm == 0.0
    # Han's exponents below 1 lower it: large signals are no less robust than small ones
    han = pc.NLADRC(0.94, 0.3, 1.0, TS, delta=0.1)
    a = simulated_margins(PLANT, han, amplitude=0.01, **FAST)
    b = simulated_margins(PLANT, pc.NLADRC(0.94, 0.3, 1.0, TS, delta=0.1), amplitude=2.0, **FAST)
    assert a.stable and b.stable and b.gm >= a.gm * (1 - 1e-3)


def test_bad_arguments():
    c = pc.LADRC(0.94, 0.3, 1.0, TS)
    with pytest.raises(ValueError, match="amplitude must be nonzero"):
        simulated_margins(PLANT, c, amplitude=0.0)
    with pytest.raises(ValueError, match="gain_max"):
        simulated_margins(PLANT, c, gain_max=1.0)
    with pytest.raises(ValueError, match="single papercd FOPDT"):
        simulated_margins(pc.FOPDT([1, 2], 1, 1), c)
    with pytest.raises(ValueError, match="scalar parameters"):
        simulated_margins(PLANT, pc.LADRC([0.9, 1.0], 0.3, 1.0, TS))
    with pytest.raises(TypeError, match="bogus"):
        simulated_margins(PLANT, c, bogus=1)
