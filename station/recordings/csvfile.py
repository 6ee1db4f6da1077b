"""CSV recordings (DESIGN section 4): a header row, then one sample per line.

Required columns ``t,ax,ay,az,gx,gy,gz`` in any order, optional ``temp``;
other numeric columns are read and ignored. Lines starting with ``#`` before
the header are comments. ``t`` in seconds on the device clock.

What users' loggers write is accepted too (additive): columns separated by
tabs, semicolons or runs of spaces (told by the header line); a preamble of
``key,value`` lines before the header (e.g. ``Fs,100``: kept in
``CsvTable.preamble`` and named in a warning); no ``t`` column at all, when the
caller gives the sample rate (``rate_hz``; ``station calibrate --rate``).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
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
    **{f"{p}{a}": f"a{a}" for p in ("acc_", "accel_", "acc", "accel") for a in "xyz"},
    **{f"{p}{a}": f"g{a}" for p in ("gyro_", "gyr_", "gyro", "gyr") for a in "xyz"},
}
#: time columns whose name states their unit (converted to seconds, said in a warning)
TIME_UNIT_NAMES = {
    f"{stem}_{unit}": factor
    for stem in ("t", "time", "timestamp")
    for unit, factor in (("ms", 1e-3), ("us", 1e-6), ("ns", 1e-9))
}
HEADER = ",".join(REQUIRED)
SENSOR_COLUMNS = REQUIRED[1:]  # what a header must name, with or without t
PREAMBLE_MAX_LINES = 50  # lines searched for the header after a logger's preamble
#: preamble keys that state the sample rate, Hz (for the hint when t is missing)
RATE_KEYS = ("fs", "rate", "rate_hz", "sample_rate", "sampling_rate", "frequency", "odr")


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
    #: (key, value) text of the lines before the header that were not comments
    preamble: list[tuple[str, str]] = field(default_factory=list)
    separator: str = ","  # "," | "\t" | ";" | " " (any run of whitespace)
    has_time: bool = True


def _separator(line: str) -> str:
    """The header's column separator: comma, tab, semicolon, else whitespace (" ")."""
    for sep in (",", "\t", ";"):
        if sep in line:
            return sep
    return " "


def _names(line: str, sep: str) -> list[str]:
    cells = line.split() if sep == " " else line.split(sep)
    return [ALIASES.get(n := c.strip().strip("\"'").strip().lower(), n) for c in cells]


def _split_header(
    data: bytes, label: str
) -> tuple[list[str], list[str], int, int, str, list[tuple[str, str]]]:
    """Comments, header names, the body's byte offset, its first line number, the
    separator and the preamble (non-comment lines before the header)."""
    comments: list[str] = []
    pos = 3 if data.startswith(b"\xef\xbb\xbf") else 0  # a UTF-8 byte-order mark
    line_no = 0
    lines: list[tuple[bytes, int, int]] = []  # (line, its line number, offset after it)
    while len(lines) < PREAMBLE_MAX_LINES and pos < len(data):
        end = data.find(b"\n", pos)
        end = len(data) if end < 0 else end
        line = data[pos:end].strip()
        line_no += 1
        pos = end + 1
        if line.startswith(b"#") and not lines:
            comments.append(line[1:].strip().decode("utf-8", "replace"))
            continue
        if line:
            lines.append((line, line_no, pos))
            if len(lines) == 1 and _looks_numeric(line):
                break  # data from the first line: no header (reported by _check_columns)
    if not lines:
        raise TooShort(f"{label} is empty", hint="record again: the file holds no samples")
    try:
        texts = [ln.decode("utf-8") for ln, _, _ in lines]
    except UnicodeDecodeError:
        raise UnknownFormat(
            f"{label} is not a text file", hint="give a CSV, an imu_tk pair or a .imurec file"
        ) from None
    # the header is the first line naming the sensor columns; lines before it (a
    # logger's "Fs,100" ...) are a preamble
    at = 0
    for k, text in enumerate(texts):
        if set(SENSOR_COLUMNS) <= set(_names(text, _separator(text))):
            at = k
            break
    preamble = []
    for text in texts[:at]:
        cells = [c.strip() for c in text.replace("\t", ",").replace(";", ",").split(",", 1)]
        preamble.append((cells[0], cells[1] if len(cells) > 1 else ""))
    header = texts[at]
    sep = _separator(header)
    _, first, body_at = lines[at]
    return comments, _names(header, sep), body_at, first + 1, sep, preamble


