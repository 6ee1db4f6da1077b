"""The calibration engine: pure numpy/scipy math on arrays (no I/O, no drivers).

Entry point (docs/contracts.md section 1)::

    from station.calibration import calibrate, FitOptions, CalibrationResult
    result = calibrate(t, accel, gyro, gravity=9.80665, init_s=30.0)
    record = result.to_record()
"""

from station.calibration.accel_fit import cramer_rao_std, fisher_information_accel
from station.calibration.engine import CalibrationResult, FitOptions, calibrate
from station.calibration.static_detection import DetectorConfig, detect_static, moving_variance

__all__ = [
    "CalibrationResult",
    "DetectorConfig",
    "FitOptions",
    "calibrate",
    "cramer_rao_std",
    "detect_static",
    "fisher_information_accel",
    "moving_variance",
]
