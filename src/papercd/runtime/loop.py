"""The control loop of the runtime, apart from the network: modes, faults, status, checkpoint, logs.

:class:`ControlLoop` receives one :class:`Sample` per control interval (a
measurement with its sequence number, quality and the machine's state), runs
the papercd controller and returns the command to write. Around the
controller it keeps

* **modes** ``auto`` / ``manual`` / ``hold`` with bumpless transfer both ways
  (the controllers' own ``set_manual`` / ``set_auto`` tracking);
* **faults** -- stale, repeated, NaN, bad-quality measurement, lost
  connection, missed heartbeat, stuck actuator -- which put the loop in
  ``hold`` (the output kept, never zeroed) with a NAMUR NE 107 status, and
  the return to the previous mode, bumplessly, when the fault clears;
* **operator commands** (:meth:`ControlLoop.command`): mode switch, hold
  release, setpoint change, manual output, parameter change -- the one path
  the configuration, the runtime's OPC UA methods and an operator view use,
  each one checkpointed and written to the audit log;
* a **checkpoint** of everything needed to continue exactly, written
  atomically every interval (:mod:`papercd.runtime.codec`) in a worker
  thread after the command is out, and a small **journal** of the sample
  each interval answers, written before the command: a runtime killed at any
  point continues exactly (see :meth:`ControlLoop.restore_checkpoint`);
* the controllers' own **diagnostics** -- invalid measurements held
  (``nan_count``) and faulted states re-initialised (``recovery_count``) --
  counted per interval, audited and given an NE 107 status;
* the **audit log** (JSON lines) and the loop's **history** (CSV or Parquet,
  :mod:`papercd.runtime.history`).
"""

from __future__ import annotations

import copy
import hashlib
import inspect
import json
import math
import time
import threading
from dataclasses import dataclass, field
from datetime import datetime, timezone
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

from .codec import RecordFile, atomic_write_text, dumps_state, fsync_path, loads_state, read_record

__all__ = ["NE107", "Mode", "Sample", "ControlLoop", "FAULT_STATUS", "AuditLog", "CheckpointError",
           "CheckpointWriter"]


class NE107(str, Enum):
    """NAMUR NE 107 status signals (plus ``good``), in their order of precedence."""

    FAILURE = "failure"
    FUNCTION_CHECK = "function_check"
    OUT_OF_SPECIFICATION = "out_of_specification"
    MAINTENANCE_REQUIRED = "maintenance_required"
    GOOD = "good"


_PRECEDENCE = [NE107.FAILURE, NE107.FUNCTION_CHECK, NE107.OUT_OF_SPECIFICATION, NE107.MAINTENANCE_REQUIRED,
               NE107.GOOD]


class Mode(str, Enum):
    """Operating modes."""

    AUTO = "auto"
    MANUAL = "manual"
    HOLD = "hold"


#: fault -> (NE 107 status, whether the loop holds)
FAULT_STATUS: dict[str, tuple[NE107, bool]] = {
    "connection": (NE107.FAILURE, True),       # the process cannot be read or written
    "bad_quality": (NE107.FAILURE, True),      # the server marks the measurement bad (gauge dropout)
    "heartbeat": (NE107.FAILURE, True),        # the server's heartbeat stopped
    "stale": (NE107.FUNCTION_CHECK, True),     # no new sample (frozen gauge, stopped scanner)
    "repeated": (NE107.FUNCTION_CHECK, True),  # the same values again (frozen scan)
    "nan": (NE107.OUT_OF_SPECIFICATION, True),  # NaN in the measurement beyond the tolerated fraction
    "actuator": (NE107.MAINTENANCE_REQUIRED, True),  # the actuator does not follow its command (stuck)
    "speed": (NE107.OUT_OF_SPECIFICATION, False),  # machine speed outside the configured range
    "recovery": (NE107.MAINTENANCE_REQUIRED, False),  # the controller re-initialised faulted states
    "latched": (NE107.FUNCTION_CHECK, True),   # a cleared fault whose hold waits for an operator release
    "operator": (NE107.FUNCTION_CHECK, True),  # an operator put the loop in hold
}


class CheckpointError(RuntimeError):
    """A checkpoint that does not belong to this runtime's configuration, or cannot be read."""


@dataclass
class Sample:
    """What the runtime read from the process in one interval.

    Attributes
    ----------
    seq : int
        Sample (scan) number.
    value : numpy.ndarray
        Measurement in engineering units, shape (1,) or (M,).
    good : bool
        The server's quality (StatusCode good).
    speed : float
        Relative machine speed (NaN when not read).
    readback : numpy.ndarray or None
        The actuator position the process reports.
    t : float
        Process time of the sample (NaN when not read).
    """

    seq: int
    value: np.ndarray
    good: bool = True
    speed: float = math.nan
    readback: np.ndarray | None = None
    t: float = math.nan


