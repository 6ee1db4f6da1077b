"""Static-interval detection on the accelerometer (vectorised, O(n) per threshold).

Definitions (the live detector reproduces them sample by sample):

* **Moving variance** at sample i, window w samples: the population variance
  (divide by the number of samples, ddof = 0) of each accelerometer axis over
  the *trailing* window of samples ``[i − w + 1, i]`` (samples ``[0, i]`` while
  fewer than w exist), combined as the Euclidean norm of the three per-axis
  variances: ``sqrt(var_x² + var_y² + var_z²)``, in raw units².
* **Initial variance**: the same norm of per-axis variances over every sample
  of the initial still period (``t − t[0] < init_s``).
* A window is **still** when its moving variance is below
  ``threshold = k × initial variance``. A **static interval** is the union of
  consecutive still windows: if the windows ending at samples i0..i1 are all
  still, samples ``[max(i0 − w + 1, 0), i1]`` form one interval. Intervals
  shorter than ``min_interval_s`` are dropped.
* **Gyro edge refinement** (when the gyroscope is given): near both ends of
  an interval the accelerometer cannot see the slow start of a rotation (the
  gravity direction turns by a fraction of a degree), the gyroscope can. For
  each sample the mean rate over a centred window of ``gyro_window_s`` is
  compared with the mean rate of the interval's central half; deviations
  beyond ``gyro_sigma`` standard deviations of such window means (measured
  in the initial still period, so coloured noise is accounted for) mark the
  sample as moving, and the interval is cut to the still samples between the
  last moving sample of its first half and the first of its second half.
* **Sweep**: k runs over ``k_values``; each candidate set of intervals gets an
  accelerometer fit, scored by the mean squared radial residual *per static
  sample* (a per-residual cost: a raw sum, as imu_tk uses, would favour
  thresholds that keep fewer samples). For the best k, margins of
  ``trim_values_s`` are cut from both ends of every interval (a sensor still
  settling after a motion). The candidate with the lowest cost is the
  reference; a candidate with more samples is acceptable when the samples it
  adds are not noisier than the reference's by more than ``significance``
  standard errors of a χ² mean; the acceptable candidate with the most
  samples wins (more data unless the extra data are measurably worse). Candidates with fewer than
  ``min_intervals`` intervals are not considered.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from station.calibration import accel_fit
from station.calibration.errors import InvalidInputError, NotStillError, TooFewPosesError


@dataclass(frozen=True)
class DetectorConfig:
    """Static detector settings. window_s, min_interval_s in seconds (device clock)."""

    window_s: float = 1.0
    min_interval_s: float = 1.5
    k_values: tuple[float, ...] = (1.25, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0)
    #: margins (s) tried at both ends of every interval (settling after a motion)
    trim_values_s: tuple[float, ...] = (0.1, 0.25, 0.5, 0.75)
    #: a candidate with more static samples than the lowest-cost one is taken unless
    #: the samples it adds are noisier by more than this many standard errors
    significance: float = 2.0
    #: gyro edge refinement (when a gyro is given): window of the local mean rate, s,
    #: and the deviation (in sigmas of that mean, from the still period) that marks motion
    gyro_window_s: float = 0.1
    gyro_sigma: float = 5.0
    gyro_band_s: float = 1.0  # how far into an interval its ends are examined
    #: fewer intervals than this (the initial still period included) is an error
    min_intervals: int = 12
    #: the initial period is "not still" when its variance exceeds this many times
    #: the median moving variance inside it (the device moved, or drifted a lot)
    init_still_ratio: float = 10.0


@dataclass
class StaticIntervals:
    """Detected intervals: samples ``[starts[k], ends[k])`` (ends exclusive), in
    time order; the first one contains the initial still period."""

    starts: np.ndarray
    ends: np.ndarray
    threshold: float
    k: float
    init_variance: float
    trim_s: float
    window: int
    sweep: list[dict] = field(default_factory=list)
    accel_theta: np.ndarray | None = None  # the winning candidate's quick accel fit

    def __len__(self) -> int:
        return int(self.starts.shape[0])

    def durations(self, rate_hz: float) -> np.ndarray:
        return (self.ends - self.starts) / rate_hz


def window_samples(window_s: float, rate_hz: float) -> int:
    """Window length in samples for ``window_s`` seconds at ``rate_hz`` (at least 2)."""
    return max(2, round(window_s * rate_hz))


def moving_variance(accel: np.ndarray, window: int) -> np.ndarray:
    """Trailing-window variance norm (n,) of accel (n, 3), raw units².

    See the module docstring for the exact definition. O(n) by cumulative sums
    of the signal relative to its first sample (which keeps float64 precision
    for ADC counts with a 32768 offset).
    """
    x = np.asarray(accel, dtype=float)
    if x.ndim != 2 or x.shape[1] != 3:
        raise InvalidInputError(f"accel must have shape (n, 3), not {x.shape}")
    n = x.shape[0]
    if n == 0:
        return np.empty(0)
    w = int(window)
    if w < 1:
        raise InvalidInputError(f"window must be at least 1 sample, not {window}")
    # component-first (3, n): contiguous cumulative sums are several times faster
    d = x.T - x[0][:, None]
    c1 = np.zeros((3, n + 1))
    c2 = np.zeros((3, n + 1))
    np.cumsum(d, axis=1, out=c1[:, 1:])
    np.cumsum(d * d, axis=1, out=c2[:, 1:])
    return _moving_variance_from_sums(c1, c2, w)


def _moving_variance_from_sums(c1: np.ndarray, c2: np.ndarray, w: int) -> np.ndarray:
    """:func:`moving_variance` from prefix sums (3, n + 1) of the (shifted) signal
    and of its squares."""
    n = c1.shape[1] - 1
    head = min(w, n)  # growing window over the first samples
    s1 = np.empty((3, n))
    s2 = np.empty((3, n))
    s1[:, :head] = c1[:, 1 : head + 1]
    s2[:, :head] = c2[:, 1 : head + 1]
    np.subtract(c1[:, head + 1 :], c1[:, 1 : n - head + 1], out=s1[:, head:])
    np.subtract(c2[:, head + 1 :], c2[:, 1 : n - head + 1], out=s2[:, head:])
    inv = np.full(n, 1.0 / w)
    inv[:head] = 1.0 / np.arange(1, head + 1)
    s1 *= inv
    var = s2 * inv - s1 * s1
    np.maximum(var, 0.0, out=var)
    return np.sqrt(var[0] * var[0] + var[1] * var[1] + var[2] * var[2])


def initial_variance(accel: np.ndarray, n_init: int) -> float:
    """Norm of the per-axis population variances of the first ``n_init`` samples."""
    v = np.var(accel[:n_init], axis=0)
    return float(np.sqrt(np.sum(v * v)))


def intervals_below(
    mvar: np.ndarray, threshold: float, window: int, min_len: int, n_init: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Static intervals (starts, ends exclusive) where the moving variance is below
    threshold; the first ``n_init`` samples (the initial still period, known
    still) are one interval whatever the threshold."""
    still = mvar < threshold
    still[:n_init] = True
    edges = np.diff(np.concatenate([[False], still, [False]]).astype(np.int8))
    run_start = np.flatnonzero(edges == 1)  # first still window end
    run_end = np.flatnonzero(edges == -1)  # one past the last
    starts = np.maximum(run_start - window + 1, 0)
    ends = run_end
    if len(starts) > 1:  # windows of two runs may reach back over the gap: keep them apart
        starts[1:] = np.maximum(starts[1:], ends[:-1])
    keep = (ends - starts) >= min_len
    return starts[keep], ends[keep]


