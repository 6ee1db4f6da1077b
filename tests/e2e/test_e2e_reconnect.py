"""A pulled MAVLink link (TCP and UDP) while collecting: the session waits in
``reconnecting`` for the same vehicle, continues where it was with its poses, and the
recording stays one file with one clock."""

from __future__ import annotations

import time

import pytest
from e2e_helpers import wait_for_state

from drivers.simulated.device import OperatorConfig
from drivers.simulated.mavlink_vehicle import MavlinkVehicle
from station.recordings.imurec import read_imurec

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]


@pytest.fixture(params=["tcp", "udp"])
def vehicle(request):
    udp = request.param == "udp"
    v = MavlinkVehicle(
        flavour="ardupilot", rate_hz=100.0, speed=25.0, seed=7, imus=1, udp=udp,
        operator=OperatorConfig(warmup_s=300.0, hold_s=(5.0, 5.5), move_s=(1.5, 2.0)),
    ).start()  # fmt: skip
    yield v
    v.stop()


def test_link_pulled_while_collecting_resumes_with_every_pose(api, vehicle):
    device = vehicle.device_string(profile="ardupilot", link_timeout=3)
    sid = api.post(
        "/api/sessions", json={"device": device, "poses": 14, "warmup_s": 20, "reconnect_s": 60}
    ).json()["id"]
    vehicle.device.hold_still(0.0)
    snap = wait_for_state(api, sid, {"collecting"}, 90)
    deadline = time.monotonic() + 60
    while snap["progress"]["poses_done"] < 4 and time.monotonic() < deadline:
        time.sleep(0.1)
        snap = api.get(f"/api/sessions/{sid}").json()
    before = snap["progress"]["poses_done"]
    assert before >= 4
    vehicle.unplug()
    t_pull = time.monotonic()
    if vehicle.transport == "udp":
        # over UDP the vehicle is silent until it speaks again (a cable put back)
        wait_for_state(api, sid, {"reconnecting"}, 30)
        time.sleep(1.0)
        vehicle.resume()
    while not (api.get(f"/api/sessions/{sid}").json().get("reconnect") or {}).get("resumed"):
        assert time.monotonic() - t_pull < 60, "the session did not resume"
        time.sleep(0.1)
    snap = wait_for_state(api, sid, {"review"}, 120)
    assert snap["progress"]["poses_done"] >= max(before, 14)
    rows = read_imurec(snap["recording"]["path"]).rows
    assert rows.shape[0] == snap["recording"]["samples"]
    assert (rows[1:, 0] > rows[:-1, 0]).all(), "one monotonic device clock across the gap"
    assert snap["review"] is not None and snap["error"] is None
