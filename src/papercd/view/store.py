"""The view's memory of a live loop: the last scans (or samples), the trends, the state and the events.

A live source (:mod:`papercd.view.sources`) feeds a :class:`Store`; the page
asks it, by long polling, for everything newer than what it has
(:meth:`Store.body`). Everything runs in the server's event loop: no locks.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .data import block_edges, block_mean, limit_flags, pack, two_sigma, variance_partition

__all__ = ["Store", "ScanRow", "trend_row", "state_header"]

#: audit events the page lists (the fault history and what operators did; not the runtime's "gap" records of
#: samples it missed, which a fast loop writes many times a second)
EVENTS = ("fault", "fault_cleared", "mode", "setpoint", "manual_output", "params", "release_hold", "refused",
          "restored", "start", "connected")


@dataclass
class ScanRow:
    """One CD scan as the page draws it."""

    seq: int
    t: float
    cd: np.ndarray        # float32 (M,): the measured CD profile
    heat: np.ndarray      # float32 (B,): the same, averaged in blocks for the heat map
    u: np.ndarray         # float32 (N,): the actuator profile
    flags: np.ndarray     # uint8 (N,): zones at a limit (data.limit_flags)
    nan: np.ndarray | None = None  # uint8 (M,): bins without a measurement in the raw scan (1)
    trend: dict[str, Any] = field(default_factory=dict)


def trend_row(seq: int, t: float, two_sig: float, var: dict[str, float], mode: str, status: str) -> dict[str, Any]:
    """The scalars of one scan in the trends.

    Parameters
    ----------
    seq, t : int, float
        Sequence number and process time (s; NaN: unknown).
    two_sig : float
        CD 2-sigma of the scan (:func:`papercd.view.data.two_sigma`).
    var : dict
        :func:`papercd.view.data.variance_partition` of the window ending at this scan.
    mode, status : str
        The loop's mode and NE 107 status at this scan.

    Returns
    -------
    dict
    """
    return {"seq": int(seq), "t": None if not math.isfinite(t) else float(t), "two_sigma": two_sig,
            "var_md": var["md"], "var_cd": var["cd"], "var_res": var["residual"], "var_total": var["total"],
            "mode": mode, "status": status}


def state_header(mode: str, prev_mode: str, status: str, faults: list[str], seq: int | None,
                 t: float | None, **extra: Any) -> dict[str, Any]:
    """The loop's state as the page reads it.

    Parameters
    ----------
    mode, prev_mode, status : str
        Mode, the mode before the last change, NE 107 status.
    faults : list of str
        Active faults.
    seq : int or None
        Newest sequence number.
    t : float or None
        Its process time, s.
    **extra
        Further keys passed through.

    Returns
    -------
    dict
    """
    return {"mode": mode, "prev_mode": prev_mode, "status": status, "faults": list(faults), "seq": seq, "t": t,
            **extra}


class Store:
    """What the view knows of a live source (see the module docstring).

    Parameters
    ----------
    heatmap_scans, heatmap_max_bins, trend_points, variance_window : int
        From ``[view]``.
    """

    def __init__(self, *, heatmap_scans: int = 200, heatmap_max_bins: int = 1000, trend_points: int = 2000,
                 variance_window: int = 20) -> None:
        self.heatmap_scans = heatmap_scans
        self.heatmap_max_bins = heatmap_max_bins
        self.trend_points = trend_points
        self.variance_window = variance_window
        self.meta: dict[str, Any] = {"kind": None}
        self.version = 0
        self._changed = asyncio.Event()
        self.rows: deque[ScanRow] = deque(maxlen=heatmap_scans)
        self.trend: deque[dict[str, Any]] = deque(maxlen=trend_points)
        self._raw: deque[np.ndarray] = deque(maxlen=variance_window)
        self.state: dict[str, Any] = state_header("", "", "", [], None, None)
        self.connected = False
        self.error = ""
        self.updated_wall: float | None = None  # wall time of the newest sample
        self.target: np.ndarray | None = None
        self.u_manual: np.ndarray | None = None
        self.events: list[dict[str, Any]] = []
        self._event_keys: set[tuple[str, str]] = set()
        self.edges: np.ndarray | None = None

    # ------------------------------------------------------------ changes
    def bump(self) -> None:
        """Something changed: wake the pages waiting for it."""
        self.version += 1
        self._changed.set()
        self._changed = asyncio.Event()

    async def wait(self, version: int, timeout: float) -> None:
        """Return when :attr:`version` is past ``version``, or after ``timeout`` seconds."""
        ev = self._changed
        if self.version > version:
            return
        try:
            await asyncio.wait_for(ev.wait(), timeout)
        except asyncio.TimeoutError:
            pass

    def configure(self, meta: dict[str, Any]) -> None:
        """What the source is (kind, sizes, limits, names); a different layout forgets the old rows."""
        old = self.meta
        keep = all(old.get(k) == meta.get(k) for k in ("kind", "n_bins", "n_zones"))
        if not keep:
            self.rows.clear()
            self.trend.clear()
            self._raw.clear()
        self.meta = dict(meta, heatmap_scans=self.heatmap_scans, trend_points=self.trend_points,
                         variance_window=self.variance_window)
        self.meta["layout"] = old.get("layout", 0) + (0 if keep else 1)
        if meta.get("kind") == "cd":
            self.edges = block_edges(int(meta["n_bins"]), self.heatmap_max_bins)
            centres = (self.edges[:-1] + self.edges[1:] - 1) / 2.0
            self.meta["heat_x"] = centres.tolist()
        self.bump()

    def set_connection(self, connected: bool, error: str = "") -> None:
        """The source's connection state (shown in the page's header)."""
        if (connected, error) != (self.connected, self.error):
            self.connected, self.error = connected, error
            self.bump()

    def set_state(self, state: dict[str, Any]) -> None:
        """Mode, status, faults (bumps only when they changed)."""
        if state != self.state:
            self.state = state
            self.bump()

    def merge_events(self, events: list[dict[str, Any]]) -> None:
        """Add the audit events not seen yet (the runtime publishes its last ones)."""
        new = False
        for e in events:
            if not isinstance(e, dict) or e.get("event") not in EVENTS:
                continue
            key = (str(e.get("time")), str(e.get("event")))
            if key in self._event_keys:
                continue
            self._event_keys.add(key)
            self.events.append(e)
            new = True
        if new:
            del self.events[:-500]
            self._event_keys = {(str(e.get("time")), str(e.get("event"))) for e in self.events}
            self.bump()

    def _restarted(self, seq: int) -> bool:
        """Whether ``seq`` is the newest one again (a second read of it: ignored); a sequence number before the
        newest one means the source started again: the old rows are forgotten."""
        if self.trend and seq == self.trend[-1]["seq"]:
            return True
        if self.trend and seq < self.trend[-1]["seq"]:
            self.rows.clear()
            self.trend.clear()
            self._raw.clear()
            self.meta = {**self.meta, "layout": self.meta.get("layout", 0) + 1}
        return False

    def add_cd(self, seq: int, t: float, cd: Any, scan: Any, u: Any, state: dict[str, Any], *,
               target: Any = None, u_manual: Any = None) -> None:
        """A new CD scan: its profile, the raw scan (for the variance partition) and the actuator profile."""
        if self._restarted(seq):
            self.set_state(state)
            return
        cd = np.asarray(cd, dtype=float)
        scan = np.asarray(scan, dtype=float)
        if target is not None:
            self.target = np.asarray(target, dtype=float)
        if u_manual is not None:
            self.u_manual = np.asarray(u_manual, dtype=float)
        if scan.size == cd.size and np.isfinite(scan).any():
            self._raw.append(scan)
        var = variance_partition(np.vstack(self._raw)) if self._raw else variance_partition(cd)
        tgt = self.target if self.target is not None and self.target.shape == cd.shape else None
        row = ScanRow(seq=int(seq), t=float(t), cd=cd.astype(np.float32),
                      heat=block_mean(cd, self.edges).astype(np.float32) if self.edges is not None else
                      cd.astype(np.float32),
                      u=np.asarray(u, dtype=np.float32), flags=limit_flags(u, self.meta.get("limits")),
                      nan=(~np.isfinite(scan)).astype(np.uint8) if scan.size == cd.size else None)
        row.trend = trend_row(seq, t, two_sigma(cd, tgt), var, state["mode"], state["status"])
        self.rows.append(row)
        self.trend.append(row.trend)
        self.state = state
        self.updated_wall = time.time()
        self.bump()

    def add_loop(self, seq: int, t: float, y: float, r: float | None, u: float, state: dict[str, Any], *,
                 u_manual: float | None = None) -> None:
        """A new sample of a single loop."""
        if self._restarted(seq):
            self.set_state(state)
            return
        f = lambda v: None if v is None or not math.isfinite(v) else float(v)  # noqa: E731
        self.trend.append({"seq": int(seq), "t": f(t), "y": f(y), "r": f(r), "u": f(u), "mode": state["mode"],
                           "status": state["status"]})
        if u_manual is not None:
            self.u_manual = np.atleast_1d(np.asarray(u_manual, dtype=float))
        self.state = state
        self.updated_wall = time.time()
        self.bump()

    # ------------------------------------------------------------ what a page receives
    def header(self) -> dict[str, Any]:
        """The state part of every answer."""
        now = time.time()
        return {"version": self.version, "source": "live", "meta": self.meta, "state": self.state,
                "connected": self.connected, "error": self.error,
                "age_s": None if self.updated_wall is None else now - self.updated_wall,
                "events": self.events[-200:],
                "u_manual": None if self.u_manual is None else self.u_manual.tolist()}

    def body(self, since_seq: int) -> bytes:
        """Everything newer than scan (sample) ``since_seq``: trend rows, heat-map rows, the newest profiles.

        Parameters
        ----------
        since_seq : int
            The newest sequence number the page has (-1: none).

        Returns
        -------
        bytes
            A :func:`papercd.view.data.pack` body.
        """
        head = self.header()
        head["trend"] = [r for r in self.trend if r["seq"] > since_seq]
        head["newest_seq"] = self.trend[-1]["seq"] if self.trend else None
        arrays: dict[str, np.ndarray] = {}
        if self.meta.get("kind") == "cd" and self.rows:
            new = [r for r in self.rows if r.seq > since_seq]
            head["heat_seq"] = [r.seq for r in new]
            head["heat_t"] = [r.t for r in new]
            last = self.rows[-1]
            head["last_seq"] = last.seq
            if new:
                arrays["heat"] = np.vstack([r.heat for r in new])
                arrays["cd"] = last.cd
                arrays["u"] = last.u
                arrays["flags"] = last.flags
                if last.nan is not None:
                    arrays["nan"] = last.nan  # the separated profile holds those bins: the page marks them
                if self.target is not None:
                    arrays["target"] = self.target
        return pack(head, arrays)