def window_means(x: np.ndarray, h: int) -> np.ndarray:
    """Centred moving mean (3, n) of x (n, 3) over samples [i − h, i + h] (clipped at the ends)."""
    return _window_means_from_sums(_prefix(x), x[0], h)


def _prefix(x: np.ndarray) -> np.ndarray:
    """Prefix sums (3, n + 1) of x (n, 3) relative to its first sample."""
    c = np.zeros((3, x.shape[0] + 1))
    np.cumsum(x.T - x[0][:, None], axis=1, out=c[:, 1:])
    return c


def _window_means_from_sums(c: np.ndarray, ref: np.ndarray, h: int) -> np.ndarray:
    n = c.shape[1] - 1
    w = 2 * h + 1
    if n <= w:
        lo = np.clip(np.arange(n) - h, 0, n)
        hi = np.clip(np.arange(n) + h + 1, 0, n)
        return (c[:, hi] - c[:, lo]) / (hi - lo) + ref[:, None]
    out = np.empty((3, n))
    out[:, h : n - h] = (c[:, w:] - c[:, : n + 1 - w]) / w  # interior: slices, no gather
    i = np.arange(h)
    out[:, :h] = c[:, i + h + 1] / (i + h + 1)  # windows clipped at the start
    j = np.arange(n - h, n)
    out[:, n - h :] = (c[:, n : n + 1] - c[:, j - h]) / (n - (j - h))
    out += ref[:, None]
    return out


