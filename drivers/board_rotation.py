"""Board rotations of ArduPilot and PX4: the firmware's tables, as matrices.

Both firmwares store the IMU calibration in the *sensor/board* frame and rotate
the corrected samples into the vehicle frame afterwards (DESIGN section 10):
``v_vehicle = R @ v_stored``. This module gives ``R`` for each firmware's
parameter values; drivers un-apply it (``v_stored = R⁻¹ @ v_vehicle``) so that
streamed samples are in the frame the calibration parameters are stored in.

Facts, from the firmware sources:

* ArduPilot ``AHRS_ORIENTATION`` takes the values of ``enum Rotation`` in
  libraries/AP_Math/rotations.h (0..43; 100 = ROTATION_CUSTOM_OLD, 101/102 =
  ROTATION_CUSTOM_1/2). ``Vector3::rotate`` (libraries/AP_Math/vector3.cpp)
  hard-codes each entry; its unit test (libraries/AP_Math/tests/test_rotations.cpp,
  ``test_euler``) states each equals ``Matrix3::from_euler(roll, pitch, yaw)``
  of the angles in the entry's name, 321 order (R = Rz(yaw)·Ry(pitch)·Rx(roll)),
  except ROTATION_ROLL_90_PITCH_68_YAW_293, whose code multiplies by a matrix of
  6-digit constants (≈ from_euler(90°, 68.8°, 293.3°)); we use those constants.
  Custom rotations: libraries/AP_CustomRotations/AP_CustomRotations.cpp builds
  the matrix with ``m.from_euler(radians(roll), radians(pitch), radians(yaw))``
  from CUST_ROTn_ROLL/PITCH/YAW (degrees, "euler 321", AP_CustomRotations_params.cpp);
  firmware before Nov 2021 used AHRS_ORIENTATION=100 with AHRS_CUSTOM_ROLL/PIT/YAW
  (libraries/AP_AHRS/AP_AHRS.cpp converts those to CUST_ROT1 at boot).
  The board rotation is applied after offsets and scale
  (AP_InertialSensor_Backend ``_rotate_and_correct_accel`` / ``_gyro``).
* PX4 ``SENS_BOARD_ROT`` takes the values of ``enum Rotation`` in
  src/lib/conversion/rotation.h (0..47), each with its roll/pitch/yaw in
  degrees in ``rot_lookup[]``; ``get_rot_matrix`` is ``Dcmf(Eulerf(roll,
  pitch, yaw))`` (the same 321 order). The trims SENS_BOARD_X_OFF/Y/Z_OFF
  (degrees) are combined in src/lib/sensor_calibration/Accelerometer.cpp
  ``set_rotation``: ``_rotation = Dcmf(GetSensorLevelAdjustment()) *
  get_rot_matrix(rotation)`` with ``GetSensorLevelAdjustment() =
  Eulerf(radians(x_off), radians(y_off), radians(z_off))``
  (src/lib/sensor_calibration/Utilities.cpp); ``Correct`` applies it after
  ``(data − offset) ⊙ scale``. Internal sensors (CAL_ACCn_ROT = −1) follow the
  board rotation.

The firmwares compute in float32; the matrices here are the exact values
(entries of multiples of 45° snapped to 0, ±1, ±√½), which differ from the
firmware's float32 products by < 1e-7.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from drivers.errors import DriverError

_HALF_SQRT_2 = math.sqrt(0.5)
_SNAP = (0.0, 1.0, -1.0, _HALF_SQRT_2, -_HALF_SQRT_2)

#: ArduPilot enum Rotation (libraries/AP_Math/rotations.h): value → (name, roll, pitch, yaw) °
ARDUPILOT_ROTATIONS: dict[int, tuple[str, float, float, float]] = {
    0: ("NONE", 0, 0, 0),
    1: ("YAW_45", 0, 0, 45),
    2: ("YAW_90", 0, 0, 90),
    3: ("YAW_135", 0, 0, 135),
    4: ("YAW_180", 0, 0, 180),
    5: ("YAW_225", 0, 0, 225),
    6: ("YAW_270", 0, 0, 270),
    7: ("YAW_315", 0, 0, 315),
    8: ("ROLL_180", 180, 0, 0),
    9: ("ROLL_180_YAW_45", 180, 0, 45),
    10: ("ROLL_180_YAW_90", 180, 0, 90),
    11: ("ROLL_180_YAW_135", 180, 0, 135),
    12: ("PITCH_180", 0, 180, 0),
    13: ("ROLL_180_YAW_225", 180, 0, 225),
    14: ("ROLL_180_YAW_270", 180, 0, 270),
    15: ("ROLL_180_YAW_315", 180, 0, 315),
    16: ("ROLL_90", 90, 0, 0),
    17: ("ROLL_90_YAW_45", 90, 0, 45),
    18: ("ROLL_90_YAW_90", 90, 0, 90),
    19: ("ROLL_90_YAW_135", 90, 0, 135),
    20: ("ROLL_270", 270, 0, 0),
    21: ("ROLL_270_YAW_45", 270, 0, 45),
    22: ("ROLL_270_YAW_90", 270, 0, 90),
    23: ("ROLL_270_YAW_135", 270, 0, 135),
    24: ("PITCH_90", 0, 90, 0),
    25: ("PITCH_270", 0, 270, 0),
    26: ("PITCH_180_YAW_90", 0, 180, 90),
    27: ("PITCH_180_YAW_270", 0, 180, 270),
    28: ("ROLL_90_PITCH_90", 90, 90, 0),
    29: ("ROLL_180_PITCH_90", 180, 90, 0),
    30: ("ROLL_270_PITCH_90", 270, 90, 0),
    31: ("ROLL_90_PITCH_180", 90, 180, 0),
    32: ("ROLL_270_PITCH_180", 270, 180, 0),
    33: ("ROLL_90_PITCH_270", 90, 270, 0),
    34: ("ROLL_180_PITCH_270", 180, 270, 0),
    35: ("ROLL_270_PITCH_270", 270, 270, 0),
    36: ("ROLL_90_PITCH_180_YAW_90", 90, 180, 90),
    37: ("ROLL_90_YAW_270", 90, 0, 270),
    38: ("ROLL_90_PITCH_68_YAW_293", 90, 68.8, 293.3),  # matrix: _AP_ROT_38 below
    39: ("PITCH_315", 0, 315, 0),
    40: ("ROLL_90_PITCH_315", 90, 315, 0),
    41: ("PITCH_7", 0, 7, 0),
    42: ("ROLL_45", 45, 0, 0),
    43: ("ROLL_315", 315, 0, 0),
}
#: ROTATION_ROLL_90_PITCH_68_YAW_293 as vector3.cpp writes it (rows: new x, y, z)
_AP_ROT_38 = np.array(
    [
        [0.143039, 0.368776, -0.918446],
        [-0.332133, -0.856289, -0.395546],
        [-0.932324, 0.361625, 0.000000],
    ]
)
AP_CUSTOM_OLD, AP_CUSTOM_1, AP_CUSTOM_2 = 100, 101, 102

#: PX4 enum Rotation and rot_lookup[] (src/lib/conversion/rotation.h): value → (name, r, p, y) °
PX4_ROTATIONS: dict[int, tuple[str, float, float, float]] = {
    **{k: v for k, v in ARDUPILOT_ROTATIONS.items() if k <= 40},
    41: ("ROLL_270_YAW_180", 270, 0, 180),
    42: ("ROLL_270_YAW_270", 270, 0, 270),
    43: ("PITCH_90_YAW_180", 0, 90, 180),
    44: ("PITCH_9_YAW_180", 0, 9, 180),
    45: ("PITCH_45", 0, 45, 0),
    46: ("ROLL_270_YAW_225", 270, 0, 225),
    47: ("ROLL_270_YAW_315", 270, 0, 315),
}
# PX4's entry 38 is the plain Euler product of rot_lookup's integers {90, 68, 293}
PX4_ROTATIONS[38] = ("ROLL_90_PITCH_68_YAW_293", 90, 68, 293)


def _snap(m: np.ndarray) -> np.ndarray:
    """Entries within 1e-12 of 0, ±1, ±√½ made exact (cos 90° is 6e-17 in floats)."""
    out = m.copy()
    for value in _SNAP:
        out[np.abs(out - value) < 1e-12] = value
    return out


def euler_321(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """(3, 3) ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``: ArduPilot's ``Matrix3::from_euler`` and
    PX4's ``Dcmf(Eulerf(...))`` (body → earth in their convention). Degrees in."""
    r, p, y = (math.radians(float(a)) for a in (roll_deg, pitch_deg, yaw_deg))
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    return _snap(rz @ ry @ rx)