class AuditLog:
    """Append-only JSON-lines log: one object per event, flushed and fsynced as written."""

    def __init__(self, path: str | Path | None, *, fsync: bool = True) -> None:
        self.path = None if path is None else Path(path)
        self.fsync = fsync
        self.events: list[dict[str, Any]] = []  # kept in memory too (the operator view's fault history)
        self.muted = False  # a replayed interval's events are in the log already
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)

    def write(self, event: str, **data: Any) -> dict[str, Any]:
        """Record an event with a UTC timestamp."""
        rec = {"time": datetime.now(timezone.utc).isoformat(timespec="microseconds"), "event": event, **data}
        if self.muted:
            return rec
        self.events.append(rec)
        del self.events[:-1000]
        if self.path is not None:
            import os

            with open(self.path, "a", encoding="utf-8") as f:
                f.write(json.dumps(rec, default=_plain, allow_nan=False) + "\n")
                f.flush()
                if self.fsync:
                    os.fsync(f.fileno())
        return rec


class CheckpointWriter:
    """The checkpoint's disk writes in one worker thread, off the control path; the newest state wins.

    A snapshot queued while the thread is still writing an older one, or within :attr:`min_gap` of
    the last write, replaces any snapshot waiting behind it: the thread never falls behind by more
    than one write, and a loop of a few milliseconds does not keep it (and the interpreter lock it
    takes to encode) busy all the time -- the loop's journal covers the intervals whose checkpoint
    was skipped or is late. A waiting :meth:`submit` is written at once.

    Parameters
    ----------
    path : str or Path
        The checkpoint file.
    durability : {"immediate", "deferred", "none"}
        ``immediate``: a write is fsynced before it counts as in place;
        ``deferred``: fsynced right after its rename, in the same thread (a
        power loss may cost the last intervals, a killed process nothing);
        ``none``: never fsynced.
    """

    #: wall s between two writes at least (unless one is waited for)
    min_gap = 0.05

    def __init__(self, path: str | Path, durability: str) -> None:
        self.path = Path(path)
        self.durability = durability
        self._cond = threading.Condition()
        self._urgent = False
        self._slot: tuple[int, int | None, dict[str, Any]] | None = None  # (generation, last_seq, snapshot)
        self._done: tuple[int, int | None] = (0, None)  # newest (generation, last_seq) in place
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._closing = False
        self.write_time = 0.0  # wall s of the last write (encode, write, rename; fsync if immediate)

    @property
    def done(self) -> tuple[int, int | None]:
        """(generation, last sample number) of the newest checkpoint in place."""
        with self._cond:
            return self._done

    def submit(self, gen: int, last_seq: int | None, snapshot: dict[str, Any], *, wait: bool) -> None:
        """Queue ``snapshot`` (a state nobody mutates any more) as generation ``gen``; ``wait`` until it is in place.

        Raises
        ------
        OSError
            What a previous write raised (a full disk is not ignored).
        """
        with self._cond:
            self._raise()
            self._slot = (gen, last_seq, snapshot)
            self._urgent = self._urgent or wait
            if self._thread is None:
                self._closing = False
                self._thread = threading.Thread(target=self._run, name="papercd-checkpoint", daemon=True)
                self._thread.start()
            self._cond.notify_all()
            while wait and self._done[0] < gen and self._error is None:
                self._cond.wait()
            self._raise()

    def _raise(self) -> None:
        if self._error is not None:
            err, self._error = self._error, None
            raise err

    def _write(self, snapshot: dict[str, Any]) -> None:
        t0 = time.perf_counter()
        atomic_write_text(self.path, dumps_state(snapshot), fsync=self.durability == "immediate")
        self.write_time = time.perf_counter() - t0

    def _run(self) -> None:
        next_ok = 0.0
        while True:
            with self._cond:
                while True:
                    if self._slot is None:
                        if self._closing:
                            return
                        self._cond.wait()
                        continue
                    left = next_ok - time.perf_counter()
                    if left <= 0 or self._urgent or self._closing:
                        break
                    self._cond.wait(left)
                gen, seq, snap = self._slot
                self._slot = None
                self._urgent = False
            try:
                self._write(snap)
            except BaseException as exc:  # noqa: BLE001 - handed to the control thread
                with self._cond:
                    self._error = exc
                    self._cond.notify_all()
                continue
            with self._cond:
                self._done = (gen, seq)
                self._cond.notify_all()
            next_ok = time.perf_counter() + self.min_gap
            if self.durability == "deferred":
                try:
                    fsync_path(self.path)
                except OSError as exc:
                    with self._cond:
                        self._error = exc

    def assume_done(self, gen: int, last_seq: int | None) -> None:
        """Record that checkpoint ``gen`` (after sample ``last_seq``) is in place (the one a restart loaded)."""
        with self._cond:
            self._done = (gen, last_seq)

    def close(self) -> None:
        """Write what is queued, then stop the thread (a later :meth:`submit` starts another)."""
        with self._cond:
            t, self._thread = self._thread, None
            self._closing = True
            self._cond.notify_all()
        if t is not None:
            t.join()
        with self._cond:
            self._raise()


