"""The MPU-6050 session of issue 8 end to end (../shared/data/mpu6050/, MIT licence).

Raw 16-bit counts at 100 Hz, no time column, a four-line preamble (``Fs,100`` ...),
10 still intervals (the initial 36.5 s included). Before issue 8 it was refused
("needs at least 12"); now it is fitted with honest std and warnings, and compared
with the author's own Tedaldi-style fit (their README).

The author's convention (their ImuCalibrationModules/imu_calibration.py):
accelerometer ``a = T K (raw + bias)`` — our ``bias``; gyroscope
``w = T K (raw − bias)`` with ``bias`` the mean raw rate of the initial period —
our ``offset`` (= −bias).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from station.cli import main

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "mpu6050"
CSV = DATA / "mpu6050_calibration.csv"

# the author's published fit (their README, copied in ../shared/data/mpu6050/README.md)
AUTHOR_ACC_BIAS = np.array([-711.52, 358.51, 1840.13])  # counts, a = T K (raw + bias)
AUTHOR_ACC_SCALE = np.array([6.0201e-4, 5.9684e-4, 5.8592e-4])  # m/s² per count
AUTHOR_GYRO_OFFSET = np.array([-427.46, 147.95, -80.72])  # counts, w = T K (raw − it)
AUTHOR_GYRO_SCALE = np.array([1.37374e-4, 1.32925e-4, 1.33944e-4])  # rad/s per count

pytestmark = pytest.mark.skipif(not CSV.exists(), reason=f"recording not found at {CSV}")


@pytest.fixture(scope="module")
def record(tmp_path_factory) -> tuple[dict, str]:
    out = tmp_path_factory.mktemp("mpu") / "mpu.json"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["calibrate", str(CSV), "--rate", "100", "--init-s", "36.5", "-o", str(out)])
    assert rc == 0
    return json.loads(out.read_text()), buf.getvalue()


def test_without_rate_the_error_names_the_rate_the_file_states(capsys):
    assert main(["calibrate", str(CSV), "--init-s", "36.5"]) == 2
    err = capsys.readouterr().err
    assert "no time column" in err and "--rate 100" in err and err.count("\n") == 1


def test_ten_poses_are_fitted_with_a_warning_not_refused(record):
    rec, summary = record
    assert rec["static_intervals"] == 10 and rec["rate_hz"] == pytest.approx(100.0)
    flags = {f["code"]: f for f in rec["quality"]["flags"]}
    assert (
        flags["few_poses"]["severity"] == "warning"
        and "10 still poses" in flags["few_poses"]["message"]
    )
    assert not [f for f in rec["quality"]["flags"] if f["severity"] == "error"]
    assert any("skipped 4 line(s) before the header" in w for w in rec["input"]["warnings"])
    assert any("no time column" in w for w in rec["input"]["warnings"])
    assert "10 still poses" in summary


def test_what_the_ten_poses_cannot_determine_is_held_and_said(record):
    rec, _ = record
    # a_yz is seen to ±3.5° only by these poses: it alone is held, the two other
    # misalignments the poses do determine are fitted (model partial)
    held = {(h["sensor"], h["group"]): h for h in rec["model_used"]["held"]}
    assert ("accelerometer", "misalignment") in held
    assert held[("accelerometer", "misalignment")]["parameters"] == ["a_yz"]
    assert held[("accelerometer", "misalignment")]["std_if_fitted"]["a_yz"] > 0.01
    assert rec["accelerometer"]["model"] == "partial"
    assert rec["accelerometer"]["misalignment"][0] == 0.0
    assert all(s > 0 for s in rec["accelerometer"]["std"]["misalignment"][1:])
    codes = [f["code"] for f in rec["quality"]["flags"]]
    assert "accel_model_reduced" in codes


def _z(ours, std, theirs):
    return (np.asarray(ours) - theirs) / np.asarray(std)


def test_agrees_with_the_authors_fit_within_its_std(record):
    rec, _ = record
    acc, gyr = rec["accelerometer"], rec["gyroscope"]
    # honest std: the author's values lie within 3σ of ours
    assert np.all(np.abs(_z(acc["bias"], acc["std"]["bias"], AUTHOR_ACC_BIAS)) < 3)
    assert np.all(np.abs(_z(acc["scale"], acc["std"]["scale"], AUTHOR_ACC_SCALE)) < 3)
    assert np.all(np.abs(_z(gyr["offset"], gyr["std"]["bias"], AUTHOR_GYRO_OFFSET)) < 3)
    # the gyroscope clipped during two of the motions: they are left out here (flagged),
    # the author's fit kept them. A clipped rate integrates to too small a turn, which a
    # fit that keeps it pays back with too large a scale: the author's x scale is larger
    # than ours by more than our σ, the other axes agree within 3σ
    assert rec["quality"]["input"]["gyro_saturated_motions"] >= 1
    assert "gyro_saturated_excluded" in [f["code"] for f in rec["quality"]["flags"]]
    z = _z(gyr["scale"], gyr["std"]["scale"], AUTHOR_GYRO_SCALE)
    assert z[0] < -3 and abs(gyr["scale"][0] / AUTHOR_GYRO_SCALE[0] - 1) < 0.02
    assert np.all(np.abs(z[1:]) < 3)
    # and the std is informative: scales to < 0.2 %, biases to < 0.02 g
    assert np.all(np.array(acc["std"]["scale"]) / np.array(acc["scale"]) < 2e-3)
    assert np.all(np.array(acc["std"]["bias"]) * np.array(acc["scale"]) < 0.2)
    assert np.all(np.array(gyr["std"]["scale"]) / np.array(gyr["scale"]) < 1e-2)
