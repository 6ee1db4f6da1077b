"""The recording's arrays checked and the clock regularised before any fit."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from station.calibration import timebase
from station.calibration.errors import InvalidInputError
from station.numeric import median


# ------------------------------------------------------------------- validation
def _validate(
    t: Any, accel: Any, gyro: Any, gravity: float, init_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict | None]:
    """Arrays as float64, checked; the clock regularised (:func:`timebase.regularise`,
    whose report is the fourth value, None when the stamps were used as they are)."""
    try:
        t = np.asarray(t, dtype=float)
        accel = np.asarray(accel, dtype=float)
        gyro = np.asarray(gyro, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"the recording is not numeric: {exc}") from exc
    if t.ndim != 1:
        raise InvalidInputError(f"t must have shape (n,), not {t.shape}")
    for name, x in (("accel", accel), ("gyro", gyro)):
        if x.ndim != 2 or x.shape[1] != 3 or x.shape[0] != t.shape[0]:
            raise InvalidInputError(
                f"{name} must have shape ({t.shape[0]}, 3) like t, not {x.shape}",
                hint="accelerometer and gyroscope must have one row per timestamp",
            )
    for name, x in (("t", t), ("accel", accel), ("gyro", gyro)):
        bad = ~np.isfinite(x)
        if bad.any():
            rows = np.flatnonzero(bad.reshape(len(t), -1).any(axis=1))
            raise InvalidInputError(
                f"{name} has {len(rows)} rows with NaN or inf (first at row {rows[0]})",
                hint="remove or repair those rows",
            )
    if t.shape[0] < 10:
        raise InvalidInputError(f"the recording has only {t.shape[0]} samples")
    t, timing = timebase.regularise(t)
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.flatnonzero(dt <= 0)[0])
        raise InvalidInputError(
            f"timestamps do not increase at row {i + 1} ({t[i]:.6f} → {t[i + 1]:.6f} s)",
            hint="time must be monotonic seconds; re-time a quantised clock from the sample index",
        )
    med = float(median(dt))
    if np.any(dt > 10 * med):
        i = int(np.flatnonzero(dt > 10 * med)[0])
        raise InvalidInputError(
            f"a gap of {dt[i]:.3f} s at row {i + 1} (the sample period is {med:.4f} s)",
            hint="the recording lost data there; record again or split it",
        )
    if not (gravity > 0 and math.isfinite(gravity)):
        raise InvalidInputError(f"gravity must be a positive number of m/s², not {gravity}")
    if not (init_s > 0 and math.isfinite(init_s)):
        raise InvalidInputError(f"init_s must be a positive number of seconds, not {init_s}")
    return t, accel, gyro, timing
