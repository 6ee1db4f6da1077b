"""``load_recording``: one entry point for every recording format.

The format is told by content (the session recording's magic, a CSV header)
and by the number of files (two = an imu_tk pair); the extension only helps
the messages. Every recording goes through :mod:`station.recordings.validation`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from station.recordings.csvfile import read_csv
from station.recordings.errors import ColumnError, FileUnreadable, RecordingError, UnknownFormat
from station.recordings.imurec import COLUMNS, EXTENSION, MAGIC, read_imurec
from station.recordings.imutk import match_pair, read_imutk_file
from station.recordings.model import Recording
from station.recordings.validation import ValidationPolicy, preprocess

PathLike = str | os.PathLike[str]
HEAD_BYTES = 65536  # enough to tell the format


def _read_bytes(path: PathLike, limit: int = -1) -> bytes:
    """The file's bytes (the first ``limit`` only, if given); FileUnreadable if it cannot be read."""
    p = Path(path)
    if not p.exists():
        raise FileUnreadable(f"{p}: no such file", hint="check the path")
    if p.is_dir():
        raise FileUnreadable(f"{p} is a folder, not a recording")
    try:
        with open(p, "rb") as fh:
            return fh.read(limit)
    except OSError as exc:
        raise FileUnreadable(f"cannot read {p}: {exc.strerror or exc}") from None


def _first_line(data: bytes) -> bytes:
    for line in data[:HEAD_BYTES].split(b"\n"):
        line = line.strip()
        if line and not line.startswith(b"#"):
            return line
    return b""


def _is_numeric_line(line: bytes) -> bool:
    try:
        return np.fromstring(line, sep=" ").shape[0] == len(line.split())
    except ValueError:
        return False


def detect_format(path: PathLike, data: bytes) -> str:
    """``imurec``, ``csv`` or ``imutk-half`` (one file of a pair) from the content."""
    if data.startswith(MAGIC):
        return "imurec"
    if Path(path).suffix == EXTENSION and (b"\x00" in data[:4096] or MAGIC.startswith(data[:8])):
        return "imurec"  # damaged or truncated: read_imurec says what is wrong
    if b"\x00" in data[:4096]:
        raise UnknownFormat(
            f"{Path(path).name} is a binary file of unknown format",
            hint="give a CSV, an imu_tk pair or a station session recording (.imurec)",
        )
    line = _first_line(data)
    if b"," not in line and _is_numeric_line(line) and len(line.split()) == 4:
        return "imutk-half"
    return "csv"


TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}


def load_recording(
    source: PathLike | Sequence[PathLike],
    *,
    policy: ValidationPolicy | None = None,
    time_unit: str = "s",
    progress: Callable[[str, float], None] | None = None,
) -> Recording:
    """Read and validate a recording.

    Args:
        source: a CSV file, a session recording (.imurec), or a pair
            ``(accel_path, gyro_path)`` of imu_tk files.
        policy: validation thresholds (see :class:`ValidationPolicy`).
        time_unit: unit of the file's timestamps (``s``, ``ms``, ``us``, ``ns``);
            the recording returned is in seconds.
        progress: optional ``callable("read", fraction)`` for long text files.

    Returns:
        :class:`Recording` (t (n,) s, accel/gyro (n, 3) raw, temp (n,) or None).

    Raises:
        RecordingError subclasses with a one-line reason.
    """
    if time_unit not in TIME_UNITS:
        raise RecordingError(f"unknown time unit {time_unit!r}; use one of {', '.join(TIME_UNITS)}")
    scale = TIME_UNITS[time_unit]
    paths = [source] if isinstance(source, (str, os.PathLike)) else list(source)
    if len(paths) == 2:
        return _load_pair(paths[0], paths[1], policy, scale, progress)
    if len(paths) != 1:
        raise FileUnreadable(f"give one recording file or an imu_tk pair, not {len(paths)} files")
    path = paths[0]
    fmt = detect_format(path, _read_bytes(path, HEAD_BYTES))
    name = Path(path).name
    if fmt == "imurec":
        rec = read_imurec(path)
        rows = rec.rows
        temp = rows[:, 7] if np.isfinite(rows[:, 7]).any() else None
        prep = preprocess(
            rows[:, 0] * scale, rows[:, 1:4], rows[:, 4:7], temp, policy=policy, first_line=1
        )
        warnings = rec.warnings + prep.warnings
        metadata = rec.metadata
        prep.report["row_numbers"] = "rows of the session recording, from 1"
        assert len(COLUMNS) == rows.shape[1]
    elif fmt == "imutk-half":
        raise ColumnError(
            f"{name} looks like one file of an imu_tk pair (t x y z)",
            hint="give the accelerometer and the gyroscope files together",
        )
    else:
        table = read_csv(path, _read_bytes(path), progress)
        prep = preprocess(
            table.t * scale,
            table.accel,
            table.gyro,
            table.temp,
            policy=policy,
            first_line=table.first_line,
        )
        warnings, metadata = table.warnings + prep.warnings, {}
    return Recording(
        prep.t,
        prep.accel,
        prep.gyro,
        prep.temp,
        warnings,
        source=str(path),
        format=fmt,
        metadata=metadata,
        report=prep.report,
    )


def _half(progress: Callable[[str, float], None], k: int) -> Callable[[str, float], None]:
    """Progress of file k of a pair as a share of the whole read."""
    return lambda stage, fraction: progress(stage, (k + fraction) / 2)


def _load_pair(
    acc_path: PathLike,
    gyro_path: PathLike,
    policy: ValidationPolicy | None,
    scale: float,
    progress: Callable[[str, float], None] | None,
) -> Recording:
    tables = []
    notes: list[str] = []
    for path in (acc_path, gyro_path):
        data = _read_bytes(path)
        fmt = detect_format(path, data)
        if fmt != "imutk-half":
            line = _first_line(data)
            if fmt == "csv" and b"," in line:
                raise ColumnError(
                    f"{Path(path).name} is a CSV file, but two files are read as an imu_tk pair "
                    f"(whitespace-separated t x y z)",
                    hint="give a CSV recording alone",
                )
            if fmt == "imurec":
                raise ColumnError(
                    f"{Path(path).name} is a session recording; give it alone",
                )
        half = None if progress is None else _half(progress, len(tables))
        tables.append(read_imutk_file(path, data, notes, half))
    acc_name, gyro_name = Path(acc_path).name, Path(gyro_path).name
    t, accel, gyro, pair_warnings = match_pair(tables[0], tables[1], acc_name, gyro_name)
    prep = preprocess(t * scale, accel, gyro, None, policy=policy, first_line=1)
    return Recording(
        prep.t,
        prep.accel,
        prep.gyro,
        None,
        notes + pair_warnings + prep.warnings,
        source=f"{acc_path} + {gyro_path}",
        format="imutk",
        metadata={},
        report=prep.report,
    )
