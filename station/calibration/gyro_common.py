"""What the pooled and the interpolated gyroscope fits share: the parameter sets,
the result (:class:`GyroFit`), the tangent-plane residual geometry, the
motions' residual covariance and the outlier rule (see
:mod:`station.calibration.gyro_fit`'s docstring).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from station.calibration.gyro_motions import Motions
from station.numeric import median

FULL = np.arange(12)
SCALE_BIAS = np.arange(6, 12)
FULL_FIXED_BIAS = np.arange(9)
SCALE_FIXED_BIAS = np.arange(6, 9)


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
