"""Flight controllers as they are, over HTTP (issue 9): a rotated three-IMU ArduPilot board and
a rotated two-IMU PX4 board (slots in another order than the instances), each in ONE session:
every IMU fitted from the same poses, written with read-back, the vehicle rebooted, every value
read back after the reboot and the vehicle's own pre-arm / calibration verdict checked."""

from __future__ import annotations

import time

import numpy as np
import pytest
from e2e_helpers import wait_for_state

from drivers.simulated.device import OperatorConfig
from drivers.simulated.mavlink_vehicle import ROTATED_BOARDS, MavlinkVehicle

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

BOARDS = ROTATED_BOARDS


@pytest.fixture(params=sorted(BOARDS))
def board(request):
    flavour = request.param
    op = OperatorConfig(warmup_s=300.0, hold_s=(5.0, 5.5), move_s=(1.5, 2.0), poses=40)
    v = MavlinkVehicle(
        flavour=flavour, rate_hz=100.0, speed=25.0, seed=11, fresh=True, reboot_s=1.0,
        operator=op, **BOARDS[flavour],
    ).start()  # fmt: skip
    yield v
    v.stop()


def test_every_imu_of_a_rotated_board_in_one_session_verified_after_reboot(api, board):
    flavour = board.config.flavour
    device = board.device_string(profile=flavour)
    if flavour == "px4":  # PX4 publishes no running sensor's id as a parameter
        device += "&accel_id=" + ",".join(map(str, board.detected_acc))
        device += "&gyro_id=" + ",".join(map(str, board.detected_gyro))
    t0 = time.monotonic()
    r = api.post("/api/sessions", json={"device": device, "poses": 14, "warmup_s": 20})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    board.device.hold_still(0.0)  # the operator starts posing once the session listens
    snap = wait_for_state(api, sid, {"review"}, 180)
    n = BOARDS[flavour]["imus"]
    assert [i["instance"] for i in snap["imus"]] == list(range(n))
    assert snap["device"]["profile"] == flavour  # the profile's limits, named in the string
    assert snap["review"]["profile"]["name"] == flavour
    assert len(snap["review"]["agreement"]) == n - 1
    overrides = {o["param"] for o in snap["review"]["firmware_overrides"]}
    assert ("INS_GYR_CAL" if flavour == "ardupilot" else "SENS_IMU_AUTOCAL") in overrides
    result = api.get(f"/api/sessions/{sid}/result").json()
    assert len(result["imus"]) == n
    for k, imu in enumerate(result["imus"]):  # each IMU against its own truth
        truth = board.intrinsics[imu["sensor"]["instance"]]
        acc = imu["accelerometer"]
        assert np.abs(np.asarray(acc["offset"]) + truth.acc_bias).max() < 0.003, k
        assert np.abs(np.asarray(acc["matrix"]) - truth.acc_matrix).max() < 5e-4, k
    r = api.post(f"/api/sessions/{sid}/write", json={"confirm": True, "force": True})
    assert r.status_code == 202, r.text
    snap = wait_for_state(api, sid, {"done"}, 120)
    verify = snap["verify"]
    assert verify["ok"], verify
    assert verify["reboot"]["ok"] and verify["reboot"]["read_back"] == len(snap["write"]["writes"])
    assert verify["device_checks"] and all(c["pass"] for c in verify["device_checks"])
    assert len(verify["imus"]) == n
    rows = api.get(f"/api/calibrations?session={sid}").json()
    assert len(rows) == n and all(r["outcome"] == "verified" for r in rows)
    # what the vehicle now holds is each IMU's own offsets and scales (the full fit
    # projected onto what the firmware stores, station.stored_projection), not a refit
    # that absorbs the ~1 % misalignment into them (errors of ~1e-2 m/s², ~4e-3)
    for imu in result["imus"]:
        k = imu["sensor"]["instance"]
        how = imu["target"]["stored_values"]
        assert (how["policy"], how["accelerometer"], how["gyroscope"]) == (
            "projection",
            "projection",
            "projection",
        ), how
        truth = board.intrinsics[k]
        off, scale, _ = board.current_calibration(k)
        assert np.abs(off + truth.acc_bias).max() < 0.003, k
        assert np.abs(scale - np.diag(truth.acc_matrix)).max() < 5e-4, k
        full = imu["accelerometer"]
        np.testing.assert_allclose(off, full["offset"], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(scale, np.diag(full["matrix"]), rtol=1e-6)
    assert time.monotonic() - t0 < 240
