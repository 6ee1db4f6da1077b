"""Reboot, the vehicle's own pre-arm verdict and the firmware settings that override a
calibration, over TCP, UDP and a serial pty, against the simulated vehicles."""

from __future__ import annotations

import time

import numpy as np
import pytest
from mavlink_helpers import collect_all, match_raw

from drivers.errors import DeviceTimeout
from drivers.mavlink import ArdupilotConvention
from drivers.simulated.mavlink_vehicle import AP_ACC_IDS, PX4_ACC_IDS, REPLACED_ID_STEP

TRANSPORTS = ["tcp", "udp", "serial"]
FAST_REBOOT = {"reboot_s": 2.5}  # wall s down: a real reboot takes longer; > the 1.5 s silence


def check(checks: list[dict], name: str) -> dict:
    return next(c for c in checks if c["name"] == name)


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_reboot_reconnects_reidentifies_and_streams_again(
    vehicle_on, open_device, transport
) -> None:
    vehicle, device = vehicle_on(transport, record_raw=True, **FAST_REBOOT)
    driver = open_device(device)
    before = driver.info
    driver.start(100)
    collect_all(driver, 50)
    boots = vehicle.boots
    t0 = time.monotonic()
    info = driver.reboot(timeout_s=20)
    took = time.monotonic() - t0
    assert vehicle.boots == boots + 1  # it really went down and came back
    assert 1.5 < took < 15, took
    assert info.identity() == before.identity()  # the same vehicle, the same IMUs
    assert driver.stats.reboots >= 1
    assert driver.streaming  # streaming again, as before the reboot
    stale = 0
    while (b := driver.read(timeout=0)) is not None:  # queued before the reboot: kept
        stale += len(b)
    batches = collect_all(driver, 50)
    for imu, batch in batches.items():
        assert batch.t[-1] < 20.0  # the device clock started again from 0
        acc, _ = match_raw(vehicle, batch)
        assert np.abs(batch.accel - acc).max() < 0.0099, imu


@pytest.mark.parametrize("transport", ["tcp", "udp"])
def test_reboot_that_does_not_come_back_is_a_timeout(vehicle_on, open_device, transport) -> None:
    _vehicle, device = vehicle_on(transport, reboot_hangs=True)
    driver = open_device(device, imu=0, timeout=3.0)
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeout, match="did not come back within 4 s") as info:
        driver.reboot(timeout_s=4)
    assert 3.5 < time.monotonic() - t0 < 8
    assert info.value.code == "device_timeout"
    assert "written parameters are stored" in info.value.hint


def test_vehicle_that_ignores_the_reboot_is_a_timeout(make_vehicle, connect) -> None:
    vehicle = make_vehicle()
    vehicle.config.reboot_s = 0.0
    driver = connect(vehicle, imu=0)
    vehicle._command = lambda msg: []  # a firmware that neither answers nor reboots
    with pytest.raises(DeviceTimeout, match="did not restart"):
        driver.reboot(timeout_s=2.5)


@pytest.mark.slow
@pytest.mark.parametrize("transport", TRANSPORTS)
def test_ardupilot_accel_calibration_verdict_needs_matching_ids_and_a_reboot(
    vehicle_on, open_device, transport
) -> None:
    """ArduPilot's rule (AP_Arming ins_checks → accel_calibrated_ok_all): a replaced
    sensor needs its INS_ACCn_ID saved with the calibration and a reboot."""
    vehicle, device = vehicle_on(transport, imus=2, **FAST_REBOOT)
    driver = open_device(device)
    checks = driver.device_checks()
    assert check(checks, "prearm")["pass"] and check(checks, "imu_calibration")["pass"]
    assert vehicle.prearm_requests == 1  # asked for with MAV_CMD_RUN_PREARM_CHECKS
    vehicle.replace_sensor(1)  # a new IMU 1: another id, seen at the next boot
    driver.reboot(timeout_s=20)
    new_id = AP_ACC_IDS[1] + REPLACED_ID_STEP
    assert driver.info.imus[1].accel_id == new_id  # the param reads the detected id
    checks = driver.device_checks()
    assert not check(checks, "prearm")["pass"]
    imu = check(checks, "imu_calibration")
    assert not imu["pass"] and "PreArm: 3D Accel calibration needed" in imu["message"]
    # the station's write: offsets plus INS_ACC2_ID re-saved (extra_writes)
    conv = driver.convention(1)
    assert isinstance(conv, ArdupilotConvention)
    extra = conv.extra_writes({})
    assert extra == {"INS_ACC2_ID": float(new_id)}
    for name, value in extra.items():
        driver.set_param(name, value)
    assert not check(driver.device_checks(), "imu_calibration")["pass"]  # not before a reboot
    driver.reboot(timeout_s=20)
    checks = driver.device_checks()
    assert check(checks, "prearm")["pass"] and check(checks, "imu_calibration")["pass"]


