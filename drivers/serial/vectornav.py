"""VectorNav ``$VNIMU`` ASCII lines: decode in bulk, and encode (for the simulated peer).

``$VNIMU,magX,magY,magZ,accX,accY,accZ,gyrX,gyrY,gyrZ,temp,pres*CS``: mag in
gauss, accel in m/s², gyro in rad/s, temperature in °C, pressure in kPa;
CS = XOR of the bytes between ``$`` and ``*`` (two hex digits). The field list is
VectorNav's register 54 "IMU Measurements" (VN-100 User Manual UM001, section 6.1.1,
async header ``IMU``): MagX..Z, AccelX..Z, GyroX..Z, Temp (°C, the IMU's
temperature), Pressure — the temperature is ``Parsed.temp``.

Every sample the device sent counts, good or not (the sample counter ``k``
stamps streams without time): a line with a bad checksum is one sample; a
torn line — its end lost with its newline, so the next line follows on the
same line — is one more ``$V`` in that line; a line whose start was lost
leaves a tail ending in ``*HH``; garbage bytes before a line or on a line of
their own are no sample (:meth:`VectorNavParser.fragment_slots`).

VNIMU carries no time. Two ways to stamp it (docs/serial-protocol.md):

* a twelfth field ``T<µs>`` appended after the pressure (the device's
  microsecond clock as a 32-bit counter, wrapping at 2³² µs), as the station's
  simulated VectorNav sends and a device can be set up to send; or
* no time field: the sample counter at the configured rate (``rate=HZ`` in the
  device string). Then lost bytes cannot be told from a slower clock; corrupt
  lines still count as a sample slot each.

The host's arrival time is never used.
"""

from __future__ import annotations

import numpy as np

from drivers.serial.frames import (
    COMMA,
    DOLLAR,
    HEX_VALUE,
    NUMERIC,
    STAR,
    LineParser,
    Lines,
    Parsed,
    charset,
    checksum_lines,
)

PREFIX = b"$VNIMU,"
BASE_FIELDS = 11  # mag 3, accel 3, gyro 3, temp, pressure
TIME_WRAP_S = 2**32 * 1e-6  # the time field's 32-bit µs counter wraps here
_ALLOWED = charset(NUMERIC + b"T")
_T = ord("T")
_V = ord("V")


