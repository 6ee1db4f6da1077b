"""Shared helpers of the recording tests (a uniquely named module, not conftest)."""

from __future__ import annotations

import numpy as np


def make_samples(n: int = 500, rate: float = 100.0, seed: int = 0, temp: bool = True):
    """(t (n,), accel (n, 3), gyro (n, 3), temp (n,) or None) with distinct values."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    accel = rng.normal(0.0, 1.0, (n, 3)) + np.array([0.0, 0.0, 9.8])
    gyro = rng.normal(0.0, 0.01, (n, 3))
    return t, accel, gyro, (25.0 + 0.01 * t if temp else None)
