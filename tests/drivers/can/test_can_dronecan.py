"""DroneCAN driver against the simulated node over python-can's virtual bus."""

from __future__ import annotations

import time

import numpy as np
import pytest

from drivers.base import SampleBatch
from drivers.can import CanDriver
from drivers.can.convention import CanImuConvention
from drivers.can.dronecan_driver import DroneCanDriver
from drivers.device_string import parse_device_string
from drivers.errors import (
    DeviceDisconnected,
    DeviceNotFound,
    DeviceTimeout,
    UnknownParameter,
    WriteMismatch,
    WriteRefused,
)
from drivers.simulated.physics import GRAVITY

FAST = "protocol=dronecan&node=42&timeout=0.4&offline=1.2&discover=1.5"
OFFLINE_S = 1.2  # NodeStatus comes at 10 Hz; margin for a loaded machine


def collect(driver, seconds: float) -> SampleBatch:
    batches, deadline = [], time.monotonic() + seconds
    while time.monotonic() < deadline:
        b = driver.read(timeout=0.05)
        if b is not None:
            batches.append(b)
    return SampleBatch.concat(batches)


def test_registry_dispatches_on_protocol():
    d = CanDriver(parse_device_string("can:virtual:x?protocol=dronecan&node=3"))
    assert isinstance(d, DroneCanDriver) and d.node_id == 3
    from drivers.can.dbc_driver import DbcDriver

    assert isinstance(CanDriver(parse_device_string("can:virtual:x?protocol=dbc")), DbcDriver)


def test_discovery_and_identity(make_node, open_can):
    node = make_node(node_id=42)
    d = open_can(FAST)
    assert d.info.kind == "dronecan"
    assert d.info.unique_id == node.unique_id.hex()
    assert d.info.name == node.name
    assert d.info.firmware.startswith("1.4+")
    assert d.info.details["node_id"] == 42
    assert isinstance(d.convention(), CanImuConvention)


def test_discovery_picks_the_only_node(make_node, open_can):
    make_node(node_id=17)
    d = open_can("protocol=dronecan&timeout=0.2&discover=2")
    assert d.node_id == 17


def test_discovery_errors(make_node, open_can, channel):
    with pytest.raises(DeviceNotFound, match="no NodeStatus from node 42"):
        open_can("protocol=dronecan&node=42&discover=0.3")
    make_node(node_id=5)
    make_node(node_id=6)
    with pytest.raises(DeviceNotFound, match=r"several DroneCAN nodes.*5, 6"):
        open_can("protocol=dronecan&discover=2")


def test_stream_is_uncorrected_with_device_timestamps(make_node, open_can):
    node = make_node(node_id=42)
    # a strong stored correction: the node streams |a| ≈ 1.2 g, the driver un-applies it
    for axis in "xyz":
        node.params[f"imu.acc.m_{axis}{axis}"].value = 1.2
    d = open_can(FAST)
    d.start()
    b = collect(d, 0.8)
    assert len(b) > 100
    assert np.all(np.diff(b.t) > 0)
    np.testing.assert_allclose(np.diff(b.t), 1 / 200, atol=2e-6)  # device µs clock, not arrival
    intr = node.device.intrinsics
    true_acc, _ = intr.true_from_raw(b.accel, b.gyro)
    assert np.median(np.linalg.norm(true_acc, axis=1)) == pytest.approx(GRAVITY, abs=0.05)
    d.set_corrected_output(True)
    d.read_all()
    time.sleep(0.2)
    c = collect(d, 0.3)
    true_c, _ = intr.true_from_raw(c.accel, c.gyro)
    assert np.median(np.linalg.norm(true_c, axis=1)) > 1.1 * GRAVITY
    assert d.stats.gaps == 0 and d.stats.malformed == 0


def test_rate_request_and_transfer_id_gaps(make_node, open_can):
    node = make_node(node_id=42, rate_hz=400)
    d = open_can(FAST)
    d.start(100)
    b = collect(d, 0.5)
    np.testing.assert_allclose(np.diff(b.t), 0.01, atol=2e-6)
    deadline = time.monotonic() + 5.0  # the node applies the request on its own thread
    while node.params["imu.rate_hz"].value != 100 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert node.params["imu.rate_hz"].value == 100
    node.skip = 40  # more than 32: only the timestamp jump can count them all
    b = collect(d, 1.0)
    assert d.stats.gaps == 1
    assert d.stats.lost_samples == 40


