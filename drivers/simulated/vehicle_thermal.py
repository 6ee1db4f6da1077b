"""The simulated vehicle's thermal compensation: what ArduPilot / PX4 subtract by temperature.

Written out from the firmware's source, independently of the driver's un-correction
(drivers/mavlink/thermal.py) so that the tests compare two readings of the source:

* ArduPilot (libraries/AP_InertialSensor/AP_InertialSensor_tempcal.cpp
  ``correct_sensor``, called by AP_InertialSensor_Backend.cpp before the offsets):
  with ``INS_TCALn_ENABLE`` = 1, ``v -= P(T) - P(CALTEMP)`` where ``P(T) = Σ_k
  (INS_TCALn_ACCk_* / 1e6) x^k``, k = 1..3, ``x = clamp(T, TMIN, TMAX) - 35`` and the
  CALTEMP term only when ``INS_ACCn_CALTEMP`` / ``INS_GYRn_CALTEMP`` is set (> -300).
  Per sample, at the IMU's temperature (the one SCALED_IMU* carries).
* PX4 (src/modules/temperature_compensation/TemperatureCompensation.cpp
  ``calc_thermal_offsets_3D``, TemperatureCompensationModule.cpp): with TC_A_ENABLE /
  TC_G_ENABLE = 1 and a slot j whose TC_A{j}_ID / TC_G{j}_ID is the sensor's id,
  ``offset = X0 + X1 d + X2 d² + X3 d³``, ``d = clamp(T, TMIN, TMAX) - TREF``,
  subtracted with the CAL offset (src/lib/sensor_calibration/Accelerometer.hpp
  ``Correct``). The offset is *held*: a poll at every whole second of the boot clock
  recomputes it and publishes only when the temperature moved more than 1 °C from the
  last published one (``update_offsets_accel``); boot and a TC parameter change publish
  at the next poll (``reset_temperature``). Simplification: each IMU's hold is its own
  (the firmware publishes every sensor's offsets when any one moves 1 °C).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

AP_TEMP_REFERENCE = 35.0  # AP_InertialSensor_tempcal.cpp TEMP_REFERENCE
AP_SCALE = 1e-6  # INV_SCALE_FACTOR
AP_CALTEMP_UNSET = -300.0
PX4_SLOTS = 4  # temp_comp_params_accel_0..3.yaml
PX4_STEP_C = 1.0


def thermal_param_table(flavour: str, int8: int, int32: int, real32: int) -> dict[str, tuple]:
    """The thermal parameters the firmware has, off (name → (value, type))."""
    out: dict[str, tuple] = {}
    if flavour == "ardupilot":
        for n in (1, 2, 3):
            p = f"INS_TCAL{n}_"
            out[p + "ENABLE"] = (0, int8)
            out[p + "TMIN"] = (0.0, real32)
            out[p + "TMAX"] = (70.0, real32)
            for kind in ("ACC", "GYR"):
                for k in (1, 2, 3):
                    for a in "XYZ":
                        out[f"{p}{kind}{k}_{a}"] = (0.0, real32)
            out[f"INS_ACC{n}_CALTEMP"] = (AP_CALTEMP_UNSET, real32)
            out[f"INS_GYR{n}_CALTEMP"] = (AP_CALTEMP_UNSET, real32)
        return out
    for s in ("A", "G"):
        for j in range(PX4_SLOTS):
            out[f"TC_{s}{j}_ID"] = (0, int32)
            for k in range(4):
                for i in range(3):
                    out[f"TC_{s}{j}_X{k}_{i}"] = (0.0, real32)
            # temp_comp_params_accel_0.yaml defaults
            out[f"TC_{s}{j}_TREF"] = (25.0, real32)
            out[f"TC_{s}{j}_TMIN"] = (0.0, real32)
            out[f"TC_{s}{j}_TMAX"] = (100.0, real32)
    return out


def _value(params: Mapping[str, Any], name: str, default: float = 0.0) -> float:
    v = params.get(name)
    if v is None:
        return default
    return float(v[0] if isinstance(v, list | tuple) else v)


def ardupilot_offsets(
    params: Mapping[str, Any], imu: int, temp: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(accel, gyro) (n, 3) ArduPilot subtracts from IMU ``imu`` (0-based) at ``temp``."""
    n = imu + 1
    p = f"INS_TCAL{n}_"
    zeros = np.zeros((len(temp), 3))
    if int(_value(params, p + "ENABLE")) != 1:
        return zeros, zeros.copy()
    lo, hi = _value(params, p + "TMIN"), _value(params, p + "TMAX")
    out = []
    for kind in ("ACC", "GYR"):
        c = np.array(
            [[_value(params, f"{p}{kind}{k}_{a}") * AP_SCALE for k in (1, 2, 3)] for a in "XYZ"]
        )  # (3 axes, 3 orders)

        def poly(tt: np.ndarray, c: np.ndarray = c) -> np.ndarray:
            x = np.clip(np.asarray(tt, float), lo, hi)[:, None] - AP_TEMP_REFERENCE
            return x * c[:, 0] + x**2 * c[:, 1] + x**3 * c[:, 2]

        v = poly(temp)
        caltemp = _value(params, f"INS_{kind}{n}_CALTEMP", AP_CALTEMP_UNSET)
        if caltemp > AP_CALTEMP_UNSET:
            v = v - poly(np.array([caltemp]))
        out.append(v)
    return out[0], out[1]


