"""Fixture runs over HTTP (DESIGN section 12): 8 simulated devices moved by one simulated
fixture to every slot verified; a robot driving the fixture by the prompts' quaternions
and at-pose; slots failing (refused write, unplugged) without stopping the others."""

from __future__ import annotations

import json
import time
import uuid
from collections.abc import Iterator

import numpy as np
import pytest
from fastapi.testclient import TestClient

from drivers.simulated.fixture import find_fixture, release_fixture
from station.api import create_app
from station.sessions.runs import fixture_layout
from station.settings import Settings

SLOTS = fixture_layout("fixture8", None)["slots"]  # the plan's mounts, body → fixture


@pytest.fixture
def client(settings: Settings) -> Iterator[TestClient]:
    with TestClient(create_app(settings), base_url="http://127.0.0.1") as c:
        yield c


def _devices(name: str, n: int, opts: str = "", per_slot: dict[int, str] | None = None):
    """n sim devices in fixture ``name``, mounted as the plan's slots say."""
    out = []
    for i in range(n):
        mount = ",".join(f"{x:g}" for x in SLOTS[i])
        extra = (per_slot or {}).get(i, "")
        out.append(f"sim:?seed={40 + i}&fixture={name}&mount={mount}{opts}{extra}")
    return out


def _until(client: TestClient, rid: str, states: set[str], timeout: float) -> dict:
    deadline = time.monotonic() + timeout
    snap: dict = {}
    while time.monotonic() < deadline:
        snap = client.get(f"/api/runs/{rid}").json()
        if snap["state"] in states or snap["state"] in ("done", "cancelled"):
            return snap
        time.sleep(0.05)
    raise AssertionError(
        f"run {rid} stuck in {snap.get('state')}: {[s['state'] for s in snap.get('slots', [])]} "
        f"progress={snap.get('progress')} last={snap.get('last_decision')}"
    )


@pytest.fixture
def fixture_name() -> Iterator[str]:
    name = f"fx-{uuid.uuid4().hex[:8]}"
    yield name
    release_fixture(name)


@pytest.mark.slow
def test_eight_devices_one_fixture_every_slot_verified(
    client: TestClient, fixture_name: str
) -> None:
    devices = _devices(fixture_name, 8, "&speed=20&rate=400&pace=human&move=2")
    serials = [f"UNIT-{i}" for i in range(8)]
    r = client.post(
        "/api/runs",
        json={"devices": devices, "serials": serials, "plan": "fixture8", "warmup_s": 5},
    )
    assert r.status_code == 201, r.text
    run = r.json()
    assert r.headers["location"] == f"/api/runs/{run['id']}"
    assert [s["serial"] for s in run["slots"]] == serials
    assert np.allclose([s["rotation"] for s in run["slots"]], SLOTS, atol=1e-6)
    rid = run["id"]
    snap = _until(client, rid, {"review"}, timeout=150)
    assert snap["state"] == "review", [s["error"] for s in snap["slots"]]
    assert snap["progress"]["poses_done"] >= 24
    # one pose sequence for all: every slot's session has the same poses, fixture frame
    sessions = [client.get(f"/api/sessions/{s['session']}").json() for s in snap["slots"]]
    grav = [[p["gravity"] for p in sess["poses"]] for sess in sessions]
    assert all(g == grav[0] for g in grav)
    assert all(sess["run"] == rid and sess["slot"] == i for i, sess in enumerate(sessions))
    # the fixture moved once per prompt, not once per slot
    assert find_fixture(fixture_name).moves <= snap["prompt"]["seq"] + 1
    r = client.post(f"/api/runs/{rid}/write", json={"confirm": True, "wait_s": 5})
    assert r.status_code == 202, r.text
    assert [s["action"] for s in r.json()["slots"]] == ["writing"] * 8
    snap = _until(client, rid, {"done"}, timeout=90)
    assert snap["state"] == "done"
    assert snap["summary"]["verified"] == 8, [(s["state"], s["error"]) for s in snap["slots"]]
    assert all(s["calibration_ids"] for s in snap["slots"])
    # each slot's fit is its own device's (different seeds, different intrinsics)
    scales = [
        client.get(f"/api/sessions/{s['session']}/result").json()["accelerometer"]["scale"]
        for s in snap["slots"]
    ]
    assert len({tuple(np.round(x, 5)) for x in scales}) == 8


