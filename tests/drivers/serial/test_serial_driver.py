"""The serial driver against the simulated device over a real pseudo-terminal."""

from __future__ import annotations

import time

import numpy as np
import pytest

from drivers.base import SampleBatch
from drivers.errors import (
    DeviceDisconnected,
    DeviceNotFound,
    DeviceTimeout,
    UnknownParameter,
    UnsupportedOperation,
    WriteMismatch,
    WriteRefused,
)
from drivers.registry import open_driver
from drivers.sim import StationConvention


def collect(drv, n: int, timeout: float = 5.0) -> SampleBatch:
    got, deadline = [], time.monotonic() + timeout
    while sum(map(len, got)) < n and time.monotonic() < deadline:
        b = drv.read(timeout=0.2)
        if b is not None:
            got.append(b)
    return SampleBatch.concat(got)


@pytest.mark.parametrize("fmt", ["csv", "vectornav", "witmotion"])
def test_streams_device_time_without_gaps(serial_pair, fmt: str) -> None:
    extra = "&rate=400" if fmt == "witmotion" else ""
    _, drv = serial_pair(fmt, extra, speed=4.0)
    assert drv.info.kind == f"serial-{fmt}"
    drv.start()
    b = collect(drv, 800)
    assert len(b) >= 800
    dt = np.diff(b.t)
    tol = 1.1e-3 if fmt == "witmotion" else 1e-6  # WitMotion's clock has 1 ms steps
    assert np.all(dt > 0) and np.allclose(dt, 1 / 400, atol=tol)
    assert drv.stats.gaps == 0 and drv.stats.malformed == 0 and drv.stats.lost_samples == 0
    # the samples are the device's (still during warm-up): |a| ≈ g, temp present
    assert abs(np.linalg.norm(b.accel, axis=1).mean() - 9.81) < 0.6
    assert b.temp is not None
    if fmt == "witmotion":
        assert not drv.info.details["params"]
        with pytest.raises(UnsupportedOperation):
            drv.get_param("ACC_M11")
    else:
        assert drv.info.unique_id == "SERSIM-0" and drv.info.details["params"]
        assert drv.info.identity_source == "device"  # its $PINFO id
        assert isinstance(drv.convention(), StationConvention)


@pytest.mark.parametrize("fmt", ["csv", "vectornav"])
def test_params_set_get_save_and_errors(serial_pair, fmt: str) -> None:
    peer, drv = serial_pair(fmt, refuse=["ACC_OFF_Y"], silent=["GYR_M33"], mismatch=["ACC_M22"])
    drv.start()
    assert drv.get_param("ACC_M11") == 1.0
    stored = drv.set_param("ACC_OFF_X", 0.123456789)
    assert stored == pytest.approx(0.123456789, rel=1e-7)
    assert peer.firmware.params["ACC_OFF_X"] == stored  # the device holds it
    assert drv.get_param("ACC_OFF_X") == stored
    assert peer.firmware.saves == 0
    drv.save_params()
    assert peer.firmware.saves == 1 and peer.firmware.saved["ACC_OFF_X"] == stored
    with pytest.raises(WriteRefused, match="write-protected") as refused:
        drv.set_param("ACC_OFF_Y", 0.5)
    assert refused.value.reason == "parameter is write-protected"
    with pytest.raises(WriteRefused, match="out of range"):
        drv.set_param("GYR_OFF_X", 3.0)
    with pytest.raises(UnknownParameter):
        drv.get_param("NO_SUCH")
    with pytest.raises(UnknownParameter):
        drv.set_param("NO_SUCH", 1.0)
    with pytest.raises(WriteMismatch):
        drv.set_param("ACC_M22", 1.1)
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeout, match="3 tries"):
        drv.set_param("GYR_M33", 1.01)
    assert time.monotonic() - t0 >= 3 * 0.15 * 0.9  # sent three times
    # no hidden partial state: the device and the driver agree afterwards
    listed = drv.list_params()
    assert listed == pytest.approx(peer.firmware.params)
    assert listed["ACC_OFF_Y"] == 0.0 and listed["GYR_M33"] == 1.0
    # the stream went on through all of it, no bytes lost to the parameter traffic
    b = collect(drv, 200)
    assert len(b) >= 200 and drv.stats.malformed == 0


def test_uncorrected_output_follows_param_changes_exactly(serial_pair) -> None:
    _, drv = serial_pair("vectornav", speed=4.0)
    drv.start()
    before = collect(drv, 400)
    drv.set_param("ACC_OFF_Z", 1.5)
    drv.set_param("ACC_M11", 1.3)
    after = collect(drv, 400)
    # the device output jumped; the driver's uncorrected samples did not
    assert np.allclose(before.accel[-200:].mean(0), after.accel[-200:].mean(0), atol=0.02)
    assert np.abs(np.diff(np.concatenate([before.accel, after.accel])[:, 2])).max() < 0.2
    drv.set_corrected_output(True)
    time.sleep(0.1)
    drv.read_all()
    corr = collect(drv, 200)
    assert corr.accel[:, 2].mean() == pytest.approx(after.accel[:, 2].mean() - 1.5, abs=0.05)
    assert corr.accel[:, 0].mean() == pytest.approx(1.3 * after.accel[:, 0].mean(), abs=0.05)