def _plain(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return [None if not math.isfinite(v) else v for v in x.astype(float).tolist()]
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, Enum):
        return x.value
    return str(x)


def _finite_or_none(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


class ControlLoop:
    """One papercd controller run interval by interval on samples from outside (see the module docstring).

    Parameters
    ----------
    controller : object
        A single-loop :class:`~papercd.control.base.Controller` (``kind="loop"``)
        or a CD controller (:class:`~papercd.control.cd.DecentralisedCD`,
        :class:`~papercd.control.cd.SteadyStateCDMPC`).
    kind : {"loop", "cd"}
        Which.
    setpoint : float
        Loop: the setpoint. CD: ignored (the target profile is the controller's).
    separator : MDCDSeparator, optional
        CD: the MD/CD separation applied to each scan.
    gauge : ScanningGauge, optional
        CD: gives each bin's sample time in a scan (for the separation).
    settings : RuntimeTable
        Fault detection and files (``papercd.runtime.config.RuntimeTable``).
    config_digest : str
        Fingerprint of the controller's configuration; a checkpoint of another
        configuration is refused.
    start_scan : int
        CD: scans before this one are measured (the separator runs) but the
        actuators stay at ``u0`` (as ``papercd cd``'s ``control.start_scan``).
    """

    def __init__(self, controller: Any, kind: str, settings: Any, *, setpoint: float = 1.0, separator: Any = None,
                 gauge: Any = None, config_digest: str = "", start_scan: int = 0) -> None:
        self.controller = controller
        self.kind = kind
        self.settings = settings
        self.separator = separator
        self.gauge = gauge
        self.start_scan = int(start_scan)
        self.digest = config_digest
        self.audit = AuditLog(settings.audit_log, fsync=settings.durability != "none")
        self.ts = float(controller.ts)
        n_out = controller.n_zones if kind == "cd" else 1
        self.n_out = n_out
        u0 = np.full(n_out, float(settings.u0))
        if kind == "cd":
            controller.reset(u0)
        else:
            controller.u0 = np.asarray(float(settings.u0))
            controller.reset()
        self.r = float(setpoint)
        self.r_target = float(setpoint)
        self.mode = Mode(settings.start_mode)
        self.prev_mode = self.mode
        self.u = u0.copy()
        self._u_before = u0.copy()  # the command before the last one
        self.u_manual = u0.copy()
        self.faults: dict[str, dict[str, Any]] = {}  # active faults: name -> details
        self.latched = False
        self.last_seq: int | None = None
        self.last_value: np.ndarray | None = None
        self.repeat_count = 0
        self.stuck_count = 0
        self.intervals = 0
        self.pending: dict[str, Any] | None = None  # command computed, checkpointed, maybe not yet written
        self.last_cd: np.ndarray | None = None
        self.last_sample: Sample | None = None
        self.history: Any = None
        self.compute_time = 0.0  # controller (and separation) time of the last interval, s
        self.checkpoint_wait = 0.0  # wall s the last interval spent checkpointing a change seen before it (normally 0)
        self.journal_time = 0.0  # wall s of the last interval's journal write (before the command)
        self.nan_count, self.recovery_count = self._controller_counts()
        self._writer = None if not settings.checkpoint else CheckpointWriter(settings.checkpoint,
                                                                              settings.durability)
        self._journal = None if not settings.checkpoint else RecordFile(self.journal_path)
        self._gen = 0  # checkpoints taken
        self._journal_samples: list[tuple[int, str]] = []  # (seq, encoded) answered since the newest checkpoint
        self._dirty = True  # the state differs from the newest checkpoint
        self._replaying = False
        st = controller.state
        # the checkpoint takes numpy copies of a controller's arrays where it offers them (far faster to
        # encode than the JSON lists of Controller.state())
        self._state_arrays = "arrays" in inspect.signature(st).parameters
        if self.mode is Mode.MANUAL:
            self._controller_manual(self.u)
        self.audit.write("start", mode=self.mode.value, kind=kind, controller=type(controller).__name__)

    # ------------------------------------------------------------ controller adapters
    def _controller_manual(self, u: np.ndarray) -> None:
        self.controller.set_manual(u if self.kind == "cd" else float(u[0]))

    def _controller_step(self, sample: Sample) -> np.ndarray:
        if self.kind == "cd":
            if self.gauge is not None and self.separator is not None:
                cd, _ = self.separator.update(sample.value, self.gauge.sample_offsets(sample.seq))
            else:
                cd = sample.value
            self.last_cd = cd
            if sample.seq < self.start_scan:
                return self.u.copy()  # open loop before the start scan: the separator learns
            return np.asarray(self.controller.step(cd), dtype=float).copy()
        c = self.controller
        if c.uses_speed and math.isfinite(sample.speed):
            c.set_speed(sample.speed)
        return np.atleast_1d(np.asarray(c.step(self.r, float(sample.value[0])), dtype=float)).copy()

    # ------------------------------------------------------------ status
    @property
    def status(self) -> NE107:
        """The NE 107 status: the most severe active fault's (``good`` without one)."""
        best = NE107.GOOD
        for name in self.faults:
            st = FAULT_STATUS[name][0]
            if _PRECEDENCE.index(st) < _PRECEDENCE.index(best):
                best = st
        return best

    def _holding_faults(self) -> list[str]:
        return [f for f in self.faults if FAULT_STATUS[f][1]]

    def raise_fault(self, name: str, **detail: Any) -> None:
        """Mark fault ``name`` active (idempotent); a holding fault puts the loop in hold."""
        if name not in FAULT_STATUS:
            raise ValueError(f"unknown fault {name!r} (allowed: {', '.join(FAULT_STATUS)})")
        if name in self.faults:
            return
        self.faults[name] = detail
        self._dirty = True
        self.audit.write("fault", fault=name, status=FAULT_STATUS[name][0].value, **detail)
        if FAULT_STATUS[name][1] and self.mode is not Mode.HOLD:
            self.prev_mode = self.mode
            self.mode = Mode.HOLD
            self.audit.write("mode", old=self.prev_mode.value, new="hold", reason=name, u=self.u,
                             seq=detail.get("seq", self.last_seq))

    def clear_fault(self, name: str) -> None:
        """Mark fault ``name`` cleared (the loop returns at the next valid sample)."""
        if name in self.faults:
            del self.faults[name]
            self._dirty = True
            self.audit.write("fault_cleared", fault=name)
            if FAULT_STATUS[name][1] and name not in ("latched", "operator") and not self.settings.auto_recover:
                self.latched = True
                self.faults["latched"] = {"after": name}

    # ------------------------------------------------------------ one interval
    def check(self, sample: Sample) -> bool:
        """Update the fault set from a new sample; True when the sample may be used."""
        s = self.settings
        ok = True
        if not sample.good:
            self.raise_fault("bad_quality", seq=sample.seq)
            ok = False
        else:
            self.clear_fault("bad_quality")
        v = sample.value
        bad = ~np.isfinite(v)
        frac = float(bad.mean()) if v.size else 1.0
        if sample.good and (frac > s.max_nan_fraction or (self.kind == "loop" and frac > 0)):
            self.raise_fault("nan", seq=sample.seq, fraction=frac)
            ok = False
        elif sample.good:
            self.clear_fault("nan")
        if sample.good and self.last_value is not None and s.repeat_limit > 0 and np.array_equal(v, self.last_value,
                                                                                               equal_nan=True):
            self.repeat_count += 1
        elif sample.good:
            self.repeat_count = 0
        if s.repeat_limit > 0 and self.repeat_count >= s.repeat_limit:
            self.raise_fault("repeated", seq=sample.seq, count=self.repeat_count)
            ok = False
        elif sample.good:
            self.clear_fault("repeated")
        if sample.readback is not None and self.intervals > 0:
            # the actuator may not have received the newest command yet (a plant does not wait for
            # it): the readback is compared with the last command and the one before it
            dev = float(min(np.max(np.abs(sample.readback - self.u)),
                            np.max(np.abs(sample.readback - self._u_before))))
            self.stuck_count = self.stuck_count + 1 if dev > s.actuator_tolerance else 0
            if self.stuck_count >= s.stuck_intervals:
                self.raise_fault("actuator", seq=sample.seq, deviation=dev)
                ok = False
            elif self.stuck_count == 0:
                self.clear_fault("actuator")
        if math.isfinite(sample.speed):
            lo, hi = s.speed_range
            if not lo <= sample.speed <= hi:
                self.raise_fault("speed", speed=sample.speed)
            else:
                self.clear_fault("speed")
        if sample.good and np.isfinite(v).any():
            self.last_value = v.copy()
        return ok

    def step(self, sample: Sample) -> np.ndarray:
        """One control interval: check the sample, run the controller (or hold), journal, log.

        A change of state since the last checkpoint other than an interval's (a fault seen between
        samples) is checkpointed first; the sample is journaled before the command is returned. The
        caller writes the command and then calls :meth:`save_checkpoint` with ``wait=False``; a caller
        that does not is still exact after a kill: the journal keeps every sample since the newest
        checkpoint.

        Parameters
        ----------
        sample : Sample
            A new sample (its ``seq`` differs from the last one).

        Returns
        -------
        numpy.ndarray
            The command to write (the held output in hold).
        """
        t0 = time.perf_counter()
        self._checkpoint_barrier()
        t_start = time.perf_counter()
        self.checkpoint_wait = t_start - t0
        self._dirty = True
        self.clear_fault("stale")
        self.clear_fault("connection")
        if self.last_seq is not None and sample.seq > self.last_seq + 1:
            self.audit.write("gap", last=self.last_seq, seq=sample.seq)
        usable = self.check(sample)
        self._u_before = self.u.copy()
        self._ramp_setpoint()
        if self.mode is Mode.HOLD and usable and not self._holding_faults():
            self._recover(sample)
        elif self.mode is not Mode.HOLD and usable:
            if self.mode is Mode.MANUAL:
                self._controller_manual(self.u_manual)
            self.u = self._controller_step(sample)
        elif self.kind == "cd" and usable is False and self.separator is not None:
            pass  # a bad scan is not separated: the filter keeps its state
        self._diagnostics(sample.seq)
        self.last_seq = sample.seq
        self.last_sample = sample
        self.intervals += 1
        self.pending = {"seq": sample.seq, "u": self.u.copy()}
        t1 = time.perf_counter()
        self.compute_time = t1 - t_start
        if not self._replaying:
            self._write_journal(sample)
        self.journal_time = time.perf_counter() - t1
        if self.history is not None:
            self.history.append(self, sample)
        return self.u.copy()

    def _controller_counts(self) -> tuple[np.ndarray, np.ndarray]:
        """The controller's ``nan_count`` and ``recovery_count`` per loop or zone (zeros where it keeps none)."""
        c = self.controller
        inner = getattr(c, "controller", None)  # a CD controller's per-zone Controller
        src = c if hasattr(c, "recovery_count") else inner if hasattr(inner, "recovery_count") else None
        if src is None:
            z = np.zeros(self.n_out, dtype=np.int64)
            return z, z.copy()
        return (np.array(src.nan_count, dtype=np.int64, copy=True),
                np.array(src.recovery_count, dtype=np.int64, copy=True))

    def _diagnostics(self, seq: int) -> None:
        """Take the controller's counts after an interval; a new recovery is audited and gives its status."""
        nan, rec = self._controller_counts()
        new_rec = rec - self.recovery_count
        new_nan = nan - self.nan_count
        if new_nan.any():
            self.audit.write("nan_hold", seq=seq, loops=np.flatnonzero(new_nan).tolist(), total=int(nan.sum()))
        if new_rec.any():
            self.faults.pop("recovery", None)  # raised again: each recovery is one audited event
            self.raise_fault("recovery", seq=seq, loops=np.flatnonzero(new_rec).tolist(), total=int(rec.sum()))
        else:
            self.clear_fault("recovery")
        self.nan_count, self.recovery_count = nan, rec

    def _recover(self, sample: Sample) -> None:
        """Leave hold for the previous mode without a bump: track the held output once, then release."""
        target = self.prev_mode if self.prev_mode is not Mode.HOLD else Mode.MANUAL
        held = self.u.copy()
        self._controller_manual(held if target is Mode.AUTO else self.u_manual)
        self.u = self._controller_step(sample)
        if target is Mode.AUTO:
            self.controller.set_auto()
        self.mode = target
        self.audit.write("mode", old="hold", new=target.value, reason="recovered", u=self.u, seq=sample.seq)

    def _ramp_setpoint(self) -> None:
        rate = getattr(self.settings, "setpoint_rate", None)
        if rate is None or self.kind != "loop":
            self.r = self.r_target
            return
        d = rate * self.ts
        self.r = min(max(self.r_target, self.r - d), self.r + d)

    # ------------------------------------------------------------ faults seen between samples
    def idle(self, wall_since_new: float, wall_interval: float) -> None:
        """Called while no new sample has arrived: a stale measurement after ``stale_intervals`` intervals."""
        limit = max(self.settings.stale_intervals * wall_interval, self.settings.stale_min_wall)
        if self.last_seq is not None and wall_since_new > limit and "stale" not in self.faults:
            self.raise_fault("stale", seq=self.last_seq, waited_s=round(wall_since_new, 3))
            self.save_checkpoint(wait=False)

    # ------------------------------------------------------------ operator commands
    def command(self, action: str, value: Any = None, *, user: str = "config") -> dict[str, Any]:
        """An operator command, bumpless, audited and checkpointed.

        Parameters
        ----------
        action : {"mode", "release_hold", "setpoint", "manual_output", "params"}
            ``mode`` with value ``"auto"``, ``"manual"`` or ``"hold"``;
            ``release_hold`` returns from a hold whose faults have cleared
            (latched, or an operator hold); ``setpoint`` (loop: a number, CD:
            a target profile of one value per bin); ``manual_output`` (a number
            or one value per zone: the output in manual); ``params`` (a dict of
            the controller's tuning parameters).
        value : Any
            The command's value.
        user : str
            Who asked (for the audit log).

        Returns
        -------
        dict
            The audit record.

        Raises
        ------
        ValueError
            An unknown action or a bad value (the message names the allowed ones).
        """
        if action == "mode":
            new = Mode(value) if value in ("auto", "manual", "hold") else None
            if new is None:
                raise ValueError(f"mode must be 'auto', 'manual' or 'hold', got {value!r}")
            old = self.mode
            if new is Mode.HOLD:
                self.raise_fault("operator", user=user)
            elif old is Mode.HOLD:
                if self._holding_faults() and set(self._holding_faults()) - {"operator", "latched"}:
                    raise ValueError(f"the loop holds for {', '.join(self._holding_faults())}: it can leave hold "
                                     "when they clear")
                self.faults.pop("operator", None)
                self.faults.pop("latched", None)
                self.prev_mode = new
                # the next valid sample leaves hold bumplessly (see _recover)
            elif new is Mode.MANUAL and old is Mode.AUTO:
                self.u_manual = self.u.copy()  # manual starts at the output: no bump
                self._controller_manual(self.u_manual)
                self.mode = new
            elif new is Mode.AUTO and old is Mode.MANUAL:
                self.controller.set_auto()  # the controller's bumpless transfer
                self.mode = new
            rec = self.audit.write("mode", old=old.value, new=new.value, user=user, u=self.u)
        elif action == "release_hold":
            if self.mode is not Mode.HOLD:
                raise ValueError("release_hold: the loop is not in hold")
            if set(self._holding_faults()) - {"operator", "latched"}:
                raise ValueError(f"release_hold: the loop holds for {', '.join(self._holding_faults())}, which "
                                 "have not cleared")
            self.faults.pop("operator", None)
            self.faults.pop("latched", None)
            rec = self.audit.write("release_hold", user=user, to=self.prev_mode.value)
        elif action == "setpoint":
            if self.kind == "loop":
                v = float(value)
                if not math.isfinite(v):
                    raise ValueError(f"setpoint must be finite, got {value!r}")
                old = self.r_target
                self.r_target = v
                rec = self.audit.write("setpoint", old=old, new=v, user=user)
            else:
                tgt = np.broadcast_to(np.asarray(value, dtype=float), self.controller.target.shape).copy()
                if not np.all(np.isfinite(tgt)):
                    raise ValueError("setpoint (target profile) must be finite")
                old = self.controller.target.copy()
                self.controller.target = tgt
                rec = self.audit.write("setpoint", old=old, new=tgt, user=user)
        elif action == "manual_output":
            u = np.broadcast_to(np.asarray(value, dtype=float), (self.n_out,)).copy()
            if not np.all(np.isfinite(u)):
                raise ValueError("manual_output must be finite")
            old = self.u_manual.copy()
            self.u_manual = u
            if self.mode is Mode.MANUAL:
                self._controller_manual(u)
            rec = self.audit.write("manual_output", old=old, new=u, user=user, mode=self.mode.value)
        elif action == "params":
            if not isinstance(value, dict) or not value:
                raise ValueError("params needs a table of the controller's parameters")
            target = self.controller.controller if hasattr(self.controller, "mapper") else self.controller
            if not hasattr(target, "set_params"):
                raise ValueError(f"{type(self.controller).__name__} has no online parameter change")
            old = {k: copy.deepcopy(getattr(target, k, None)) for k in value}
            target.set_params(**value)  # validated, bumpless (Controller.set_params)
            rec = self.audit.write("params", old=old, new=value, user=user)
        else:
            raise ValueError(f"unknown command {action!r} (allowed: mode, release_hold, setpoint, manual_output, "
                             "params)")
        self._dirty = True
        self.save_checkpoint()  # waits: an acknowledged command is on the disk
        return rec

    # ------------------------------------------------------------ checkpoint
    def state(self) -> dict[str, Any]:
        """Everything needed to continue exactly: a snapshot that shares no mutable object with the loop."""
        sep = None
        if self.separator is not None:
            sep = {k: copy.deepcopy(getattr(self.separator, k, None)) for k in ("_prev_mean", "_filtered", "last_raw",
                                                                                 "last_mean", "_hist_y", "_hist_t")}
        cp = lambda a: None if a is None else np.array(a, copy=True)  # noqa: E731
        ctrl = self.controller.state(arrays=True) if self._state_arrays else self.controller.state()
        return {"version": 1, "digest": self.digest, "kind": self.kind, "generation": self._gen,
                "controller": ctrl, "separator": sep, "mode": self.mode.value, "prev_mode": self.prev_mode.value,
                "u": cp(self.u), "u_manual": cp(self.u_manual), "u_before": cp(self._u_before), "r": self.r,
                "r_target": self.r_target, "faults": copy.deepcopy(self.faults), "latched": self.latched,
                "last_seq": self.last_seq, "last_value": cp(self.last_value), "repeat_count": self.repeat_count,
                "stuck_count": self.stuck_count, "intervals": self.intervals,
                "pending": None if self.pending is None else {"seq": self.pending["seq"], "u": cp(self.pending["u"])},
                "target": None if self.kind == "loop" else cp(self.controller.target)}

    def load_state(self, st: dict[str, Any]) -> None:
        """Restore :meth:`state` (refused when it comes from another configuration)."""
        if st.get("version") != 1 or st.get("digest") != self.digest or st.get("kind") != self.kind:
            raise CheckpointError("the checkpoint belongs to another runtime configuration (controller, model or "
                                  "kind differ); move it away to start afresh")
        self.controller.load_state(st["controller"])
        if self.separator is not None and st["separator"] is not None:
            for k, v in st["separator"].items():
                setattr(self.separator, k, v)
        self.mode, self.prev_mode = Mode(st["mode"]), Mode(st["prev_mode"])
        self.u, self.u_manual = np.asarray(st["u"], dtype=float), np.asarray(st["u_manual"], dtype=float)
        self._u_before = np.asarray(st["u_before"], dtype=float)
        self.r, self.r_target = st["r"], st["r_target"]
        self.faults, self.latched = st["faults"], st["latched"]
        self.last_seq, self.last_value = st["last_seq"], st["last_value"]
        self.repeat_count, self.stuck_count, self.intervals = st["repeat_count"], st["stuck_count"], st["intervals"]
        self.pending = st["pending"]
        if st["target"] is not None:
            self.controller.target = np.asarray(st["target"], dtype=float)
        self._gen = int(st.get("generation", 0))
        self.nan_count, self.recovery_count = self._controller_counts()

    @property
    def journal_path(self) -> Path | None:
        """The journal beside the checkpoint (``CHECKPOINT.journal``): the samples answered since it."""
        p = self.settings.checkpoint
        return None if not p else Path(f"{p}.journal")

    def save_checkpoint(self, *, wait: bool = True) -> None:
        """Checkpoint the state now (temporary file, rename; fsynced as ``durability`` says).

        Parameters
        ----------
        wait : bool
            Return when the file is in place. ``False`` (after a command is written) hands a
            snapshot of the state to the checkpoint thread and returns at once.
        """
        if self._writer is None:
            return
        self._gen += 1
        snap = self.state()
        self._dirty = False
        self._writer.submit(self._gen, self.last_seq, snap, wait=wait)

    def _checkpoint_barrier(self) -> None:
        """Before an interval: a change of state since the last snapshot (a fault seen between samples, a
        command) is checkpointed and in place, so the journal's samples are all that follows a checkpoint."""
        if self._writer is not None and self._dirty and not self._replaying:
            self.save_checkpoint()

    def _write_journal(self, sample: Sample) -> None:
        """The samples answered since the newest checkpoint in place, this one included (before the command)."""
        if self._writer is None:
            return
        gen, seq = self._writer.done
        if seq is not None:
            self._journal_samples = [x for x in self._journal_samples if x[0] > seq]
        # each sample encoded once: the record is their encodings joined (strict JSON, read by loads_state)
        self._journal_samples.append((int(sample.seq), dumps_state({
            "seq": int(sample.seq), "value": np.asarray(sample.value, dtype=float), "good": bool(sample.good),
            "speed": float(sample.speed), "t": float(sample.t),
            "readback": None if sample.readback is None else np.asarray(sample.readback, dtype=float)})))
        head = dumps_state({"version": 2, "digest": self.digest, "base": gen})
        text = f'{head[:-1]},"samples":[{",".join(e for _, e in self._journal_samples)}]}}'
        self._journal.write(text.encode("ascii"), fsync=self.settings.durability == "immediate")

    def close(self) -> None:
        """Finish the queued checkpoint writes (and their fsyncs); close the journal."""
        if self._writer is not None:
            self._writer.close()
            self._journal.close()

    def restore_checkpoint(self) -> bool:
        """Load the configured checkpoint if it exists and replay the journaled intervals after it; True when loaded.

        Interval ``k``'s checkpoint is written after its command, by a thread that may skip a state
        when a newer one is waiting; the journal, rewritten before every command, holds the samples
        answered since the newest checkpoint in place (with no other change of state between them:
        a fault seen between samples or a command is checkpointed, and waited for, before the next
        interval). A restarted runtime loads the checkpoint and runs again the journaled intervals
        after it -- the same arithmetic on the same state and inputs, so the same bits -- without
        writing their audit events again (they were written before the journal). A journal torn by
        a kill during its own write is ignored: the command it precedes was never written, and the
        restarted runtime computes that interval afresh from the checkpoint, again the same bits.

        Raises
        ------
        CheckpointError
            The checkpoint or the journal cannot be read, belongs to another configuration, or the
            journal follows a newer checkpoint than the one found (files mixed up by hand).
        """
        p = self.settings.checkpoint
        if not p:
            return False
        jp = self.journal_path
        if not Path(p).exists():
            jp.unlink(missing_ok=True)  # the journal of a checkpoint moved away: it continues nothing
            return False
        try:
            st = loads_state(Path(p).read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise CheckpointError(f"cannot read checkpoint {p}: {exc}") from None
        self.load_state(st)
        self._dirty = False  # the state is the checkpoint's
        try:
            rec = read_record(jp)  # None: absent, or torn by a kill before its command was written
            journal = None if rec is None else loads_state(rec.decode("ascii"))
        except (OSError, ValueError) as exc:
            raise CheckpointError(f"cannot read the checkpoint journal {jp}: {exc}") from None
        todo: list[dict[str, Any]] = []
        if journal is not None:
            if journal.get("version") != 2 or journal.get("digest") != self.digest:
                raise CheckpointError(f"the checkpoint journal {jp} belongs to another runtime configuration")
            if journal["base"] > self._gen:
                raise CheckpointError(f"the checkpoint journal {jp} follows checkpoint {journal['base']}, newer "
                                      f"than {p} ({self._gen})")
            todo = [x for x in journal["samples"] if self.last_seq is None or x["seq"] > self.last_seq]
        self._writer.assume_done(self._gen, self.last_seq)
        self._replaying = True
        self.audit.muted = True
        try:
            for x in todo:
                self.step(Sample(**x))
        finally:
            self._replaying = False
            self.audit.muted = False
        self.audit.write("restored", checkpoint=str(p), seq=self.last_seq, mode=self.mode.value,
                         replayed=[int(x["seq"]) for x in todo])
        if todo:
            self.save_checkpoint()
        self._dirty = False
        return True

    def snapshot(self) -> dict[str, Any]:
        """Plain values of the loop now (for the runtime's server and an operator view)."""
        s = self.last_sample
        out: dict[str, Any] = {"mode": self.mode.value, "prev_mode": self.prev_mode.value,
                               "status": self.status.value, "faults": sorted(self.faults), "seq": self.last_seq,
                               "u": self.u.tolist(), "u_manual": self.u_manual.tolist(), "intervals": self.intervals,
                               "nan_count": int(self.nan_count.sum()),
                               "recovery_count": int(self.recovery_count.sum())}
        if self.kind == "loop":
            out.update(setpoint=self.r, setpoint_target=self.r_target,
                       y=None if s is None else _finite_or_none(float(s.value[0])))
        return out


def config_digest(obj: Any) -> str:
    """A short fingerprint of a configuration's controller-relevant part."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]