def ardupilot_custom_params(orientation: int) -> tuple[str, str, str] | None:
    """The roll/pitch/yaw parameters of a custom AHRS_ORIENTATION (None if not custom)."""
    if orientation == AP_CUSTOM_OLD:
        return ("AHRS_CUSTOM_ROLL", "AHRS_CUSTOM_PIT", "AHRS_CUSTOM_YAW")
    if orientation in (AP_CUSTOM_1, AP_CUSTOM_2):
        n = orientation - AP_CUSTOM_1 + 1
        return (f"CUST_ROT{n}_ROLL", f"CUST_ROT{n}_PITCH", f"CUST_ROT{n}_YAW")
    return None


def ardupilot_rotation(
    orientation: int, custom_rpy_deg: tuple[float, float, float] | None = None
) -> np.ndarray:
    """(3, 3) matrix ArduPilot applies for ``AHRS_ORIENTATION = orientation``
    (stored frame → vehicle frame). ``custom_rpy_deg``: the custom rotation's
    roll, pitch, yaw (degrees) for 100/101/102. DriverError for a value not in the table."""
    value = int(orientation)
    if ardupilot_custom_params(value) is not None:
        if custom_rpy_deg is None:
            raise DriverError(
                f"AHRS_ORIENTATION={value} is a custom rotation: its roll/pitch/yaw are needed",
                hint="the driver reads them from "
                + ", ".join(ardupilot_custom_params(value) or ()),
            )
        return euler_321(*custom_rpy_deg)
    if value == 38:
        return _AP_ROT_38.copy()
    entry = ARDUPILOT_ROTATIONS.get(value)
    if entry is None:
        raise DriverError(
            f"AHRS_ORIENTATION={value} is not a rotation ArduPilot knows (0..43, 100..102)",
            hint="check the vehicle's AHRS_ORIENTATION",
        )
    return euler_321(*entry[1:])


