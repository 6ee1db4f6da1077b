"""Calibration convention of the station's CAN IMU nodes (DroneCAN and the DBC IMU).

The node holds the full model in the station's own form (DESIGN section 3)
and applies it to everything it streams::

    a_out = M_a @ (a_sensor - o_a)        w_out = M_g @ (w_sensor - o_g)

Parameters (float32 on the wire), SI units:

* ``imu.acc.off_x|y|z`` — accel offset o_a, m/s² (−5..5)
* ``imu.acc.m_xx, m_xy, m_xz, m_yx, ..., m_zz`` — M_a row-major, unitless
  (diagonal 0.5..1.5, off-diagonal −0.3..0.3)
* ``imu.gyr.off_x|y|z`` — gyro offset o_g, rad/s (−0.5..0.5)
* ``imu.gyr.m_xx ... m_zz`` — M_g row-major (ranges as for M_a)

A node with no values stored applies the identity (M = I, o = 0).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from drivers.convention import CalibrationConvention, Correction

AXES = ("x", "y", "z")
MATRIX_KEYS = tuple(f"m_{r}{c}" for r in AXES for c in AXES)
DIAGONAL_KEYS = ("m_xx", "m_yy", "m_zz")


def param_names_for(sensor: str) -> list[str]:
    """``sensor`` is ``acc`` or ``gyr``: its 3 offsets then its 9 matrix entries."""
    return [f"imu.{sensor}.off_{a}" for a in AXES] + [f"imu.{sensor}.{k}" for k in MATRIX_KEYS]


class CanImuConvention(CalibrationConvention):
    """Full model (matrix + offset per sensor) stored as 24 float parameters."""

    name = "can-imu"
    accel_model = "full"
    gyro_model = "full"
    reboot_required = False

    OFFSET_LIMIT: ClassVar[dict[str, float]] = {"acc": 5.0, "gyr": 0.5}
    DIAGONAL_RANGE = (0.5, 1.5)
    OFF_DIAGONAL_LIMIT = 0.3

    def param_names(self) -> list[str]:
        return param_names_for("acc") + param_names_for("gyr")

    def limits(self) -> dict[str, tuple[float, float]]:
        out: dict[str, tuple[float, float]] = {}
        for sensor in ("acc", "gyr"):
            lim = self.OFFSET_LIMIT[sensor]
            for a in AXES:
                out[f"imu.{sensor}.off_{a}"] = (-lim, lim)
            for key in MATRIX_KEYS:
                out[f"imu.{sensor}.{key}"] = (
                    self.DIAGONAL_RANGE
                    if key in DIAGONAL_KEYS
                    else (-self.OFF_DIAGONAL_LIMIT, self.OFF_DIAGONAL_LIMIT)
                )
        return out

    def defaults(self) -> dict[str, float]:
        """Identity correction."""
        out = {}
        for sensor in ("acc", "gyr"):
            for a in AXES:
                out[f"imu.{sensor}.off_{a}"] = 0.0
            for key in MATRIX_KEYS:
                out[f"imu.{sensor}.{key}"] = 1.0 if key in DIAGONAL_KEYS else 0.0
        return out

    @staticmethod
    def _sensor(params: dict[str, float], sensor: str) -> tuple[np.ndarray, np.ndarray]:
        off = np.array([params.get(f"imu.{sensor}.off_{a}", 0.0) for a in AXES], dtype=float)
        mat = np.array(
            [
                params.get(f"imu.{sensor}.{k}", 1.0 if k in DIAGONAL_KEYS else 0.0)
                for k in MATRIX_KEYS
            ],
            dtype=float,
        ).reshape(3, 3)
        return mat, off

    def correction(self, params: dict[str, float]) -> Correction:
        acc_m, acc_o = self._sensor(params, "acc")
        gyr_m, gyr_o = self._sensor(params, "gyr")
        return Correction(acc_m, acc_o, gyr_m, gyr_o)

    def to_params(self, correction: Correction) -> dict[str, float]:
        out: dict[str, float] = {}
        for sensor, mat, off in (
            ("acc", correction.accel_matrix, correction.accel_offset),
            ("gyr", correction.gyro_matrix, correction.gyro_offset),
        ):
            for i, a in enumerate(AXES):
                out[f"imu.{sensor}.off_{a}"] = float(off[i])
            for k, value in zip(MATRIX_KEYS, np.asarray(mat, float).ravel(), strict=True):
                out[f"imu.{sensor}.{k}"] = float(value)
        return out
