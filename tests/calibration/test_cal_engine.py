"""calibrate(): the record (DESIGN section 3 + extras), quality flags, bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from cal_helpers import sim

from drivers.simulated.physics import GRAVITY, ImuIntrinsics, MotionSchedule, SimulatedImu
from station.calibration import CalibrationResult, FitOptions, calibrate
from station.calibration.errors import (
    CalibrationError,
    InvalidInputError,
    NoMotionError,
    NotStillError,
    TooFewPosesError,
)
from station.calibration.quality import saturated_axes


@pytest.fixture(scope="module")
def result() -> tuple[CalibrationResult, object]:
    rec = sim(10)
    return calibrate(rec.t, rec.accel, rec.gyro, gravity=rec.gravity), rec


def test_record_has_the_design_fields_and_is_json(result) -> None:
    res, rec = result
    record = json.loads(json.dumps(res.to_record()))
    assert record["schema"] == "station.calibration/1" and record["model"] == "tedaldi"
    assert record["samples"] == len(rec.t) and record["rate_hz"] == pytest.approx(100.0)
    assert record["static_intervals"] == len(rec.holds)
    for name, n_mis in (("accelerometer", 3), ("gyroscope", 6)):
        block = record[name]
        assert len(block["misalignment"]) == n_mis and len(block["std"]["misalignment"]) == n_mis
        assert len(block["scale"]) == 3 and len(block["bias"]) == 3
        m, off = np.array(block["matrix"]), np.array(block["offset"])
        assert m.shape == (3, 3) and np.all(np.diag(m) > 0)
        np.testing.assert_allclose(off, -np.array(block["bias"]))
        assert block["residual_rms"] > 0
    assert set(record["timings_s"]) >= {"detect", "accelerometer", "gyroscope", "total"}
    assert record["units"] == {**record["units"], "accelerometer": "m/s^2", "gyroscope": "rad/s"}
    assert len(record["poses"]) == len(rec.holds) and len(record["motions"]) == len(rec.holds) - 1
    p = record["poses"][3]
    assert set(p) >= {
        "interval",
        "t",
        "gravity_dir",
        "accel_residual_rms_before",
        "accel_residual_rms_after",
        "outlier",
    }
    np.testing.assert_allclose(np.linalg.norm(p["gravity_dir"]), 1.0)
    assert set(record["motions"][0]) >= {"from", "to", "gyro_residual_rad"}
    assert "velocity_random_walk" in record["noise"]["accelerometer"]
    assert "angle_random_walk" in record["noise"]["gyroscope"]
    assert all(set(f) == {"code", "severity", "message"} for f in record["quality"]["flags"])


def test_matrix_and_offset_calibrate_the_raw_samples(result) -> None:
    res, rec = result
    acc, gyr = res.apply(rec.accel, rec.gyro)
    a_true, g_true = rec.intrinsics.true_from_raw(rec.accel, rec.gyro)
    # the calibrated samples match the truth to the parameter uncertainty
    assert np.sqrt(np.mean((acc - a_true) ** 2)) < 2e-3
    assert np.sqrt(np.mean((gyr - g_true) ** 2)) < 2e-4
    # residual_rms is the RMS of |a_body| − g over the static samples
    idx = np.concatenate([np.arange(a, b + 1) for a, b in (p["interval"] for p in res.poses)])
    rms = np.sqrt(np.mean((np.linalg.norm(acc[idx], axis=1) - rec.gravity) ** 2))
    assert res.accel_residual_rms == pytest.approx(rms, rel=1e-9)
    # per-pose residuals: calibration makes every pose better
    before = np.array([p["accel_residual_rms_before"] for p in res.poses])
    after = np.array([p["accel_residual_rms_after"] for p in res.poses])
    assert np.all(after < before)
    assert 0.009 < res.accel_residual_rms < 0.011  # the 0.01 m/s² noise floor
    # gyro residual: the angle between predicted and measured directions, ~ the integration noise
    assert 1e-4 < res.gyro_residual_rms < 1e-3


def test_progress_is_reported(result) -> None:
    _, rec = result
    seen: list[tuple[str, float]] = []
    calibrate(rec.t, rec.accel, rec.gyro, progress=lambda s, f: seen.append((s, f)))
    stages = [s for s, _ in seen]
    assert stages[0] == "detect" and "accelerometer" in stages and "gyroscope" in stages
    assert all(0.0 <= f <= 1.0 for _, f in seen)


def _planar_recording(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses with gravity only in the body x–y plane (rotations about body z)."""
    rng = np.random.default_rng(seed)
    intr = ImuIntrinsics.random(rng, "si")
    sched = MotionSchedule()
    sched.move_to(np.array([1.0, 0.0, 0.0]), 0.5)
    sched.hold(30.0)
    for ang in np.linspace(0, 2 * math.pi, 21)[1:]:
        sched.move_to(np.array([math.cos(ang), math.sin(ang), 0.0]), 1.5)
        sched.hold(3.0)
    imu = SimulatedImu(intr, sched, 100.0, seed=seed)
    s = imu.sample(int(sched.t_end * 100) + 1)
    keep = s["t"] >= 0.6  # start on the first hold
    return s["t"][keep] - 0.6, s["accel"][keep], s["gyro"][keep]


