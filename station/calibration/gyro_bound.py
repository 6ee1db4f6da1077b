"""Cramér–Rao bound of the 12 gyroscope parameters of a multi-position session.

The exact per-sample model, linearised at the truth:

* accelerometer samples of static interval k: ``Ta Ka (a_i + ba) = g u_k + n_i``
  (n_i white, σ_a per axis, m/s²). Their mean is sufficient for ``u_k``.
* gyro samples of every static interval: ``Tg Kg (w_i + bg) = n_i`` (the device
  is still); their mean is sufficient and informs the bias only.
* gyro samples of a motion: the true rate along the motion is unknown (a free
  nuisance per sample), so the samples inform the parameters only through the
  integrated rotation ``R_k`` (end body frame → start body frame), with the
  white noise integrated over the motion: ``Cov(Log R_k) = σ_ω² Σ_j c_j² I``
  (c_j the trapezoid weight of sample j, s). Each pose's yaw is a nuisance the
  accelerometer cannot see, which leaves, per motion, the 2-dof comparison of
  gravity directions ``R_kᵀ u_k − u_{k+1}`` (tangent plane of u_{k+1}).

Nuisances: each pose's gravity direction u_k (2 dof) and, unless the
accelerometer is declared known, its 9 intrinsics. The Jacobian of the
whitened residuals is taken by central differences on the noiseless
recording; the bound is the gyro block of the inverse Fisher information
(the Schur complement of the nuisances).
"""

from __future__ import annotations

import numpy as np

from station.calibration.gyro_fit import build_motions, preintegrate, tangent_basis
from station.calibration.model import accel_matrix, gyro_matrix


def gyro_fisher(
    t: np.ndarray,
    accel: np.ndarray,
    gyro: np.ndarray,
    starts: np.ndarray,
    ends: np.ndarray,
    theta_a: np.ndarray,
    theta_g: np.ndarray,
    acc_noise: float,
    gyro_noise: float,
    gravity: float,
    accel_known: bool = False,
    exclude_motions: np.ndarray | None = None,
) -> np.ndarray:
    """Fisher information of (θ_g (12), [θ_a (9)], u_k (2 each)) for one session.

    t: (n,) s; accel, gyro: (n, 3) raw *noiseless* readings (the truth the bound
    is linearised at); starts, ends: (K,) sample ranges [start, end) of the
    static intervals (truly still); theta_a (9,), theta_g (12,): true
    intrinsics; acc_noise (m/s²), gyro_noise (rad/s): per-sample white noise
    std before the error model. exclude_motions: (K − 1,) bool, motions that bring
    no information (e.g. the gyro saturated during them: a fit must leave them
    out). Returns (P, P), P = 12 [+ 9] + 2K, in that order.
    """
    k = len(starts)
    n_k = (ends - starts).astype(float)
    csum = np.vstack([np.zeros((1, 3)), np.cumsum(accel, axis=0)])
    a_mean = (csum[ends] - csum[starts]) / n_k[:, None]
    gsum = np.vstack([np.zeros((1, 3)), np.cumsum(gyro, axis=0)])
    n_s = float(n_k.sum())
    g_mean = (gsum[ends] - gsum[starts]).sum(axis=0) / n_s
    mo = build_motions(t, gyro, starts, ends, np.ones(k, dtype=bool))
    # trapezoid weights: each sample carries dt/2 of the steps on either side
    c = np.zeros(int(mo.lengths.sum()) + len(mo.lengths))
    step_sample = np.arange(len(mo.dt)) + np.repeat(np.arange(len(mo.lengths)), mo.lengths)
    np.add.at(c, step_sample, 0.5 * mo.dt)
    np.add.at(c, step_sample + 1, 0.5 * mo.dt)
    seg = np.repeat(np.arange(len(mo.lengths)), mo.lengths + 1)
    sig_m = gyro_noise * np.sqrt(np.bincount(seg, c * c))  # (M,) rad
    if exclude_motions is not None:
        sig_m = np.where(np.asarray(exclude_motions, bool), np.inf, sig_m)
    r0 = (a_mean + theta_a[6:9]) @ accel_matrix(theta_a).T
    u0 = r0 / np.linalg.norm(r0, axis=1, keepdims=True)
    basis = tangent_basis(u0)
    na = 0 if accel_known else 9
    p_len = 12 + na + 2 * k

    def unpack(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        th_g = theta_g + p[:12]
        th_a = theta_a + (p[12 : 12 + na] if na else 0.0)
        u = u0 + np.einsum("kij,kj->ki", basis, p[12 + na :].reshape(k, 2))
        return th_g, th_a, u / np.linalg.norm(u, axis=1, keepdims=True)

    rot_cache: dict[bytes, np.ndarray] = {}

    def residuals(p: np.ndarray) -> np.ndarray:
        th_g, th_a, u = unpack(p)
        key = th_g.tobytes()
        if key not in rot_cache:
            rot_cache[key] = preintegrate(th_g, mo, with_jacobian=False).rot
        rot = rot_cache[key]
        ra = ((a_mean + th_a[6:9]) @ accel_matrix(th_a).T - gravity * u) * (
            np.sqrt(n_k)[:, None] / acc_noise
        )
        rg = gyro_matrix(th_g) @ (g_mean + th_g[9:12]) * (np.sqrt(n_s) / gyro_noise)
        x = np.einsum("kji,kj->ki", rot, u[mo.src])
        rm = np.einsum("kij,ki->kj", basis[mo.dst], x - u[mo.dst]) / sig_m[:, None]
        return np.concatenate([ra.ravel(), rg, rm.ravel()])

    # central differences, steps of ~1e-6 in natural units (relative for scales/biases)
    h = np.full(p_len, 1e-6)
    h[6:9] = 1e-6 * np.abs(theta_g[6:9])
    h[9:12] = 1e-6 * np.maximum(np.abs(theta_g[9:12]), np.abs(theta_g[6:9]) ** -1 * 1e-3)
    if na:
        h[15:18] = 1e-6 * np.abs(theta_a[3:6])
        h[18:21] = 1e-6 * np.maximum(np.abs(theta_a[6:9]), np.abs(theta_a[3:6]) ** -1)
    jac = np.empty((len(residuals(np.zeros(p_len))), p_len))
    for j in range(p_len):  # parameters, not samples
        e = np.zeros(p_len)
        e[j] = h[j]
        jac[:, j] = (residuals(e) - residuals(-e)) / (2 * h[j])
    return jac.T @ jac


def gyro_cramer_rao_cov(*args, **kwargs) -> np.ndarray:
    """Cramér–Rao covariance (12, 12) of θ_g; arguments as :func:`gyro_fisher`."""
    info = gyro_fisher(*args, **kwargs)
    norm = np.sqrt(np.diag(info))
    inv = np.linalg.inv(info / np.outer(norm, norm)) / np.outer(norm, norm)
    return inv[:12, :12]


def true_static_ranges(holds_s: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Sample ranges [start, end) (K,) of the holds (K, 2) s of a recording sampled at k/rate_hz."""
    starts = np.ceil(holds_s[:, 0] * rate_hz - 1e-9).astype(int)
    ends = np.floor(holds_s[:, 1] * rate_hz + 1e-9).astype(int) + 1
    return starts, ends
