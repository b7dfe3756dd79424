"""Replay of a recorded loop in the view: a runtime history or a ``papercd cd`` output folder.

:func:`load_replay` reads

* a **runtime history** (``runtime.history``: a ``.csv`` file or a ``.parquet``
  folder, :func:`papercd.runtime.load_history`): per interval the mode, NE 107
  status, faults, the raw scan, the separated CD profile and the actuators
  (CD), or setpoint, measurement and output (loop); with the runtime's
  configuration (``run_config``) also its actuator limits and its audit log;
* a **``papercd cd`` output folder** (``profiles.parquet``,
  ``actuators.parquet``, ``summary.json``): the closed-loop run, its limits,
  the scans before ``control.start_scan`` shown as open loop.

:class:`Replay` answers the page's requests for one moment (the slider's
position) in the same packed format as the live view.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from .data import block_edges, block_mean, limit_flags, pack, two_sigma, variance_partition
from .store import EVENTS, state_header, trend_row

__all__ = ["Replay", "load_replay"]


class Replay:
    """A recorded run held in memory (see the module docstring).

    Parameters
    ----------
    kind : {"cd", "loop"}
        What was recorded.
    seq, t : numpy.ndarray (K,)
        Sequence numbers and process times.
    mode, status, faults : list of str (K,)
        Per row; ``faults`` comma-separated.
    path : str
        What was read (shown in the page).
    cd, scan : numpy.ndarray (K, M), optional
        CD: the measured CD profile and the raw scan.
    u : numpy.ndarray (K, N) or (K,)
        Actuators (CD) or the output (loop).
    y, r : numpy.ndarray (K,), optional
        Loop: measurement and setpoint.
    limits : dict, optional
        Actuator limits.
    target : numpy.ndarray (M,), optional
        CD target (default flat 0).
    events : list of dict
        Audit events.
    heatmap_scans, heatmap_max_bins, variance_window : int
        From ``[view]``.
    """

    def __init__(self, kind: str, seq: np.ndarray, t: np.ndarray, mode: list[str], status: list[str],
                 faults: list[str], path: str, *, cd: np.ndarray | None = None, scan: np.ndarray | None = None,
                 u: np.ndarray | None = None, y: np.ndarray | None = None, r: np.ndarray | None = None,
                 limits: dict[str, Any] | None = None, target: np.ndarray | None = None,
                 events: list[dict[str, Any]] | None = None, heatmap_scans: int = 200, heatmap_max_bins: int = 1000,
                 variance_window: int = 20, controller: str = "") -> None:
        if len(seq) == 0:
            raise ValueError(f"{path}: the history has no rows")
        self.kind = kind
        self.seq, self.t = np.asarray(seq, dtype=np.int64), np.asarray(t, dtype=float)
        self.mode, self.status, self.faults = list(mode), list(status), list(faults)
        self.cd, self.scan, self.u, self.y, self.r = cd, scan, u, y, r
        self.limits = limits or {}
        self.events = [e for e in events or [] if e.get("event") in EVENTS]
        self.heatmap_scans = heatmap_scans
        n = len(self.seq)
        self.meta: dict[str, Any] = {"kind": kind, "source": "replay", "path": path, "n_rows": n,
                                     "limits": self.limits, "can_write": False, "layout": 1,
                                     "controller": controller, "heatmap_scans": heatmap_scans,
                                     "trend_points": len(seq), "variance_window": variance_window}
        self.trend: list[dict[str, Any]] = []
        if kind == "cd":
            if cd is None or u is None:
                raise ValueError(f"{path}: a CD replay needs the CD profiles and the actuators")
            m = cd.shape[1]
            self.target = np.zeros(m) if target is None else np.asarray(target, dtype=float)
            self.edges = block_edges(m, heatmap_max_bins)
            self.meta.update(n_bins=m, n_zones=u.shape[1],
                             heat_x=((self.edges[:-1] + self.edges[1:] - 1) / 2.0).tolist())
            raw = scan if scan is not None else cd
            for k in range(n):
                var = variance_partition(raw[max(0, k - variance_window + 1):k + 1])
                self.trend.append(trend_row(int(self.seq[k]), float(self.t[k]), two_sigma(cd[k], self.target), var,
                                            self.mode[k], self.status[k]))
        else:
            self.meta.update(n_bins=1, n_zones=1)
            f = lambda v: None if not math.isfinite(v) else float(v)  # noqa: E731
            for k in range(n):
                self.trend.append({"seq": int(self.seq[k]), "t": f(self.t[k]), "y": f(y[k]),
                                   "r": f(r[k]) if r is not None else None, "u": f(u[k]), "mode": self.mode[k],
                                   "status": self.status[k]})

    def body(self, index: int, *, with_trend: bool = False) -> bytes:
        """The page's view of row ``index``: its state, the heat-map window ending there, its profiles.

        Parameters
        ----------
        index : int
            Row (0 .. K-1; clipped).
        with_trend : bool
            Include the whole trend (the page asks once).

        Returns
        -------
        bytes
            A :func:`papercd.view.data.pack` body.
        """
        k = int(min(max(index, 0), len(self.seq) - 1))
        faults = [f for f in str(self.faults[k]).split(",") if f]
        state = state_header(self.mode[k], self.mode[k], self.status[k], faults, int(self.seq[k]), float(self.t[k]))
        head: dict[str, Any] = {"version": 0, "source": "replay", "meta": self.meta, "state": state,
                                "connected": True, "error": "", "age_s": None, "events": self.events[-500:],
                                "index": k, "newest_seq": int(self.seq[k])}
        if with_trend:
            head["trend"] = self.trend
        arrays: dict[str, np.ndarray] = {}
        if self.kind == "cd":
            lo = max(0, k - self.heatmap_scans + 1)
            head["heat_seq"] = self.seq[lo:k + 1].tolist()
            head["heat_t"] = self.t[lo:k + 1].tolist()
            head["last_seq"] = int(self.seq[k])
            arrays["heat"] = block_mean(self.cd[lo:k + 1], self.edges).astype(np.float32)
            arrays["cd"] = self.cd[k].astype(np.float32)
            arrays["u"] = self.u[k].astype(np.float32)
            arrays["flags"] = limit_flags(self.u[k], self.limits)
            if self.scan is not None:
                arrays["nan"] = (~np.isfinite(self.scan[k])).astype(np.uint8)
            arrays["target"] = self.target.astype(np.float32)
        return pack(head, arrays)


def _read_audit(path: Path | None) -> list[dict[str, Any]]:
    if path is None or not path.exists():
        return []
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            e = json.loads(line)
        except ValueError:
            continue  # a line cut by a killed process
        if isinstance(e, dict):
            out.append(e)
    return out


def _stack(col: Any, width: int | None = None) -> np.ndarray:
    rows = [np.asarray(v, dtype=float) for v in col]
    w = width if width is not None else max((r.size for r in rows), default=0)
    out = np.full((len(rows), w), np.nan)
    for i, r in enumerate(rows):
        if r.size == w:
            out[i] = r
    return out


def _runtime_history(path: Path, run_config: Path | None, audit_log: Path | None, **kw: Any) -> Replay:
    from ..runtime import load_history

    try:
        df = load_history(path)
    except (OSError, ValueError, KeyError) as exc:
        raise ValueError(f"replay.history: cannot read {path} as a runtime history: {exc}") from None
    limits: dict[str, Any] = {}
    controller = ""
    if run_config is not None:
        from ..runtime.config import CDRunConfig, load_run_config

        rc = load_run_config(run_config)
        if isinstance(rc, CDRunConfig):
            lim = rc.limits
            limits = {"u_min": lim.u_min, "u_max": lim.u_max, "max_move": lim.max_move, "max_diff1": lim.max_diff1,
                      "max_diff2": lim.max_diff2}
            controller = rc.control.kind
        else:
            c = rc.controller.flat()
            limits = {"u_min": c.get("u_min"), "u_max": c.get("u_max"), "rate_limit": c.get("rate_limit")}
            controller = rc.controller.kind
        if audit_log is None and rc.runtime.audit_log:
            audit_log = Path(rc.runtime.audit_log)
    events = _read_audit(audit_log)
    common = dict(seq=df["seq"].to_numpy(), t=df["t"].to_numpy(dtype=float), mode=df["mode"].astype(str).tolist(),
                  status=df["status"].astype(str).tolist(), faults=df["faults"].astype(str).tolist(), path=str(path),
                  limits=limits, events=events, controller=controller)
    if "scan" in df:
        scan = _stack(df["scan"])
        cd = _stack(df["cd"], scan.shape[1])
        empty = ~np.isfinite(cd).any(axis=1)  # before the first separation: the scan about its mean
        if empty.any():
            with np.errstate(invalid="ignore"):
                sub = scan[empty]
                ok = np.isfinite(sub).any(axis=1)
                cd[np.flatnonzero(empty)[ok]] = sub[ok] - np.nanmean(sub[ok], axis=1, keepdims=True)
        return Replay("cd", cd=cd, scan=scan, u=_stack(df["u"]), **common, **kw)
    return Replay("loop", y=df["y"].to_numpy(dtype=float), r=df["r"].to_numpy(dtype=float),
                  u=df["u"].to_numpy(dtype=float), **common, **kw)


def _cd_folder(path: Path, **kw: Any) -> Replay:
    import pandas as pd

    try:
        prof = pd.read_parquet(path / "profiles.parquet")
        act = pd.read_parquet(path / "actuators.parquet")
        summary = json.loads((path / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"replay.history: {path} is not a complete `papercd cd` output folder: {exc}") from None
    closed = prof[prof["run"] == "closed"].sort_values(["scan", "position_mm"])
    k = int(closed["scan"].nunique())
    m = len(closed) // k
    cd = closed["cd"].to_numpy(dtype=float).reshape(k, m)
    scan = closed["scan_measured"].to_numpy(dtype=float).reshape(k, m)
    t = closed["t"].to_numpy(dtype=float).reshape(k, m)[:, 0]
    act = act.sort_values(["scan", "zone"])
    u = act["u"].to_numpy(dtype=float).reshape(k, -1)
    cfg = summary.get("config", {})
    limits = dict(cfg.get("limits", {}))
    control = cfg.get("control", {})
    start = int(control.get("start_scan", 0)) if control.get("kind", "none") != "none" else k
    mode = ["open" if i < start else "auto" for i in range(k)]
    return Replay("cd", seq=np.arange(k), t=t, mode=mode, status=["good"] * k, faults=[""] * k, path=str(path),
                  cd=cd, scan=scan, u=u, limits=limits, controller=str(control.get("kind", "")), **kw)


def load_replay(history: str | Path, *, run_config: str | Path | None = None, audit_log: str | Path | None = None,
                heatmap_scans: int = 200, heatmap_max_bins: int = 1000, variance_window: int = 20) -> Replay:
    """Read a recorded run for the view (see the module docstring).

    Parameters
    ----------
    history : str or Path
        Runtime history (``.csv``/``.parquet``) or a ``papercd cd`` output folder.
    run_config : str or Path, optional
        The runtime configuration that wrote the history (limits, audit log).
    audit_log : str or Path, optional
        Audit log to show (default: the runtime configuration's).
    heatmap_scans, heatmap_max_bins, variance_window : int
        From ``[view]``.

    Returns
    -------
    Replay

    Raises
    ------
    ValueError
        Nothing readable at ``history`` (the message names it).
    """
    p = Path(history)
    kw = dict(heatmap_scans=heatmap_scans, heatmap_max_bins=heatmap_max_bins, variance_window=variance_window)
    if not p.exists():
        raise ValueError(f"replay.history: {p} does not exist")
    if p.is_dir() and (p / "profiles.parquet").exists():
        return _cd_folder(p, **kw)
    return _runtime_history(p, None if run_config is None else Path(run_config),
                            None if audit_log is None else Path(audit_log), **kw)