def test_ardupilot_zero_offsets_are_not_calibrated(make_vehicle, connect) -> None:
    vehicle = make_vehicle(fresh=True)
    driver = connect(vehicle, imu=0)
    assert (
        "3D Accel calibration needed" in check(driver.device_checks(), "imu_calibration")["message"]
    )
    for name in driver.convention(0).param_names()[:3]:  # offsets: nudged, never exactly 0
        driver.set_param(name, driver.convention(0).to_params(driver.correction)[name] or 1e-6)
    # every IMU must be calibrated: IMU 1 and 2 still have zero offsets
    assert not check(driver.device_checks(), "imu_calibration")["pass"]
    for imu in (1, 2):
        conv = ArdupilotConvention(imu)
        for name in conv.acc_offs:
            driver.set_param(name, 0.01)
    checks = driver.device_checks()
    assert check(checks, "imu_calibration")["pass"], checks


def test_px4_uncalibrated_sensor_and_its_slot(make_vehicle, connect) -> None:
    vehicle = make_vehicle(flavour="px4")
    vehicle.params["CAL_ACC1_ID"][0] = 0.0  # IMU 1's slot forgotten: PX4 applies nothing
    ids = ",".join(str(i) for i in PX4_ACC_IDS[:2])
    driver = connect(vehicle, accel_id=ids)
    checks = driver.device_checks()
    assert "Preflight Fail: Accel 1 uncalibrated" in check(checks, "imu_calibration")["message"]
    conv = driver.convention(1)
    assert conv.accel_slot == 1  # the first free slot (FindAvailableCalibrationIndex)
    np.testing.assert_allclose(driver.correction_of(1).accel_matrix, np.eye(3))
    for name, value in conv.extra_writes({}).items():  # CAL_ACC1_ID = its device id
        driver.set_param(name, value)
    assert check(driver.device_checks(), "imu_calibration")["pass"]  # at once, no reboot


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_firmware_overrides(make_vehicle, connect, flavour) -> None:
    vehicle = make_vehicle(flavour=flavour)
    driver = connect(vehicle, imu=0)
    found = {o["param"]: o for o in driver.firmware_overrides()}
    if flavour == "ardupilot":
        assert set(found) == {"INS_GYR_CAL"}  # default 1: gyro offsets re-learnt at boot
        assert found["INS_GYR_CAL"]["keep"] == 0 and found["INS_GYR_CAL"]["value"] == 1
        driver.set_param("INS_GYR_CAL", 0)
    else:
        assert set(found) == {"SENS_IMU_AUTOCAL"}
        driver.set_param("TC_A_ENABLE", 1)
        found = {o["param"]: o for o in driver.firmware_overrides()}
        assert set(found) == {"SENS_IMU_AUTOCAL", "TC_A_ENABLE"}
        assert "TC_A" in found["TC_A_ENABLE"]["effect"]
        for name in found:
            driver.set_param(name, found[name]["keep"])
    assert driver.firmware_overrides() == []


def test_gyro_offsets_relearnt_at_boot_unless_ins_gyr_cal_0(make_vehicle, connect) -> None:
    vehicle = make_vehicle(**FAST_REBOOT)
    driver = connect(vehicle, imu=0)
    driver.set_param("INS_GYROFFS_X", 0.3)
    driver.reboot(timeout_s=20)
    assert driver.get_param("INS_GYROFFS_X") != pytest.approx(0.3)  # re-learnt
    driver.set_param("INS_GYR_CAL", 0)
    driver.set_param("INS_GYROFFS_X", 0.3)
    driver.reboot(timeout_s=20)
    assert driver.get_param("INS_GYROFFS_X") == pytest.approx(0.3)  # kept


def test_arming_checks_disabled_is_no_verdict(make_vehicle, connect) -> None:
    vehicle = make_vehicle()
    driver = connect(vehicle, imu=0)
    driver.set_param("ARMING_CHECK", 0)
    prearm = check(driver.device_checks(), "prearm")
    assert not prearm["pass"] and "runs no pre-arm checks" in prearm["message"]
