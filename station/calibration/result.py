"""What a calibration found (:class:`CalibrationResult`) and its record (DESIGN
section 3, docs/contracts.md section 1).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from station.calibration.model import (
    ACCEL_MISALIGNMENT_NAMES,
    GYRO_MISALIGNMENT_NAMES,
    accel_matrix,
    gyro_matrix,
)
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
    #: indices of ``accel_theta`` / ``gyro_theta`` the fit estimated (None: all);
    #: the others were held and have no 1σ (null in the record, :func:`held_markers`)
    accel_free: np.ndarray | None = None
    gyro_free: np.ndarray | None = None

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

    def _held_mask(self, sensor: str) -> np.ndarray:
        """(9,) / (12,) bool: the parameters of ``sensor`` the fit did not estimate.
        The gyro bias is never held: without refinement its 1σ is the still period's."""
        theta = self.accel_theta if sensor == "accelerometer" else self.gyro_theta
        free = self.accel_free if sensor == "accelerometer" else self.gyro_free
        mask = np.zeros(theta.shape[0], bool)
        if free is None:
            return mask
        mask[: theta.shape[0] - 3] = True  # misalignment and scale: held unless fitted
        if sensor == "accelerometer":
            mask[6:9] = True
        mask[np.asarray(free, int)] = False
        return mask

    def to_record(self) -> dict[str, Any]:
        """DESIGN section 3 record plus extras (docs/contracts.md section 1); JSON-serialisable.
        A held parameter's 1σ is null and its sensor's ``held`` says why."""
        a, g = self.accel_theta, self.gyro_theta
        mask_a, mask_g = self._held_mask("accelerometer"), self._held_mask("gyroscope")
        sa = [None if h else float(x) for x, h in zip(self.accel_std, mask_a, strict=True)]
        sg = [None if h else float(x) for x, h in zip(self.gyro_std, mask_g, strict=True)]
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
                "std": {"misalignment": sa[0:3], "scale": sa[3:6], "bias": sa[6:9]},
                "held": held_markers(
                    "accelerometer", a, mask_a, self.held, self.options.accel_model
                ),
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
                "std": {"misalignment": sg[0:6], "scale": sg[6:9], "bias": sg[9:12]},
                "held": held_markers("gyroscope", g, mask_g, self.held, self.options.gyro_model),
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


#: (group, names) per sensor in DESIGN section 2 order (as station.storage.values.GROUPS)
_GROUPS = {
    "accelerometer": (
        ("misalignment", ACCEL_MISALIGNMENT_NAMES),
        ("scale", ("s_x", "s_y", "s_z")),
        ("bias", ("b_x", "b_y", "b_z")),
    ),
    "gyroscope": (
        ("misalignment", GYRO_MISALIGNMENT_NAMES),
        ("scale", ("s_x", "s_y", "s_z")),
        ("bias", ("b_x", "b_y", "b_z")),
    ),
}

#: why a parameter the requested model leaves out is held (FitOptions accel/gyro_model)
_BY_MODEL = {
    ("accelerometer", "scale_bias", "misalignment"): "the model asked for (scale_bias) "
    "fits no misalignment",
    ("gyroscope", "scale_bias", "misalignment"): "the model asked for (scale_bias) "
    "fits no misalignment",
    ("gyroscope", "bias", "misalignment"): "the model asked for (bias) fits no misalignment",
    ("gyroscope", "bias", "scale"): "the model asked for (bias) keeps the unit's nominal scale",
}


def held_markers(
    sensor: str,
    theta: np.ndarray,
    mask: np.ndarray,
    held: list[dict],
    requested: str,
) -> dict[str, dict[str, dict[str, Any]]]:
    """``{group: {name: {"value", "why", "by"}}}`` of the parameters of ``sensor`` the fit
    held (``mask``, DESIGN section 2 order): ``by`` is ``"observability"`` when the poses
    or motions could not determine it (the engine's ``held`` entries say why) or
    ``"model"`` when the model asked for leaves it out. Empty when nothing was held."""
    why_of: dict[tuple[str, str], str] = {}
    for h in held:
        if h.get("sensor") != sensor:
            continue
        names = h.get("parameters") or []
        for name in names:
            why_of.setdefault((str(h.get("group")), str(name)), str(h.get("why", "")))
    out: dict[str, dict[str, dict[str, Any]]] = {}
    i = 0
    for group, names in _GROUPS[sensor]:
        for name in names:
            if mask[i]:
                why = why_of.get((group, name))
                by = "observability" if why is not None else "model"
                if why is None:
                    why = _BY_MODEL.get((sensor, requested, group), "not fitted")
                out.setdefault(group, {})[name] = {
                    "value": float(theta[i]),
                    "why": why,
                    "by": by,
                }
            i += 1
    return out