def px4_rotation(
    board_rot: int, trims_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
) -> np.ndarray:
    """(3, 3) matrix PX4 applies to internal IMUs: ``Euler(SENS_BOARD_X/Y/Z_OFF) @
    rot_lookup[SENS_BOARD_ROT]`` (stored frame → vehicle frame)."""
    entry = PX4_ROTATIONS.get(int(board_rot))
    if entry is None:
        raise DriverError(
            f"SENS_BOARD_ROT={board_rot} is not a rotation PX4 knows (0..{max(PX4_ROTATIONS)})",
            hint="check the vehicle's SENS_BOARD_ROT",
        )
    return euler_321(*trims_deg) @ euler_321(*entry[1:])


def ardupilot_rotation_from_params(params: Mapping[str, float]) -> np.ndarray:
    """ArduPilot's board rotation from its parameters (AHRS_ORIENTATION and, when
    custom, the custom roll/pitch/yaw)."""
    value = round(params.get("AHRS_ORIENTATION", 0.0))
    names = ardupilot_custom_params(value)
    rpy = None if names is None else tuple(float(params.get(n, 0.0)) for n in names)
    return ardupilot_rotation(value, rpy)  # type: ignore[arg-type]


PX4_TRIMS = ("SENS_BOARD_X_OFF", "SENS_BOARD_Y_OFF", "SENS_BOARD_Z_OFF")


def px4_rotation_from_params(params: Mapping[str, float]) -> np.ndarray:
    """PX4's board rotation from SENS_BOARD_ROT and the SENS_BOARD_*_OFF trims."""
    trims = tuple(float(params.get(n, 0.0)) for n in PX4_TRIMS)
    return px4_rotation(round(params.get("SENS_BOARD_ROT", 0.0)), trims)  # type: ignore[arg-type]


def rotation_name(firmware: str, value: int) -> str:
    """The firmware's name of a rotation value (for messages)."""
    table = ARDUPILOT_ROTATIONS if firmware == "ardupilot" else PX4_ROTATIONS
    if firmware == "ardupilot" and ardupilot_custom_params(value) is not None:
        return "CUSTOM" if value == AP_CUSTOM_OLD else f"CUSTOM_{value - AP_CUSTOM_1 + 1}"
    entry = table.get(int(value))
    return entry[0] if entry else f"unknown {value}"