def test_params_get_set_verified_from_the_response(make_node, open_can):
    node = make_node(node_id=42)
    d = open_can(FAST)
    assert d.get_param("imu.acc.off_x") == pytest.approx(0.05)
    assert d.set_param("imu.acc.off_x", 0.125) == pytest.approx(0.125)
    assert node.params["imu.acc.off_x"].value == pytest.approx(0.125)
    # the correction used for un-applying follows the write
    assert d._correction.accel_offset[0] == pytest.approx(0.125)
    # an integer parameter is written as an integer (learned from the get)
    assert d.get_param("dev.serial") == node.serial


def test_clamped_write_is_a_mismatch_with_the_stored_value(make_node, open_can):
    node = make_node(node_id=42)
    d = open_can(FAST)
    with pytest.raises(WriteMismatch) as exc:
        d.set_param("imu.acc.off_y", 9.0)
    assert exc.value.read_back == pytest.approx(5.0)
    assert node.params["imu.acc.off_y"].value == pytest.approx(5.0)
    assert d._params["imu.acc.off_y"] == pytest.approx(5.0)  # cache = what the node holds


def test_refused_write(make_node, open_can):
    node = make_node(node_id=42, refuse=["imu.gyr.off_z"])
    d = open_can(FAST)
    with pytest.raises(WriteRefused, match="kept its value"):
        d.set_param("imu.gyr.off_z", 0.01)
    assert node.params["imu.gyr.off_z"].value == pytest.approx(0.0015)


def test_unknown_parameter(make_node, open_can):
    make_node(node_id=42)
    d = open_can(FAST)
    with pytest.raises(UnknownParameter):
        d.get_param("no.such.param")
    with pytest.raises(UnknownParameter):
        d.set_param("no.such.param", 1.0)


def test_timeout_after_retries(make_node, open_can):
    node = make_node(node_id=42)
    d = open_can(FAST)
    node.ignore.add("imu.acc.m_xx")
    before = node.requests
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeout, match="after 3 tries"):
        d.set_param("imu.acc.m_xx", 1.001)
    assert node.requests - before == 3  # the get, tried three times; no set was sent
    assert time.monotonic() - t0 < 3 * 0.4 + 2.0
    assert node.params["imu.acc.m_xx"].value == pytest.approx(1.01)
    assert d.get_param("imu.acc.off_x") == pytest.approx(0.05)  # the link still works


def test_save_and_list(make_node, open_can):
    node = make_node(node_id=42)
    d = open_can(FAST)
    d.set_param("imu.acc.off_z", -0.25)
    assert node.reboot_values()["imu.acc.off_z"] != pytest.approx(-0.25)
    d.save_params()
    assert node.saves == 1
    assert node.reboot_values()["imu.acc.off_z"] == pytest.approx(-0.25)
    params = d.list_params()
    assert set(params) == set(node.params)
    assert params["imu.acc.off_z"] == pytest.approx(-0.25)


def test_failed_save_is_refused(make_node, open_can):
    make_node(node_id=42, fail_save=True)
    d = open_can(FAST)
    with pytest.raises(WriteRefused, match="SAVE"):
        d.save_params()


def test_unplug_mid_stream_drains_then_disconnects(make_node, open_can):
    node = make_node(node_id=42)
    d = open_can(FAST)
    d.start()
    batches = [collect(d, 0.4)]
    node.unplug()
    t0 = time.monotonic()
    with pytest.raises(DeviceDisconnected, match="went silent"):
        while time.monotonic() - t0 < 5:
            b = d.read(timeout=0.1)
            if b is not None:
                batches.append(b)
    got = SampleBatch.concat(batches)
    # every sample sent before the unplug was delivered: the last one, and no gap
    assert got.t[-1] == pytest.approx(node.last_timestamp_us * 1e-6)
    assert d.stats.gaps == 0 and d.stats.lost_samples == 0 and len(got) > 50
    assert time.monotonic() - t0 < OFFLINE_S + 2.0
    with pytest.raises(DeviceDisconnected):
        d.get_param("imu.acc.off_x")


def test_in_process_simulation_option(open_can, channel):
    from drivers.simulated.can_node import SimulatedCanNode

    query = "protocol=dronecan&node=42&simulate=1&rate=100&seed=3&timeout=0.3"
    try:
        d = open_can(query)
        assert d.info.kind == "dronecan" and d.simulated_node is not None
        d.start()
        assert len(collect(d, 0.5)) > 20
        d.set_param("imu.gyr.off_x", 0.02)
        d.stop()
        d.close()
        again = open_can(query)  # the simulated node stayed plugged in: same params
        assert again.get_param("imu.gyr.off_x") == pytest.approx(0.02)
    finally:
        SimulatedCanNode.stop_shared()


