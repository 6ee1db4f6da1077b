"""CSV recordings (DESIGN section 4): a header row, then one sample per line.

Required columns ``t,ax,ay,az,gx,gy,gz`` in any order, optional ``temp``;
other numeric columns are read and ignored. Lines starting with ``#`` before
the header are comments. ``t`` in seconds on the device clock.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from station.recordings.errors import ColumnError, TooShort, UnknownFormat
from station.recordings.textparse import parse_table

REQUIRED = ("t", "ax", "ay", "az", "gx", "gy", "gz")
OPTIONAL = ("temp",)
# spellings other loggers use, mapped to ours
ALIASES = {
    "time": "t",
    "timestamp": "t",
    "t_s": "t",
    "time_s": "t",
    "temperature": "temp",
    "temp_c": "temp",
}
HEADER = ",".join(REQUIRED)


@dataclass
class CsvTable:
    """Columns of a CSV recording: each (n,) float64; ``first_line`` = file line of row 0."""

    t: np.ndarray
    accel: np.ndarray  # (n, 3)
    gyro: np.ndarray  # (n, 3)
    temp: np.ndarray | None
    first_line: int
    columns: list[str]
    comments: list[str]
    warnings: list[str]


def _split_header(data: bytes, label: str) -> tuple[list[str], list[str], int, int]:
    """Comments, header names, the body's byte offset and its first line number."""
    comments: list[str] = []
    pos = 3 if data.startswith(b"\xef\xbb\xbf") else 0  # a UTF-8 byte-order mark
    line_no = 0
    while True:
        end = data.find(b"\n", pos)
        end = len(data) if end < 0 else end
        line = data[pos:end].strip()
        line_no += 1
        pos = end + 1
        if line.startswith(b"#"):
            comments.append(line[1:].strip().decode("utf-8", "replace"))
            continue
        if line or pos >= len(data):
            break
    try:
        header = line.decode("utf-8")
    except UnicodeDecodeError:
        raise UnknownFormat(
            f"{label} is not a text file", hint="give a CSV, an imu_tk pair or a .imurec file"
        ) from None
    if not header:
        raise TooShort(f"{label} is empty", hint="record again: the file holds no samples")
    if "," not in header:
        sep = next((s for s in (";", "\t") if s in header), None)
        if sep:
            raise ColumnError(
                f"{label} separates columns with {sep!r}; the station reads comma-separated values",
                hint="save the file as CSV with commas",
            )
    names = [ALIASES.get(n := c.strip().strip("\"'").strip().lower(), n) for c in header.split(",")]
    return comments, names, pos, line_no + 1


def _check_columns(names: list[str], label: str) -> None:
    if any(not n for n in names):
        raise ColumnError(f"{label}: the header has an empty column name ({','.join(names)})")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ColumnError(
            f"{label}: column(s) {', '.join(dup)} appear more than once in the header"
        )
    missing = [c for c in REQUIRED if c not in names]
    if missing:
        numeric = all(_is_number(n) for name in names for n in name.split())
        raise ColumnError(
            f"{label} has no header row (the first line is numbers)"
            if numeric
            else f"{label} lacks column(s) {', '.join(missing)}; its header is {','.join(names)}",
            hint=f"the first line must name the columns: {HEADER}[,temp] in any order",
        )


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def read_csv(
    path: str | os.PathLike[str],
    data: bytes | None = None,
    progress: Callable[[str, float], None] | None = None,
) -> CsvTable:
    """Read a CSV recording in bulk (no per-line Python work on valid files).

    Raises ColumnError (missing/duplicated columns, a line with the wrong field
    count), NonNumericCell (with line and column), TooShort (no data rows).
    """
    label = Path(path).name
    if data is None:
        data = Path(path).read_bytes()
    comments, names, body_at, first_line = _split_header(data, label)
    _check_columns(names, label)
    notes: list[str] = []
    table = parse_table(
        data, names, ",", first_line, label, start=body_at, notes=notes, progress=progress
    )
    if table.shape[0] == 0:
        raise TooShort(f"{label} has a header but no data rows", hint="record again")
    col = {n: i for i, n in enumerate(names)}
    return CsvTable(
        t=table[:, col["t"]].copy(),
        accel=table[:, [col["ax"], col["ay"], col["az"]]],
        gyro=table[:, [col["gx"], col["gy"], col["gz"]]],
        temp=table[:, col["temp"]].copy() if "temp" in col else None,
        first_line=first_line,
        columns=names,
        comments=comments,
        warnings=notes,
    )