class VectorNavParser(LineParser):
    """Bulk decoder of ``$VNIMU`` lines. ``time_field``: None = detect from the
    first good line, then hold to it (lines of the other shape are malformed)."""

    has_temp = True

    def __init__(self, time_field: bool | None = None) -> None:
        super().__init__()
        self.time_field = time_field

    def _decode(self, lines: Lines) -> Parsed:
        m = len(lines)
        if m == 0:
            return Parsed.empty(0, True)
        arr, s, e = lines.arr, lines.starts, lines.ends
        n = arr.shape[0]
        per_line = self.fragment_slots(lines)
        total = int(per_line.sum())
        # the good sample of a line is its last fragment: k = slots before it + its own - 1
        slots = self._slot + np.cumsum(per_line) - 1
        self._slot += total
        star = e - 3
        ok = lines.starts_with(PREFIX) & (star > s + len(PREFIX))
        star_c = np.clip(star, 0, n - 1)
        ok &= arr[star_c] == STAR
        hi = HEX_VALUE[arr[np.minimum(star_c + 1, n - 1)]]
        lo = HEX_VALUE[arr[np.minimum(star_c + 2, n - 1)]]
        ok &= (hi >= 0) & (lo >= 0)
        ok &= lines.xor_between(s + 1, star_c) == (hi * 16 + lo)
        ps = s + len(PREFIX)
        commas = lines.prefix_count(arr == COMMA)
        bad = lines.prefix_count(~_ALLOWED[arr])
        tees = lines.prefix_count(arr == _T)
        nfields = commas[star_c] - commas[np.minimum(ps, n)] + 1
        ok &= bad[star_c] - bad[np.minimum(ps, n)] == 0
        if self.time_field is None and ok.any():
            self.time_field = bool(nfields[np.argmax(ok)] == BASE_FIELDS + 1)
        with_time = bool(self.time_field)
        ok &= nfields == BASE_FIELDS + with_time
        n_t = tees[star_c] - tees[np.minimum(ps, n)]
        cpos = np.flatnonzero(arr == COMMA)
        if with_time:
            # exactly one T, right after the last comma
            j = np.searchsorted(cpos, star_c) - 1
            lc = cpos[np.maximum(j, 0)] if cpos.size else np.zeros(m, np.int64)
            ok &= (n_t == 1) & (arr[np.minimum(lc + 1, n - 1)] == _T)
        else:
            ok &= n_t == 0
        good = np.flatnonzero(ok)
        values = self._numbers(lines, cpos, ps[good], star_c[good], with_time)
        if values is None:  # something odd in the text: decode line by line
            values, keep = self._numbers_slow(lines, good, ps, star_c, with_time)
            good = good[keep]
        finite = np.all(np.isfinite(values), axis=1)
        values, good = values[finite], good[finite]
        t = values[:, 7] * 1e-6 if with_time else np.full(good.size, np.nan)
        return Parsed(
            t,
            slots[good],
            values[:, 0:3].copy(),
            values[:, 3:6].copy(),
            values[:, 6].copy(),
            malformed=int(total - good.size + np.count_nonzero(per_line == 0)),
        )

    @staticmethod
    def fragment_slots(lines: Lines) -> np.ndarray:
        """(m,) samples the device sent in each newline-delimited line: its ``$V``
        starts (each a sample, torn or whole) plus one when the bytes before its
        first ``$`` end like a line (``*HH``: the tail of a sample whose start was
        lost). Garbage without either counts 0."""
        arr, e = lines.arr, lines.ends
        seg = lines.segs if lines.segs is not None else lines.starts
        n = arr.shape[0]
        dv = np.zeros(n, bool)
        dv[:-1] = (arr[:-1] == DOLLAR) & (arr[1:] == _V)
        starts_v = lines.prefix_count(dv)
        count = starts_v[e] - starts_v[seg]
        dollars = np.append(np.flatnonzero(arr == DOLLAR), n)  # n: "no $ after here"
        first = dollars[np.searchsorted(dollars, seg)]
        head_end = np.minimum(first, e)
        h3 = np.maximum(head_end - 3, 0)
        tail = (head_end - seg >= 3) & (arr[h3] == STAR)
        tail &= (HEX_VALUE[arr[np.minimum(h3 + 1, n - 1)]] >= 0) & (
            HEX_VALUE[arr[np.minimum(h3 + 2, n - 1)]] >= 0
        )
        return count + tail

    def _junk_slots(self, junk: bytes) -> int:
        lines = Lines(np.frombuffer(junk + b"\n", np.uint8), np.zeros(1, np.int64),
                      np.array([len(junk.rstrip(b"\r"))]), np.zeros(1, np.int64))  # fmt: skip
        return int(self.fragment_slots(lines)[0])

    @staticmethod
    def _numbers(
        lines: Lines, cpos: np.ndarray, ps: np.ndarray, star: np.ndarray, with_time: bool
    ) -> np.ndarray | None:
        """(m, 7 or 8): accel, gyro, temp[, time µs] of validated lines, parsed in one
        call. Only these fields are converted (mag and pressure are not used)."""
        nv = 7 + with_time
        if ps.size == 0:
            return np.empty((0, nv))
        f = np.searchsorted(cpos, ps)  # each line's first payload comma
        seg_s = [cpos[f + 2] + 1]  # accel x starts after the third comma (after mag z)
        seg_e = [cpos[f + 9]]  # temp ends at the comma before the pressure
        if with_time:
            seg_s.append(cpos[f + 10] + 2)  # past ",T"
            seg_e.append(star)
        text = lines.extract(np.column_stack(seg_s).ravel(), np.column_stack(seg_e).ravel())
        try:
            values = np.fromstring(text, sep=",")
        except ValueError:
            return None
        if values.size != ps.size * nv:
            return None
        return values.reshape(ps.size, nv)

    @staticmethod
    def _numbers_slow(
        lines: Lines, good: np.ndarray, ps: np.ndarray, star: np.ndarray, with_time: bool
    ) -> tuple[np.ndarray, np.ndarray]:
        nf = BASE_FIELDS + with_time
        cols = list(range(3, 10)) + ([11] if with_time else [])
        rows, keep = [], []
        for i in good:
            fields = lines.arr[ps[i] : star[i]].tobytes().split(b",")
            if with_time and len(fields) == nf:
                fields[-1] = fields[-1][1:]  # the "T" checked by the caller
            try:
                row = [float(fields[c]) for c in cols] if len(fields) == nf else None
            except ValueError:
                row = None
            keep.append(row is not None)
            if row is not None:
                rows.append(row)
        return np.array(rows, dtype=float).reshape(-1, len(cols)), np.array(keep, dtype=bool)


def encode(
    accel: np.ndarray,
    gyro: np.ndarray,
    temp: np.ndarray | None = None,
    t_us: np.ndarray | None = None,
    mag: np.ndarray | None = None,
    pressure_kpa: float = 101.325,
) -> bytes:
    """``$VNIMU`` lines for (n, 3) accel m/s², gyro rad/s, (n,) temp °C and
    optional (n,) int device time in µs (sent as the ``T`` field, mod 2³²)."""
    n = accel.shape[0]
    mag = np.zeros((n, 3)) if mag is None else mag
    temp = np.full(n, 25.0) if temp is None else temp
    cols = np.column_stack([mag, accel, gyro, temp, np.full(n, pressure_kpa)])
    fmt = "VNIMU,%+.4f,%+.4f,%+.4f,%+.5f,%+.5f,%+.5f,%+.6f,%+.6f,%+.6f,%+.1f,%+.3f"
    if t_us is None:
        bodies = [fmt % tuple(row) for row in cols.tolist()]
    else:
        stamps = (np.asarray(t_us, np.int64) % 2**32).tolist()
        bodies = [
            f"{fmt % tuple(row)},T{ts}" for row, ts in zip(cols.tolist(), stamps, strict=True)
        ]
    return checksum_lines([b.encode() for b in bodies])
