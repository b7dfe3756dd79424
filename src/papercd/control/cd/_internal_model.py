"""What the two QP controllers (:class:`~papercd.control.cd.SteadyStateCDMPC`, :class:`~papercd.control.cd.CDMPC`) share.

Both keep an internal model of the zone outputs (``_sim``, driven by the
applied profile ``_u``) and its copy through the separation's exponential
filter (``_xf``), and both have the same manual mode: the operator's profile
through the limits, with the internal model following what is applied.
A class using this mixin provides ``_sim``, ``_u``, ``_xf``, ``_u_manual``,
``filter_factor``, ``n_zones`` and the per-beam ``_projectors`` / ``_slices``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..._validation import as_param


class InternalModelLoop:
    """The internal model's filter, the projection onto the limits and the manual mode (module docstring)."""

    def _filter_model(self) -> np.ndarray:
        """The internal model's output now, and its filtered copy advanced (``_xf``) like the measured profile's."""
        xm = self._sim.output()
        self._xf = xm.copy() if self._xf is None else self._xf + self.filter_factor * (xm - self._xf)
        return xm

    def _project(self, u: np.ndarray) -> np.ndarray:
        """``u`` through every beam's limits (range, differences, average, the move from the applied profile)."""
        out = self._u.copy()
        for pr, sl in zip(self._projectors, self._slices):
            out[sl] = pr.project(u[sl], self._u[sl])
        return out

    def _apply(self, u_new: np.ndarray) -> np.ndarray:
        """Apply ``u_new``: the internal model follows it; a copy is returned."""
        self._u = u_new
        self._sim.advance(u_new)
        return u_new.copy()

    def _manual_step(self) -> np.ndarray:
        """Manual: the operator's profile through the limits."""
        return self._apply(self._project(self._u_manual))

    def set_manual(self, u: Any) -> None:
        """Manual: the applied profile follows ``u`` (through the limits); the internal model follows it."""
        self._u_manual = np.broadcast_to(as_param("u", u), (self.n_zones,)).astype(float)

    def set_auto(self) -> None:
        """Back to automatic: the QP starts from the applied profile (the move limit bounds the first move)."""
        self._u_manual = None

    @property
    def manual(self) -> bool:
        """Whether the beams are in manual."""
        return self._u_manual is not None

    @property
    def last_u(self) -> np.ndarray:
        """The actuator profile applied last (``u0`` before the first step)."""
        return self._u.copy()
