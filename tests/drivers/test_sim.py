"""The in-process simulated device ``sim:`` and the station firmware's convention."""

from __future__ import annotations

import time

import numpy as np
import pytest

from drivers.convention import Correction
from drivers.errors import (
    DeviceDisconnected,
    DeviceTimeout,
    UnknownParameter,
    WriteMismatch,
    WriteRefused,
)
from drivers.registry import open_driver
from drivers.sim import SimDriver, StationConvention


def collect(drv, n_samples: int, timeout: float = 10.0):
    from drivers.base import SampleBatch

    got, deadline = [], time.monotonic() + timeout
    while sum(map(len, got)) < n_samples and time.monotonic() < deadline:
        b = drv.read(timeout=0.2)
        if b is not None:
            got.append(b)
    return SampleBatch.concat(got)


@pytest.fixture
def sim():
    drivers = []

    def make(text: str = "sim:?seed=3&speed=50&rate=400") -> SimDriver:
        drv = open_driver(text)
        drv.open()
        drivers.append(drv)
        return drv

    yield make
    for d in drivers:
        d.stop()
        d.close()


def test_identity_and_stream(sim) -> None:
    drv = sim()
    assert drv.info.unique_id == "SIM-3" and drv.info.kind == "sim"
    drv.start()
    b = collect(drv, 2000)
    assert len(b) >= 2000
    dt = np.diff(b.t)
    assert np.allclose(dt, 1 / 400)  # device clock, no gaps
    assert b.t[0] == 0.0
    # still during warmup: |a| ≈ g within the simulated sensor errors, gyro ≈ bias
    norms = np.linalg.norm(b.accel, axis=1)
    assert abs(norms.mean() - 9.80665) < 0.5 and norms.std() < 0.05
    assert drv.stats.gaps == 0 and drv.stats.samples >= len(b)


def test_batches_are_paced_by_the_device_clock(sim) -> None:
    drv = sim("sim:?seed=1&speed=4&rate=200&batch_ms=20")
    drv.start()
    t0 = time.monotonic()
    b = collect(drv, 400)  # 2 s of device time at speed 4 → ~0.5 s of wall time
    wall = time.monotonic() - t0
    assert 0.35 < wall < 2.0
    sizes = [len(x) for x in [drv.read(timeout=1.0) for _ in range(25)] if x is not None]
    # ~20 ms of device time per batch (4 samples); a loaded machine stalls a few wake-ups
    assert len(sizes) >= 20 and float(np.median(sizes)) <= 8
    assert len(b) >= 400


def test_params_roundtrip_save_and_reboot(sim) -> None:
    drv = sim("sim:?seed=5")
    assert drv.get_param("ACC_M11") == 1.0
    stored = drv.set_param("ACC_OFF_X", 0.1234567891)
    assert stored == pytest.approx(0.1234567891, rel=1e-7)
    assert drv.get_param("ACC_OFF_X") == stored
    drv.set_param("GYR_OFF_Z", -0.02)
    drv.save_params()
    drv.set_param("ACC_M22", 1.05)  # not saved
    drv.reconnect()  # unplug and plug in: a reboot, unsaved values lost, saved ones kept
    assert drv.get_param("ACC_OFF_X") == stored
    assert drv.get_param("GYR_OFF_Z") == pytest.approx(-0.02)
    assert drv.get_param("ACC_M22") == 1.0
    assert drv.stats.reconnects == 1
    assert set(drv.list_params()) == set(StationConvention().param_names())


def test_uncorrected_stream_is_unchanged_by_writes(sim) -> None:
    """The device corrects its output with its params; the driver un-applies them."""
    drv = sim("sim:?seed=2&speed=50&rate=400")
    drv.start()
    before = collect(drv, 400)
    drv.set_param("ACC_OFF_X", 0.8)
    drv.set_param("ACC_M11", 1.2)
    drv.set_param("GYR_OFF_Y", 0.3)
    after = collect(drv, 400)
    # still device: raw means agree within noise although the device output moved a lot
    assert np.allclose(before.accel.mean(0), after.accel.mean(0), atol=0.01)
    assert np.allclose(before.gyro.mean(0), after.gyro.mean(0), atol=0.003)
    drv.set_corrected_output(True)
    time.sleep(0.05)
    drv.read_all()
    corrected = collect(drv, 400)
    expected_x = 1.2 * (after.accel[:, 0].mean() - 0.8)
    assert corrected.accel[:, 0].mean() == pytest.approx(expected_x, abs=0.02)
    assert corrected.gyro[:, 1].mean() == pytest.approx(after.gyro[:, 1].mean() - 0.3, abs=0.003)