class GyroEdges:
    """Gyro edge refinement of static intervals (see module docstring); the
    window means and their still-period spread are computed once per recording."""

    def __init__(self, gyro: np.ndarray, n_init: int, rate: float, cfg: DetectorConfig) -> None:
        h = max(1, round(0.5 * cfg.gyro_window_s * rate))
        self.h = h
        self.ref = gyro[0].copy()
        self.c = _prefix(gyro)
        self.means = _window_means_from_sums(self.c, self.ref, h)  # (3, n)
        wm = self.means[:, h : max(n_init - h, h + 2)]
        spread = np.std(wm, axis=1)
        floor = np.std(gyro[:n_init], axis=0) / math.sqrt(2 * h + 1)
        self.spread = np.maximum(spread, np.maximum(floor, 1e-300))[:, None]
        self.sigma = cfg.gyro_sigma
        self.band = max(2 * h + 1, round(cfg.gyro_band_s * rate))

    def refine(
        self, starts: np.ndarray, ends: np.ndarray, min_len: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Cut intervals [starts, ends) to their gyro-still part; drop those left shorter than min_len.

        Only the outer quarters of each interval (at most ``band`` samples at
        each end) are examined: motion hides at the edges, the middle is the reference.
        """
        if len(starts) == 0:
            return starts, ends
        lens = ends - starts
        q = np.minimum(lens // 4, self.band)
        q1 = starts + lens // 4
        q3 = ends - lens // 4
        central = (self.c[:, q3] - self.c[:, q1]) / np.maximum(q3 - q1, 1) + self.ref[
            :, None
        ]  # (3, K)
        # head band [starts, starts + q) and tail band [ends − q, ends) of every interval
        offs = np.cumsum(q) - q
        rel = np.arange(int(q.sum())) - np.repeat(offs, q)
        seg = np.repeat(np.arange(len(starts)), q)
        head = np.repeat(starts, q) + rel
        tail = np.repeat(ends - q, q) + rel
        zh = (
            np.sum(((self.means[:, head] - central[:, seg]) / self.spread) ** 2, axis=0)
            > self.sigma**2
        )
        zt = (
            np.sum(((self.means[:, tail] - central[:, seg]) / self.spread) ** 2, axis=0)
            > self.sigma**2
        )
        new_starts = starts.copy()
        new_ends = ends.copy()
        nz = q > 0
        if np.any(nz):
            last_head = np.maximum.reduceat(np.where(zh, head, -1), offs[nz])
            first_tail = np.minimum.reduceat(np.where(zt, tail, np.iinfo(np.int64).max), offs[nz])
            new_starts[nz] = np.maximum(last_head + 1, starts[nz])
            new_ends[nz] = np.minimum(first_tail, ends[nz])
        keep = (new_ends - new_starts) >= min_len
        return new_starts[keep], new_ends[keep]


def sample_rate(t: np.ndarray) -> float:
    """Sample rate (Hz) from the median time step."""
    if len(t) < 2:
        raise InvalidInputError("the recording has fewer than 2 samples")
    dt = float(np.median(np.diff(t)))
    if not dt > 0:
        raise InvalidInputError(
            "timestamps do not increase",
            hint="time must be in seconds, monotonic, one row per sample",
        )
    return 1.0 / dt


def choose_candidate(cands: list[dict], significance: float) -> dict:
    """The sweep's choice among candidates with ``cost`` (mean squared residual per
    static sample) and ``samples``; see the module docstring.

    Reference: the lowest cost. A candidate with more samples is acceptable when
    the samples it adds (to first order, the difference of the two sets) are not
    noisier than the reference's by more than ``significance`` standard errors
    of a mean of squared Gaussian residuals (√(2/n)); the acceptable candidate
    with the most samples wins.
    """
    best = min(cands, key=lambda c: c["cost"])
    win = best
    for c in cands:
        n_add = c["samples"] - best["samples"]
        if n_add <= 0:
            continue
        mean_add = (c["cost"] * c["samples"] - best["cost"] * best["samples"]) / n_add
        z = (mean_add / best["cost"] - 1.0) / math.sqrt(2.0 / n_add)
        if z <= significance and c["samples"] > win["samples"]:
            win = c
    return win


def detect_static(
    t: np.ndarray,
    accel: np.ndarray,
    init_s: float = 30.0,
    config: DetectorConfig | None = None,
    gravity: float = 9.80665,
    sums: accel_fit.CumulativeSums | None = None,
    gyro: np.ndarray | None = None,
    progress: Callable[[float], None] | None = None,
) -> StaticIntervals:
    """Find static intervals with the threshold swept over ``config.k_values``.

    t: (n,) s; accel: (n, 3) raw (any units); gyro: optional (n, 3) raw, for
    the edge refinement; progress: optional callable(fraction). Returns the best candidate by the
    per-static-sample accelerometer residual (see module docstring). Raises
    :class:`NotStillError` if the initial period is not still and
    :class:`TooFewPosesError` (saying how many more poses are needed) if no
    threshold finds ``config.min_intervals`` intervals.
    """
    cfg = config or DetectorConfig()
    t = np.asarray(t, float)
    accel = np.asarray(accel, float)
    rate = sample_rate(t)
    w = window_samples(cfg.window_s, rate)
    min_len = max(w, math.ceil(cfg.min_interval_s * rate))
    n_init = int(np.searchsorted(t - t[0], init_s, side="left"))
    if n_init < 2 * w or t[-1] - t[0] < init_s:
        raise NotStillError(
            f"the recording ({t[-1] - t[0]:.1f} s) is too short for an initial still period of {init_s:g} s",
            hint="record with the device still at the start, or give a shorter --init-s",
        )
    sums = sums or accel_fit.CumulativeSums(accel)
    mvar = _moving_variance_from_sums(sums.c1, sums.c2[[0, 3, 5]], w)
    init_var = initial_variance(accel, n_init)
    med = float(np.median(mvar[w - 1 : n_init]))
    if init_var > cfg.init_still_ratio * max(med, 1e-300) or not np.isfinite(init_var):
        raise NotStillError(
            f"the device was not still during the first {init_s:g} s "
            f"(variance {init_var / max(med, 1e-300):.0f}× that of 1-window stretches)",
            hint="keep the device still at the start of the recording, or give --init-s "
            "no longer than the actual still period",
        )
    if init_var <= 0:
        # perfectly quantised still data: use one quantum as the noise floor
        steps = np.abs(np.diff(accel[:n_init], axis=0))
        q = float(np.min(steps[steps > 0])) if np.any(steps > 0) else 1e-12
        init_var = q * q / 12.0
    cands: list[dict] = []
    theta = None
    most = 0

    def evaluate(k: float, trim: float, starts: np.ndarray, ends: np.ndarray) -> None:
        nonlocal theta
        entry = {"k": float(k), "trim_s": float(trim), "intervals": len(starts), "cost": None}
        cands.append(entry)
        if len(starts) < cfg.min_intervals:
            return
        st = sums.stats(starts, ends)
        if theta is None:
            theta = accel_fit.initial_guess(st.mean, gravity)
        th = accel_fit.quick_fit(theta, st, gravity)
        if not np.all(np.isfinite(th)) or np.any(th[3:6] <= 0):
            return
        # score without outlier poses (a bumped pose must not steer the threshold)
        e = accel_fit.interval_residuals(th, st, gravity)
        sig = math.sqrt(np.sum(accel_fit.radial_scatter(th, st)) / max(np.sum(st.n - 1), 1))
        mad = 1.4826 * float(np.median(np.abs(e - np.median(e))))
        inl = np.abs(e) <= 5.0 * max(sig, mad, 1e-300)
        if not inl.all() and inl.sum() >= cfg.min_intervals:
            st = st.subset(inl)  # the final fit rejects and reports them
            th = accel_fit.quick_fit(th, st, gravity)
        theta = th
        entry.update(
            cost=accel_fit.per_residual_cost(th, st, gravity),
            samples=int(np.sum(st.n)),
            _data=(starts, ends, th),
        )

    edges = GyroEdges(np.asarray(gyro, float), n_init, rate, cfg) if gyro is not None else None
    n_steps = len(cfg.k_values) + len(cfg.trim_values_s)
    for i, k in enumerate(cfg.k_values):  # a handful of thresholds, each O(n) vectorised
        if progress is not None:
            progress(i / n_steps)
        starts, ends = intervals_below(mvar, k * init_var, w, min_len, n_init)
        if edges is not None:
            starts, ends = edges.refine(starts, ends, min_len)
        most = len(starts)  # reported: the count at the most tolerant threshold (no splits)
        evaluate(k, 0.0, starts, ends)
    scored = sorted((c for c in cands if c["cost"] is not None), key=lambda c: c["cost"])
    for c in scored[:1]:
        for trim in cfg.trim_values_s:
            m = round(trim * rate)
            if m <= 0:
                continue
            starts, ends, _ = c["_data"]
            s2, e2 = starts + m, ends - m
            s2[0] = starts[0]  # the initial still period has no motion before it
            ok = (e2 - s2) >= w
            evaluate(c["k"], trim, s2[ok], e2[ok])
    valid = [c for c in cands if c["cost"] is not None]
    if not valid:
        raise TooFewPosesError(most, cfg.min_intervals)
    win = choose_candidate(valid, cfg.significance)
    starts, ends, th = win["_data"]
    k = win["k"]
    sweep = [{key: v for key, v in c.items() if key != "_data"} for c in cands]
    for c in sweep:
        c["chosen"] = c["k"] == k and c["trim_s"] == win["trim_s"]
    return StaticIntervals(
        starts=starts,
        ends=ends,
        threshold=k * init_var,
        k=k,
        init_variance=init_var,
        trim_s=win["trim_s"],
        window=w,
        sweep=sweep,
        accel_theta=th,
    )
