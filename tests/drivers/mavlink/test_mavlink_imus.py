"""Every IMU of a vehicle in one connection, and rotated boards, over TCP, UDP and a
serial pty, against the simulated ArduPilot and PX4 vehicles."""

from __future__ import annotations

import numpy as np
import pytest
from mavlink_helpers import collect_all, match_raw

from drivers import board_rotation as BR
from drivers.device_string import BadDeviceString
from drivers.errors import DriverError
from drivers.mavlink import ArdupilotConvention, Px4Convention
from drivers.simulated.mavlink_vehicle import AP_ACC_IDS, AP_GYRO_IDS, PX4_ACC_IDS, PX4_GYRO_IDS

TRANSPORTS = ["tcp", "udp", "serial"]
SCALED_LSB = 0.0099  # m/s²: one int16 mG step (SCALED_IMU*, RAW_IMU)


GYRO_LSB = 1e-3  # rad/s: one int16 mrad/s step (SCALED_IMU*)


def check_stream(vehicle, batches, tol_by_imu, gyro_tol=1.1e-3):
    """Each IMU's batch is that IMU's raw samples (and not another's)."""
    for imu, batch in batches.items():
        assert batch.imu == imu
        acc, gyr = match_raw(vehicle, batch)
        err = np.abs(batch.accel - acc).max()
        assert err < tol_by_imu[imu], (imu, err)
        assert np.abs(batch.gyro - gyr).max() < gyro_tol
        if len(batches) > 1:  # really that sensor, not IMU 0 (different bias and noise)
            other = (imu + 1) % len(vehicle.intrinsics)
            acc_other, _ = match_raw(vehicle, batch, imu=other)
            assert np.abs(batch.accel - acc).mean() < 0.5 * np.abs(batch.accel - acc_other).mean()


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_ardupilot_streams_its_three_imus(vehicle_on, open_device, transport) -> None:
    vehicle, device = vehicle_on(transport, flavour="ardupilot", record_raw=True)
    driver = open_device(device)
    info = driver.info
    assert [(i.instance, i.accel_id, i.gyro_id) for i in info.imus] == [
        (n, AP_ACC_IDS[n], AP_GYRO_IDS[n]) for n in range(3)
    ]
    assert info.identity()["imus"][2] == [2, AP_ACC_IDS[2], AP_GYRO_IDS[2]]
    for n in range(3):
        conv = driver.convention(n)
        assert isinstance(conv, ArdupilotConvention) and conv.instance == n
    assert driver.convention(2).param_names()[0] == "INS_ACC3OFFS_X"
    driver.start(100)
    batches = collect_all(driver, 200)
    # the primary in HIGHRES_IMU, the others in SCALED_IMU2/3 (GCS_Common.cpp)
    assert driver.sources == {0: "HIGHRES_IMU", 1: "SCALED_IMU2", 2: "SCALED_IMU3"}
    check_stream(vehicle, batches, {0: 5e-6, 1: SCALED_LSB, 2: SCALED_LSB})
    assert batches[0].temp is None  # HIGHRES_IMU's temperature is the barometer's
    for imu in (1, 2):  # SCALED_IMU2/3 carry the IMU's own temperature (c°C)
        temp = batches[imu].temp
        assert temp is not None and np.all(np.abs(temp - 25.0) < 15.0)
    assert driver.stats.malformed == 0


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_px4_streams_its_imus_in_scaled_imu(vehicle_on, open_device, transport) -> None:
    vehicle, device = vehicle_on(transport, flavour="px4", record_raw=True)
    driver = open_device(device)
    assert driver.info.imu_instances() == [0, 1]  # two by default
    driver.start(100)
    batches = collect_all(driver, 200)
    assert driver.sources == {0: "SCALED_IMU", 1: "SCALED_IMU2"}
    check_stream(vehicle, batches, {0: SCALED_LSB, 1: SCALED_LSB})
    assert all(b.temp is not None for b in batches.values())


