"""The API in process with the real session engine and `sim:` at a fast clock:
a refused write rolled back, an unplug, the engine's errors as HTTP answers, and a
whole calibration stored in PostgreSQL."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient

from station.api import create_app
from station.settings import Settings
from station.storage import Store

FAST = "speed=50&warmup=8&hold=4&move=1.5"
BODY = {"poses": 14, "warmup_s": 5}


@pytest.fixture
def client(settings: Settings) -> Iterator[TestClient]:
    with TestClient(create_app(settings), base_url="http://127.0.0.1") as c:
        yield c


def _until(client: TestClient, sid: str, states: set[str], timeout: float = 60) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        snap = client.get(f"/api/sessions/{sid}").json()
        if snap["state"] in states or snap["state"] in ("failed", "cancelled", "done"):
            return snap
        time.sleep(0.05)
    raise AssertionError(f"{sid} stuck in {snap['state']}")


def _calibrate(client: TestClient, device: str, **body) -> tuple[str, dict]:
    r = client.post("/api/sessions", json={"device": device, **BODY, **body})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    snap = _until(client, sid, {"review"})
    assert snap["state"] == "review", snap["error"]
    return sid, snap


def test_refused_write_rolls_back_and_fails(client: TestClient) -> None:
    sid, snap = _calibrate(client, f"sim:?{FAST}&seed=21&refuse=ACC_OFF_Y")
    assert snap["review"]["params"], "the review lists what will be written"
    r = client.post(f"/api/sessions/{sid}/write", json={"confirm": True})
    assert r.status_code == 202
    snap = _until(client, sid, {"done", "failed"})
    assert snap["state"] == "failed"
    assert snap["error"]["code"] == "write_refused" and snap["error"]["hint"]
    assert snap["write"]["rolled_back"] is True
    assert "station_param_write_failures_total 1.0" in client.get("/metrics").text
    # the result stays viewable after the failure
    assert client.get(f"/api/sessions/{sid}/result").status_code == 200


def test_unplug_mid_session_is_reported(client: TestClient) -> None:
    sid = client.post(
        "/api/sessions",
        json={"device": f"sim:?{FAST}&seed=22&unplug_after=20", "reconnect_s": 0, **BODY},
    ).json()["id"]
    snap = _until(client, sid, {"done"})
    assert snap["state"] == "failed"
    assert snap["error"]["code"] == "device_disconnected" and snap["error"]["hint"]
    assert client.get(f"/api/sessions/{sid}/recording").status_code == 200, (
        "the samples so far are kept"
    )
    r = client.post(f"/api/sessions/{sid}/finish")
    assert r.status_code == 409 and r.json()["error"]["code"] == "invalid_state"


def test_engine_errors_are_http_answers(client: TestClient) -> None:
    cases = [
        ({"device": "nosuchprofile"}, 422, "unknown_profile"),
        ({"device": "bogus:thing"}, 422, "bad_device_string"),
        ({"device": "sim:", "plan": "nosuchplan"}, 422, "unknown_plan"),
        ({"device": "sim:?speed=fast"}, None, None),  # the driver refuses it while connecting
    ]
    for body, status, code in cases:
        r = client.post("/api/sessions", json=body)
        if status is None:
            if r.status_code == 201:
                snap = _until(client, r.json()["id"], {"done"}, 20)
                assert snap["state"] == "failed" and snap["error"]["message"]
            else:
                assert r.status_code == 422, r.text
            continue
        assert r.status_code == status, (body, r.text)
        assert r.json()["error"]["code"] == code
    first = client.post("/api/sessions", json={"device": "sim:?seed=23"})
    assert first.status_code == 201
    busy = client.post("/api/sessions", json={"device": "sim:?seed=23"})
    assert busy.status_code == 409 and busy.json()["error"]["code"] == "device_busy"
    assert client.post(f"/api/sessions/{first.json()['id']}/cancel").status_code == 200
    sid = first.json()["id"]
    assert _until(client, sid, {"cancelled"}, 20)["state"] == "cancelled"


@pytest.mark.postgres
def test_whole_calibration_stored_in_postgres(settings: Settings, pg_url: str) -> None:
    pg = settings.model_copy(update={"database_url": pg_url})
    with TestClient(create_app(pg), base_url="http://127.0.0.1") as client:
        sid, _ = _calibrate(client, f"sim:?{FAST}&seed=24", serial="PG-1")
        assert client.post(f"/api/sessions/{sid}/write", json={"confirm": True}).status_code == 202
        snap = _until(client, sid, {"done"})
        assert snap["state"] == "done", snap["error"]
        cals = client.get("/api/calibrations?serial=PG-1").json()
        assert len(cals) == 1 and cals[0]["session"] == sid
    store = Store(pg_url)  # what another station sharing the database sees
    try:
        row = store.get_session(sid)
        assert row["state"] == "done" and row["serial"] == "PG-1"
        writes = store.list_param_writes(sid)
        assert writes and all(w["ok"] for w in writes if w["kind"] == "write")
        assert all(
            w["read_back"] == pytest.approx(w["new"], rel=1e-6, abs=1e-9)
            for w in writes
            if w["kind"] == "write"
        )
        assert store.get_calibration(cals[0]["id"])["record"]["schema"] == "station.calibration/1"
    finally:
        store.close()
