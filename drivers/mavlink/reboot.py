"""Reboot and pre-arm checks of the MAVLink driver (drivers/mavlink/driver.py)."""

from __future__ import annotations

import time
from typing import Any

from pymavlink.dialects.v20 import all as dialect

from drivers.base import DeviceInfo
from drivers.errors import DeviceTimeout, DriverError, WriteRefused

MAV = dialect
PREARM_TEXT_S = 1.5  # s to collect the STATUSTEXT replies to MAV_CMD_RUN_PREARM_CHECKS
#: STATUSTEXT prefixes of a failed check (ArduPilot AP_Arming check_failed: "PreArm: ";
#: PX4 commander HealthAndArmingChecks mavlink_log_critical: "Preflight Fail: ")
CHECK_PREFIXES = ("PreArm:", "Arm:", "Preflight Fail:")
#: texts of the checks about the IMU calibration (AP_Arming.cpp ins_checks; PX4
#: HealthAndArmingChecks/checks/accelerometerCheck.cpp, imuConsistencyCheck.cpp)
IMU_CHECK_WORDS = ("accel", "gyro", "imu")


class RebootMixin:
    """Reboot the vehicle and ask its pre-arm verdict."""

    def reboot(self, timeout_s: float = 60.0) -> DeviceInfo:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (param1 = 1: reboot the autopilot), wait for
        the link to drop (TCP/serial closed, or ``REBOOT_SILENCE_S`` s without a byte),
        reconnect (TCP/serial reopened; UDP: listen again until it speaks), identify it
        again and restart streaming if it was streaming. Returns the new DeviceInfo.

        Raises WriteRefused when the vehicle refuses the command (e.g. armed),
        DeviceTimeout when it does not go down or does not come back within ``timeout_s``.
        """
        was_streaming, rate = self.streaming, self._stream_rate
        deadline = time.monotonic() + float(timeout_s)
        self.stop()
        self._expect_drop.set()
        self._dropped.clear()
        result = self._command(MAV.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1, 0)
        if result is not None and result not in (
            MAV.MAV_RESULT_ACCEPTED,
            MAV.MAV_RESULT_IN_PROGRESS,
        ):
            self._expect_drop.clear()
            raise WriteRefused(
                "(reboot)",
                1.0,
                f"the vehicle refused MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (MAV_RESULT {result})",
                hint="disarm the vehicle, then reboot it (or power-cycle it)",
            )
        while not self._dropped.wait(0.05):
            if time.monotonic() > deadline:
                self._expect_drop.clear()
                raise DeviceTimeout(
                    f"the vehicle on {self.spec.target} did not restart within {timeout_s:g} s "
                    "of the reboot command (its link never dropped)",
                    hint="power-cycle it to apply parameters that take effect at boot",
                )
        self.close()
        last: DriverError | None = None
        while time.monotonic() < deadline:
            try:
                info = self.open()
                break
            except DriverError as exc:  # not back yet: port closed, no HEARTBEAT yet
                last = exc
                time.sleep(0.3)
        else:
            raise DeviceTimeout(
                f"the vehicle on {self.spec.target} did not come back within {timeout_s:g} s "
                f"of the reboot ({last.message if last else 'no answer'})",
                hint="check it powers up and its link; the written parameters are stored on it",
            )
        self._count(reboots=1)
        if was_streaming:
            self.start(rate)
        return info

    def device_checks(self) -> list[dict[str, Any]]:
        """The vehicle's own pre-arm verdict, asked for now.

        MAV_CMD_RUN_PREARM_CHECKS (ArduPilot GCS_Common.cpp handle_command_run_prearm_checks;
        PX4 commander) makes it run its checks and report each failure as a STATUSTEXT
        ("PreArm: …" ArduPilot AP_Arming check_failed, "Preflight Fail: …" PX4
        HealthAndArmingChecks). SYS_STATUS then carries the verdict:
        MAV_SYS_STATUS_PREARM_CHECK (0x10000000) in onboard_control_sensors_health
        (ArduPilot libraries/GCS_MAVLink/GCS.cpp update_sensor_status_flags: enabled
        when arming checks are, healthy when armed or AP_Notify pre_arm_check; PX4
        src/modules/mavlink/streams/SYS_STATUS.hpp: healthy when it can arm in the
        current mode). ArduPilot's accelerometer rule (AP_Arming.cpp ins_checks ->
        AP_InertialSensor::accel_calibrated_ok_all): every detected accel's saved
        INS_ACCn_ID matches it (compared at boot), its offsets are not all exactly 0 and
        its scale not 0, else "3D Accel calibration needed". PX4's
        (accelerometerCheck.cpp): a CAL_ACCn_ID holds the sensor's id, else
        "Accel n uncalibrated".

        Returns ``[{"name", "pass", "message"}]``: ``prearm`` (the SYS_STATUS bit and
        every failure text), ``imu_calibration`` (no failure text about accels, gyros or
        IMUs), then one ``prearm_text`` entry per failure text.
        """
        mark = self._status_seq
        result = self._command(MAV.MAV_CMD_RUN_PREARM_CHECKS)
        time.sleep(0)  # the replies follow the ACK
        deadline = time.monotonic() + PREARM_TEXT_S
        texts: list[str] = []
        while time.monotonic() < deadline:
            texts = [
                text
                for seq, _, text in list(self._statustexts)
                if seq > mark and text.startswith(CHECK_PREFIXES)
            ]
            time.sleep(0.05)
        status = self._request_message(MAV.MAVLINK_MSG_ID_SYS_STATUS, "SYS_STATUS")
        bit = MAV.MAV_SYS_STATUS_PREARM_CHECK
        healthy = None if status is None else bool(status.onboard_control_sensors_health & bit)
        checking = status is not None and bool(status.onboard_control_sensors_enabled & bit)
        texts = list(dict.fromkeys(texts))
        imu_texts = [t for t in texts if any(w in t.lower() for w in IMU_CHECK_WORDS)]
        if healthy is None:
            verdict = "no SYS_STATUS from the vehicle"
        elif not checking:  # ArduPilot ARMING_CHECK=0: the bit is present but not enabled
            healthy = None
            verdict = "the vehicle runs no pre-arm checks (e.g. ArduPilot ARMING_CHECK=0)"
        else:
            verdict = "pre-arm checks pass" if healthy else "pre-arm checks fail"
        checks: list[dict[str, Any]] = [
            {
                "name": "prearm",
                "pass": bool(healthy) and not texts,
                "message": "; ".join([verdict, *texts])
                + (
                    ""
                    if result in (None, MAV.MAV_RESULT_ACCEPTED)
                    else f" (MAV_CMD_RUN_PREARM_CHECKS: MAV_RESULT {result})"
                ),
            },
            {
                "name": "imu_calibration",
                "pass": not imu_texts and healthy is not None,
                "message": "; ".join(imu_texts)
                or ("the vehicle reports no IMU check failing" if healthy is not None else verdict),
            },
        ]
        checks += [{"name": "prearm_text", "pass": False, "message": t} for t in texts]
        return checks