def _deg(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(
        np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))
    )


def _rotate(q: list[float], v: np.ndarray) -> np.ndarray:
    """R(q) @ v for a scalar-first Hamilton quaternion (written out: an independent check)."""
    w, x, y, z = q
    u = np.array([x, y, z])
    return v + 2 * w * np.cross(u, v) + 2 * np.cross(u, np.cross(u, v))


@pytest.mark.slow
def test_robot_moves_by_the_prompts_quaternion_and_reports_at_pose(
    client: TestClient, fixture_name: str
) -> None:
    devices = _devices(fixture_name, 3, "&speed=20&rate=200&follow=command&move=1.5")
    r = client.post(
        "/api/runs",
        json={
            "devices": devices,
            "plan": "fixture8",
            "slots": SLOTS[:3],
            "robot": True,
            "poses": 12,
            "warmup_s": 5,
        },
    )
    assert r.status_code == 201, r.text
    rid = r.json()["id"]
    snap = _until(client, rid, {"collecting"}, timeout=60)
    fixture = find_fixture(fixture_name)
    assert fixture is not None
    accepted = 0
    for _ in range(40):
        snap = client.get(f"/api/runs/{rid}").json()
        if snap["state"] != "collecting":
            break
        prompt = snap["prompt"]
        rot = prompt["rotation"]
        assert rot["frame"] == "fixture"
        q = rot["quaternion"]
        assert abs(np.linalg.norm(q) - 1) < 1e-6 and q[0] >= 0
        before = fixture.gravity_now()
        # the rotation starts at the last accepted pose as the (not yet calibrated) sensors
        # measured it: within their errors of where the fixture truly is
        assert _deg(before, rot["from"]) < 3.0
        assert np.allclose(_rotate(q, np.asarray(rot["to"])), rot["from"], atol=1e-5)
        fixture.rotate_by(q)  # the robot: R_wf_new = R_wf_now @ R(q), fixture frame
        deadline = time.monotonic() + 20
        while not fixture.still_at(fixture.time()) and time.monotonic() < deadline:
            time.sleep(0.01)
        after = fixture.gravity_now()
        # the fixture turned by q in its own frame (gravity seen from it turns by q⁻¹) ...
        assert np.allclose(_rotate(q, after), before, atol=1e-6)
        # ... which took it to the prompt's target, within the sensors' raw errors
        assert _deg(after, prompt["target"]) < 3.0, (after, prompt["target"])
        r = client.post(f"/api/runs/{rid}/at-pose", json={"prompt": prompt["seq"], "timeout_s": 30})
        assert r.status_code == 200, r.text
        ans = r.json()
        assert ans["result"] == "accepted", ans
        accepted += 1
        assert ans["prompt"]["seq"] == prompt["seq"] + 1  # the next prompt comes with it
        # answering the same prompt again gives the same decision at once
        again = client.post(f"/api/runs/{rid}/at-pose", json={"prompt": prompt["seq"]}).json()
        assert again["result"] == "accepted" and again["pose"] == ans["pose"]
    assert accepted >= 10
    snap = _until(client, rid, {"review"}, timeout=60)
    assert snap["state"] == "review", [s["error"] for s in snap["slots"]]
    r = client.post(f"/api/runs/{rid}/at-pose", json={})
    assert r.status_code == 409 and r.json()["error"]["code"] == "invalid_state"
    r = client.post(f"/api/runs/{rid}/write", json={"confirm": True})
    assert r.status_code == 202
    # every slot written (a skipped one says why: its review's failed checks)
    assert [e["action"] for e in r.json()["slots"]] == ["writing"] * 3, r.json()["slots"]
    snap = _until(client, rid, {"done"}, timeout=60)
    assert snap["summary"]["verified"] == 3, [s["error"] for s in snap["slots"]]
    # the run's events: after the end, its snapshot then `end`
    with client.stream("GET", f"/api/runs/{rid}/events") as resp:
        text = "".join(resp.iter_text())
    kinds = [line[7:] for line in text.splitlines() if line.startswith("event: ")]
    assert kinds[0] == "snapshot" and kinds[-1] == "end"
    first = json.loads(next(ln[6:] for ln in text.splitlines() if ln.startswith("data: ")))
    assert first["id"] == rid and first["state"] == "done"


