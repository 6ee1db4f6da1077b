"""Analytic derivatives and the integrator against finite differences / fine references."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from station.calibration import accel_fit, gyro_fit, rotations
from station.calibration.model import accel_matrix, gyro_matrix


def _random_accel_theta(rng: np.random.Generator) -> np.ndarray:
    return np.concatenate(
        [rng.normal(0, 0.02, 3), 1 + rng.normal(0, 0.05, 3), rng.normal(0, 0.3, 3)]
    )


def _stats(rng: np.random.Generator, theta: np.ndarray, k: int = 20) -> accel_fit.IntervalStats:
    dirs = rng.normal(size=(k, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    means = (
        np.linalg.solve(accel_matrix(theta), 9.8 * dirs.T).T
        - theta[6:9]
        + rng.normal(0, 0.05, (k, 3))
    )
    return accel_fit.IntervalStats(
        rng.integers(100, 500, k).astype(float), means, np.zeros((k, 3, 3))
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_accel_jacobian_matches_finite_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    theta = _random_accel_theta(rng)
    st = _stats(rng, theta)
    jac = accel_fit.interval_jacobian(theta, st, 9.8)
    fd = np.empty_like(jac)
    for j in range(9):
        h = 1e-6 * max(1.0, abs(theta[j]))
        tp, tm = theta.copy(), theta.copy()
        tp[j] += h
        tm[j] -= h
        fd[:, j] = (
            accel_fit.interval_residuals(tp, st, 9.8) - accel_fit.interval_residuals(tm, st, 9.8)
        ) / (2 * h)
    np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())


def test_design_a_yz_sign() -> None:
    """DESIGN's corrected entry: for e = g² − |r|², ∂e/∂a_yz = +2 r_x s_y (a_y + b_y)."""
    rng = np.random.default_rng(5)
    theta = _random_accel_theta(rng)
    st = _stats(rng, theta, 5)
    v = st.mean + theta[6:9]
    r = v @ accel_matrix(theta).T
    # our e_k = sqrt(n)(|r| − g), so ∂(g² − |r|²)/∂θ = −2|r| ∂e_k/∂θ / sqrt(n)
    de = (
        -2
        * np.linalg.norm(r, axis=1)
        * accel_fit.interval_jacobian(theta, st, 9.8)[:, 0]
        / np.sqrt(st.n)
    )
    np.testing.assert_allclose(de, 2 * r[:, 0] * theta[4] * v[:, 1], rtol=1e-9)


def _motions(
    rng: np.random.Generator, n_mot: int = 6, rate: float = 100.0
) -> tuple[gyro_fit.Motions, np.ndarray]:
    """Random smooth rate profiles (raw = rad/s before a known gyro error model)."""
    lens = rng.integers(80, 250, n_mot)
    t_all, w_all = [], []
    for m in lens:  # a handful of motions
        tt = np.arange(m + 1) / rate
        freq = rng.uniform(0.3, 1.5, 3)
        amp = rng.uniform(0.5, 2.0, 3)
        w_all.append(amp * np.sin(2 * np.pi * freq * tt[:, None] + rng.uniform(0, 6, 3)))
        t_all.append(tt)
    w0 = np.concatenate([w[:-1] for w in w_all]).T
    w1 = np.concatenate([w[1:] for w in w_all]).T
    dt = np.concatenate([np.diff(t) for t in t_all])
    mo = gyro_fit.Motions(w0, w1, dt, lens, np.arange(n_mot), np.arange(1, n_mot + 1))
    return mo, np.array(w_all, dtype=object)


