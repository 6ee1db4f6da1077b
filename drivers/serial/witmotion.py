"""WitMotion binary frames (JY901/WT901 family): ``0x55 TYPE d0..d7 SUM``.

SUM is the low byte of the sum of the 10 bytes before it. Types used:

* ``0x50`` time: YY MM DD hh mm ss ms(int16 LE) — time of day, ms resolution;
* ``0x51`` acceleration: ax ay az (int16 LE, ±16 g over 32768) and
  temperature TL TH (signed int16, ``T = ((TH << 8) | TL) / 100`` °C: WitMotion WT901
  datasheet v20-0702, 5.1.2 "Acceleration Output") — ``Parsed.temp``;
* ``0x52`` angular rate: wx wy wz (int16 LE, ±2000 °/s over 32768) and a
  fourth word (ignored: temperature again in the WT901 datasheet, 5.1.3, a voltage in
  other models' manuals). Models built on an MPU-6050 (JY-61, BWT61CL datasheet 6.1.1)
  scale the 0x51 temperature as ``/340 + 36.53`` instead: not this format.

One sample = an ``0x51`` frame and the ``0x52`` frame after it (before the
next ``0x51``); it is stamped by the ``0x50`` frame sent just before it, else
by its counter at the configured rate. Other frame types are skipped (not
malformed); bytes that are no frame are counted once per garbage run.
"""

from __future__ import annotations

import numpy as np

from drivers import units
from drivers.serial.frames import Parsed

HEADER = 0x55
TIME, ACCEL, GYRO = 0x50, 0x51, 0x52
FRAME = 11
ACCEL_LSB = 16.0 * units.STANDARD_GRAVITY / 32768.0  # m/s² per LSB
GYRO_LSB = 2000.0 * units.DEG / 32768.0  # rad/s per LSB
TEMP_LSB = 0.01  # °C per LSB
DAY_S = 86400.0  # the time frame's clock wraps at midnight


def _resolve_overlaps(cand: np.ndarray) -> np.ndarray:
    """Frame starts that do not overlap, preferring starts that continue a chain
    (another valid frame right after). Only runs a loop when candidates overlap,
    i.e. when a header+checksum happened to match inside real data (rare)."""
    if cand.size < 2 or np.all(np.diff(cand) >= FRAME):
        return cand
    chained = np.isin(cand + FRAME, cand)
    keep: list[int] = []
    last_end = -1
    for j, c in enumerate(cand.tolist()):
        if c < last_end:
            continue
        # an overlapping later candidate that chains beats one that does not
        nxt = j + 1
        if not chained[j] and nxt < cand.size and cand[nxt] < c + FRAME and chained[nxt]:
            continue
        keep.append(c)
        last_end = c + FRAME
    return np.array(keep, dtype=np.int64)


