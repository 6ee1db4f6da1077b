"""ArduPilot and PX4 (simulated MAVLink vehicles on TCP loopback), end to end over HTTP."""

from __future__ import annotations

import numpy as np
import pytest
from e2e_helpers import calibrate_over_http, wait_for_state

from drivers.simulated.device import OperatorConfig
from drivers.simulated.mavlink_vehicle import MavlinkVehicle

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]


@pytest.fixture
def vehicle(request):
    v = MavlinkVehicle(
        port=0,
        flavour=request.param,
        rate_hz=100.0,
        speed=25.0,
        seed=7,
        imus=1,
        operator=OperatorConfig(warmup_s=25.0, hold_s=(5.0, 5.5), move_s=(1.5, 2.0)),
    ).start()
    yield v
    v.stop()


@pytest.mark.parametrize("vehicle", ["ardupilot", "px4"], indirect=True)
def test_calibrate_vehicle_over_http(api, vehicle):
    flavour = vehicle.config.flavour
    device = {"driver": "mavlink", "url": vehicle.url, "profile": flavour}
    # the vehicle's clock runs from its start: the operator keeps it still while connecting
    vehicle.device.hold_still(60.0)
    snap, result = calibrate_over_http(api, device, poses=14, warmup_s=20)
    assert snap["device"]["kind"] == flavour
    # the target-aware fit: what the flight controller can hold, and what it cannot
    review = snap["review"]
    assert (
        review["stored_model"]["accel_residual_rms"] >= review["full_model"]["accel_residual_rms"]
    )
    assert result["target"]["accel_model"] == "scale_bias"
    assert result["target"]["gyro_model"] == "bias"
    # the vehicle now holds the truth of the model it can store (its intrinsics are near
    # identity with small misalignments, so the per-axis scale ≈ the diagonal of T·K)
    truth = vehicle.intrinsics[0]
    off, scale, goff = vehicle.current_calibration(0)
    np.testing.assert_allclose(scale, np.diag(truth.acc_matrix), atol=2e-3)
    np.testing.assert_allclose(off, -truth.acc_bias, atol=0.02)
    np.testing.assert_allclose(goff, -truth.gyro_bias, atol=3e-3)
    names = {w["name"] for w in snap["write"]["writes"]}
    if flavour == "ardupilot":
        assert {"INS_ACCOFFS_X", "INS_ACCSCAL_Z", "INS_GYROFFS_Y"} <= names
    else:
        assert any(n.startswith("CAL_ACC") and n.endswith("XOFF") for n in names)


def test_refused_write_on_ardupilot_rolls_back_over_http(api):
    vehicle = MavlinkVehicle(
        port=0,
        flavour="ardupilot",
        rate_hz=100.0,
        speed=25.0,
        seed=8,
        imus=1,
        refuse={"INS_ACCSCAL_Y": "Param write denied (INS_ACCSCAL_Y)"},
        operator=OperatorConfig(warmup_s=25.0, hold_s=(5.0, 5.5), move_s=(1.5, 2.0)),
    ).start()
    try:
        before = [a.copy() for a in vehicle.current_calibration(0)]
        vehicle.device.hold_still(60.0)
        device = {"driver": "mavlink", "url": vehicle.url, "profile": "ardupilot"}
        r = api.post("/api/sessions", json={"device": device, "poses": 14, "warmup_s": 20})
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        wait_for_state(api, sid, {"review"}, 90)
        # (force: this test is about the refusal, whatever the review says of the fit)
        r = api.post(f"/api/sessions/{sid}/write", json={"confirm": True, "force": True})
        assert r.status_code == 202, r.text
        snap = wait_for_state(api, sid, {"failed"}, 60)
        assert snap["error"]["code"] == "write_refused"
        assert "denied" in snap["error"]["message"]  # the vehicle's own words (STATUSTEXT)
        assert snap["write"]["rolled_back"] is True
        rolled = {w["name"] for w in snap["write"]["writes"] if w["ok"]}
        assert rolled  # some parameters were written before the refusal...
        after = vehicle.current_calibration(0)
        for b, a in zip(before, after, strict=True):  # ...and are back at their old values
            np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)
    finally:
        vehicle.stop()
