"""The simulated vehicle's ArduPilot / PX4 personalities (drivers/simulated/mavlink_vehicle.py):
the firmware's correction of what it streams (thermal compensation, calibration, board
rotation), its pre-arm checks, boot and commanded reboot, the commands it answers and
how it identifies itself (HEARTBEAT, AUTOPILOT_VERSION, SYS_STATUS)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import all as mav

from drivers.board_rotation import ardupilot_rotation_from_params, px4_rotation_from_params
from drivers.simulated import vehicle_thermal as VT
from drivers.simulated.vehicle_params import _f32

FLIGHT_SW = {"ardupilot": (4, 5, 7), "px4": (1, 15, 2)}
REPLACED_ID_STEP = 65536  # a replaced sensor: another bus address, another id


class VehicleFirmwareMixin:
    """What ArduPilot or PX4 does with its parameters, at boot and on commands."""

    def thermal_correction(self, i: int, sensor: str, temp: np.ndarray) -> np.ndarray:
        """What the firmware subtracts from IMU ``i``'s raw ``sensor`` reading (n, 3) at
        ``temp`` (n,) °C, written out from each firmware's source (independent of
        drivers/thermal_convention.py, which the station uses to make the values).

        ArduPilot AP_InertialSensor_tempcal.cpp ``correct_sensor``: with ENABLE = 1,
        T and CALTEMP constrained to [TMIN, TMAX], ``v -= p(T - 35) - p(CALTEMP - 35)``
        with ``p(x) = (c1 x + c2 x² + c3 x³) / 1e6`` (no CALTEMP term while it is -300).
        PX4 TemperatureCompensation.cpp ``calc_thermal_offsets_3D``: the slot whose
        TC_{A,G}j_ID is the sensor's id, ``X0 + X1 d + X2 d² + X3 d³``, d = constrained
        T - TREF, with TC_A_ENABLE / TC_G_ENABLE = 1.
        """
        temp = np.asarray(temp, float)
        zero = np.zeros((temp.shape[0], 3))
        if self.config.thermal is None:
            return zero
        p = {k: v[0] for k, v in self.params.items()}
        if self.config.flavour == "ardupilot":
            pre = f"INS_TCAL{i + 1}_"
            if int(p[pre + "ENABLE"]) != 1:
                return zero
            kind = "ACC" if sensor == "accelerometer" else "GYR"
            lo, hi = p[pre + "TMIN"], p[pre + "TMAX"]
            c = np.array([[p[f"{pre}{kind}{k}_{a}"] for k in (1, 2, 3)] for a in "XYZ"]) / 1e6

            def poly(tt: np.ndarray) -> np.ndarray:
                x = np.clip(tt, lo, hi)[:, None] - 35.0
                return x * c[:, 0] + x**2 * c[:, 1] + x**3 * c[:, 2]

            out = poly(temp)
            cal = p[f"INS_{kind}{i + 1}_CALTEMP"]
            if cal > -300.0:
                out = out - poly(np.array([cal]))
            return out
        s = "A" if sensor == "accelerometer" else "G"
        if int(p[f"TC_{s}_ENABLE"]) != 1:
            return zero
        dev = self.detected_acc[i] if s == "A" else self.detected_gyro[i]
        slot = next((j for j in range(3) if int(p[f"TC_{s}{j}_ID"]) == dev), None)
        if slot is None:
            return zero
        d = np.clip(temp, p[f"TC_{s}{slot}_TMIN"], p[f"TC_{s}{slot}_TMAX"])[:, None]
        d = d - p[f"TC_{s}{slot}_TREF"]
        x = np.array([[p[f"TC_{s}{slot}_X{k}_{a}"] for k in range(4)] for a in range(3)])
        return x[:, 0] + d * x[:, 1] + d**2 * x[:, 2] + d**3 * x[:, 3]

    def board_rotation(self) -> np.ndarray:
        """(3, 3) the firmware's board rotation now (stored frame → vehicle frame)."""
        with self._lock:
            values = {k: float(v[0]) for k, v in self.params.items()}
        if self.config.flavour == "ardupilot":
            return ardupilot_rotation_from_params(values)
        return px4_rotation_from_params(values)

    def correct(
        self,
        i: int,
        acc: np.ndarray,
        gyro: np.ndarray,
        temp: np.ndarray | None = None,
        ms: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The firmware's correction of raw (n, 3) samples of IMU ``i`` (before the board
        rotation: the calibration is stored in the sensor frame). With ``temp`` (n,) °C its
        thermal compensation comes first (PX4: held as the firmware holds it when the
        boot-clock ``ms`` (n,) of the streamed samples is given)."""
        if temp is not None:
            acc, gyro = self._thermal_correct(i, acc, gyro, np.asarray(temp, float), ms)
        off, scale, goff = self.current_calibration(i)
        if self.config.flavour == "ardupilot":
            return scale * (acc - off), gyro - goff  # a = S ⊙ (a_raw − INS_ACCOFFS)
        return (acc - off) * scale, gyro - goff  # a = (a_raw − CAL_ACCn_OFF) ⊙ SCALE

    def _thermal_correct(
        self, i: int, acc: np.ndarray, gyro: np.ndarray, temp: np.ndarray, ms: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        p = self.params
        if self.config.flavour == "ardupilot":
            on = p[f"INS_TCAL{i + 1}_ENABLE"][0] == 1
        else:
            on = p["TC_A_ENABLE"][0] == 1 or p["TC_G_ENABLE"][0] == 1
        if not on:  # the common case, every tick: no copy of the table
            return acc, gyro
        with self._lock:
            params = {k: v[0] for k, v in p.items() if k.startswith(("INS_", "TC_"))}
        if self.config.flavour == "ardupilot":
            oa, og = VT.ardupilot_offsets(params, i, temp)
        else:
            held = temp if ms is None else self._px4_hold[i].temperatures(ms, temp)
            oa, og = VT.px4_offsets(params, self.detected_acc[i], self.detected_gyro[i], held)
        return acc - oa, gyro - og

    def output(
        self,
        i: int,
        acc: np.ndarray,
        gyro: np.ndarray,
        temp: np.ndarray | None = None,
        ms: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """What the firmware streams for raw samples of IMU ``i``: corrected (thermally
        too, given ``temp``), then rotated into the vehicle frame (v = R @ corrected)."""
        a, g = self.correct(i, acc, gyro, temp, ms)
        r = self.board_rotation()
        if np.array_equal(r, np.eye(3)):
            return a, g
        return a @ r.T, g @ r.T

    def prearm_failures(self) -> list[str]:
        """The STATUSTEXTs the firmware's pre-arm IMU checks would send now."""
        if self.config.flavour == "px4":
            # accelerometerCheck.cpp: the sensor's calibration slot is found by its id
            return [
                f"Preflight Fail: Accel {i} uncalibrated"
                for i in range(self.config.imus)
                if self.px4_slot(i) is None
            ]
        for i in range(self.config.imus):
            off, scale, _ = self.current_calibration(i)
            # AP_InertialSensor::accel_calibrated_ok_all; ins_checks stops at the first
            if not self.acc_id_ok[i] or not np.any(off) or not np.any(scale):
                return ["PreArm: 3D Accel calibration needed"]
        for i in range(self.config.imus, 3):
            n = "" if i == 0 else str(i + 1)
            if self.params[f"INS_ACC{n}_ID"][0]:  # a saved accel that is not there
                return ["PreArm: 3D Accel calibration needed"]
        return []

    def _boot(self) -> None:
        """Come back from a reboot: saved params, restarted clock, ids compared."""
        cfg = self.config
        with self._lock:
            for name, value in self.saved.items():
                self.params[name][0] = value
            self._boot_t = self.device.imu.index / cfg.rate_hz
            self._last_k.clear()
            self._lp_state.clear()
            for hold in self._px4_hold:
                hold.reset()  # PX4 publishes its thermal offsets at the first poll after boot
            for i in sorted(self._replaced):
                self.detected_acc[i] += REPLACED_ID_STEP
                self.detected_gyro[i] += REPLACED_ID_STEP
            self._replaced.clear()
            if cfg.flavour == "ardupilot":
                for i in range(cfg.imus):
                    n = "" if i == 0 else str(i + 1)
                    # register_accel: the saved id must be the detected one, else the accel
                    # needs calibrating; the param then holds the detected id (not saved)
                    self.acc_id_ok[i] = int(self.saved[f"INS_ACC{n}_ID"]) == self.detected_acc[i]
                    self.params[f"INS_ACC{n}_ID"][0] = float(self.detected_acc[i])
                    self.params[f"INS_GYR{n}_ID"][0] = float(self.detected_gyro[i])
                if int(self.params["AHRS_ORIENTATION"][0]) == 100:
                    # AP_AHRS.cpp: ROTATION_CUSTOM_OLD → ROTATION_CUSTOM_1 (AHRS_CUSTOM_* copied)
                    for old, new in zip(
                        ("AHRS_CUSTOM_ROLL", "AHRS_CUSTOM_PIT", "AHRS_CUSTOM_YAW"),
                        ("CUST_ROT1_ROLL", "CUST_ROT1_PITCH", "CUST_ROT1_YAW"),
                        strict=True,
                    ):
                        self.params[new][0] = self.saved[new] = self.params[old][0]
                    self.params["AHRS_ORIENTATION"][0] = self.saved["AHRS_ORIENTATION"] = 101.0
                if self.params["INS_GYR_CAL"][0] == 1:
                    for i, intr in enumerate(self.intrinsics):
                        for name, b in zip(self._cal_names(i)[2], intr.gyro_bias, strict=True):
                            self.params[name][0] = self.saved[name] = _f32(
                                -b + float(self.rng.normal(0, 0.0005))
                            )
            self.boots += 1

    def _reboot_step(self, now: float) -> bool:
        """Advance a commanded reboot; True while the vehicle is down (link dropped)."""
        if self._reboot_at is not None and now >= self._reboot_at:
            self._reboot_at = None
            self._down_until = (
                float("inf") if self.config.reboot_hangs else now + self.config.reboot_s
            )
        if self._down_until is None:
            return False
        if now < self._down_until:
            return True
        self._down_until = None
        self._boot()
        return False

    def _command(self, msg: Any) -> list[bytes]:
        cmd = int(msg.command)
        result, out = mav.MAV_RESULT_ACCEPTED, []
        if cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval = int(msg.param1), float(msg.param2)
            if not self._supported(msg_id):
                result = mav.MAV_RESULT_UNSUPPORTED
            else:
                if interval < 0:
                    self.intervals[msg_id] = None
                else:
                    fastest = 1e6 / self.config.rate_hz
                    self.intervals[msg_id] = max(interval or fastest, fastest)
                self._last_k.pop(msg_id, None)
        elif cmd in (mav.MAV_CMD_REQUEST_MESSAGE, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            if cmd == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES or int(msg.param1) == (
                mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION
            ):
                out.append(self._pack(self._autopilot_version()))
            elif int(msg.param1) == mav.MAVLINK_MSG_ID_SYS_STATUS:
                out.append(self._pack(self._sys_status()))
            else:
                result = mav.MAV_RESULT_UNSUPPORTED
        elif cmd == mav.MAV_CMD_PREFLIGHT_STORAGE:
            self.saves += 1
        elif cmd == mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            if int(msg.param1) == 1:
                self._reboot_at = time.monotonic() + 0.05  # after the ACK has gone out
            else:
                result = mav.MAV_RESULT_UNSUPPORTED
        elif cmd == mav.MAV_CMD_RUN_PREARM_CHECKS:
            self.prearm_requests += 1
            for text in self.prearm_failures():
                out.append(
                    self._pack(
                        mav.MAVLink_statustext_message(
                            mav.MAV_SEVERITY_CRITICAL, text.encode()[:50]
                        )
                    )
                )
        else:
            result = mav.MAV_RESULT_UNSUPPORTED
        out.append(self._pack(mav.MAVLink_command_ack_message(cmd, result)))
        return out

    def _autopilot_version(self) -> Any:
        major, minor, patch = FLIGHT_SW[self.config.flavour]
        version = (major << 24) | (minor << 16) | (patch << 8) | 255
        uid_rng = np.random.default_rng(self.config.seed + 1000)
        uid2 = [int(b) for b in uid_rng.integers(0, 256, 12)] + [0] * 6
        uid = int.from_bytes(bytes(uid2[:8]), "little")
        caps = mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        caps |= (
            mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            if self.config.flavour == "ardupilot"
            else mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        )
        return mav.MAVLink_autopilot_version_message(
            caps, version, 0, 0, 0x0009, [0] * 8, [0] * 8, [0] * 8, 0x1209, 0x5741, uid, uid2
        )

    def _sys_status(self) -> Any:
        """SYS_STATUS with the pre-arm verdict in its health bits (ArduPilot GCS_Common.cpp
        / PX4 SYS_STATUS stream: MAV_SYS_STATUS_PREARM_CHECK set when the checks pass)."""
        imu = mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        present = imu | mav.MAV_SYS_STATUS_PREARM_CHECK
        checks = self.config.flavour == "px4" or bool(self.params["ARMING_CHECK"][0])
        enabled = present if checks else imu  # GCS.cpp: enabled when arming checks are
        health = imu | (0 if self.prearm_failures() else mav.MAV_SYS_STATUS_PREARM_CHECK)
        return mav.MAVLink_sys_status_message(
            present, enabled, health, 100, 12600, -1, -1, 0, 0, 0, 0, 0, 0
        )

    def _heartbeat(self) -> Any:
        autopilot = (
            mav.MAV_AUTOPILOT_ARDUPILOTMEGA
            if self.config.flavour == "ardupilot"
            else mav.MAV_AUTOPILOT_PX4
        )
        return mav.MAVLink_heartbeat_message(
            mav.MAV_TYPE_QUADROTOR, autopilot, 0, 0, mav.MAV_STATE_STANDBY, 3
        )
