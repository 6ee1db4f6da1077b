"""Device timestamps → monotonic seconds: counter unwrapping, gaps, reboots.

The device's time as sent may wrap (a 32-bit µs counter wraps after 4295 s, a
time-of-day clock at midnight) or restart (the device rebooted). The
:class:`Timeline` keeps the station's time monotonic across both: a wrap adds
the modulus, a reboot (time going backwards by less than half the modulus)
continues one sample period after the last sample and is counted. Forward
jumps larger than ``gap_factor`` sample periods are gaps; the samples missing
in them are estimated from the sample period.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Stamped:
    t: np.ndarray  # (n,) float64 s, monotonic
    keep: np.ndarray  # (n,) bool: samples that could be stamped
    gaps: int = 0
    lost: int = 0
    reboots: int = 0


class Timeline:
    """Stateful stamping of consecutive parsed samples.

    ``rate_hz``: the nominal rate (also stamps samples sent without time, by
    their slot counter); None = estimated from the first timestamps.
    ``wrap_s``: modulus of the device clock in seconds, None if it never wraps.
    """

    def __init__(
        self, rate_hz: float | None = None, wrap_s: float | None = None, gap_factor: float = 1.5
    ) -> None:
        self.dt = 1.0 / rate_hz if rate_hz else None
        self.wrap_s = wrap_s
        self.gap_factor = gap_factor
        self._last_raw: float | None = None
        self._last_k: int | None = None
        self._t_last: float | None = None
        self._dts: list[float] = []

    def stamp(self, raw: np.ndarray, k: np.ndarray) -> Stamped:
        """``raw`` (n,) device seconds as sent (NaN = no time); ``k`` (n,) slot counters."""
        raw = np.asarray(raw, float).copy()
        n = raw.shape[0]
        if n == 0:
            return Stamped(np.empty(0), np.empty(0, bool))
        missing = np.isnan(raw)
        if missing.any():
            raw, keep = self._fill(raw, np.asarray(k), missing)
        else:
            keep = np.ones(n, bool)
        if not keep.any():
            return Stamped(np.full(n, np.nan), keep)
        r = raw[keep]
        prev = self._last_raw
        d = np.diff(r, prepend=r[0] if prev is None else prev)
        if self.wrap_s:
            d = np.where(d < -self.wrap_s / 2, d + self.wrap_s, d)
        back = d < 0
        reboots = int(np.count_nonzero(back))
        if self.dt is None:
            self._learn_dt(d[~back])
        dt = self.dt or 0.0
        d = np.where(back, dt, d)
        gaps = lost = 0
        if self.dt:
            jump = d > self.gap_factor * self.dt
            gaps = int(np.count_nonzero(jump))
            if gaps:
                lost = int(np.sum(np.round(d[jump] / self.dt) - 1))
        start = r[0] if self._t_last is None else self._t_last
        if self._t_last is None:
            d[0] = 0.0
        t_keep = start + np.cumsum(d)
        self._last_raw = float(r[-1])
        self._last_k = int(np.asarray(k)[keep][-1])
        self._t_last = float(t_keep[-1])
        t = np.full(n, np.nan)
        t[keep] = t_keep
        return Stamped(t, keep, gaps, lost, reboots)

    def _learn_dt(self, d: np.ndarray) -> None:
        self._dts.extend(d[d > 0][:64].tolist())
        if len(self._dts) >= 8:
            self.dt = float(np.median(self._dts))

    def _fill(
        self, raw: np.ndarray, k: np.ndarray, missing: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Stamp samples without time from the last stamped one and the slot counter."""
        n = raw.shape[0]
        idx = np.where(~missing, np.arange(n), -1)
        np.maximum.accumulate(idx, out=idx)
        has_prev = idx >= 0
        base_raw = np.where(has_prev, raw[np.maximum(idx, 0)], np.nan)
        base_k = np.where(has_prev, k[np.maximum(idx, 0)], 0)
        if self._last_raw is not None:
            base_raw = np.where(has_prev, base_raw, self._last_raw)
            base_k = np.where(has_prev, base_k, self._last_k if self._last_k is not None else 0)
        elif self.dt is not None and not has_prev.all():
            # counter mode from the very first sample: t = k / rate
            base_raw = np.where(has_prev, base_raw, 0.0)
        if self.dt is None:
            keep = ~missing
            return raw, keep
        filled = np.where(missing, base_raw + (k - base_k) * self.dt, raw)
        return filled, np.isfinite(filled)
