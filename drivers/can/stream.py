"""Device-clock bookkeeping shared by the CAN drivers: unwrap, reboots, gaps.

Works batch by batch on integer device timestamps (µs counters of a given
width) and optional wrapping sequence counters (DroneCAN's 5-bit transfer id,
a DBC frame counter), vectorised over the batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.units import US


@dataclass
class TrackResult:
    """One processed batch.

    ``t`` (m,) s on the device clock, unwrapped, for the kept samples
    (``keep`` is a boolean mask over the input); ``epochs`` lists index ranges
    into the kept samples, one per device epoch (a reboot starts a new one).
    """

    t: np.ndarray
    keep: np.ndarray
    epochs: list[tuple[int, int]]
    reboot_at: list[int]  # kept-sample indices where the device clock restarted
    gaps: int
    lost: int
    duplicates: int
    reboots: int


class ClockTracker:
    """Unwraps a ``timestamp_bits``-wide µs counter and counts gaps.

    Args:
        timestamp_bits: width of the device's µs counter (56 for DroneCAN, 32 for a uint32).
        counter_modulo: modulus of a sequence counter sent with each sample, or None.
        period_s: the nominal sample period when known; else estimated from the
            first batch with enough samples (median interval).
    """

    def __init__(
        self, timestamp_bits: int, counter_modulo: int | None = None, period_s: float | None = None
    ) -> None:
        self.modulo = 1 << timestamp_bits
        self.counter_modulo = counter_modulo
        self.period_us = None if period_s is None else period_s / US
        self._prev_raw: int | None = None
        self._prev_unwrapped: int = 0
        self._prev_counter: int | None = None

    def set_period(self, period_s: float | None) -> None:
        self.period_us = None if period_s is None else period_s / US

    def process(self, raw_us: np.ndarray, counter: np.ndarray | None = None) -> TrackResult:
        """``raw_us`` (n,) integer device µs; ``counter`` (n,) integers or None."""
        raw = np.asarray(raw_us, dtype=np.int64) % self.modulo
        n = len(raw)
        if n == 0:
            return TrackResult(np.empty(0), np.zeros(0, bool), [], [], 0, 0, 0, 0)
        prev = raw[0] if self._prev_raw is None else self._prev_raw
        first = self._prev_raw is None
        d = np.diff(raw, prepend=prev) % self.modulo
        backward = d > self.modulo // 2
        duplicate = d == 0
        if first:
            duplicate[0] = False
        keep = ~duplicate
        if self.period_us is None:
            forward = d[keep & ~backward]
            forward = forward[forward > 0]
            if len(forward) >= 8:
                self.period_us = float(np.median(forward))
        # --- unwrap: cumulative forward steps, restarting at raw value on a reboot
        step = np.where(backward | ~keep, 0, d)
        if first:
            step[0] = 0
        unwrapped = np.empty(n, dtype=np.int64)
        starts = np.flatnonzero(backward & keep)
        bounds = [0, *starts.tolist(), n]
        base = raw[0] if first else self._prev_unwrapped
        for i in range(len(bounds) - 1):  # loops over epochs, not samples
            lo, hi = bounds[i], bounds[i + 1]
            if i > 0:
                base = raw[lo]
            unwrapped[lo:hi] = base + np.cumsum(step[lo:hi])
        # --- gaps: timestamp jumps and counter jumps, not across reboots
        lost_ts = np.zeros(n, dtype=np.int64)
        if self.period_us:
            ratio = d / self.period_us
            jump = keep & ~backward & (ratio > 1.5)
            lost_ts[jump] = np.rint(ratio[jump]).astype(np.int64) - 1
        lost_c = np.zeros(n, dtype=np.int64)
        if counter is not None and self.counter_modulo:
            c = np.asarray(counter, dtype=np.int64) % self.counter_modulo
            cprev = c[0] if self._prev_counter is None else self._prev_counter
            cd = np.diff(c, prepend=cprev) % self.counter_modulo
            if self._prev_counter is None:
                cd[0] = 1
            lost_c = np.where(keep & ~backward & (cd > 1), cd - 1, 0)
            self._prev_counter = int(c[-1])
        if first:
            lost_ts[0] = lost_c[0] = 0
        lost = np.maximum(lost_ts, lost_c)
        self._prev_raw = int(raw[-1])
        self._prev_unwrapped = int(unwrapped[-1])
        kept_index = np.cumsum(keep) - 1
        reboot_at = [int(kept_index[s]) for s in starts]
        epoch_bounds = [0, *reboot_at, int(keep.sum())]
        epochs = [
            (epoch_bounds[i], epoch_bounds[i + 1])
            for i in range(len(epoch_bounds) - 1)
            if epoch_bounds[i + 1] > epoch_bounds[i]
        ]
        return TrackResult(
            t=unwrapped[keep] * US,
            keep=keep,
            epochs=epochs,
            reboot_at=reboot_at,
            gaps=int((lost > 0).sum()),
            lost=int(lost.sum()),
            duplicates=int(duplicate.sum()),
            reboots=len(starts),
        )
