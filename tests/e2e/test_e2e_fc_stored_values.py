"""What the station writes to a flight controller when the full model is NOT the source of
the values (station.stored_projection): a plan whose poses cannot determine the
misalignment (``accel_model = "scale_bias"``, as face-only plans say) and the
``stored_values = "refit"`` policy both keep the restricted refit — against the
simulated ArduPilot vehicle over HTTP."""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from e2e_helpers import wait_for_state
from fastapi.testclient import TestClient

from drivers.simulated.device import OperatorConfig
from drivers.simulated.mavlink_vehicle import MavlinkVehicle
from station.api.app import create_app
from station.settings import Settings

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def api_plans(tmp_path: Path) -> Iterator[TestClient]:
    """The app on a copy of the repo's configs plus a plan whose accel model is scale +
    bias: the poses are spread over the sphere, but the plan says (as face-only plans do)
    that the misalignment is not to be determined."""
    configs = tmp_path / "configs"
    shutil.copytree(REPO / "configs", configs)
    text = (configs / "plans" / "default.toml").read_text(encoding="utf-8")
    text = text.replace('name = "default"', 'name = "spread-sb"')
    (configs / "plans" / "spread-sb.toml").write_text(
        text + '\naccel_model = "scale_bias"\n', encoding="utf-8"
    )
    settings = Settings(data_dir=tmp_path / "data", configs_dir=configs, station_id="e2e")
    with TestClient(create_app(settings), base_url="http://127.0.0.1") as client:
        yield client


@pytest.mark.parametrize(
    "ask",
    [{"plan": "spread-sb"}, {"stored_values": "refit"}],
    ids=["scale-bias-plan", "refit-policy"],
)
def test_an_undetermined_full_model_or_the_refit_policy_writes_the_refit(api_plans, ask):
    vehicle = MavlinkVehicle(
        port=0, flavour="ardupilot", rate_hz=100.0, speed=25.0, seed=7, imus=1,
        operator=OperatorConfig(warmup_s=25.0, hold_s=(5.0, 5.5), move_s=(1.5, 2.0)),
    ).start()  # fmt: skip
    try:
        vehicle.device.hold_still(60.0)
        device = {"driver": "mavlink", "url": vehicle.url, "profile": "ardupilot"}
        body = {"device": device, "poses": 14, "warmup_s": 20, **ask}
        r = api_plans.post("/api/sessions", json=body)
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        snap = wait_for_state(api_plans, sid, {"review"}, 150)
        result = api_plans.get(f"/api/sessions/{sid}/result").json()
        how = result["target"]["stored_values"]
        assert (how["accelerometer"], how["gyroscope"]) == ("refit", "refit"), how
        assert snap["review"]["stored_values"] == how
        if "plan" in ask:
            assert how["policy"] == "projection"  # the default policy, falling back
            assert "accelerometer's full model" in how["reasons"]["accelerometer"]
            assert result["accelerometer"]["model"] == "scale_bias"
        else:
            assert how["policy"] == "refit"
            assert result["accelerometer"]["model"] == "full"
        stored = result["target"]["stored_model"]["accelerometer"]
        assert stored["misalignment"] == [0.0, 0.0, 0.0]
        # the review's stored-model residuals are the refit's own (what is written)
        assert snap["review"]["stored_model"]["accel_residual_rms"] == stored["residual_rms"]
        r = api_plans.post(f"/api/sessions/{sid}/write", json={"confirm": True, "force": True})
        assert r.status_code == 202, r.text
        snap = wait_for_state(api_plans, sid, {"done"}, 120)
        off, scale, _ = vehicle.current_calibration(0)
        np.testing.assert_allclose(off, stored["offset"], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(scale, np.diag(stored["matrix"]), rtol=1e-6)
        if "stored_values" in ask:  # the refit moved the offsets away from the full fit's
            full_off = np.asarray(result["accelerometer"]["offset"])
            assert np.abs(off - full_off).max() > 1e-4
    finally:
        vehicle.stop()
