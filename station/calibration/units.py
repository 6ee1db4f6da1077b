"""Which raw units a recording is in, from the fitted (or guessed) scale.

The scale maps raw units to SI, so a mean scale near 1 means the raw values
are already m/s² (rad/s), near g₀ = 9.80665 (π/180) means g (deg/s), and
anything else is taken for ADC counts (or another custom unit).
"""

from __future__ import annotations

import math

import numpy as np

STANDARD_GRAVITY = 9.80665
DEG = math.pi / 180.0
#: a unit is recognised when the mean scale is within this ratio of its nominal
TOLERANCE = 1.25

ACCEL_UNITS = (("m/s^2", 1.0), ("g", STANDARD_GRAVITY))
GYRO_UNITS = (("rad/s", 1.0), ("deg/s", DEG))


def _detect(scale: np.ndarray, table: tuple[tuple[str, float], ...]) -> tuple[str, float | None]:
    s = float(np.mean(scale))
    for name, nominal in table:
        if nominal / TOLERANCE < s < nominal * TOLERANCE:
            return name, nominal
    return "counts", None


def accel_units(scale: np.ndarray) -> tuple[str, float | None]:
    """(unit name, nominal scale or None for counts) for accelerometer scales (3,)."""
    return _detect(scale, ACCEL_UNITS)


def gyro_units(scale: np.ndarray) -> tuple[str, float | None]:
    """(unit name, nominal scale or None for counts) for gyroscope scales (3,)."""
    return _detect(scale, GYRO_UNITS)


def snap_gyro_scale(scale: float, tolerance: float = 1.15) -> float:
    """A rough common gyro scale guess replaced by the exact nominal of a known
    unit when within ``tolerance`` of it (a better starting point)."""
    for _, nominal in GYRO_UNITS:
        if nominal / tolerance < scale < nominal * tolerance:
            return nominal
    return scale
