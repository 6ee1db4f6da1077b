"""Allan deviation and noise coefficients against processes with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from station.calibration.noise import allan_deviation, noise_coefficients, noise_report


def test_white_noise_gives_the_random_walk_coefficient() -> None:
    rng = np.random.default_rng(0)
    dt, sigma = 0.01, 0.002
    y = rng.normal(0, sigma, (30_000, 3))
    tau, adev = allan_deviation(y, dt)
    # σ(τ) = σ √(dt/τ) for white noise
    np.testing.assert_allclose(
        adev[:10], np.repeat(sigma * np.sqrt(dt / tau[:10])[:, None], 3, axis=1), rtol=0.05
    )
    c = noise_coefficients(tau, adev)
    np.testing.assert_allclose(c["random_walk"], sigma * math.sqrt(dt), rtol=0.03)


def test_random_walk_rises_with_slope_one_half() -> None:
    rng = np.random.default_rng(1)
    dt, k = 0.01, 1e-3  # rate random walk K: σ(τ) = K √(τ/3)
    y = np.cumsum(rng.normal(0, k * math.sqrt(dt), (200_000, 1)), axis=0)
    tau, adev = allan_deviation(y, dt)
    sel = (tau > 1) & (tau < 50)
    np.testing.assert_allclose(adev[sel, 0], k * np.sqrt(tau[sel] / 3), rtol=0.25)
    slope = np.polyfit(np.log(tau[sel]), np.log(adev[sel, 0]), 1)[0]
    assert slope == pytest.approx(0.5, abs=0.08)


def test_bias_instability_floor() -> None:
    rng = np.random.default_rng(2)
    dt = 0.01
    n = 100_000
    white = rng.normal(0, 0.01, n)
    walk = np.cumsum(rng.normal(0, 2e-5, n))
    tau, adev = allan_deviation((white + walk)[:, None], dt)
    c = noise_coefficients(tau, adev)
    i = int(np.argmin(adev[:, 0]))
    assert 0 < i < len(tau) - 1 and c["floor_reached"]
    assert c["bias_instability"][0] == pytest.approx(adev[i, 0] / 0.6643, rel=1e-3)


def test_report_names_and_units() -> None:
    y = np.random.default_rng(3).normal(0, 0.01, (3000, 3))
    acc = noise_report(y, 0.01, "accelerometer")
    gyr = noise_report(y, 0.01, "gyroscope")
    assert len(acc["velocity_random_walk"]) == 3 and len(gyr["angle_random_walk"]) == 3
    assert len(acc["allan"]["tau_s"]) == len(acc["allan"]["adev"]) > 5
    np.testing.assert_allclose(acc["white_noise_std"], 0.01, rtol=0.05)