@pytest.mark.parametrize("transport", ["tcp", "udp"])
def test_px4_slots_in_another_order_found_by_device_id(vehicle_on, open_device, transport) -> None:
    vehicle, device = vehicle_on(transport, flavour="px4", px4_swap_slots=True, record_raw=True)
    ids = ",".join(str(i) for i in PX4_ACC_IDS[:2])
    gids = ",".join(str(i) for i in PX4_GYRO_IDS[:2])
    driver = open_device(device, accel_id=ids, gyro_id=gids)
    for imu, slot in ((0, 1), (1, 0)):  # IMU 0 is calibrated in slot 1 and IMU 1 in slot 0
        conv = driver.convention(imu)
        assert isinstance(conv, Px4Convention)
        assert (conv.accel_slot, conv.gyro_slot) == (slot, slot)
        assert conv.param_names()[0] == f"CAL_ACC{slot}_XOFF"
        # the vehicle's own correction of that IMU is the one un-applied
        off, _scale, _goff = vehicle.current_calibration(imu)
        np.testing.assert_allclose(driver.correction_of(imu).accel_offset, off)
        assert conv.extra_writes({}) == {
            f"CAL_ACC{slot}_ID": PX4_ACC_IDS[imu],
            f"CAL_GYRO{slot}_ID": PX4_GYRO_IDS[imu],
        }
    assert [i.accel_id for i in driver.info.imus] == list(PX4_ACC_IDS[:2])
    driver.start(100)
    check_stream(vehicle, collect_all(driver, 200), {0: SCALED_LSB, 1: SCALED_LSB})


def test_px4_slot_order_is_assumed_without_ids_and_says_so(make_vehicle, connect) -> None:
    vehicle = make_vehicle(flavour="px4")
    driver = connect(vehicle)
    assert all("slot assumed" in i.source for i in driver.info.imus)
    assert [i.accel_id for i in driver.info.imus] == list(PX4_ACC_IDS[:2])


def test_imu_selection(make_vehicle, connect) -> None:
    vehicle = make_vehicle(flavour="ardupilot", record_raw=True)
    driver = connect(vehicle, imu="0,2")
    assert driver.info.imu_instances() == [0, 2]
    assert driver.convention(1) is None  # not streamed
    driver.start(100)
    batches = collect_all(driver, 100)
    assert set(batches) == {0, 2} and driver.sources == {0: "HIGHRES_IMU", 2: "SCALED_IMU3"}
    check_stream(vehicle, batches, {0: 5e-6, 2: SCALED_LSB})
    driver.close()  # the vehicle serves one TCP client at a time
    single = connect(vehicle, imu=1)
    assert single.info.imu_instances() == [1] and single.imu == 1
    with pytest.raises(DriverError, match="has no IMU 2"):
        connect(make_vehicle(imus=2), imu="0,2")
    with pytest.raises(BadDeviceString, match=r"IMU instances 0, 1 and 2|each ≥ 0 and ≤ 2"):
        connect(vehicle, imu=3)
    with pytest.raises(BadDeviceString):
        connect(vehicle, imu="x")


def test_one_imu_vehicle(make_vehicle, connect) -> None:
    vehicle = make_vehicle(imus=1)
    driver = connect(vehicle)
    assert driver.info.imu_instances() == [0]
    assert driver.info.imus[0].accel_id == AP_ACC_IDS[0]


# ------------------------------------------------------------------ rotation
ROTATED = [
    ("ardupilot", {"board_rotation": 2}),
    ("ardupilot", {"board_rotation": 38}),
    ("ardupilot", {"board_rotation": 101, "custom_rpy": (10.0, -25.0, 130.0)}),
    ("ardupilot", {"board_rotation": 100, "custom_rpy": (3.0, 4.0, -90.0)}),
    ("px4", {"board_rotation": 44, "board_trims": (1.5, -2.0, 4.0)}),
    ("px4", {"board_rotation": 8}),
]


