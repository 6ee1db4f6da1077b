"""Documented ranges of the calibration parameters, from each firmware's metadata.

Neither firmware checks a parameter's range on PARAM_SET (ArduPilot refuses
only parameters it marks read-only/not settable over MAVLink; PX4 stores what
it is sent): the ranges are the ground station's to enforce, as QGroundControl
and Mission Planner do from the parameter metadata. The station does the same
before every write (:meth:`CalibrationConvention.limits`, ``station params set``).

Where the firmware documents no range, the station keeps a sanity limit of its
own and says so (``source = "station"``).

Sources:

* ArduPilot libraries/AP_InertialSensor/AP_InertialSensor_Params.cpp and
  AP_InertialSensor.cpp: ``INS_ACC*SCAL_*`` ``@Range: 0.8 1.2``;
  ``INS_ACC*OFFS_*`` ``@Range: -3.5 3.5`` (m/s/s; very old firmware
  documented −300..300 when offsets were in raw units); ``INS_GYR*OFFS_*``
  no @Range (rad/s, "setup on each boot during gyro calibrations");
  ``INS_ACC*_ID`` / ``INS_GYR*_ID`` ``@ReadOnly`` in the metadata.
* PX4 src/modules/sensors/sensor_params_acc0.c … _gyro3.c: CAL_ACCn_[XYZ]OFF,
  CAL_ACCn_[XYZ]SCALE, CAL_GYROn_[XYZ]OFF carry no @min/@max (older releases
  documented CAL_GYROn_?OFF −10..10). At run time PX4 takes a scale only if it
  is finite and > 0 (src/lib/sensor_calibration/Accelerometer.cpp ``set_scale``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass


@dataclass(frozen=True)
class ParamRange:
    """A parameter's valid range: ``lo <= value <= hi``; ``source`` says whose it is."""

    lo: float
    hi: float
    source: str  # "ardupilot" | "px4" | "station"
    where: str  # file of the documentation, or why the station sets it

    def contains(self, value: float) -> bool:
        return self.lo <= float(value) <= self.hi

    def describe(self) -> str:
        whose = {
            "ardupilot": "ArduPilot's documented range",
            "px4": "PX4's documented range",
        }.get(self.source, "the station's sanity limit (the firmware documents none)")
        return f"{self.lo:g}..{self.hi:g} ({whose}, {self.where})"


_AP_FILE = "libraries/AP_InertialSensor/AP_InertialSensor_Params.cpp"
_PX4_FILE = "src/modules/sensors/sensor_params_acc0.c"

# ArduPilot: INS_ACCOFFS_X, INS_ACC2OFFS_Y, INS_ACC3SCAL_Z, INS_GYROFFS_X, INS_GYR2OFFS_Z
_AP_ACC_OFFS = re.compile(r"^INS_ACC[23]?OFFS_[XYZ]$")
_AP_ACC_SCAL = re.compile(r"^INS_ACC[23]?SCAL_[XYZ]$")
_AP_GYR_OFFS = re.compile(r"^INS_GYR[23]?OFFS_[XYZ]$|^INS_GYROFFS_[XYZ]$")
_PX4_ACC_OFF = re.compile(r"^CAL_ACC[0-3]_[XYZ]OFF$")
_PX4_ACC_SCALE = re.compile(r"^CAL_ACC[0-3]_[XYZ]SCALE$")
_PX4_GYRO_OFF = re.compile(r"^CAL_GYRO[0-3]_[XYZ]OFF$")

#: station sanity limits where the firmware documents none
GYRO_OFFSET_SANITY = 0.5  # rad/s: ~29 °/s; a real MEMS gyro bias is far below
PX4_ACC_OFFSET_SANITY = 3.5  # m/s², ArduPilot's documented bound used for PX4 too
PX4_SCALE_SANITY = (0.8, 1.2)  # as ArduPilot documents; PX4 only needs > 0


def param_range(name: str) -> ParamRange | None:
    """The range the station checks for calibration parameter ``name`` (None: not one)."""
    if _AP_ACC_OFFS.match(name):
        return ParamRange(-3.5, 3.5, "ardupilot", _AP_FILE)
    if _AP_ACC_SCAL.match(name):
        return ParamRange(0.8, 1.2, "ardupilot", _AP_FILE)
    if _AP_GYR_OFFS.match(name):
        g = GYRO_OFFSET_SANITY
        return ParamRange(-g, g, "station", f"ArduPilot documents no range ({_AP_FILE})")
    if _PX4_ACC_OFF.match(name):
        a = PX4_ACC_OFFSET_SANITY
        return ParamRange(-a, a, "station", f"PX4 documents no range ({_PX4_FILE})")
    if _PX4_ACC_SCALE.match(name):
        lo, hi = PX4_SCALE_SANITY
        return ParamRange(lo, hi, "station", f"PX4 documents no range, needs > 0 ({_PX4_FILE})")
    if _PX4_GYRO_OFF.match(name):
        g = GYRO_OFFSET_SANITY
        return ParamRange(-g, g, "station", "PX4 documents no range (sensor_params_gyro0.c)")
    return None


def ranges(names: list[str]) -> dict[str, ParamRange]:
    """``{name: ParamRange}`` of those of ``names`` that have one."""
    out = {}
    for name in names:
        r = param_range(name)
        if r is not None:
            out[name] = r
    return out