def test_integrator_matches_fine_reference() -> None:
    """Coning-corrected exponential steps on a linearly interpolated rate agree with a
    100× finer integration of the same interpolated rate to ~1e-7 rad."""
    rng = np.random.default_rng(1)
    mo, _ = _motions(rng)
    theta = np.concatenate([np.zeros(6), np.ones(3), np.zeros(3)])
    rot = gyro_fit.preintegrate(theta, mo, with_jacobian=False).rot
    sub = 50
    tau = (np.arange(sub) + 0.5) / sub
    # each step: product of `sub` midpoint substeps (scipy), vectorised over steps
    steps = Rotation.identity(mo.dt.shape[0])
    for s in range(sub):  # substeps, vectorised over all steps
        rate = mo.w0 + (mo.w1 - mo.w0) * tau[s]
        steps = steps * Rotation.from_rotvec((rate * mo.dt / sub).T)
    offs = mo.offsets
    for k in range(len(mo.lengths)):  # a handful of motions
        r_ref = Rotation.identity()
        for i in range(offs[k], offs[k] + mo.lengths[k]):
            r_ref = r_ref * steps[i]
        err = (Rotation.from_matrix(rot[k]).inv() * r_ref).magnitude()
        assert err < 2e-7


def test_full_and_product_integrations_agree() -> None:
    rng = np.random.default_rng(2)
    mo, _ = _motions(rng)
    theta = np.concatenate(
        [rng.normal(0, 0.01, 6), 1 + rng.normal(0, 0.02, 3), rng.normal(0, 0.01, 3)]
    )
    a = gyro_fit.preintegrate(theta, mo, True).rot
    b = gyro_fit.preintegrate(theta, mo, False).rot
    np.testing.assert_allclose(a, b, atol=1e-12)


def test_gyro_jacobian_matches_finite_differences() -> None:
    """∂(rotation vector)/∂θ: the analytic one (midpoint rotation, no coning term)
    is within 1% of central differences of the exact integration."""
    rng = np.random.default_rng(3)
    mo, _ = _motions(rng)
    theta = np.concatenate(
        [rng.normal(0, 0.01, 6), 1 + rng.normal(0, 0.02, 3), rng.normal(0, 0.01, 3)]
    )
    pi = gyro_fit.preintegrate(theta, mo, True)
    for j in range(12):
        h = 1e-6
        tp, tm = theta.copy(), theta.copy()
        tp[j] += h
        tm[j] -= h
        rp = gyro_fit.preintegrate(tp, mo, False).rot
        rm = gyro_fit.preintegrate(tm, mo, False).rot
        dphi = (Rotation.from_matrix(pi.rot).inv() * Rotation.from_matrix(rp)).as_rotvec() - (
            Rotation.from_matrix(pi.rot).inv() * Rotation.from_matrix(rm)
        ).as_rotvec()
        fd = dphi / (2 * h)
        scale = np.abs(fd).max()
        np.testing.assert_allclose(pi.jac[:, :, j], fd, atol=0.01 * scale)


def test_segment_scans_match_sequential_products() -> None:
    rng = np.random.default_rng(4)
    lens = np.concatenate([[1, 2, 15, 16, 17, 33], rng.integers(1, 200, 20)])
    q = rotations.qexp_t(rng.normal(size=(3, lens.sum())) * 0.2)
    pre = rotations.segment_prefix(q, lens)
    tot = rotations.segment_product(q, lens)
    i = 0
    for k, m in enumerate(lens):  # reference: plain sequential products
        acc = np.array([1.0, 0, 0, 0])
        for _ in range(m):
            acc = rotations.qmul(acc, q[:, i])
            np.testing.assert_allclose(pre[:, i], acc, atol=1e-13)
            i += 1
        np.testing.assert_allclose(tot[:, k], acc, atol=1e-13)


def test_gyro_matrix_convention() -> None:
    """Tg of DESIGN section 2: row x = [1, −g_yz, g_zy], y = [g_xz, 1, −g_zx], z = [−g_xy, g_yx, 1]."""
    mis = np.array([1, 2, 3, 4, 5, 6]) * 1e-3
    m = gyro_matrix(np.concatenate([mis, [2.0, 3.0, 4.0], np.zeros(3)]))
    t = np.array([[1, -1e-3, 2e-3], [3e-3, 1, -4e-3], [-5e-3, 6e-3, 1]])
    np.testing.assert_allclose(m, t * np.array([2.0, 3.0, 4.0]))