@pytest.mark.parametrize("transport", TRANSPORTS)
@pytest.mark.parametrize(("flavour", "rotation"), ROTATED)
def test_rotated_board_is_unrotated_as_the_firmware_rotates(
    vehicle_on, open_device, transport, flavour, rotation
) -> None:
    vehicle, device = vehicle_on(transport, flavour=flavour, record_raw=True, **rotation)
    driver = open_device(device, imu=0)  # no longer refused
    r = driver.board_rotation()
    assert r is not None
    if flavour == "ardupilot":
        rpy = rotation.get("custom_rpy")
        expected = BR.ardupilot_rotation(rotation["board_rotation"], rpy)
    else:
        expected = BR.px4_rotation(
            rotation["board_rotation"], rotation.get("board_trims", (0, 0, 0))
        )
    np.testing.assert_allclose(r, expected, atol=1e-9)
    np.testing.assert_allclose(r, vehicle.board_rotation(), atol=1e-9)
    driver.start(100)
    batches = collect_all(driver, 150)
    # the message's int16 fields are truncated (up to one step per axis, in the board's
    # frame); un-rotated, a body axis collects a column of R's weights of those steps
    steps = float(np.abs(np.asarray(r)).sum(axis=0).max()) * (1 + 1e-9)
    tol = 5e-6 if flavour == "ardupilot" else SCALED_LSB * steps
    check_stream(vehicle, batches, {0: tol}, gyro_tol=max(1.1e-3, GYRO_LSB * steps))
    # what the vehicle streams is R @ (the stored-frame correction)
    acc, gyr = match_raw(vehicle, batches[0])
    streamed, _ = vehicle.output(0, acc, gyr)
    corrected = driver.correction.apply(batches[0].accel, batches[0].gyro)[0]
    np.testing.assert_allclose(corrected @ r.T, streamed, atol=max(tol, 1e-4) * 2)


@pytest.mark.slow
@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_every_rotation_of_the_table_live(make_vehicle, connect, flavour) -> None:
    """Each table entry set on the vehicle, and the stream still the raw samples."""
    vehicle = make_vehicle(flavour=flavour, record_raw=True, speed=10.0)
    driver = connect(vehicle, imu=0, msg="highres")
    name = "AHRS_ORIENTATION" if flavour == "ardupilot" else "SENS_BOARD_ROT"
    table = BR.ARDUPILOT_ROTATIONS if flavour == "ardupilot" else BR.PX4_ROTATIONS
    driver.start(200)
    for value in sorted(table):
        driver.set_param(name, value)  # returns once the new rotation is read back
        r = driver.board_rotation()
        assert (r is None) == (value == 0)
        mark = vehicle.last_sent_usec / 1e6  # samples after this are rotated by both anew
        for _ in range(100):
            b = driver.read(timeout=1.0)
            assert b is not None
            if b.t[0] > mark + 0.011:
                break
        acc, _ = match_raw(vehicle, b)
        err = np.abs(b.accel - acc).max()
        assert err < 5e-6, (value, err)


def test_px4_two_new_sensors_get_two_free_slots(make_vehicle, connect) -> None:
    vehicle = make_vehicle(flavour="px4")
    for slot in range(4):  # nothing calibrated yet
        vehicle.params[f"CAL_ACC{slot}_ID"][0] = 0.0
        vehicle.params[f"CAL_GYRO{slot}_ID"][0] = 0.0
    vehicle.params["CAL_ACC0_ID"][0] = 999.0  # slot 0 taken by another sensor
    ids = ",".join(str(i) for i in PX4_ACC_IDS[:2])
    driver = connect(vehicle, accel_id=ids)
    slots = [driver.convention(i).accel_slot for i in (0, 1)]
    assert slots == [1, 2]  # slot 0 is taken: IMU 0 gets the first free, IMU 1 the next
    for i in (0, 1):  # and PX4 applies no calibration to them yet
        np.testing.assert_allclose(driver.correction_of(i).accel_offset, 0.0)


def test_legacy_single_imu_with_its_accel_id(make_vehicle, connect) -> None:
    vehicle = make_vehicle(flavour="px4", px4_swap_slots=True)
    driver = connect(vehicle, imu=1, accel_id=PX4_ACC_IDS[1])
    assert driver.info.imu_instances() == [1]
    assert driver.convention(1).accel_slot == 0
