"""Recording I/O figures: reading a one-hour 1 kHz CSV (3.6 M rows) and the session
recording format's append and read throughput.

Usage: ``.venv/bin/python benchmarks/bench_io.py [--rows N] [--dir /tmp/bench_io] [--repeat R]``

Prints one line per figure, then one JSON line with all of them. The CSV is
written first (not timed as a read figure) in two styles: a typical logger's
fixed precision (``%.6f`` time, ``%.6g`` values) and the station's own writer
(shortest exact text, ``%r``).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from station.recordings import RecordingWriter, load_recording, read_imurec
from station.recordings.csvfile import HEADER, format_rows


def _samples(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """1 kHz, accel in m/s² near 1 g, gyro in rad/s, temp in °C: shapes (n,), (n, 3), (n, 3), (n,)."""
    rng = np.random.default_rng(0)
    t = np.arange(n) / 1000.0
    accel = rng.normal(0.0, 0.05, (n, 3)) + np.array([0.1, -0.2, 9.8])
    gyro = rng.normal(0.0, 0.01, (n, 3))
    temp = 25.0 + 1e-4 * t
    return t, accel, gyro, temp


def _write_csv(path: Path, cols: list[np.ndarray], fmt: list[str]) -> float:
    started = time.perf_counter()
    block = 200_000
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(HEADER + ",temp\n")
        row = ",".join(fmt) + "\n"
        table = np.column_stack(cols)
        for i in range(0, table.shape[0], block):
            part = table[i : i + block]
            fh.write((row * part.shape[0]) % tuple(part.ravel().tolist()))
    return time.perf_counter() - started


CPU: dict[str, float] = {}


def _best(fn, repeat: int, name: str = "") -> tuple[float, object]:
    """Best wall time of ``repeat`` runs; the CPU time of that run goes to CPU[name]
    (all threads: on a loaded machine wall time says more about the neighbours)."""
    best, out = float("inf"), None
    for _ in range(repeat):
        cpu = time.process_time()
        started = time.perf_counter()
        out = fn()
        wall = time.perf_counter() - started
        if wall < best:
            best = wall
            CPU[name] = time.process_time() - cpu
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=3_600_000)
    ap.add_argument("--dir", default="/tmp/bench_io")
    ap.add_argument("--repeat", type=int, default=2, help="best of R reads")
    ap.add_argument("--keep", action="store_true", help="keep the files")
    ap.add_argument("--reuse", action="store_true", help="reuse CSV files kept by --keep")
    args = ap.parse_args()
    folder = Path(args.dir)
    folder.mkdir(parents=True, exist_ok=True)
    n = args.rows
    t, accel, gyro, temp = _samples(n)
    cols = [t, *accel.T, *gyro.T, temp]
    figures: dict[str, float | int] = {"rows": n}

    logger_csv = folder / "logger.csv"
    reuse = args.reuse and logger_csv.exists() and (folder / "exact.csv").exists()
    w = 0.0 if reuse else _write_csv(logger_csv, cols, ["%.6f"] + ["%.6g"] * 7)
    figures["csv_logger_mb"] = round(logger_csv.stat().st_size / 1e6, 1)
    print(f"wrote {logger_csv} ({figures['csv_logger_mb']} MB) in {w:.1f} s")
    secs, rec = _best(lambda: load_recording(logger_csv), args.repeat, "logger")
    assert len(rec) == n and rec.warnings == [], rec.warnings
    figures["csv_logger_read_s"] = round(secs, 3)
    figures["csv_logger_read_cpu_s"] = round(CPU["logger"], 3)
    print(
        f"read logger-style CSV, {n} rows: {secs:.2f} s wall, {CPU['logger']:.2f} s CPU "
        f"({n / secs / 1e6:.2f} M rows/s)"
    )
    del rec

    exact_csv = folder / "exact.csv"
    started = time.perf_counter()
    if not reuse:
        with open(exact_csv, "w", encoding="utf-8") as fh:
            fh.write(HEADER + ",temp\n")
            for i in range(0, n, 200_000):
                fh.write(format_rows([c[i : i + 200_000] for c in cols]))
    w = time.perf_counter() - started
    figures["csv_exact_mb"] = round(exact_csv.stat().st_size / 1e6, 1)
    figures["csv_exact_write_s"] = round(w, 3)
    print(
        f"wrote {exact_csv} with the station's CSV writer ({figures['csv_exact_mb']} MB) in {w:.1f} s"
    )
    secs, rec = _best(lambda: load_recording(exact_csv), args.repeat, "exact")
    assert len(rec) == n and np.array_equal(rec.accel, accel)
    figures["csv_exact_read_s"] = round(secs, 3)
    figures["csv_exact_read_cpu_s"] = round(CPU["exact"], 3)
    print(
        f"read station-written CSV, {n} rows: {secs:.2f} s wall, {CPU['exact']:.2f} s CPU "
        f"({n / secs / 1e6:.2f} M rows/s)"
    )
    del rec

    for batch in (100, 10_000):
        path = folder / f"session_{batch}.imurec"
        path.unlink(missing_ok=True)
        started = time.perf_counter()
        with RecordingWriter(path, {"bench": True}) as writer:
            for i in range(0, n, batch):
                s = slice(i, i + batch)
                writer.append(t[s], accel[s], gyro[s], temp[s])
        secs = time.perf_counter() - started
        figures[f"imurec_append_batch{batch}_samples_per_s"] = round(n / secs)
        print(f"imurec append, batches of {batch}: {n / secs / 1e6:.2f} M samples/s ({secs:.2f} s)")
    figures["imurec_mb"] = round(path.stat().st_size / 1e6, 1)
    secs, data = _best(lambda: read_imurec(path), args.repeat)
    assert data.rows.shape == (n, 8)
    figures["imurec_read_s"] = round(secs, 3)
    print(f"imurec read ({figures['imurec_mb']} MB): {secs:.3f} s")
    secs, _ = _best(lambda: load_recording(path), args.repeat)
    figures["imurec_load_validated_s"] = round(secs, 3)
    print(f"imurec load_recording with validation: {secs:.3f} s")

    if not args.keep:
        shutil.rmtree(folder, ignore_errors=True)
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