def format_rows(columns: list[np.ndarray], float_format: str = "%r") -> str:
    """Text lines for equally long (n,) columns, comma-separated, newline-terminated.

    One C-level ``%`` formatting call per block of rows (no per-row Python loop).
    ``%r`` is the shortest text that reads back to the identical float64.
    """
    if not columns or columns[0].shape[0] == 0:
        return ""
    table = np.column_stack(columns).astype(np.float64, copy=False)
    row_fmt = ",".join([float_format] * table.shape[1]) + "\n"
    block = 65536
    parts = []
    for i in range(0, table.shape[0], block):
        part = table[i : i + block]
        parts.append((row_fmt * part.shape[0]) % tuple(part.ravel().tolist()))
    return "".join(parts)


class CsvWriter:
    """Append samples to a CSV recording (used by ``station record`` and the simulator).

    ``with CsvWriter(path, temp=True) as w: w.append(t, accel, gyro, temp)``.
    ``t`` (n,) s, ``accel``/``gyro`` (n, 3), ``temp`` (n,) °C. The header is
    written on creation; ``temp=None`` decides on the first append.
    ``float_format`` (a %-format) trades exactness (``%r``) for size (``%.6g``).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        temp: bool | None = None,
        comments: list[str] | None = None,
        float_format: str = "%r",
    ) -> None:
        self.path = Path(path)
        self._fh = open(self.path, "w", encoding="utf-8", newline="\n")  # noqa: SIM115
        self._temp = temp
        self._format = float_format
        self._header_written = False
        self.samples = 0
        for line in comments or []:
            self._fh.write(f"# {line}\n")
        if temp is not None:
            self._write_header()

    def _write_header(self) -> None:
        self._fh.write(HEADER + (",temp" if self._temp else "") + "\n")
        self._header_written = True

    def append(
        self,
        t: np.ndarray,
        accel: np.ndarray,
        gyro: np.ndarray,
        temp: np.ndarray | None = None,
    ) -> None:
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        accel = np.asarray(accel, dtype=np.float64).reshape(-1, 3)
        gyro = np.asarray(gyro, dtype=np.float64).reshape(-1, 3)
        if accel.shape[0] != t.shape[0] or gyro.shape[0] != t.shape[0]:
            raise ValueError(
                f"t, accel, gyro lengths differ: {t.shape}, {accel.shape}, {gyro.shape}"
            )
        if self._temp is None:
            self._temp = temp is not None
        if not self._header_written:
            self._write_header()
        cols = [t, *accel.T, *gyro.T]
        if self._temp:
            cols.append(
                np.full(t.shape[0], np.nan) if temp is None else np.asarray(temp, float).reshape(-1)
            )
        self._fh.write(format_rows(cols, self._format))
        self.samples += t.shape[0]

    def flush(self) -> None:
        self._fh.flush()

    def close(self) -> None:
        if not self._fh.closed:
            if not self._header_written:
                self._temp = bool(self._temp)
                self._write_header()
            self._fh.close()

    def __enter__(self) -> CsvWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_csv(
    path: str | os.PathLike[str],
    t: np.ndarray,
    accel: np.ndarray,
    gyro: np.ndarray,
    temp: np.ndarray | None = None,
    *,
    float_format: str = "%r",
) -> None:
    """Write a whole CSV recording (shapes as :class:`CsvWriter`)."""
    with CsvWriter(path, temp=temp is not None, float_format=float_format) as w:
        w.append(t, accel, gyro, temp)
