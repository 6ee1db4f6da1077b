"""Pose plans, the write plan (old → new), review and verification checks."""

from __future__ import annotations

import numpy as np
import pytest
from session_fakes import ScaleBiasConvention

from drivers.convention import Correction
from drivers.sim import StationConvention
from station.sessions.errors import BadPlan, UnknownPlan
from station.sessions.plans import list_plans, load_plan
from station.targets import (
    build_write_plan,
    correction_from_record,
    fit_models,
    read_back_matches,
    review_checks,
    verify_checks,
)


def test_shipped_plans():
    plans = list_plans()
    assert {"default", "cube6"} <= set(plans)
    d = plans["default"]
    assert d.guided and d.poses == 24 and d.hold_s > 0 and d.min_separation_deg == 20
    cube = plans["cube6"]
    assert not cube.guided and cube.targets.shape == (6, 3)
    np.testing.assert_allclose(np.abs(cube.targets).sum(axis=0), [2, 2, 2])  # ± each axis
    assert d.with_overrides(poses=10, warmup_s=5).poses == 10


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("poses = 0", "poses"),
        ("hold_s = -1", "hold_s"),
        ("targets = [[0, 0, 0]]", "zero length"),
        ("targets = [[1, 2]]", "targets"),
        ("poses = [", "TOML"),
    ],
)
def test_bad_plans_are_refused_with_the_reason(tmp_path, text, message):
    (tmp_path / "bad.toml").write_text(text)
    with pytest.raises(BadPlan, match=message):
        load_plan("bad", tmp_path)


def test_unknown_plan_names_the_known_ones(tmp_path):
    (tmp_path / "one.toml").write_text("poses = 3")
    with pytest.raises(UnknownPlan) as exc:
        load_plan("two", tmp_path)
    assert "one" in exc.value.hint
    with pytest.raises(UnknownPlan):
        load_plan("../etc/passwd", tmp_path)


def _record(matrix, offset, gmatrix=None, goffset=(0.0, 0.0, 0.0), **extra):
    gmatrix = np.eye(3) if gmatrix is None else gmatrix
    return {
        "accelerometer": {
            "matrix": np.asarray(matrix).tolist(),
            "offset": list(offset),
            "scale": np.diag(matrix).tolist(),
            "residual_rms": 0.01,
        },
        "gyroscope": {
            "matrix": np.asarray(gmatrix).tolist(),
            "offset": list(goffset),
            "residual_rms": 0.003,
        },
        **extra,
    }


def test_write_plan_old_to_new_in_convention_order():
    conv = StationConvention()
    current = conv.defaults()
    m = np.array([[1.01, 0.002, -0.001], [0, 0.99, 0.003], [0, 0, 1.02]])
    rec = _record(m, [0.1, -0.2, 0.3], goffset=[0.01, 0.0, -0.01])
    plan = build_write_plan(conv, rec, current.__getitem__)
    names = [c.name for c in plan.changes]
    assert names[: len(conv.param_names())] == conv.param_names()
    by = {c.name: c for c in plan.changes}
    assert by["ACC_M11"].old == 1.0 and by["ACC_M11"].new == pytest.approx(1.01)
    assert by["ACC_M12"].new == pytest.approx(0.002)
    assert by["ACC_OFF_Y"].new == pytest.approx(-0.2) and by["GYR_OFF_Z"].new == pytest.approx(
        -0.01
    )
    assert not plan.out_of_range
    # the convention round-trips the record's correction
    corr = conv.correction(plan.params())
    np.testing.assert_allclose(corr.accel_matrix, m)


def test_write_plan_flags_values_the_device_cannot_hold():
    conv = ScaleBiasConvention()
    rec = _record(np.diag([1.5, 1.0, 1.0]), [4.0, 0, 0])
    plan = build_write_plan(conv, rec, conv.defaults().__getitem__)
    bad = {c.name for c in plan.out_of_range}
    assert bad == {"ACC_SCALE_X", "ACC_OFF_X"}
    checks = review_checks(rec, {}, plan)
    failed = {c["name"] for c in checks if not c["pass"]}
    assert failed == {"range:ACC_SCALE_X", "range:ACC_OFF_X"}


def test_review_checks_against_profile_limits():
    rec = _record(np.diag([1.2, 1.0, 1.0]), [0.5, 0, 0], goffset=[0.6, 0, 0])
    rec["quality"] = {"flags": [{"code": "x", "severity": "warning", "message": "m"}]}
    limits = {
        "accel_residual_rms_max": 0.03,
        "gyro_residual_rms_max": 0.001,
        "accel_scale_max_dev": 0.1,
        "accel_offset_max": 3.5,
        "gyro_offset_max": 0.5,
    }
    checks = {c["name"]: c for c in review_checks(rec, limits)}
    assert checks["accel_residual_rms_max"]["pass"]
    assert not checks["gyro_residual_rms_max"]["pass"]
    assert not checks["accel_scale_max_dev"]["pass"]
    assert checks["accel_scale_max_dev"]["value"] == pytest.approx(0.2)
    assert checks["accel_offset_max"]["pass"] and not checks["gyro_offset_max"]["pass"]
    assert checks["quality_errors"]["pass"]
    rec["quality"]["flags"].append({"code": "y", "severity": "error", "message": "bad"})
    assert not {c["name"]: c for c in review_checks(rec, {})}["quality_errors"]["pass"]


def test_fit_models_follow_the_convention():
    assert fit_models(None) == ("full", "full")
    assert fit_models(StationConvention()) == ("full", "full")
    assert fit_models(ScaleBiasConvention()) == ("scale_bias", "bias")


def test_correction_from_record_refuses_nonsense():
    from station.targets import TargetError

    with pytest.raises(TargetError):
        correction_from_record({"accelerometer": {}})
    rec = _record(np.eye(3), [np.nan, 0, 0])
    with pytest.raises(TargetError):
        correction_from_record(rec)
    assert isinstance(correction_from_record(_record(np.eye(3), [0, 0, 0])), Correction)


def test_read_back_tolerates_float32_only():
    assert read_back_matches(0.1, float(np.float32(0.1)))
    assert not read_back_matches(0.1, 0.1001)


def test_verify_checks():
    rng = np.random.default_rng(0)
    acc = np.tile([0.0, 0.0, 9.80665], (200, 1)) + rng.normal(0, 0.01, (200, 3))
    gyr = rng.normal(0, 0.002, (200, 3))
    ok = verify_checks(acc, gyr, 9.80665)
    assert ok["ok"] and abs(ok["accel_norm_error"]) < 0.005
    bad = verify_checks(acc * 1.02, gyr, 9.80665)
    assert not bad["ok"] and "failed" in bad["message"]
    spinning = verify_checks(acc, gyr + 0.05, 9.80665, {"verify_gyro_max": 0.02})
    assert not spinning["ok"]


def test_gyro_limit_of_an_offsets_only_device_checks_the_data_not_the_device():
    stored = _record(np.eye(3), [0, 0, 0])
    stored["gyroscope"]["residual_rms"] = 0.05  # bias-only: the gyro scale error shows here
    full = _record(np.eye(3), [0, 0, 0])
    full["gyroscope"]["residual_rms"] = 0.002
    lim = {"gyro_residual_rms_max": 0.02}
    by = {c["name"]: c for c in review_checks(stored, lim, full=full, gyro_model="bias")}
    assert by["gyro_residual_rms_max"]["pass"] and by["gyro_residual_rms_max"]["value"] == 0.002
    by = {c["name"]: c for c in review_checks(stored, lim, full=full, gyro_model="scale_bias")}
    assert not by["gyro_residual_rms_max"]["pass"]
