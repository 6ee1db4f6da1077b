"""Bulk parsing of numeric text tables (CSV and whitespace-separated).

The body is parsed in large chunks with no per-line Python work: CSV chunks
by Arrow's CSV reader (pyarrow, about 10x faster than numpy's text parser),
whitespace-separated ones (imu_tk) by ``np.fromstring`` with the newlines as
separators. Both release the GIL, so chunks are parsed on a few threads at
once. Only when a chunk fails does a slow per-line pass run, to name the first
bad line and cell.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable

import numpy as np

from station.recordings.errors import ColumnError, NonNumericCell

CHUNK_BYTES = 1 << 23  # ~8 MB: amortises the calls, bounds the temporary copies
MAX_THREADS = 4


def normalise_body(data: bytes, start: int = 0) -> tuple[bytes, int, int]:
    """CRLF → LF and no blank lines; returns (data, lo, hi), the non-empty span to parse.

    Clean LF files are not copied: only the span's bounds are computed.
    """
    if b"\r" in data[start:] or b"\n\n" in data[start:]:
        data = data[start:]
        if b"\r" in data:
            data = data.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
        while b"\n\n" in data:
            data = data.replace(b"\n\n", b"\n")
        start = 0
    lo, hi = start, len(data)
    while lo < hi and data[lo] == 10:  # 10 = "\n"
        lo += 1
    while hi > lo and data[hi - 1] == 10:
        hi -= 1
    return data, lo, hi


def _diagnose(
    chunk: bytes, sep: str | None, names: list[str], first_line: int, label: str
) -> Exception:
    """Find the first bad line of a chunk that failed to parse (slow path, errors only)."""
    ncols = len(names)
    for offset, line in enumerate(chunk.split(b"\n")):
        cells = line.split(sep.encode()) if sep else line.split()
        lineno = first_line + offset
        if len(cells) != ncols:
            what = "values" if sep is None else "fields"
            return ColumnError(
                f"{label} line {lineno} has {len(cells)} {what}, expected {ncols} "
                f"({', '.join(names)})",
                hint="every data line needs one value per column",
            )
        for name, cell in zip(names, cells, strict=True):
            text = cell.strip()
            try:  # accept exactly what the bulk parser accepts
                ok = np.fromstring(text, sep=" ").shape[0] == 1
            except ValueError:
                ok = False
            if not ok:
                shown = text.decode("utf-8", "replace")[:40]
                return NonNumericCell(
                    f"{label} line {lineno}, column {name}: "
                    + (f"{shown!r} is not a number" if shown else "empty cell"),
                    hint="every cell must be a plain number (nan and inf are allowed)",
                )
    last = first_line + chunk.count(b"\n")
    return NonNumericCell(f"{label}: cannot parse lines {first_line}–{last}")


def _parse_csv_chunk(chunk: bytes, sep: str, ncols: int, n_lines: int) -> np.ndarray | None:
    """Flat row-major values of a CSV chunk via Arrow, or None if it does not parse.

    No null values: an empty cell is an error (as for numpy's parser), while
    ``nan``/``inf`` read as floats.
    """
    # imported here: whitespace tables (imu_tk) never need Arrow, and importing it
    # is a large share of a whole `station calibrate` process
    import pyarrow as pa
    import pyarrow.csv as pa_csv

    names = [f"c{i}" for i in range(ncols)]
    try:
        table = pa_csv.read_csv(
            pa.py_buffer(chunk),
            read_options=pa_csv.ReadOptions(
                column_names=names, use_threads=False, block_size=max(len(chunk) + 1, 1 << 20)
            ),
            parse_options=pa_csv.ParseOptions(delimiter=sep),
            convert_options=pa_csv.ConvertOptions(
                column_types=dict.fromkeys(names, pa.float64()),
                null_values=[],
                strings_can_be_null=False,
                quoted_strings_can_be_null=False,
            ),
        )
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        return None
    if table.num_rows != n_lines:
        return None
    out = np.empty((n_lines, ncols), dtype=np.float64)
    for i in range(ncols):
        out[:, i] = table.column(i).to_numpy()
    return out.reshape(-1)


def _parse_chunk(chunk: bytes, sep: str | None, ncols: int, n_lines: int) -> np.ndarray | None:
    """Flat values of one chunk, or None if it does not parse into n_lines × ncols."""
    if sep is not None and chunk.count(sep.encode()) != n_lines * (ncols - 1):
        return None
    if sep is not None and len(sep) == 1:
        return _parse_csv_chunk(chunk, sep, ncols, n_lines)
    try:
        text = chunk.replace(b"\n", sep.encode()) if sep else chunk
        values = np.fromstring(text, sep=sep or " ")
    except ValueError:
        return None
    return values if values.shape[0] == n_lines * ncols else None


def parse_table(
    data: bytes,
    names: list[str],
    sep: str | None,
    first_line: int,
    label: str,
    start: int = 0,
    notes: list[str] | None = None,
    progress: Callable[[str, float], None] | None = None,
) -> np.ndarray:
    """Parse ``data[start:]`` (data lines, no header) into an (rows, len(names)) float64 array.

    Args:
        data: file bytes; ``start`` is the offset of the first data line.
        names: column names, for messages; their count is the field count.
        sep: ``","`` for CSV, None for any whitespace.
        first_line: file line number of the first data line.
        label: file name for messages.
        notes: if given, an incomplete last line (fewer fields: a torn write) is
            dropped with a note appended here instead of raising.
        progress: optional ``callable("read", fraction)`` called as chunks are parsed
            (from worker threads, one at a time).

    Raises ColumnError (wrong field count) or NonNumericCell, naming the line.
    """
    ncols = len(names)
    data, lo, hi = normalise_body(data, start)
    if lo >= hi:
        return np.empty((0, ncols))
    # chunk bounds on line ends, and the first row of each (sequential: cheap scans)
    chunks: list[tuple[int, int, int, int]] = []  # (begin, end, first row, lines)
    pos, row = lo, 0
    while pos < hi:
        end = data.find(b"\n", min(pos + CHUNK_BYTES, hi), hi)
        end = hi if end < 0 else end
        n_lines = data.count(b"\n", pos, end) + 1
        chunks.append((pos, end, row, n_lines))
        row += n_lines
        pos = end + 1
    out = np.empty((row, ncols), dtype=np.float64)
    flat = out.reshape(-1)

    done, total = [0], max(sum(end - begin for begin, end, _, _ in chunks), 1)
    lock = threading.Lock()

    def work(spec: tuple[int, int, int, int]) -> bool:
        begin, end, row0, n_lines = spec
        values = _parse_chunk(data[begin:end], sep, ncols, n_lines)
        if values is None:
            return False
        flat[row0 * ncols : (row0 + n_lines) * ncols] = values
        if progress is not None:
            with lock:
                done[0] += end - begin
                progress("read", done[0] / total)
        return True

    threads = min(MAX_THREADS, os.cpu_count() or 1, len(chunks))
    if threads > 1:
        from concurrent.futures import ThreadPoolExecutor  # only for a multi-chunk file

        with ThreadPoolExecutor(threads) as pool:
            results = list(pool.map(work, chunks))
    else:
        results = [work(c) for c in chunks]
    for k, (ok, (begin, end, row0, n_lines)) in enumerate(zip(results, chunks, strict=True)):
        if ok:
            continue
        if k == len(chunks) - 1 and notes is not None:
            # a logger killed mid-write leaves a short last line: drop it, say so
            cut = data.rfind(b"\n", begin, end)
            last = data[cut + 1 : end]
            short = len(last.split(sep.encode()) if sep else last.split()) < ncols
            if short and (cut < begin or work((begin, cut, row0, n_lines - 1))):
                notes.append(
                    f"{label}: ignored the incomplete last line {first_line + row - 1} "
                    f"({last.decode('utf-8', 'replace')[:40]!r})"
                )
                return out[: row - 1]
        # the first bad chunk in file order names the first bad line
        raise _diagnose(data[begin:end], sep, names, first_line + row0, label)
    return out
