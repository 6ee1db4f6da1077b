"""Unit conversions, stated once. Drivers hand the station SI units:
accelerometer in m/s², gyroscope in rad/s, time in seconds, temperature in °C.
"""

from __future__ import annotations

import math

import numpy as np

STANDARD_GRAVITY = 9.80665  # m/s² per g (exact, CGPM 1901)
MILLI_G = STANDARD_GRAVITY / 1000.0  # m/s² per mG (MAVLink SCALED_IMU/RAW_IMU)
MILLIRAD = 1e-3  # rad/s per mrad/s (MAVLink SCALED_IMU/RAW_IMU)
DEG = math.pi / 180.0  # rad per degree
US = 1e-6  # s per µs
MS = 1e-3  # s per ms


def untruncate(values: np.ndarray, lsb: float) -> np.ndarray:
    """Integers a sender made by C-casting floats (truncation toward zero) → float, × ``lsb``.

    A C cast maps every true value in (k, k+1) LSB to k for k ≥ 0 and every
    value in (−k−1, −k) to −k: the integer is, on average, half an LSB closer
    to zero than the truth (ArduPilot's SCALED_IMU/RAW_IMU: ≈0.0049 m/s² per
    mG, a scale error of ~5e-4 at 1 g). Adding ``sign(x)·0.5`` LSB to nonzero
    values removes that bias. Zero is left alone: it collects values from both
    sides of (−1, 1) LSB, so it is unbiased already.

    Args:
        values: any shape, integers (or integer-valued floats) in LSB.
        lsb: SI units per LSB (e.g. :data:`MILLI_G`, :data:`MILLIRAD`).
    Returns:
        float64 array of the same shape, SI units.
    """
    raw = np.asarray(values, dtype=np.float64)
    return (raw + 0.5 * np.sign(raw)) * lsb