def test_reconnect_after_the_node_comes_back(make_node, open_can):
    node = make_node(node_id=42)
    d = open_can(FAST)
    uid = d.info.unique_id
    d.set_param("imu.acc.off_x", 0.3)
    d.save_params()
    node.unplug()
    time.sleep(OFFLINE_S + 0.3)
    with pytest.raises(DeviceDisconnected):
        d.get_param("imu.acc.off_x")
    node.start()  # plugged back in
    info = d.reconnect()
    assert info.unique_id == uid and d.stats.reconnects == 1
    assert d.get_param("imu.acc.off_x") == pytest.approx(0.3)


def test_garbage_frames_on_the_bus_are_counted_and_the_stream_goes_on(make_node, open_can, channel):
    import can

    make_node(node_id=42)
    d = open_can(FAST)
    d.start()
    collect(d, 0.2)
    rng = np.random.default_rng(0)
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        raw_id = (20 << 24) | (1003 << 8) | 42
        status_id = (20 << 24) | (341 << 8) | 42
        for _ in range(200):
            cid = raw_id if rng.random() < 0.8 else status_id
            data = bytes(rng.integers(0, 256, int(rng.integers(0, 9))).astype(np.uint8))
            bus.send(can.Message(arbitration_id=cid, data=data, is_extended_id=True))
        b = collect(d, 1.0)  # garbage NodeStatus may look like a restart: params are re-read
    finally:
        bus.shutdown()
    assert d.stats.malformed > 0
    assert len(b) > 50 and np.all(np.diff(b.t) > 0)
    assert d.stream_error is None


def test_bus_failure_is_a_disconnect(make_node, open_can):
    make_node(node_id=42)
    d = open_can(FAST)
    d.start()
    collect(d, 0.2)
    d.bus.shutdown()  # the adapter vanished under the driver
    with pytest.raises(DeviceDisconnected, match="bus"):
        for _ in range(30):
            d.read(timeout=0.1)
    with pytest.raises(DeviceDisconnected):
        d.get_param("imu.acc.off_x")


def test_node_reboot_is_counted_and_the_saved_calibration_comes_back(make_node, open_can):
    node = make_node(node_id=42)
    d = open_can(FAST)
    d.set_param("imu.acc.m_xx", 1.3)  # not saved: a reboot forgets it
    d.start()
    collect(d, 0.3)
    node.reboot()
    b = collect(d, 1.0)
    assert d.stats.reboots == 1
    assert d.stats.gaps == 0
    assert d._params["imu.acc.m_xx"] == pytest.approx(1.01)  # re-read after the reboot
    assert b.t.min() < 0.5  # the new epoch's clock starts again near zero


@pytest.mark.parametrize(
    ("text", "error", "match"),
    [
        (
            "can:virtual:0?protocol=j1939",
            "BadDeviceString",
            "unknown CAN protocol|must be one of dronecan, dbc",
        ),
        ("can:virtual?protocol=dronecan", "BadDeviceString", "INTERFACE:CHANNEL"),
        ("can:nosuchbus:0?protocol=dronecan", "DeviceNotFound", "cannot open CAN bus"),
        ("can:socketcan:nosuchcan9?protocol=dronecan", "DeviceNotFound", "cannot open CAN bus"),
    ],
)
def test_bad_device_strings_give_typed_errors(text, error, match):
    from drivers import errors
    from drivers.device_string import BadDeviceString
    from drivers.registry import open_driver

    cls = BadDeviceString if error == "BadDeviceString" else getattr(errors, error)
    with pytest.raises(cls, match=match):
        open_driver(text).open()


def test_reconnect_while_the_node_is_still_gone(make_node, open_can):
    node = make_node(node_id=42)
    d = open_can(FAST)
    node.unplug()
    d.discover_s = 0.3
    with pytest.raises(DeviceNotFound):
        d.reconnect()
    assert d.stats.reconnects == 0


def test_a_node_that_answers_nothing_times_out_at_open(make_node, open_can):
    node = make_node(node_id=42)
    node.mute = True
    with pytest.raises(DeviceTimeout, match="GetNodeInfo"):
        open_can(FAST)
