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
``scipy.optimize.least_squares`` (Levenberg–Marquardt) minimises it over δ.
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
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import solve_triangular
from scipy.optimize import least_squares
from scipy.sparse import coo_matrix

from station.calibration.errors import FitFailedError, NoMotionError
from station.calibration.model import gyro_basis, gyro_matrix
from station.calibration.rotations import (
    qexp_t,
    qmatrix_t,
    segment_prefix,
    segment_product,
    skew,
    so3_exp,
)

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
    None when unknown.
    """

    w0: np.ndarray
    w1: np.ndarray
    dt: np.ndarray
    lengths: np.ndarray
    src: np.ndarray
    dst: np.ndarray
    static_sum: np.ndarray | None = None
    static_n: np.ndarray | None = None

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
    return Motions(
        w0=g_t[:, steps],
        w1=g_t[:, steps + 1],
        dt=t[steps + 1] - t[steps],
        lengths=lengths,
        src=src,
        dst=dst,
        static_sum=st_sum,
        static_n=n_st,
    )


@dataclass
class Preintegration:
    """rot: (M, 3, 3) rotation of each motion (end body frame to start body
    frame); jac: (M, 3, 12) ∂(rotation vector of R, right perturbation)/∂θ, or None."""

    rot: np.ndarray
    jac: np.ndarray | None


def preintegrate(theta: np.ndarray, mo: Motions, with_jacobian: bool = True) -> Preintegration:
    """Integrate every motion at gyro parameters theta (12,). See module docstring."""
    m = gyro_matrix(theta)
    b = theta[9:12, None]
    om0 = m @ (mo.w0 + b)  # (3, N) rad/s
    om1 = m @ (mo.w1 + b)
    dt = mo.dt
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
    return Preintegration(rot, jac)


@dataclass
class GyroFit:
    """Result of :func:`fit_gyro`. theta/std (12,) DESIGN order incl. bias; cov (12, 12);
    angle: (M,) rad angle between predicted and measured gravity per motion;
    outlier: (M,) bool; chi2_red: reduced χ² of the residuals; jacobian: weighted
    residual Jacobian (2·kept, 12) at theta (tangent-plane residuals, whitened
    with their full covariance)."""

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
    return float(np.percentile(alpha[ok] / integ[ok], 90))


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


def _free_params(model: str, refine_bias: bool) -> np.ndarray:
    if model == "full":
        return FULL if refine_bias else FULL_FIXED_BIAS
    if model == "scale_bias":
        return SCALE_BIAS if refine_bias else SCALE_FIXED_BIAS
    if model == "bias":
        return np.empty(0, dtype=int)
    raise ValueError(f"unknown gyro model {model!r}")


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
    """
    free = _free_params(model, refine_bias)
    b0 = theta0[9:12].copy()
    nm = len(mo.lengths)
    prior_w = 1.0 / np.maximum(bias_std, 1e-300)
    bias_info: dict = {"bias_prior": "initial still period"}
    if np.any(free >= 9) and mo.static_sum is not None and len(mo.static_n):
        # every still pose measures −bias, not only the initial period: pooling them
        # all (~5× the samples on the sessions) sharpens the bias and, through
        # its correlation with the motions, the scales and misalignments
        b0, b0_std, n_used = static_bias(mo, rate_std_raw, outlier_sigma if robust else np.inf)
        prior_w = 1.0 / np.maximum(b0_std, 1e-300)
        bias_info = {"bias_prior": "static intervals", "bias_intervals": n_used}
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
        gg = coo_matrix((vals, ij), shape=(2 * nk, 2 * len(u))).tocsr()
        gyro_var = np.maximum(sr**2 * sum_dt2[idx], 1e-24)  # floor: noiseless input stays finite
        cov_r = (gg @ gg.T).toarray() + np.diag(np.repeat(gyro_var, 2))
        chol = np.linalg.cholesky(cov_r)
        return solve_triangular(chol, np.eye(2 * nk), lower=True)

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

        sol = least_squares(fun, np.zeros(len(free)), jac=jac, method="lm", xtol=1e-12, ftol=1e-14)
        return sol.x, int(sol.nfev)

    t_motion = float(np.median(mo.durations()))
    natural = np.concatenate(
        [np.ones(6), 1.0 / np.abs(theta0[6:9]), np.abs(theta0[6:9]) * t_motion]
    )
    th = theta0.copy()
    keep = np.ones(nm, dtype=bool)
    max_out = int(max_outlier_fraction * nm)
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
        if not robust or (~keep).sum() >= max_out or keep.sum() <= 3:
            break
        scale = max(1.0, float(np.median(z[keep])) / 1.1774)  # median of a 2-dof chi is 1.1774
        zz = np.where(keep, z / scale, 0.0)
        worst = int(np.argmax(zz))
        if zz[worst] <= outlier_sigma:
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
