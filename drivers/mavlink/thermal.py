"""Un-applying a flight controller's thermal compensation from the samples it streams.

Which streamed messages are after the thermal correction (firmware source):

* ArduPilot (libraries/AP_InertialSensor/AP_InertialSensor_Backend.cpp,
  ``_rotate_and_correct_accel`` / ``_rotate_and_correct_gyro``): every published
  sample goes through ``tcal(instance).correct_accel(get_temperature(instance),
  caltemp_accel(instance), accel)`` (AP_InertialSensor_tempcal.cpp, only when
  ``INS_TCALn_ENABLE`` = 1), then the offsets and scales, then the board rotation.
  HIGHRES_IMU, SCALED_IMU* and RAW_IMU all carry ``get_accel(instance)`` /
  ``get_gyro(instance)``, so all of them are thermally corrected. SCALED_IMU* /
  RAW_IMU carry ``get_temperature(instance)`` — the temperature the correction used —
  while HIGHRES_IMU carries the barometer's: the driver un-applies from SCALED_IMU*
  (or RAW_IMU), and streams them instead of HIGHRES_IMU when the compensation is on.
* PX4 (src/modules/sensors/vehicle_imu/VehicleIMU.cpp ``Publish``:
  ``_accel_calibration.SensorCorrectionsUpdate()`` then ``Correct()``;
  src/lib/sensor_calibration/Accelerometer.cpp ``SensorCorrectionsUpdate`` takes the
  ``sensor_correction`` offset of the sensor's device id; Accelerometer.hpp
  ``Correct``: ``R ((data - thermal_offset - offset) ⊙ scale)``): vehicle_imu, and so
  SCALED_IMU* and HIGHRES_IMU, are thermally corrected. The thermal offset is *held*:
  src/modules/temperature_compensation/TemperatureCompensationModule.cpp runs at 1 Hz
  (``ScheduleOnInterval(1_s)``) and publishes ``sensor_correction`` only when
  ``update_offsets_accel`` / ``_gyro`` (TemperatureCompensation.cpp) return 2, i.e. the
  sensor temperature moved more than 1 °C from the last published one; a parameter
  change (``parameters_update`` → ``reset_temperature``) publishes at the next poll.

What the driver does: both firmwares subtract the thermal offset right before the CAL
offset, so after the CAL correction is un-applied (drivers/mavlink/convention.py) the
thermal offset of :func:`drivers.thermal_convention.thermal_offset` at the streamed
temperature is added back. PX4's hold is modelled per IMU: checks at each whole second
of the vehicle's boot clock (the module's real phase is unknown; the simulated vehicle
checks there) and the first sample seen. Limits: PX4 publishes the offsets of *every*
sensor whenever one of them moves 1 °C, and its check phase is unknown, so on a real PX4
the held offset may differ by up to |d offset / dT| × 1 °C for about a second after
each update; a SCALED_IMU temperature of 0 (not sent) holds the last one.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from drivers.thermal_convention import ARDUPILOT_CALTEMP_UNSET, ardupilot_names, thermal_offset

#: TemperatureCompensation.cpp update_offsets_*: a new publication beyond this change, °C
PX4_HYSTERESIS_C = 1.0
#: TemperatureCompensationModule.cpp init: ScheduleOnInterval(1_s)
PX4_POLL_S = 1.0
PX4_TC_SLOTS = 4  # temp_comp_params_accel_0..3.yaml


def ardupilot_enable_name(instance: int) -> str:
    return f"INS_TCAL{instance + 1}_ENABLE"


def ardupilot_read_names(instance: int) -> list[str]:
    """Everything ArduPilot's correction of IMU ``instance`` (0-based) uses."""
    n = instance + 1
    return [*ardupilot_names(n), f"INS_ACC{n}_CALTEMP", f"INS_GYR{n}_CALTEMP"]


def px4_slot_names(kind: str, slot: int) -> list[str]:
    """TC_A{slot}_* / TC_G{slot}_* coefficient and range names (``kind`` ``A`` | ``G``)."""
    names = [f"TC_{kind}{slot}_X{k}_{i}" for i in range(3) for k in range(4)]
    return names + [f"TC_{kind}{slot}_{n}" for n in ("TREF", "TMIN", "TMAX")]


def px4_id_names() -> list[str]:
    return [f"TC_{k}{j}_ID" for k in ("A", "G") for j in range(PX4_TC_SLOTS)]


def px4_slot_of(params: Mapping[str, float | None], kind: str, device_id: int | None) -> int | None:
    """The TC slot whose TC_{kind}j_ID is the sensor's device id (TemperatureCompensation.cpp
    ``set_sensor_id``); None: no slot, no compensation for that sensor."""
    if not device_id:
        return None
    for j in range(PX4_TC_SLOTS):
        value = params.get(f"TC_{kind}{j}_ID")
        if value is not None and int(value) == int(device_id):
            return j
    return None


