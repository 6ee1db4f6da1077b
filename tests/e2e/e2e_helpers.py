"""Helpers of the end-to-end tests: a whole calibration over the HTTP API."""

from __future__ import annotations

import time
from typing import Any

from fastapi.testclient import TestClient


def manager_of(client: TestClient) -> Any:
    return client.app.state.services.manager


def wait_for_state(client: TestClient, sid: str, states: set[str], timeout: float) -> dict:
    deadline = time.monotonic() + timeout
    snap: dict = {}
    while time.monotonic() < deadline:
        r = client.get(f"/api/sessions/{sid}")
        assert r.status_code == 200, r.text
        snap = r.json()
        if snap["state"] in states:
            return snap
        if snap["state"] in ("failed", "cancelled"):
            break
        time.sleep(0.05)
    raise AssertionError(
        f"session {sid} is {snap.get('state')}, wanted {states}: error={snap.get('error')} "
        f"progress={snap.get('progress')} stats={snap.get('stats')}"
    )


def calibrate_over_http(
    client: TestClient, device: Any, *, poses: int, warmup_s: float, timeout: float = 90.0
) -> tuple[dict, dict]:
    """create → (review) → result → write → done; returns (final snapshot, result)."""
    r = client.post(
        "/api/sessions",
        json={"device": device, "poses": poses, "warmup_s": warmup_s, "operator": "e2e"},
    )
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    snap = wait_for_state(client, sid, {"review"}, timeout)
    assert snap["review"]["pass"], [c for c in snap["review"]["checks"] if not c["pass"]]
    r = client.get(f"/api/sessions/{sid}/result")
    assert r.status_code == 200, r.text
    result = r.json()
    assert result["params"], "nothing to write"
    r = client.post(f"/api/sessions/{sid}/write", json={"confirm": True})
    assert r.status_code in (200, 202), r.text
    snap = wait_for_state(client, sid, {"done"}, timeout)
    assert snap["verify"]["ok"], snap["verify"]
    assert all(w["ok"] for w in snap["write"]["writes"])
    return snap, result