def px4_slot(params: Mapping[str, Any], kind: str, device_id: int) -> int | None:
    for j in range(PX4_SLOTS):
        if int(_value(params, f"TC_{kind}{j}_ID")) == int(device_id) and device_id:
            return j
    return None


def px4_offset(params: Mapping[str, Any], kind: str, slot: int, temp: np.ndarray) -> np.ndarray:
    """PX4's offset (n, 3) of TC slot ``slot`` (``kind`` A | G) at ``temp`` (no hold)."""
    p = f"TC_{kind}{slot}_"
    d = np.clip(temp, _value(params, p + "TMIN"), _value(params, p + "TMAX")) - _value(
        params, p + "TREF"
    )
    c = np.array([[_value(params, f"{p}X{k}_{i}") for k in range(4)] for i in range(3)])
    d = np.asarray(d, float)[:, None]
    return c[:, 0] + c[:, 1] * d + c[:, 2] * d**2 + c[:, 3] * d**3


class Px4Hold:
    """PX4's held thermal offset temperature of one IMU (module docstring)."""

    def __init__(self) -> None:
        self.held: float | None = None  # None: publish at the next poll
        self.last_sec: int | None = None

    def reset(self) -> None:
        self.held = None

    def temperatures(self, ms: np.ndarray, temp: np.ndarray) -> np.ndarray:
        """The temperature whose offsets are in force at each sample (boot clock ``ms``)."""
        n = len(temp)
        sec = np.asarray(ms, np.int64) // 1000
        prev = np.concatenate([[-1 if self.last_sec is None else self.last_sec], sec[:-1]])
        polls = np.flatnonzero(sec != prev).tolist()
        out = np.empty(n)
        start = 0
        held = self.held
        for i in polls:  # one per second of samples
            out[start:i] = np.nan if held is None else held
            if held is None or abs(float(temp[i]) - held) > PX4_STEP_C:
                held = float(temp[i])
            start = i
        out[start:] = np.nan if held is None else held
        self.held = held
        if n:
            self.last_sec = int(sec[-1])
        # before the first poll after boot nothing was published: no offset yet
        return out


def px4_offsets(
    params: Mapping[str, Any],
    acc_id: int,
    gyro_id: int,
    held_temp: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(accel, gyro) (n, 3) PX4 subtracts at the held temperatures (NaN: none yet)."""
    zeros = np.zeros((len(held_temp), 3))
    out = []
    for kind, dev in (("A", acc_id), ("G", gyro_id)):
        slot = px4_slot(params, kind, dev)
        if int(_value(params, f"TC_{kind}_ENABLE")) != 1 or slot is None:
            out.append(zeros.copy())
            continue
        known = np.isfinite(held_temp)
        v = zeros.copy()
        if known.any():
            v[known] = px4_offset(params, kind, slot, held_temp[known])
        out.append(v)
    return out[0], out[1]
