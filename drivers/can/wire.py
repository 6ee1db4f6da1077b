"""Lean DroneCAN (UAVCAN v0) wire codec for the hot path: RawIMU and NodeStatus.

The ``dronecan`` package decodes through bit strings (~200 µs per RawIMU
message measured here), which would eat a core at 1 kHz. This module
reassembles multi-frame transfers per frame in plain Python (a few µs) and
decodes the payloads of a whole batch at once with a numpy structured dtype.
Services (GetSet, GetNodeInfo, ExecuteOpcode) are rare and go through
``dronecan``'s own DSDL code instead (see :mod:`drivers.can.dronecan_adapter`).

Layouts follow the DSDL definitions shipped with ``dronecan`` (the tests
check this module against ``dronecan.transport`` both ways):

* 29-bit CAN ID of a message frame: ``priority << 24 | data_type_id << 8 |
  0 << 7 | source_node_id``; of a service frame: ``priority << 24 |
  service_type_id << 16 | request << 15 | dest_node_id << 8 | 1 << 7 | source``.
* Tail byte (last data byte): start-of-transfer 0x80, end 0x40, toggle 0x20,
  transfer id 0x1F. A multi-frame transfer starts with the CRC-16-CCITT
  (seeded with the data type's signature CRC) of the payload, little-endian.
* ``uavcan.equipment.ahrs.RawIMU`` (id 1003), little-endian, 47 bytes before
  the (tail-optimised, usually empty) float16 covariance array: uint56
  timestamp µs, float32 integration_interval s, float16[3] rate_gyro_latest
  rad/s, float32[3] rate_gyro_integral rad, float16[3] accelerometer_latest
  m/s², float32[3] accelerometer_integral m/s.
* ``uavcan.equipment.device.Temperature`` (id 1110), 5 bytes, a single-frame transfer
  (no CRC): uint16 device_id, float16 temperature in kelvin (0.25 K steps near 300 K),
  uint8 error_flags (1 overheating, 2 overcooling).
"""

from __future__ import annotations

import binascii
import threading
from dataclasses import dataclass

import numpy as np

RAW_IMU_ID = 1003
TEMPERATURE_ID = 1110
KELVIN = 273.15  # °C = K - KELVIN
TEMPERATURE_SIZE = 5
NODE_STATUS_ID = 341
GET_NODE_INFO_ID = 1
PARAM_EXECUTE_OPCODE_ID = 10
PARAM_GETSET_ID = 11

#: CRC-16 of RawIMU's data type signature (dronecan's ``base_crc``), checked by the tests
RAW_IMU_BASE_CRC = 0x4E3E
DEFAULT_PRIORITY = 20

RAW_IMU_DTYPE = np.dtype(
    [
        ("timestamp", "u1", (7,)),
        ("interval", "<f4"),
        ("gyro_latest", "<f2", (3,)),
        ("gyro_integral", "<f4", (3,)),
        ("accel_latest", "<f2", (3,)),
        ("accel_integral", "<f4", (3,)),
    ]
)
RAW_IMU_SIZE = RAW_IMU_DTYPE.itemsize  # 47 bytes


# ---------------------------------------------------------------------- CAN ids
def message_id(data_type_id: int, source_node: int, priority: int = DEFAULT_PRIORITY) -> int:
    """29-bit CAN ID of a broadcast message frame."""
    return ((priority & 0x1F) << 24) | ((data_type_id & 0xFFFF) << 8) | (source_node & 0x7F)


def is_service(can_id: int) -> bool:
    return bool(can_id & 0x80)


def source_node(can_id: int) -> int:
    return can_id & 0x7F


def message_type(can_id: int) -> int:
    """Data type id of a (non-anonymous) message frame."""
    return (can_id >> 8) & 0xFFFF


def service_dest(can_id: int) -> int:
    return (can_id >> 8) & 0x7F


def crc16(payload: bytes, base_crc: int) -> int:
    """DroneCAN transfer CRC: CRC-16-CCITT (poly 0x1021) continued from ``base_crc``."""
    return binascii.crc_hqx(payload, base_crc)


