"""The session recording format (``.imurec``): fast and safe to append to while streaming.

Layout (all little-endian)::

    offset 0   8 bytes  magic  b"\\x89IMUREC\\n"  (the high byte and newline catch
                                                 text-mode and truncation damage)
    offset 8   uint32   format version (1)
    offset 12  uint32   L, length of the JSON header that follows (space-padded
                        so that rows start on an 8-byte boundary)
    offset 16  L bytes  UTF-8 JSON: {"columns": [...], "dtype": "<f8",
                        "created": ISO8601, "metadata": {...}}
    16 + L     rows     fixed-size rows of float64: t, ax, ay, az, gx, gy, gz, temp
                        (temp NaN when the device sends none)

Rows are only ever appended, whole, so a crash loses at most the rows still in
the writer's buffer (``flush()`` or the automatic flush every
``flush_interval_s`` bounds that) and can tear at most the last row: a partial
row at the end is ignored on read (and cut off when the file is reopened for
appending), and so are trailing all-zero rows a file system may leave after a
power loss.
"""

from __future__ import annotations

import json
import os
import struct
import threading
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from station.recordings.errors import CorruptRecording, RecordingError

MAGIC = b"\x89IMUREC\n"
VERSION = 1
COLUMNS = ("t", "ax", "ay", "az", "gx", "gy", "gz", "temp")
ROW_BYTES = 8 * len(COLUMNS)
EXTENSION = ".imurec"
_PREFIX = struct.Struct("<8sII")
_MAX_HEADER = 1 << 24


@dataclass
class ImurecData:
    """What :func:`read_imurec` returns: rows (n, 8) float64 and the header."""

    rows: np.ndarray
    metadata: dict[str, Any]
    header: dict[str, Any]
    warnings: list[str]


def _read_header(fh: Any, label: str) -> tuple[dict[str, Any], int]:
    """Parse the header; returns (header JSON, data offset)."""
    prefix = fh.read(_PREFIX.size)
    if not (prefix.startswith(MAGIC) or MAGIC.startswith(prefix)):
        raise CorruptRecording(f"{label} is not a station session recording (bad magic)")
    if len(prefix) < _PREFIX.size:
        raise CorruptRecording(
            f"{label} is truncated inside its header", hint="the session wrote no samples"
        )
    magic, version, length = _PREFIX.unpack(prefix)
    if magic != MAGIC:
        raise CorruptRecording(f"{label} is not a station session recording (bad magic)")
    if version != VERSION:
        raise CorruptRecording(
            f"{label} is a session recording of format version {version}; this station reads {VERSION}",
            hint="read it with the station version that wrote it",
        )
    if length > _MAX_HEADER:
        raise CorruptRecording(f"{label} has a damaged header (length {length})")
    raw = fh.read(length)
    if len(raw) < length:
        raise CorruptRecording(
            f"{label} is truncated inside its header", hint="the session wrote no samples"
        )
    try:
        header = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CorruptRecording(f"{label} has a damaged header ({exc.__class__.__name__})") from None
    if tuple(header.get("columns", ())) != COLUMNS or header.get("dtype") != "<f8":
        raise CorruptRecording(f"{label} has unknown columns {header.get('columns')!r}")
    return header, _PREFIX.size + length


def read_imurec(path: str | os.PathLike[str]) -> ImurecData:
    """Read a session recording. Torn tails are ignored with a warning.

    Returns rows (n, 8) float64 in :data:`COLUMNS` order.
    """
    label = Path(path).name
    with open(path, "rb") as fh:
        header, offset = _read_header(fh, label)
        fh.seek(0, os.SEEK_END)
        size = fh.tell()
        fh.seek(offset)
        n = (size - offset) // ROW_BYTES
        rows = np.fromfile(fh, dtype="<f8", count=n * len(COLUMNS)).reshape(-1, len(COLUMNS))
    warnings: list[str] = []
    torn = (size - offset) - n * ROW_BYTES
    if torn:
        warnings.append(f"ignored a torn last row ({torn} bytes) at the end of {label}")
    zero = ~rows.any(axis=1)
    if zero.size and zero[-1]:
        nz = np.flatnonzero(~zero)
        keep = int(nz[-1]) + 1 if nz.size else 0
        warnings.append(f"ignored {rows.shape[0] - keep} zero-filled row(s) at the end of {label}")
        rows = rows[:keep]
    return ImurecData(
        rows.astype(np.float64, copy=False), header.get("metadata", {}), header, warnings
    )


