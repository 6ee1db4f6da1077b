"""``load_recording``: one entry point for every recording format.

The format is told by content (the session recording's magic, a CSV header)
and by the number of files (two = an imu_tk pair); the extension only helps
the messages. Every recording goes through :mod:`station.recordings.validation`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from station.numeric import median, quantile
from station.recordings.csvfile import read_csv
from station.recordings.errors import (
    ColumnError,
    FileUnreadable,
    MismatchedPair,
    RecordingError,
    UnknownFormat,
)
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
#: Unix epoch seconds of 2001-09-09 .. 2286-11-20: timestamps that read as this
#: range once divided by 10³/10⁶/10⁹ are epoch ms/µs/ns
EPOCH_RANGE_S = (1e9, 1e10)
EPOCH_UNITS = ((1e3, "milliseconds", "ms"), (1e6, "microseconds", "us"), (1e9, "nanoseconds", "ns"))
PLAUSIBLE_RATE_HZ = (1.0, 1e5)


def epoch_seconds(t: np.ndarray, label: str) -> tuple[np.ndarray, list[str], dict | None]:
    """Timestamps t (n,) that are evidently Unix epoch ms/µs/ns (as seconds they would
    lie centuries ahead) → seconds from the first sample, with a warning saying so.

    The unit is the one that puts the first stamp in 2001–2286 and the median step
    at a plausible IMU rate (1 Hz–100 kHz); anything else is returned unchanged (the
    validation then says what is wrong). Returns (t, warnings, report or None)."""
    finite = t[np.isfinite(t)]
    if finite.size < 2 or float(finite[0]) < EPOCH_RANGE_S[1]:
        return t, [], None
    step = float(median(np.diff(finite)))
    for div, word, unit in EPOCH_UNITS:
        start = float(finite[0]) / div
        if EPOCH_RANGE_S[0] <= start < EPOCH_RANGE_S[1] and step > 0:
            rate = div / step
            if PLAUSIBLE_RATE_HZ[0] <= rate <= PLAUSIBLE_RATE_HZ[1]:
                import datetime

                when = datetime.datetime.fromtimestamp(start, datetime.UTC)
                out = (t - finite[0]) / div  # differences first: exact for integer stamps
                return (
                    out,
                    [
                        f"{label}: the timestamps are Unix epoch {word} (the first is "
                        f"{when:%Y-%m-%d %H:%M:%S} UTC, {rate:.6g} Hz): converted to seconds "
                        f"from the first sample (give --time-unit {unit} to say so)"
                    ],
                    {"unit": unit, "epoch_start_s": start},
                )
    return t, [], None


#: the swapped-pair check: still stretches of BLOCK_S, the lowest STILL_SHARE of each
#: file's blocks by variance; an accelerometer's still readings move with gravity
#: between poses, a gyro's stay at its bias
BLOCK_S = 0.5
STILL_SHARE = 0.3
SWAP_RATIO = 4.0  # how much more "gravity-like" the second file must be to call it swapped
MIN_MOTION_SPAN = 20.0  # the signal's range over its still noise: below it, no verdict


def gravity_likeness(x: np.ndarray, rate_hz: float) -> float | None:
    """How much the still readings of x (n, 3) change between still stretches,
    relative to the signal's whole range: ~0.3–0.6 for an accelerometer (gravity
    turns with the device), ≪ 0.1 for a gyroscope (still = its bias). None when the
    recording is too short to tell."""
    w = max(round(BLOCK_S * rate_hz), 5)
    nb = x.shape[0] // w
    if nb < 20:
        return None
    blocks = x[: nb * w].reshape(nb, w, 3)
    var = np.linalg.norm(blocks.var(axis=1), axis=1)
    still = var <= quantile(var, STILL_SHARE)
    means = blocks.mean(axis=1)[still]
    lo, hi = quantile(x, [0.005, 0.995], axis=0)
    span = float(np.linalg.norm(hi - lo))
    noise = math.sqrt(float(median(var[still])))
    # no verdict on a recording without clear motion (a still device, a drifting
    # bias): the spread of its still readings says nothing about which sensor it is
    if not (span > MIN_MOTION_SPAN * noise and means.shape[0] >= 5):
        return None
    return float(np.linalg.norm(means.std(axis=0)) / span)


def check_pair_order(
    accel: np.ndarray,
    gyro: np.ndarray,
    rate_hz: float,
    acc_name: str,
    gyro_name: str,
    paths: tuple[str, str] | None = None,
) -> None:
    """MismatchedPair when the pair was given gyroscope first (see gravity_likeness);
    ``paths`` (as given) make the hint's command line."""
    a, g = gravity_likeness(accel, rate_hz), gravity_likeness(gyro, rate_hz)
    if a is None or g is None:
        return
    if g > SWAP_RATIO * max(a, 1e-12):
        raise MismatchedPair(
            f"the imu_tk pair looks swapped: {gyro_name} (given second, as the gyroscope) "
            f"reads like an accelerometer and {acc_name} (given first) like a gyroscope "
            f"(their still readings change between poses by {g:.2f} and {a:.2f} of their range)",
            hint="give the accelerometer file first: station calibrate "
            + " ".join(reversed(paths or (acc_name, gyro_name))),
        )


