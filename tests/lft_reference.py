"""Independent reference for the controllers' discrete linear forms, shared by the tests.

The command of ``LinearForm.discrete`` computed by direct recursion of its
state-space matrices, with each delay port ``w_i(k) = z_i(k - n_i)`` kept as a
history: nothing of the controllers' own step code is used.
"""

import numpy as np

import papercd as pc


def run_linear_form(lf: pc.LinearForm, r: np.ndarray, y: np.ndarray, x0=None) -> np.ndarray:
    """Command of the discrete linear form for setpoint ``r`` and measurement ``y`` (from state ``x0``)."""
    sys = lf.discrete
    a, b, c, d = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    ts = float(sys.dt)
    lags = [int(round(tau / ts)) for tau in lf.delays]
    assert all(n >= 1 for n in lags)  # w(k) = z(k - n) is then known before z(k)
    x = np.zeros(a.shape[0]) if x0 is None else np.array(x0, dtype=float)
    zhist = np.zeros((len(lags), r.size))
    u = np.empty(r.size)
    for k in range(r.size):
        w = [zhist[i, k - n] if k - n >= 0 else 0.0 for i, n in enumerate(lags)]
        inp = np.array([r[k], y[k], *w])
        out = c @ x + d @ inp
        u[k] = out[0]
        zhist[:, k] = out[1:]
        x = a @ x + b @ inp
    return u
