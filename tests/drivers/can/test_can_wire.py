"""The lean DroneCAN codec against the dronecan package's own DSDL code, both ways."""

from __future__ import annotations

import dronecan
import numpy as np
import pytest
from dronecan import transport, uavcan
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.can import wire

RawIMU = uavcan.equipment.ahrs.RawIMU


def _dronecan_raw_imu(ts: int, interval: float, gyro, accel) -> RawIMU:
    m = RawIMU()
    m.timestamp.usec = ts
    m.integration_interval = interval
    m.rate_gyro_latest = list(gyro)
    m.rate_gyro_integral = [g * interval for g in gyro]
    m.accelerometer_latest = list(accel)
    m.accelerometer_integral = [a * interval for a in accel]
    return m


def test_constants_match_dronecan():
    assert RawIMU.default_dtid == wire.RAW_IMU_ID
    assert RawIMU.base_crc == wire.RAW_IMU_BASE_CRC
    assert uavcan.protocol.NodeStatus.default_dtid == wire.NODE_STATUS_ID
    assert uavcan.protocol.param.GetSet.default_dtid == wire.PARAM_GETSET_ID


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lean_encoder_produces_dronecans_frames(seed):
    rng = np.random.default_rng(seed)
    ts = int(rng.integers(0, 2**56))
    interval = float(np.float32(rng.uniform(1e-3, 0.02)))
    gyro = rng.normal(0, 1, 3)
    accel = rng.normal(0, 9, 3)
    tid = int(rng.integers(0, 32))
    ref = transport.Transfer(
        transfer_id=tid,
        source_node_id=42,
        payload=_dronecan_raw_imu(ts, interval, gyro, accel),
        transfer_priority=wire.DEFAULT_PRIORITY,
    )
    payload = wire.encode_raw_imu(np.array([ts]), np.array([interval]), gyro[None], accel[None])[0]
    assert payload == bytes(ref.payload)
    frames = wire.transfer_frames(payload, tid, wire.RAW_IMU_BASE_CRC)
    assert [bytes(f.bytes) for f in ref.to_frames()] == frames
    assert ref.to_frames()[0].message_id == wire.message_id(wire.RAW_IMU_ID, 42)


def test_lean_decoder_reads_dronecan_encoded_transfers():
    rng = np.random.default_rng(5)
    asm = wire.TransferAssembler(wire.RAW_IMU_BASE_CRC)
    expected = []
    for i in range(40):
        ts = 1_000_000 + 5000 * i
        gyro, accel = rng.normal(0, 1, 3), rng.normal(0, 9, 3)
        msg = _dronecan_raw_imu(ts, 0.005, gyro, accel)
        for f in transport.Transfer(transfer_id=i & 31, source_node_id=42, payload=msg).to_frames():
            asm.feed(f.bytes)
        # what dronecan itself decodes is the reference (float32 rounding included)
        expected.append(
            (
                ts,
                np.array(msg.accelerometer_integral) / np.float32(0.005),
                np.array(msg.rate_gyro_integral) / np.float32(0.005),
            )
        )
    arrays, rejected = wire.decode_raw_imu(asm.take())
    assert rejected == 0 and asm.malformed == 0
    assert arrays.timestamp_us.tolist() == [e[0] for e in expected]
    assert arrays.transfer_id.tolist() == [i & 31 for i in range(40)]
    np.testing.assert_allclose(arrays.accel, [e[1] for e in expected], rtol=1e-6)
    np.testing.assert_allclose(arrays.gyro, [e[2] for e in expected], rtol=1e-6)


def test_latest_values_used_without_integration_interval():
    payload = wire.encode_raw_imu(
        np.array([7]), np.array([0.0]), np.array([[0.5, -0.25, 1.0]]), np.array([[1.0, 2.0, 9.75]])
    )[0]
    arrays, rejected = wire.decode_raw_imu([(0, payload)])
    assert rejected == 0
    np.testing.assert_array_equal(arrays.accel, [[1.0, 2.0, 9.75]])  # exact in float16
    np.testing.assert_array_equal(arrays.gyro, [[0.5, -0.25, 1.0]])


def test_node_status_matches_dronecan_packing():
    msg = uavcan.protocol.NodeStatus(
        uptime_sec=123456, health=2, mode=3, sub_mode=0, vendor_specific_status_code=0xBEEF
    )
    ref = transport.Transfer(transfer_id=3, source_node_id=42, payload=msg)
    assert bytes(ref.payload) == wire.encode_node_status(123456, health=2, mode=3, vendor=0xBEEF)
    status = wire.decode_node_status(bytes(ref.payload))
    assert (status.uptime_s, status.health, status.mode) == (123456, 2, 3)
    # and dronecan decodes ours
    frames = [
        transport.Frame(ref.message_id, d)
        for d in wire.transfer_frames(wire.encode_node_status(99, 1, 2), 0, 0)
    ]
    t = transport.Transfer()
    t.from_frames(frames)
    assert (t.payload.uptime_sec, t.payload.health, t.payload.mode) == (99, 1, 2)
    assert dronecan.get_dronecan_data_type(t.payload).default_dtid == wire.NODE_STATUS_ID


