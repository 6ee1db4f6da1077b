"""The gyroscope bias as the still poses measure it: pooled over every static
interval (:func:`static_bias`), or per interval with a random walk between them
(:func:`interval_biases`, :func:`_bias_prior`) for the interpolated bias model
(:mod:`station.calibration.gyro_fit`'s docstring, "Interpolated bias").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from station.calibration.gyro_motions import Motions
from station.numeric import median


def static_bias(
    mo: Motions, rate_std_raw: np.ndarray, outlier_sigma: float = 5.0
) -> tuple[np.ndarray, np.ndarray, int]:
    """Bias (3,) raw from the gyro means of the static intervals, its 1-sigma (3,)
    raw, and how many intervals it pools. Intervals whose mean departs from the
    pooled one by more than ``outlier_sigma`` of its own noise (a turn about the
    vertical that the accelerometer cannot see) are left out, worst first."""
    n = mo.static_n
    mean = mo.static_sum / n[:, None]
    keep = n > 0
    sd = np.maximum(rate_std_raw, 1e-300)
    while True:
        pooled = mo.static_sum[keep].sum(axis=0) / n[keep].sum()
        z = np.max(np.abs(mean - pooled) * np.sqrt(n)[:, None] / sd, axis=1)
        z[~keep] = 0.0
        worst = int(np.argmax(z))
        if z[worst] <= outlier_sigma or keep.sum() <= 1:
            break
        keep[worst] = False
    return -pooled, sd / np.sqrt(n[keep].sum()), int(keep.sum())


@dataclass
class IntervalBiases:
    """The bias measured at each used static interval (:func:`interval_biases`).

    measured: (U, 3) raw, −mean gyro of each interval; std: (U, 3) raw, its
    1-sigma; keep: (U,) bool, the interval's mean is a measurement of its bias
    (False: left out as an outlier); start: (U, 3) raw, a starting value (the
    measurement, or the neighbours' prediction for a left-out interval);
    walk: (3,) raw/√s, the random-walk intensity of the bias that the kept
    means show beyond their noise (floored at a tiny positive value: no drift
    seen); gap: (U − 1,) s, the effective time between consecutive means
    (Var(mean_{j+1} − mean_j) = walk² · gap_j for a random walk)."""

    measured: np.ndarray
    std: np.ndarray
    keep: np.ndarray
    start: np.ndarray
    walk: np.ndarray
    gap: np.ndarray


def _neighbour_prediction(
    c: np.ndarray, value: np.ndarray, sd: np.ndarray, keep: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Each interval's value (U, 3) predicted linearly in time c (U,) from kept ones:
    interpolated between the nearest kept neighbours on either side, extrapolated
    from the two nearest on one side past the ends (a drift is no outlier there
    either); and the prediction's variance."""
    k_idx = np.flatnonzero(keep)
    nk = len(k_idx)
    j = np.arange(len(c))
    li = np.searchsorted(k_idx, j, side="left") - 1  # position of the last kept before j
    ri = np.searchsorted(k_idx, j, side="right")  # ... of the first kept after j
    both = (li >= 0) & (ri < nk)
    left_only = (li >= 0) & (ri >= nk)
    p0 = np.where(both, li, np.where(left_only, li - 1, ri))
    p1 = np.where(both, ri, np.where(left_only, li, ri + 1))
    p0, p1 = k_idx[np.clip(p0, 0, nk - 1)], k_idx[np.clip(p1, 0, nk - 1)]
    span = c[p1] - c[p0]
    a = np.where(p1 != p0, (c - c[p0]) / np.where(p1 != p0, span, 1.0), 0.0)[:, None]
    pred = (1.0 - a) * value[p0] + a * value[p1]
    var = (1.0 - a) ** 2 * sd[p0] ** 2 + a**2 * sd[p1] ** 2
    return pred, var


def interval_biases(
    mo: Motions, rate_std_raw: np.ndarray, outlier_sigma: float = 5.0
) -> IntervalBiases:
    """Bias (3,) raw at each used static interval: −its mean gyro, 1-sigma the
    per-sample noise / √samples; and the random-walk intensity of the bias.

    An interval whose mean departs from the line through its neighbours by
    more than ``outlier_sigma`` (in units of its noise times the robust scatter
    of all intervals about their neighbours, so that a drifting bias is not an
    outlier) — a slow turn about the vertical that the accelerometer cannot
    see — is left out, worst first. The first interval (the initial still
    period, the reference) is always kept.

    Walk (method of moments over consecutive kept means, per axis): for a random
    walk of intensity q, two interval means (lengths h₁, h₂, centres Δt apart)
    differ by Var = q²(Δt − (h₁ + h₂)/6) + σ₁² + σ₂² (the mean over an interval
    is not its centre value); q² = Σ(d² − σ₁² − σ₂²)⁺ / Σ(Δt − (h₁ + h₂)/6).
    """
    n = mo.static_n
    c = mo.static_t
    meas = -mo.static_sum / n[:, None]
    sd = np.maximum(rate_std_raw, 1e-300) / np.sqrt(n)[:, None]
    keep = n > 0
    while True:
        pred, var = _neighbour_prediction(c, meas, sd, keep)
        z = np.abs(meas - pred) / np.sqrt(sd**2 + var)
        cand = keep.copy()
        cand[0] = False
        if cand.sum() < 3:
            break
        scale = max(1.0, float(median(z[cand])) / 0.6745)  # median |N(0, 1)|
        zz = np.where(cand[:, None], z / scale, 0.0).max(axis=1)
        worst = int(np.argmax(zz))
        if zz[worst] <= outlier_sigma or keep.sum() <= 4:
            break
        keep[worst] = False
    pred, _ = _neighbour_prediction(c, meas, sd, keep)
    h = n * float(median(mo.dt))  # s, each interval's length
    gap = np.diff(c) - (h[:-1] + h[1:]) / 6.0  # > 0: the intervals do not overlap
    k_idx = np.flatnonzero(keep)
    d = np.diff(meas[k_idx], axis=0)
    v = sd[k_idx][:-1] ** 2 + sd[k_idx][1:] ** 2
    g_k = np.diff(c[k_idx]) - (h[k_idx][:-1] + h[k_idx][1:]) / 6.0
    q2 = np.maximum(np.sum(d * d - v, axis=0), 0.0) / max(float(np.sum(g_k)), 1e-300)
    # floor: a walk 1000× below the noise of a mean over a typical gap (no drift seen;
    # keeps the random-walk rows finite: the biases then move together, as if pooled)
    q2_min = (1e-3 * median(sd, axis=0)) ** 2 / max(float(median(gap)), 1e-300)
    return IntervalBiases(
        measured=meas,
        std=sd,
        keep=keep,
        start=np.where(keep[:, None], meas, pred),
        walk=np.sqrt(np.maximum(q2, q2_min)),
        gap=gap,
    )


def _bias_prior(meas: IntervalBiases) -> tuple[np.ndarray, np.ndarray]:
    """Prior of the per-interval biases from their measurements and the random walk
    between neighbours: mean (U, 3) raw and covariance (3, U, U), one per axis (the
    precision is tridiagonal: each kept mean's weight on the diagonal, the walk's
    1/(q² gap) coupling neighbours)."""
    nb = len(meas.keep)
    w2 = np.where(meas.keep[:, None], 1.0 / np.maximum(meas.std, 1e-300) ** 2, 0.0)  # (U, 3)
    r2 = (1.0 / (meas.walk[None, :] ** 2 * meas.gap[:, None])).T  # (3, U − 1)
    j = np.arange(nb)
    prec = np.zeros((3, nb, nb))
    prec[:, j, j] = w2.T
    prec[:, j[:-1], j[:-1]] += r2
    prec[:, j[1:], j[1:]] += r2
    prec[:, j[:-1], j[1:]] = -r2
    prec[:, j[1:], j[:-1]] = -r2
    sc = 1.0 / np.sqrt(np.einsum("aii->ai", prec))  # equilibrate: the walk rows may be stiff
    cov = np.linalg.inv(prec * sc[:, :, None] * sc[:, None, :]) * sc[:, :, None] * sc[:, None, :]
    rhs = w2 * np.where(meas.keep[:, None], meas.measured, 0.0)
    return np.einsum("aij,ja->ia", cov, rhs), cov
