"""The loop's history: one row per control interval, to CSV or Parquet, and back into papercd's results.

A ``.csv`` history is appended row by row (profiles as JSON lists in their
cells); a ``.parquet`` history is a directory of part files, each written
atomically, so a killed runtime leaves every part it finished readable
(``pandas.read_parquet`` reads the directory as one table). :func:`load_history`
reads either; :func:`to_sim_result` and :func:`to_cd_result` turn a history
into the :class:`~papercd.sim.result.SimResult` / :class:`~papercd.sim.cd_sim.CDResult`
that papercd's plots take.
"""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["History", "load_history", "to_sim_result", "to_cd_result"]

# nan_count / recovery_count: the controller's totals so far (invalid measurements held, states re-initialised)
_LOOP_COLS = ["seq", "t", "mode", "status", "faults", "nan_count", "recovery_count", "r", "y", "u"]
_CD_COLS = ["seq", "t", "mode", "status", "faults", "nan_count", "recovery_count", "two_sigma", "md", "scan", "cd",
            "u"]


class History:
    """Rows of a running loop, flushed every ``flush_every`` intervals.

    Parameters
    ----------
    path : str or Path
        ``.csv`` file or ``.parquet`` directory.
    kind : {"loop", "cd"}
        Loop kind (the columns).
    flush_every : int
        Intervals between writes.
    fsync : bool
        Flush each write to the disk.
    background : bool
        Do not write from :meth:`append`: the owner takes the due rows with
        :meth:`take_due` and writes them with :meth:`write_rows` (in a worker
        thread, off the control path).
    """

    def __init__(self, path: str | Path, kind: str, flush_every: int = 20, *, fsync: bool = True,
                 background: bool = False) -> None:
        self.path = Path(path)
        self.fsync = fsync
        self.background = background
        self.kind = kind
        self.flush_every = int(flush_every)
        self.rows: list[dict[str, Any]] = []
        self.parquet = self.path.suffix == ".parquet"
        if self.parquet:
            self.path.mkdir(parents=True, exist_ok=True)
            self._part = len(list(self.path.glob("part-*.parquet")))
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)

    def append(self, loop: Any, sample: Any) -> None:
        """Add the row of the interval ``loop`` just ran on ``sample``."""
        base = {"seq": int(sample.seq), "t": float(sample.t) if math.isfinite(sample.t) else float(sample.seq) * loop.ts,
                "mode": loop.mode.value, "status": loop.status.value, "faults": ",".join(sorted(loop.faults)),
                "nan_count": int(loop.nan_count.sum()), "recovery_count": int(loop.recovery_count.sum())}
        if self.kind == "loop":
            base.update(r=float(loop.r), y=float(sample.value[0]), u=float(loop.u[0]))
        else:
            v = np.asarray(sample.value, dtype=float)
            ok = np.isfinite(v)
            base.update(two_sigma=float(2 * np.std(v[ok])) if ok.any() else math.nan,
                        md=float(np.mean(v[ok])) if ok.any() else math.nan, scan=v.tolist(),
                        cd=[] if loop.last_cd is None else np.asarray(loop.last_cd, dtype=float).tolist(),
                        u=loop.u.tolist())
        self.rows.append(base)
        if not self.background and len(self.rows) >= self.flush_every:
            self.flush()

    def take_due(self, force: bool = False) -> tuple[int, list[dict[str, Any]]] | None:
        """The buffered rows and their part number when ``flush_every`` are due (or ``force``), else None."""
        if not self.rows or (len(self.rows) < self.flush_every and not force):
            return None
        rows, self.rows = self.rows, []
        part = self._part if self.parquet else 0
        if self.parquet:
            self._part += 1
        return part, rows

    def flush(self) -> None:
        """Write the buffered rows now."""
        due = self.take_due(force=True)
        if due is not None:
            self.write_rows(*due)

    def write_rows(self, part: int, rows: list[dict[str, Any]]) -> None:
        """Write rows taken by :meth:`take_due` (the only method that touches the files)."""
        cols = _LOOP_COLS if self.kind == "loop" else _CD_COLS
        if self.parquet:
            import pandas as pd

            tmp = self.path / f".part-{part:06d}.tmp"
            pd.DataFrame(rows, columns=cols).to_parquet(tmp, index=False)
            if self.fsync:
                fd = os.open(tmp, os.O_RDONLY)
                os.fsync(fd)
                os.close(fd)
            os.replace(tmp, self.path / f"part-{part:06d}.parquet")
            return
        new = not self.path.exists()
        with open(self.path, "a", newline="", encoding="utf-8") as f:
            w = csv.DictWriter(f, fieldnames=cols)
            if new:
                w.writeheader()
            for r in rows:
                w.writerow({k: json.dumps(v) if isinstance(v, list) else v for k, v in r.items()})
            f.flush()
            if self.fsync:
                os.fsync(f.fileno())


