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

from drivers.convention import MatrixOffsetConvention, SensorName

AXES = ("x", "y", "z")
MATRIX_KEYS = tuple(f"m_{r}{c}" for r in AXES for c in AXES)


class CanImuConvention(MatrixOffsetConvention):
    """Full model (matrix + offset per sensor) stored as 24 float parameters."""

    name = "can-imu"
    reboot_required = False

    OFFSET_LIMIT: ClassVar[dict[str, float]] = {"accel": 5.0, "gyro": 0.5}
    OFF_DIAGONAL_LIMIT: ClassVar[float] = 0.3
    OFFSETS_FIRST: ClassVar[bool] = True
    SENSOR: ClassVar[dict[str, str]] = {"accel": "acc", "gyro": "gyr"}

    def matrix_names(self, sensor: SensorName) -> list[str]:
        return [f"imu.{self.SENSOR[sensor]}.{k}" for k in MATRIX_KEYS]

    def offset_names(self, sensor: SensorName) -> list[str]:
        return [f"imu.{self.SENSOR[sensor]}.off_{a}" for a in AXES]
