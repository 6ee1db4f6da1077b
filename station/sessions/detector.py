"""Live static detection: the offline detector's moving variance, one chunk at a time.

station.calibration.static_detection defines the moving variance at sample i
as the norm of the per-axis population variances of the accelerometer over
the *trailing* window ``[i − w + 1, i]`` (``[0, i]`` while fewer than w samples
exist), and "still" as ``moving variance < k × initial variance``.
:class:`LiveDetector` produces exactly those values from a stream: it keeps
running cumulative sums (relative to the first sample, as offline) and a ring
of the last ``w`` of them, so each chunk costs O(chunk) — constant work per
sample, vectorised, no Python loop over samples. :class:`LiveIntervals`
turns the still windows into static intervals by the offline rule (samples
``[i0 − w + 1, i1]`` for still windows ending at i0..i1, intervals shorter
than ``min_interval_s`` dropped), so live and offline find the same intervals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from station.calibration import static_detection as sd

#: the threshold multiple the live detector uses (the offline fit sweeps k and
#: usually lands between 2 and 5 on clean data; 3 keeps live acceptance strict
#: without rejecting ordinary holds)
LIVE_K = 3.0
#: the smallest noise variance assumed (raw units²): a perfectly quantised
#: still stream must not give a zero threshold
VARIANCE_FLOOR = 1e-12


def live_k(config: sd.DetectorConfig | None = None) -> float:
    return LIVE_K


def window_for(rate_hz: float, config: sd.DetectorConfig | None = None) -> int:
    """The offline detector's window in samples at this rate."""
    cfg = config or sd.DetectorConfig()
    return sd.window_samples(cfg.window_s, rate_hz)


def threshold_from_still(accel: np.ndarray, k: float = LIVE_K) -> float:
    """``k`` × the offline initial variance of a still stretch ``accel`` (n, 3)."""
    return k * max(sd.initial_variance(np.asarray(accel, float), accel.shape[0]), VARIANCE_FLOOR)


@dataclass(frozen=True)
class Decided:
    """Samples whose moving variance is now known: ``index`` (m,) counts samples
    since the detector started, ``variance`` (m,) raw units², the rest as pushed."""

    index: np.ndarray
    t: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    variance: np.ndarray

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def part(self, sl: slice | np.ndarray) -> Decided:
        return Decided(self.index[sl], self.t[sl], self.accel[sl], self.gyro[sl], self.variance[sl])


class LiveDetector:
    """Incremental moving variance over a trailing window of ``window`` samples.

    ``partial=False`` (the session's use) holds back the first ``window − 1``
    samples, whose windows are shorter; ``partial=True`` returns them too, as
    the offline function does.
    """

    def __init__(self, window: int, *, partial: bool = False) -> None:
        if window < 1:
            raise ValueError("the moving-variance window needs at least 1 sample")
        self.window = int(window)
        self.partial = partial
        self.count = 0  # samples pushed so far
        self._x0: np.ndarray | None = None
        self._c1 = np.zeros(3)  # cumulative sums of d = x - x0 and d² up to count
        self._c2 = np.zeros(3)
        # ring[j % w] = cumulative sums after sample j (j = 0 is "before any sample")
        self._ring1 = np.zeros((self.window, 3))
        self._ring2 = np.zeros((self.window, 3))

    def push(self, t: np.ndarray, accel: np.ndarray, gyro: np.ndarray) -> Decided:
        """Append samples (n,), (n, 3), (n, 3); return the ones decided now."""
        accel = np.asarray(accel, float)
        m = accel.shape[0]
        if m == 0:
            return Decided(
                np.empty(0, int), np.empty(0), np.empty((0, 3)), np.empty((0, 3)), np.empty(0)
            )
        if self._x0 is None:
            self._x0 = accel[0].copy()
        w = self.window
        d = accel - self._x0
        c1 = self._c1 + np.cumsum(d, axis=0)  # after samples count+1 .. count+m
        c2 = self._c2 + np.cumsum(d * d, axis=0)
        hi = self.count + 1 + np.arange(m)  # cumulative index after each new sample
        lo = np.maximum(hi - w, 0)
        from_ring = lo <= self.count
        lo1 = np.where(
            from_ring[:, None], self._ring1[lo % w], c1[np.maximum(lo - self.count - 1, 0)]
        )
        lo2 = np.where(
            from_ring[:, None], self._ring2[lo % w], c2[np.maximum(lo - self.count - 1, 0)]
        )
        cnt = (hi - lo).astype(float)[:, None]
        s1 = c1 - lo1
        var = np.maximum((c2 - lo2) / cnt - (s1 / cnt) ** 2, 0.0)
        mv = np.sqrt(np.sum(var * var, axis=1))
        # store the newest w cumulative values in the ring
        last = slice(max(0, m - w), m)
        self._ring1[hi[last] % w] = c1[last]
        self._ring2[hi[last] % w] = c2[last]
        self._c1, self._c2 = c1[-1], c2[-1]
        index = hi - 1
        self.count += m
        out = Decided(index, np.asarray(t, float), accel, np.asarray(gyro, float), mv)
        if not self.partial and index[0] < w - 1:
            out = out.part(index >= w - 1)
        return out


class LiveIntervals:
    """Static intervals by the offline rule, built incrementally from :class:`Decided` chunks.

    ``threshold``: raw units²; ``min_len``: samples (offline: max(w, ceil(min_interval_s·rate)));
    ``n_init``: samples of the initial still period, still whatever their variance (as offline).
    Closed intervals accumulate in :attr:`starts` / :attr:`ends` (sample indices, ends
    exclusive); :meth:`close` ends a trailing still run at the end of the stream.
    """

    def __init__(self, window: int, threshold: float, min_len: int, n_init: int = 0) -> None:
        self.window = window
        self.n_init = n_init  # the first n_init samples (the initial still period) count as still
        self.threshold = threshold
        self.min_len = min_len
        self.starts: list[int] = []
        self.ends: list[int] = []
        self._run_start: int | None = None  # index of the first still window end
        self._last_end = 0  # end of the previous run (exclusive)
        self._next = 0  # next index expected

    @staticmethod
    def min_len_for(rate_hz: float, config: sd.DetectorConfig | None = None) -> int:
        cfg = config or sd.DetectorConfig()
        w = sd.window_samples(cfg.window_s, rate_hz)
        return max(w, math.ceil(cfg.min_interval_s * rate_hz))

    def push(self, dec: Decided) -> None:
        if not len(dec):
            return
        idx = dec.index
        still = (dec.variance < self.threshold) | (idx < self.n_init)
        edges = np.diff(np.concatenate([[self._run_start is not None], still]).astype(np.int8))
        ups = idx[np.flatnonzero(edges == 1)]
        downs = idx[np.flatnonzero(edges == -1)]
        # walk the (few) transitions of this chunk in order
        events = sorted([(int(i), 1) for i in ups] + [(int(i), -1) for i in downs])
        for i, kind in events:
            if kind == 1:
                self._run_start = i
            else:
                self._close_run(i)
        self._next = int(idx[-1]) + 1

    def _close_run(self, end: int) -> None:
        if self._run_start is None:
            return
        start = max(self._run_start - self.window + 1, 0, self._last_end)
        self._last_end = end
        self._run_start = None
        if end - start >= self.min_len:
            self.starts.append(start)
            self.ends.append(end)

    def close(self) -> None:
        self._close_run(self._next)
