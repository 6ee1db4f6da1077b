"""What a calibration found (:class:`CalibrationResult`) and its record (DESIGN
section 3, docs/contracts.md section 1).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from station.calibration.model import accel_matrix, gyro_matrix
from station.calibration.options import FitOptions
from station.calibration.static_detection import StaticIntervals


@dataclass
class CalibrationResult:
    """Everything the fit found. Arrays in DESIGN section 2 order; matrices (3, 3)
    with ``a_body = accel_matrix @ (a_raw − accel_offset)`` (likewise gyro)."""

    accel_theta: np.ndarray
    accel_std: np.ndarray
    accel_cov: np.ndarray
    gyro_theta: np.ndarray
    gyro_std: np.ndarray
    gyro_cov: np.ndarray
    accel_residual_rms: float
    gyro_residual_rms: float
    gravity: float
    samples: int
    rate_hz: float
    intervals: StaticIntervals
    options: FitOptions
    poses: list[dict]
    motions: list[dict]
    flags: list[dict]
    noise: dict
    units: dict
    timings: dict
    details: dict = field(default_factory=dict)
    #: the gyro bias model the fit used (``pooled`` | ``interpolated``) and, with
    #: ``interpolated``, the per-pose series (:class:`gyro_fit.GyroFit` ``biases``,
    #: plus ``pose``: the index in ``poses`` of each used interval)
    gyro_bias_model: str = "pooled"
    gyro_bias_series: dict | None = None
    #: the models the fit used: the requested ones, or smaller ones when the poses
    #: cannot determine a parameter group (``held`` says which and why)
    accel_model_used: str = ""
    gyro_model_used: str = ""
    held: list[dict] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.accel_model_used = self.accel_model_used or self.options.accel_model
        self.gyro_model_used = self.gyro_model_used or self.options.gyro_model

    @property
    def accel_matrix(self) -> np.ndarray:
        return accel_matrix(self.accel_theta)

    @property
    def accel_offset(self) -> np.ndarray:
        return -self.accel_theta[6:9].copy()

    @property
    def gyro_matrix(self) -> np.ndarray:
        return gyro_matrix(self.gyro_theta)

    @property
    def gyro_offset(self) -> np.ndarray:
        return -self.gyro_theta[9:12].copy()

    @property
    def static_intervals(self) -> int:
        return len(self.intervals)

    def apply(self, accel: np.ndarray, gyro: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Calibrate raw (n, 3) samples to body-frame m/s² and rad/s."""
        return (accel - self.accel_offset) @ self.accel_matrix.T, (
            gyro - self.gyro_offset
        ) @ self.gyro_matrix.T

    def _gyro_bias_extras(self) -> dict[str, Any]:
        """With the interpolated bias: the per-pose series and its drift range."""
        ser = self.gyro_bias_series
        if ser is None:
            return {}
        b = np.asarray(ser["bias"])
        return {
            "bias_series": {
                "pose": [int(p) for p in ser["pose"]],
                "t": np.asarray(ser["t"]).tolist(),
                "bias": b.tolist(),
                "std": np.asarray(ser["std"]).tolist(),
                "measured": np.asarray(ser["measured"]).tolist(),
                "used": [bool(x) for x in ser["used"]],
            },
            "bias_drift_range": (b.max(axis=0) - b.min(axis=0)).tolist(),
            "bias_walk": np.asarray(ser["walk"]).tolist(),
        }

    def to_record(self) -> dict[str, Any]:
        """DESIGN section 3 record plus extras (docs/contracts.md section 1); JSON-serialisable."""
        a, g = self.accel_theta, self.gyro_theta
        sa, sg = self.accel_std, self.gyro_std
        return {
            "schema": "station.calibration/1",
            "model": "tedaldi",
            "gravity": float(self.gravity),
            "samples": int(self.samples),
            "rate_hz": float(self.rate_hz),
            "static_intervals": len(self.intervals),
            "accelerometer": {
                "misalignment": a[0:3].tolist(),
                "scale": a[3:6].tolist(),
                "bias": a[6:9].tolist(),
                "matrix": self.accel_matrix.tolist(),
                "offset": self.accel_offset.tolist(),
                "std": {
                    "misalignment": sa[0:3].tolist(),
                    "scale": sa[3:6].tolist(),
                    "bias": sa[6:9].tolist(),
                },
                "residual_rms": float(self.accel_residual_rms),
                "model": self.accel_model_used,
                "model_requested": self.options.accel_model,
            },
            "gyroscope": {
                "misalignment": g[0:6].tolist(),
                "scale": g[6:9].tolist(),
                "bias": g[9:12].tolist(),
                "matrix": self.gyro_matrix.tolist(),
                "offset": self.gyro_offset.tolist(),
                "std": {
                    "misalignment": sg[0:6].tolist(),
                    "scale": sg[6:9].tolist(),
                    "bias": sg[9:12].tolist(),
                },
                "residual_rms": float(self.gyro_residual_rms),
                "model": self.gyro_model_used,
                "model_requested": self.options.gyro_model,
                "bias_model": self.gyro_bias_model,
                "bias_model_requested": self.options.gyro_bias,
                **self._gyro_bias_extras(),
            },
            "model_used": {
                "accelerometer": self.accel_model_used,
                "gyroscope": self.gyro_model_used,
                "requested": {
                    "accelerometer": self.options.accel_model,
                    "gyroscope": self.options.gyro_model,
                },
                "held": self.held,
            },
            "timings_s": {k: float(v) for k, v in self.timings.items()},
            "quality": {"flags": self.flags, **self.details.get("quality", {})},
            "detector": self.details.get("detector", {}),
            "poses": self.poses,
            "motions": self.motions,
            "noise": self.noise,
            "units": self.units,
        }
