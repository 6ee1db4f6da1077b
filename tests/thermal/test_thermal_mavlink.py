"""A thermal session against the simulated MAVLink vehicles (IMU temperature in SCALED_IMU*):
ArduPilot end to end over HTTP — ramp, fit per IMU, INS_TCALn_* written and read back, the
reboot ENABLE needs, every value read back after it, verified at two temperatures — and
the vehicle's thermal compensation checked against the station's formula for both
firmwares."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from drivers.simulated.device import OperatorConfig
from drivers.simulated.mavlink_vehicle import MavlinkVehicle
from drivers.thermal_convention import thermal_offset
from station.api import create_app
from station.sessions import SessionManager
from station.settings import Settings
from station.storage import Store
from tests.thermal.session_support import play_chamber, write_plans

# beyond the plan's 20..32 °C: the span is met even when a loaded machine loses a little
RAMP = {
    "thermal": "ramp", "thermal_from": "20", "thermal_to": "34", "thermal_rate": "2",
    "thermal_soak": "20",
}  # fmt: skip
STILL = OperatorConfig(warmup_s=1e6)  # the vehicle rests on the chamber's floor throughout


@pytest.fixture
def api(tmp_path: Path) -> Iterator[TestClient]:
    settings = Settings(data_dir=tmp_path / "data", station_id="thermal-e2e")
    store = Store(settings.resolved_database_url)
    manager = SessionManager(settings, store, {}, plans_dir=write_plans(tmp_path / "plans"))
    with TestClient(create_app(settings, manager, store=store), base_url="http://127.0.0.1") as c:
        yield c
    manager.close(timeout=10)
    store.close()


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_ardupilot_thermal_session_end_to_end(api: TestClient) -> None:
    v = MavlinkVehicle(
        flavour="ardupilot", imus=2, rate_hz=25.0, speed=20.0, seed=12, fresh=True,
        reboot_s=1.0, operator=STILL, thermal=RAMP,
    ).start()  # fmt: skip
    try:
        device = v.device_string(profile="ardupilot") + "&msg=scaled"  # HIGHRES: baro temp
        r = api.post("/api/sessions", json={"device": device, "plan": "small-chamber"})
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        deadline = time.monotonic() + 180
        snap = {}
        while time.monotonic() < deadline:
            snap = api.get(f"/api/sessions/{sid}").json()
            if snap["state"] in ("review", "failed", "cancelled"):
                break
            time.sleep(0.2)
        assert snap["state"] == "review", (snap["error"], snap["stats"], snap["progress"])
        assert snap["progress"]["thermal"]["covered_c"] >= 10.0, snap["stats"]
        span_checks = [c for c in snap["review"]["checks"] if c["name"].endswith("thermal_span_c")]
        assert len(span_checks) == 2 and all(c["pass"] for c in span_checks)
        result = api.get(f"/api/sessions/{sid}/result").json()
        assert len(result["imus"]) == 2
        for imu in result["imus"]:  # each IMU's fit against its own truth (orders 1..3)
            k = imu["sensor"]["instance"]
            part = imu["thermal"]["gyroscope"]
            from drivers.simulated.thermal import polynomial_about

            truth = polynomial_about(v.thermals[k].truth.gyro_coef, part["reference_c"])
            coef, std = np.asarray(part["coefficients"]), np.asarray(part["std"])
            assert np.all(np.abs(coef[:, 1] - truth[:, 1]) < 5 * std[:, 1] + 2e-6), k
        assert {"INS_TCAL1_ENABLE", "INS_TCAL2_ACC3_Z"} <= set(result["params"])
        # force: under load a bin may miss its still seconds (the review says so)
        r = api.post(f"/api/sessions/{sid}/write", json={"confirm": True, "force": True})
        assert r.status_code == 202, r.text
        snap = play_chamber(lambda: api.get(f"/api/sessions/{sid}").json(), v, {"done", "failed"})
        assert snap["state"] == "done", snap["error"]
        verify = snap["verify"]
        assert verify["reboot"]["ok"] and verify["reboot"]["read_back"] == len(result["params"])
        assert verify["ok"] and len(verify["imus"]) == 2
        for name, value in result["params"].items():
            held = v.saved[name]
            assert abs(held - value) <= 1e-6 * max(1.0, abs(value)), name
        rows = api.get(f"/api/calibrations?session={sid}").json()
        assert {r["outcome"] for r in rows} == {"verified"}
    finally:
        v.stop()


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_px4_thermal_session_end_to_end(api: TestClient) -> None:
    """PX4: TC_A{slot}_* / TC_G{slot}_* with the sensors' ids, TC_A_ENABLE / TC_G_ENABLE
    written once and last, applied at once (no reboot), verified at two temperatures."""
    v = MavlinkVehicle(
        flavour="px4", imus=2, rate_hz=25.0, speed=20.0, seed=13, fresh=True,
        operator=STILL, thermal=RAMP,
    ).start()  # fmt: skip
    try:
        device = v.device_string(profile="px4") + "&msg=scaled"
        device += "&accel_id=" + ",".join(map(str, v.detected_acc))
        device += "&gyro_id=" + ",".join(map(str, v.detected_gyro))
        r = api.post("/api/sessions", json={"device": device, "plan": "small-chamber"})
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        deadline = time.monotonic() + 180
        snap = {}
        while time.monotonic() < deadline:
            snap = api.get(f"/api/sessions/{sid}").json()
            if snap["state"] in ("review", "failed", "cancelled"):
                break
            time.sleep(0.2)
        assert snap["state"] == "review", (snap["error"], snap["stats"])
        result = api.get(f"/api/sessions/{sid}/result").json()
        params = result["params"]
        for k in (0, 1):
            assert params[f"TC_A{k}_ID"] == v.detected_acc[k]
            assert params[f"TC_G{k}_ID"] == v.detected_gyro[k]
            assert params[f"TC_A{k}_X0_0"] == 0.0  # PX4 normalises the accel at TREF
        r = api.post(f"/api/sessions/{sid}/write", json={"confirm": True, "force": True})
        assert r.status_code == 202, r.text
        snap = play_chamber(lambda: api.get(f"/api/sessions/{sid}").json(), v, {"done", "failed"})
        assert snap["state"] == "done", snap["error"]
        names = [w["name"] for w in snap["write"]["writes"]]
        assert names[-2:] == ["TC_A_ENABLE", "TC_G_ENABLE"] and names.count("TC_A_ENABLE") == 1
        assert snap["verify"]["ok"] and "reboot" not in snap["verify"]
        for name, value in params.items():
            assert abs(v.saved[name] - value) <= 1e-6 * max(1.0, abs(value)), name
    finally:
        v.stop()


def test_a_thermal_plan_on_highres_only_is_refused_with_what_to_change(api: TestClient) -> None:
    """``msg=highres`` cannot carry the IMU temperature: refused at connect, typed, with
    the option to use (without ``msg=`` the driver picks SCALED_IMU/RAW_IMU itself:
    tests/thermal/test_thermal_resume.py, tests/cli/test_simulate_mavlink_thermal.py)."""
    v = MavlinkVehicle(flavour="ardupilot", imus=1, speed=5.0, operator=STILL, thermal=RAMP)
    v.start()
    try:
        device = v.device_string(profile="ardupilot") + "&msg=highres"
        sid = api.post("/api/sessions", json={"device": device, "plan": "small-chamber"}).json()[
            "id"
        ]
        deadline = time.monotonic() + 30
        snap = api.get(f"/api/sessions/{sid}").json()
        while snap["state"] != "failed" and time.monotonic() < deadline:
            time.sleep(0.1)
            snap = api.get(f"/api/sessions/{sid}").json()
        err = snap["error"]
        assert snap["state"] == "failed" and err["code"] == "bad_device_string", err
        assert "barometer" in err["message"] and "msg=scaled" in err["hint"]
    finally:
        v.stop()


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_the_vehicles_thermal_compensation_is_the_stations_formula(flavour: str) -> None:
    """Written independently of drivers/thermal_convention.py: they must agree."""
    v = MavlinkVehicle(flavour=flavour, imus=2, thermal=RAMP)
    params = {}
    if flavour == "ardupilot":
        params = {"INS_TCAL2_ENABLE": 1.0, "INS_TCAL2_TMIN": 5.0, "INS_TCAL2_TMAX": 45.0}
        params |= {"INS_TCAL2_ACC1_X": 2500.0, "INS_TCAL2_ACC2_Y": -40.0, "INS_TCAL2_GYR3_Z": 0.3}
        params |= {"INS_GYR2_CALTEMP": 25.0}
        slot = 2
    else:
        params = {"TC_A_ENABLE": 1.0, "TC_G_ENABLE": 1.0, "TC_A1_ID": float(v.detected_acc[1])}
        params |= {"TC_G1_ID": float(v.detected_gyro[1]), "TC_A1_TREF": 30.0, "TC_A1_TMIN": 5.0}
        params |= {"TC_A1_TMAX": 45.0, "TC_A1_X1_0": 3e-3, "TC_G1_X0_2": 0.01, "TC_G1_TMAX": 45.0}
        params |= {"TC_G1_X2_1": 1e-6, "TC_G1_TREF": 25.0, "TC_G1_TMIN": 0.0}
        slot = 1
    for name, value in params.items():
        v.params[name][0] = value
    full = {k: x[0] for k, x in v.params.items()}
    temp = np.array([0.0, 10.0, 30.0, 50.0])
    for sensor in ("accelerometer", "gyroscope"):
        cal = full.get("INS_GYR2_CALTEMP") if sensor == "gyroscope" else None
        want = thermal_offset(flavour, full, slot, sensor, temp, cal_temp=cal)
        got = v.thermal_correction(1, sensor, temp)
        assert np.allclose(got, want, rtol=1e-9, atol=1e-12), (sensor, got, want)
        assert np.any(got != 0.0)
    assert not np.any(v.thermal_correction(0, "accelerometer", temp))  # IMU 1: not enabled/slot
