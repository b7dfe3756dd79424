"""Interconnection of named linear blocks by signal name (what ``control.interconnect`` does for LTI blocks).

The ADRC family builds its :class:`~papercd.control.base.LinearForm` from a
handful of named state-space blocks (the ESO, internal models, filters and
summing junctions). ``control.interconnect`` handles general nonlinear
input/output systems and costs about 5-8 ms for such a set; the robust tuner
builds one linear form per candidate it checks, so that cost dominated a tuning
run. This is the same algebra for linear blocks, in matrices:

* block outputs ``yb = C x + D ub`` and block inputs ``ub = M yb + N v``,
  where a block input is wired to the block output of the same name, else to
  the external input of that name (``v``);
* the algebraic loop ``(I - D M) yb = C x + D N v`` is solved once;
* ``x' = A x + B ub`` (or ``x[k+1]``) and the selected outputs follow.

States are stacked in block order, as python-control does; tests compare the
result with ``control.interconnect``.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

__all__ = ["interconnect"]


def interconnect(blocks: Sequence[Any], inputs: Sequence[str], outputs: Sequence[str], dt: float = 0) -> Any:
    """Connect LTI blocks whose inputs and outputs are wired by their signal names.

    Parameters
    ----------
    blocks : sequence of control.StateSpace
        Blocks with named inputs and outputs (``input_labels``, ``output_labels``).
        Every output name must be unique across blocks.
    inputs : sequence of str
        External input signals; each drives every block input of that name.
    outputs : sequence of str
        Block outputs (by name) that form the outputs of the result.
    dt : float
        Sample time of the result (0: continuous).

    Returns
    -------
    control.StateSpace
        Inputs ``inputs``, outputs ``outputs``.

    Raises
    ------
    ValueError
        If an output name is duplicated, a block input is neither a block
        output nor an external input, an output is not a block output, or the
        algebraic loop is singular.
    """
    import control as ct

    a_l, b_l, c_l, d_l, in_names, out_names = [], [], [], [], [], []
    for blk in blocks:
        a_l.append(np.asarray(blk.A, float).reshape(blk.nstates, blk.nstates))
        b_l.append(np.asarray(blk.B, float).reshape(blk.nstates, blk.ninputs))
        c_l.append(np.asarray(blk.C, float).reshape(blk.noutputs, blk.nstates))
        d_l.append(np.asarray(blk.D, float).reshape(blk.noutputs, blk.ninputs))
        in_names += list(blk.input_labels)
        out_names += list(blk.output_labels)
    out_index = {}
    for k, name in enumerate(out_names):
        if name in out_index:
            raise ValueError(f"signal {name!r} is the output of two blocks")
        out_index[name] = k
    ext_index = {name: j for j, name in enumerate(inputs)}
    nx = sum(a.shape[0] for a in a_l)
    nu, ny, nv = len(in_names), len(out_names), len(inputs)
    a = _block_diag(a_l, nx, nx)
    b = _block_diag(b_l, nx, nu)
    c = _block_diag(c_l, ny, nx)
    d = _block_diag(d_l, ny, nu)
    m = np.zeros((nu, ny))
    n = np.zeros((nu, nv))
    for j, name in enumerate(in_names):
        if name in out_index:
            m[j, out_index[name]] = 1.0
        elif name in ext_index:
            n[j, ext_index[name]] = 1.0
        else:
            raise ValueError(f"block input {name!r} is neither a block output nor an external input")
    missing = [o for o in outputs if o not in out_index]
    if missing:
        raise ValueError(f"outputs {missing} are not block outputs")
    try:
        e = np.linalg.solve(np.eye(ny) - d @ m, np.hstack([c, d @ n]))  # yb = e [x; v]
    except np.linalg.LinAlgError:
        raise ValueError("the interconnection has a singular algebraic loop") from None
    ex, ev = e[:, :nx], e[:, nx:]
    sel = np.zeros((len(outputs), ny))
    for i, o in enumerate(outputs):
        sel[i, out_index[o]] = 1.0
    a_cl = a + b @ m @ ex
    b_cl = b @ m @ ev + b @ n
    return ct.ss(a_cl, b_cl, sel @ ex, sel @ ev, dt, inputs=list(inputs), outputs=list(outputs))


def _block_diag(mats: list[np.ndarray], rows: int, cols: int) -> np.ndarray:
    out = np.zeros((rows, cols))
    i = j = 0
    for mat in mats:
        r, c = mat.shape
        out[i:i + r, j:j + c] = mat
        i, j = i + r, j + c
    return out
