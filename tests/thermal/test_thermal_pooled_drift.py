"""The drift intensity pooled over the IMUs of one ramp (a board's, a fixture's units):
one value per kind of sensor, bands closer to honest than one record gives alone."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.simulated.thermal import REFERENCE_C
from station.calibration.errors import CalibrationError
from station.calibration.thermal import SENSORS, fit_thermal, fit_thermal_imus
from station.calibration.thermal_noise import DriftEvidence, pool_groups
from tests.thermal.conftest import segments, session


def _z(sim, fit, sensor: str) -> np.ndarray:
    """(3, k) coefficient errors / 1σ against the simulated truth (accel c1..c3, gyro c0..c3)."""
    c, cov = fit.coefficients(sensor, REFERENCE_C)
    truth = (sim.truth.accel_coef if sensor == "accelerometer" else sim.truth.gyro_coef).copy()
    k0 = 1
    if sensor == "gyroscope":
        truth[:, 0] -= sim.intrinsics.gyro_bias
        k0 = 0
    sd = np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
    return ((c - truth) / sd)[:, k0:]


def _boards(n_boards: int, imus: int, drift: float):
    for b in range(n_boards):
        sims = [session(seed=100 + imus * b + j, drift=drift) for j in range(imus)]
        yield sims, {f"IMU {j + 1}": segments(sim) for j, sim in enumerate(sims)}


@pytest.mark.slow
def test_pooling_a_boards_imus_brings_drift_free_bands_closer_to_honest() -> None:
    """Without drift one record's bands are wide (its likelihood cannot exclude a drift);
    three IMUs' likelihoods together exclude more: the RMS of error/σ moves up towards 1
    for both sensors, and with drift it stays about 1 (not over-confident)."""
    rms = {}
    for drift in (0.0, 1.0):
        alone, pooled = [], []
        for sims, segs in _boards(6, 3, drift):
            fits = fit_thermal_imus(segs)
            for (name, s), sim in zip(segs.items(), sims, strict=True):
                one = fit_thermal(s)
                for sensor in SENSORS:
                    alone.append(_z(sim, one, sensor).ravel())
                    pooled.append(_z(sim, fits[name], sensor).ravel())
                    assert fits[name].sensor(sensor).drift_pooled == 3
        rms[drift] = (
            float(np.sqrt(np.mean(np.concatenate(alone) ** 2))),
            float(np.sqrt(np.mean(np.concatenate(pooled) ** 2))),
        )
    (alone0, pooled0), (_, pooled1) = rms[0.0], rms[1.0]
    assert pooled0 > alone0 * 1.1, rms  # measured 0.56 -> 0.70 on 32 boards
    assert 0.75 < pooled1 < 1.3, rms


def test_one_intensity_per_kind_of_sensor_and_none_across_kinds() -> None:
    """Two IMUs of one part share the intensity; a part with 10x the noise is its own."""
    quiet = [segments(session(seed=s, drift=1.0)) for s in (7, 8)]
    noisy = segments(session(seed=9, drift=1.0, acc_noise=0.1, gyro_noise=0.02))
    fits = fit_thermal_imus({"a": quiet[0], "b": quiet[1], "c": noisy})
    for sensor in SENSORS:
        a, b, c = (fits[k].sensor(sensor) for k in "abc")
        assert a.drift_pooled == b.drift_pooled == 2 and c.drift_pooled == 1
        np.testing.assert_array_equal(a.drift_walk, b.drift_walk)
        assert not np.allclose(c.drift_walk, a.drift_walk)
    assert fits["a"].to_record()["gyroscope"]["drift_pooled_records"] == 2
    # pooling off: each alone, as fit_thermal gives
    apart = fit_thermal_imus({"a": quiet[0], "b": quiet[1]}, pool_drift=False)
    np.testing.assert_allclose(
        apart["a"].gyroscope.cov, fit_thermal(quiet[0]).gyroscope.cov, rtol=1e-12
    )


def test_pool_groups_split_at_the_white_noise_ratio() -> None:
    def ev(level: float) -> DriftEvidence:
        return DriftEvidence(np.full(3, level), None, np.zeros(1), 1.0)

    assert pool_groups([ev(1.0), ev(3.9), ev(0.5)]) == [[0, 2], [1]]
    assert pool_groups([ev(1.0), ev(3.9)]) == [[0, 1]]
    assert pool_groups([ev(1.0), ev(4.1)]) == [[0], [1]]


def test_an_imu_too_short_to_fit_is_named() -> None:
    good = segments(session(seed=1))
    short = good[:1]
    short = [
        type(short[0])(s.t[:40], s.accel[:40], s.gyro[:40], s.temp[:40], s.pose) for s in short
    ]
    with pytest.raises(CalibrationError, match=r"^IMU 2: "):
        fit_thermal_imus({"IMU 1": good, "IMU 2": short})
