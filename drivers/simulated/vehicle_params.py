"""The simulated vehicle's parameter table (drivers/simulated/mavlink_vehicle.py): the
ArduPilot or PX4 table it boots with, the calibration it holds per IMU, and the PARAM
protocol on it (ArduPilot encodes ints as C-cast floats, PX4 bytewise; every set value
is saved; no range check, as neither firmware has one)."""

from __future__ import annotations

import struct
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import all as mav

from drivers.simulated import vehicle_thermal as VT
from drivers.simulated.physics import ImuIntrinsics

REAL32, INT8, INT16, INT32 = (
    mav.MAV_PARAM_TYPE_REAL32,
    mav.MAV_PARAM_TYPE_INT8,
    mav.MAV_PARAM_TYPE_INT16,
    mav.MAV_PARAM_TYPE_INT32,
)
PX4_ACC_IDS = (1310988, 1442060, 2621450)  # device ids of the simulated IMUs
PX4_GYRO_IDS = (2490380, 2621452, 3342346)
AP_ACC_IDS = (2753028, 2753284, 2753540)  # ArduPilot INS_ACCn_ID of the simulated IMUs
AP_GYRO_IDS = (2752772, 2753028, 2753284)


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


class VehicleParamsMixin:
    """The parameter table and PARAM_* requests."""

    def _build_params(self) -> None:
        cfg, p, rng = self.config, self.params, self.rng
        if cfg.flavour == "ardupilot":
            self.detected_acc = [AP_ACC_IDS[i] for i in range(cfg.imus)]
            self.detected_gyro = [AP_GYRO_IDS[i] for i in range(cfg.imus)]
            for i in range(3):  # the firmware has the params of 3 IMUs, sensors or not
                n = "" if i == 0 else str(i + 1)
                if i < cfg.imus:
                    off, scale, goff = self._previous_calibration(self.intrinsics[i])
                else:
                    off, scale, goff = np.zeros(3), np.ones(3), np.zeros(3)
                for k, axis in enumerate("XYZ"):
                    p[f"INS_ACC{n}OFFS_{axis}"] = [_f32(off[k]), REAL32]
                for k, axis in enumerate("XYZ"):
                    p[f"INS_ACC{n}SCAL_{axis}"] = [_f32(scale[k]), REAL32]
                for k, axis in enumerate("XYZ"):
                    p[f"INS_GYR{n}OFFS_{axis}" if n else f"INS_GYROFFS_{axis}"] = [
                        _f32(goff[k]),
                        REAL32,
                    ]
                present = i < cfg.imus
                p[f"INS_ACC{n}_ID"] = [float(AP_ACC_IDS[i] if present else 0), INT32]
                p[f"INS_GYR{n}_ID"] = [float(AP_GYRO_IDS[i] if present else 0), INT32]
            roll, pitch, yaw = cfg.custom_rpy
            extras = {
                "AHRS_ORIENTATION": (cfg.board_rotation, INT8),
                "AHRS_CUSTOM_ROLL": (roll, REAL32),  # firmware before Nov 2021 (value 100)
                "AHRS_CUSTOM_PIT": (pitch, REAL32),
                "AHRS_CUSTOM_YAW": (yaw, REAL32),
                "CUST_ROT_ENABLE": (1 if cfg.board_rotation in (101, 102) else 0, INT8),
                "CUST_ROT1_ROLL": (roll, REAL32),
                "CUST_ROT1_PITCH": (pitch, REAL32),
                "CUST_ROT1_YAW": (yaw, REAL32),
                "CUST_ROT2_ROLL": (0.0, REAL32),
                "CUST_ROT2_PITCH": (0.0, REAL32),
                "CUST_ROT2_YAW": (0.0, REAL32),
                "INS_GYR_CAL": (1, INT8),
                "INS_ACC_BODYFIX": (2, INT8),
                "INS_USE": (1, INT8),
                "INS_GYRO_FILTER": (20, INT16),
                "INS_ACCEL_FILTER": (20, INT16),
                "SYSID_THISMAV": (cfg.sysid, INT16),
                "SR0_RAW_SENS": (10, INT16),
                "ARMING_CHECK": (1, INT32),
                "ARMING_ACCTHRESH": (0.75, REAL32),
                "LOG_BITMASK": (176126, INT32),
                "BATT_CAPACITY": (3300, INT32),
                "FRAME_CLASS": (1, INT8),
                "ATC_RAT_RLL_P": (0.135, REAL32),
                "ATC_RAT_RLL_I": (0.135, REAL32),
                "ATC_RAT_PIT_P": (0.135, REAL32),
                "ATC_RAT_YAW_P": (0.18, REAL32),
                "ATC_ACCEL_R_MAX": (110000.0, REAL32),
            }
            slot_of = list(range(cfg.imus))
        else:
            self.detected_acc = [PX4_ACC_IDS[i] for i in range(cfg.imus)]
            self.detected_gyro = [PX4_GYRO_IDS[i] for i in range(cfg.imus)]
            slot_of = list(range(cfg.imus))
            if cfg.px4_swap_slots and cfg.imus >= 2:
                slot_of[0], slot_of[1] = 1, 0
            for s in range(4):
                p[f"CAL_ACC{s}_ID"] = [0.0, INT32]
                p[f"CAL_GYRO{s}_ID"] = [0.0, INT32]
                for axis in "XYZ":
                    p[f"CAL_ACC{s}_{axis}OFF"] = [0.0, REAL32]
                    p[f"CAL_ACC{s}_{axis}SCALE"] = [1.0, REAL32]
                    p[f"CAL_GYRO{s}_{axis}OFF"] = [0.0, REAL32]
                p[f"CAL_ACC{s}_PRIO"] = [50.0, INT32]
                p[f"CAL_ACC{s}_ROT"] = [-1.0, INT32]
            for i, intr in enumerate(self.intrinsics):
                s = slot_of[i]
                off, scale, goff = self._previous_calibration(intr)
                p[f"CAL_ACC{s}_ID"][0] = float(PX4_ACC_IDS[i])
                p[f"CAL_GYRO{s}_ID"][0] = float(PX4_GYRO_IDS[i])
                for k, axis in enumerate("XYZ"):
                    p[f"CAL_ACC{s}_{axis}OFF"][0] = _f32(off[k])
                    p[f"CAL_ACC{s}_{axis}SCALE"][0] = _f32(scale[k])
                    p[f"CAL_GYRO{s}_{axis}OFF"][0] = _f32(goff[k])
            tx, ty, tz = cfg.board_trims
            extras = {
                "SENS_BOARD_ROT": (cfg.board_rotation, INT32),
                "SENS_BOARD_X_OFF": (tx, REAL32),
                "SENS_BOARD_Y_OFF": (ty, REAL32),
                "SENS_BOARD_Z_OFF": (tz, REAL32),
                "SENS_IMU_MODE": (1, INT32),
                "SENS_IMU_AUTOCAL": (1, INT32),
                "TC_A_ENABLE": (0, INT32),
                "TC_G_ENABLE": (0, INT32),
                "SYS_AUTOSTART": (4001, INT32),
                "MAV_SYS_ID": (cfg.sysid, INT32),
                "IMU_GYRO_CUTOFF": (40.0, REAL32),
                "MC_ROLLRATE_P": (0.15, REAL32),
                "COM_ARM_IMU_ACC": (0.7, REAL32),
            }
        self.slot_of = slot_of
        # thermal compensation (off; drivers/simulated/vehicle_thermal.py)
        extras.update(VT.thermal_param_table(cfg.flavour, INT8, INT32, REAL32))
        for name, (value, ptype) in extras.items():
            p[name] = [_f32(value) if ptype == REAL32 else float(value), ptype]
        # a realistic table is long: fillers so PARAM_REQUEST_LIST has work to do
        for k in range(60):
            p[f"SIM_FILL_{k:02d}"] = [_f32(float(rng.normal())), REAL32]

    def _previous_calibration(self, intr: ImuIntrinsics) -> tuple[np.ndarray, ...]:
        """Parameter values of an earlier, slightly imperfect calibration (or factory ones)."""
        if self.config.fresh:
            return np.zeros(3), np.ones(3), np.zeros(3)
        rng = self.rng
        # truth: a = T K (raw + b) → the firmware's best is offset ≈ −b, scale ≈ diag(K)
        off = np.clip(-intr.acc_bias + rng.normal(0, 0.03, 3), -3.4, 3.4)
        scale = np.clip(intr.acc_scale * (1 + rng.normal(0, 0.003, 3)), 0.81, 1.19)
        goff = -intr.gyro_bias + rng.normal(0, 0.002, 3)
        return off, scale, goff

    def px4_slot(self, i: int) -> int | None:
        """PX4: the slot whose CAL_ACCn_ID holds IMU ``i``'s detected id (None: none)."""
        for slot in range(4):
            if int(self.params[f"CAL_ACC{slot}_ID"][0]) == self.detected_acc[i]:
                return slot
        return None

    def _cal_names(self, i: int) -> tuple[list[str], list[str], list[str]]:
        if self.config.flavour == "ardupilot":
            n = "" if i == 0 else str(i + 1)
            gyr = [f"INS_GYR{n}OFFS_{a}" if n else f"INS_GYROFFS_{a}" for a in "XYZ"]
            return (
                [f"INS_ACC{n}OFFS_{a}" for a in "XYZ"],
                [f"INS_ACC{n}SCAL_{a}" for a in "XYZ"],
                gyr,
            )
        s = self.px4_slot(i)
        s = self.slot_of[i] if s is None else s
        return (
            [f"CAL_ACC{s}_{a}OFF" for a in "XYZ"],
            [f"CAL_ACC{s}_{a}SCALE" for a in "XYZ"],
            [f"CAL_GYRO{s}_{a}OFF" for a in "XYZ"],
        )

    def current_calibration(self, i: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(accel offset, accel scale, gyro offset) the firmware applies to IMU ``i`` now
        (PX4: the slot holding its id; identity when none does)."""
        if self.config.flavour == "px4" and self.px4_slot(i) is None:
            return np.zeros(3), np.ones(3), np.zeros(3)
        names = self._cal_names(i)
        with self._lock:
            return tuple(np.array([self.params[k][0] for k in group]) for group in names)  # type: ignore[return-value]

    def _wire_value(self, value: float, ptype: int) -> float:
        if ptype != REAL32 and self.config.flavour == "px4":
            # PX4: the int32's bytes in the float field
            return struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return float(value)  # ArduPilot: (float)int_value

    def _param_value(self, name: str) -> bytes:
        with self._lock:
            value, ptype = self.params[name]
        return self._pack(
            mav.MAVLink_param_value_message(
                name.encode(),
                self._wire_value(value, ptype),
                ptype,
                len(self._names),
                self._names.index(name),
            )
        )

    def _param_set(self, msg: Any) -> list[bytes]:
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
        self.param_set_requests += 1
        if name not in self.params or name in self.config.drop_param_set:
            return []  # unknown params get no answer; dropped ones vanish
        self.param_sets += 1
        _value, ptype = self.params[name]
        if ptype == REAL32:
            new = _f32(float(msg.param_value))
        elif self.config.flavour == "px4":
            buf = bytes(msg.get_msgbuf())
            head = 10 if buf[0] == 0xFD else 6
            new = float(struct.unpack("<i", buf[head : head + 4].ljust(4, b"\0"))[0])
        else:
            new = float(round(msg.param_value))
        reason = self.config.refuse.get(name)  # no range check: neither firmware has one
        if reason:
            text = reason[:50].encode()
            return [
                self._pack(mav.MAVLink_statustext_message(mav.MAV_SEVERITY_WARNING, text)),
                self._param_value(name),  # the old value, unchanged
            ]
        if name in self.config.clamp:  # a firmware that silently limits the value
            lo, hi = self.config.clamp[name]
            new = _f32(min(max(new, lo), hi))
        with self._lock:
            self.params[name][0] = new
            self.saved[name] = new  # both firmwares store a parameter when it is set
        if name.startswith("TC_"):
            for hold in self._px4_hold:
                hold.reset()  # TemperatureCompensation.cpp: parameters_update → reset_temperature
        return [self._param_value(name)]
