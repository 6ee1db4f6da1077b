"""The real Xsens MTi recording (imu_tk's data set), end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest
from cal_helpers import XSENS_GRAVITY

from station.calibration import calibrate


@pytest.fixture(scope="module")
def xsens_result(xsens):
    t, acc, gyr = xsens
    return calibrate(t, acc, gyr, gravity=XSENS_GRAVITY)


def test_xsens_static_intervals_and_scales(xsens_result) -> None:
    res = xsens_result
    assert res.static_intervals >= 37
    # imu_tk: ~413 counts per m/s², ~4772 counts per rad/s
    np.testing.assert_allclose(1 / res.accel_theta[3:6], 413, rtol=0.01)
    np.testing.assert_allclose(1 / res.gyro_theta[6:9], 4772, rtol=0.01)
    assert res.units == {**res.units, "accelerometer": "counts", "gyroscope": "counts"}
    # raw 16-bit counts with the 32768 offset
    np.testing.assert_allclose(-res.accel_theta[6:9], 32768, atol=1000)
    np.testing.assert_allclose(-res.gyro_theta[9:12], 32768, atol=1000)


def test_xsens_residuals(xsens_result) -> None:
    res = xsens_result
    # imu_tk: 0.0082. The detector keeps ~19 % more still samples than the old
    # per-sample-cost sweep (0.00800 on 28.9k samples; now ~0.0081 on 34.2k, the
    # accel scale std 13 % smaller): the per-sample residual is what that sweep minimised
    assert res.accel_residual_rms < 0.0082
    assert res.gyro_residual_rms < 0.02  # rad, per motion
    assert not [f for f in res.flags if f["severity"] == "error"]


def test_xsens_record_and_noise(xsens_result) -> None:
    rec = json.loads(json.dumps(xsens_result.to_record()))
    assert rec["static_intervals"] == len(rec["poses"])
    vrw = np.array(rec["noise"]["accelerometer"]["velocity_random_walk"])
    arw = np.array(rec["noise"]["gyroscope"]["angle_random_walk"])
    # MTi-class noise: ~1e-3 m/s/√s and ~1e-3 rad/√s (per-sample std × √dt)
    assert np.all((vrw > 2e-4) & (vrw < 5e-3)) and np.all((arw > 1e-4) & (arw < 5e-3))
    stds = rec["accelerometer"]["std"]
    assert all(0 < s < 1e-5 for s in stds["scale"])