def test_refused_unknown_mismatch_and_timeout(sim) -> None:
    drv = sim("sim:?refuse=ACC_OFF_Y&mismatch=GYR_M11&silent=ACC_M33&param_timeout=0.01")
    with pytest.raises(WriteRefused, match="write-protected") as err:
        drv.set_param("ACC_OFF_Y", 0.1)
    assert err.value.reason and err.value.name == "ACC_OFF_Y"
    with pytest.raises(WriteRefused, match="out of range"):
        drv.set_param("ACC_OFF_X", 50.0)
    with pytest.raises(UnknownParameter):
        drv.set_param("NOPE", 1.0)
    with pytest.raises(UnknownParameter):
        drv.get_param("NOPE")
    with pytest.raises(WriteMismatch) as mm:
        drv.set_param("GYR_M11", 1.1)
    assert mm.value.read_back != pytest.approx(1.1)
    with pytest.raises(DeviceTimeout):
        drv.set_param("ACC_M33", 1.1)
    # nothing hidden: refused/timed-out values are not stored
    assert drv.get_param("ACC_OFF_Y") == 0.0 and drv.get_param("ACC_M33") == 1.0


def test_unplug_drains_then_raises_and_reconnects(sim) -> None:
    drv = sim("sim:?seed=1&speed=50&rate=200&unplug_after=2")
    drv.start()
    got = []
    with pytest.raises(DeviceDisconnected, match="unplugged"):
        deadline = time.monotonic() + 20.0  # count time, not reads: batches are small
        while time.monotonic() < deadline:
            b = drv.read(timeout=0.5)
            if b is not None:
                got.append(b)
    t = np.concatenate([b.t for b in got])
    assert t[-1] == pytest.approx(2.0 - 1 / 200)  # every sample before the unplug arrived
    assert len(t) == 400
    with pytest.raises(DeviceDisconnected):
        drv.get_param("ACC_M11")
    drv.reconnect()
    assert drv.stats.reconnects == 1
    drv.start()
    assert collect(drv, 100, timeout=3).t[0] > t[-1]


def test_follow_prompt_moves_the_device(sim) -> None:
    drv = sim("sim:?seed=4&speed=100&rate=100&scripted=0&warmup=1&hold=1")
    target = np.array([0.0, 1.0, 0.0])
    drv.follow_prompt(target)
    drv.start()
    b = collect(drv, 600, timeout=10)  # 6 s device: warmup 1 s, move ~2 s, hold
    g = b.accel[-50:].mean(0)
    truth = drv.device.intrinsics
    a_true, _ = truth.true_from_raw(g[None], np.zeros((1, 3)))
    direction = a_true[0] / np.linalg.norm(a_true[0])
    assert direction @ target > 0.99


def test_convention_roundtrip() -> None:
    conv = StationConvention()
    rng = np.random.default_rng(0)
    c = Correction(
        np.eye(3) + rng.normal(0, 0.01, (3, 3)),
        rng.normal(0, 0.1, 3),
        np.eye(3) + rng.normal(0, 0.01, (3, 3)),
        rng.normal(0, 0.01, 3),
    )
    params = conv.to_params(c)
    assert list(params) == conv.param_names() and len(params) == 24
    back = conv.correction(params)
    for a, b in [
        (c.accel_matrix, back.accel_matrix),
        (c.accel_offset, back.accel_offset),
        (c.gyro_matrix, back.gyro_matrix),
        (c.gyro_offset, back.gyro_offset),
    ]:
        assert np.allclose(a, b)
    acc, gyr = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    ua, ug = back.unapply(*back.apply(acc, gyr))
    assert np.allclose(ua, acc) and np.allclose(ug, gyr)
    lim = conv.limits()
    assert lim["ACC_M11"][0] < 1 < lim["ACC_M11"][1] and lim["ACC_M12"][0] < 0 < lim["ACC_M12"][1]
