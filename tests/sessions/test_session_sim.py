"""Whole sessions on the embedded simulated device (``sim:``), through SessionManager."""

from __future__ import annotations

import json

import numpy as np
import pytest
from session_helpers import run_to_review, wait_state

from drivers.sim import StationConvention
from station.calibration import calibrate
from station.recordings import load_recording
from station.sessions import CreateSession, DeviceBusy, InvalidState

pytestmark = pytest.mark.timeout(120)


def _truth_params(driver) -> dict[str, float]:
    intr = driver.device.intrinsics
    from drivers.convention import Correction

    return StationConvention().to_params(
        Correction(intr.acc_matrix, -intr.acc_bias, intr.gyro_matrix, -intr.gyro_bias)
    )


@pytest.mark.slow
def test_full_session_done_and_device_holds_truth(make_manager, store, tmp_path):
    m = make_manager()
    s = run_to_review(m, CreateSession(device="sim:?speed=50&seed=3", poses=24, warmup_s=30))
    snap = s.snapshot()
    assert snap["review"]["pass"], snap["review"]["checks"]
    assert snap["progress"]["poses_done"] >= 24
    assert snap["coverage"]["score"] >= 0.5
    assert snap["stats"]["dropped_samples"] == 0 and snap["stats"]["lost_samples"] == 0
    old = {p["name"]: p["old"] for p in snap["review"]["params"]}
    assert old["ACC_M11"] == 1.0 and old["ACC_OFF_X"] == 0.0  # factory values before the write
    m.write(s.id, confirm=True)
    assert wait_state(s, "done") == "done"
    snap = s.snapshot()
    json.dumps(snap, allow_nan=False)  # plain JSON, as the API sends it
    json.dumps(s.result(), allow_nan=False)
    assert snap["verify"]["ok"], snap["verify"]
    assert abs(snap["verify"]["accel_norm_error"]) < 0.01
    held = s.driver.firmware.params
    truth = _truth_params(s.driver)
    rec = s.result()
    acc_std = np.array(rec["accelerometer"]["std"]["bias"])
    for axis in "XYZ":
        # accel: within a few fit sigmas of truth; offsets are −bias (raw m/s²)
        assert abs(held[f"ACC_OFF_{axis}"] - truth[f"ACC_OFF_{axis}"]) < 6 * acc_std.max() + 2e-4
        assert abs(held[f"GYR_OFF_{axis}"] - truth[f"GYR_OFF_{axis}"]) < 2e-3
    acc_m = np.array([[held[f"ACC_M{i}{j}"] for j in (1, 2, 3)] for i in (1, 2, 3)])
    gyr_m = np.array([[held[f"GYR_M{i}{j}"] for j in (1, 2, 3)] for i in (1, 2, 3)])
    intr = s.driver.device.intrinsics
    assert np.abs(acc_m - intr.acc_matrix).max() < 5e-4
    assert np.abs(gyr_m - intr.gyro_matrix).max() < 2e-3
    # every write confirmed and stored; the session's rows in the database
    writes = store.list_param_writes(s.id)
    kinds = [w["kind"] for w in writes]
    assert kinds.count("write") == len(StationConvention().param_names())
    assert kinds[-1] == "save" and all(w["ok"] for w in writes)
    assert store.get_session(s.id)["state"] == "done"
    cal = store.list_calibrations(serial="SIM-3")
    assert len(cal) == 1
    # the recording reproduces the live record offline
    r = load_recording(rec["recording"]["path"])
    offline = calibrate(r.t, r.accel, r.gyro, init_s=rec["recording"]["init_s"]).to_record()
    np.testing.assert_allclose(
        offline["accelerometer"]["matrix"], rec["accelerometer"]["matrix"], rtol=0, atol=1e-12
    )
    np.testing.assert_allclose(
        offline["gyroscope"]["offset"], rec["gyroscope"]["offset"], atol=1e-12
    )
    assert offline["static_intervals"] == rec["static_intervals"]
    # and so does `station calibrate FILE` (init_s and gravity come from the file's header)
    from station.cli import main

    out = tmp_path / "offline.json"
    assert main(["calibrate", rec["recording"]["path"], "--output", str(out), "--quiet"]) == 0
    cli = json.loads(out.read_text())
    np.testing.assert_allclose(
        cli["accelerometer"]["matrix"], rec["accelerometer"]["matrix"], rtol=0, atol=1e-12
    )
    np.testing.assert_allclose(cli["gyroscope"]["matrix"], rec["gyroscope"]["matrix"], atol=1e-12)
    # the events tell the story in order
    states = [e["to"] for e in s.events.history("state")]
    assert states == [
        "connecting",
        "warmup",
        "collecting",
        "fitting",
        "review",
        "writing",
        "verifying",
        "done",
    ]
    seqs = [e["seq"] for e in s.events.history()]
    assert seqs == sorted(seqs)


