"""imu_tk recordings (DESIGN section 4): two whitespace-separated files ``t x y z``,
one for the accelerometer and one for the gyroscope, no header.

The two files are matched by timestamps. Identical times (to 1 % of a sample
step) are the normal case. Otherwise samples are paired by nearest time; when
nearly all pair up (extra samples only at the start or end, or a handful lost)
the pair is aligned with a warning, else it is refused.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from station.numeric import median
from station.recordings.csvfile import format_rows
from station.recordings.errors import MismatchedPair, TooShort
from station.recordings.textparse import parse_table

NAMES = ["t", "x", "y", "z"]
MIN_MATCHED = 0.95  # share of the shorter file that must pair up to align
MIN_MATCHED_LONGER = 0.9  # ... and of the longer one: never drop much of either


def read_imutk_file(
    path: str | os.PathLike[str],
    data: bytes | None = None,
    notes: list[str] | None = None,
    progress: Callable[[str, float], None] | None = None,
) -> np.ndarray:
    """One imu_tk file → (n, 4) float64 ``t x y z``; ColumnError/NonNumericCell on bad lines.

    With ``notes`` given, an incomplete last line is dropped and noted there.
    """
    label = Path(path).name
    if data is None:
        data = Path(path).read_bytes()
    table = parse_table(data, NAMES, None, 1, label, notes=notes, progress=progress)
    if table.shape[0] == 0:
        raise TooShort(f"{label} is empty", hint="record again: the file holds no samples")
    return table


def _describe(name: str, t: np.ndarray) -> str:
    return f"{name} has {t.shape[0]} samples over t = {t[0]:.3f}–{t[-1]:.3f} s"


def match_pair(
    acc: np.ndarray, gyr: np.ndarray, acc_name: str, gyro_name: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
    """Pair accelerometer and gyroscope rows (each (n, 4)) by timestamp.

    Returns t (m,), accel (m, 3), gyro (m, 3) and warnings. Raises MismatchedPair.
    """
    ta, tg = acc[:, 0], gyr[:, 0]
    finite_a, finite_g = ta[np.isfinite(ta)], tg[np.isfinite(tg)]
    d = np.diff(finite_a)
    step = float(median(d[d > 0])) if (d > 0).any() else 0.0
    if ta.shape == tg.shape and np.allclose(ta, tg, rtol=0, atol=0.01 * step, equal_nan=True):
        return ta, acc[:, 1:], gyr[:, 1:], []
    hint = "give the accelerometer and gyroscope files of the same recording"
    if step <= 0 or finite_g.size < 2 or finite_a.size < 2:
        raise MismatchedPair(
            f"the files do not match: {_describe(acc_name, ta)}, {_describe(gyro_name, tg)}",
            hint=hint,
        )
    # nearest gyro sample of every accel sample (gyro times sorted for the search)
    order = np.argsort(tg, kind="stable")
    tg_sorted = tg[order]
    pos = np.clip(np.searchsorted(tg_sorted, ta), 1, tg_sorted.shape[0] - 1)
    left, right = tg_sorted[pos - 1], tg_sorted[pos]
    nearest = np.where(np.abs(ta - left) <= np.abs(right - ta), pos - 1, pos)
    matched = np.abs(tg_sorted[nearest] - ta) <= 0.25 * step
    # a gyro row may pair with one accel row only
    gi = order[nearest]
    first_use = np.zeros(gi.shape[0], bool)
    _, firsts = np.unique(np.where(matched, gi, -1), return_index=True)
    first_use[firsts] = True
    matched &= first_use
    n_matched = int(matched.sum())
    shorter, longer = sorted((ta.shape[0], tg.shape[0]))
    if n_matched < MIN_MATCHED * shorter or n_matched < MIN_MATCHED_LONGER * longer:
        raise MismatchedPair(
            f"the files do not match: {_describe(acc_name, ta)}, {_describe(gyro_name, tg)}; "
            f"only {n_matched} timestamps pair up",
            hint=hint,
        )
    ia = np.flatnonzero(matched)
    ig = gi[matched]
    warnings = [
        f"accelerometer and gyroscope files differ ({ta.shape[0]} and {tg.shape[0]} samples): "
        f"aligned {n_matched} samples by timestamp, dropped {ta.shape[0] - n_matched} accel and "
        f"{tg.shape[0] - n_matched} gyro samples"
    ]
    return ta[ia], acc[ia, 1:], gyr[ig, 1:], warnings


def write_imutk_pair(
    acc_path: str | os.PathLike[str],
    gyro_path: str | os.PathLike[str],
    t: np.ndarray,
    accel: np.ndarray,
    gyro: np.ndarray,
    *,
    float_format: str = "%r",
) -> None:
    """Write an imu_tk pair: t (n,) s, accel and gyro (n, 3) raw units."""
    fmt = float_format
    for path, values in ((acc_path, accel), (gyro_path, gyro)):
        text = format_rows([t, *np.asarray(values, float).T], fmt).replace(",", "   ")
        Path(path).write_text(text, encoding="utf-8")
