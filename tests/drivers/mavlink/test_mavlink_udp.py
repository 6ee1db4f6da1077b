"""MavlinkDriver over real UDP loopback sockets.

``udpin:HOST:PORT``: the station listens and the vehicle sends to it (SITL
``--out``, ``mavproxy --out``, a companion computer's router); ``udpout:``: the
station sends first to a vehicle listening there. UDP has no connection, so an
unplugged vehicle is one that falls silent; the driver's ``link_timeout`` tells.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from mavlink_helpers import collect
from pymavlink.dialects.v20 import all as mav

from drivers.base import SampleBatch
from drivers.device_string import BadDeviceString
from drivers.errors import DeviceDisconnected, DeviceNotFound, DeviceTimeout, WriteRefused
from drivers.mavlink import MavlinkDriver
from drivers.registry import open_driver
from drivers.simulated.mavlink_vehicle import MavlinkVehicle

LOOPBACK = "127.0.0.1"


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


def collect_for(driver: MavlinkDriver, seconds: float) -> SampleBatch:
    batches, deadline = [], time.monotonic() + seconds
    while time.monotonic() < deadline:
        b = driver.read(timeout=0.2)
        if b is not None and b.imu == driver.imu:  # the first IMU's (others dropped)
            batches.append(b)
    return SampleBatch.concat(batches)


def match_raw(vehicle: MavlinkVehicle, batch: SampleBatch, imu: int = 0):
    usec, acc, gyr = vehicle.raw_samples(imu)
    want = np.rint(batch.t * 1e6).astype(np.int64)
    idx = np.searchsorted(usec, want)
    assert np.array_equal(usec[idx], want)
    return acc[idx], gyr[idx]


@pytest.fixture
def udp_vehicle() -> Iterator[Any]:
    """udp_vehicle(mode="out"|"listen", **VehicleConfig fields) → a started UDP vehicle.

    ``out``: it sends to a free loopback port where the station is to listen
    (``vehicle.url`` is ``udpin:127.0.0.1:PORT``); ``listen``: bound to a free
    port, waiting for a station (``udpout:127.0.0.1:PORT``).
    """
    started: list[MavlinkVehicle] = []

    def make(mode: str = "out", port: int | None = None, **kw: Any) -> MavlinkVehicle:
        kw.setdefault("rate_hz", 200.0)
        kw.setdefault("speed", 5.0)
        if mode == "out":
            vehicle = MavlinkVehicle(udp_out=(LOOPBACK, port or free_udp_port()), **kw)
        else:
            vehicle = MavlinkVehicle(port=0, udp=True, **kw)
        started.append(vehicle.start())
        return vehicle

    yield make
    for vehicle in started:
        vehicle.stop()


# ------------------------------------------------------------------ identify
@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_identify_over_udpin(udp_vehicle, connect, flavour) -> None:
    vehicle = udp_vehicle(flavour=flavour, seed=4)
    assert vehicle.url.startswith("udpin:127.0.0.1:")
    driver = connect(vehicle)  # profile from HEARTBEAT.autopilot
    info = driver.info
    assert info.kind == flavour
    assert info.firmware == {"ardupilot": "ArduPilot 4.5.7", "px4": "PX4 1.15.2"}[flavour]
    uid2 = vehicle._autopilot_version().uid2  # AUTOPILOT_VERSION, asked for and answered
    assert info.unique_id == bytes(uid2).rstrip(b"\0").hex() and len(info.unique_id) == 24
    assert info.details["param_encoding"] == {"ardupilot": "ccast", "px4": "bytewise"}[flavour]
    # the station learnt where the vehicle is from its datagrams, and asks it there
    assert driver.link.peer == (LOOPBACK, vehicle.port)
    assert vehicle.udp_peers == {driver.link.local}
    off, scale, goff = vehicle.current_calibration(0)  # read at open, over UDP
    np.testing.assert_allclose(driver.correction.accel_offset, off)
    np.testing.assert_allclose(np.diag(driver.correction.accel_matrix), scale)
    np.testing.assert_allclose(driver.correction.gyro_offset, goff)


def test_udpin_station_first_waits_for_the_vehicle_to_speak(udp_vehicle) -> None:
    """The usual order: the station listens, then the vehicle starts sending. Until its
    first datagram the station does not know where the vehicle is: nothing is sent."""
    port = free_udp_port()
    driver = open_driver(f"mavlink:udpin:127.0.0.1:{port}?param_timeout=0.3")
    assert isinstance(driver, MavlinkDriver)
    result: dict[str, Any] = {}
    opener = threading.Thread(target=lambda: result.update(info=driver.open()), daemon=True)
    try:
        opener.start()
        time.sleep(1.2)  # the station's own HEARTBEATs so far had nowhere to go
        assert driver.link.peer is None and driver.link.unsent >= 1
        vehicle = udp_vehicle(port=port)
        opener.join(timeout=10)
        assert result["info"].kind == "ardupilot"
        assert driver.link.peer == (LOOPBACK, vehicle.port)
        assert driver.get_param("INS_ACC_ID") == vehicle.params["INS_ACC_ID"][0]
    finally:
        driver.close()


def test_identify_over_udpout_to_a_listening_vehicle(udp_vehicle, connect) -> None:
    vehicle = udp_vehicle(mode="listen", flavour="px4")
    assert vehicle.url == f"udpout:127.0.0.1:{vehicle.port}"
    assert vehicle.udp_peers == set()  # silent until a station speaks
    driver = connect(vehicle)
    assert driver.info.kind == "px4" and driver.info.firmware == "PX4 1.15.2"
    assert len(vehicle.udp_peers) == 1


# ----------------------------------------------------------------- streaming
@pytest.mark.parametrize(
    ("mode", "pack"),
    [("out", 0), ("out", 1400), ("listen", 0)],
    ids=["udpin-one-msg-per-datagram", "udpin-packed-datagrams", "udpout"],
)
def test_highres_stream_at_set_rate_without_gaps(udp_vehicle, connect, mode, pack) -> None:
    """3 s wall (real time) of HIGHRES_IMU at 250 Hz, asked for by SET_MESSAGE_INTERVAL."""
    vehicle = udp_vehicle(mode=mode, rate_hz=500.0, speed=1.0, record_raw=True, udp_pack=pack)
    driver = connect(vehicle, imu=0)  # the primary IMU's HIGHRES_IMU only
    driver.start(250)
    collect(driver, 1)  # streaming at the new rate
    batch = collect_for(driver, 3.0)
    assert driver.source == "HIGHRES_IMU"
    assert 600 <= len(batch) <= 800  # 250 Hz for ~3 s
    np.testing.assert_allclose(np.diff(batch.t), 0.004, atol=1e-6)  # device clock, every 4 ms
    stats = driver.stats
    assert (stats.gaps, stats.lost_samples, stats.dropped_samples, stats.malformed) == (0, 0, 0, 0)
    acc, gyr = match_raw(vehicle, batch)  # uncorrected: the vehicle's correction un-applied
    assert np.abs(batch.accel - acc).max() < 5e-6
    assert np.abs(batch.gyro - gyr).max() < 1e-6
    if pack:
        # packed: fewer datagrams than messages (how many fit in one depends on how many
        # are due at each tick, i.e. on the machine's load; unpacked, they are equal)
        assert vehicle.udp_datagrams_sent < 0.9 * vehicle.messages_sent


# ---------------------------------------------------------------- parameters
@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_param_write_verified_by_echo_and_saved(udp_vehicle, connect, flavour) -> None:
    vehicle = udp_vehicle(flavour=flavour)
    driver = connect(vehicle)
    driver.start()  # while streaming, as in a session
    collect(driver, 50)
    name = "INS_ACCOFFS_Y" if flavour == "ardupilot" else "CAL_ACC0_YOFF"
    got = driver.set_param(name, 0.4321)  # PARAM_SET → the PARAM_VALUE echo, compared
    assert got == pytest.approx(0.4321, rel=1e-7)
    assert vehicle.params[name][0] == pytest.approx(0.4321, rel=1e-7)
    assert driver.get_param(name) == got
    assert driver.correction.accel_offset[1] == pytest.approx(0.4321, rel=1e-7)
    int_name, int_value = (
        ("INS_GYRO_FILTER", 42) if flavour == "ardupilot" else ("SYS_AUTOSTART", 4010)
    )
    assert driver.set_param(int_name, int_value) == int_value  # C cast / bytewise int
    driver.save_params()
    # PX4 is asked to write its storage (COMMAND_ACK'd); ArduPilot stores on set
    assert vehicle.saves == (1 if flavour == "px4" else 0)
    assert driver.stats.samples > 0 and driver.stream_error is None


def test_param_list_burst_over_udp_with_losses(udp_vehicle, connect) -> None:
    vehicle = udp_vehicle(list_drop=0.3)  # a third of the list reply lost: re-requested
    driver = connect(vehicle)
    driver.start()
    everything = driver.list_params()  # ~100 PARAM_VALUE datagrams at once, while streaming
    assert set(everything) == set(vehicle.params)
    for name, (value, _) in vehicle.params.items():
        assert everything[name] == pytest.approx(value, rel=1e-7, abs=1e-12)


def test_denied_write_is_write_refused(udp_vehicle, connect) -> None:
    vehicle = udp_vehicle(refuse={"INS_ACCSCAL_X": "INS_ACCSCAL_X locked by test"})
    driver = connect(vehicle)
    old = vehicle.params["INS_ACCSCAL_X"][0]
    with pytest.raises(WriteRefused, match="locked by test") as info:  # the STATUSTEXT
        driver.set_param("INS_ACCSCAL_X", 1.05)
    assert info.value.code == "write_refused"
    assert vehicle.params["INS_ACCSCAL_X"][0] == old
    assert driver.get_param("INS_ACCSCAL_X") == pytest.approx(old)
    # no range check on PARAM_SET (neither firmware has one): the station checks before
    assert driver.set_param("INS_ACCOFFS_Z", 5.0) == 5.0


def test_write_without_echo_times_out(udp_vehicle, connect) -> None:
    vehicle = udp_vehicle(drop_param_set={"INS_ACCOFFS_Y"})
    driver = connect(vehicle, param_timeout=0.2)
    with pytest.raises(DeviceTimeout, match="after 3 tries"):
        driver.set_param("INS_ACCOFFS_Y", 0.2)
    assert vehicle.param_set_requests == 3
    assert driver.set_param("INS_ACCOFFS_X", 0.1) == pytest.approx(0.1)


# ------------------------------------------------------------------- silence
@pytest.mark.parametrize("mode", ["out", "listen"])
def test_silent_vehicle_is_a_disconnect_after_link_timeout(udp_vehicle, connect, mode) -> None:
    vehicle = udp_vehicle(mode=mode)
    driver = connect(vehicle, link_timeout=1.5)
    driver.start()
    before = collect(driver, 200)
    vehicle.unplug()  # UDP: no connection to close; the vehicle just stops sending
    t0 = time.monotonic()
    batches = [before]
    with pytest.raises(DeviceDisconnected) as info:
        deadline = t0 + 10
        while time.monotonic() < deadline:
            b = driver.read(timeout=0.2)
            if b is not None and b.imu == driver.imu:
                batches.append(b)
    waited = time.monotonic() - t0
    assert 1.4 < waited < 4.0, waited  # the driver's link_timeout, not before, not much later
    err = info.value
    assert err.code == "device_disconnected"
    assert "not even a HEARTBEAT" in err.message and "UDP has no connection" in err.message
    if mode == "out":
        assert f"still sends to 127.0.0.1:{driver.link.local[1]}" in err.hint
    else:
        assert f"still listens at 127.0.0.1:{vehicle.port}" in err.hint
    assert "reconnect=N" in err.hint  # what the operator can do
    got = SampleBatch.concat(batches)
    assert round(got.t[-1] * 1e6) == vehicle.last_sent_usec  # everything sent was handed over
    assert driver.stats.gaps == 0
    with pytest.raises(DeviceDisconnected):
        driver.get_param("INS_ACCOFFS_X")


def test_hung_tcp_vehicle_is_a_disconnect_after_link_timeout(make_vehicle) -> None:
    """The same watch on TCP: a connection left open by a vehicle that stopped talking."""
    vehicle = make_vehicle()
    driver = open_driver(vehicle.device_string(param_timeout=0.3, link_timeout=1.5))
    try:
        driver.open()
        driver.start()
        collect(driver, 100)
        vehicle.hang()
        t0 = time.monotonic()
        with pytest.raises(DeviceDisconnected, match="not even a HEARTBEAT") as info:
            while time.monotonic() < t0 + 10:
                driver.read(timeout=0.2)
        assert 1.4 < time.monotonic() - t0 < 4.0
        assert "reconnect=N" in info.value.hint
    finally:
        driver.close()


def test_link_timeout_defaults_to_the_driver_timeout() -> None:
    port = free_udp_port()
    assert open_driver(f"mavlink:udpin:127.0.0.1:{port}").link_timeout == 5.0
    assert open_driver(f"mavlink:udpin:127.0.0.1:{port}?timeout=8").link_timeout == 8.0
    # never under 3 heartbeat periods: a short open timeout must not cut a quiet link
    assert open_driver(f"mavlink:udpin:127.0.0.1:{port}?timeout=1").link_timeout == 3.0


def test_silence_then_back_with_reconnect(udp_vehicle, connect) -> None:
    vehicle = udp_vehicle()
    driver = connect(vehicle, link_timeout=0.8, reconnect=4)  # waits up to 4 × 0.8 s more
    driver.start()
    t_before = collect(driver, 200).t[-1]
    vehicle.unplug()
    time.sleep(1.6)  # past link_timeout: the link counts as lost, the driver keeps listening
    vehicle.resume()
    after = collect(driver, 500)
    assert after.t[-1] > t_before + 5.0  # 8 s of device time went by in silence
    assert driver.stats.reconnects == 1
    assert driver.stats.gaps >= 1 and driver.stats.lost_samples > 0  # the silent stretch
    assert driver.stream_error is None
    assert driver.set_param("INS_ACCOFFS_X", 0.3) == pytest.approx(0.3)


def test_silence_longer_than_reconnect_budget_fails(udp_vehicle, connect) -> None:
    vehicle = udp_vehicle()
    driver = connect(vehicle, link_timeout=0.5, reconnect=2)
    driver.start()
    collect(driver, 100)
    vehicle.unplug()
    t0 = time.monotonic()
    with pytest.raises(DeviceDisconnected, match=r"2 × 0.5 s of it waiting") as info:
        while time.monotonic() < t0 + 10:
            driver.read(timeout=0.2)
    assert 1.3 < time.monotonic() - t0 < 4.0  # 0.5 s + 2 × 0.5 s
    assert "reconnect=N" not in info.value.hint  # it was already set


# ------------------------------------------------------------ addressing
def test_replies_follow_a_vehicle_that_comes_back_from_another_port(udp_vehicle, connect) -> None:
    first = udp_vehicle(seed=1)
    station_port = int(first.url.rsplit(":", 1)[1])
    driver = connect(first, link_timeout=0.8, reconnect=6)
    driver.start()
    collect(driver, 100)
    first_port = first.port
    assert driver.link.peer == (LOOPBACK, first_port)
    first.stop()  # SITL restarted: same station address, new source port
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as hold:
        hold.bind((LOOPBACK, first_port))  # so the new vehicle cannot get the old port back
        second = udp_vehicle(port=station_port, seed=2)
    assert second.port != first_port
    second.params["INS_ACCOFFS_X"][0] = 0.125
    deadline = time.monotonic() + 5
    while driver.link.peer != (LOOPBACK, second.port) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert driver.link.peer == (LOOPBACK, second.port)
    assert driver.peer_changes == 1
    # requests now go to the new address, and its replies are the ones read
    assert driver.get_param("INS_ACCOFFS_X") == pytest.approx(0.125)
    assert driver.set_param("INS_ACCOFFS_Y", 0.25) == pytest.approx(0.25)
    assert second.params["INS_ACCOFFS_Y"][0] == pytest.approx(0.25)
    assert first.params["INS_ACCOFFS_Y"][0] != pytest.approx(0.25)


def test_requests_go_to_the_vehicle_only_not_to_other_senders(udp_vehicle, connect) -> None:
    """Another ground station (or garbage) sending to the station's port is no vehicle:
    it is not answered, not sent requests, and does not keep a silent link alive."""
    vehicle = udp_vehicle()
    station = (LOOPBACK, int(vehicle.url.rsplit(":", 1)[1]))
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind((LOOPBACK, 0))
    stranger.setblocking(False)
    gcs = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    gcs_heartbeat = mav.MAVLink_heartbeat_message(
        mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
    ).pack(gcs)
    try:
        driver = open_driver(vehicle.device_string(param_timeout=0.3, link_timeout=1.5))
        assert isinstance(driver, MavlinkDriver)
        try:
            stranger.sendto(gcs_heartbeat, station)  # may land before the driver binds
            driver.open()
            driver.start()
            collect(driver, 100)
            for _ in range(5):
                stranger.sendto(gcs_heartbeat, station)
                stranger.sendto(b"\xfd\x09garbage, not MAVLink", station)
                time.sleep(0.05)
            assert driver.set_param("INS_ACCOFFS_X", 0.2) == pytest.approx(0.2)
            collect(driver, 100)
            assert driver.link.peer == (LOOPBACK, vehicle.port)
            assert driver.foreign_datagrams >= 10  # seen and dropped, not the vehicle's
            assert driver.stats.malformed == 0  # the vehicle's own stream is clean
            with pytest.raises(BlockingIOError):
                stranger.recvfrom(65535)  # not one request or heartbeat went there
            # the stranger keeps talking while the vehicle falls silent: still a lost link
            vehicle.unplug()
            t0 = time.monotonic()
            with pytest.raises(DeviceDisconnected):
                while time.monotonic() < t0 + 8:
                    stranger.sendto(gcs_heartbeat, station)
                    driver.read(timeout=0.1)
        finally:
            driver.close()
    finally:
        stranger.close()


def test_a_second_vehicle_on_the_same_port_is_not_mixed_in(udp_vehicle, connect) -> None:
    """A router feeding two vehicles to one port: the station keeps to the one it bound."""
    vehicle = udp_vehicle(record_raw=True, sysid=1)
    driver = connect(vehicle)
    station_port = int(vehicle.url.rsplit(":", 1)[1])
    other = udp_vehicle(port=station_port, sysid=2, seed=9)  # streams HIGHRES_IMU too
    driver.start()
    batch = collect(driver, 600)
    acc, _ = match_raw(vehicle, batch)  # every sample is the first vehicle's
    assert np.abs(batch.accel - acc).max() < 5e-6
    assert (driver.stats.gaps, driver.stats.reboots) == (0, 0)
    assert driver.link.peer == (LOOPBACK, vehicle.port) and driver.peer_changes == 0
    assert driver.foreign_datagrams > 100
    assert driver.set_param("INS_ACCOFFS_X", 0.2) == pytest.approx(0.2)
    assert other.param_set_requests == 0


# ---------------------------------------------------------------- opening
def test_udpin_port_in_use_is_device_not_found() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
        other.bind((LOOPBACK, 0))  # e.g. QGroundControl already listening there
        port = other.getsockname()[1]
        with pytest.raises(DeviceNotFound, match="already in use") as info:
            open_driver(f"mavlink:udpin:127.0.0.1:{port}").open()
    assert "another ground station" in info.value.hint


def test_udpin_with_nobody_sending_times_out_with_a_hint() -> None:
    port = free_udp_port()
    driver = open_driver(f"mavlink:udpin:127.0.0.1:{port}?timeout=0.5")
    with pytest.raises(DeviceTimeout, match="no HEARTBEAT") as info:
        driver.open()
    assert f"nothing arrived on UDP 127.0.0.1:{port}" in info.value.hint
    assert "mavproxy --out" in info.value.hint


def test_udpout_with_nobody_listening_times_out_with_a_hint() -> None:
    port = free_udp_port()
    driver = open_driver(f"mavlink:udpout:127.0.0.1:{port}?timeout=0.5")
    with pytest.raises(DeviceTimeout, match="no HEARTBEAT") as info:
        driver.open()
    assert "is the vehicle listening there" in info.value.hint


def test_bad_udp_address_is_refused_with_the_form_it_needs() -> None:
    # checked when the device string is read (drivers/options.py), before any socket
    with pytest.raises(
        (DeviceNotFound, BadDeviceString), match=r"udpin:HOST:PORT|not a UDP address"
    ):
        open_driver("mavlink:udpin:14550").open()


# -------------------------------------------------------------- command line
@pytest.mark.parametrize("mode", ["udp-out", "udp"])
def test_simulate_mavlink_command_over_udp(repo_root, mode) -> None:
    if mode == "udp-out":
        port = free_udp_port()
        args = ["--udp-out", f"127.0.0.1:{port}"]
    else:
        args = ["--udp", "--port", "0"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "station", "simulate", "mavlink", *args, "--flavour", "px4",
         "--speed", "5", "--refuse", "CAL_ACC0_XOFF"],
        cwd=repo_root, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        line = proc.stdout.readline()
        device = line.rsplit("device string: ", 1)[1].strip()
        if mode == "udp-out":
            assert device == f"mavlink:udpin:127.0.0.1:{port}?profile=px4"
        else:
            assert device.startswith("mavlink:udpout:127.0.0.1:")
        driver = open_driver(device + "&param_timeout=0.5")
        try:
            assert driver.open().kind == "px4"
            driver.start()
            assert driver.read(timeout=5.0) is not None
            assert driver.set_param("CAL_ACC0_YOFF", 0.05) == pytest.approx(0.05)
            with pytest.raises(WriteRefused, match="locked"):
                driver.set_param("CAL_ACC0_XOFF", 0.05)
        finally:
            driver.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
