"""The sample-index clock of streams without device time, disciplined by arrival times.

A VectorNav ``$VNIMU`` stream (or a CSV without ``t``) carries no time: the
station stamps sample ``k`` at ``k / rate``. Each corrupt or torn line still
counts as a sample (the parsers count fragments), but a line lost whole — a
UART overrun, a dropped USB packet — leaves nothing in the bytes: the index
clock then runs behind the device by one sample per line lost, a slow drift
nothing else sees. The host's arrival times do see it: a block of lines read
at host time ``a`` whose last sample has index ``k`` gives the residual
``r = a − k·dt``, which is the transport latency (≥ 0, mostly small) plus
``dt`` for every sample lost unseen so far.

:class:`ArrivalClock` follows the lower envelope of ``r`` (robust: the minimum
over windows, a line fitted through the last ``history_s`` seconds of window
minima, its slope bounded as a crystal's) and, when every residual of the
next ``window_s`` seconds stands at least ``threshold`` samples above it,
inserts the missing samples as a gap *before* the block where the step began:
blocks are held back ``window_s`` seconds for that look-ahead. A host stall
does not fool it (the catch-up read after a stall has a small residual again)
unless it lasts longer than ``window_s``. Losses in the first four windows
(2 s) are not looked for: the rate check needs them. Arrivals only move the index
forward; the stamps stay ``k·dt`` (the device's own rate), never host time.

The clock switches itself off (``mode = "index"``) when the arrivals run at
a rate far from the nominal one (a wrong ``rate=`` or a simulated device
running faster than real time): the arrival clock then says nothing about
losses.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class _Held:
    arrival: float  # host s of the read that completed the block
    k: np.ndarray  # (n,) int64 slot counters of the block's samples, as parsed
    payload: Any  # what the caller gets back with the corrected counters


@dataclass
class ArrivalClock:
    """Infers samples lost unseen from arrival times; see the module docstring.

    Args:
        rate_hz: the nominal sample rate (device string ``rate``).
        window_s: look-ahead (and hold-back) of the step test, s.
        threshold: residual excess, in samples, that counts as a loss.
        history_s: span of the envelope fit, s.
        max_ppm: bound of the envelope slope (the device crystal against the host's).
        max_rate_error: beyond this relative rate mismatch the clock switches off.
    """

    rate_hz: float
    window_s: float = 0.5
    threshold: float = 0.6
    history_s: float = 30.0
    max_ppm: float = 300.0
    max_rate_error: float = 0.02
    mode: str = "arrival"  # "arrival" | "index" (switched off)
    note: str = ""
    inferred_lost: int = 0
    corrections: int = 0
    _held: deque = field(default_factory=deque)
    _offset: int = 0  # samples inserted so far
    _t0: float | None = None
    _k0: int = 0
    _hist_a: list = field(default_factory=list)  # window minima: arrival s
    _hist_r: list = field(default_factory=list)  # window minima: residual s
    _win: tuple | None = None  # (start arrival, min residual, its arrival) of the open window

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    def push(self, arrival: float, k: np.ndarray, payload: Any) -> list[tuple[np.ndarray, Any]]:
        """Add one block; return the blocks that are due, with corrected counters."""
        k = np.asarray(k, np.int64)
        if self.mode != "arrival":
            return [(k + self._offset, payload)]
        self._held.append(_Held(arrival, k, payload))
        return self._release(arrival)

    def flush(self) -> list[tuple[np.ndarray, Any]]:
        """Every held block now (closing): no look-ahead for the last ones."""
        out = [(h.k + self._offset, h.payload) for h in self._held]
        self._held.clear()
        return out

    def state(self) -> dict[str, Any]:
        """How the clock was made (for DeviceInfo.details / the record)."""
        return {
            "source": "sample_index+arrival" if self.mode == "arrival" else "sample_index",
            "rate_hz": self.rate_hz,
            "window_s": self.window_s,
            "threshold_samples": self.threshold,
            "inferred_lost": self.inferred_lost,
            "corrections": self.corrections,
            "note": self.note,
        }

    # ---------------------------------------------------------------- inside
    def _residual(self, h: _Held) -> float | None:
        if h.k.size == 0:
            return None
        if self._t0 is None:
            self._t0, self._k0 = h.arrival, int(h.k[-1])
        return h.arrival - self._t0 - (int(h.k[-1]) + self._offset - self._k0) * self.dt

    def _release(self, now: float) -> list[tuple[np.ndarray, Any]]:
        out: list[tuple[np.ndarray, Any]] = []
        while self._held and now - self._held[0].arrival >= self.window_s:
            head = self._held[0]
            # no correction before the rate check has seen 4 windows (a wrong rate= must
            # not read as losses in the first seconds)
            base = self._envelope(head.arrival) if len(self._hist_a) >= 4 else None
            if base is not None:
                ahead = [
                    r
                    for h in self._held
                    if h.arrival - head.arrival <= self.window_s
                    and (r := self._residual(h)) is not None
                ]
                if ahead:
                    excess = (min(ahead) - base) / self.dt
                    if excess >= self.threshold:
                        lost = int(np.floor(excess + 0.5 - 1e-9)) or 1
                        self._offset += lost
                        self.inferred_lost += lost
                        self.corrections += 1
            self._held.popleft()
            r = self._residual(head)
            if r is not None:
                self._observe(head.arrival, r)
            out.append((head.k + self._offset, head.payload))
            if self.mode != "arrival":  # switched off meanwhile: hand back the rest too
                out.extend(self.flush())
                break
        return out

    def _observe(self, a: float, r: float) -> None:
        """Fold one residual into the per-window minima (the envelope's points)."""
        if self._win is None:
            self._win = (a, r, a)
        elif a - self._win[0] < self.window_s:
            if r < self._win[1]:
                self._win = (self._win[0], r, a)
        else:
            self._hist_a.append(self._win[2])
            self._hist_r.append(self._win[1])
            self._win = (a, r, a)
            while self._hist_a and a - self._hist_a[0] > self.history_s:
                self._hist_a.pop(0)
                self._hist_r.pop(0)
            self._check_rate()

    def _check_rate(self) -> None:
        """Off when arrivals and the nominal rate disagree by more than a crystal can."""
        if len(self._hist_a) < 4:
            return
        a, r = np.asarray(self._hist_a), np.asarray(self._hist_r)
        span = a[-1] - a[0]
        if span <= 0:
            return
        slope = np.polyfit(a - a[0], r, 1)[0]  # s of residual per s of arrival
        if abs(slope) > self.max_rate_error:
            self.mode = "index"
            ratio = 1.0 - slope  # samples' worth of device time per host second
            self.note = (
                f"arrivals run at {ratio:.3g}x the nominal {self.rate_hz:g} Hz (wrong rate= or "
                "a simulated device faster than real time): stamped by sample index only"
            )

    def _envelope(self, a: float) -> float | None:
        """The latency floor at arrival ``a``: a robust line through the window minima."""
        pts_a = list(self._hist_a)
        pts_r = list(self._hist_r)
        if self._win is not None:
            pts_a.append(self._win[2])
            pts_r.append(self._win[1])
        if len(pts_a) < 2:
            return None
        x, y = np.asarray(pts_a), np.asarray(pts_r)
        if x[-1] - x[0] < 2 * self.window_s:
            return float(y.min())
        # least squares, then once more without the windows well above the floor
        bound = self.max_ppm * 1e-6
        keep = np.ones(x.size, bool)
        for _ in range(2):
            xc = x[keep] - x[keep].mean()
            den = float(xc @ xc)
            slope = float(np.clip((xc @ (y[keep] - y[keep].mean())) / den, -bound, bound))
            level = y[keep] - slope * (x[keep] - a)
            floor = float(np.median(level))
            dev = y - (floor + slope * (x - a))
            keep = dev <= max(0.25 * self.dt, 1e-4)
            if keep.sum() < 2:
                break
        return floor
