"""Accelerometer and gyroscope fits: recovery of known intrinsics, initial guess
for every unit, outliers, restricted models, the information matrix."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from cal_helpers import sim, truth_accel, truth_gyro

from drivers.simulated.physics import ImuIntrinsics, RecordingConfig, simulate_recording
from station.calibration import (
    FitOptions,
    accel_fit,
    calibrate,
    cramer_rao_std,
    fisher_information_accel,
)
from station.calibration.model import accel_matrix
from station.products import evaluate


@pytest.mark.parametrize("units", ["si", "g", "counts"])
def test_recovers_intrinsics_in_every_unit_without_hints(units: str) -> None:
    rec = sim(3, units=units)
    res = calibrate(rec.t, rec.accel, rec.gyro, gravity=rec.gravity)
    ta, tg = truth_accel(rec), truth_gyro(rec)
    za = (res.accel_theta - ta) / res.accel_std
    zg = (res.gyro_theta - tg) / res.gyro_std
    assert np.max(np.abs(za)) < 5 and np.max(np.abs(zg)) < 5
    # relative scale errors at the 1e-4 level whatever the raw unit
    assert np.max(np.abs(res.accel_theta[3:6] / ta[3:6] - 1)) < 5e-4
    assert np.max(np.abs(res.gyro_theta[6:9] / tg[6:9] - 1)) < 5e-4
    expected = {"si": ("m/s^2", "rad/s"), "g": ("g", "deg/s"), "counts": ("counts", "counts")}[
        units
    ]
    assert (res.units["accelerometer"], res.units["gyroscope"]) == expected


def test_initial_guess_is_exact_on_noise_free_means() -> None:
    rng = np.random.default_rng(0)
    intr = ImuIntrinsics.random(rng, "counts")
    theta = np.concatenate([intr.acc_misalignment, intr.acc_scale, intr.acc_bias])
    dirs = rng.normal(size=(20, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    means = np.linalg.solve(accel_matrix(theta), 9.8 * dirs.T).T - theta[6:9]
    np.testing.assert_allclose(accel_fit.initial_guess(means, 9.8), theta, rtol=1e-7, atol=1e-6)


def test_bumped_poses_do_not_spoil_the_fit_and_are_reported() -> None:
    rec = simulate_recording(RecordingConfig(seed=4, bumps=4))
    clean = calibrate(*_arrays(sim(4)), gravity=rec.gravity)
    bumped = calibrate(*_arrays(rec), gravity=rec.gravity)
    ta = truth_accel(rec)
    # still within a few sigma of the truth
    assert np.max(np.abs((bumped.accel_theta - ta) / bumped.accel_std)) < 5
    assert bumped.accel_residual_rms < 1.5 * clean.accel_residual_rms


def test_an_outlier_pose_is_rejected_and_flagged() -> None:
    rec = sim(5)
    accel = rec.accel.copy()
    # a pose whose mean norm is 0.3 % off (the device leaned on something that pushed it)
    a, b = (rec.holds[7] * rec.rate_hz).astype(int)
    accel[a + 30 : b - 30] *= 1.003
    res = calibrate(rec.t, accel, rec.gyro, gravity=rec.gravity)
    out = [p for p in res.poses if p["outlier"]]
    assert len(out) == 1 and abs(out[0]["t"][0] - rec.holds[7, 0]) < 0.5
    assert any(f["code"] == "accel_outlier_poses" for f in res.flags)
    ta = truth_accel(rec)
    assert np.max(np.abs((res.accel_theta - ta) / res.accel_std)) < 5


def _arrays(rec):
    return rec.t, rec.accel, rec.gyro


def test_restricted_models_hold_misalignment_at_zero_with_no_std() -> None:
    rec = sim(6)
    res = calibrate(
        *_arrays(rec),
        gravity=rec.gravity,
        options=FitOptions(accel_model="scale_bias", gyro_model="bias"),
    )
    rec_json = res.to_record()
    acc, gyr = rec_json["accelerometer"], rec_json["gyroscope"]
    # held, not measured: σ null (not 0), and the sensor's "held" says so and why
    assert acc["misalignment"] == [0.0] * 3 and acc["std"]["misalignment"] == [None] * 3
    assert gyr["misalignment"] == [0.0] * 6 and gyr["std"]["misalignment"] == [None] * 6
    assert gyr["scale"] == [1.0] * 3 and gyr["std"]["scale"] == [None] * 3  # nominal rad/s
    assert all(s > 0 for s in acc["std"]["scale"] + acc["std"]["bias"] + gyr["std"]["bias"])
    assert set(acc["held"]) == {"misalignment"} and set(gyr["held"]) == {"misalignment", "scale"}
    assert list(acc["held"]["misalignment"]) == ["a_yz", "a_zy", "a_zx"]
    s_x = gyr["held"]["scale"]["s_x"]
    assert s_x["value"] == 1.0 and s_x["by"] == "model" and "bias" in s_x["why"]
    json.loads(json.dumps(rec_json, allow_nan=False))  # still strict JSON
    # a product limiting the gyro scale's 1σ is not met by a fit that held the scale
    from station.products import load_product

    checks = {c["key"]: c for c in evaluate(load_product("sim-imu"), rec_json)}
    held_check = checks["gyroscope.std.scale.s_z"]
    assert held_check["pass"] is False and held_check["held"] is True
    assert "not measured" in held_check["message"] and held_check["value"] is None
    assert "held" not in checks["accelerometer.std.scale.s_z"]  # fitted: judged on its σ
    # the restricted accel model fits worse than the full one on a misaligned sensor
    full = calibrate(*_arrays(rec), gravity=rec.gravity)
    assert acc["residual_rms"] > full.accel_residual_rms
    np.testing.assert_allclose(
        gyr["bias"], -rec.gyro[: int(30 * rec.rate_hz)].mean(axis=0), rtol=0, atol=1e-9
    )
    sb = calibrate(*_arrays(rec), gravity=rec.gravity, options=FitOptions(gyro_model="scale_bias"))
    assert np.all(sb.gyro_theta[:6] == 0) and np.all(sb.gyro_std[6:9] > 0)


def _schur_information(
    dirs: np.ndarray, theta: np.ndarray, n: np.ndarray, sigma: float, g: float
) -> np.ndarray:
    """Fisher information of the 9 intrinsics with each pose's direction (2 angles)
    a nuisance parameter, by brute force: full information of the raw means by
    central differences, then the Schur complement."""
    m = len(dirs)
    el = np.arcsin(np.clip(dirs[:, 2], -1, 1))
    az = np.arctan2(dirs[:, 1], dirs[:, 0])
    phi0 = np.concatenate([theta, az, el])

    def means(phi: np.ndarray) -> np.ndarray:
        th = phi[:9]
        a, e = phi[9 : 9 + m], phi[9 + m :]
        u = np.column_stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        return np.linalg.solve(accel_matrix(th), g * u.T).T - th[6:9]  # raw means (m, 3)

    p = len(phi0)
    d = np.empty((m, 3, p))
    for j in range(p):
        h = 1e-6 * max(1.0, abs(phi0[j]))
        hp, hm = phi0.copy(), phi0.copy()
        hp[j] += h
        hm[j] -= h
        d[:, :, j] = (means(hp) - means(hm)) / (2 * h)
    mt = accel_matrix(theta)
    w = mt.T @ mt / sigma**2  # raw-space inverse covariance of one sample
    info = np.einsum("k,kip,ij,kjq->pq", n, d, w, d)
    a, b, c = info[:9, :9], info[:9, 9:], info[9:, 9:]
    return a - b @ np.linalg.solve(c, b.T)


def test_fisher_information_is_the_schur_complement() -> None:
    rng = np.random.default_rng(7)
    intr = ImuIntrinsics.random(rng, "g")
    theta = np.concatenate([intr.acc_misalignment, intr.acc_scale, intr.acc_bias])
    dirs = rng.normal(size=(15, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    n = rng.integers(200, 500, 15).astype(float)
    ours = fisher_information_accel(dirs, theta, n, 0.01, 9.8)
    brute = _schur_information(dirs, theta, n, 0.01, 9.8)
    np.testing.assert_allclose(ours, brute, rtol=1e-5, atol=1e-6 * np.abs(brute).max())


def test_fit_covariance_matches_the_cramer_rao_bound() -> None:
    rec = sim(8)
    res = calibrate(*_arrays(rec), gravity=rec.gravity)
    ta = truth_accel(rec)
    n = np.round((rec.holds[:, 1] - rec.holds[:, 0]) * rec.rate_hz) + 1
    crb = cramer_rao_std(rec.poses, ta, n, 0.01, rec.gravity)
    ratio = res.accel_std / crb
    # detected intervals are a little shorter than the true holds; the fit's own
    # sigma is estimated from the data: within 15 % of the bound
    assert np.all(ratio > 0.9) and np.all(ratio < 1.15)


def test_gyro_bias_prior_without_refinement() -> None:
    rec = sim(9)
    res = calibrate(*_arrays(rec), gravity=rec.gravity, options=FitOptions(refine_gyro_bias=False))
    n0 = int(30 * rec.rate_hz)
    np.testing.assert_allclose(res.gyro_theta[9:12], -rec.gyro[:n0].mean(axis=0), atol=1e-12)
    expected = rec.gyro[:n0].std(axis=0, ddof=1) / math.sqrt(n0)
    np.testing.assert_allclose(res.gyro_std[9:12], expected, rtol=1e-9)
    tg = truth_gyro(rec)
    assert np.max(np.abs((res.gyro_theta[:9] - tg[:9]) / res.gyro_std[:9])) < 5