def load_history(path: str | Path):
    """Read a history (CSV file or Parquet directory) into a pandas DataFrame, profiles as arrays.

    Parameters
    ----------
    path : str or Path
        What :class:`History` wrote.

    Returns
    -------
    pandas.DataFrame
        One row per interval, sorted by ``seq`` (a restarted runtime's repeated rows dropped).
    """
    import pandas as pd

    p = Path(path)
    if p.is_dir():
        parts = sorted(p.glob("part-*.parquet"))
        if not parts:
            raise ValueError(f"{p}: no history parts")
        df = pd.concat([pd.read_parquet(x) for x in parts], ignore_index=True)
    else:
        text_cols = ("faults", "mode", "status")
        with open(p, newline="", encoding="utf-8") as f:
            cols = next(csv.reader(f), [])
        # the fault named "nan" is text, not a missing value: the usual NA strings count in the other columns only
        na = ["", "nan", "NaN", "NA", "null"]
        df = pd.read_csv(p, dtype={c: str for c in text_cols}, keep_default_na=False,
                         na_values={c: na for c in cols if c not in text_cols})
        for c in ("scan", "cd", "u"):
            # profiles are JSON lists in their cells (text: object dtype, or str from pandas 3 on)
            if c in df and not pd.api.types.is_numeric_dtype(df[c]):
                df[c] = df[c].map(lambda s: np.asarray(json.loads(s), dtype=float))
    df["faults"] = df["faults"].fillna("").astype(str)
    return df.drop_duplicates("seq", keep="last").sort_values("seq").reset_index(drop=True)


def to_sim_result(df: Any, ts: float):
    """A loop history as a :class:`~papercd.sim.result.SimResult` (``.plot()``, ``.metrics()``).

    Parameters
    ----------
    df : pandas.DataFrame
        :func:`load_history` of a loop history.
    ts : float
        Control interval.
    """
    from ..sim.result import SimResult

    n = len(df)
    col = lambda c: np.asarray(df[c], dtype=float).reshape(n, 1)  # noqa: E731
    return SimResult(t=np.asarray(df["t"], dtype=float), r=col("r"), y=col("y"), u=col("u"),
                     disturbance=np.zeros((n, 1)), speed=np.ones((n, 1)), nan_count=np.zeros(1, dtype=np.int64),
                     dt=ts, ts=ts, squeeze=True, final_state={}, meta={"source": "papercd run history"})


def to_cd_result(df: Any, *, scan_time: float, bin_width_mm: float, zone_spacing_mm: float):
    """A CD history as a :class:`~papercd.sim.cd_sim.CDResult` for papercd's CD figures.

    The true profile of a running machine is not known: ``profile`` is the
    measured scan with its mean removed (what the gauge saw).

    Parameters
    ----------
    df : pandas.DataFrame
        :func:`load_history` of a CD history.
    scan_time, bin_width_mm, zone_spacing_mm : float
        Geometry and timing (the runtime's configuration).
    """
    from ..sim.cd_sim import CDResult

    scan = np.vstack([np.asarray(v, dtype=float) for v in df["scan"]])
    cd = np.vstack([np.asarray(v, dtype=float) if len(v) else np.full(scan.shape[1], np.nan) for v in df["cd"]])
    u = np.vstack([np.asarray(v, dtype=float) for v in df["u"]])
    prof = scan - np.nanmean(scan, axis=1, keepdims=True)
    return CDResult(t=np.asarray(df["t"], dtype=float), u=u, profile=prof, scan=scan, cd_raw=cd, cd=cd,
                    md_estimate=np.asarray(df["md"], dtype=float), zone=None, bin_width_mm=bin_width_mm,
                    zone_spacing_mm=zone_spacing_mm, scan_time=scan_time, control_start=0,
                    meta={"source": "papercd run history"})
