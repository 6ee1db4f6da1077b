"""Helpers of the calibration engine's tests: simulated sessions with known truth.

A module of its own (not conftest.py) so that tests can import it by a name no
other test folder uses.
"""

from __future__ import annotations

import functools

import numpy as np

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
