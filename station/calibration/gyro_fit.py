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

import numpy as np

from station.calibration.errors import FitFailedError, NoMotionError
from station.calibration.gyro_bias import IntervalBiases, interval_biases, static_bias
from station.calibration.gyro_common import (
    FULL,
    FULL_FIXED_BIAS,
    SCALE_BIAS,
    SCALE_FIXED_BIAS,
    GyroFit,
    _angle,
    _free_params,
    _motion_noise_cov,
    _worst_motion,
    tangent_basis,
)
from station.calibration.gyro_interpolated import _fit_gyro_interpolated
from station.calibration.gyro_motions import Motions, Preintegration, build_motions, preintegrate
from station.calibration.lsq import inverse_lower, levenberg_marquardt
from station.calibration.rotations import skew, so3_exp
from station.numeric import median, quantile

#: the module's public names (the fit is split by job over gyro_motions, gyro_common,
#: gyro_bias and gyro_interpolated; they are re-exported here, as before the split)
__all__ = [
    "BIAS_MODELS",
    "FULL",
    "FULL_FIXED_BIAS",
    "SCALE_BIAS",
    "SCALE_FIXED_BIAS",
    "GyroFit",
    "IntervalBiases",
    "Motions",
    "Preintegration",
    "build_motions",
    "fit_gyro",
    "initial_scale",
    "interval_biases",
    "preintegrate",
    "static_bias",
    "tangent_basis",
]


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
