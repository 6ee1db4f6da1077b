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
* **Candidates**: two window families — ``window_s`` with ``min_interval_s``
  (the live detector's) and, when the recording has still runs the long window
  cannot see (shorter than its minimum, at least one long window away from its
  intervals at k = 3: not a fragment of a longer pose), ``short_window_s`` with ``short_min_interval_s`` (holds of 0.5 s at
  200 Hz) — times the thresholds ``k_values``.
* **Noise consistency** of an interval: its scatter against the initial still
  period's per-sample covariance Σ₀, ``q = tr(Σ₀⁻¹ S) / τ`` (S the interval's
  scatter matrix, τ the integrated autocorrelation time of the still noise,
  :mod:`effective_samples`), q/ν below the upper ``consistency_p`` quantile of
  F(ν, ν₀), ν = 3(n − 1)/τ and ν₀ the still period's (Σ₀ is an estimate) — for the whole interval and for its first and last quarters
  (motion hides at the ends), at a third of the probability each. Each
  interval keeps the least margin of ``trim_values_s`` at which it passes (a
  sensor still settling after a motion); one that passes at none is
  inconsistent. Neighbouring intervals are joined again when the whole span
  between them passes (one pose split by a noisy window).
* **Choice**: among the candidates whose every interval is consistent (else,
  with a note, among all with their inconsistent intervals left out), the one
  with the largest log-determinant of the accelerometer information ``JᵀJ``
  (interval statistics, the weak prior added, every candidate at the same
  parameters: one quick fit of the consistent candidate with most samples), so
  a looser candidate that adds consistent poses wins over a tighter one that
  drops them, and a residual per interval (which favours fewer poses) plays no
  part. Ties within 1e-6: the first in order (long window, tighter k).
  ``StaticIntervals.choice`` (``record["detector"]["choice"]``) says which won
  and why; ``sweep`` lists every candidate (window_s, k, trim_s (mean margin),
  trimmed, merged, found, intervals, samples, inconsistent, consistent,
  logdet, chosen). Candidates with fewer than ``min_intervals`` intervals are
  not considered.
* **A fixed rule** (a single k and no trim, as the live detector applies): the
  intervals are reported as the rule finds them (no short window, trims or
  joins; inconsistent intervals only counted), so live and offline agree.
* **Initial still period**: when a window of it moves (variance above
  ``init_still_ratio`` × the median of its first tenth), the period ends
  ``settle_s`` before; kept with ``init_warning`` when at least
  ``min_init_fraction`` of ``init_s`` is left, else :class:`NotStillError`
  naming the time and the ``--init-s`` that would do.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from station.calibration import accel_fit, effective_samples
from station.calibration.errors import InvalidInputError, NotStillError, TooFewPosesError
from station.numeric import median

#: threshold multiple at which the short-window probe looks for short holds
SHORT_PROBE_K = 3.0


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
    #: a window of the initial period holds motion when its moving variance exceeds
    #: this many times the median of the period's first tenth
    init_still_ratio: float = 10.0
    #: a still start cut short by motion is used (with a warning) when at least this
    #: share of init_s is still; shorter is an error; settle_s is left out before the motion
    min_init_fraction: float = 0.5
    settle_s: float = 0.5
    #: a second family of candidates with a short window, for short holds (0: off)
    short_window_s: float = 0.2
    short_min_interval_s: float = 0.4
    #: per-interval false-alarm probability of the noise-consistency test
    consistency_p: float = 1e-3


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
    #: samples of the initial still period actually used (shorter than init_s when
    #: the device moved before it ended: then init_warning says so)
    n_init: int = 0
    init_warning: str | None = None
    #: integrated autocorrelation time of the still accel noise (1: white)
    accel_inflation: float = 1.0
    #: why the chosen candidate won (record["detector"]["choice"])
    choice: dict = field(default_factory=dict)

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
    dt = float(median(np.diff(t)))
    if not dt > 0:
        raise InvalidInputError(
            "timestamps do not increase",
            hint="time must be in seconds, monotonic, one row per sample",
        )
    return 1.0 / dt