def _looks_numeric(line: bytes) -> bool:
    cells = line.replace(b",", b" ").replace(b";", b" ").split()
    return bool(cells) and all(_is_number(c.decode("utf-8", "replace")) for c in cells)


def preamble_rate(preamble: list[tuple[str, str]]) -> float | None:
    """The sample rate (Hz) a preamble states (``Fs,100``), or None."""
    for key, value in preamble:
        if key.strip().lower() in RATE_KEYS and _is_number(value):
            return float(value)
    return None


def _check_columns(names: list[str], label: str, need_time: bool = True) -> None:
    if any(not n for n in names):
        raise ColumnError(f"{label}: the header has an empty column name ({','.join(names)})")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ColumnError(
            f"{label}: column(s) {', '.join(dup)} appear more than once in the header"
        )
    missing = [c for c in (REQUIRED if need_time else SENSOR_COLUMNS) if c not in names]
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
    rate_hz: float | None = None,
) -> CsvTable:
    """Read a CSV recording in bulk (no per-line Python work on valid files).

    Separators: comma, tab, semicolon or whitespace, as the header uses. A file
    without a ``t`` column needs ``rate_hz`` (Hz): its samples are then taken as
    evenly spaced from t = 0 (a warning says so); without it, a ColumnError names
    ``--rate`` (and the rate a preamble states, if any). With a ``t`` column,
    ``rate_hz`` is not used (a warning says so).

    Raises ColumnError (missing/duplicated columns, a line with the wrong field
    count), NonNumericCell (with line and column), TooShort (no data rows).
    """
    label = Path(path).name
    if data is None:
        data = Path(path).read_bytes()
    comments, names, body_at, first_line, sep, preamble = _split_header(data, label)
    notes: list[str] = []
    time_factor = 1.0
    if "t" not in names:
        named = [n for n in names if n in TIME_UNIT_NAMES]
        if len(named) == 1:  # "time_ms": the name says the unit
            time_factor = TIME_UNIT_NAMES[named[0]]
            names = ["t" if n == named[0] else n for n in names]
            notes.append(f"{label}: column {named[0]} read as the time, converted to seconds")
    has_time = "t" in names
    if preamble:
        shown = "; ".join(f"{k}={v}" if v else k for k, v in preamble[:4])
        notes.append(
            f"{label}: skipped {len(preamble)} line(s) before the header ({shown}"
            + (", …)" if len(preamble) > 4 else ")")
        )
    if not has_time and set(SENSOR_COLUMNS) <= set(names):
        if rate_hz is None:
            stated = preamble_rate(preamble)
            timeish = [n for n in names if "time" in n or "stamp" in n]
            raise ColumnError(
                f"{label} has no time column (t): the sample rate is needed to time its samples"
                + (f"; its preamble states {stated:g} Hz" if stated else "")
                + (f" (if {timeish[0]} is the time in seconds, name it t)" if timeish else ""),
                hint=f"give the sample rate with --rate {stated:g}"
                if stated
                else "give the sample rate with --rate HZ",
            )
    else:
        _check_columns(names, label)
    table = parse_table(
        data,
        names,
        None if sep == " " else sep,
        first_line,
        label,
        start=body_at,
        notes=notes,
        progress=progress,
    )
    if table.shape[0] == 0:
        raise TooShort(f"{label} has a header but no data rows", hint="record again")
    col = {n: i for i, n in enumerate(names)}
    if has_time:
        t = table[:, col["t"]] * time_factor
        if rate_hz is not None:
            notes.append(f"{label} has a time column: --rate {rate_hz:g} was not used")
    else:
        t = np.arange(table.shape[0], dtype=np.float64) / float(rate_hz)
        notes.append(
            f"{label} has no time column: its {table.shape[0]} samples are taken as evenly "
            f"spaced at {rate_hz:g} Hz (--rate)"
        )
    return CsvTable(
        t=t,
        accel=table[:, [col["ax"], col["ay"], col["az"]]],
        gyro=table[:, [col["gx"], col["gy"], col["gz"]]],
        temp=table[:, col["temp"]].copy() if "temp" in col else None,
        first_line=first_line,
        columns=names,
        comments=comments,
        warnings=notes,
        preamble=preamble,
        separator=sep,
        has_time=has_time,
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
