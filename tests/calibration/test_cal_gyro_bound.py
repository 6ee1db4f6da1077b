"""The gyroscope Cramér–Rao bound and the fit's efficiency against it.

Monte Carlo on one fixed simulated trajectory: fresh white noise on its
noiseless readings, the whole engine run on each realisation, errors
normalised by the bound of station/calibration/gyro_bound.py.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from drivers.simulated.physics import RecordingConfig, simulate_recording
from station.calibration import calibrate, gyro_fit
from station.calibration.gyro_bound import gyro_cramer_rao_cov, true_static_ranges

ACC_NOISE, GYRO_NOISE = 0.01, 0.002


@functools.lru_cache(maxsize=2)
def _clean(seed: int):
    rec = simulate_recording(RecordingConfig(seed=seed, acc_noise=0.0, gyro_noise=0.0))
    i = rec.intrinsics
    ta = np.concatenate([i.acc_misalignment, i.acc_scale, i.acc_bias])
    tg = np.concatenate([i.gyro_misalignment, i.gyro_scale, i.gyro_bias])
    s, e = true_static_ranges(rec.holds, rec.rate_hz)
    return rec, ta, tg, s, e


def _crb(seed: int, accel_known: bool = False) -> np.ndarray:
    rec, ta, tg, s, e = _clean(seed)
    cov = gyro_cramer_rao_cov(
        rec.t, rec.accel, rec.gyro, s, e, ta, tg, ACC_NOISE, GYRO_NOISE, rec.gravity,
        accel_known=accel_known,
    )  # fmt: skip
    return np.sqrt(np.diag(cov))


@functools.lru_cache(maxsize=1)
def _monte_carlo(seed: int = 3, runs: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """Normalised errors (runs, 12) and fit std / bound (runs, 12)."""
    rec, _, tg, _, _ = _clean(seed)
    crb = _crb(seed)
    rng = np.random.default_rng(12345)
    a_inv = np.linalg.inv(rec.intrinsics.acc_matrix)
    g_inv = np.linalg.inv(rec.intrinsics.gyro_matrix)
    z, ratio = [], []
    for _ in range(runs):
        # the noise is white in SI before the error model, as in the simulator
        acc = rec.accel + rng.normal(0.0, ACC_NOISE, rec.accel.shape) @ a_inv.T
        gyr = rec.gyro + rng.normal(0.0, GYRO_NOISE, rec.gyro.shape) @ g_inv.T
        res = calibrate(rec.t, acc, gyr, gravity=rec.gravity)
        z.append((res.gyro_theta - tg) / crb)
        ratio.append(res.gyro_std / crb)
    return np.array(z), np.array(ratio)


def test_bias_bound_between_static_only_and_lower():
    """The still samples alone give σ/√n for the bias; the motions can only add information."""
    _, _, tg, s, e = _clean(0)
    crb = _crb(0)
    static_only = GYRO_NOISE / np.sqrt(float(np.sum(e - s))) / tg[6:9]
    assert np.all(crb[9:12] <= static_only * 1.0001)
    assert np.all(crb[9:12] >= 0.7 * static_only)


def test_unknown_accelerometer_loosens_the_bound():
    joint, known = _crb(0), _crb(0, accel_known=True)
    assert np.all(joint >= known * (1 - 1e-6))
    assert np.all(joint[:9] <= 1.2 * known[:9])  # the accel is well determined: a small effect
    # the order of magnitude the issue quotes (rad, relative scale ~1 in SI)
    assert 3e-5 < np.sqrt(np.mean(joint[:6] ** 2)) < 3e-4


def test_fit_reaches_the_bound_monte_carlo():
    z, ratio = _monte_carlo()
    for sl in (slice(0, 6), slice(6, 9), slice(9, 12)):
        rms = float(np.sqrt(np.mean(z[:, sl] ** 2)))
        # 24 runs: the RMS of 72–144 unit normals lies within ±25 % with wide margin;
        # the fit before the static-bias prior had 1.8 on the bias group
        assert 0.7 < rms < 1.25, (sl, rms)
    # the fit's own 1-sigma is honest and not optimistic against the bound
    assert np.all(np.median(ratio, axis=0) > 0.95)
    assert np.all(np.median(ratio, axis=0) < 1.25)


def _motions_with_statics(sums: np.ndarray, n: np.ndarray) -> gyro_fit.Motions:
    one = np.zeros((3, 1))
    return gyro_fit.Motions(
        one, one, np.ones(1), np.ones(1, dtype=int), np.zeros(1, int), np.ones(1, int),
        static_sum=sums, static_n=n,
    )  # fmt: skip


def test_static_bias_pools_intervals_and_drops_a_turning_one():
    rng = np.random.default_rng(0)
    bias = np.array([0.01, -0.02, 0.005])
    n = np.full(6, 400.0)
    noise = 0.002
    means = -bias + rng.normal(0, noise / np.sqrt(n)[:, None], (6, 3))
    means[4, 2] += 0.01  # a slow turn about the vertical during pose 4: 50 σ off
    mo = _motions_with_statics(means * n[:, None], n)
    b, sd, used = gyro_fit.static_bias(mo, np.full(3, noise), outlier_sigma=5.0)
    assert used == 5
    assert np.allclose(sd, noise / np.sqrt(5 * 400.0))
    assert np.all(np.abs(b - bias) < 5 * sd)
    # without rejection the turn drags the z bias far off
    b_all, _, used_all = gyro_fit.static_bias(mo, np.full(3, noise), outlier_sigma=np.inf)
    assert used_all == 6 and abs(b_all[2] - bias[2]) > 10 * sd[2]


def test_build_motions_static_sums_match_direct_means():
    rec, _, _, s, e = _clean(0)
    use = np.ones(len(s), dtype=bool)
    use[3] = False
    mo = gyro_fit.build_motions(rec.t, rec.gyro, s, e, use)
    idx = np.flatnonzero(use)
    direct = np.array([rec.gyro[a:b].sum(axis=0) for a, b in zip(s[idx], e[idx], strict=True)])
    assert np.allclose(mo.static_sum, direct, rtol=1e-12, atol=1e-9)
    assert np.array_equal(mo.static_n, (e - s)[idx].astype(float))


@pytest.mark.parametrize("robust", [True, False])
def test_fit_uses_all_still_poses_for_the_bias(robust):
    rec, _, tg, s, e = _clean(1)
    rng = np.random.default_rng(7)
    g_inv = np.linalg.inv(rec.intrinsics.gyro_matrix)
    gyr = rec.gyro + rng.normal(0.0, GYRO_NOISE, rec.gyro.shape) @ g_inv.T
    mo = gyro_fit.build_motions(rec.t, gyr, s, e, np.ones(len(s), dtype=bool))
    n0 = int(e[0] - s[0])
    b_init = -gyr[:n0].mean(axis=0)
    std_init = np.full(3, GYRO_NOISE) / np.sqrt(n0)
    th0 = np.concatenate([np.zeros(6), np.ones(3), b_init])
    gf = gyro_fit.fit_gyro(
        mo, rec.poses, np.full(len(s), 5e-5), th0, std_init, np.full(3, GYRO_NOISE), robust=robust
    )
    assert gf.info["bias_prior"] == "static intervals"
    # the bias is known to better than the initial still period alone could give
    assert np.all(gf.std[9:12] < 0.75 * std_init)
    assert np.all(np.abs(gf.theta[9:12] - tg[9:12]) < 5 * gf.std[9:12])
    assert np.all(np.abs(gf.theta[:9] - tg[:9]) < 5 * gf.std[:9])


@functools.lru_cache(maxsize=1)
def _small_clean():
    """A shorter session (12 poses, 10 s still start) for the drift bounds: quick."""
    rec = simulate_recording(
        RecordingConfig(seed=2, poses=12, init_still_s=10.0, acc_noise=0.0, gyro_noise=0.0)
    )
    i = rec.intrinsics
    ta = np.concatenate([i.acc_misalignment, i.acc_scale, i.acc_bias])
    tg = np.concatenate([i.gyro_misalignment, i.gyro_scale, i.gyro_bias])
    s, e = true_static_ranges(rec.holds, rec.rate_hz)
    return rec, ta, tg, s, e


def _small_crb(bias_walk: float) -> np.ndarray:
    rec, ta, tg, s, e = _small_clean()
    cov = gyro_cramer_rao_cov(
        rec.t, rec.accel, rec.gyro, s, e, ta, tg, ACC_NOISE, GYRO_NOISE, rec.gravity,
        bias_walk=bias_walk,
    )  # fmt: skip
    return np.sqrt(np.diag(cov))


def test_drift_bound_is_the_constant_bias_bound_without_drift():
    """A vanishing walk: per-interval still means carry what the pooled mean does."""
    assert np.allclose(_small_crb(1e-10), _small_crb(0.0), rtol=1e-4)


def test_drift_loosens_the_bound_and_the_bias_is_the_first_intervals():
    _, _, tg, s, e = _small_clean()
    still, drift = _small_crb(0.0), _small_crb(1e-4)
    assert np.all(drift >= still * (1 - 1e-6))
    # the walk's size on this session: ~20 % on misalignment and scale (its rate
    # error integrated over each motion is comparable with the white noise's)
    assert np.sqrt(np.mean(drift[:9] ** 2)) > 1.05 * np.sqrt(np.mean(still[:9] ** 2))
    # the bias group is the first interval's mean: its own samples bound it (σ/√n₀),
    # the other poses, whose bias has walked away, help little
    first_only = GYRO_NOISE / np.sqrt(float(e[0] - s[0])) / tg[6:9]
    assert np.all(drift[9:12] <= first_only * 1.0001)
    assert np.all(drift[9:12] > 0.8 * first_only)
    assert np.all(drift[9:12] > 1.5 * still[9:12])
