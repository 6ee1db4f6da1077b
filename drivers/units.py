"""Unit conversions, stated once. Drivers hand the station SI units:
accelerometer in m/s², gyroscope in rad/s, time in seconds, temperature in °C.
"""

from __future__ import annotations

import math

STANDARD_GRAVITY = 9.80665  # m/s² per g (exact, CGPM 1901)
MILLI_G = STANDARD_GRAVITY / 1000.0  # m/s² per mG (MAVLink SCALED_IMU/RAW_IMU)
MILLIRAD = 1e-3  # rad/s per mrad/s (MAVLink SCALED_IMU/RAW_IMU)
DEG = math.pi / 180.0  # rad per degree
US = 1e-6  # s per µs
MS = 1e-3  # s per ms
