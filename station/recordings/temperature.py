"""Temperature statistics of a recording's ``temp`` column, for the calibration record.

The record keeps, per IMU, the temperature the calibration was measured at (so a later
check at another temperature can be judged, and ArduPilot's INS_ACCn_CALTEMP /
PX4's TREF can be set from it): mean, extremes, spread and how many samples carried one.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def temperature_summary(temp: np.ndarray | None) -> dict[str, Any] | None:
    """``{"mean_c", "min_c", "max_c", "std_c", "span_c", "samples", "missing"}`` (°C) of
    the finite values of ``temp`` (n,); ``missing``: samples without one (NaN). None when
    the device sent no temperature at all."""
    if temp is None:
        return None
    temp = np.asarray(temp, dtype=np.float64).reshape(-1)
    good = temp[np.isfinite(temp)]
    if good.size == 0:
        return None
    lo, hi = float(good.min()), float(good.max())
    return {
        "mean_c": round(float(good.mean()), 4),
        "min_c": round(lo, 4),
        "max_c": round(hi, 4),
        "std_c": round(float(good.std()), 4),
        "span_c": round(hi - lo, 4),
        "samples": int(good.size),
        "missing": int(temp.size - good.size),
    }
