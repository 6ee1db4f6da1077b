"""Temperature flows from every driver into the session recording's ``temp`` column:
batches of the embedded sim, the serial device, the DroneCAN node and the MAVLink vehicle
written as a session writes them (station/sessions/stream.py SensorStream.append) and
read back."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

from drivers.base import SampleBatch
from drivers.registry import open_driver
from drivers.simulated.mavlink_vehicle import MavlinkVehicle
from drivers.simulated.serial_peer import SerialPeer
from station.recordings import RecordingWriter, read_imurec
from station.recordings.temperature import temperature_summary

THERMAL = "thermal=ramp&thermal_from=10&thermal_to=80&thermal_rate=100&thermal_soak=0"
RAMP = dict(kv.split("=") for kv in THERMAL.split("&"))


def record(driver, path: Path, n: int, imu: int = 0, timeout: float = 30.0) -> SampleBatch:
    """Stream ``n`` samples of IMU ``imu`` into a session recording; the batches written."""
    writer = RecordingWriter(path, {"device": driver.spec.text})
    got, total, deadline = [], 0, time.monotonic() + timeout
    driver.start()
    try:
        while total < n:
            assert time.monotonic() < deadline, f"only {total} of {n} samples"
            b = driver.read(timeout=0.5)
            if b is None or b.imu != imu:
                continue
            writer.append(b.t, b.accel, b.gyro, b.temp)  # as SensorStream.append
            got.append(b)
            total += len(b)
    finally:
        driver.stop()
        writer.close()
    return SampleBatch.concat(got)


def check(path: Path, batch: SampleBatch, lo: float, hi: float) -> None:
    rows = read_imurec(path).rows
    assert rows.shape[0] == len(batch)
    assert batch.temp is not None
    np.testing.assert_array_equal(rows[:, 7], batch.temp)  # the temp column, °C
    summary = temperature_summary(rows[:, 7])
    assert summary is not None and lo <= summary["min_c"] <= summary["max_c"] <= hi
    assert summary["span_c"] > 1.0  # the profile moved while recording


def test_sim(tmp_path: Path) -> None:
    d = open_driver(f"sim:?speed=20&seed=2&{THERMAL}")
    d.open()
    try:
        b = record(d, tmp_path / "sim.imurec", 2000)
    finally:
        d.close()
    check(tmp_path / "sim.imurec", b, 9.5, 80.5)


def test_serial(tmp_path: Path) -> None:
    peer = SerialPeer("vectornav", rate_hz=200.0, speed=2.0, thermal=RAMP)
    path = peer.start()
    d = open_driver(f"serial:{path}?format=vectornav&baud=921600&param_timeout=1")
    try:
        d.open()
        b = record(d, tmp_path / "serial.imurec", 600)
    finally:
        d.close()
        peer.stop()
    check(tmp_path / "serial.imurec", b, 9.5, 80.5)


def test_dronecan(tmp_path: Path) -> None:
    from drivers.simulated.can_node import SimulatedCanNode

    channel = f"temprec-{os.getpid()}"
    query = f"protocol=dronecan&node=44&simulate=1&rate=200&timeout=1&offline=3&{THERMAL}"
    d = open_driver(f"can:virtual:{channel}?{query}")
    try:
        d.open()
        b = record(d, tmp_path / "can.imurec", 400)
    finally:
        d.close()
        SimulatedCanNode.stop_shared()
    good = np.isfinite(b.temp)
    assert good[-1] and good.mean() > 0.5  # NaN only before the node's first Temperature
    rows = read_imurec(tmp_path / "can.imurec").rows
    np.testing.assert_array_equal(np.isnan(rows[:, 7]), ~good)
    np.testing.assert_array_equal(rows[good, 7], b.temp[good])


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_mavlink(tmp_path: Path, flavour: str) -> None:
    vehicle = MavlinkVehicle(
        port=0, flavour=flavour, rate_hz=50.0, speed=5.0, imus=2, thermal=RAMP
    ).start()
    d = open_driver(vehicle.device_string(param_timeout=1, msg="scaled"))
    try:
        d.open()
        b = record(d, tmp_path / "mav.imurec", 300, imu=1)
    finally:
        d.close()
        vehicle.stop()
    check(tmp_path / "mav.imurec", b, 9.5, 80.5)
