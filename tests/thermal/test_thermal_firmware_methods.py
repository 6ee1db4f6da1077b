"""The firmwares' on-board methods replayed, and the simulated thermal devices."""

from __future__ import annotations

import time

import numpy as np
import pytest

from drivers.simulated.thermal import TemperatureProfile, truth_offset_relative
from station.calibration.thermal import ThermalSpanError
from station.calibration.thermal_onboard import ardupilot_learn, px4_onboard_fit
from station.calibration.thermal_plan import ThermalPlan, thermal_progress
from tests.thermal.conftest import session


def _cat(sim):
    return {k: np.concatenate([s[k] for s in sim.segments]) for k in ("t", "accel", "gyro", "temp")}


def test_ardupilot_learning_bins_and_finishes(one_pose):
    sim, _, _ = one_pose
    d = _cat(sim)
    res = ardupilot_learn(d["t"], d["accel"], d["gyro"], d["temp"], tmax=45.0)
    assert res["finished"] and res["span_met"]
    assert res["reference"] == 35.0
    # bins close every 0.5 °C of filtered rise: about (45 - start) / 0.5 of them
    assert abs(res["bins"] - (res["tmax"] - res["tmin"]) / 0.5) <= 3
    assert res["tmax"] >= 45.0 and res["tmin"] < 2.0
    ap = res["gyroscope"]
    assert ap.coef[:, 0].tolist() == [0.0, 0.0, 0.0]  # no constant stored
    grid = np.linspace(res["tmin"], res["tmax"], 20)
    truth = truth_offset_relative(sim.truth, "gyroscope", grid, 25.0)
    err = truth - ap.relative(grid, 25.0)
    assert np.sqrt(np.mean(err**2)) < 0.2 * np.sqrt(np.mean(truth**2))
    old = ardupilot_learn(d["t"], d["accel"], d["gyro"], d["temp"], tmax=45.0, version="original")
    assert old["reference"] == pytest.approx(0.5 * (45.0 + old["tmin"]))


def test_ardupilot_learning_does_not_finish_without_the_span():
    sim = session(seed=2, poses=1, profile=TemperatureProfile(start=20.0, end=28.0, rate=1.0))
    d = _cat(sim)
    res = ardupilot_learn(d["t"], d["accel"], d["gyro"], d["temp"], tmax=60.0)
    assert not res["finished"] and not res["span_met"]  # 8 °C < TEMP_RANGE_MIN 10 °C


def test_px4_onboard_rules(one_pose):
    sim, _, _ = one_pose
    d = _cat(sim)
    res = px4_onboard_fit(d["t"], d["accel"], d["gyro"], d["temp"])
    assert res["finished"]
    assert res["reference"] == pytest.approx(res["tmin"] + 12.0)  # low + SYS_CAL_TDEL / 2
    assert res["tmax"] - res["tmin"] > 24.0
    assert res["accelerometer"].coef[:, 0].tolist() == [0.0, 0.0, 0.0]
    assert np.any(res["gyroscope"].coef[:, 0] != 0.0)
    warm = session(seed=2, poses=1, profile=TemperatureProfile(start=20.0, end=50.0, rate=2.0))
    w = _cat(warm)
    with pytest.raises(ThermalSpanError, match="SYS_CAL_TMAX"):
        px4_onboard_fit(w["t"], w["accel"], w["gyro"], w["temp"])


def test_selfheat_profile_and_progress():
    prof = TemperatureProfile(kind="selfheat", start=15.0, end=40.0, tau_s=300.0)
    t = np.array([0.0, 300.0, 6000.0])
    np.testing.assert_allclose(
        prof.true_temperature(t), [15.0, 15 + 25 * (1 - np.exp(-1)), 40.0], atol=1e-3
    )
    with pytest.raises(ValueError):
        TemperatureProfile(kind="oven")
    plan = ThermalPlan.from_dict(
        {
            "mode": "chamber",
            "t_start_c": 0.0,
            "t_end_c": 20.0,
            "min_span_c": 15.0,
            "bin_c": 2.0,
            "bin_min_s": 5.0,
        }
    )
    temp = np.linspace(0, 20, 2001)
    still = np.ones_like(temp, bool)
    full = thermal_progress(temp, still, 10.0, plan)
    assert full["ready"] and full["bins_filled"] == full["bins_total"] == 10
    half = thermal_progress(temp[:1000], still[:1000], 10.0, plan)
    assert not half["ready"] and 0.4 < half["fraction"] < 0.7
    moving = thermal_progress(temp, np.zeros_like(still), 10.0, plan)
    assert moving["covered_c"] == 0.0 and moving["fraction"] == 0.0


def test_plans_parse_and_bad_fields_are_refused(repo_root):
    import tomllib

    from station.calibration.errors import InvalidInputError

    for name in ("thermal-chamber", "thermal-selfheat"):
        data = tomllib.loads((repo_root / "configs" / "plans" / f"{name}.toml").read_text())
        plan = ThermalPlan.from_dict(data["thermal"])
        assert plan.min_span_c >= 15.0
    with pytest.raises(InvalidInputError, match="unknown"):
        ThermalPlan.from_dict({"mode": "chamber", "ramp": 1})
    with pytest.raises(InvalidInputError, match="shorter"):
        ThermalPlan.from_dict({"mode": "chamber", "t_start_c": 20, "t_end_c": 25})


def test_sim_device_streams_temperature_and_thermal_truth():
    from drivers.registry import open_driver

    d = open_driver("sim:?thermal=ramp&speed=400&thermal_rate=30&thermal_soak=1&seed=5&warmup=300")
    d.open()
    d.start(50)
    batches = []
    t_end = time.monotonic() + 2.0
    while time.monotonic() < t_end:
        b = d.read(0.2)
        if b is not None:
            batches.append(b)
        if batches and batches[-1].t[-1] > 90.0:
            break
    d.close()
    temp = np.concatenate([b.temp for b in batches])
    t = np.concatenate([b.t for b in batches])
    assert t[-1] > 60.0
    assert temp[0] == pytest.approx(5.0, abs=0.1) and temp[-1] > 30.0  # 30 °C/min from 5 °C
    truth = d.thermal.truth
    gyro = np.concatenate([b.gyro for b in batches])
    # the device is still at first: its gyro follows the known offset curve
    early, late = t < 1.0, (t > 60.0)
    change = gyro[late].mean(axis=0) - gyro[early].mean(axis=0)
    want = truth.gyro_offset(np.array([temp[late].mean()])) - truth.gyro_offset(
        np.array([temp[early].mean()])
    )
    np.testing.assert_allclose(change, want[0], atol=3e-3)
    plain = open_driver("sim:?seed=5")
    plain.open()
    assert plain.thermal is None
    plain.close()
