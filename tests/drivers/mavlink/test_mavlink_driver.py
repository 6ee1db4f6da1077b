"""MavlinkDriver against the simulated vehicle over real TCP loopback."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest
from mavlink_helpers import collect

from drivers.base import SampleBatch
from drivers.errors import (
    DeviceDisconnected,
    DeviceNotFound,
    DeviceTimeout,
    UnknownParameter,
    WriteMismatch,
    WriteRefused,
)
from drivers.mavlink import ArdupilotConvention, Px4Convention
from drivers.registry import open_driver
from drivers.simulated.mavlink_vehicle import PX4_ACC_IDS
from drivers.simulated.physics import NoiseModel


def match_raw(vehicle, batch: SampleBatch, imu: int = 0):
    """The simulator's raw samples at the batch's device timestamps."""
    usec, acc, gyr = vehicle.raw_samples(imu)
    idx = np.searchsorted(usec, np.rint(batch.t * 1e6).astype(np.int64))
    assert np.array_equal(usec[idx], np.rint(batch.t * 1e6).astype(np.int64))
    return acc[idx], gyr[idx]


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_identify(make_vehicle, connect, flavour) -> None:
    vehicle = make_vehicle(flavour=flavour, seed=4)
    driver = connect(vehicle)  # no profile option: told from HEARTBEAT.autopilot
    info = driver.info
    assert info.kind == flavour
    assert info.firmware == {"ardupilot": "ArduPilot 4.5.7", "px4": "PX4 1.15.2"}[flavour]
    uid2 = vehicle._autopilot_version().uid2
    assert info.unique_id == bytes(uid2).rstrip(b"\0").hex() and len(info.unique_id) == 24
    assert info.identity_source == "device"  # the vehicle's UID, not its system id
    assert info.details["param_encoding"] == {"ardupilot": "ccast", "px4": "bytewise"}[flavour]
    conv = driver.convention()
    assert isinstance(conv, ArdupilotConvention if flavour == "ardupilot" else Px4Convention)
    # the correction read at open is the one the vehicle applies
    off, scale, goff = vehicle.current_calibration(0)
    np.testing.assert_allclose(driver.correction.accel_offset, off)
    np.testing.assert_allclose(np.diag(driver.correction.accel_matrix), scale)
    np.testing.assert_allclose(driver.correction.gyro_offset, goff)


def test_no_vehicle_is_device_not_found() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(DeviceNotFound):
        open_driver(f"mavlink:tcp:127.0.0.1:{port}").open()


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_highres_stream_unapplied_equals_raw(make_vehicle, connect, flavour) -> None:
    vehicle = make_vehicle(flavour=flavour, record_raw=True)
    # PX4 streams HIGHRES_IMU of its primary IMU only (asked for: not its default)
    options = {"msg": "highres"} if flavour == "px4" else {}
    driver = connect(vehicle, profile=flavour, **options)
    driver.start(200)
    batch = collect(driver, 1000)
    assert driver.source == "HIGHRES_IMU"
    assert np.all(np.diff(batch.t) > 0)
    np.testing.assert_allclose(np.diff(batch.t), 0.005, atol=1e-6)  # device clock, not host
    acc, gyr = match_raw(vehicle, batch)
    # only float32 rounding of HIGHRES_IMU separates them (values up to ~10 m/s²)
    assert np.abs(batch.accel - acc).max() < 5e-6
    assert np.abs(batch.gyro - gyr).max() < 1e-6
    # and the vehicle's correction is not small: un-applying it matters
    corrected, _ = vehicle.correct(0, acc, gyr)
    assert np.abs(corrected - acc).max() > 1e-3
    assert batch.temp is None  # HIGHRES_IMU's temperature is the barometer's, not the IMU's
    assert driver.stats.gaps == 0 and driver.stats.malformed == 0


def test_corrected_output_on_request(make_vehicle, connect) -> None:
    vehicle = make_vehicle(record_raw=True)
    driver = connect(vehicle)
    driver.set_corrected_output(True)
    driver.start()
    batch = collect(driver, 300)
    acc, gyr = match_raw(vehicle, batch)
    c_acc, c_gyr = vehicle.correct(0, acc, gyr)
    assert np.abs(batch.accel - c_acc).max() < 5e-6
    assert np.abs(batch.gyro - c_gyr).max() < 1e-6


def test_scaled_imu_truncation_compensated(make_vehicle, connect) -> None:
    vehicle = make_vehicle(
        highres=False, record_raw=True, speed=10.0, noise=NoiseModel(acc_std=0.01, gyro_std=0.002)
    )
    errs = {}
    for trunc in (1, 0):
        driver = connect(vehicle, trunc=trunc, imu=0)
        driver.start(200)
        batch = collect(driver, 3000)
        assert driver.source == "SCALED_IMU"
        acc, _ = match_raw(vehicle, batch)
        errs[trunc] = np.mean((batch.accel - acc) * np.sign(acc), axis=0)
        driver.stop()
        driver.close()
    # C cast: every value half an mG (0.0049 m/s²) toward zero; compensated: gone
    assert np.all(errs[0] < -0.004), errs
    assert np.all(np.abs(errs[1]) < 0.001), errs


@pytest.mark.parametrize("highres", [True, False])
def test_second_imu_instance(make_vehicle, connect, highres) -> None:
    vehicle = make_vehicle(highres=highres, record_raw=True, imus=2)
    driver = connect(vehicle, imu=1)
    assert driver.convention().param_names()[0] == "INS_ACC2OFFS_X"
    driver.start(200)
    batch = collect(driver, 400)
    # ArduPilot's HIGHRES_IMU carries the primary IMU only: IMU 1 comes in SCALED_IMU2
    assert driver.source == "SCALED_IMU2"
    assert batch.imu == 1 and batch.temp is not None  # SCALED_IMU2 carries IMU 1's temperature
    acc, _gyr = match_raw(vehicle, batch, imu=1)
    tol = 0.0099  # int16 mG: within one LSB
    assert np.abs(batch.accel - acc).max() < tol
    other, _ = match_raw(vehicle, batch, imu=0)
    # really that sensor, not IMU 0 (different noise and bias)
    assert np.abs(batch.accel - acc).mean() < 0.5 * np.abs(batch.accel - other).mean()


def test_px4_slot_found_by_device_id(make_vehicle, connect) -> None:
    vehicle = make_vehicle(flavour="px4", px4_swap_slots=True, record_raw=True)
    driver = connect(vehicle, accel_id=PX4_ACC_IDS[0])
    conv = driver.convention()
    assert (conv.accel_slot, conv.gyro_slot) == (1, 1)
    driver.start()
    batch = collect(driver, 300)
    assert driver.source == "SCALED_IMU"  # PX4 streams each IMU in SCALED_IMU*
    acc, _ = match_raw(vehicle, batch)
    assert np.abs(batch.accel - acc).max() < 0.0099  # within one int16 mG step


def test_param_read_list_and_set_verified(make_vehicle, connect) -> None:
    vehicle = make_vehicle(list_drop=0.3)  # a third of the list reply lost: re-requested
    driver = connect(vehicle)
    driver.start()
    everything = driver.list_params()  # while streaming
    assert set(everything) == set(vehicle.params)
    for name, (value, _) in vehicle.params.items():
        assert everything[name] == pytest.approx(value, rel=1e-7, abs=1e-12)
    before = driver.correction.accel_offset.copy()
    got = driver.set_param("INS_ACCOFFS_Y", 0.4321)
    assert got == pytest.approx(0.4321, rel=1e-7)
    assert vehicle.params["INS_ACCOFFS_Y"][0] == pytest.approx(0.4321, rel=1e-7)
    assert driver.get_param("INS_ACCOFFS_Y") == got
    # the correction un-applied from now on is the new one
    assert driver.correction.accel_offset[1] == pytest.approx(0.4321, rel=1e-7)
    assert driver.correction.accel_offset[0] == before[0]
    assert driver.stats.samples > 0 and driver.stream_error is None


def test_int_params_ardupilot_ccast_and_px4_bytewise(make_vehicle, connect) -> None:
    ap = connect(make_vehicle(flavour="ardupilot"))
    assert ap.get_param("INS_ACC_ID") == 2753028
    assert ap.set_param("INS_GYRO_FILTER", 42) == 42  # int16, sent as 42.0
    px_vehicle = make_vehicle(flavour="px4")
    px = connect(px_vehicle)
    assert px.get_param("CAL_ACC0_ID") == PX4_ACC_IDS[0]  # would be ~0 if read as a float
    assert px.get_param("CAL_ACC1_ROT") == -1
    assert px.set_param("SYS_AUTOSTART", 4010) == 4010
    assert px_vehicle.params["SYS_AUTOSTART"][0] == 4010
    px.save_params()
    assert px_vehicle.saves == 1


def test_refused_write_carries_statustext(make_vehicle, connect) -> None:
    vehicle = make_vehicle(refuse={"INS_ACCSCAL_X": "INS_ACCSCAL_X locked by test"})
    driver = connect(vehicle)
    old = vehicle.params["INS_ACCSCAL_X"][0]
    with pytest.raises(WriteRefused, match="locked by test") as info:
        driver.set_param("INS_ACCSCAL_X", 1.05)
    assert info.value.code == "write_refused"
    assert vehicle.params["INS_ACCSCAL_X"][0] == old
    assert driver.get_param("INS_ACCSCAL_X") == pytest.approx(old)
    # no range check on the vehicle (neither firmware has one): 5 m/s² lands, which is
    # why the station checks the documented range before sending (station params set)
    assert driver.set_param("INS_ACCOFFS_Z", 5.0) == 5.0
    assert vehicle.params["INS_ACCOFFS_Z"][0] == 5.0
    assert driver.correction.accel_offset[2] == pytest.approx(5.0)


def test_write_without_echo_times_out_after_three_tries(make_vehicle, connect) -> None:
    vehicle = make_vehicle(drop_param_set={"INS_ACCOFFS_Y"})
    driver = connect(vehicle, param_timeout=0.2)
    driver.get_param("INS_ACCOFFS_Y")
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeout, match="after 3 tries"):
        driver.set_param("INS_ACCOFFS_Y", 0.2)
    assert 0.55 < time.monotonic() - t0 < 5.0
    deadline = time.monotonic() + 3.0  # the last try may still be on its way to the vehicle
    while vehicle.param_set_requests < 3 and time.monotonic() < deadline:
        time.sleep(0.02)
    time.sleep(0.3)  # and no fourth comes after it
    assert vehicle.param_set_requests == 3
    # the link is still fine for everything else
    assert driver.set_param("INS_ACCOFFS_X", 0.1) == pytest.approx(0.1)


def test_clamped_write_is_a_mismatch(make_vehicle, connect) -> None:
    vehicle = make_vehicle(clamp={"INS_ACCOFFS_X": (-0.5, 0.5)})
    driver = connect(vehicle)
    with pytest.raises(WriteMismatch) as info:
        driver.set_param("INS_ACCOFFS_X", 0.8)
    assert info.value.read_back == pytest.approx(0.5)
    # the correction un-applied follows what the vehicle really holds
    assert driver.correction.accel_offset[0] == pytest.approx(0.5)
    assert driver.get_param("INS_ACCOFFS_X") == pytest.approx(0.5)


def test_unknown_parameter(make_vehicle, connect) -> None:
    driver = connect(make_vehicle(), param_timeout=0.15)
    with pytest.raises(UnknownParameter):
        driver.get_param("NO_SUCH_PARAM")
    with pytest.raises(UnknownParameter):
        driver.set_param("NO_SUCH_PARAM", 1.0)
    driver.list_params()
    t0 = time.monotonic()
    with pytest.raises(UnknownParameter, match="not in its list"):
        driver.get_param("ALSO_MISSING")
    # known from the list: no request sent (3 tries × 0.15 s would take ≥ 0.45 s)
    assert time.monotonic() - t0 < 0.3


def test_unplug_mid_stream_drains_then_disconnects(make_vehicle, connect) -> None:
    vehicle = make_vehicle(unplug_after_s=1.0)
    driver = connect(vehicle, imu=0)
    driver.start()
    batches = []
    with pytest.raises(DeviceDisconnected):
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            b = driver.read(timeout=0.5)
            if b is not None:
                batches.append(b)
    got = SampleBatch.concat(batches)
    assert len(got) > 500
    # every sample the vehicle sent before the unplug was handed over
    assert round(got.t[-1] * 1e6) == vehicle.last_sent_usec
    assert driver.stats.gaps == 0
    with pytest.raises(DeviceDisconnected):
        driver.get_param("INS_ACCOFFS_X")


def test_reconnect_when_asked(make_vehicle, connect) -> None:
    vehicle = make_vehicle()
    driver = connect(vehicle, reconnect=5)
    driver.start()
    t_before = collect(driver, 200).t[-1]
    vehicle.unplug()
    time.sleep(1.0)  # 5 s of device time while unplugged and reconnecting
    after = collect(driver, 1500)
    assert driver.stats.reconnects == 1 and vehicle.clients == 2
    assert after.t[-1] > t_before + 5.0  # streaming again after the reconnect
    assert driver.stats.gaps >= 1 and driver.stats.lost_samples > 0  # the unplugged stretch
    assert driver.get_param("INS_ACCOFFS_X") == pytest.approx(vehicle.params["INS_ACCOFFS_X"][0])


def test_reboot_detected_and_correction_reread(make_vehicle, connect) -> None:
    vehicle = make_vehicle(record_raw=True)
    driver = connect(vehicle, imu=0)
    driver.start()
    collect(driver, 200)
    vehicle.reboot()  # clock restarts; ArduPilot re-learns its gyro offsets
    deadline = time.monotonic() + 5
    while driver.stats.reboots == 0 and time.monotonic() < deadline:
        driver.read(timeout=0.2)
    assert driver.stats.reboots == 1
    _, _, goff = vehicle.current_calibration(0)
    deadline = time.monotonic() + 3
    while time.monotonic() < deadline and not np.allclose(driver.correction.gyro_offset, goff):
        time.sleep(0.05)
    np.testing.assert_allclose(driver.correction.gyro_offset, goff)


def test_full_ardupilot_calibration_write(make_vehicle, connect) -> None:
    vehicle = make_vehicle(fresh=True)
    driver = connect(vehicle)
    conv = driver.convention()
    from drivers.convention import Correction

    target = Correction(
        accel_matrix=np.diag([1.01, 0.995, 1.002]),
        accel_offset=np.array([0.12, 0.0, -0.3]),
        gyro_offset=np.array([0.004, -0.002, 0.0]),
    )
    # INS_ACC_ID comes along even when the caller passes only the calibration values
    current = {name: driver.get_param(name) for name in conv.param_names()}
    writes = {**conv.to_params(target), **conv.extra_writes(current)}
    assert writes["INS_ACC_ID"] == vehicle.params["INS_ACC_ID"][0]
    assert len(writes) == 10
    for name, value in writes.items():
        lo, hi = conv.limits().get(name, (-np.inf, np.inf))
        assert lo <= value <= hi
        assert driver.set_param(name, value) == pytest.approx(value, rel=1e-6)
    driver.save_params()
    assert vehicle.params["INS_ACCOFFS_Y"][0] == pytest.approx(1e-6)  # never exactly zero
    off, scale, _goff = vehicle.current_calibration(0)
    np.testing.assert_allclose(scale, [1.01, 0.995, 1.002], rtol=1e-6)
    np.testing.assert_allclose(driver.correction.accel_offset, off)


def test_simulate_mavlink_command(repo_root) -> None:
    import subprocess
    import sys

    proc = subprocess.Popen(
        [sys.executable, "-m", "station", "simulate", "mavlink", "--port", "0", "--flavour", "px4",
         "--speed", "5"],
        cwd=repo_root, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        line = proc.stdout.readline()
        assert "px4" in line and "mavlink:tcp:127.0.0.1:" in line
        device = line.rsplit("device string: ", 1)[1].strip()
        driver = open_driver(device)
        try:
            assert driver.open().kind == "px4"
            driver.start()
            assert driver.read(timeout=5.0) is not None
        finally:
            driver.close()
    finally:
        proc.terminate()
        assert proc.wait(timeout=10) == 0  # SIGTERM stops it cleanly


def test_serial_link_through_a_pty(make_vehicle) -> None:
    """``mavlink:/dev/pts/N?baud=...``: pymavlink's serial path, read in bulk."""
    import os
    import select
    import threading
    import tty

    vehicle = make_vehicle(record_raw=True)
    master, slave = os.openpty()
    tty.setraw(slave)
    sock = socket.create_connection(("127.0.0.1", vehicle.port))
    stop = threading.Event()

    def pump() -> None:  # the "cable": pty master <-> the vehicle's TCP port
        while not stop.is_set():
            ready, _, _ = select.select([sock, master], [], [], 0.1)
            for fd in ready:
                if fd is sock:
                    data = sock.recv(65536)
                    if not data:
                        return
                    os.write(master, data)
                else:
                    sock.sendall(os.read(master, 65536))

    thread = threading.Thread(target=pump, daemon=True)
    thread.start()
    driver = open_driver(f"mavlink:{os.ttyname(slave)}?baud=921600&param_timeout=0.5")
    try:
        assert driver.open().kind == "ardupilot"
        driver.start()
        batch = collect(driver, 300)
        acc, _ = match_raw(vehicle, batch)
        assert np.abs(batch.accel - acc).max() < 5e-6
        assert driver.set_param("INS_ACCOFFS_X", 0.2) == pytest.approx(0.2)
    finally:
        driver.close()
        stop.set()
        thread.join(timeout=2)
        sock.close()
        os.close(master)
        os.close(slave)


