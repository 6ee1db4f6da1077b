"""CSV text lines from a microcontroller: ``t,ax,ay,az,gx,gy,gz[,temp]``.

Columns and units are configurable (device-string options ``columns``,
``t_unit``, ``accel_unit``, ``gyro_unit``); every conversion to SI goes
through the constants of :mod:`drivers.units`. A column named ``_`` is
ignored. Without a ``t`` column the samples are stamped by their counter at
the configured rate. A header line equal to the column names is skipped
without being counted as malformed.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from drivers import units
from drivers.errors import DriverError
from drivers.serial.frames import COMMA, NUMERIC, LineParser, Lines, Parsed, charset

DEFAULT_COLUMNS = ("t", "ax", "ay", "az", "gx", "gy", "gz", "temp")
KNOWN_COLUMNS = {"t", "ax", "ay", "az", "gx", "gy", "gz", "temp", "_"}
TIME_UNITS = {"s": 1.0, "ms": units.MS, "us": units.US}
ACCEL_UNITS = {"m/s2": 1.0, "m/s^2": 1.0, "g": units.STANDARD_GRAVITY, "mg": units.MILLI_G}
GYRO_UNITS = {"rad/s": 1.0, "deg/s": units.DEG, "mrad/s": units.MILLIRAD}
_ALLOWED = charset(NUMERIC)


class CsvFormatError(DriverError):
    code = "bad_csv_format"


def _factor(table: dict[str, float], unit: str, what: str) -> float:
    try:
        return table[unit]
    except KeyError:
        raise CsvFormatError(
            f"unknown {what} unit {unit!r}", hint=f"use one of {', '.join(table)}"
        ) from None


class CsvParser(LineParser):
    """Bulk decoder of numeric CSV lines (see the module docstring).

    ``columns`` may end with ``temp``; lines with exactly ``len(columns) - 1``
    fields are accepted when the last column is ``temp`` (temperature is
    optional, as in DESIGN section 4).
    """

    def __init__(
        self,
        columns: Sequence[str] = DEFAULT_COLUMNS,
        t_unit: str = "s",
        accel_unit: str = "m/s2",
        gyro_unit: str = "rad/s",
    ) -> None:
        super().__init__()
        cols = [c.strip().lower() for c in columns]
        unknown = [c for c in cols if c not in KNOWN_COLUMNS]
        missing = [c for c in ("ax", "ay", "az", "gx", "gy", "gz") if c not in cols]
        if (
            unknown
            or missing
            or len(set(c for c in cols if c != "_")) != len([c for c in cols if c != "_"])
        ):
            raise CsvFormatError(
                f"bad CSV columns {','.join(cols)!r}",
                hint="name each of ax,ay,az,gx,gy,gz once; optional t, temp; _ to skip a column",
            )
        self.columns = cols
        self.header = ",".join(cols).encode()
        self._idx = {c: i for i, c in enumerate(cols)}
        self._t_scale = _factor(TIME_UNITS, t_unit, "time")
        self._a_scale = _factor(ACCEL_UNITS, accel_unit.lower(), "accelerometer")
        self._g_scale = _factor(GYRO_UNITS, gyro_unit.lower(), "gyroscope")
        self.has_temp = "temp" in cols
        self._optional_temp = cols[-1] == "temp"

    def _decode(self, lines: Lines) -> Parsed:
        m = len(lines)
        if m == 0:
            return Parsed.empty(0, self.has_temp)
        arr, s, e = lines.arr, lines.starts, lines.ends
        slots = self._slots(m)
        nfields = lines.prefix_count(arr == COMMA)
        nfields = nfields[e] - nfields[s] + 1
        bad = lines.prefix_count(~_ALLOWED[arr])
        clean = bad[e] - bad[s] == 0
        full = len(self.columns)
        parts = []
        for nf in (full, full - 1) if self._optional_temp else (full,):
            sel = np.flatnonzero(clean & (nfields == nf))
            if sel.size:
                values = self._numbers(lines, sel, nf)
                parts.append((sel, values))
        headers = 0
        if not clean.all():  # header lines are not malformed
            for i in np.flatnonzero(~clean):
                if lines.line(int(i)).replace(b" ", b"").lower() == self.header:
                    headers += 1
        good = np.concatenate([p[0] for p in parts]) if parts else np.empty(0, np.int64)
        order = np.argsort(good, kind="stable")
        rows_t, rows_a, rows_g, rows_temp, goods = [], [], [], [], []
        for sel, values in parts:
            finite = np.all(np.isfinite(values), axis=1)
            sel, values = sel[finite], values[finite]
            i = self._idx
            rows_a.append(values[:, [i["ax"], i["ay"], i["az"]]] * self._a_scale)
            rows_g.append(values[:, [i["gx"], i["gy"], i["gz"]]] * self._g_scale)
            rows_t.append(
                values[:, i["t"]] * self._t_scale if "t" in i else np.full(sel.size, np.nan)
            )
            if self.has_temp:
                has = i["temp"] < values.shape[1]
                rows_temp.append(values[:, i["temp"]] if has else np.full(sel.size, np.nan))
            goods.append(sel)
        if not goods:
            return Parsed.empty(m - headers, self.has_temp)
        good = np.concatenate(goods)
        order = np.argsort(good, kind="stable")
        return Parsed(
            np.concatenate(rows_t)[order],
            slots[good[order]],
            np.concatenate(rows_a)[order],
            np.concatenate(rows_g)[order],
            np.concatenate(rows_temp)[order] if self.has_temp else None,
            malformed=int(m - good.size - headers),
        )

    @staticmethod
    def _numbers(lines: Lines, sel: np.ndarray, nf: int) -> np.ndarray:
        text = lines.extract(lines.starts[sel], lines.ends[sel])
        try:
            values = np.fromstring(text, sep=",")
            if values.size == sel.size * nf:
                return values.reshape(sel.size, nf)
        except ValueError:
            pass
        # something odd in the text ("1..2", "--3"): line by line, bad rows as NaN
        out = np.full((sel.size, nf), np.nan)
        for row, i in enumerate(sel):
            try:
                vals = [float(f) for f in lines.line(int(i)).split(b",")]
            except ValueError:
                continue
            if len(vals) == nf:
                out[row] = vals
        return out


def encode(
    t: np.ndarray, accel: np.ndarray, gyro: np.ndarray, temp: np.ndarray | None = None
) -> bytes:
    """Default-column CSV lines: t in s, accel m/s², gyro rad/s, temp °C."""
    cols = [t[:, None], accel, gyro] + ([temp[:, None]] if temp is not None else [])
    rows = np.hstack(cols).tolist()
    fmt = "%.6f,%.5f,%.5f,%.5f,%.6f,%.6f,%.6f" + (",%.2f" if temp is not None else "")
    return "".join((fmt % tuple(r)) + "\r\n" for r in rows).encode()