class WitMotionParser:
    """Bulk decoder of WitMotion frames; keeps an incomplete tail between chunks."""

    has_temp = True
    max_tail = 4096

    def __init__(self) -> None:
        self._tail = b""
        self._slot = 0

    def feed(self, chunk: bytes) -> Parsed:
        buf = self._tail + chunk if self._tail else chunk
        arr = np.frombuffer(buf, np.uint8)
        n = arr.shape[0]
        if n < FRAME:
            self._tail = buf
            return Parsed.empty(0, True)
        starts = np.flatnonzero(arr[: n - FRAME + 1] == HEADER)
        starts = starts[(arr[starts + 1] >= 0x50) & (arr[starts + 1] <= 0x5A)]
        if starts.size:
            ps = np.zeros(n + 1, np.int64)
            np.cumsum(arr, out=ps[1:])
            sums = (ps[starts + 10] - ps[starts]) & 0xFF
            starts = starts[sums == arr[starts + 10]]
        starts = _resolve_overlaps(starts)
        types = arr[starts + 1] if starts.size else np.empty(0, np.uint8)
        acc_i = np.flatnonzero(types == ACCEL)
        gyr_i = np.flatnonzero(types == GYRO)
        tim_i = np.flatnonzero(types == TIME)
        # gyro frame of each accel frame: the first gyro after it, before the next accel
        g_next = np.searchsorted(gyr_i, acc_i, side="right")
        has_g = g_next < gyr_i.size
        g_of = gyr_i[np.minimum(g_next, max(gyr_i.size - 1, 0))] if gyr_i.size else acc_i * 0
        a_next = np.append(acc_i[1:], np.iinfo(np.int64).max)
        complete = has_g & (g_of < a_next)
        ai, gi = acc_i[complete], g_of[complete]
        # everything after the last complete sample that may start the next one stays
        after = int(gi[-1]) + 1 if gi.size else 0
        rest = np.flatnonzero((types[after:] == TIME) | (types[after:] == ACCEL)) + after
        if rest.size:
            consumed = int(starts[rest[0]])
        else:
            consumed = int(starts[-1]) + FRAME if starts.size else 0
            # keep a header in the last bytes: a frame cut by the chunk end
            lo = max(consumed, n - FRAME + 1)
            cut = np.flatnonzero(arr[lo:] == HEADER)
            consumed = lo + int(cut[0]) if cut.size else n
        # accel frames whose gyro never came (another accel came first); one whose
        # next bytes are garbage is already counted with that garbage run
        orphan = np.flatnonzero(~complete & (starts[acc_i] < consumed))
        nxt = np.minimum(acc_i[orphan] + 1, starts.size - 1)
        adjacent = starts[nxt] == starts[acc_i[orphan]] + FRAME
        lost = int(np.count_nonzero(adjacent))
        self._tail = buf[consumed:]
        if len(self._tail) > self.max_tail:
            self._tail, consumed = b"", n
        malformed = self._garbage_runs(starts, consumed) + lost
        # samples
        m = ai.size
        k = self._slot + np.arange(m, dtype=np.int64)
        self._slot += m
        if m == 0:
            return Parsed.empty(malformed, True)
        a_words = self._words(arr, starts[ai])
        g_words = self._words(arr, starts[gi])
        accel = a_words[:, :3] * ACCEL_LSB
        temp = a_words[:, 3] * TEMP_LSB
        gyro = g_words[:, :3] * GYRO_LSB
        t = np.full(m, np.nan)
        if tim_i.size:
            tj = np.searchsorted(tim_i, ai) - 1
            # the accel frame (complete or not) before each sample's own
            pa = np.searchsorted(acc_i, ai) - 1
            prev_acc = np.where(pa >= 0, acc_i[np.maximum(pa, 0)], -1)
            fresh = (tj >= 0) & (tim_i[np.maximum(tj, 0)] > prev_acc)
            ts = starts[tim_i[np.maximum(tj, 0)]]
            hh, mm, ss = arr[ts + 5], arr[ts + 6], arr[ts + 7]
            ms = arr[ts + 8].astype(np.int64) | (arr[ts + 9].astype(np.int64) << 8)
            tod = hh * 3600.0 + mm * 60.0 + ss + ms * 1e-3
            t = np.where(fresh, tod, np.nan)
        return Parsed(t, k, accel, gyro, temp, malformed)

    @staticmethod
    def _words(arr: np.ndarray, starts: np.ndarray) -> np.ndarray:
        """(m, 4) int16 little-endian data words of the frames at ``starts``."""
        idx = starts[:, None] + 2 + np.arange(8)
        return arr[idx].copy().view("<i2").reshape(-1, 4).astype(np.float64)

    @staticmethod
    def _garbage_runs(starts: np.ndarray, consumed: int) -> int:
        """Runs of bytes before ``consumed`` that belong to no valid frame."""
        if consumed <= 0:
            return 0
        inside = starts[starts + FRAME <= consumed]
        if inside.size == 0:
            return 1
        gaps = int(inside[0] > 0) + int(np.count_nonzero(np.diff(inside) > FRAME))
        gaps += int(inside[-1] + FRAME < consumed)
        return gaps


def encode(
    accel: np.ndarray, gyro: np.ndarray, temp: np.ndarray | None = None, t: np.ndarray | None = None
) -> bytes:
    """Frames (time if ``t`` given, accel, gyro) per sample; accel m/s², gyro rad/s,
    temp °C, t seconds of day (wraps at 86400 s). Values saturate at the ranges."""
    n = accel.shape[0]
    temp = np.full(n, 25.0) if temp is None else temp
    per = 3 if t is not None else 2
    out = np.zeros((n, per, FRAME), np.uint8)
    out[:, :, 0] = HEADER

    def words(values: np.ndarray) -> np.ndarray:
        w = np.ascontiguousarray(np.clip(np.round(values), -32768, 32767).astype("<i2"))
        return w.view(np.uint8).reshape(n, 8)

    col = 0
    if t is not None:
        tod = np.mod(t, DAY_S)
        ms_total = np.round(tod * 1000).astype(np.int64) % int(DAY_S * 1000)
        secs, ms = np.divmod(ms_total, 1000)
        out[:, 0, 1] = TIME
        out[:, 0, 2:5] = (26, 1, 1)  # a fixed date: only the time of day is used
        out[:, 0, 5] = secs // 3600
        out[:, 0, 6] = (secs // 60) % 60
        out[:, 0, 7] = secs % 60
        out[:, 0, 8] = ms & 0xFF
        out[:, 0, 9] = ms >> 8
        col = 1
    out[:, col, 1] = ACCEL
    out[:, col, 2:10] = words(np.column_stack([accel / ACCEL_LSB, temp / TEMP_LSB]))
    out[:, col + 1, 1] = GYRO
    out[:, col + 1, 2:10] = words(np.column_stack([gyro / GYRO_LSB, np.full(n, 330.0)]))
    out[:, :, 10] = (out[:, :, :10].sum(axis=2, dtype=np.int64) & 0xFF).astype(np.uint8)
    return out.tobytes()
