"""Exact JSON encoding of controller states, and atomic file writes.

A checkpoint must give back every bit: the runtime restarted from it computes
the next command exactly as if it had never stopped. JSON numbers cannot
carry NaN or infinities and a float's text form is easy to round, so arrays
travel as base64 of their raw little-endian bytes with dtype and shape, and
Python floats as the hex form of :meth:`float.hex` (exact, and readable enough
to diff). Tuples, NumPy scalars and the ``bit_generator.state`` dicts of NumPy
random generators are handled; anything else is refused with its type named,
so a state that cannot be restored exactly is never written.

:class:`RecordFile` is the other way to a crash-safe file: one record
rewritten in place, with its length and CRC-32 in front, for the runtime's
journal (written before every command, so it must cost microseconds, not
the rename of :func:`atomic_write_text`, which a busy ext4 file system makes
milliseconds long).
"""

from __future__ import annotations

import base64
import json
import os
import struct
import tempfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["encode_state", "decode_state", "dumps_state", "loads_state", "atomic_write_text", "fsync_path",
           "RecordFile", "read_record"]

_MAGIC = b"PCDREC01"
_HEAD = struct.Struct("<8sQI")  # magic, payload length, CRC-32 of the payload


def encode_state(obj: Any) -> Any:
    """A JSON-ready form of ``obj`` from which :func:`decode_state` rebuilds it bit for bit.

    Parameters
    ----------
    obj : Any
        Nested dicts (string keys), lists, tuples, None, bool, int, float,
        str, NumPy arrays and scalars.

    Returns
    -------
    Any
        Plain JSON values.
    """
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, (int, np.integer)) and not isinstance(obj, bool):
        return {"__int__": str(int(obj))} if isinstance(obj, np.integer) else int(obj)
    if isinstance(obj, (float, np.floating)):
        return {"__float__": float(obj).hex(), "np": isinstance(obj, np.floating)}
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        if obj.dtype == object:
            raise TypeError("cannot encode an object array exactly")
        a = np.ascontiguousarray(obj)
        dt = a.dtype if a.dtype.itemsize == 1 else a.dtype.newbyteorder("<")  # one byte order on disk
        return {"__ndarray__": base64.b64encode(a.astype(dt, copy=False).tobytes()).decode("ascii"),
                "dtype": dt.str, "shape": list(a.shape)}
    if isinstance(obj, tuple):
        return {"__tuple__": [encode_state(v) for v in obj]}
    if isinstance(obj, list):
        return [encode_state(v) for v in obj]
    if isinstance(obj, dict):
        for k in obj:
            if not isinstance(k, str):
                raise TypeError(f"state keys must be strings, got {type(k).__name__} {k!r}")
        if any(k.startswith("__") and k.endswith("__") for k in obj):
            return {"__dict__": {k: encode_state(v) for k, v in obj.items()}}
        return {k: encode_state(v) for k, v in obj.items()}
    raise TypeError(f"cannot encode a {type(obj).__name__} exactly (allowed: dict, list, tuple, None, bool, int, "
                    "float, str, numpy arrays and scalars)")


def decode_state(obj: Any) -> Any:
    """Inverse of :func:`encode_state`.

    Parameters
    ----------
    obj : Any
        What :func:`encode_state` returned (after a JSON round trip).

    Returns
    -------
    Any
        The original object (arrays as fresh, writeable NumPy arrays).
    """
    if isinstance(obj, list):
        return [decode_state(v) for v in obj]
    if not isinstance(obj, dict):
        return obj
    if "__ndarray__" in obj:
        raw = base64.b64decode(obj["__ndarray__"])
        return np.frombuffer(raw, dtype=np.dtype(obj["dtype"])).reshape(obj["shape"]).astype(
            np.dtype(obj["dtype"]).newbyteorder("="), copy=True)
    if "__float__" in obj:
        v = float.fromhex(obj["__float__"])
        return np.float64(v) if obj.get("np") else v
    if "__int__" in obj:
        return np.int64(int(obj["__int__"]))
    if "__tuple__" in obj:
        return tuple(decode_state(v) for v in obj["__tuple__"])
    if "__dict__" in obj:
        return {k: decode_state(v) for k, v in obj["__dict__"].items()}
    return {k: decode_state(v) for k, v in obj.items()}


def dumps_state(obj: Any) -> str:
    """``json.dumps`` of :func:`encode_state` (no NaN literals: strict JSON)."""
    return json.dumps(encode_state(obj), allow_nan=False, separators=(",", ":"))


def loads_state(text: str) -> Any:
    """Inverse of :func:`dumps_state`."""
    return decode_state(json.loads(text))


def atomic_write_text(path: str | Path, text: str, *, fsync: bool = True) -> None:
    """Write ``text`` to ``path`` so that a crash leaves either the old file or the new one, whole.

    The text goes to a temporary file in the same directory, which is flushed
    and fsynced, then renamed over ``path`` (atomic on POSIX); the directory is
    fsynced so the rename itself survives a power loss.

    Parameters
    ----------
    path : str or Path
        Target file (its directory is created if missing).
    text : str
        Content.
    fsync : bool
        Flush to the disk (file and directory). Without it the rename is
        still atomic for a killed process (the page cache survives it), not
        for a power loss.
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    if not fsync:
        return
    dfd = os.open(p.parent, os.O_RDONLY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


def fsync_path(path: str | Path) -> None:
    """Flush a file that is already in place, and its directory entry, to the disk.

    Parameters
    ----------
    path : str or Path
        The file (a missing one is skipped: a newer rename will be synced next time).
    """
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY)
    except FileNotFoundError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    dfd = os.open(p.parent, os.O_RDONLY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


class RecordFile:
    """A file that holds one record, rewritten in place: a crash leaves the new record, the old one or an
    invalid one, never a wrong one (:func:`read_record` checks the length and CRC-32).

    Parameters
    ----------
    path : str or Path
        The file (created, with its directory, if missing).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fd: int | None = None

    def write(self, payload: bytes, *, fsync: bool = False) -> None:
        """Replace the record with ``payload`` (one ``pwrite`` at offset 0; ``fsync``: flushed to the disk).

        A process killed during the write can leave a mix of the old and the new bytes, which
        :func:`read_record` refuses; a caller must treat "no valid record" as "the newest record
        was never written" (the runtime writes its command only after this returns).
        """
        if self._fd is None:
            new = not self.path.exists()
            self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
            if new and fsync:
                fsync_path(self.path)  # the directory entry of a new file
        data = _HEAD.pack(_MAGIC, len(payload), zlib.crc32(payload)) + payload
        view, done = memoryview(data), 0
        while done < len(data):
            done += os.pwrite(self._fd, view[done:], done)
        if fsync:
            os.fdatasync(self._fd)

    def close(self) -> None:
        """Close the file (a later :meth:`write` opens it again)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def read_record(path: str | Path) -> bytes | None:
    """The record of a :class:`RecordFile`, or None when the file is missing, torn or not one.

    Parameters
    ----------
    path : str or Path
        The file.

    Returns
    -------
    bytes or None
    """
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        return None
    if len(data) < _HEAD.size:
        return None
    magic, n, crc = _HEAD.unpack_from(data)
    payload = data[_HEAD.size:_HEAD.size + n]
    if magic != _MAGIC or len(payload) != n or zlib.crc32(payload) != crc:
        return None
    return payload
