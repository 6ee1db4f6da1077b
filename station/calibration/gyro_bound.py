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
accelerometer is declared known, its 9 intrinsics.

A drifting bias (``bias_walk`` q > 0, rad/s/√s, a random walk of the rate):
the bias is then a random process, not one number, and the bound is the one
of the parameters with that process marginalised (its covariance is known, the
model is linear in it). θ_g's bias is the mean bias over the first static
interval (what the engine reports with the interpolated bias model); the rate
error δω(t) = b(t) − that mean enters each still interval's mean gyro (each is
then its own observation, not pooled) and each motion's rotation, so those
observations get a common covariance ``q² dt Σ_u G_u G_uᵀ`` besides their white
noise, G_u the sensitivity of the observations to the walk's step at sample u
(the sum of their sensitivities to the rate at samples ≥ u). The Jacobian of the
whitened residuals is taken by central differences on the noiseless
recording; the bound is the gyro block of the inverse Fisher information
(the Schur complement of the nuisances).
"""

from __future__ import annotations

import numpy as np

from station.calibration.gyro_fit import Motions, build_motions, preintegrate, tangent_basis
from station.calibration.model import accel_matrix, gyro_matrix
from station.calibration.rotations import qexp_t, qmatrix_t, segment_prefix, skew
from station.numeric import median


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
    bias_walk: float = 0.0,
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
    drift = bias_walk > 0
    keep_m = np.isfinite(sig_m)
    g_means = (gsum[ends] - gsum[starts]) / n_k[:, None]

    def residuals(p: np.ndarray) -> np.ndarray:
        th_g, th_a, u = unpack(p)
        key = th_g.tobytes()
        if key not in rot_cache:
            rot_cache[key] = preintegrate(th_g, mo, with_jacobian=False).rot
        rot = rot_cache[key]
        ra = ((a_mean + th_a[6:9]) @ accel_matrix(th_a).T - gravity * u) * (
            np.sqrt(n_k)[:, None] / acc_noise
        )
        x = np.einsum("kji,kj->ki", rot, u[mo.src])
        rm = np.einsum("kij,ki->kj", basis[mo.dst], x - u[mo.dst])
        if drift:  # unwhitened: whitened below with the walk's covariance
            rg = (g_means + th_g[9:12]) @ gyro_matrix(th_g).T
            return np.concatenate([ra.ravel(), rg.ravel(), rm[keep_m].ravel()])
        rg = gyro_matrix(th_g) @ (g_mean + th_g[9:12]) * (np.sqrt(n_s) / gyro_noise)
        return np.concatenate([ra.ravel(), rg, (rm / sig_m[:, None]).ravel()])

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
    if drift:
        na_rows = 3 * k
        cov = _drift_covariance(t, gyro, starts, ends, theta_g, mo, u0, basis, keep_m, bias_walk)
        white = np.concatenate([np.repeat(gyro_noise**2 / n_k, 3), sig_m[keep_m].repeat(2) ** 2])
        chol = np.linalg.cholesky(cov + np.diag(white))
        jac[na_rows:] = np.linalg.solve(chol, jac[na_rows:])
    return jac.T @ jac


def _drift_covariance(
    t: np.ndarray,
    gyro: np.ndarray,
    starts: np.ndarray,
    ends: np.ndarray,
    theta_g: np.ndarray,
    mo: Motions,
    u0: np.ndarray,
    basis: np.ndarray,
    keep_m: np.ndarray,
    bias_walk: float,
) -> np.ndarray:
    """Covariance (3K + 2M', 3K + 2M') the random-walk bias gives the still
    intervals' calibrated mean rates and the kept motions' tangent residuals
    (module docstring), the walk taken relative to its mean over the first interval."""
    n = gyro.shape[0]
    k = len(starts)
    # sensitivity of each observation to the (calibrated) rate at each sample
    rows = 3 * k + 2 * int(keep_m.sum())
    h = np.zeros((rows, n, 3))
    for j in range(k):  # intervals, not samples
        h[3 * j : 3 * j + 3, starts[j] : ends[j], :] = np.eye(3)[:, None, :] / (ends[j] - starts[j])
    pi = preintegrate(theta_g, mo, with_jacobian=False)
    m = gyro_matrix(theta_g)
    b = theta_g[9:12, None]
    om0, om1 = m @ (mo.w0 + b), m @ (mo.w1 + b)
    phi = 0.5 * (om0 + om1) * mo.dt + np.cross(om0, om1, axis=0) * (mo.dt**2 / 12.0)
    p = qmatrix_t(segment_prefix(qexp_t(phi), mo.lengths))  # (9, N) prefix rotations
    offs = mo.offsets
    w = p.copy()
    w[:, 1:] += p[:, :-1]
    w[:, offs] = p[:, offs] + np.eye(3).reshape(9, 1)
    w = (w * (0.5 * mo.dt)).T.reshape(-1, 3, 3)  # (N, 3, 3): ∂ rotation vector / ∂ω at the step
    seg = np.repeat(np.arange(len(mo.lengths)), mo.lengths)
    rt = np.transpose(pi.rot, (0, 2, 1))[seg]
    x = np.einsum("kji,kj->ki", pi.rot, u0[mo.src])
    jt = np.einsum("kia,kij->kaj", basis[mo.dst], skew(x))[seg]  # (N, 2, 3)
    step = jt @ rt @ w  # (N, 2, 3): ∂ residual / ∂ω over the step
    first = ends[mo.src] - 1
    sample = np.arange(len(seg)) - np.repeat(offs, mo.lengths) + np.repeat(first, mo.lengths)
    row = 3 * k + 2 * (np.cumsum(keep_m) - 1)[seg]
    ok = keep_m[seg]
    for c in range(2):  # the step's rate is the mean of its two samples
        # within one pass every (row, sample) is distinct: plain fancy-index adds
        h[row[ok] + c, sample[ok]] += 0.5 * step[ok, c]
        h[row[ok] + c, sample[ok] + 1] += 0.5 * step[ok, c]
    # relative to the first interval's mean bias: subtract each row's total there
    tot = h.sum(axis=1)  # (rows, 3)
    h[:, starts[0] : ends[0], :] -= tot[:, None, :] / (ends[0] - starts[0])
    g = np.cumsum(h[:, ::-1, :], axis=1)[:, ::-1, :].reshape(rows, -1)
    dt = float(median(np.diff(t)))
    return bias_walk**2 * dt * (g @ g.T)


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
