"""The gyroscope fit with a bias interpolated between the still poses
(``fit_gyro(bias_model="interpolated")``; :mod:`station.calibration.gyro_fit`'s
docstring, "Interpolated bias").
"""

from __future__ import annotations

import numpy as np

from station.calibration.errors import FitFailedError, NoMotionError
from station.calibration.gyro_bias import _bias_prior, interval_biases
from station.calibration.gyro_common import (
    GyroFit,
    _angle,
    _free_params,
    _motion_noise_cov,
    _worst_motion,
    tangent_basis,
)
from station.calibration.gyro_motions import Motions, Preintegration, preintegrate
from station.calibration.lsq import cholesky_solve, inverse_lower, levenberg_marquardt
from station.calibration.rotations import skew, so3_exp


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
