"""Fixtures of the calibration engine's tests: simulated sessions with known truth
and the real Xsens recording (read with numpy; the fast reader is not under test here)."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from drivers.simulated.physics import RecordingConfig, SimulatedRecording, simulate_recording

XSENS_GRAVITY = 9.81744


@functools.lru_cache(maxsize=16)
def sim(seed: int = 0, **kw) -> SimulatedRecording:
    """A simulated session (cached: several tests share the same recordings)."""
    return simulate_recording(RecordingConfig(seed=seed, **kw))


def truth_accel(rec: SimulatedRecording) -> np.ndarray:
    i = rec.intrinsics
    return np.concatenate([i.acc_misalignment, i.acc_scale, i.acc_bias])


def truth_gyro(rec: SimulatedRecording) -> np.ndarray:
    i = rec.intrinsics
    return np.concatenate([i.gyro_misalignment, i.gyro_scale, i.gyro_bias])


@pytest.fixture(scope="session")
def xsens(xsens_files) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    acc = np.loadtxt(xsens_files[0])
    gyr = np.loadtxt(xsens_files[1])
    return acc[:, 0], acc[:, 1:], gyr[:, 1:]