def load_recording(
    source: PathLike | Sequence[PathLike],
    *,
    policy: ValidationPolicy | None = None,
    time_unit: str = "s",
    progress: Callable[[str, float], None] | None = None,
    rate_hz: float | None = None,
) -> Recording:
    """Read and validate a recording.

    Args:
        source: a CSV file, a session recording (.imurec), or a pair
            ``(accel_path, gyro_path)`` of imu_tk files.
        policy: validation thresholds (see :class:`ValidationPolicy`).
        time_unit: unit of the file's timestamps (``s``, ``ms``, ``us``, ``ns``);
            the recording returned is in seconds.
        progress: optional ``callable("read", fraction)`` for long text files.
        rate_hz: sample rate, Hz, of a CSV without a time column (required for
            one; the samples are then evenly spaced from t = 0).

    Timestamps that are evidently Unix epoch ms/µs/ns (in any ``time_unit``) are
    converted to seconds from the first sample, with a warning; an imu_tk pair
    given gyroscope first is refused (MismatchedPair naming both files).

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
        table = read_csv(path, _read_bytes(path), progress, rate_hz=rate_hz)
        t_s, epoch_notes, epoch = epoch_seconds(table.t * scale, name)
        table.warnings.extend(epoch_notes)
        prep = preprocess(
            t_s,
            table.accel,
            table.gyro,
            table.temp,
            policy=policy,
            first_line=table.first_line,
        )
        warnings, metadata = table.warnings + prep.warnings, {}
        if prep.t.shape[0] > 1:
            _check_csv_columns(prep.accel, prep.gyro, prep.t, name)
        if epoch:
            prep.report["epoch_time"] = epoch
        if table.preamble:
            prep.report["preamble"] = dict(table.preamble)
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


def _check_csv_columns(accel: np.ndarray, gyro: np.ndarray, t: np.ndarray, name: str) -> None:
    """ColumnError when a CSV's accelerometer and gyroscope columns are named the
    wrong way round (see gravity_likeness)."""
    rate = (t.shape[0] - 1) / (t[-1] - t[0])
    a, g = gravity_likeness(accel, rate), gravity_likeness(gyro, rate)
    if a is not None and g is not None and g > SWAP_RATIO * max(a, 1e-12):
        raise ColumnError(
            f"{name}: the columns gx,gy,gz read like an accelerometer and ax,ay,az like a "
            f"gyroscope (their still readings change between poses by {g:.2f} and {a:.2f} "
            "of their range): the header names them the wrong way round",
            hint="swap the names ax,ay,az and gx,gy,gz in the header",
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
    t, epoch_notes, epoch = epoch_seconds(t * scale, f"{acc_name} + {gyro_name}")
    prep = preprocess(t, accel, gyro, None, policy=policy, first_line=1)
    if prep.t.shape[0] > 1:
        check_pair_order(
            prep.accel, prep.gyro, (prep.t.shape[0] - 1) / (prep.t[-1] - prep.t[0]),
            acc_name, gyro_name, (str(acc_path), str(gyro_path)),
        )  # fmt: skip
    if epoch:
        prep.report["epoch_time"] = epoch
    pair_warnings = pair_warnings + epoch_notes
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