def test_vehicle_lowpass_option_smooths_the_stream(make_vehicle, connect) -> None:
    vehicle = make_vehicle(record_raw=True, lowpass_hz=5.0)
    driver = connect(vehicle)
    driver.start()
    batch = collect(driver, 600)
    acc, _ = match_raw(vehicle, batch)
    # filtered output has far less sample-to-sample noise than the raw samples
    assert np.std(np.diff(batch.accel[100:], axis=0)) < 0.5 * np.std(np.diff(acc[100:], axis=0))
    # but the same level once settled (un-applied correction still right on average)
    np.testing.assert_allclose(batch.accel[100:].mean(axis=0), acc[100:].mean(axis=0), atol=0.02)


def test_raw_imu_on_request_and_missing_message_is_a_clear_timeout(make_vehicle, connect) -> None:
    vehicle = make_vehicle(highres=False, record_raw=True)
    driver = connect(vehicle, msg="raw")
    driver.start()
    batch = collect(driver, 300)
    assert driver.source == "RAW_IMU"
    acc, _ = match_raw(vehicle, batch)
    assert np.abs(batch.accel - acc).max() < 0.01  # within one mG
    driver.close()
    strict = connect(vehicle, msg="highres", timeout=1.0)
    strict.start()
    with pytest.raises(DeviceTimeout, match="HIGHRES_IMU"):
        collect(strict, 1, timeout=5.0)


def test_a_late_read_reply_is_not_taken_for_the_echo(make_vehicle, connect) -> None:
    """A PARAM_VALUE of the old value (a late answer to an earlier read) just before the
    echo of the new one: the write is confirmed by the echo, not refused."""
    vehicle = make_vehicle()
    driver = connect(vehicle, imu=0)
    original = vehicle._param_set

    def stale_then_echo(msg):
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
        stale = vehicle._param_value(name)
        return [stale, *original(msg)]

    vehicle._param_set = stale_then_echo
    assert driver.set_param("INS_ACCOFFS_X", 0.321) == pytest.approx(0.321)
    vehicle._param_set = original