# --------------------------------------------------------------- frame encoding
def transfer_frames(payload: bytes, transfer_id: int, base_crc: int) -> list[bytes]:
    """Split one transfer's payload into classic-CAN frame data (≤ 8 bytes each)."""
    tid = transfer_id & 0x1F
    if len(payload) <= 7:
        return [bytes(payload) + bytes([0xC0 | tid])]
    crc = crc16(payload, base_crc)
    body = bytes([crc & 0xFF, crc >> 8]) + payload
    chunks = [body[i : i + 7] for i in range(0, len(body), 7)]
    last = len(chunks) - 1
    return [
        chunk + bytes([(0x80 if i == 0 else 0) | (0x40 if i == last else 0) | ((i & 1) << 5) | tid])
        for i, chunk in enumerate(chunks)
    ]


def encode_raw_imu(
    timestamp_us: np.ndarray,
    interval_s: np.ndarray,
    gyro: np.ndarray,
    accel: np.ndarray,
) -> list[bytes]:
    """RawIMU payloads (47 bytes each) for n samples, vectorised.

    Args:
        timestamp_us: (n,) integer µs.
        interval_s: (n,) float integration interval, s.
        gyro: (n, 3) rad/s (mean over the interval; integral = mean × interval).
        accel: (n, 3) m/s², likewise.
    """
    n = len(timestamp_us)
    rec = np.zeros(n, dtype=RAW_IMU_DTYPE)
    ts = np.asarray(timestamp_us, dtype="<u8").reshape(n, 1).view(np.uint8)
    rec["timestamp"] = ts[:, :7]
    interval = np.asarray(interval_s, dtype=float)
    rec["interval"] = interval
    rec["gyro_latest"] = gyro
    rec["gyro_integral"] = gyro * interval[:, None]
    rec["accel_latest"] = accel
    rec["accel_integral"] = accel * interval[:, None]
    raw = rec.tobytes()
    return [raw[i * RAW_IMU_SIZE : (i + 1) * RAW_IMU_SIZE] for i in range(n)]


def encode_temperature(device_id: int, temp_c: float, error_flags: int = 0) -> bytes:
    """uavcan.equipment.device.Temperature payload (5 bytes) for a temperature in °C."""
    kelvin = np.asarray(temp_c + KELVIN, dtype="<f2").tobytes()
    return int(device_id).to_bytes(2, "little") + kelvin + bytes([error_flags & 0xFF])


def decode_temperature(payload: bytes) -> tuple[int, float, int] | None:
    """(device_id, °C, error_flags) of a Temperature payload; None when it is too short
    or the value is not finite."""
    if len(payload) < TEMPERATURE_SIZE:
        return None
    kelvin = float(np.frombuffer(payload[2:4], dtype="<f2")[0])
    if not np.isfinite(kelvin):
        return None
    return int.from_bytes(payload[:2], "little"), kelvin - KELVIN, payload[4]


def encode_node_status(uptime_s: int, health: int = 0, mode: int = 0, vendor: int = 0) -> bytes:
    """NodeStatus payload (7 bytes): uint32 uptime, health:2 mode:3 sub_mode:3, uint16 vendor.

    DSDL packs sub-byte fields from the most significant bit down.
    """
    flags = ((health & 0x3) << 6) | ((mode & 0x7) << 3)
    return int(uptime_s).to_bytes(4, "little") + bytes([flags]) + int(vendor).to_bytes(2, "little")


@dataclass(frozen=True)
class NodeStatus:
    uptime_s: int
    health: int
    mode: int


def decode_node_status(payload: bytes) -> NodeStatus | None:
    """None when the payload is too short to be a NodeStatus."""
    if len(payload) < 7:
        return None
    flags = payload[4]
    return NodeStatus(int.from_bytes(payload[:4], "little"), flags >> 6, (flags >> 3) & 0x7)


# --------------------------------------------------------------- reassembly
MARK = -1  # transfer id of an item put in by TransferAssembler.mark