@pytest.mark.slow
def test_failing_slots_do_not_stop_the_others(client: TestClient, fixture_name: str) -> None:
    faults = {1: "&refuse=ACC_OFF_Y", 2: "&unplug_after=25"}
    devices = _devices(fixture_name, 4, "&speed=20&rate=200", faults)
    r = client.post(
        "/api/runs",
        json={
            "devices": devices,
            "plan": "fixture8",
            "poses": 14,
            "warmup_s": 5,
            "reconnect_s": 0,
        },
    )
    assert r.status_code == 201, r.text
    rid = r.json()["id"]
    snap = _until(client, rid, {"review"}, timeout=120)
    assert snap["state"] == "review"
    states = [s["state"] for s in snap["slots"]]
    assert states == ["review", "review", "failed", "review"], states
    assert snap["slots"][2]["error"]["code"] == "device_disconnected"
    r = client.post(f"/api/runs/{rid}/write", json={"confirm": True})
    assert r.status_code == 202
    actions = [s["action"] for s in r.json()["slots"]]
    why = [(e["action"], e.get("code"), e.get("reason")) for e in r.json()["slots"]]
    assert actions == ["writing", "writing", "skipped", "writing"], why
    snap = _until(client, rid, {"done"}, timeout=60)
    results = [s["result"] for s in snap["slots"]]
    assert results == ["verified", "failed", "failed", "verified"], snap["slots"]
    assert snap["slots"][1]["error"]["code"] == "write_refused"
    assert snap["summary"] == {
        **snap["summary"],
        "verified": 2,
        "failed": 2,
    }


def test_run_api_errors_are_typed(client: TestClient, fixture_name: str) -> None:
    r = client.get("/api/runs/r-nope")
    assert r.status_code == 404 and r.json()["error"]["code"] == "run_not_found"
    assert r.json()["error"]["hint"]
    r = client.post("/api/runs/r-nope/at-pose", json={})
    assert r.status_code == 404
    cases = [
        ({"devices": []}, "bad_request"),
        ({"devices": ["sim:?seed=1", "sim:?seed=1"]}, "bad_request"),  # one device, two slots
        ({"devices": ["sim:?seed=1"], "slots": [[0, 0, 0, 0]]}, "bad_request"),
        ({"devices": ["sim:?seed=1"], "slots": [[1, 0, 0, 0], [1, 0, 0, 0]]}, "bad_request"),
        ({"devices": ["sim:?seed=1"], "plan": "nosuchplan"}, "unknown_plan"),
        ({"devices": ["bogus:x"]}, "bad_device_string"),
        ({"devices": [f"sim:?seed={i}" for i in range(9)], "plan": "fixture8"}, "bad_request"),
    ]
    for body, code in cases:
        r = client.post("/api/runs", json=body)
        assert r.status_code == 422, (body, r.text)
        assert r.json()["error"]["code"] == code, (body, r.json())
    # a run that could not be created leaves no live session behind
    assert client.get("/api/sessions?state=connecting").json() == []
    spec = client.get("/openapi.json").json()
    for path in ("/api/runs", "/api/runs/{run_id}", "/api/runs/{run_id}/at-pose"):
        assert path in spec["paths"]
    at_pose = spec["paths"]["/api/runs/{run_id}/at-pose"]["post"]["responses"]
    assert at_pose["404"]["content"]["application/json"]["schema"]["$ref"].endswith("ErrorBody")
    # confirm is required to write
    devices = _devices(fixture_name, 2, "&speed=1&rate=100")  # real time: warm-up takes 5 s
    rid = client.post("/api/runs", json={"devices": devices, "warmup_s": 5}).json()["id"]
    r = client.post(f"/api/runs/{rid}/at-pose", json={"timeout_s": 1})
    assert r.status_code == 409 and r.json()["error"]["code"] == "invalid_state"
    assert "collecting" in r.json()["error"]["hint"]
    r = client.post(f"/api/runs/{rid}/write", json={})
    assert r.status_code == 422 and r.json()["error"]["code"] == "confirm_required"
    r = client.post(f"/api/runs/{rid}/cancel")
    assert r.status_code == 200
    snap = _until(client, rid, {"cancelled"}, timeout=30)
    assert snap["state"] == "cancelled"
    assert [s["result"] for s in snap["slots"]] == ["cancelled", "cancelled"]
    r = client.post(f"/api/runs/{rid}/cancel")
    assert r.status_code == 409