def _transfer(i: int) -> list[bytes]:
    payload = wire.encode_raw_imu(
        np.array([1000 * i]),
        np.array([0.01]),
        np.array([[0.01 * i, 0, 0]]),
        np.array([[float(i), 0, 9.8]]),
    )[0]
    return wire.transfer_frames(payload, i, wire.RAW_IMU_BASE_CRC)


def test_lost_frame_and_bad_crc_are_counted_not_delivered():
    asm = wire.TransferAssembler(wire.RAW_IMU_BASE_CRC)
    t0, t1, t2 = _transfer(0), _transfer(1), _transfer(2)
    for f in t0:
        asm.feed(f)
    for k, f in enumerate(t1):
        if k != 3:  # a frame lost on the bus: the toggle bit breaks
            asm.feed(f)
    bad = [bytearray(f) for f in t2]
    bad[2][0] ^= 0x10  # a flipped bit inside: the CRC catches it
    for f in bad:
        asm.feed(f)
    for f in _transfer(3):
        asm.feed(f)
    arrays, rejected = wire.decode_raw_imu(asm.take())
    assert arrays.timestamp_us.tolist() == [0, 3000]
    assert asm.malformed >= 2 and rejected == 0


frame_bytes = st.binary(min_size=0, max_size=8)


@settings(max_examples=150, deadline=None)
@given(
    garbage=st.lists(st.lists(frame_bytes, max_size=4), min_size=6, max_size=6),
    flips=st.lists(st.tuples(st.integers(0, 5), st.integers(0, 6), st.integers(0, 63)), max_size=3),
)
def test_random_and_corrupt_frames_never_crash_nor_lie(garbage, flips):
    """Valid transfers with garbage frames between them and bit flips inside some:
    no exception, every delivered sample is one that was sent, untouched transfers
    all arrive, and garbage is counted."""
    transfers = [[bytearray(f) for f in _transfer(i)] for i in range(6)]
    corrupted = set()
    for which, frame, bit in flips:
        if bit // 8 < len(transfers[which][frame]) - 1:  # payload bits, not the tail byte
            transfers[which][frame][bit // 8] ^= 1 << (bit % 8)
            corrupted.add(which)
    asm = wire.TransferAssembler(wire.RAW_IMU_BASE_CRC)
    for i in range(6):
        for g in garbage[i]:
            asm.feed(g)
        for f in transfers[i]:
            asm.feed(f)
    arrays, rejected = wire.decode_raw_imu(asm.take())
    sent = {1000 * i: float(i) for i in range(6)}
    for ts, acc in zip(arrays.timestamp_us.tolist(), arrays.accel[:, 0], strict=True):
        assert ts in sent and acc == pytest.approx(sent[ts])
    delivered = set(arrays.timestamp_us.tolist())
    for i in range(6):
        # garbage that opened a transfer and never ended is superseded by the next start
        if i not in corrupted:
            assert 1000 * i in delivered
    if any(garbage):
        assert asm.malformed + rejected >= 1


def test_joining_mid_transfer_is_not_counted_as_malformed():
    asm = wire.TransferAssembler(wire.RAW_IMU_BASE_CRC)
    asm.reset()  # the stream starts while frames of transfer 0 are on the bus
    for f in _transfer(0)[3:] + _transfer(1):
        asm.feed(f)
    assert asm.malformed == 0
    assert [tid for tid, _ in asm.take()] == [1]
    for f in _transfer(2)[3:]:  # once in step, a missing start is malformed input
        asm.feed(f)
    assert asm.malformed == 4


@settings(max_examples=100, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.sampled_from(
                [
                    (20 << 24) | (1003 << 8) | 42,
                    (20 << 24) | (341 << 8) | 42,
                    (20 << 24) | (11 << 16) | (127 << 8) | 0x80 | 42,
                ]
            )
            | st.integers(0, 2**29 - 1),
            st.binary(max_size=8),
        ),
        max_size=80,
    )
)
def test_driver_frame_dispatch_takes_any_frame(frames):
    """Whatever arrives, the router's dispatch raises nothing and decoding stays sound."""
    import can

    from drivers.can.dronecan_driver import DroneCanDriver
    from drivers.device_string import parse_device_string

    d = DroneCanDriver(parse_device_string("can:virtual:unused?node=42"))
    d._streaming = True
    for cid, data in frames:
        d._on_frame(can.Message(arbitration_id=cid, data=data, is_extended_id=True))
    arrays, _ = wire.decode_raw_imu(d._imu.take())
    assert np.isfinite(arrays.accel).all() and np.isfinite(arrays.gyro).all()
