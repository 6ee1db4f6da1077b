"""Never a silently wrong record (issue 8): the largest model the poses determine.

Face-only sessions (each axis exactly up and down, as a jig holds them) cannot show
the accelerometer misalignment: the fit holds it at 0 and says so, and the scales
stay right. A session whose poses all lie in one plane cannot determine the scale
of the axis that never points up or down: refused, naming the missing poses.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from obs_helpers import FACES, planar, session

from station.calibration import calibrate
from station.calibration.quality import PoseCoverageError


@pytest.fixture(scope="module")
def faces_result():
    t, a, g, intr = session(np.vstack([FACES, FACES]), seed=3, tilt_deg=0.0)
    return calibrate(t, a, g), intr


def test_face_only_session_fits_scale_and_bias_and_says_misalignment_was_held(faces_result):
    res, _ = faces_result
    rec = json.loads(json.dumps(res.to_record()))
    assert rec["model_used"]["accelerometer"] == "scale_bias"
    assert rec["model_used"]["requested"]["accelerometer"] == "full"
    assert rec["accelerometer"]["model"] == "scale_bias"
    held = [h for h in rec["model_used"]["held"] if h["sensor"] == "accelerometer"]
    assert len(held) == 1 and held[0]["group"] == "misalignment" and held[0]["value"] == 0.0
    assert held[0]["parameters"] == ["a_yz", "a_zy", "a_zx"]
    assert rec["accelerometer"]["misalignment"] == [0.0, 0.0, 0.0]
    # held, not measured: no 1σ, and the sensor's held marker gives the engine's why
    assert rec["accelerometer"]["std"]["misalignment"] == [None, None, None]
    assert all(s > 0 for s in rec["accelerometer"]["std"]["scale"])
    marks = rec["accelerometer"]["held"]["misalignment"]
    assert set(marks) == {"a_yz", "a_zy", "a_zx"}
    assert {m["by"] for m in marks.values()} == {"observability"}
    assert marks["a_yz"]["why"] == held[0]["why"] and marks["a_yz"]["value"] == 0.0
    flags = {f["code"]: f for f in rec["quality"]["flags"]}
    msg = flags["accel_model_reduced"]["message"]
    assert flags["accel_model_reduced"]["severity"] == "warning"
    # the message names the cause and the real fix: poses between the faces
    assert "six faces" in msg and "45°" in msg and "held at 0" in msg
    assert not [f for f in rec["quality"]["flags"] if f["severity"] == "error"]


def test_face_only_scales_and_biases_are_right(faces_result):
    res, intr = faces_result
    rel = np.abs(res.accel_theta[3:6] / intr.acc_scale - 1)
    # the full model's weak misalignment leaked 12 % into a scale on the session;
    # holding it costs only its square (~1e-4)
    assert np.all(rel < 5e-4), rel
    assert np.all(np.abs(res.accel_theta[6:9] - intr.acc_bias) < 0.01)  # m/s²


def test_tilted_faces_keep_the_full_model():
    # a hand's 5° off the faces shows the misalignment: it is fitted, with honest std
    t, a, g, intr = session(np.vstack([FACES] * 3), seed=4, tilt_deg=5.0)
    res = calibrate(t, a, g)
    assert res.accel_model_used == "full" and not [
        h for h in res.held if h["sensor"] == "accelerometer"
    ]
    z = (res.accel_theta[0:3] - intr.acc_misalignment) / res.accel_std[0:3]
    assert np.all(np.abs(z) < 4)


@pytest.mark.parametrize("seed", [6, 9])
def test_planar_session_is_refused_naming_the_missing_poses(seed):
    t, a, g, _ = session(planar(14), seed=seed, tilt_deg=0.0)
    with pytest.raises(PoseCoverageError) as exc:
        calibrate(t, a, g)
    err = exc.value
    assert err.code == "pose_coverage" and err.missing == ["+x", "-x"]
    assert "scale x" in err.message
    assert (
        "no still pose had x pointing up" in err.message
        and "no still pose had x pointing down" in err.message
    )
    assert "x axis pointing up" in err.hint and "x axis pointing down" in err.hint


def test_planar_poses_the_detector_cannot_fit_are_refused_without_a_pose_count():
    # seed 5: every candidate set of still poses fails the detector's quick fit; the
    # refusal must not say "hold the device still in 1 more orientation" for 14 poses
    t, a, g, _ = session(planar(14), seed=5, tilt_deg=0.0)
    with pytest.raises(PoseCoverageError) as exc:
        calibrate(t, a, g)
    # either the detector found no fittable set ("found 14 still poses ...") or the fit
    # names the missing directions: never a pose count
    msg = exc.value.message
    assert "more orientation" not in msg
    assert "found 14 still poses" in msg or "no still pose had x pointing up" in msg
    assert "up" in exc.value.hint


def test_a_hands_tilt_off_the_plane_gives_an_honest_scale_std():
    # tilted 2° off the plane, the x scale is seen weakly: fitted, its std honest
    t, a, g, intr = session(planar(14), seed=5, tilt_deg=2.0)
    res = calibrate(t, a, g)
    z = (res.accel_theta[3] - intr.acc_scale[0]) / res.accel_std[3]
    assert abs(z) < 4 and res.accel_std[3] / res.accel_theta[3] > 0.005


def test_the_decision_does_not_depend_on_the_last_bits():
    # another BLAS rounds differently: perturbing every sample by ~1e-13 relative
    # must not change the model chosen
    t, a, g, _ = session(np.vstack([FACES, FACES]), seed=3, tilt_deg=0.0)
    rng = np.random.default_rng(0)
    a2 = a * (1 + 1e-13 * rng.standard_normal(a.shape))
    r1, r2 = calibrate(t, a, g), calibrate(t, a2, g)
    assert (r1.accel_model_used, r1.gyro_model_used) == (r2.accel_model_used, r2.gyro_model_used)
    assert [f["code"] for f in r1.flags] == [f["code"] for f in r2.flags]


def test_gyro_never_turned_about_z_holds_only_what_it_cannot_determine():
    from obs_helpers import xy_turns_session

    t, a, g, intr = xy_turns_session(1, units="si")
    res = calibrate(t, a, g)
    assert res.gyro_model_used == "partial"
    held = {h["group"]: h for h in res.held if h["sensor"] == "gyroscope"}
    # only s_z is held (at the unit's nominal: rad/s → 1), not the x and y scales the
    # turns determine; of the misalignments, only those the z rate would show
    assert held["scale"]["parameters"] == ["s_z"]
    assert held["scale"]["value"] == 1.0 and "z" in held["scale"]["why"]
    assert held["misalignment"]["parameters"] == ["g_zy", "g_zx"]
    assert res.gyro_theta[8] == 1.0 and res.gyro_std[8] == 0.0
    assert res.gyro_theta[1] == 0.0 and res.gyro_theta[3] == 0.0  # g_zy, g_zx
    # s_x, s_y fitted, with their std, and right
    z = (res.gyro_theta[6:8] - intr.gyro_scale[0:2]) / res.gyro_std[6:8]
    assert np.all(res.gyro_std[6:8] > 0) and np.all(np.abs(z) < 4), z
    assert np.all(res.gyro_std[[0, 2, 4, 5]] > 0) and res.gyro_std[1] == res.gyro_std[3] == 0
    msgs = [f["message"] for f in res.flags if f["code"] == "gyro_model_reduced"]
    assert len(msgs) == 1 and "turn the device about z" in msgs[0]
    assert "s_z" in msgs[0] and "model partial" in msgs[0] and "s_x" not in msgs[0]
    assert not [f for f in res.flags if f["severity"] == "error"]
    rec = json.loads(json.dumps(res.to_record()))
    assert rec["model_used"]["gyroscope"] == rec["gyroscope"]["model"] == "partial"
    # only the held ones have a null 1σ and a held marker; the fitted keep their numbers
    std = rec["gyroscope"]["std"]
    assert std["scale"][2] is None and all(x > 0 for x in std["scale"][:2])
    assert [x is None for x in std["misalignment"]] == [False, True, False, True, False, False]
    assert all(x > 0 for x in std["bias"])
    marks = rec["gyroscope"]["held"]
    assert {g: sorted(m) for g, m in marks.items()} == {
        "misalignment": ["g_zx", "g_zy"],
        "scale": ["s_z"],
    }
    assert marks["scale"]["s_z"]["value"] == 1.0 and "z" in marks["scale"]["s_z"]["why"]
    assert rec["accelerometer"]["held"] == {}


def test_accel_poses_never_tilting_y_and_z_together_hold_only_a_zx():
    r = np.sqrt(0.5)
    edges = np.array(
        [
            [r, r, 0],
            [r, -r, 0],
            [-r, r, 0],
            [-r, -r, 0],
            [r, 0, r],
            [r, 0, -r],
            [-r, 0, r],
            [-r, 0, -r],
        ]
    )  # x–y and x–z edges only
    t, a, g, intr = session(np.vstack([FACES, edges, FACES]), seed=3, tilt_deg=0.0)
    res = calibrate(t, a, g)
    assert res.accel_model_used == "partial"
    held = [h for h in res.held if h["sensor"] == "accelerometer"]
    assert len(held) == 1 and held[0]["parameters"] == ["a_zx"] and held[0]["value"] == 0.0
    assert "y and z" in held[0]["why"]
    assert res.accel_theta[2] == 0.0 and res.accel_std[2] == 0.0
    # a_yz and a_zy are fitted and right; the scales are not blurred by the held one
    z = (res.accel_theta[0:2] - intr.acc_misalignment[0:2]) / res.accel_std[0:2]
    assert np.all(res.accel_std[0:2] > 0) and np.all(np.abs(z) < 4), z
    assert np.all(np.abs(res.accel_theta[3:6] / intr.acc_scale - 1) < 2e-3)
    msg = next(f["message"] for f in res.flags if f["code"] == "accel_model_reduced")
    assert "a_zx" in msg and "a_yz" not in msg and "45°" in msg and "model partial" in msg


def test_gyro_never_turned_about_z_in_counts_is_an_error_flag():
    from obs_helpers import xy_turns_session

    t, a, g, _ = xy_turns_session(1, units="counts")
    res = calibrate(t, a, g)
    err = [f for f in res.flags if f["severity"] == "error"]
    assert [f["code"] for f in err] == ["gyro_unobservable"]
    assert "turn the device about z" in err[0]["message"]


def test_gyro_in_counts_with_its_unit_given_holds_the_scale_there():
    # the caller knows the raw unit (FitOptions.gyro_nominal_scale): the motions that
    # cannot tell it fit the bias at that scale instead of the gyro_unobservable error
    from obs_helpers import xy_turns_session

    from station.calibration import FitOptions

    t, a, g, _ = xy_turns_session(1, units="counts")
    res = calibrate(t, a, g, options=FitOptions(gyro_nominal_scale=1 / 4772.0))
    assert res.gyro_model_used == "bias"
    held = {h["group"]: h for h in res.held if h["sensor"] == "gyroscope"}
    assert held["scale"]["value"] == pytest.approx(1 / 4772.0)
    assert not [f for f in res.flags if f["severity"] == "error"]
    assert any(f["code"] == "gyro_model_reduced" for f in res.flags)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan")])
def test_a_bad_gyro_nominal_scale_is_refused(bad):
    from station.calibration import FitOptions
    from station.calibration.errors import InvalidInputError

    with pytest.raises(InvalidInputError, match="gyro_nominal_scale"):
        FitOptions(gyro_nominal_scale=bad)