def test_poses_in_one_plane_are_refused_naming_the_missing_poses() -> None:
    # nothing useful can be determined (issue 8): a typed refusal, not an error flag
    from station.calibration.quality import PoseCoverageError

    t, a, g = _planar_recording()
    with pytest.raises(PoseCoverageError) as exc:
        calibrate(t, a, g, gravity=GRAVITY)
    assert "scale z" in exc.value.message and "no still pose had z pointing up" in exc.value.message
    assert exc.value.missing == ["+z", "-z"] and "z axis pointing up" in exc.value.hint


def test_well_spread_poses_raise_no_error_flags(result) -> None:
    res, _ = result
    assert not [f for f in res.flags if f["severity"] == "error"]
    assert any(f["code"] == "units" for f in res.flags)


def test_saturated_axis_is_flagged() -> None:
    rec = sim(11, units="counts")
    accel = rec.accel.copy()
    rail = np.percentile(accel[:, 2], 90)
    accel[:, 2] = np.minimum(accel[:, 2], rail)
    assert saturated_axes(accel) == [(2, "max", int(np.sum(accel[:, 2] == rail)))]
    assert saturated_axes(rec.accel) == []  # continuous noise has no pile-up at its extremes
    res = calibrate(rec.t, accel, rec.gyro, gravity=rec.gravity)
    assert any(f["code"] == "accel_saturated" for f in res.flags)


def test_wrong_gravity_is_flagged() -> None:
    rec = sim(12)
    res = calibrate(rec.t, rec.accel, rec.gyro, gravity=1.0)
    codes = {f["code"] for f in res.flags}
    assert "unusual_gravity" in codes
    res2 = calibrate(rec.t, rec.accel, rec.gyro, gravity=9.0)  # plausible unit, wrong value
    assert "accel_units" in {f["code"] for f in res2.flags}


@pytest.mark.parametrize(
    ("mutate", "error"),
    [
        (lambda t, a, g: (t, a[:-1], g), InvalidInputError),
        (lambda t, a, g: (t, a, g[:, :2]), InvalidInputError),
        (
            lambda t, a, g: (t, np.where(np.arange(len(t))[:, None] == 500, np.nan, a), g),
            InvalidInputError,
        ),
        (
            lambda t, a, g: (t, a, np.where(np.arange(len(t))[:, None] == 7, np.inf, g)),
            InvalidInputError,
        ),
        (lambda t, a, g: (np.concatenate([t[:100], t[99:-1]]), a, g), InvalidInputError),
        (lambda t, a, g: (t[::-1].copy(), a, g), InvalidInputError),
        (lambda t, a, g: (t[:2500], a[:2500], g[:2500]), NotStillError),
        (lambda t, a, g: (t[:5000], a[:5000], g[:5000]), TooFewPosesError),
    ],
)
def test_bad_input_raises_typed_errors(mutate, error) -> None:
    rec = sim(0)
    with pytest.raises(error) as exc:
        calibrate(*mutate(rec.t, rec.accel, rec.gyro))
    assert isinstance(exc.value, CalibrationError) and exc.value.message


def test_a_recording_without_motion_is_refused() -> None:
    rec = sim(0)
    n = len(rec.t)
    still_a = np.repeat(rec.accel[:1], n, axis=0) + np.random.default_rng(0).normal(0, 0.01, (n, 3))
    with pytest.raises(TooFewPosesError):
        calibrate(rec.t, still_a, rec.gyro)


def test_gyro_without_rotations_is_refused() -> None:
    from station.calibration import gyro_fit

    u = np.array([[0, 0, 1.0], [0, 0, 1.0]])
    mo = gyro_fit.Motions(
        np.zeros((3, 5)),
        np.zeros((3, 5)),
        np.full(5, 0.01),
        np.array([5]),
        np.array([0]),
        np.array([1]),
    )
    with pytest.raises(NoMotionError):
        gyro_fit.initial_scale(mo, u, np.zeros(3))


def test_options_are_validated() -> None:
    with pytest.raises(InvalidInputError):
        FitOptions(accel_model="tedaldi")
    with pytest.raises(InvalidInputError):
        FitOptions(gyro_model="none")


def test_gyro_bias_drift_is_flagged_only_when_present(result) -> None:
    from drivers.simulated.physics import RecordingConfig, simulate_recording

    res, _ = result
    assert "gyro_bias_drift" not in {f["code"] for f in res.flags}
    rec = simulate_recording(RecordingConfig(seed=13, gyro_bias_walk=1e-4))
    drifting = calibrate(rec.t, rec.accel, rec.gyro, gravity=rec.gravity)
    assert "gyro_bias_drift" in {f["code"] for f in drifting.flags}
    assert drifting.details["quality"]["gyro_bias_drift_chi2"] > 9
