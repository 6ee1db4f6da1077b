"""The DBC-described CAN IMU: mapping, vectorised decoding, parameter frames, the driver."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.base import SampleBatch
from drivers.can.dbc import (
    DbcMapping,
    DbcSampleDecoder,
    MappingError,
    encode_sample_frames,
    extract_signal,
    frames_to_u64,
)
from drivers.errors import (
    DeviceDisconnected,
    DeviceTimeout,
    UnknownParameter,
    WriteMismatch,
    WriteRefused,
)
from drivers.units import DEG, STANDARD_GRAVITY

MAP = "configs/can/imu.toml"
FAST = f"protocol=dbc&map={MAP}&timeout=0.4&offline=1.2&discover=1.0"


@pytest.fixture(scope="module")
def mapping(repo_root) -> DbcMapping:
    return DbcMapping.load(repo_root / MAP)


def collect(driver, seconds: float) -> SampleBatch:
    batches, deadline = [], time.monotonic() + seconds
    while time.monotonic() < deadline:
        b = driver.read(timeout=0.05)
        if b is not None:
            batches.append(b)
    return SampleBatch.concat(batches)


# ------------------------------------------------------------------ mapping
def test_mapping_names_the_dbc_signals(mapping):
    assert [m.name for m in mapping.frames] == ["IMU_ACCEL", "IMU_GYRO", "IMU_TIME"]
    assert mapping.units["accel"] == (STANDARD_GRAVITY, 0.0)
    assert mapping.units["gyro"] == (DEG, 0.0)
    assert mapping.params.ids["imu.acc.off_x"] == 1


def test_mapping_errors_are_typed(tmp_path, repo_root):
    with pytest.raises(MappingError, match="cannot read"):
        DbcMapping.load(tmp_path / "missing.toml")
    text = (repo_root / MAP).read_text().replace('"ACC_Y"', '"ACC_Q"')
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    with pytest.raises(MappingError, match="ACC_Q"):
        DbcMapping.load(bad, repo_root / "configs/can/imu.dbc")
    bad.write_text((repo_root / MAP).read_text().replace('accel = "g"', 'accel = "furlong"'))
    with pytest.raises(MappingError, match="furlong"):
        DbcMapping.load(bad, repo_root / "configs/can/imu.dbc")


@settings(max_examples=60, deadline=None)
@given(st.lists(st.binary(min_size=8, max_size=8), min_size=1, max_size=20))
def test_vectorised_signals_equal_cantools(mapping, frames):
    words = frames_to_u64(frames)
    for msg in [*mapping.frames, mapping.params.request, mapping.params.ack]:
        for sig in msg.signals:
            ours = extract_signal(sig, words)
            ref = [msg.decode(f, decode_choices=False)[sig.name] for f in frames]
            np.testing.assert_allclose(ours, ref, rtol=1e-12, equal_nan=True)


def test_encode_decode_round_trip_in_si(mapping):
    rng = np.random.default_rng(0)
    n = 50
    ts = 2**32 - 100_000 + 5000 * np.arange(n)  # the 32-bit µs counter wraps inside
    accel = rng.normal(0, 9.81, (n, 3))
    gyro = rng.normal(0, 1.0, (n, 3))
    temp = 25 + rng.normal(0, 1, n)
    frames = encode_sample_frames(mapping, ts, np.arange(n), accel, gyro, temp)
    index = mapping.frame_index()
    s = DbcSampleDecoder(mapping).decode([(index[fid], d) for fid, d in frames])
    assert len(s.accel) == n
    np.testing.assert_allclose(s.accel, accel, atol=0.5 * 0.0001220703125 * STANDARD_GRAVITY + 1e-9)
    np.testing.assert_allclose(s.gyro, gyro, atol=0.5 * 0.0152587890625 * DEG + 1e-9)
    np.testing.assert_allclose(s.temp, temp, atol=0.005 + 1e-9)
    assert s.timestamp_us.tolist() == (ts % 2**32).tolist()
    assert s.counter.tolist() == list(range(n))


def test_incomplete_samples_are_dropped_and_frames_wait_for_the_next_batch(mapping):
    n = 6
    frames = encode_sample_frames(
        mapping,
        1000 * np.arange(n),
        np.arange(n),
        np.zeros((n, 3)),
        np.zeros((n, 3)),
        np.full(n, 20.0),
    )
    index = mapping.frame_index()
    items = [(index[fid], d) for fid, d in frames]
    del items[4]  # the gyro frame of sample 1
    items[7] = (items[7][0], items[7][1][:3])  # a torn frame in sample 2
    dec = DbcSampleDecoder(mapping)
    first = dec.decode(items[:10])  # ends inside sample 3
    second = dec.decode(items[10:])
    assert first.counter.tolist() == [0] and dec.malformed == 1
    assert second.counter.tolist() == [3, 4, 5]


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 2), st.binary(max_size=8)), max_size=60))
def test_random_frames_never_crash(mapping, items):
    dec = DbcSampleDecoder(mapping)
    s = dec.decode(items)
    assert len(s.accel) <= sum(1 for k, _ in items if k == 2)
    short = sum(1 for _, d in items if len(d) < 8)
    assert dec.malformed == short
    assert np.isfinite(s.accel).all() and np.isfinite(s.gyro).all()


# ------------------------------------------------------------------- driver
def test_identity_and_stream(make_node, open_can):
    node = make_node("dbc", rate_hz=200)
    for axis in "xyz":
        node.params[f"imu.acc.m_{axis}{axis}"].value = 1.2
    d = open_can(FAST)
    assert d.info.kind == "canimu" and d.info.unique_id == f"canimu-{node.serial}"
    assert d.info.identity_source == "device"  # its serial signal
    d.start(100)
    b = collect(d, 0.8)
    assert len(b) > 40
    np.testing.assert_allclose(np.diff(b.t), 0.01, atol=2e-6)
    assert b.temp is not None and np.all(np.abs(b.temp - 25) < 1)
    true_acc, _ = node.device.intrinsics.true_from_raw(b.accel, b.gyro)
    # 16-bit samples in g: a quantum is 1.2e-3 m/s²; the stored 1.2 scale is un-applied
    assert np.median(np.linalg.norm(true_acc, axis=1)) == pytest.approx(9.80665, abs=0.05)
    assert d.stats.gaps == 0 and d.stats.malformed == 0
    node.skip = 3
    collect(d, 0.3)
    assert d.stats.gaps == 1 and d.stats.lost_samples == 3


def test_params(make_node, open_can):
    node = make_node("dbc", refuse=["imu.gyr.off_x"])
    d = open_can(FAST)
    node.ignore.add("imu.gyr.off_y")
    assert d.set_param("imu.acc.off_x", 0.25) == pytest.approx(0.25)
    assert node.params["imu.acc.off_x"].value == pytest.approx(0.25)
    with pytest.raises(WriteMismatch) as exc:
        d.set_param("imu.acc.m_xx", 2.0)
    assert exc.value.read_back == pytest.approx(1.5)
    with pytest.raises(WriteRefused):
        d.set_param("imu.gyr.off_x", 0.01)
    with pytest.raises(UnknownParameter):
        d.get_param("not.mapped")
    with pytest.raises(DeviceTimeout):
        d.get_param("imu.gyr.off_y")
    node.ignore.clear()
    d.save_params()
    assert node.saves == 1 and node.reboot_values()["imu.acc.off_x"] == pytest.approx(0.25)
    assert math.isclose(d.list_params()["imu.acc.off_x"], 0.25, rel_tol=1e-6)


def test_unplug(make_node, open_can):
    node = make_node("dbc")
    d = open_can(FAST)
    d.start()
    batches = [collect(d, 0.3)]
    node.unplug()
    with pytest.raises(DeviceDisconnected):
        for _ in range(50):
            b = d.read(timeout=0.1)
            if b is not None:
                batches.append(b)
    got = SampleBatch.concat(batches)
    assert got.t[-1] == pytest.approx(node.last_timestamp_us * 1e-6)
    assert d.stats.lost_samples == 0


def test_no_imu_on_the_bus(open_can):
    from drivers.errors import DeviceNotFound

    with pytest.raises(DeviceNotFound, match="no frame"):
        open_can(FAST.replace("discover=1.0", "discover=0.2"))


def test_imu_reboot_restarts_the_clock_and_restores_saved_params(make_node, open_can):
    node = make_node("dbc")
    d = open_can(FAST)
    d.set_param("imu.gyr.m_zz", 1.2)  # not saved
    d.start()
    collect(d, 0.3)
    node.reboot()
    # the driver notices the restart and re-reads the params; on a loaded machine
    # that can take longer than a fixed window, so wait for it (bounded)
    got, deadline = [], time.monotonic() + 10.0
    while time.monotonic() < deadline:
        got.append(collect(d, 0.2))
        if d.stats.reboots >= 1 and d._params["imu.gyr.m_zz"] == pytest.approx(1.0):
            break
    got.append(collect(d, 0.2))
    b = SampleBatch.concat(got)
    assert d.stats.reboots == 1 and d.stats.gaps == 0
    assert d._params["imu.gyr.m_zz"] == pytest.approx(1.0)  # the saved (default) value again
    assert b.t.min() < 0.5


def _next_timestamp_s(node, timeout: float = 5.0) -> float:
    """Device time (s) of a sample sent after now."""
    sent, deadline = node.sent_samples, time.monotonic() + timeout
    while node.sent_samples <= sent + 5:
        assert time.monotonic() < deadline, "the simulated IMU sends nothing"
        time.sleep(0.02)
    return node.last_timestamp_us * 1e-6


@pytest.mark.parametrize("protocol", ["dbc", "dronecan"])
def test_a_unit_plugged_back_keeps_its_clock_whatever_another_unit_did(make_node, protocol):
    """One simulated node plays two units: the other unit's power cycle restarts the
    other unit's clock only; the first one, back without a power cycle, ran on."""
    node = make_node(protocol, seed=1, speed=10.0)
    time.sleep(0.3)  # seconds of device time: well past a restarted clock's first samples
    t_own = _next_timestamp_s(node)
    assert t_own > 1.0
    node.unplug()
    node.replug(unique_seed=99, power_cycle=True)
    assert _next_timestamp_s(node) < t_own  # the other unit booted: its clock from 0
    node.unplug()
    node.replug(unique_seed=1, power_cycle=False)
    assert _next_timestamp_s(node) > t_own  # its own clock ran on
    node.unplug()
    node.replug(power_cycle=True)
    assert _next_timestamp_s(node) < t_own  # and a power cycle of its own restarts it