@pytest.mark.parametrize(
    ("fault", "code"),
    [("refuse", "write_refused"), ("mismatch", "write_mismatch"), ("silent", "device_timeout")],
)
def test_failed_write_rolls_back(make_manager, store, fault, code):
    m = make_manager()
    dev = f"sim:?speed=100&seed=5&{fault}=ACC_M22"
    s = run_to_review(m, CreateSession(device=dev, poses=14, warmup_s=15))
    m.write(s.id, confirm=True)
    assert wait_state(s, "failed") == "failed"
    snap = s.snapshot()
    assert snap["error"]["code"] == code
    # a parameter that stores wrong values (or never answers) cannot be restored: said, not hidden
    broken = {"ACC_M22"} if fault in ("mismatch", "silent") else set()
    assert snap["write"]["rolled_back"] is (not broken)
    if broken:
        assert "restoring the old values failed" in snap["error"]["hint"]
    # every parameter holds its factory value again
    held = s.driver.firmware.params
    defaults = StationConvention().defaults()
    for name, value in defaults.items():
        if name not in broken:
            assert held[name] == pytest.approx(value, abs=1e-7), name
    writes = store.list_param_writes(s.id)
    rolled = [w["name"] for w in writes if w["kind"] == "rollback"]
    written_ok = [w["name"] for w in writes if w["kind"] == "write" and w["ok"]]
    assert set(written_ok) <= set(rolled)
    assert rolled and all(
        w["ok"] for w in writes if w["kind"] == "rollback" and w["name"] not in broken
    )
    assert [e["name"] for e in s.events.history("rollback")] == rolled
    assert store.get_session(s.id)["state"] == "failed"


def test_unplug_mid_session_fails_and_keeps_recording(make_manager, store):
    m = make_manager()
    s = m.create(
        CreateSession(
            device="sim:?speed=100&seed=2&unplug_after=70", poses=24, warmup_s=15, reconnect_s=0
        )
    )
    assert wait_state(s, "failed") == "failed"
    snap = s.snapshot()
    assert snap["error"]["code"] == "device_disconnected"
    assert "collecting" in snap["error"]["message"]
    assert "kept" in snap["error"]["hint"]
    rec = load_recording(snap["recording"]["path"])
    assert len(rec) == snap["recording"]["samples"] > 5000
    assert rec.t[-1] < 70.0 and rec.t[-1] > 60.0
    assert store.get_session(s.id)["error"]["code"] == "device_disconnected"


def test_several_sessions_at_once_one_per_device(make_manager):
    m = make_manager()
    reqs = [
        CreateSession(device=f"sim:?speed=100&seed={k}", poses=14, warmup_s=15)
        for k in (11, 12, 13)
    ]
    sessions = [m.create(r) for r in reqs]
    with pytest.raises(DeviceBusy):
        m.create(CreateSession(device="sim:?seed=12&speed=100"))  # same device, options reordered
    for s in sessions:
        wait_state(s, "review", timeout=90)
    assert {s.snapshot()["device"]["unique_id"] for s in sessions} == {"SIM-11", "SIM-12", "SIM-13"}
    with pytest.raises(InvalidState):
        m.finish(sessions[0].id)  # not collecting any more
    for s in sessions:
        m.write(s.id, confirm=True)
    for s in sessions:
        assert wait_state(s, "done", timeout=60) == "done"
        assert s.snapshot()["stats"]["dropped_samples"] == 0
    # the device is free again
    again = m.create(CreateSession(device="sim:?seed=12&speed=100"))
    m.cancel(again.id)
    assert wait_state(again, "cancelled") == "cancelled"