@dataclass
class ThermalUncorrection:
    """The thermal offsets one IMU's firmware subtracted, to add them back.

    ``firmware`` ``ardupilot`` (``index`` = INS_TCAL n, 1..3) or ``px4`` (``index`` /
    ``gyro_index`` = the TC_A / TC_G slot, None = that sensor is not compensated).
    ``params``: the values read from the vehicle.
    """

    firmware: str
    params: dict[str, float]
    index: int | None
    gyro_index: int | None = None
    cal_temp_accel: float | None = None
    cal_temp_gyro: float | None = None
    _held: float | None = field(default=None, repr=False)  # PX4: last published temperature
    _last_sec: int | None = field(default=None, repr=False)  # PX4: last poll's whole second
    _last_temp: float | None = field(default=None, repr=False)

    @property
    def active(self) -> bool:
        if self.firmware == "ardupilot":
            return int(self.params.get(f"INS_TCAL{self.index}_ENABLE", 0)) == 1
        on_a = int(self.params.get("TC_A_ENABLE", 0)) == 1 and self.index is not None
        on_g = int(self.params.get("TC_G_ENABLE", 0)) == 1 and self.gyro_index is not None
        return on_a or on_g

    def offsets(
        self, boot_s: np.ndarray, temp: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """(accel, gyro) offsets (n, 3) the firmware subtracted from the samples at vehicle
        boot time ``boot_s`` (n,) s with streamed temperature ``temp`` (n,) °C (NaN = not
        sent: the last one is held). None when nothing can be said (no temperature yet)."""
        n = len(boot_s)
        temp = self._filled(temp, n)
        if temp is None:
            return None
        if self.firmware == "px4":
            temp = self._px4_held(np.asarray(boot_s, float), temp)
        # a batch holds few distinct temperatures (c°C steps, PX4's hold): evaluate those
        uniq, inv = np.unique(temp, return_inverse=True)
        zeros = np.zeros((uniq.size, 3))
        if self.firmware == "ardupilot":
            acc = thermal_offset(
                "ardupilot", self.params, self.index, "accelerometer", uniq,
                cal_temp=self.cal_temp_accel,
            )  # fmt: skip
            gyr = thermal_offset(
                "ardupilot", self.params, self.index, "gyroscope", uniq,
                cal_temp=self.cal_temp_gyro,
            )  # fmt: skip
        else:
            acc = (
                zeros
                if self.index is None
                else thermal_offset("px4", self.params, self.index, "accelerometer", uniq)
            )
            gyr = (
                zeros
                if self.gyro_index is None
                else thermal_offset("px4", self.params, self.gyro_index, "gyroscope", uniq)
            )
        return acc[inv.reshape(-1)], gyr[inv.reshape(-1)]

    def _filled(self, temp: np.ndarray | None, n: int) -> np.ndarray | None:
        """Temperatures with NaN (field 0, not sent) replaced by the last one before."""
        if temp is None:
            if self._last_temp is None:
                return None
            return np.full(n, self._last_temp)
        temp = np.asarray(temp, float).copy()
        good = np.isfinite(temp)
        if not good.any():
            return None if self._last_temp is None else np.full(n, self._last_temp)
        idx = np.where(good, np.arange(n), -1)
        np.maximum.accumulate(idx, out=idx)
        first = temp[np.argmax(good)] if self._last_temp is None else self._last_temp
        temp = np.where(idx >= 0, temp[np.maximum(idx, 0)], first)
        self._last_temp = float(temp[-1])
        return temp

    def _px4_held(self, boot_s: np.ndarray, temp: np.ndarray) -> np.ndarray:
        """The temperature of the offsets in force at each sample (module docstring): a
        poll at each whole second publishes when the temperature moved > 1 °C."""
        n = temp.shape[0]
        sec = np.floor(boot_s / PX4_POLL_S + 1e-9).astype(np.int64)
        prev = np.concatenate([[self._last_sec if self._last_sec is not None else -1], sec[:-1]])
        polls = np.flatnonzero(sec != prev)
        if self._held is None and n:
            self._held = float(temp[0])  # joined mid-stream: assume it was just published
        out = np.empty(n)
        start, held = 0, float(self._held)
        for i in polls.tolist():  # at most one per second of data
            out[start:i] = held
            if abs(temp[i] - held) > PX4_HYSTERESIS_C:
                held = float(temp[i])
            start = i
        out[start:] = held
        self._held = held
        self._last_sec = int(sec[-1]) if n else self._last_sec
        return out


def ardupilot_uncorrection(
    instance: int, values: Mapping[str, float | None]
) -> ThermalUncorrection | None:
    """IMU ``instance``'s (0-based) thermal correction from its read values; None: off."""
    n = instance + 1
    if int(values.get(f"INS_TCAL{n}_ENABLE") or 0) != 1:
        return None
    params = {k: float(v) for k, v in values.items() if v is not None}
    caltemps = []
    for kind in ("ACC", "GYR"):
        v = values.get(f"INS_{kind}{n}_CALTEMP")
        caltemps.append(None if v is None or v <= ARDUPILOT_CALTEMP_UNSET else float(v))
    return ThermalUncorrection("ardupilot", params, n, None, caltemps[0], caltemps[1])


def px4_uncorrection(
    accel_id: int | None, gyro_id: int | None, values: Mapping[str, float | None]
) -> ThermalUncorrection | None:
    """An IMU's thermal correction from TC_* values (the slots found by device id)."""
    on_a = int(values.get("TC_A_ENABLE") or 0) == 1
    on_g = int(values.get("TC_G_ENABLE") or 0) == 1
    slot_a = px4_slot_of(values, "A", accel_id) if on_a else None
    slot_g = px4_slot_of(values, "G", gyro_id) if on_g else None
    if slot_a is None and slot_g is None:
        return None
    params = {k: float(v) for k, v in values.items() if v is not None}
    return ThermalUncorrection("px4", params, slot_a, slot_g)


__all__ = [
    "PX4_HYSTERESIS_C",
    "ThermalUncorrection",
    "ardupilot_enable_name",
    "ardupilot_read_names",
    "ardupilot_uncorrection",
    "px4_id_names",
    "px4_slot_names",
    "px4_slot_of",
    "px4_uncorrection",
]