def choose_candidate(cands: list[dict], significance: float) -> dict:
    """The former sweep's choice (by per-sample residual cost), kept for callers
    that score their own candidates; :func:`detect_static` now chooses by
    information among noise-consistent candidates (module docstring).
    Candidates carry ``cost`` (mean squared residual per static sample) and ``samples``.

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


def f_upper(nu1: np.ndarray, nu2: float, z: float) -> np.ndarray:
    """Upper quantile of F(ν₁, ν₂) at the normal quantile ``z`` (Paulson's cube-root
    approximation: within 1 % for ν ≥ 30, high (conservative) below; no scipy: the
    engine imports without it).
    Infinite where ν₂ is too small for the approximation (nothing can be rejected)."""
    nu1 = np.maximum(np.asarray(nu1, float), 1.0)
    c1, c2 = 2.0 / (9.0 * nu1), 2.0 / (9.0 * max(float(nu2), 1.0))
    a1, a2 = 1.0 - c1, 1.0 - c2
    # F^(1/3) = u solves (a2 u − a1)² = z² (c2 u² + c1): the upper root
    qa = a2 * a2 - z * z * c2
    qb = a1 * a2
    qc = a1 * a1 - z * z * c1
    if qa <= 0.0:
        return np.full(nu1.shape, np.inf)
    u = (qb + np.sqrt(np.maximum(qb * qb - qa * qc, 0.0))) / qa
    return u**3


def _normal_upper(p: float) -> float:
    """z with P(N(0,1) > z) = p, by bisection on erfc (no scipy)."""
    lo, hi = 0.0, 40.0
    for _ in range(100):  # bisection steps, not samples
        mid = 0.5 * (lo + hi)
        if 0.5 * math.erfc(mid / math.sqrt(2.0)) > p:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def still_period(
    mvar: np.ndarray, n_init: int, window: int, rate: float, init_s: float, cfg: DetectorConfig
) -> tuple[int, str | None]:
    """Samples of the initial period that are really still, and a warning when the
    device moved before ``init_s`` ended.

    Reference: the median moving variance of the first tenth of the period (at
    least two windows); the first window whose variance exceeds
    ``init_still_ratio`` × that marks the motion. The still part ends
    ``settle_s`` before that window's first sample. When it is at least
    ``min_init_fraction`` of ``init_s`` (and two windows), the period is
    shortened with a warning; otherwise :class:`NotStillError` says when the
    motion started and which ``--init-s`` would do.
    """
    ref_n = max(2 * window, n_init // 10)
    ref = float(median(mvar[window - 1 : min(ref_n, n_init)]))
    ref = max(ref, 1e-300)
    moving = np.flatnonzero(mvar[window - 1 : n_init] > cfg.init_still_ratio * ref)
    if len(moving) == 0:
        return n_init, None
    first = int(moving[0]) + window - 1  # the window ending here holds motion
    end = max(first - window + 1 - round(cfg.settle_s * rate), 0)
    moved_at = end / rate + cfg.settle_s
    if end >= max(2 * window, cfg.min_init_fraction * init_s * rate):
        return end, (
            f"the device moved {moved_at:.1f} s into the {init_s:g} s initial still period: "
            f"the first {end / rate:.1f} s were used as the still period (give --init-s "
            f"{math.floor(end / rate * 10) / 10:g} or record a longer still start)"
        )
    raise NotStillError(
        f"the device was not still during the first {init_s:g} s: it moved after "
        f"{moved_at:.1f} s (its variance rose to {float(mvar[first]) / ref:.0f}× that of the "
        "first seconds)",
        hint=f"give --init-s {max(math.floor(end / rate * 10) / 10, 0.1):g} or less, or keep the "
        "device still for the whole initial period",
    )


@dataclass(frozen=True)
class StillNoise:
    """The initial still period's noise, which every interval is tested against."""

    icov: np.ndarray  #: (3, 3) inverse of the per-sample covariance Σ₀ (raw units⁻²)
    tau: float  #: integrated autocorrelation time of the still noise (samples)
    nu: float  #: degrees of freedom of Σ₀, 3 (n₀ − 1) / τ: Σ₀ is an estimate too


