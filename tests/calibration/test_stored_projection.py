"""The values written to a device storing a nested model: the projection of the full fit
(station.stored_projection) — nested models, their 1σ, residuals, and when it refits."""

from __future__ import annotations

import copy
import functools
import json

import numpy as np
import pytest
from cal_helpers import sim

from station import stored_projection as sp
from station.calibration import FitOptions, calibrate

G = 9.80665


@functools.lru_cache(maxsize=4)
def _fits(seed: int = 3) -> tuple[dict, dict]:
    """(full, restricted) records of one simulated session (misalignment up to ~2.5 %)."""
    r = sim(seed, poses=20, init_still_s=20.0)

    def fit(a: str, g: str) -> dict:
        opts = FitOptions(accel_model=a, gyro_model=g)
        return calibrate(r.t, r.accel, r.gyro, init_s=20.0, options=opts).to_record()

    return fit("full", "full"), fit("scale_bias", "bias")


def _values(full: dict, target=("scale_bias", "bias"), policy="projection", refit=None):
    r = sim(3, poses=20, init_still_s=20.0)

    def no_refit() -> dict:
        raise AssertionError("the projection must not refit")

    return sp.stored_values(
        full, target, policy, refit or no_refit, t=r.t, accel=r.accel, gyro=r.gyro, gravity=G
    )


def test_nested_models_keep_what_the_device_stores_with_the_full_fits_std():
    full, _ = _fits()
    acc, gyr = full["accelerometer"], full["gyroscope"]
    p = sp.project_part(acc, "scale_bias", "accelerometer")
    assert p["misalignment"] == [0.0, 0.0, 0.0] and p["model"] == "scale_bias"
    # the scale written is the diagonal of the full correction matrix (Ta has a unit diagonal)
    assert np.allclose(p["scale"], np.diag(np.asarray(acc["matrix"])), rtol=0, atol=1e-15)
    assert np.allclose(p["matrix"], np.diag(acc["scale"]))
    assert p["offset"] == acc["offset"] and p["bias"] == acc["bias"]
    assert p["std"]["scale"] == acc["std"]["scale"] and p["std"]["bias"] == acc["std"]["bias"]
    # what the device does not store has no 1σ: null, with a held marker saying why
    assert p["std"]["misalignment"] == [None] * 3 and "residual_rms" not in p
    assert set(p["held"]) == {"misalignment"}
    assert p["held"]["misalignment"]["a_zx"] == {
        "value": 0.0,
        "why": "not stored by the device (model scale_bias)",
        "by": "stored_model",
    }
    g = sp.project_part(gyr, "bias", "gyroscope")
    assert g["misalignment"] == [0.0] * 6 and g["scale"] == [1.0] * 3  # SI: nominal scale 1
    assert g["offset"] == gyr["offset"] and g["std"]["bias"] == gyr["std"]["bias"]
    assert g["std"]["scale"] == [None] * 3 and np.allclose(g["matrix"], np.eye(3))
    assert g["held"]["scale"]["s_y"]["value"] == 1.0 and len(g["held"]["misalignment"]) == 6
    o = sp.project_part(acc, "bias", "accelerometer")
    assert o["scale"] == [1.0] * 3 and o["offset"] == acc["offset"]
    n = sp.project_part(acc, "none", "accelerometer")
    assert n["offset"] == [0.0] * 3 and n["std"]["bias"] == [None] * 3
    assert set(n["held"]) == {"misalignment", "scale", "bias"}
    json.dumps(n, allow_nan=False)  # strict JSON: null, never NaN
    assert sp.project_part(acc, "full", "accelerometer") == acc
    with pytest.raises(ValueError):
        sp.project_part(acc, "diagonal", "accelerometer")


def test_counts_keep_the_mean_scale_when_offsets_only_are_stored():
    part = {"scale": [0.002, 0.0021, 0.0019], "bias": [1.0, 2.0, 3.0], "misalignment": [0] * 6}
    g = sp.project_part(part, "bias", "gyroscope")
    assert g["scale"] == pytest.approx([0.002] * 3) and g["offset"] == [-1.0, -2.0, -3.0]


