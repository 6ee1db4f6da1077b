"""Bytes → MAVLink messages → IMU sample arrays.

* :class:`FrameParser` feeds whatever bytes arrived to pymavlink's parser in
  one go and returns every complete message. Garbage is counted, and after a
  bad frame the parser restarts one byte past its start marker, so good frames
  that garbage seemed to cover are still found.
* :class:`ClockTracker` turns device tick counters into seconds: unwraps ms
  counters, detects a reboot (time going back) and counts gaps (jumps).
* :func:`decode_imu` turns a list of one IMU message type into arrays, in SI
  units (conversions from :mod:`drivers.units`).
"""

from __future__ import annotations

from dataclasses import dataclass
from operator import attrgetter

import numpy as np
from pymavlink.dialects.v20 import all as dialect

from drivers.units import MILLI_G, MILLIRAD, MS, US, untruncate

HIGHRES = "HIGHRES_IMU"
SCALED = ("SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3")  # IMU instance 0, 1, 2
RAW = "RAW_IMU"
IMU_TYPES = frozenset({HIGHRES, *SCALED, RAW})
MSG_IDS = {
    HIGHRES: dialect.MAVLINK_MSG_ID_HIGHRES_IMU,
    "SCALED_IMU": dialect.MAVLINK_MSG_ID_SCALED_IMU,
    "SCALED_IMU2": dialect.MAVLINK_MSG_ID_SCALED_IMU2,
    "SCALED_IMU3": dialect.MAVLINK_MSG_ID_SCALED_IMU3,
    RAW: dialect.MAVLINK_MSG_ID_RAW_IMU,
}
_BAD = dialect.MAVLink_bad_data
_UNKNOWN = dialect.MAVLink_unknown
_HEADER_MIN = dialect.HEADER_LEN_V1 + 2


class FrameParser:
    """Robust bulk MAVLink (v1 and v2) parser around pymavlink's ``MAVLink``.

    ``malformed`` counts rejected pieces (a run of non-frame bytes, a frame with
    a bad CRC/length); ``garbage_bytes`` the bytes skipped; ``unknown`` frames
    of message ids this dialect does not know (skipped like garbage because
    their CRC cannot be checked).
    """

    def __init__(self) -> None:
        self.mav = dialect.MAVLink(None)
        self.mav.robust_parsing = True
        self.messages = 0
        self.malformed = 0
        self.garbage_bytes = 0
        self.unknown = 0

    def feed(self, data: bytes) -> list[dialect.MAVLink_message]:
        """All complete messages in the bytes so far (partial frames are kept)."""
        mav = self.mav
        out: list[dialect.MAVLink_message] = []
        msg = mav.parse_char(data)
        while msg is not None:
            cls = type(msg)
            if cls is _BAD or cls is _UNKNOWN:
                self._reject(msg)
            else:
                out.append(msg)
            msg = mav.parse_char(b"")
        self.messages += len(out)
        return out

    def _reject(self, msg: dialect.MAVLink_message) -> None:
        mav = self.mav
        data = bytes(msg.get_msgbuf())
        if type(msg) is _UNKNOWN:
            self.unknown += 1
        else:
            self.malformed += 1
        if msg.get_type() == "BAD_DATA" and msg.reason == "Bad prefix":
            self.garbage_bytes += len(data)
            return
        # A frame-shaped piece that did not decode: it may have swallowed the
        # start of a good frame. Skip only its start marker and parse the rest again.
        self.garbage_bytes += 1
        mav.buf = bytearray(data[1:]) + mav.buf[mav.buf_index :]
        mav.buf_index = 0
        mav.expected_length = _HEADER_MIN


@dataclass
class ClockEvents:
    """What :meth:`ClockTracker.convert` saw in one call."""

    gaps: int = 0
    lost: int = 0
    reboots: int = 0
    #: indices where a new epoch (reboot) starts; split batches there
    epoch_starts: tuple[int, ...] = ()


