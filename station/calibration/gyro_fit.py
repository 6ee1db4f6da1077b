"""Gyroscope fit: integrate the calibrated rate over each motion between two
static intervals and compare the predicted gravity direction with the measured one.

Integration (per step between samples i and i+1, dt = t[i+1] − t[i]): the rate
is taken linear between the samples, and the step's rotation vector is the
second-order Magnus (coning-corrected) one,
``φ_i = (ω_i + ω_{i+1})/2 · dt + (ω_i × ω_{i+1}) · dt²/12``, applied exactly
with the exponential map; exact for a linearly varying rate to O(dt⁴) per
step. All motions are integrated at once by a segmented parallel prefix
product of quaternions (see :func:`rotations.segment_prefix`): no per-sample
Python loop.

Jacobian: perturbing φ_i by δφ_i perturbs the motion's rotation R = Π Exp(φ_i)
as R Exp(Σ_i C_i J_r(φ_i) δφ_i) with C_i = R_{i+1..m}ᵀ = Rᵀ P_i (P_i the prefix
product). ω is linear in the raw rate, so Σ_i C_i J_r(φ_i) ∂φ_i/∂θ collapses to
four per-motion 3×3 sums (one per raw axis and one for the bias) — one pass.
``C_i J_r(φ_i)`` is taken as ``Rᵀ (P_{i−1} + P_i)/2`` (the rotation at the step's
midpoint, second order) and the coning term is left out of the Jacobian (it
is ~dt/12 of the main term): the Jacobian steers the solver, the residuals are exact.

Solver: Gauss–Newton on an exact-to-first-order surrogate. One full
integration gives each motion's rotation R_k(θ₀) and Jacobian J_k; then
``R_k(θ₀ + δ) ≈ R_k(θ₀) Exp(J_k δ)`` makes the cost O(motions), and
Levenberg–Marquardt (:func:`lsq.levenberg_marquardt`, numpy) minimises it over δ.
The integration is redone at θ₀ + δ and the surrogate rebuilt until δ is
negligible against the parameter uncertainty (typically 3 integrations).

Residual of motion k: ``B_{k+1}ᵀ (R_kᵀ u_k − u_{k+1})`` (2,), rad, with u the
measured gravity directions (unit vectors, body frame) and B_{k+1} (3, 2) a
basis of the tangent plane at u_{k+1}. The residuals of all motions are
whitened together with their full covariance: ``σ_ω² Σ dt_i² I`` (gyro white
noise integrated over the motion: long motions weigh less) plus the noise of
the measured directions (σ_u per static mean), which two consecutive motions
share — pose k+1 ends motion k and starts motion k+1. This generalised least
squares is the maximum likelihood with each pose's direction as a nuisance;
with this and the bias prior below, the fit reaches the Cramér–Rao bound of
:mod:`station.calibration.gyro_bound` on the issue's simulated sessions.

The bias enters through a prior ``(b − b₀)/σ_b₀`` with b₀ the mean gyro
reading over *all* used static intervals (the device is still there), not only
the initial still period: ~5× the samples on those sessions, a bias error
halved and, through its correlation with the motions, smaller scale and
misalignment errors. Intervals whose mean disagrees with the pooled one
(``outlier_sigma``) are left out. Its uncertainty is carried into every
parameter's.

Interpolated bias (``bias_model="interpolated"``, for a bias that drifts during
the session; :func:`_fit_gyro_interpolated`): one bias b_j per used static
interval, b(t) during motion k linear in time between b_k and b_{k+1}, anchored at
the intervals' centre times (an interval's mean measures the bias there). The
b_j are nuisance parameters with a Gaussian prior built from two kinds of
information: each interval's mean gyro (σ_j = per-sample noise / √samples;
intervals whose mean departs from its neighbours' line are left out,
:func:`interval_biases`), and a random walk between neighbours,
b_{j+1} − b_j ~ N(0, q² gap_j), whose intensity q is estimated from how much the
means scatter beyond their noise (method of moments). With no drift q is tiny
and the biases move together — the pooled fit's information, no loss; with
drift each motion gets the bias of its own time and the drift no longer leaks
into misalignment and scale. The biases are marginalised (generalised least
squares with their prior in the residual covariance, then their best linear
predictor), so the solver keeps the pooled fit's 9-parameter surrogate and
(2·motions)-sized dense algebra. Uncertainty: the joint posterior of the
parameters and every b_j; the motions' excess scatter (a drift not linear
between poses: model error) goes to the motions' own noise as a variance
component, not to the measured biases.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from station.calibration.errors import FitFailedError, NoMotionError
from station.calibration.lsq import cholesky_solve, inverse_lower, levenberg_marquardt
from station.calibration.model import gyro_basis, gyro_matrix
from station.calibration.rotations import (
    qexp_t,
    qmatrix_t,
    segment_prefix,
    segment_product,
    skew,
    so3_exp,
)
from station.numeric import median, quantile

FULL = np.arange(12)
SCALE_BIAS = np.arange(6, 12)
FULL_FIXED_BIAS = np.arange(9)
SCALE_FIXED_BIAS = np.arange(6, 9)


@dataclass
class Motions:
    """Steps of every motion, flattened, component-first. Motion k goes from
    the last sample of static interval ``src[k]`` to the first sample of
    interval ``dst[k]``.

    w0, w1: (3, N) raw rate at both ends of each step; dt: (N,) s;
    lengths: (M,) steps per motion; src, dst: (M,) interval indices.
    static_sum: (U, 3) raw sum and static_n: (U,) sample count of the gyro over
    each used static interval (the device is still there, so they measure −bias);
    None when unknown. Motion k runs from used interval k to used interval k + 1.
    static_t: (U,) s, the centre time of each used interval (where its mean
    measures the bias); frac0, frac1: (N,) where each step's two samples lie
    between the centres of the motion's two intervals (0 at the first, 1 at the
    second): the weights of the linear-in-time bias interpolation.
    """

    w0: np.ndarray
    w1: np.ndarray
    dt: np.ndarray
    lengths: np.ndarray
    src: np.ndarray
    dst: np.ndarray
    static_sum: np.ndarray | None = None
    static_n: np.ndarray | None = None
    static_t: np.ndarray | None = None
    frac0: np.ndarray | None = None
    frac1: np.ndarray | None = None

    @property
    def offsets(self) -> np.ndarray:
        return np.cumsum(self.lengths) - self.lengths

    def durations(self) -> np.ndarray:
        """(M,) s."""
        return np.add.reduceat(self.dt, self.offsets)


def build_motions(
    t: np.ndarray, gyro: np.ndarray, starts: np.ndarray, ends: np.ndarray, use: np.ndarray
) -> Motions:
    """Motions between consecutive *used* static intervals (``use`` (K,) bool).

    Intervals are samples [starts[k], ends[k]); integration runs from sample
    ends[a] − 1 to starts[b] (both included as step ends).
    """
    idx = np.flatnonzero(use)
    if len(idx) < 2:
        raise NoMotionError(
            "fewer than two usable static poses: no motion to fit the gyroscope on",
            hint="record several still poses with rotations between them",
        )
    src, dst = idx[:-1], idx[1:]
    first = ends[src] - 1
    lengths = starts[dst] - first
    seg_first = np.repeat(first - (np.cumsum(lengths) - lengths), lengths)
    steps = np.arange(int(lengths.sum())) + seg_first
    g_t = np.ascontiguousarray(gyro.T)
    # gyro sum over each used interval: reduceat over [start, end) pairs (even entries)
    bounds = np.column_stack([starts[idx], ends[idx]]).ravel()
    if bounds[-1] >= gyro.shape[0]:
        bounds = bounds[:-1]  # the last interval runs to the end of the recording
    st_sum = np.add.reduceat(gyro, bounds, axis=0)[0::2]
    n_st = (ends[idx] - starts[idx]).astype(float)
    centre = 0.5 * (t[starts[idx]] + t[ends[idx] - 1])
    c_src = np.repeat(centre[:-1], lengths)
    span = np.repeat(np.diff(centre), lengths)
    return Motions(
        w0=g_t[:, steps],
        w1=g_t[:, steps + 1],
        dt=t[steps + 1] - t[steps],
        lengths=lengths,
        src=src,
        dst=dst,
        static_sum=st_sum,
        static_n=n_st,
        static_t=centre,
        frac0=(t[steps] - c_src) / span,
        frac1=(t[steps + 1] - c_src) / span,
    )


@dataclass
class Preintegration:
    """rot: (M, 3, 3) rotation of each motion (end body frame to start body
    frame); jac: (M, 3, 12) ∂(rotation vector of R, right perturbation)/∂θ, or None
    (its bias columns: a common shift of the bias). With interpolated biases,
    jac_src / jac_dst (M, 3, 3): ∂/∂ the bias of the motion's first / second
    static interval (their sum is jac's bias columns)."""

    rot: np.ndarray
    jac: np.ndarray | None
    jac_src: np.ndarray | None = None
    jac_dst: np.ndarray | None = None


def preintegrate(
    theta: np.ndarray,
    mo: Motions,
    with_jacobian: bool = True,
    biases: np.ndarray | None = None,
) -> Preintegration:
    """Integrate every motion at gyro parameters theta (12,). See module docstring.

    biases: None (the bias is theta[9:12] throughout), or (U, 3) raw, the bias
    at each used static interval's centre: the bias during motion k is then
    linear in time between biases[k] and biases[k + 1] (``mo.frac0/frac1``), and
    theta[9:12] is not used."""
    m = gyro_matrix(theta)
    dt = mo.dt
    if biases is None:
        b = theta[9:12, None]
        om0 = m @ (mo.w0 + b)  # (3, N) rad/s
        om1 = m @ (mo.w1 + b)
        fm = None
    else:
        b_src = np.repeat(biases[:-1].T, mo.lengths, axis=1)  # (3, N)
        b_step = np.repeat((biases[1:] - biases[:-1]).T, mo.lengths, axis=1)
        b0 = b_src + mo.frac0 * b_step
        b1 = b_src + mo.frac1 * b_step
        om0 = m @ (mo.w0 + b0)
        om1 = m @ (mo.w1 + b1)
        b = 0.5 * (b0 + b1)
        fm = 0.5 * (mo.frac0 + mo.frac1)
    cone = np.cross(om0, om1, axis=0) * (dt * dt / 12.0)
    phi = 0.5 * (om0 + om1) * dt + cone
    q = qexp_t(phi)
    nm = len(mo.lengths)
    if not with_jacobian:
        return Preintegration(qmatrix_t(segment_product(q, mo.lengths)).T.reshape(nm, 3, 3), None)
    p = qmatrix_t(segment_prefix(q, mo.lengths))  # (9, N) prefix rotations P_i, row-major
    offs = mo.offsets
    rot = p[:, offs + mo.lengths - 1].T.reshape(nm, 3, 3)
    # C_i J_r(φ_i) = Rᵀ P_i J_r(φ_i) ≈ Rᵀ P_{i−½} ≈ Rᵀ (P_{i−1} + P_i)/2 (second order)
    w = p.copy()
    w[:, 1:] += p[:, :-1]
    w[:, offs] = p[:, offs] + np.eye(3).reshape(9, 1)
    w *= 0.5 * dt
    v = 0.5 * (mo.w0 + mo.w1) + b  # raw; the rate is linear in it
    rt = np.transpose(rot, (0, 2, 1))
    basis = gyro_basis(theta)
    jac = np.zeros((nm, 3, 12))
    for c_ax in range(3):  # three raw axes, not samples
        s_c = np.add.reduceat(w * v[c_ax], offs, axis=1).T.reshape(nm, 3, 3)
        jac += (rt @ s_c) @ basis[c_ax]
    jac[:, :, 9:12] = (rt @ np.add.reduceat(w, offs, axis=1).T.reshape(nm, 3, 3)) @ m
    if fm is None:
        return Preintegration(rot, jac)
    # the bias at a step is (1 − f) b_src + f b_dst, f its midpoint's fraction
    jac_dst = (rt @ np.add.reduceat(w * fm, offs, axis=1).T.reshape(nm, 3, 3)) @ m
    return Preintegration(rot, jac, jac[:, :, 9:12] - jac_dst, jac_dst)


@dataclass
class GyroFit:
    """Result of :func:`fit_gyro`. theta/std (12,) DESIGN order incl. bias; cov (12, 12);
    angle: (M,) rad angle between predicted and measured gravity per motion;
    outlier: (M,) bool; chi2_red: reduced χ² of the residuals; jacobian: weighted
    residual Jacobian (2·kept, 12) at theta (tangent-plane residuals, whitened
    with their full covariance; its bias columns: a common shift of the bias).
    bias_model: ``pooled`` | ``interpolated``; biases: with ``interpolated``, the
    per-interval series ``{"t" (U,) s, "bias" (U, 3) fitted raw, "std" (U, 3),
    "measured" (U, 3) −mean gyro, "measured_std" (U, 3), "used" (U,) bool}``, else None."""

    theta: np.ndarray
    cov: np.ndarray
    std: np.ndarray
    angle: np.ndarray
    outlier: np.ndarray
    chi2_red: float
    sigma_rate: float
    jacobian: np.ndarray
    free: np.ndarray
    motions: Motions
    nfev: int = 0
    info: dict = field(default_factory=dict)
    bias_model: str = "pooled"
    biases: dict | None = None


def tangent_basis(u: np.ndarray) -> np.ndarray:
    """(K, 3, 2) orthonormal basis of the plane perpendicular to each unit vector u (K, 3)."""
    ref = np.where(np.abs(u[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    e1 = np.cross(u, ref)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(u, e1)
    return np.stack([e1, e2], axis=2)


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.sum(a * b, axis=1))


def initial_scale(mo: Motions, u: np.ndarray, bias: np.ndarray) -> float:
    """Common raw-to-rad/s scale guess: the gravity direction turns by at most the
    integrated |rate| during a motion, by about that much for typical motions."""
    v = 0.5 * (mo.w0 + mo.w1) + bias[:, None]
    integ = np.add.reduceat(np.sqrt(np.sum(v * v, axis=0)) * mo.dt, mo.offsets)
    alpha = _angle(u[mo.src], u[mo.dst])
    ok = (alpha > np.radians(10.0)) & (integ > 0)
    if not np.any(ok):
        raise NoMotionError(
            "no motion between static poses turns the device by more than 10°",
            hint="turn the device to clearly different orientations between still poses",
        )
    return float(quantile(alpha[ok] / integ[ok], 0.9))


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


def _free_params(model: str, refine_bias: bool, held: np.ndarray | None = None) -> np.ndarray:
    """Indices fitted: the model's, less the ``held`` ones (misalignment/scale, < 9)."""
    if model == "full":
        free = FULL if refine_bias else FULL_FIXED_BIAS
    elif model == "scale_bias":
        free = SCALE_BIAS if refine_bias else SCALE_FIXED_BIAS
    elif model == "bias":
        free = np.empty(0, dtype=int)
    else:
        raise ValueError(f"unknown gyro model {model!r}")
    if held is None or len(held) == 0:
        return free
    held = np.asarray(held, int)
    if np.any((held < 0) | (held >= 9)):
        raise ValueError("only misalignment and scale parameters (indices 0–8) can be held")
    return np.array([i for i in free if i not in set(held.tolist())], dtype=int)


def _motion_noise_cov(
    mo: Motions,
    sigma_u: np.ndarray,
    a_src: np.ndarray,
    kp: np.ndarray,
    n_poses: int,
    gyro_var: np.ndarray,
) -> np.ndarray:
    """(2k, 2k) covariance of the kept (``kp``) motions' tangent residuals: the gyro
    noise integrated over each motion (``gyro_var`` (M,) rad², per component) plus the
    noise of the measured directions (σ_u per pose), which consecutive motions share
    (pose k+1 ends motion k and starts k+1; a_src (M, 2, 2) = B_dstᵀ R_kᵀ B_src carries
    the start pose's)."""
    idx = np.flatnonzero(kp)
    nk = len(idx)
    # loadings of the residuals (2 per motion) on the poses' direction noise
    # (2 per pose, unit variance): sparse, two 2×2 blocks per motion
    shape = (nk, 2, 2)
    rows = np.broadcast_to(2 * np.arange(nk)[:, None, None] + np.arange(2)[:, None], shape)
    c_src = np.broadcast_to(2 * mo.src[idx][:, None, None] + np.arange(2), shape)
    c_dst = np.broadcast_to(2 * mo.dst[idx][:, None, None] + np.arange(2), shape)
    v_src = sigma_u[mo.src[idx], None, None] * a_src[idx]
    v_dst = -sigma_u[mo.dst[idx], None, None] * np.broadcast_to(np.eye(2), shape)
    vals = np.concatenate([v_src.ravel(), v_dst.ravel()])
    ij = (np.tile(rows.ravel(), 2), np.concatenate([c_src.ravel(), c_dst.ravel()]))
    # small: 2 rows per motion, dense is cheapest; every (row, column) occurs once
    # (a motion's two poses differ), so plain assignment is the sum
    gg = np.zeros((2 * nk, 2 * n_poses))
    gg[ij] = vals
    g_var = np.maximum(gyro_var[idx], 1e-24)  # floor: noiseless input stays finite
    return gg @ gg.T + np.diag(np.repeat(g_var, 2))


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


def _surrogate_step(
    x: np.ndarray,
    jac: np.ndarray,
    target: np.ndarray,
    basis: np.ndarray,
    wh: np.ndarray,
    off: np.ndarray,
    pw: np.ndarray,
    prior_res: np.ndarray,
) -> np.ndarray:
    """δ minimising |wh (Bᵀ(Exp(−J δ) x − target) + off)|² + |pw (prior_res + δ)|² over
    the given motions (x, target (k, 3); jac (k, 3, n); basis (k, 3, 2); off (2k,))."""
    n = jac.shape[2]
    prior_rows = np.diag(pw)

    def fun(d: np.ndarray) -> np.ndarray:
        xd = np.einsum("kij,kj->ki", so3_exp(-(jac @ d)), x)
        res = wh @ (np.einsum("kia,ki->ka", basis, xd - target).ravel() + off)
        return np.concatenate([res, pw * (prior_res + d)])

    def jacobian(d: np.ndarray) -> np.ndarray:
        xd = np.einsum("kij,kj->ki", so3_exp(-(jac @ d)), x)
        jj = wh @ np.einsum("kia,kin->kan", basis, skew(xd) @ jac).reshape(-1, n)
        return np.vstack([jj, prior_rows])

    return levenberg_marquardt(fun, np.zeros(n), jacobian, xtol=1e-12, ftol=1e-14).x


def _fit_gyro_interpolated(
    mo: Motions,
    u: np.ndarray,
    sigma_u: np.ndarray,
    theta0: np.ndarray,
    rate_std_raw: np.ndarray,
    model: str,
    refine_bias: bool,
    robust: bool,
    outlier_sigma: float,
    max_outlier_fraction: float,
    du_dtheta_a: np.ndarray | None,
    accel_cov: np.ndarray | None,
    max_outer: int,
    exclude: np.ndarray | None = None,
    held: np.ndarray | None = None,
) -> GyroFit:
    """:func:`fit_gyro` with ``bias_model="interpolated"`` (module docstring).

    The per-interval biases b (U, 3) are marginalised: with the residuals linear in b
    about the current b_c (∂r/∂b = J_b, per motion its two intervals' 2×3 blocks) and
    b's Gaussian prior N(m_b, Σ_b) (:func:`_bias_prior`), the misalignment and scale
    minimise the generalised least squares of r̃ = r + J_b (m_b − b_c) with covariance
    C = C_motion + J_b Σ_b J_bᵀ (the same surrogate as the pooled fit, 9 parameters),
    and b is its best linear predictor b = m_b − Σ_b J_bᵀ C⁻¹ r̃, re-linearised until
    both steps are negligible. All dense algebra stays (2·motions)² like the pooled
    fit's (a joint dense solve over 9 + 3U parameters ran 2–10× slower where BLAS
    threads compete for a few cores). Covariance: the joint posterior of (θ, b), the motions' excess scatter
    given to C_motion as a variance component s (r̃ᵀ (s C_motion + J_b Σ_b J_bᵀ)⁻¹ r̃
    = degrees of freedom), the accelerometer's uncertainty carried into both.
    """
    if mo.static_sum is None or mo.static_t is None or mo.frac0 is None:
        raise ValueError("the interpolated gyro bias needs the static intervals' gyro sums")
    free12 = _free_params(model, refine_bias, held)
    free = free12[free12 < 9]
    nf = len(free)
    bias_free = bool(np.any(free12 >= 9))
    nm = len(mo.lengths)
    nb = nm + 1
    if 2 * nm + (3 if bias_free else 0) < len(free12):
        raise NoMotionError(
            f"{nm} motions cannot determine {len(free12)} gyroscope parameters",
            hint="record more poses with rotations between them",
        )
    meas = interval_biases(mo, rate_std_raw, outlier_sigma if robust else np.inf)
    if bias_free:
        m_b, sig_b = _bias_prior(meas)
    else:  # the biases fixed at the measured ones
        m_b, sig_b = meas.start.copy(), np.zeros((3, nb, nb))
    b_cur = m_b.copy()
    sum_dt2 = np.add.reduceat(mo.dt**2, mo.offsets)
    u_src, u_dst = u[mo.src], u[mo.dst]
    basis = tangent_basis(u)  # (K, 3, 2)
    b_dst, b_src = basis[mo.dst], basis[mo.src]
    ar = np.arange(nm)
    s_diag = (sig_b[:, ar, ar].T, sig_b[:, ar, ar + 1].T, sig_b[:, ar + 1, ar + 1].T)  # (M, 3)
    # weak priors (0.1 rad of misalignment, 20 % of scale), as the pooled fit's
    pw = np.concatenate([np.full(6, 10.0), 5.0 / np.abs(theta0[6:9])])[free]
    prior_rows = np.diag(pw)
    # convergence: steps below 1e-3 in natural units (rad of misalignment, relative
    # scale; a pose's bias: rad it turns the motions next to it)
    fm = 0.5 * (mo.frac0 + mo.frac1) * mo.dt
    w_dst = np.add.reduceat(fm, mo.offsets)
    w_src = np.add.reduceat(mo.dt, mo.offsets) - w_dst
    reach = np.maximum(np.append(w_src, 0.0), np.insert(w_dst, 0, 0.0))  # (U,) s
    nat_b = reach[:, None] * np.abs(theta0[6:9])
    nat_th = np.concatenate([np.ones(6), 1.0 / np.abs(theta0[6:9])])[free]

    def rate_sigma(th: np.ndarray) -> float:
        return float(np.sqrt(np.mean((rate_std_raw * th[6:9]) ** 2)))

    def linearise(th: np.ndarray, b: np.ndarray) -> tuple[Preintegration, np.ndarray, np.ndarray]:
        pi = preintegrate(th, mo, True, biases=b)
        a_src = np.einsum("kia,kji,kjb->kab", b_dst, pi.rot, b_src)
        return pi, a_src, np.einsum("kji,kj->ki", pi.rot, u_src)

    def bias_jacs(x: np.ndarray, pi: Preintegration) -> tuple[np.ndarray, np.ndarray]:
        """∂r/∂b of each motion's start and end interval, (M, 2, 3) each."""
        jt = np.einsum("kia,kij->kaj", b_dst, skew(x))  # ∂r/∂(rotation vector)
        return jt @ pi.jac_src, jt @ pi.jac_dst

    def bias_cov(js: np.ndarray, jd: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """J_b Σ_b J_bᵀ (2k, 2k) over the motions idx (Σ_b per axis: no BLAS-sized products)."""
        nk = len(idx)
        if not bias_free:
            return np.zeros((2 * nk, 2 * nk))
        # (axis, motion, component) loadings on each motion's start / end interval
        lo = (js[idx].transpose(2, 0, 1), jd[idx].transpose(2, 0, 1))
        ends = (idx, idx + 1)
        c = np.zeros((nk, 2, nk, 2))
        for p in range(2):  # start / end interval of the row's motion
            for q in range(2):  # ... of the column's
                g = sig_b[:, ends[p]][:, :, ends[q]]  # (3, k, k)
                c += np.sum(
                    lo[p][:, :, :, None, None] * g[:, :, None, :, None] * lo[q][:, None, None],
                    axis=0,
                )
        return c.reshape(2 * nk, 2 * nk)

    def offset(js: np.ndarray, jd: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(M, 2) J_b (m_b − b): r̃ = r + offset."""
        db = m_b - b
        return np.einsum("kia,ka->ki", js, db[:-1]) + np.einsum("kia,ka->ki", jd, db[1:])

    def tangent(x: np.ndarray) -> np.ndarray:
        return np.einsum("kia,ki->ka", b_dst, x - u_dst)

    th = theta0.copy()
    th[9:12] = b_cur[0]
    keep = np.ones(nm, dtype=bool) if exclude is None else ~np.asarray(exclude, bool)
    max_out = int(max_outlier_fraction * nm) + int(nm - keep.sum())
    pi, a_src, x = linearise(th, b_cur)
    n_int = 1
    js, jd = bias_jacs(x, pi)
    while True:
        for _ in range(max_outer if nf or bias_free else 0):
            idx = np.flatnonzero(keep)
            sr = rate_sigma(th)
            js, jd = bias_jacs(x, pi)
            cov_r = _motion_noise_cov(mo, sigma_u, a_src, keep, len(u), sr**2 * sum_dt2)
            chol = np.linalg.cholesky(cov_r + bias_cov(js, jd, idx))
            wh = inverse_lower(chol)
            off = offset(js, jd, b_cur)
            d = np.zeros(nf)
            if nf:
                d = _surrogate_step(
                    x[keep], pi.jac[keep][:, :, free], u_dst[keep], b_dst[keep], wh,
                    off[keep].ravel(), pw, th[free] - theta0[free],
                )  # fmt: skip
            x_th = np.einsum("kij,kj->ki", so3_exp(-(pi.jac[:, :, free] @ d)), x)
            b_new = b_cur
            if bias_free:  # best linear predictor of the biases at the new θ
                v = cholesky_solve(chol, (tangent(x_th) + off)[keep].ravel()).reshape(-1, 2)
                g = np.zeros((nb, 3))
                g[idx] += np.einsum("kia,ki->ka", js[idx], v)
                g[idx + 1] += np.einsum("kia,ki->ka", jd[idx], v)
                b_new = m_b - np.einsum("aij,ja->ia", sig_b, g)
            step_b = b_new - b_cur
            th = th.copy()
            th[free] += d
            th[9:12] = b_new[0]
            b_cur = b_new
            if np.all(np.abs(d) * nat_th < 1e-3) and np.all(np.abs(step_b) * nat_b < 1e-3):
                phi = (
                    pi.jac[:, :, free] @ d
                    + np.einsum("kij,kj->ki", pi.jac_src, step_b[:-1])
                    + np.einsum("kij,kj->ki", pi.jac_dst, step_b[1:])
                )
                x = np.einsum("kij,kj->ki", so3_exp(-phi), x)
                break
            pi, a_src, x = linearise(th, b_cur)
            n_int += 1
        sr = rate_sigma(th)
        b_var = (
            np.einsum("kia,ka->ki", js**2, s_diag[0])
            + 2.0 * np.einsum("kia,ka->ki", js * jd, s_diag[1])
            + np.einsum("kia,ka->ki", jd**2, s_diag[2])
        ).mean(axis=1)
        sig = np.sqrt(sr**2 * sum_dt2 + sigma_u[mo.src] ** 2 + sigma_u[mo.dst] ** 2 + b_var)
        z = np.linalg.norm((x - u_dst) / sig[:, None], axis=1)  # ~ chi with 2 dof per motion
        worst = _worst_motion(z, keep, outlier_sigma) if robust else None
        if worst is None or (~keep).sum() >= max_out:
            break
        keep[worst] = False
    if not np.all(np.isfinite(th)) or not np.all(np.isfinite(b_cur)) or np.any(th[6:9] <= 0):
        raise FitFailedError(
            "the gyroscope fit did not converge to a physical solution",
            hint="check the gyro units and that the motions between poses are recorded in full",
        )

    # ------------------------------------------------------------- covariance
    ang = _angle(x, u_dst)
    idx = np.flatnonzero(keep)
    nk = len(idx)
    sr = rate_sigma(th)
    jt = np.einsum("kia,kij->kaj", b_dst, skew(x))
    js, jd = jt @ pi.jac_src, jt @ pi.jac_dst
    c_m = _motion_noise_cov(mo, sigma_u, a_src, keep, len(u), sr**2 * sum_dt2)
    c_b = bias_cov(js, jd, idx)
    rt = (tangent(x) + offset(js, jd, b_cur))[keep].ravel()

    dof = max(2 * nk - nf, 1)

    def chi2_at(s: float) -> tuple[float, np.ndarray, np.ndarray]:
        """r̃ᵀ C(s)⁻¹ r̃ with C(s) = s C_m + C_b, C(s)⁻¹ r̃, and the Cholesky factor."""
        ch = np.linalg.cholesky(s * c_m + c_b)
        v = cholesky_solve(ch, rt)
        return float(rt @ v), v, ch

    chi2, v, chol = chi2_at(1.0)
    chi2_1 = chi2
    s2 = 1.0
    # χ²(s) is convex and decreasing: Newton from s = 1 climbs to the root monotonically
    for _ in range(30 if chi2 > dof else 0):
        s_new = s2 + (chi2 - dof) / max(float(v @ (c_m @ v)), 1e-300)
        done = abs(s_new - s2) <= 1e-6 * s2
        s2 = s_new
        chi2, v, chol = chi2_at(s2)
        if done or chi2 <= dof:
            break
    wh = inverse_lower(chol)
    wj = wh @ (jt @ pi.jac[:, :, :9])[keep].reshape(2 * nk, 9)
    jacobian = np.concatenate([wj, wh @ (js + jd)[keep].reshape(2 * nk, 3)], axis=1)
    cov = np.zeros((12, 12))
    cov_f = np.zeros((nf, nf))
    wjf = wj[:, free]
    if nf:
        hh = np.vstack([wjf, prior_rows])
        norm = np.linalg.norm(hh, axis=0)
        norm = np.where(norm > 0, norm, 1.0)
        hs = hh / norm
        cov_f = np.linalg.inv(hs.T @ hs + 1e-12 * np.eye(nf)) / np.outer(norm, norm)
    var_b = meas.std.ravel() ** 2
    cov_b0 = np.diag(meas.std[0] ** 2)
    cross = np.zeros((nf, 3 * nb))
    if bias_free:
        # S = J_b Σ_b (2k, 3U), columns (interval, axis)
        sj = np.einsum("kia,akj->kija", js[idx], sig_b[:, idx, :])
        sj += np.einsum("kia,akj->kija", jd[idx], sig_b[:, idx + 1, :])
        ws = wh @ sj.reshape(2 * nk, 3 * nb)
        vv = wjf.T @ ws  # (nf, 3U): Jᵀ C⁻¹ J_b Σ_b
        var_b = np.einsum("aii->ia", sig_b).ravel() - np.sum(ws * ws, axis=0)
        var_b += np.einsum("pi,pq,qi->i", vv, cov_f, vv)
        cov_b0 = np.diag(sig_b[:, 0, 0]) - ws[:, :3].T @ ws[:, :3] + vv[:, :3].T @ cov_f @ vv[:, :3]
        cross = -cov_f @ vv
    if du_dtheta_a is not None and accel_cov is not None:
        # the measured directions come from the accel fit: propagate its covariance
        rot_k = pi.rot[keep]
        ha = np.einsum("kji,kjp->kip", rot_k, du_dtheta_a[mo.src[keep]]) - du_dtheta_a[mo.dst[keep]]
        ha = wh @ np.einsum("kia,kin->kan", b_dst[keep], ha).reshape(-1, du_dtheta_a.shape[2])
        gain = -cov_f @ (wjf.T @ ha) if nf else np.zeros((0, ha.shape[1]))
        if nf:
            cov_f = cov_f + gain @ accel_cov @ gain.T
        if bias_free:
            gain_b = -ws.T @ (ha + wjf @ gain)  # b = m_b − Σ_b J_bᵀ C⁻¹ r̃
            var_b = var_b + np.einsum("ip,pq,iq->i", gain_b, accel_cov, gain_b)
            cov_b0 = cov_b0 + gain_b[:3] @ accel_cov @ gain_b[:3].T
            cross = cross + gain @ accel_cov @ gain_b.T
    cov[np.ix_(free, free)] = cov_f
    cov[np.ix_(free, np.arange(9, 12))] = cross[:, :3]
    cov[np.ix_(np.arange(9, 12), free)] = cross[:, :3].T
    cov[9:12, 9:12] = cov_b0
    series = {
        "t": mo.static_t.copy(),
        "bias": b_cur.copy(),
        "std": np.sqrt(np.maximum(var_b, 0.0)).reshape(nb, 3),
        "measured": meas.measured,
        "measured_std": meas.std,
        "used": meas.keep,
        "walk": meas.walk,
    }
    theta = th.copy()
    theta[9:12] = b_cur[0]
    return GyroFit(
        theta=theta,
        cov=cov,
        std=np.sqrt(np.maximum(np.diag(cov), 0.0)),
        angle=ang,
        outlier=~keep,
        chi2_red=chi2_1 / dof,
        sigma_rate=sr,
        jacobian=jacobian,
        free=free12,
        motions=mo,
        nfev=n_int,
        info={
            "dof": dof,
            "sigma_k": sig,
            "integrations": n_int,
            "bias_model": "interpolated",
            "bias_prior": "each static interval",
            "bias_intervals": int(meas.keep.sum()),
            "bias_walk": meas.walk.tolist(),
            "motion_variance_factor": s2,
        },
        bias_model="interpolated",
        biases=series,
    )


#: gyro bias models: one bias for the whole session, or linear in time between
#: the biases at the still poses before and after each motion
BIAS_MODELS = ("pooled", "interpolated")


def fit_gyro(
    mo: Motions,
    u: np.ndarray,
    sigma_u: np.ndarray,
    theta0: np.ndarray,
    bias_std: np.ndarray,
    rate_std_raw: np.ndarray,
    model: str = "full",
    refine_bias: bool = True,
    robust: bool = True,
    outlier_sigma: float = 5.0,
    max_outlier_fraction: float = 0.2,
    du_dtheta_a: np.ndarray | None = None,
    accel_cov: np.ndarray | None = None,
    max_outer: int = 8,
    bias_model: str = "pooled",
    exclude: np.ndarray | None = None,
    held: np.ndarray | None = None,
) -> GyroFit:
    """Fit the gyroscope intrinsics.

    mo: the motions; u: (K, 3) measured gravity direction per static interval
    (body frame, unit); sigma_u: (K,) rad 1-sigma of each; theta0: (12,)
    starting point whose bias is the still-period estimate b₀; bias_std: (3,)
    raw 1-sigma of b₀; rate_std_raw: (3,) per-sample gyro noise in raw units
    (still period); model: ``full`` | ``scale_bias`` | ``bias`` (nothing
    fitted: the matrix of theta0 kept). du_dtheta_a (K, 3, 9) and accel_cov
    (9, 9), when given, carry the accelerometer's uncertainty (through the
    measured directions) into the gyro covariance.

    bias_model: ``pooled`` — one bias for the whole session, with the pooled
    still intervals as its prior (module docstring); ``interpolated`` — the bias
    may drift (module docstring, "Interpolated bias"; :func:`_fit_gyro_interpolated`).
    exclude: (M,) bool, motions left out from the start (e.g. the gyro saturated
    during them); they are reported as outliers. held: indices (< 9) of
    misalignment/scale parameters kept at theta0's value besides the model's
    (the observability policy holds only what the motions cannot determine).
    """
    if bias_model not in BIAS_MODELS:
        raise ValueError(f"unknown gyro bias model {bias_model!r}")
    if bias_model == "interpolated":
        return _fit_gyro_interpolated(
            mo, u, sigma_u, theta0, rate_std_raw, model, refine_bias, robust, outlier_sigma,
            max_outlier_fraction, du_dtheta_a, accel_cov, max_outer, exclude, held,
        )  # fmt: skip
    free = _free_params(model, refine_bias, held)
    b0 = theta0[9:12].copy()
    nm = len(mo.lengths)
    prior_w = 1.0 / np.maximum(bias_std, 1e-300)
    bias_info: dict = {"bias_prior": "initial still period", "bias_model": "pooled"}
    if np.any(free >= 9) and mo.static_sum is not None and len(mo.static_n):
        # every still pose measures −bias, not only the initial period: pooling them
        # all (~5× the samples on the sessions) sharpens the bias and, through
        # its correlation with the motions, the scales and misalignments
        b0, b0_std, n_used = static_bias(mo, rate_std_raw, outlier_sigma if robust else np.inf)
        prior_w = 1.0 / np.maximum(b0_std, 1e-300)
        bias_info = {
            "bias_prior": "static intervals",
            "bias_intervals": n_used,
            "bias_model": "pooled",
        }
    if 2 * nm + (3 if np.any(free >= 9) else 0) < len(free):
        raise NoMotionError(
            f"{nm} motions cannot determine {len(free)} gyroscope parameters",
            hint="record more poses with rotations between them",
        )
    sum_dt2 = np.add.reduceat(mo.dt**2, mo.offsets)
    u_src, u_dst = u[mo.src], u[mo.dst]
    basis = tangent_basis(u)  # (K, 3, 2)
    b_dst = basis[mo.dst]
    # A_k = B_dstᵀ R_kᵀ B_src: how the direction noise of the start pose reaches residual k
    a_src = np.zeros((nm, 2, 2))

    def whitener(sr: float, kp: np.ndarray) -> np.ndarray:
        """(2k, 2k) inverse Cholesky factor of the covariance of the kept motions'
        tangent residuals: the gyro noise integrated over each motion (its variance
        grows with the motion's duration) plus the noise of the measured directions,
        which consecutive motions share (pose k+1 ends motion k and starts k+1)."""
        cov_r = _motion_noise_cov(mo, sigma_u, a_src, kp, len(u), sr**2 * sum_dt2)
        chol = np.linalg.cholesky(cov_r)
        return inverse_lower(chol)

    def weights(th: np.ndarray) -> tuple[np.ndarray, float]:
        sr = float(np.sqrt(np.mean((rate_std_raw * th[6:9]) ** 2)))
        return np.sqrt(sr**2 * sum_dt2 + sigma_u[mo.src] ** 2 + sigma_u[mo.dst] ** 2), sr

    # prior rows on the free parameters: the still-period bias (a real measurement)
    # and weak ones (0.1 rad of misalignment, 20 % of scale) that only pin what the
    # motions cannot observe (e.g. all rotations about one axis)
    th_prior = theta0.copy()
    th_prior[9:12] = b0
    pw_all = np.concatenate([np.full(6, 10.0), 5.0 / np.abs(theta0[6:9]), prior_w])
    pw = pw_all[free]
    prior_rows = np.diag(pw)
    use_prior = len(free) > 0

    def linearise(th: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """x (M, 3) predicted directions Rᵀ u_src and J (M, 3, 12) of the rotation vector."""
        pi = preintegrate(th, mo, True)
        last_rot[0] = pi.rot
        a_src[:] = np.einsum("kia,kji,kjb->kab", b_dst, pi.rot, basis[mo.src])
        return np.einsum("kji,kj->ki", pi.rot, u_src), pi.jac

    last_rot: list[np.ndarray] = [np.empty(0)]

    def solve_surrogate(
        th: np.ndarray, x: np.ndarray, jr: np.ndarray, sr: float
    ) -> tuple[np.ndarray, int]:
        """δ minimising the surrogate cost x(δ) = Exp(−J δ) x over the kept motions."""
        xk, jk, tk, bk = x[keep], jr[keep][:, :, free], u_dst[keep], b_dst[keep]
        wh = whitener(sr, keep)

        def fun(d: np.ndarray) -> np.ndarray:
            xd = np.einsum("kij,kj->ki", so3_exp(-(jk @ d)), xk)
            res = wh @ np.einsum("kia,ki->ka", bk, xd - tk).ravel()
            if use_prior:
                res = np.concatenate([res, pw * (th[free] + d - th_prior[free])])
            return res

        def jac(d: np.ndarray) -> np.ndarray:
            xd = np.einsum("kij,kj->ki", so3_exp(-(jk @ d)), xk)
            jj = wh @ np.einsum("kia,kin->kan", bk, skew(xd) @ jk).reshape(-1, len(free))
            return np.vstack([jj, prior_rows]) if use_prior else jj

        sol = levenberg_marquardt(fun, np.zeros(len(free)), jac, xtol=1e-12, ftol=1e-14)
        return sol.x, int(sol.nfev)

    t_motion = float(median(mo.durations()))
    natural = np.concatenate(
        [np.ones(6), 1.0 / np.abs(theta0[6:9]), np.abs(theta0[6:9]) * t_motion]
    )
    th = theta0.copy()
    keep = np.ones(nm, dtype=bool) if exclude is None else ~np.asarray(exclude, bool)
    max_out = int(max_outlier_fraction * nm) + int(nm - keep.sum())
    n_int = 0
    sig, sr = weights(th)
    x, jr = linearise(th)
    n_int += 1
    while True:
        for _ in range(max_outer if len(free) else 0):
            d, _ = solve_surrogate(th, x, jr, sr)
            th = th.copy()
            th[free] += d
            # the surrogate is exact to second order in the step: once the step is below
            # 1e-3 in natural units (rad of misalignment, relative scale, rad of bias
            # over a typical motion) its error (~step² ≈ 1e-6 rad) is far below the
            # noise, and a new integration would change nothing
            nat = np.abs(d) * natural[free]
            if np.all(nat < 1e-3):
                x = np.einsum("kij,kj->ki", so3_exp(-(jr[:, :, free] @ d)), x)
                sig, sr = weights(th)
                break
            sig, sr = weights(th)
            x, jr = linearise(th)
            n_int += 1
        ang = _angle(x, u_dst)
        z = np.linalg.norm((x - u_dst) / sig[:, None], axis=1)  # ~ chi with 2 dof per motion
        worst = _worst_motion(z, keep, outlier_sigma) if robust else None
        if worst is None or (~keep).sum() >= max_out:
            break
        keep[worst] = False
    if not np.all(np.isfinite(th)) or np.any(th[6:9] <= 0):
        raise FitFailedError(
            "the gyroscope fit did not converge to a physical solution",
            hint="check the gyro units and that the motions between poses are recorded in full",
        )
    ang = _angle(x, u_dst)
    wh = whitener(sr, keep)
    bk = b_dst[keep]
    rk = wh @ np.einsum("kia,ki->ka", bk, (x - u_dst)[keep]).ravel()
    jj = wh @ np.einsum("kia,kin->kan", bk, skew(x[keep]) @ jr[keep]).reshape(-1, 12)
    bias_prior = bool(np.any(free >= 9))
    dof = max(2 * int(keep.sum()) - len(free) + (3 if bias_prior else 0), 1)
    prior_res = (th[9:12] - b0) * prior_w
    chi2 = float(np.sum(rk * rk) + (prior_res @ prior_res if bias_prior else 0.0))
    chi2_red = chi2 / dof
    s2 = max(1.0, chi2_red)
    cov = np.zeros((12, 12))
    if len(free):
        hh = np.vstack([jj[:, free], prior_rows]) if use_prior else jj[:, free]
        norm = np.linalg.norm(hh, axis=0)
        norm = np.where(norm > 0, norm, 1.0)
        hs = hh / norm
        inv = np.linalg.inv(hs.T @ hs + 1e-12 * np.eye(len(free))) / np.outer(norm, norm)
        cov_f = s2 * inv
        if du_dtheta_a is not None and accel_cov is not None:
            # the measured directions come from the accel fit: propagate its covariance
            rot_k = last_rot[0][keep]  # the rotations at theta, from the last integration
            ha = (
                np.einsum("kji,kjp->kip", rot_k, du_dtheta_a[mo.src[keep]])
                - du_dtheta_a[mo.dst[keep]]
            )
            ha = wh @ np.einsum("kia,kin->kan", bk, ha).reshape(-1, du_dtheta_a.shape[2])
            if use_prior:
                ha = np.vstack([ha, np.zeros((len(free), ha.shape[1]))])
            gain = -inv @ (hh.T @ ha)
            cov_f = cov_f + gain @ accel_cov @ gain.T
        cov[np.ix_(free, free)] = cov_f
    if not bias_prior:
        cov[9:12, 9:12] = np.diag(bias_std**2)
    return GyroFit(
        theta=th,
        cov=cov,
        std=np.sqrt(np.diag(cov)),
        angle=ang,
        outlier=~keep,
        chi2_red=chi2_red,
        sigma_rate=sr,
        jacobian=jj,
        free=free,
        motions=mo,
        nfev=n_int,
        info={"dof": dof, "sigma_k": sig, "integrations": n_int, **bias_info},
    )


def _worst_motion(z: np.ndarray, keep: np.ndarray, outlier_sigma: float) -> int | None:
    """The kept motion to drop next, or None when none stands out.

    ``z`` (n,) are the motions' normalised residual norms (~ chi with 2 dof);
    they are rescaled by their median so a globally optimistic noise model
    does not make every motion an outlier.
    """
    if keep.sum() <= 3:
        return None
    scale = max(1.0, float(median(z[keep])) / 1.1774)  # median of a 2-dof chi is 1.1774
    zz = np.where(keep, z / scale, 0.0)
    worst = int(np.argmax(zz))
    return worst if zz[worst] > outlier_sigma else None