def test_residuals_are_the_engines_for_the_same_values():
    # the residual functions reproduce the engine's on its own values: so the projection's
    # residuals (the same functions on other values) are comparable with every fit's
    full, _ = _fits()
    r = sim(3, poses=20, init_still_s=20.0)
    acc, gyr = full["accelerometer"], full["gyroscope"]
    assert sp.accel_residual_rms(full, acc, r.accel, G) == pytest.approx(
        acc["residual_rms"], rel=1e-9
    )
    assert sp.gyro_residual_rms(full, acc, gyr, r.t, r.accel, r.gyro) == pytest.approx(
        gyr["residual_rms"], rel=1e-6
    )


def test_projection_writes_the_sensors_own_offsets_and_scales():
    full, restricted = _fits()
    truth = sim(3, poses=20, init_still_s=20.0).intrinsics
    assert np.abs(truth.acc_misalignment).max() > 0.01  # a misalignment to absorb
    stored, how = _values(full)
    assert how == {
        "policy": "projection",
        "accelerometer": "projection",
        "gyroscope": "projection",
        "reasons": {},
    }
    acc = stored["accelerometer"]

    def errors(a: dict) -> tuple[float, float]:
        off = np.abs(np.asarray(a["offset"]) + truth.acc_bias).max()
        return float(off), float(np.abs(np.asarray(a["scale"]) - truth.acc_scale).max())

    off, scale = errors(acc)
    assert off < 0.003 and scale < 5e-4
    r_off, r_scale = errors(restricted["accelerometer"])
    assert r_off > 2 * off and r_scale > 2 * scale  # the refit absorbs the misalignment
    # its residual over the poses: that of the values written, not the full model's; the
    # refit minimises exactly that over the poses, so it is not larger than the projection's
    assert acc["residual_rms"] > full["accelerometer"]["residual_rms"]
    assert acc["residual_rms"] >= restricted["accelerometer"]["residual_rms"] * 0.999
    assert stored["gyroscope"]["offset"] == full["gyroscope"]["offset"]
    assert stored["gyroscope"]["residual_rms"] > 0
    assert stored["model_used"]["accelerometer"] == "scale_bias"
    assert full["accelerometer"]["misalignment"] != [0.0, 0.0, 0.0]  # the full record is intact


def test_refit_policy_and_an_undetermined_full_model_keep_the_restricted_fit():
    full, restricted = _fits()
    stored, how = _values(full, policy="refit", refit=lambda: copy.deepcopy(restricted))
    assert (how["accelerometer"], how["gyroscope"]) == ("refit", "refit")
    assert stored["accelerometer"]["offset"] == restricted["accelerometer"]["offset"]
    # a face-only plan: the full fit's accel model is scale + bias (misalignment held)
    face = copy.deepcopy(full)
    face["accelerometer"]["model"] = "scale_bias"
    face["model_used"]["accelerometer"] = "scale_bias"
    stored, how = _values(face, refit=lambda: copy.deepcopy(restricted))
    assert (how["accelerometer"], how["gyroscope"]) == ("refit", "refit")
    assert "accelerometer" in how["reasons"]["gyroscope"]  # it uses the accel's directions
    assert stored["accelerometer"] == restricted["accelerometer"]
    assert stored["gyroscope"] == restricted["gyroscope"]
    # gyro misalignment held (motions about one axis only): the gyro refits, the accel projects
    held = copy.deepcopy(full)
    held["model_used"]["held"] = [{"sensor": "gyroscope", "group": "misalignment"}]
    stored, how = _values(held, refit=lambda: copy.deepcopy(restricted))
    assert (how["accelerometer"], how["gyroscope"]) == ("projection", "refit")
    assert stored["accelerometer"]["offset"] == full["accelerometer"]["offset"]
    assert stored["gyroscope"]["offset"] == restricted["gyroscope"]["offset"]


def test_a_full_model_target_stores_the_full_fit_and_bad_policies_are_refused():
    full, _ = _fits()
    stored, how = _values(full, target=("full", "full"))
    assert stored == full and how["accelerometer"] == how["gyroscope"] == "full"
    with pytest.raises(sp.StoredValuesError, match="projection, refit"):
        _values(full, policy="best")
    assert sp.undetermined(full, "accelerometer") is None
