"""The result of a closed-loop run: time series, metrics and export."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["SimResult"]


@dataclass
class SimResult:
    """Time series of a closed-loop simulation.

    Attributes
    ----------
    t : numpy.ndarray
        Time grid, shape ``(N,)``.
    r, y, u, disturbance, speed : numpy.ndarray
        Setpoint, measurement, applied command, input disturbance and relative
        speed. Shape ``(N,)`` for a single loop, ``(N, B)`` for a batch
        (one column per loop).
    nan_count : int or numpy.ndarray
        Invalid measurements (NaN, inf or outside the controller's ``[y_min, y_max]``)
        the controller held (per loop for a batch).
    recovery_count : int or numpy.ndarray
        Samples after which the controller found a loop's states non-finite and
        re-initialised them from the last valid measurement and the applied command
        (per loop for a batch; see :class:`papercd.control.base.Controller`).
    dt, ts : float
        Simulation step and controller sample time.
    final_state : dict
        State to pass as ``simulate(..., state=...)`` to continue from ``t[-1]``.
    meta : dict
        Descriptions of the plant and controller.
    observer : ObserverRecord or None
        The ESO record of ``simulate(..., observer=True)``
        (:class:`papercd.sim.observer.ObserverRecord`); ``None`` otherwise. Read it
        through :attr:`eso`, :attr:`disturbance_estimate`, :attr:`eso_measurement`,
        :attr:`eso_input` and :attr:`total_disturbance`.
    """

    t: np.ndarray
    r: np.ndarray
    y: np.ndarray
    u: np.ndarray
    disturbance: np.ndarray
    speed: np.ndarray
    nan_count: np.ndarray
    dt: float
    ts: float
    squeeze: bool = True
    final_state: dict[str, Any] = field(default_factory=dict, repr=False)
    meta: dict[str, Any] = field(default_factory=dict)
    observer: Any = field(default=None, repr=False)
    recovery_count: Any = field(default_factory=lambda: np.zeros(1, dtype=np.int64))

    def __post_init__(self) -> None:
        if self.squeeze:
            for name in ("r", "y", "u", "disturbance", "speed"):
                a = getattr(self, name)
                if a.ndim == 2 and a.shape[1] == 1:
                    setattr(self, name, a[:, 0])
            for name in ("nan_count", "recovery_count"):
                v = getattr(self, name)
                if np.size(v) == 1:
                    setattr(self, name, int(np.asarray(v).reshape(-1)[0]))

    @property
    def batch_size(self) -> int:
        """Number of loops."""
        return 1 if self.y.ndim == 1 else self.y.shape[1]

    def _2d(self, name: str) -> np.ndarray:
        a = getattr(self, name)
        return a[:, None] if a.ndim == 1 else a

    def loop(self, i: int) -> "SimResult":
        """The single-loop result of loop ``i`` of a batch."""
        pick = lambda a: np.array(self._2d(a)[:, i])  # noqa: E731
        return SimResult(t=self.t, r=pick("r"), y=pick("y"), u=pick("u"), disturbance=pick("disturbance"),
                         speed=pick("speed"), nan_count=np.atleast_1d(self.nan_count)[[i]], dt=self.dt,
                         ts=self.ts, squeeze=True, meta=dict(self.meta),
                         observer=None if self.observer is None else self.observer.loop(i),
                         recovery_count=np.broadcast_to(np.atleast_1d(self.recovery_count), (self.batch_size,))[[i]])

    # ------------------------------------------------------------ the observer record
    def _observer(self) -> Any:
        if self.observer is None:
            raise ValueError("this run has no observer record: simulate(..., observer=True) records it "
                             "(for a controller with an observer, the ADRC family)")
        return self.observer

    def _obs(self, a: np.ndarray) -> np.ndarray:
        # (N, B[, m]) -> (N[, m]) for a single loop, as y and u are squeezed
        return a[:, 0] if self.squeeze and a.shape[1] == 1 else a

    @property
    def eso(self) -> np.ndarray:
        """ESO estimates ``z1 .. z_{n+1}`` the law used, shape ``(N, n + 1)`` (``(N, B, n + 1)`` for a batch).

        Held between samples, NaN before the first; ``z1`` estimates the ESO's
        measurement (:attr:`eso_measurement`, the output ``y`` unless a
        predictor builds it), the last column the total disturbance.
        """
        rec = self._observer()
        return self._obs(rec.values[:, :, :rec.order + 1])

    @property
    def disturbance_estimate(self) -> np.ndarray:
        """The ESO's total-disturbance estimate (its last state), shape ``(N,)`` or ``(N, B)``."""
        rec = self._observer()
        return self._obs(rec.values[:, :, rec.order])

    @property
    def eso_measurement(self) -> np.ndarray:
        """The ESO's measurement ``y_fb`` at each sample (held), shape ``(N,)`` or ``(N, B)``."""
        rec = self._observer()
        return self._obs(rec.values[:, :, rec.order + 1])

    @property
    def eso_input(self) -> np.ndarray:
        """The input ``u_eso`` of the ESO's prediction at each sample (held), shape ``(N,)`` or ``(N, B)``."""
        rec = self._observer()
        return self._obs(rec.values[:, :, rec.order + 2])

    @property
    def total_disturbance(self) -> np.ndarray:
        """The true total disturbance the ESO estimates, shape ``(N,)`` or ``(N, B)``.

        The exact average of ``f = y_fb^(n) - b0 u_eso`` over each sample
        interval (:func:`papercd.sim.observer.total_disturbance`), held;
        compare with :attr:`disturbance_estimate`.
        """
        from .observer import total_disturbance

        return self._obs(total_disturbance(self._observer()))

    @property
    def unstable(self) -> np.ndarray:
        """Per-loop flag: ``y`` or ``u`` non-finite or beyond 1e3 times the setpoint scale."""
        from .metrics import is_unstable

        return is_unstable(self._2d("y"), self._2d("u"), self._2d("r"))

    def metrics(self, windows: Any = None, names: Any = None, *, band: float | None = None,
                bound: float | None = None, ss_span: float | None = None, backend: str = "auto"):
        """Metrics per loop and window (a pandas DataFrame; definitions in :mod:`papercd.sim.metrics`).

        Parameters
        ----------
        windows : sequence of (t0, t1), optional
            Default: the whole run, ``(t[0], t[-1])``, as one window named
            ``"all"``, whatever its length. An experiment with its own
            windows passes them (the paper's protocol: tracking ``[0, 80)``
            and disturbance ``[80, 160]``, as
            :attr:`papercd.report.scenarios.Scenario.windows`).
        names : sequence of str, optional
            Window names.
        band, bound, ss_span : float, optional
            As :func:`papercd.sim.metrics.compute_metrics` (``None``: its default).
        backend : {"auto", "numpy", "numba"}
            The numpy path or the compiled one (``"auto"``: as ``compute_metrics`` chooses).
        """
        from .metrics import compute_metrics

        given = {k: v for k, v in (("band", band), ("bound", bound), ("ss_span", ss_span)) if v is not None}
        return compute_metrics(self.t, self._2d("r"), self._2d("y"), self._2d("u"), windows=windows,
                               names=names, backend=backend, **given)

    def to_pandas(self):
        """Long-form table: one row per (loop, time) with ``t, loop, r, y, u, disturbance, speed``."""
        import pandas as pd

        n, b = self.t.size, self.batch_size
        data = {"t": np.tile(self.t, b), "loop": np.repeat(np.arange(b), n)}
        for name in ("r", "y", "u", "disturbance", "speed"):
            data[name] = self._2d(name).T.reshape(-1)
        return pd.DataFrame(data)

    def to_parquet(self, path: str | Path, *, rows_per_group: int = 1 << 20) -> Path:
        """Write :meth:`to_pandas` to a Parquet file (via pyarrow) and return its path.

        The table is written in row groups of whole loops, about
        ``rows_per_group`` rows each, built one at a time: the memory it takes
        beyond the result is one row group (7 columns of 8 bytes a row), not
        the whole long table (7 times the records, and as much again for its
        Arrow copy). The file is the same table :meth:`to_pandas` gives.

        Parameters
        ----------
        path : str or pathlib.Path
            File to write.
        rows_per_group : int
            Target rows per row group (at least one loop each).
        """
        import pyarrow as pa
        import pyarrow.parquet as pq

        path = Path(path)
        n, b = self.t.size, self.batch_size
        per = max(1, int(rows_per_group) // max(1, n))  # loops per row group
        # the schema (with its pandas metadata) from one loop, so the file reads back as to_pandas() does
        schema = pa.Table.from_pandas(self._long_frame(0, 1), preserve_index=False).schema
        schema = schema.with_metadata({**(schema.metadata or {}), b"papercd": repr(self.meta).encode()})
        with pq.ParquetWriter(path, schema) as writer:
            for lo in range(0, b, per):
                block = self._long_frame(lo, min(b, lo + per))
                writer.write_table(pa.Table.from_pandas(block, schema=schema, preserve_index=False))
        return path

    def _long_frame(self, lo: int, hi: int):
        """The rows of :meth:`to_pandas` for loops ``lo .. hi - 1``."""
        import pandas as pd

        n, k = self.t.size, hi - lo
        data = {"t": np.tile(self.t, k), "loop": np.repeat(np.arange(lo, hi), n)}
        for name in ("r", "y", "u", "disturbance", "speed"):
            data[name] = self._2d(name)[:, lo:hi].T.reshape(-1)
        return pd.DataFrame(data)

    def plot(self, ax: Any = None, *, label: str | None = None, show_setpoint: bool = True, observer: bool = False,
             loop: int = 0):
        """Output and command against time, one line per loop (:func:`papercd.sim.plots.plot_response`).

        With ``observer=True``: the ESO's estimates against the true output and
        the true total disturbance instead (:func:`papercd.sim.plots.plot_observer`;
        needs ``simulate(..., observer=True)``).

        Parameters
        ----------
        ax : pair of matplotlib Axes, optional
            Axes to draw on; new ones are made if omitted.
        label : str, optional
            Legend label.
        show_setpoint : bool
            Draw the setpoint dashed.
        observer : bool
            Draw the observer's estimates instead.
        loop : int
            With ``observer=True``: which loop of a batch.

        Returns
        -------
        matplotlib.figure.Figure
        """
        if observer:
            from .plots import plot_observer

            return plot_observer(self, ax=ax, loop=loop)
        from .plots import plot_response

        return plot_response(self, ax=ax, label=label, show_setpoint=show_setpoint)
