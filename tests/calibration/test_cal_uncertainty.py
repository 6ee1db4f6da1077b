"""Honest uncertainty: over 30 simulated sessions, (estimate − truth)/std has an
RMS between 0.8 and 1.25 for every parameter group."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.simulated.physics import RecordingConfig, simulate_recording
from station.calibration import calibrate

GROUPS = {
    "accel misalignment": slice(0, 3),
    "accel scale": slice(3, 6),
    "accel bias": slice(6, 9),
    "gyro misalignment": slice(9, 15),
    "gyro scale": slice(15, 18),
    "gyro bias": slice(18, 21),
}


@pytest.mark.slow
def test_normalised_errors_have_unit_rms_per_group() -> None:
    z = []
    for seed in range(100, 130):  # 30 sessions, seeds not used elsewhere
        units = ("si", "g", "counts")[seed % 3]
        rec = simulate_recording(RecordingConfig(seed=seed, units=units))
        res = calibrate(rec.t, rec.accel, rec.gyro, gravity=rec.gravity)
        i = rec.intrinsics
        truth = np.concatenate(
            [
                i.acc_misalignment,
                i.acc_scale,
                i.acc_bias,
                i.gyro_misalignment,
                i.gyro_scale,
                i.gyro_bias,
            ]
        )
        est = np.concatenate([res.accel_theta, res.gyro_theta])
        std = np.concatenate([res.accel_std, res.gyro_std])
        z.append((est - truth) / std)
    z = np.array(z)
    rms = {name: float(np.sqrt(np.mean(z[:, sl] ** 2))) for name, sl in GROUPS.items()}
    print(rms)
    assert all(0.8 <= v <= 1.25 for v in rms.values()), rms