class RecordingWriter:
    """Append samples to a session recording while streaming.

    ``RecordingWriter(path, metadata)`` creates the file, or reopens an existing
    recording and appends to it (its header and metadata are kept; a torn last
    row is cut off first). Thread-safe: ``append`` may run on a reader thread
    while another thread calls ``flush``.

    Args:
        path: file to write (``.imurec`` by convention).
        metadata: JSON-serialisable dict stored in the header (device, session, rate...).
        flush_interval_s: ``append`` hands buffered rows to the OS at least this
            often (wall clock), so a crash of the process loses at most that much.
        fsync: ``flush()`` also forces the data to disk (survives a power loss).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        metadata: dict[str, Any] | None = None,
        *,
        flush_interval_s: float = 0.5,
        fsync: bool = True,
    ) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        self._flush_interval = flush_interval_s
        self._fsync = fsync
        self.samples = 0
        if self.path.exists() and self.path.stat().st_size > 0:
            self._reopen()
        else:
            self._create(metadata or {})
        self._fh = open(self.path, "ab", buffering=1 << 20)  # noqa: SIM115
        self._last_flush = time.monotonic()

    def _create(self, metadata: dict[str, Any]) -> None:
        header = {
            "columns": list(COLUMNS),
            "dtype": "<f8",
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            "metadata": metadata,
        }
        try:
            raw = json.dumps(header, separators=(",", ":"), allow_nan=False).encode("utf-8")
        except (TypeError, ValueError) as exc:
            raise RecordingError(f"recording metadata is not JSON-serialisable: {exc}") from None
        raw += b" " * (-(len(raw) + _PREFIX.size) % 8)
        with open(self.path, "wb") as fh:
            fh.write(_PREFIX.pack(MAGIC, VERSION, len(raw)) + raw)
            fh.flush()
            os.fsync(fh.fileno())
        self.metadata = metadata
        self._offset = _PREFIX.size + len(raw)

    def _reopen(self) -> None:
        with open(self.path, "r+b") as fh:
            header, offset = _read_header(fh, self.path.name)
            size = fh.seek(0, os.SEEK_END)
            whole = offset + (size - offset) // ROW_BYTES * ROW_BYTES
            if whole != size:
                fh.truncate(whole)  # cut a torn row so new rows stay aligned
        self.metadata = header.get("metadata", {})
        self._offset = offset
        self.samples = (whole - offset) // ROW_BYTES

    def append(
        self,
        t: np.ndarray,
        accel: np.ndarray,
        gyro: np.ndarray,
        temp: np.ndarray | None = None,
    ) -> None:
        """Append n samples: t (n,) s, accel and gyro (n, 3), temp (n,) °C or None."""
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        n = t.shape[0]
        accel = np.asarray(accel, dtype=np.float64)
        gyro = np.asarray(gyro, dtype=np.float64)
        if accel.shape != (n, 3) or gyro.shape != (n, 3):
            raise RecordingError(
                f"append needs t (n,), accel (n, 3), gyro (n, 3); got {t.shape}, "
                f"{accel.shape}, {gyro.shape}"
            )
        rows = np.empty((n, len(COLUMNS)), dtype="<f8")
        rows[:, 0] = t
        rows[:, 1:4] = accel
        rows[:, 4:7] = gyro
        rows[:, 7] = np.nan if temp is None else np.asarray(temp, dtype=np.float64).reshape(n)
        with self._lock:
            if self._fh.closed:
                raise RecordingError(f"{self.path.name} is closed")
            self._fh.write(rows.tobytes())
            self.samples += n
            now = time.monotonic()
            if now - self._last_flush >= self._flush_interval:
                self._fh.flush()
                self._last_flush = now

    def append_batch(self, batch: Any) -> None:
        """Append a :class:`drivers.base.SampleBatch` (or anything with t, accel, gyro, temp)."""
        self.append(batch.t, batch.accel, batch.gyro, getattr(batch, "temp", None))

    def flush(self) -> None:
        """Hand buffered rows to the OS, and to the disk when ``fsync``."""
        with self._lock:
            if self._fh.closed:
                return
            self._fh.flush()
            if self._fsync:
                os.fsync(self._fh.fileno())
            self._last_flush = time.monotonic()

    def close(self) -> None:
        self.flush()
        with self._lock:
            self._fh.close()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