class ClockTracker:
    """Device tick counter → seconds on the device clock.

    Args:
        tick_s: seconds per tick (1e-3 for ``time_boot_ms``, 1e-6 for ``time_usec``).
        modulus: counter wrap (2**32 for uint32 ms), or None for no wrap.
        reboot_s: a step back larger than this is a reboot. One IMU's stamps
            never go back on a single ordered link, so the default is any step back.
    """

    def __init__(self, tick_s: float, modulus: int | None = None, reboot_s: float = 0.0) -> None:
        self.tick_s = tick_s
        self.modulus = modulus
        self.reboot_ticks = reboot_s / tick_s
        self.last: int | None = None  # last raw tick
        self.offset = 0  # ticks added by unwrapping in this epoch
        self.period: float | None = None  # s, median spacing

    def convert(self, ticks: np.ndarray) -> tuple[np.ndarray, ClockEvents]:
        """(n,) int64 ticks → (n,) float64 s, with gap / reboot counts."""
        ticks = np.asarray(ticks, dtype=np.int64)
        events = ClockEvents()
        n = ticks.shape[0]
        if n == 0:
            return np.empty(0), events
        d = np.diff(ticks, prepend=ticks[0] if self.last is None else self.last)
        mod = self.modulus or 0
        wraps = np.zeros(n, dtype=np.int64)
        if mod:
            # a step of more than half the range is the counter wrapping, not a reboot
            wraps = (d < -mod // 2).astype(np.int64) - (d > mod // 2)
            d = d + wraps * mod
        reboot = d < -self.reboot_ticks
        c = np.cumsum(wraps)
        # ticks added by unwrapping; a reboot starts a new epoch at the device's own time
        last_reboot = np.maximum.accumulate(np.where(reboot, np.arange(n), -1))
        first_epoch = last_reboot < 0
        c_start = c[np.maximum(last_reboot, 0)]
        offset = np.where(first_epoch, self.offset + c * mod, (c - c_start) * mod)
        t = (ticks + offset).astype(np.float64) * self.tick_s
        self.offset = int(offset[-1])
        self.last = int(ticks[-1])
        if reboot.any():
            starts = np.flatnonzero(reboot)
            events.reboots = int(starts.size)
            events.epoch_starts = tuple(int(i) for i in starts)
        dt = d * self.tick_s
        ok = ~reboot
        steps = dt[ok & (d > 0)]
        if steps.size >= 8:
            self.period = float(np.median(steps))
        if self.period:
            jump = ok & (dt > 1.5 * self.period)
            events.gaps = int(np.count_nonzero(jump))
            if events.gaps:
                events.lost = int(np.sum(np.rint(dt[jump] / self.period) - 1))
        return t, events


@dataclass
class ImuArrays:
    """Decoded messages of one IMU source: ticks (n,), accel/gyro (n, 3) SI, temp (n,) or None."""

    ticks: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    temp: np.ndarray | None


_HIGHRES_GET = attrgetter(
    "time_usec", "xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "temperature", "fields_updated"
)
_SCALED_GET = attrgetter(
    "time_boot_ms", "xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "temperature"
)
_RAW_GET = attrgetter("time_usec", "xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "temperature")
_TEMP_BIT = 0x1000  # HIGHRES_IMU fields_updated: temperature present


def tick_units(msg_type: str) -> tuple[float, int | None]:
    """(seconds per tick, counter modulus) of a source's timestamp."""
    return (MS, 2**32) if msg_type in SCALED else (US, None)


def decode_imu(msg_type: str, msgs: list, compensate_truncation: bool = True) -> ImuArrays:
    """Messages of one type → arrays in SI.

    HIGHRES_IMU: float m/s², rad/s, °C, µs. SCALED_IMU/2/3 and RAW_IMU (as
    ArduPilot fills it): int16 mG and mrad/s, temperature in c°C (0 = none),
    with the C-cast truncation compensated (:func:`drivers.units.untruncate`).
    """
    if msg_type == HIGHRES:
        a = np.array(list(map(_HIGHRES_GET, msgs)), dtype=np.float64).reshape(-1, 9)
        ticks = np.array([m.time_usec for m in msgs], dtype=np.int64)
        has_temp = (a[:, 8].astype(np.int64) & _TEMP_BIT) != 0
        temp = a[:, 7] if has_temp.all() else None
        return ImuArrays(ticks, a[:, 1:4], a[:, 4:7], temp)
    getter = _RAW_GET if msg_type == RAW else _SCALED_GET
    a = np.array(list(map(getter, msgs)), dtype=np.int64).reshape(-1, 8)
    if compensate_truncation:
        acc, gyr = untruncate(a[:, 1:4], MILLI_G), untruncate(a[:, 4:7], MILLIRAD)
    else:
        acc, gyr = a[:, 1:4] * MILLI_G, a[:, 4:7] * MILLIRAD
    # c°C; 0 = "not sent" (the MAVLink 2 extension's default): NaN there, None if never sent
    sent = a[:, 7] != 0
    temp = None
    if sent.any():
        temp = np.where(sent, a[:, 7] * 0.01, np.nan)
    return ImuArrays(a[:, 0], acc, gyr, temp)