def test_unplug_mid_stream_drains_then_raises(serial_pair) -> None:
    # the device unplugs 4 s (wall) after it starts: the reader process is up by then
    peer, drv = serial_pair("vectornav", unplug_after=8.0, speed=2.0)
    drv.start()
    got = []
    deadline = time.monotonic() + 20.0  # batches are small: count time, not reads
    with pytest.raises(DeviceDisconnected):
        while time.monotonic() < deadline:
            b = drv.read(timeout=0.5)
            if b is not None:
                got.append(b)
    assert peer.unplugged.is_set()
    t = np.concatenate([b.t for b in got])
    assert t[-1] == pytest.approx(8.0 - 1 / 400)  # everything sent before the unplug
    assert np.allclose(np.diff(t), 1 / 400)
    with pytest.raises(DeviceDisconnected):
        drv.get_param("ACC_M11")
    with pytest.raises(DeviceNotFound):
        drv.reconnect()  # the port is gone


def test_garbage_is_counted_not_fatal(serial_pair) -> None:
    _, drv = serial_pair("vectornav", garbage=0.05, seed=3, speed=4.0)
    drv.start()
    b = collect(drv, 1500)
    drv.stop()
    time.sleep(0.05)
    assert drv.stats.malformed > 20
    # each corrupt line is a missing sample in the device clock: gaps, never wrong data
    assert drv.stats.lost_samples >= drv.stats.malformed * 0.8
    assert np.all(np.diff(b.t) > 0)


def test_no_time_field_needs_a_rate(serial_pair) -> None:
    _, drv = serial_pair("vectornav", "&rate=400", time_field=False)
    drv.start()
    b = collect(drv, 200)
    assert np.allclose(np.diff(b.t), 1 / 400)
    from drivers.device_string import BadDeviceString

    with pytest.raises(BadDeviceString, match="rate="):
        serial_pair("vectornav", time_field=False)


def test_time_field_wrap_is_unwrapped(serial_pair) -> None:
    # the 32-bit µs counter wraps at 4294.967296 s: start just before it
    _, drv = serial_pair("csv", "&wrap=4294.967296", clock_offset_s=4294.9, speed=4.0)
    drv.start()
    b = collect(drv, 400)
    assert np.all(np.diff(b.t) > 0) and drv.stats.reboots == 0


def test_missing_port_and_silent_port() -> None:
    with pytest.raises(DeviceNotFound, match="no serial port"):
        open_driver("serial:/dev/does-not-exist?format=csv").open()
    import os
    import tty

    master, slave = os.openpty()
    tty.setraw(slave)
    try:
        drv = open_driver(f"serial:{os.ttyname(slave)}?format=vectornav&open_timeout=0.3")
        with pytest.raises(DeviceTimeout, match="no vectornav samples"):
            drv.open()
    finally:
        os.close(master)
        os.close(slave)


def test_follow_prompt_reaches_the_simulated_device(serial_pair) -> None:
    peer, drv = serial_pair("csv", warmup_s=0.2, scripted=False)
    drv.follow_prompt(np.array([0.0, 0.0, -1.0]))
    deadline = time.monotonic() + 2
    while peer.device._pending_prompt is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert peer.device._pending_prompt is not None
    assert np.allclose(peer.device._pending_prompt, [0, 0, -1])


def test_device_reboot_is_detected_and_params_reloaded(serial_pair) -> None:
    """A reboot: the clock restarts (counted, time stays monotonic) and the unsaved
    value is lost; the device's boot announcement keeps the un-correction exact."""
    peer, drv = serial_pair("vectornav", reboot_after=10.0, speed=2.0)
    drv.start()
    drv.set_param("ACC_OFF_X", 1.0)  # not saved: gone after the reboot
    assert peer.reboots == 0  # the reboot comes while streaming
    got, deadline = [], time.monotonic() + 30.0
    while peer.reboots == 0 and time.monotonic() < deadline:  # the reboot, whenever it comes
        if (part := drv.read(timeout=0.2)) is not None:
            got.append(part)
    b = SampleBatch.concat([*got, collect(drv, 800)])
    assert peer.reboots == 1 and drv.stats.reboots == 1
    assert np.all(np.diff(b.t) > 0) and drv.stats.gaps == 0
    # uncorrected x stays put across the write and the reboot (a step would be 1 m/s²)
    assert np.abs(np.diff(b.accel[:, 0])).max() < 0.2
    assert drv.get_param("ACC_OFF_X") == 0.0


def test_reconnect_after_replug(tmp_path) -> None:
    """Unplug, plug a device back in under the same name, reconnect: counted, time monotonic."""
    import os

    from drivers.simulated.serial_peer import SerialPeer

    link = tmp_path / "ttyIMU"
    first = SerialPeer("csv", rate_hz=200, speed=4.0, unplug_after=16.0)
    os.symlink(first.start(), link)
    second = None
    drv = open_driver(f"serial:{link}?format=csv&param_timeout=0.15")
    try:
        drv.open()
        drv.start()
        got = []
        with pytest.raises(DeviceDisconnected):
            deadline = time.monotonic() + 20.0  # count time, not reads: batches are small
            while time.monotonic() < deadline:
                b = drv.read(timeout=0.5)
                if b is not None:
                    got.append(b)
        before = SampleBatch.concat(got)
        second = SerialPeer("csv", rate_hz=200, speed=4.0, seed=1)
        os.unlink(link)
        os.symlink(second.start(), link)
        info = drv.reconnect()
        assert info.unique_id == "SERSIM-1" and drv.stats.reconnects == 1
        drv.start()
        after = collect(drv, 100)
        assert len(after) >= 100 and after.t[0] > before.t[-1]  # the new device's clock restarted
        assert np.all(np.diff(after.t) > 0)
    finally:
        drv.stop()
        drv.close()
        first.stop()
        if second is not None:
            second.stop()