class TransferAssembler:
    """Reassembles the transfers of one CAN ID (one type from one node), frame by frame.

    Completed transfers are appended to :attr:`done` as ``(transfer_id,
    payload)``, under a lock so that :meth:`take` from another thread loses
    none; broken transfers (lost frames, bad toggle, CRC
    mismatch, a new start before the end) are dropped and counted in
    :attr:`malformed`, never raised.
    """

    __slots__ = ("_buf", "_crc", "_lock", "_synced", "_tid", "_toggle", "done", "malformed")

    def __init__(self, base_crc: int) -> None:
        self._crc = base_crc
        self._buf: list[bytes] | None = None
        self._tid = 0
        self._toggle = 0
        self.done: list[tuple[int, bytes]] = []
        self._lock = threading.Lock()
        self.malformed = 0
        self._synced = True  # False after reset(): skip the tail of a transfer begun before

    def feed(self, data: bytes | bytearray) -> None:
        """One frame's data bytes (tail byte last)."""
        if not data:
            self.malformed += 1
            return
        tail = data[-1]
        if tail & 0x80:  # start of transfer
            self._synced = True
            if self._buf is not None:  # the previous one never ended
                self.malformed += 1
                self._buf = None
            if tail & 0x20:  # the first frame has toggle 0
                self.malformed += 1
                return
            if tail & 0x40:  # single-frame transfer: no CRC
                with self._lock:
                    self.done.append((tail & 0x1F, bytes(data[:-1])))
                return
            self._buf = [bytes(data[:-1])]
            self._tid = tail & 0x1F
            self._toggle = 0x20
            return
        buf = self._buf
        if buf is None:  # continuation of a transfer whose start we missed
            if self._synced:
                self.malformed += 1
            return
        if (tail & 0x1F) != self._tid or (tail & 0x20) != self._toggle:
            self.malformed += 1
            self._buf = None
            return
        buf.append(bytes(data[:-1]))
        self._toggle ^= 0x20
        if tail & 0x40:
            self._buf = None
            body = b"".join(buf)
            payload = body[2:]
            if len(body) < 3 or body[0] | (body[1] << 8) != crc16(payload, self._crc):
                self.malformed += 1
                return
            with self._lock:
                self.done.append((self._tid, payload))

    def mark(self, payload: bytes) -> None:
        """Put another message between the transfers, in arrival order (``transfer_id``
        :data:`MARK`), e.g. a temperature that holds for the samples after it."""
        with self._lock:
            self.done.append((MARK, payload))

    def take(self) -> list[tuple[int, bytes]]:
        """Hand over the completed ``(transfer_id, payload)`` pairs and start a new list."""
        with self._lock:
            out, self.done = self.done, []
        return out

    def reset(self) -> None:
        """Forget everything, e.g. when listening starts in the middle of a transfer."""
        self._buf = None
        with self._lock:
            self.done = []
        self._synced = False


@dataclass
class RawImuArrays:
    """Decoded RawIMU messages. Shapes: (n,) and (n, 3); SI units (µs for timestamps)."""

    timestamp_us: np.ndarray  # uint64
    transfer_id: np.ndarray  # int64, 0..31
    accel: np.ndarray  # m/s²
    gyro: np.ndarray  # rad/s
    index: np.ndarray | None = None  # position of each decoded message in the items given


def decode_raw_imu(items: list[tuple[int, bytes]]) -> tuple[RawImuArrays, int]:
    """Decode ``(transfer_id, payload)`` RawIMU transfers at once; returns the
    arrays and the number rejected.

    Accel/gyro are integral / interval where ``integration_interval > 0`` (the
    mean over the interval, DESIGN section 5), else the float16 latest values.
    Payloads that are too short, or whose values are not finite, are rejected.
    """
    pos = [i for i, (tid, p) in enumerate(items) if tid != MARK and len(p) >= RAW_IMU_SIZE]
    keep = [items[i] for i in pos]
    rejected = sum(1 for tid, _ in items if tid != MARK) - len(keep)
    raw = b"".join(p[:RAW_IMU_SIZE] for _, p in keep)
    rec = np.frombuffer(raw, dtype=RAW_IMU_DTYPE)
    tids = np.fromiter((tid for tid, _ in keep), dtype=np.int64, count=len(keep))
    n = len(rec)
    ts_bytes = np.zeros((n, 8), dtype=np.uint8)
    ts_bytes[:, :7] = rec["timestamp"]
    timestamp = ts_bytes.view("<u8").reshape(n)
    interval = rec["interval"].astype(np.float64)
    use_int = interval > 0
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        div = np.where(use_int, interval, 1.0)[:, None]
        accel = np.where(
            use_int[:, None], rec["accel_integral"] / div, rec["accel_latest"].astype(np.float64)
        )
        gyro = np.where(
            use_int[:, None], rec["gyro_integral"] / div, rec["gyro_latest"].astype(np.float64)
        )
    good = np.isfinite(accel).all(axis=1) & np.isfinite(gyro).all(axis=1) & np.isfinite(interval)
    rejected += int(n - good.sum())
    arrays = RawImuArrays(
        timestamp[good].astype(np.uint64),
        tids[good],
        accel[good].astype(np.float64),
        gyro[good].astype(np.float64),
        np.asarray(pos, dtype=np.int64)[good],
    )
    return arrays, rejected
