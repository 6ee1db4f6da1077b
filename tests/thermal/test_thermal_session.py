"""A whole thermal session on the simulated device, over the in-process HTTP API and the
Python API: progress of the ramp, the fit against the sim's truth, write with read-back,
rollback of every IMU when one parameter is refused, verify at two temperatures, the
thermal exports; and the refusals (no temperature, span out of reach, plateau)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from drivers.base import SampleBatch
from drivers.device_string import parse_device_string
from drivers.sim import SimDriver
from drivers.thermal_convention import thermal_offset
from station.api import create_app
from station.sessions import CreateSession, SessionManager
from station.settings import Settings
from station.storage import Store
from tests.thermal.session_support import (
    SIM_FAST,
    SIM_RAMP,
    SIM_RAMP_SLOW,
    KeepDrivers,
    expected_coefficients,
    play_chamber,
    write_plans,
)

END = {"done", "failed", "cancelled"}


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    return Settings(data_dir=tmp_path / "data", station_id="thermal-test")


@pytest.fixture
def store(settings: Settings) -> Iterator[Store]:
    s = Store(settings.resolved_database_url)
    yield s
    s.close()


@pytest.fixture
def plans(tmp_path: Path) -> Path:
    return write_plans(tmp_path / "plans")


@pytest.fixture
def drivers() -> KeepDrivers:
    return KeepDrivers()


@pytest.fixture
def manager(settings, store, plans, drivers) -> Iterator[SessionManager]:
    m = SessionManager(settings, store, {}, plans_dir=plans, driver_factory=drivers)
    yield m
    m.close(timeout=10)


@pytest.fixture
def client(settings, store, manager) -> Iterator[TestClient]:
    with TestClient(create_app(settings, manager, store=store), base_url="http://127.0.0.1") as c:
        yield c


def _until(client: TestClient, sid: str, states: set[str], timeout: float = 90.0) -> dict:
    deadline = time.monotonic() + timeout
    snap: dict = {}
    while time.monotonic() < deadline:
        snap = client.get(f"/api/sessions/{sid}").json()
        if snap["state"] in states or snap["state"] in END:
            return snap
        time.sleep(0.05)
    raise AssertionError(f"{sid} stuck in {snap.get('state')}: {snap.get('error')}")


# ------------------------------------------------------------------ the whole session
@pytest.mark.slow
def test_thermal_session_over_the_api(client: TestClient, drivers: KeepDrivers) -> None:
    device = f"sim:?{SIM_RAMP}&{SIM_FAST}&imus=2&seed=3"
    r = client.post("/api/sessions", json={"device": device, "plan": "small-chamber"})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    # progress while the chamber ramps: temperature rises, span and bins grow
    seen: list[dict] = []
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        snap = client.get(f"/api/sessions/{sid}").json()
        th = snap["progress"].get("thermal")
        if snap["state"] == "collecting" and th:
            seen.append(th)
        if snap["state"] in {"review"} | END:
            break
        time.sleep(0.2)
    assert snap["state"] == "review", snap["error"]
    assert len(seen) >= 3
    temps = [p["temp_c"] for p in seen if p["temp_c"] is not None]
    assert temps[-1] > temps[0] + 3.0
    covered = [p["covered_c"] for p in seen]
    assert covered == sorted(covered) and covered[-1] > covered[0]
    final = snap["progress"]["thermal"]
    assert final["ready"] is True and final["covered_c"] >= 10.0
    assert final["span_needed_c"] == 10.0 and final["bin_c"] == 1.0 and final["bin_min_s"] == 5.0
    assert final["bins_total"] == 12 and final["bins_filled"] >= 11
    assert len(final["bins"]) == 12 and final["still_fraction"] > 0.95
    assert [i["instance"] for i in final["imus"]] == [0, 1]
    # the review: span, bins, params checks per IMU; the order statement; the offsets to redo
    review = snap["review"]
    assert review["pass"] is True and review["writable"] is True
    names = {c["name"] for c in review["checks"]}
    assert {"IMU 1: thermal_span_c", "IMU 2: thermal_bins", "IMU 2: thermal_params"} <= names
    assert "ArduPilot applies the thermal correction first" in review["thermal"]["order"]
    assert [x["instance"] for x in review["thermal"]["redo"]] == [0, 1]
    written = {p["name"] for p in review["params"]}
    assert {"INS_TCAL1_ENABLE", "INS_TCAL2_GYR3_Z", "INS_TCAL2_TMAX"} <= written
    # the fit against the sim's truth: every coefficient of order 1..3 within 5 sigma
    result = client.get(f"/api/sessions/{sid}/result").json()
    drv = drivers.last
    z_max = 0.0
    for imu in result["imus"]:
        th = imu["thermal"]
        k = imu["sensor"]["instance"]
        for sensor in ("accelerometer", "gyroscope"):
            part = th[sensor]
            ref = part["reference_c"]
            coef = np.asarray(part["coefficients"])
            std = np.asarray(part["std"])
            truth = expected_coefficients(drv, k, sensor, ref)
            z = np.abs(coef[:, 1:] - truth[:, 1:]) / std[:, 1:]
            z_max = max(z_max, float(z.max()))
            assert np.all(z < 5.0), (k, sensor, z)
            # the board's two IMUs (one part) share one drift intensity (no product is
            # named here: a product's drift floor is tested in tests/service/test_products)
            assert part["drift_pooled_records"] == 2
            plot = part["plot"]
            assert len(plot["grid_temp"]) == len(plot["curve"]) == len(plot["band"])
            assert len(plot["temp"]) == len(plot["raw"]) == len(plot["corrected"]) > 50
    print(f"largest |fit - truth| / sigma over both IMUs, orders 1..3: {z_max:.2f}")
    # write: every value read back on the device, ENABLE last
    r = client.post(f"/api/sessions/{sid}/write", json={"confirm": True})
    assert r.status_code == 202, r.text
    snap = play_chamber(lambda: client.get(f"/api/sessions/{sid}").json(), drv, END)
    assert snap["state"] == "done", snap["error"]
    writes = snap["write"]["writes"]
    assert all(w["ok"] for w in writes) and len(writes) == len(result["params"]) == 42
    assert [w["name"] for w in writes][-2:] == ["INS_TCAL1_ENABLE", "INS_TCAL2_ENABLE"]
    held = {k: v for fw in drv.firmwares for k, v in fw.saved.items()}
    for name, value in result["params"].items():
        assert abs(held[name] - value) <= 1e-6 * max(1.0, abs(value)), name
    # verify: two temperatures inside the fitted range, the corrected output agrees
    verify = snap["verify"]
    assert verify["ok"] is True and verify["kind"] == "thermal"
    t_lo, t_hi = sorted(verify["temps"])
    assert t_hi - t_lo > 3.0
    fit_range = result["thermal"]["temperature"]
    assert fit_range["min"] <= t_lo and t_hi <= fit_range["max"]
    assert len(verify["imus"]) == 2 and all(i["ok"] for i in verify["imus"])
    # the stored records: one per IMU with its thermal part and outcome verified
    rows = client.get(f"/api/calibrations?session={sid}").json()
    assert len(rows) == 2
    cid = rows[0]["id"]
    row = client.get(f"/api/calibrations/{cid}").json()
    assert row["record"]["thermal"]["schema"] == "station.thermal/1"
    assert row["outcome"] == "verified"
    # the exports, parsed back
    parm = client.get(f"/api/calibrations/{cid}/export?format=thermal-ardupilot")
    assert parm.status_code == 200 and parm.headers["x-calibration-outcome"] == "verified"
    values = dict(
        line.split(",") for line in parm.text.splitlines() if line and not line.startswith("#")
    )
    inst = row["record"]["sensor"]["instance"]
    own = {k: v for k, v in result["params"].items() if k.startswith(f"INS_TCAL{inst + 1}_")}
    assert set(values) == set(own)
    for name, value in own.items():
        assert abs(float(values[name]) - value) <= 1e-6 * max(1.0, abs(value))
    px4 = client.get(f"/api/calibrations/{cid}/export?format=thermal-px4")
    assert px4.status_code == 200
    rows_px4 = [ln.split("\t") for ln in px4.text.splitlines() if ln and not ln.startswith("#")]
    by_name = {r[2]: (float(r[3]), int(r[4])) for r in rows_px4}
    assert by_name[f"TC_A{inst}_ID"][1] == 6 and by_name[f"TC_A{inst}_X1_0"][1] == 9
    assert by_name[f"TC_A{inst}_X0_0"][0] == 0.0  # PX4 normalises the accel at TREF
    svg = client.get(f"/api/calibrations/{cid}/export?format=thermal-svg&sensor=accelerometer")
    assert svg.status_code == 200 and svg.headers["content-type"].startswith("image/svg+xml")
    assert svg.text.startswith("<svg") and "polyline" in svg.text


def test_thermal_formats_of_a_non_thermal_record_are_a_conflict(store, client) -> None:
    store.create_session("s-x", None, "", "", "sim:", "default", "")
    cid = store.save_calibration("s-x", "DUT", {"schema": "station.calibration/1"})
    r = client.get(f"/api/calibrations/{cid}/export?format=thermal-ardupilot")
    assert r.status_code == 409
    assert r.json()["error"]["code"] == "not_thermal" and r.json()["error"]["hint"]
    assert client.get("/api/calibrations/999999/export?format=thermal-svg").status_code == 404


# ------------------------------------------------------------------------- rollback
@pytest.mark.slow
def test_a_refused_thermal_param_rolls_back_every_imu(manager, drivers) -> None:
    device = f"sim:?{SIM_RAMP}&{SIM_FAST}&imus=2&seed=5&refuse=INS_TCAL2_ACC1_Y"
    s = manager.create(CreateSession(device=device, plan="small-chamber"))
    assert s.wait_for({"review"}, 90), s.snapshot()["error"]
    manager.write(s.id, confirm=True)
    assert s.wait_for({"failed"}, 60)
    snap = s.snapshot()
    assert snap["error"]["code"] == "write_refused"
    assert snap["write"]["rolled_back"] is True
    restored = {r["name"] for r in snap["write"]["rollback"]}
    assert "INS_TCAL1_ACC1_X" in restored and "INS_TCAL2_TMIN" in restored
    assert all(r["ok"] for r in snap["write"]["rollback"])
    assert not any(w["name"].endswith("_ENABLE") for w in snap["write"]["writes"])
    drv = drivers.last
    for fw in drv.firmwares:
        assert all(fw.params[n] == 0.0 for n in fw.thermal_names)  # the old values are back
    rows = manager.store.list_calibrations(session_id=s.id)
    assert {r["outcome"] for r in rows} == {"rolled_back"}


# ----------------------------------------------------------- poses at temperatures
@pytest.mark.slow
def test_faces_at_each_pose_temperature_give_scale_over_temperature(manager) -> None:
    # speed 20, not 50: a station slowed late in a long run loses fewer device seconds of
    # each pose temperature's window per wall second it lags
    device = f"sim:?{SIM_RAMP_SLOW}&speed=20&rate=50&scripted=0&seed=8&move=1.5"
    s = manager.create(CreateSession(device=device, plan="small-chamber-faces"))
    prompts: list[dict] = []
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and s.state not in {"review"} | END:
        p = s.snapshot()["prompt"] or {}
        if p.get("temperature_c") is not None and (not prompts or prompts[-1] != p):
            prompts.append(p)
        time.sleep(0.05)
    snap = s.snapshot()
    assert snap["state"] == "review", snap["error"]
    rounds = snap["progress"]["thermal"]["pose_rounds"]
    assert [r["temp_c"] for r in rounds] == [22.0, 28.0]
    assert all(r["state"] == "done" and r["faces_done"] == 6 for r in rounds), rounds
    assert {p["temperature_c"] for p in prompts} == {22.0, 28.0}
    assert snap["progress"]["poses_done"] == 12
    th = s.result()["thermal"]
    assert all(th["accelerometer"]["scale_observable"])
    assert all(v is not None for v in th["accelerometer"]["scale_tc_per_c"])


# ---------------------------------------------------------------------- refusals
class _NoTemperature(SimDriver):
    """The sim without a temperature channel (as HIGHRES_IMU without its field)."""

    def _read_batches(self, rate_hz):
        for b in super()._read_batches(rate_hz):
            yield SampleBatch(b.t, b.accel, b.gyro, None, b.imu)


def test_a_device_without_temperature_is_refused(settings, store, plans) -> None:
    def factory(text: str):
        return _NoTemperature(parse_device_string(text))

    m = SessionManager(settings, store, {}, plans_dir=plans, driver_factory=factory)
    try:
        s = m.create(CreateSession(device=f"sim:?{SIM_FAST}", plan="small-chamber", warmup_s=3))
        assert s.wait_for({"failed"}, 60)
        err = s.snapshot()["error"]
        assert err["code"] == "no_temperature" and "temperature" in err["message"]
        assert err["hint"]
    finally:
        m.close(timeout=10)


def test_a_span_out_of_reach_is_announced_then_refused(manager) -> None:
    # the chamber ramps 0.5 °C/min: 1 °C in the plan's 2 minutes, 10 °C needed
    device = f"sim:?thermal=ramp&thermal_from=20&thermal_to=40&thermal_rate=0.5&thermal_soak=5&{SIM_FAST}"
    s = manager.create(CreateSession(device=device, plan="small-chamber-short", warmup_s=3))
    assert s.wait_for({"failed"}, 60)
    snap = s.snapshot()
    assert snap["error"]["code"] == "thermal_span_not_reached"
    assert "of the 10 °C" in snap["error"]["message"]
    assert (snap["prompt"] or {}).get("notice", {}).get("reason") == "span_not_reachable"


def test_a_self_heating_plateau_short_of_the_span_is_refused(manager) -> None:
    device = f"sim:?thermal=selfheat&thermal_from=20&thermal_to=24&thermal_tau=40&{SIM_FAST}"
    s = manager.create(CreateSession(device=device, plan="small-selfheat", warmup_s=3))
    assert s.wait_for({"failed"}, 60)
    err = s.snapshot()["error"]
    assert err["code"] == "thermal_plateau" and "cool the board" in err["hint"]


def test_the_shipped_thermal_plans_start_sessions_and_report_progress(settings, store) -> None:
    m = SessionManager(settings, store, {})
    try:
        for plan, sim in (("thermal-chamber", "ramp"), ("thermal-selfheat", "selfheat")):
            s = m.create(
                CreateSession(device=f"sim:?thermal={sim}&{SIM_FAST}", plan=plan, warmup_s=3)
            )
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and not s.snapshot()["progress"].get("thermal"):
                time.sleep(0.05)
            th = s.snapshot()["progress"]["thermal"]
            assert th["mode"] == ("chamber" if sim == "ramp" else "selfheat")
            assert th["span_needed_c"] == (30.0 if sim == "ramp" else 15.0)
            assert th["temp_c"] is not None
            m.cancel(s.id)
            assert s.wait_for({"cancelled"}, 20)
    finally:
        m.close(timeout=10)


def test_the_sim_applies_what_it_holds_like_ardupilot() -> None:
    """The sim's thermal compensation is thermal_offset's (the same formula a driver
    un-applies), so a raw stream with it enabled is the corrected stream plus it."""
    drv = SimDriver(parse_device_string("sim:?thermal=ramp&imus=1"))
    drv.open()
    fw = drv.firmware
    params = {n: 0.0 for n in fw.thermal_names}
    params |= {"INS_TCAL1_TMIN": 0.0, "INS_TCAL1_TMAX": 60.0, "INS_TCAL1_ACC1_X": 3000.0}
    params |= {"INS_TCAL1_GYR2_Z": 5.0, "INS_TCAL1_ENABLE": 1.0}
    for n, v in params.items():
        drv.set_param(n, v)
    temp = np.array([10.0, 35.0, 50.0])
    raw = np.zeros((3, 3))
    acc, gyr = fw.output(raw, raw, temp)
    want_a = -thermal_offset("ardupilot", params, 1, "accelerometer", temp)
    want_g = -thermal_offset("ardupilot", params, 1, "gyroscope", temp)
    assert np.allclose(acc, want_a) and np.allclose(gyr, want_g)
    assert abs(acc[0, 0] - 3000e-6 * 25) < 1e-9  # 3e-3 m/s²/°C × (35 − 10)
    assert drv.thermal_firmware() == "ardupilot"
    drv.close()


def test_finish_early_fits_what_was_recorded_and_the_review_says_the_span_is_short(
    client: TestClient,
) -> None:
    device = f"sim:?{SIM_RAMP}&{SIM_FAST}&seed=9"
    sid = client.post("/api/sessions", json={"device": device, "plan": "small-chamber"}).json()[
        "id"
    ]
    _until(client, sid, {"collecting"})
    r = client.post(f"/api/sessions/{sid}/finish")  # nothing covered yet: refused, goes on
    assert r.status_code == 409 and r.json()["error"]["code"] == "thermal_span_too_small"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        th = client.get(f"/api/sessions/{sid}").json()["progress"].get("thermal") or {}
        if (th.get("covered_c") or 0) >= 4.0:
            break
        time.sleep(0.1)
    assert client.post(f"/api/sessions/{sid}/finish").status_code == 202
    snap = _until(client, sid, {"review"})
    assert snap["state"] == "review", snap["error"]
    span = next(c for c in snap["review"]["checks"] if c["name"] == "thermal_span_c")
    assert span["pass"] is False and 3.0 <= span["value"] < 10.0 and span["limit"] == 10.0
    assert snap["review"]["pass"] is False
    r = client.post(f"/api/sessions/{sid}/write", json={"confirm": True})
    assert r.status_code == 409 and r.json()["error"]["code"] == "review_failed"
    assert client.post(f"/api/sessions/{sid}/cancel").status_code == 200