def _consistent(st: accel_fit.IntervalStats, noise: StillNoise, z_p: float) -> np.ndarray:
    """Per interval (K,) bool: its scatter is that of still noise. With q = tr(Σ₀⁻¹ S) / τ
    and ν = 3(n − 1)/τ, q/ν is (about) F(ν, ν₀)-distributed under still noise: the test
    is against the F upper quantile, not χ²(ν), because Σ₀ comes from a few seconds of
    samples. A χ² test took Σ₀ as exact: with 5 s of still start Σ₀ is a few % off by
    chance, and every hold of 20 s or more then failed (the longer, the surer)."""
    q = np.einsum("ij,kji->k", noise.icov, st.scatter) / noise.tau
    nu = np.maximum(3.0 * (np.asarray(st.n, float) - 1.0) / noise.tau, 1.0)
    return q <= nu * f_upper(nu, noise.nu, z_p)


def _consistent_spans(
    starts: np.ndarray, ends: np.ndarray, sums: accel_fit.CumulativeSums, noise: StillNoise,
    z_p: float,
) -> np.ndarray:  # fmt: skip
    """Per span [starts, ends) (K,) bool: the whole span and its first and last
    quarters are each consistent with still noise (:func:`_consistent`; motion
    hides at the ends, where the whole span's test dilutes it). Three tests per
    span: each at a third of the false-alarm probability."""
    lens = ends - starts
    q4 = np.maximum(lens // 4, 1)
    z3 = _z_third(z_p)
    spans_s = np.concatenate([starts, starts, ends - q4])
    spans_e = np.concatenate([ends, starts + q4, ends])
    ok = _consistent(sums.stats(spans_s, spans_e), noise, z3).reshape(3, -1)
    short = q4 < 8  # quarters this short say nothing a whole-span test does not
    return ok[0] & (ok[1] | short) & (ok[2] | short)


@functools.lru_cache(maxsize=8)
def _z_third(z_p: float) -> float:
    """The normal quantile of a third of the upper-tail probability of z_p."""
    return _normal_upper(0.5 * math.erfc(z_p / math.sqrt(2.0)) / 3.0)


def _merge_fragments(
    starts: np.ndarray, ends: np.ndarray, sums: accel_fit.CumulativeSums, noise: StillNoise,
    z_p: float, bad_prefix: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Join neighbouring intervals (one pose split by a noisy window) when the whole
    span between them, gap included, is consistent with still noise: chains of
    pairs that pass are joined when the joined span passes too."""
    if len(starts) < 3:
        return starts, ends
    # pairs (i, i + 1), i ≥ 1: the initial still period stays on its own
    pair_ok = _consistent(sums.stats(starts[1:-1], ends[2:]), noise, z_p)
    if bad_prefix is not None:
        pair_ok &= bad_prefix[ends[2:]] == bad_prefix[starts[1:-1]]
    if not pair_ok.any():
        return starts, ends
    # chain labels: a new chain starts wherever the pair before does not pass
    label = np.concatenate([[0], 1 + np.cumsum(~np.concatenate([[True], pair_ok]))])
    first = np.flatnonzero(np.diff(label, prepend=-1) != 0)
    last = np.append(first[1:], len(starts)) - 1
    js, je = starts[first], ends[last]
    whole = _consistent(sums.stats(js, je), noise, z_p) | (first == last)
    whole[0] = True
    # a chain whose joined span fails keeps its pieces
    keep_piece = np.repeat(~whole, last - first + 1)
    out_s = np.concatenate([js[whole], starts[keep_piece]])
    out_e = np.concatenate([je[whole], ends[keep_piece]])
    order = np.argsort(out_s, kind="stable")
    return out_s[order], out_e[order]


def _information_logdet(
    theta: np.ndarray, st: accel_fit.IntervalStats, gravity: float, col: np.ndarray,
    prior_w2: np.ndarray,
) -> float:  # fmt: skip
    """log det of the accelerometer information Jᵀ J (+ the weak prior) of interval
    statistics st at fixed parameters theta, columns scaled by the fixed ``col``."""
    j = accel_fit.interval_jacobian(theta, st, gravity) * col
    info = j.T @ j + np.diag(prior_w2 * col * col)
    sign, logdet = np.linalg.slogdet(info)
    return float(logdet) if sign > 0 else -math.inf


def detect_static(
    t: np.ndarray,
    accel: np.ndarray,
    init_s: float = 30.0,
    config: DetectorConfig | None = None,
    gravity: float = 9.80665,
    sums: accel_fit.CumulativeSums | None = None,
    gyro: np.ndarray | None = None,
    progress: Callable[[float], None] | None = None,
    exclude: np.ndarray | None = None,
) -> StaticIntervals:
    """Find static intervals: candidates over windows, thresholds and trims, the one
    whose intervals bring the most information among those consistent with the noise.

    t: (n,) s; accel: (n, 3) raw (any units); gyro: optional (n, 3) raw, for
    the edge refinement; exclude: optional (n,) bool, samples no interval may
    hold (saturated); progress: optional callable(fraction). See the module
    docstring for the choice. Raises :class:`NotStillError` if the initial
    period is not still and :class:`TooFewPosesError` (saying how many more
    poses are needed) if no candidate finds ``config.min_intervals`` intervals.
    """
    cfg = config or DetectorConfig()
    t = np.asarray(t, float)
    accel = np.asarray(accel, float)
    rate = sample_rate(t)
    w = window_samples(cfg.window_s, rate)
    n_init = int(np.searchsorted(t - t[0], init_s, side="left"))
    if n_init < 2 * w or t[-1] - t[0] < init_s:
        raise NotStillError(
            f"the recording ({t[-1] - t[0]:.1f} s) is too short for an initial still period of {init_s:g} s",
            hint="record with the device still at the start, or give a shorter --init-s",
        )
    sums = sums or accel_fit.CumulativeSums(accel)
    c2 = sums.c2[[0, 3, 5]]
    mvar = _moving_variance_from_sums(sums.c1, c2, w)
    n_init, init_warning = still_period(mvar, n_init, w, rate, init_s, cfg)
    init_var = initial_variance(accel, n_init)
    if not np.isfinite(init_var):
        raise NotStillError(
            "the initial still period holds non-finite values",
            hint="repair the recording's first rows",
        )
    if init_var <= 0:
        # perfectly quantised still data: use one quantum as the noise floor
        steps = np.abs(np.diff(accel[:n_init], axis=0))
        q = float(np.min(steps[steps > 0])) if np.any(steps > 0) else 1e-12
        init_var = q * q / 12.0
    # noise of the still period: covariance per sample (raw) and how many samples
    # are really independent (held / resampled streams repeat their noise)
    tau = float(np.mean(effective_samples.integrated_autocorrelation(accel[:n_init])))
    st0 = sums.stats(np.array([0]), np.array([n_init]))
    cov0 = st0.scatter[0] / max(n_init - 1, 1)
    if exclude is not None and np.any(exclude[:n_init]):
        # a still start with an axis at its rail: clipped samples have (almost) no
        # noise, so the noise comes from the samples that are not, and a clipped axis
        # takes the mean variance of the axes that are not
        ex0 = np.asarray(exclude[:n_init], bool)
        a0 = accel[:n_init]
        # axes that sit at a rail of the recording somewhere in the still start
        hit = (a0[ex0] == accel.max(axis=0)) | (a0[ex0] == accel.min(axis=0))
        clipped = hit.any(axis=0)
        if ex0.sum() <= n_init - 2 * w:
            cov0 = np.cov(a0[~ex0].T)
        if clipped.any() and not clipped.all():
            var = np.diag(cov0)
            cov0 = np.diag(np.where(clipped, var[~clipped].mean(), var))
    cov0 = cov0 + np.eye(3) * max(1e-9 * np.trace(cov0), init_var * 1e-6, 1e-300)
    noise = StillNoise(np.linalg.inv(cov0), tau, max(3.0 * (n_init - 1) / tau, 1.0))
    bad_prefix = None
    if exclude is not None and np.any(exclude):
        bad_prefix = np.concatenate([[0], np.cumsum(np.asarray(exclude, bool))])

    edges = GyroEdges(np.asarray(gyro, float), n_init, rate, cfg) if gyro is not None else None
    families = [(cfg.window_s, cfg.min_interval_s, w, mvar)]
    # one threshold and no trims: the still/moving rule itself (what the live detector
    # applies), reported as it finds the intervals
    fixed = len(cfg.k_values) == 1 and not any(round(x * rate) > 0 for x in cfg.trim_values_s)
    if cfg.short_window_s and cfg.short_window_s < cfg.window_s and not fixed:
        ws = window_samples(cfg.short_window_s, rate)
        min_len = max(w, math.ceil(cfg.min_interval_s * rate))
        if ws < w:
            # the short-window candidates only when there are holds the long window
            # cannot see: still runs (at a middle threshold) shorter than its minimum
            # that no long-window interval (at the same threshold) touches or nears
            mv_s = _moving_variance_from_sums(sums.c1, c2, ws)
            short_len = max(ws, math.ceil(cfg.short_min_interval_s * rate))
            s_s, e_s = intervals_below(mv_s, SHORT_PROBE_K * init_var, ws, short_len, n_init)
            p_s, p_e = intervals_below(mvar, SHORT_PROBE_K * init_var, w, min_len, n_init)
            # "touches": within one long window of a long-window interval (a fragment
            # of a pose split by a bump, not a hold of its own)
            j = np.searchsorted(p_e + w, s_s, side="right")
            touches = (j < len(p_s)) & (p_s[np.minimum(j, len(p_s) - 1)] - w < e_s)
            if np.any(((e_s - s_s) < min_len) & ~touches):
                families.append((cfg.short_window_s, cfg.short_min_interval_s, ws, mv_s))
    cands: list[dict] = []
    most = 0
    n_steps = len(families) * len(cfg.k_values)
    step = 0
    trims = (0.0, *(x for x in cfg.trim_values_s if round(x * rate) > 0))
    margins = np.array([round(x * rate) for x in trims])
    z_p = _normal_upper(cfg.consistency_p)
    seen: dict[tuple, dict] = {}
    for win_s, min_s, wf, mv in families:  # two window lengths × a handful of thresholds
        min_len = max(wf, math.ceil(min_s * rate))
        for k in cfg.k_values:
            if progress is not None:
                progress(step / n_steps)
            step += 1
            starts, ends = intervals_below(mv, k * init_var, wf, min_len, n_init)
            key = (wf, starts.tobytes(), ends.tobytes())
            if key in seen:  # a looser k found the very same intervals: same verdicts
                if wf == w:
                    most = seen[key]["found"]
                cands.append({**seen[key], "k": float(k)})
                continue
            if edges is not None:
                starts, ends = edges.refine(starts, ends, min_len)
            if bad_prefix is not None:  # no interval may hold a saturated sample
                clean = bad_prefix[ends] == bad_prefix[starts]
                clean[0] = True
                starts, ends = starts[clean], ends[clean]
            if wf == w:  # reported: the count at the most tolerant threshold (no splits)
                most = len(starts)
            nk = len(starts)
            if nk == 0:
                continue
            # every trim of every interval at once (T, K): each interval keeps the
            # least trim at which it is consistent with the still period's noise
            s2 = starts[None, :] + margins[:, None]
            e2 = ends[None, :] - margins[:, None]
            s2[:, 0] = starts[0]  # the initial still period has no motion before it
            n_all = accel.shape[0]
            s2 = np.minimum(s2, n_all - 2)  # over-trimmed spans: kept valid, then too short
            e2 = np.minimum(np.maximum(e2, s2 + 2), n_all)
            ok = _consistent_spans(s2.ravel(), e2.ravel(), sums, noise, z_p)
            ok = ok.reshape(s2.shape) & ((e2 - s2) >= wf)
            ok[0, 0] = True  # the initial still period defines the noise
            if fixed:  # the rule itself: every interval as found, consistency only reported
                good = np.ones(nk, dtype=bool)
                level = np.zeros(nk, dtype=int)
                ms, me = starts, ends
                n_bad = int(nk - ok.any(axis=0).sum())
            else:
                good = ok.any(axis=0)
                level = np.argmax(ok, axis=0)  # the first (least) trim that passes
                sel = (level * nk + np.arange(nk))[good]
                ms, me = _merge_fragments(
                    s2.ravel()[sel], e2.ravel()[sel], sums, noise, z_p, bad_prefix
                )
                n_bad = int(nk - good.sum())
            cands.append(
                {"window_s": float(win_s), "k": float(k),
                 "trim_s": float(np.mean(margins[level[good]]) / rate),
                 "trimmed": int(np.count_nonzero(level[good] > 0)),
                 "merged": int(good.sum() - len(ms)),
                 "found": nk, "intervals": len(ms), "inconsistent": n_bad,
                 "consistent": n_bad == 0 or fixed, "_starts": ms, "_ends": me,
                 "_found": (s2[-1], e2[-1])}
            )  # fmt: skip
            seen[key] = cands[-1]
    for c in cands:
        c["_st"] = sums.stats(c["_starts"], c["_ends"])
        c["samples"] = int(np.sum(c["_st"].n))
    # a candidate identical to an earlier one (same intervals, looser k) can only tie it:
    # the earlier (tighter) one wins the tie-break anyway
    usable = [c for c in cands if len(c["_st"]) >= cfg.min_intervals]
    relaxed = False
    if not usable:
        # the noise test left too few poses (a hand-held session is noisier than its still
        # start on the table): keep the intervals as found, said in the reason, rather
        # than refuse a session whose poses are all there
        for c in cands:
            if "_found" in c and len(c["_found"][0]) >= cfg.min_intervals:
                # fragments of one pose (a long hold split at noisy windows) are still one
                # pose: joined as before, so a session that never left its first pose is
                # too short, not a pile of fragments that fails on coverage
                found = _merge_fragments(*c["_found"], sums, noise, z_p, bad_prefix)
                if len(found[0]) < cfg.min_intervals:
                    continue
                c["_starts"], c["_ends"] = found
                c["_st"] = sums.stats(c["_starts"], c["_ends"])
                c["samples"] = int(np.sum(c["_st"].n))
                c["intervals"] = len(c["_starts"])
                usable.append(c)
        relaxed = bool(usable)
    if not usable:
        raise TooFewPosesError(most, cfg.min_intervals)
    full = [c for c in usable if c["consistent"]]
    pool = full or usable
    # one fit at a reference candidate (the consistent one with most samples); every
    # candidate's information is then taken at these same parameters, so candidates
    # differ only by their intervals
    ref = max(pool, key=lambda c: (c["samples"], -cands.index(c)))
    st_ref = ref["_st"]
    theta = accel_fit.initial_guess(st_ref.mean, gravity)
    theta = _robust_quick_fit(theta, st_ref, gravity, cfg.min_intervals)
    if not np.all(np.isfinite(theta)) or np.any(theta[3:6] <= 0):
        theta = accel_fit.initial_guess(st_ref.mean, gravity)
    prior = accel_fit.WeakPrior.around(theta, st_ref, gravity)
    col = 1.0 / np.maximum(
        np.linalg.norm(accel_fit.interval_jacobian(theta, st_ref, gravity), axis=0), 1e-300
    )
    for c in pool:
        c["logdet"] = _information_logdet(theta, c["_st"], gravity, col, prior.weight**2)
    best = max(c["logdet"] for c in pool)
    # deterministic tie-break: the first candidate (primary window, tighter k, less
    # trim) within 1e-6 of the best, so the last bits of floating point decide nothing
    win = next(c for c in pool if c["logdet"] >= best - 1e-6)
    starts, ends, st_win = win["_starts"], win["_ends"], win["_st"]
    th = _robust_quick_fit(theta, st_win, gravity, cfg.min_intervals)
    if not np.all(np.isfinite(th)) or np.any(th[3:6] <= 0):
        th = theta
    tighter = [c for c in pool if c is not win and c["samples"] < win["samples"]]
    reason = (
        f"most information (log det of the accelerometer information {win['logdet']:.2f}) among "
        f"{len(full)} candidates whose every interval is consistent with the still period's noise"
        if full
        else "no candidate had every interval consistent with the still period's noise: the "
        f"inconsistent intervals were left out of each and the most informative kept "
        f"({win['inconsistent']} left out)"
    )
    if relaxed:
        reason = (
            "the still poses are noisier than the still start (hand-held?): too few passed "
            "the noise test, so every interval was kept as found and the most informative "
            "candidate chosen, each trimmed by the largest trim at both ends"
        )
    if tighter:
        reason += f"; {len(tighter)} consistent candidates with fewer still samples brought less"
    keys = ("window_s", "k", "trim_s", "trimmed", "merged", "found", "intervals", "samples",
            "inconsistent", "consistent")  # fmt: skip
    sweep = []
    for c in cands:
        row = {key: c[key] for key in keys}
        row["logdet"] = c.get("logdet")
        row["chosen"] = c is win
        sweep.append(row)
    choice = {
        "criterion": "max log det of the accelerometer information among noise-consistent candidates",
        "window_s": win["window_s"],
        "k": win["k"],
        "trim_s": win["trim_s"],
        "intervals": len(starts),
        "left_out_inconsistent": win["inconsistent"],
        "trimmed": win["trimmed"],
        "merged": win["merged"],
        "logdet": win["logdet"],
        "noise_inflation": tau,
        "consistency_p": cfg.consistency_p,
        "reason": reason,
    }
    return StaticIntervals(
        starts=starts,
        ends=ends,
        threshold=win["k"] * init_var,
        k=win["k"],
        init_variance=init_var,
        trim_s=win["trim_s"],
        window=window_samples(win["window_s"], rate),
        sweep=sweep,
        accel_theta=th,
        n_init=n_init,
        init_warning=init_warning,
        accel_inflation=tau,
        choice=choice,
    )


def _robust_quick_fit(
    theta: np.ndarray, st: accel_fit.IntervalStats, gravity: float, min_intervals: int
) -> np.ndarray:
    """A quick accel fit, refitted without the poses whose radial residual stands out
    (a bumped pose must not steer the detector; the final fit rejects and reports them)."""
    th = accel_fit.quick_fit(theta, st, gravity)
    if not np.all(np.isfinite(th)) or np.any(th[3:6] <= 0):
        return th
    e = accel_fit.interval_residuals(th, st, gravity)
    sig = math.sqrt(np.sum(accel_fit.radial_scatter(th, st)) / max(np.sum(st.n - 1), 1))
    mad = 1.4826 * float(median(np.abs(e - median(e))))
    inl = np.abs(e) <= 5.0 * max(sig, mad, 1e-300)
    if not inl.all() and inl.sum() >= min_intervals:
        th = accel_fit.quick_fit(th, st.subset(inl), gravity)
    return th
