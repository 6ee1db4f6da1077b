"""The HTTP API against an in-memory manager: contract, errors, security, exports, metrics."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import uvicorn
from fastapi.testclient import TestClient
from service_fakes import FakeManager
from starlette.websockets import WebSocketDisconnect

from station.api import create_app
from station.settings import Settings, load_settings
from station.storage import Store

TOKEN = "bench-token-123"


def _client(settings: Settings, **manager_kw) -> tuple[TestClient, FakeManager, Store]:
    store = Store(settings.resolved_database_url)
    manager = FakeManager(settings, store, **manager_kw)
    app = create_app(settings, manager, store=store)
    return TestClient(app, base_url="http://127.0.0.1"), manager, store


@pytest.fixture
def api(settings: Settings) -> Iterator[tuple[TestClient, FakeManager, Store]]:
    client, manager, store = _client(settings)
    with client:
        yield client, manager, store
    store.close()


@pytest.fixture
def client(api) -> TestClient:
    return api[0]


def _err(resp: httpx.Response, status: int, code: str | None = None) -> dict:
    assert resp.status_code == status, resp.text
    body = resp.json()["error"]
    assert set(body) >= {"code", "message", "hint"} and body["message"]
    if code:
        assert body["code"] == code
    return body


def test_session_flow_over_http(api) -> None:
    client, _, store = api
    r = client.post(
        "/api/sessions",
        json={"device": "sim:?seed=3", "poses": 12, "operator": "ann", "serial": "DUT-1"},
    )
    assert r.status_code == 201, r.text
    snap = r.json()
    sid = snap["id"]
    assert r.headers["location"] == f"/api/sessions/{sid}"
    assert snap["state"] == "collecting" and snap["progress"]["poses_needed"] == 12
    assert set(snap) >= {"id", "state", "device", "prompt", "progress", "error"}
    assert client.get(f"/api/sessions/{sid}").json()["prompt"]["target"] == [0, 0, 1]
    assert [s["id"] for s in client.get("/api/sessions").json()] == [sid]

    _err(client.get(f"/api/sessions/{sid}/result"), 409, "no_result")
    _err(client.post(f"/api/sessions/{sid}/write", json={"confirm": True}), 409, "invalid_state")
    r = client.post(f"/api/sessions/{sid}/finish")
    assert r.status_code == 202 and r.json()["state"] == "review"
    result = client.get(f"/api/sessions/{sid}/result").json()
    assert result["schema"] == "station.calibration/1" and result["params"] == {"ACC_OFF_X": 0.1}
    assert "matrix" in result["accelerometer"]

    _err(
        client.post(f"/api/sessions/{sid}/write", json={"confirm": False}), 422, "confirm_required"
    )
    _err(client.post(f"/api/sessions/{sid}/write", json={}), 422, "confirm_required")
    _err(
        client.post(f"/api/sessions/{sid}/write", json={"confirm": "yes"}), 422, "confirm_required"
    )
    assert client.get(f"/api/sessions/{sid}").json()["state"] == "review", "nothing written"
    r = client.post(f"/api/sessions/{sid}/write", json={"confirm": True})
    assert r.status_code == 202 and r.json()["state"] == "done"
    assert store.list_param_writes(sid)[0]["name"] == "ACC_OFF_X"
    _err(client.post(f"/api/sessions/{sid}/cancel"), 409, "invalid_state")

    cals = client.get("/api/calibrations", params={"serial": "DUT-1"}).json()
    assert len(cals) == 1 and cals[0]["session"] == sid
    assert client.get("/api/calibrations", params={"serial": "other"}).json() == []
    cal = client.get(f"/api/calibrations/{cals[0]['id']}").json()
    assert cal["record"]["accelerometer"]["scale"] == result["accelerometer"]["scale"]


def test_device_given_by_parts_and_busy_device(client: TestClient) -> None:
    body = {"device": {"driver": "mavlink", "url": "tcp:127.0.0.1:5760", "profile": "ardupilot"}}
    snap = client.post("/api/sessions", json=body).json()
    assert snap["device"]["string"] == "mavlink:tcp:127.0.0.1:5760?profile=ardupilot"
    _err(client.post("/api/sessions", json=body), 409, "device_busy")
    client.post(f"/api/sessions/{snap['id']}/cancel").raise_for_status()
    assert client.post("/api/sessions", json=body).status_code == 201


@pytest.mark.parametrize(
    "body",
    [
        {},
        {"device": ""},
        {"device": "sim:", "poses": 0},
        {"device": "sim:", "poses": "many"},
        {"device": "sim:", "warmup_s": -1},
        {"device": "sim:", "plan": "../../etc/passwd"},
        {"device": "sim:", "colour": "red"},
        {"device": {"driver": "ftp", "url": "x"}},
        [1, 2],
    ],
)
def test_bad_bodies_are_422(client: TestClient, body) -> None:
    _err(client.post("/api/sessions", json=body), 422, "bad_request")


def test_not_json_is_422(client: TestClient) -> None:
    r = client.post("/api/sessions", content=b"device=sim:", headers={"content-type": "text/plain"})
    _err(r, 422)
    r = client.post(
        "/api/sessions", content=b"{not json", headers={"content-type": "application/json"}
    )
    _err(r, 422)


def test_unknown_ids_are_404(client: TestClient) -> None:
    for path in (
        "/api/sessions/s-nope",
        "/api/sessions/s-nope/result",
        "/api/sessions/s-nope/recording",
        "/api/sessions/s-nope/events",
    ):
        _err(client.get(path), 404)
    for action in ("finish", "cancel"):
        _err(client.post(f"/api/sessions/s-nope/{action}"), 404, "session_not_found")
    _err(client.post("/api/sessions/s-nope/write", json={"confirm": True}), 404)
    _err(client.get("/api/calibrations/12345"), 404, "calibration_not_found")
    _err(client.get("/api/calibrations/abc"), 422)
    _err(client.get("/api/nothing-here"), 404, "not_found")


def test_exports_over_http(client: TestClient) -> None:
    sid = client.post("/api/sessions", json={"device": "sim:", "serial": "DUT-7"}).json()["id"]
    client.post(f"/api/sessions/{sid}/finish").raise_for_status()
    cid = client.get("/api/calibrations").json()[0]["id"]
    for fmt, ext, ctype in [
        ("json", ".json", "application/json"),
        ("ardupilot", ".parm", "text/plain"),
        ("ardupilot-mavproxy", ".parm", "text/plain"),
        ("px4", ".params", "text/plain"),
        ("imutk", "-acc.calib", "text/plain"),
    ]:
        r = client.get(f"/api/calibrations/{cid}/export", params={"format": fmt})
        assert r.status_code == 200, (fmt, r.text)
        assert r.headers["content-type"].startswith(ctype)
        assert r.headers["content-disposition"] == f'attachment; filename="DUT-7-{cid}{ext}"'
    assert "INS_ACCOFFS_X," in client.get(f"/api/calibrations/{cid}/export?format=ardupilot").text
    gyro = client.get(f"/api/calibrations/{cid}/export?format=imutk&sensor=gyroscope")
    assert len(gyro.text.split()) == 21
    _err(client.get(f"/api/calibrations/{cid}/export?format=csv"), 422)
    _err(client.get(f"/api/calibrations/{cid}/export?format=ardupilot&imu=9"), 422)


def test_recording_download_by_id_only(api, settings: Settings) -> None:
    client, _, store = api
    sid = client.post("/api/sessions", json={"device": "sim:"}).json()["id"]
    r = client.get(f"/api/sessions/{sid}/recording")
    assert r.status_code == 200 and r.content.startswith(b"IMUREC")
    assert r.headers["content-type"] == "application/octet-stream"
    # a recording path outside the data folder (a tampered row) is never served
    store.create_session("s-evil", None, recording_path="/etc/passwd", state="done")
    _err(client.get("/api/sessions/s-evil/recording"), 404, "recording_not_found")


def test_stored_sessions_survive_in_the_api(api) -> None:
    client, _, store = api
    store.create_session(
        "s-old", None, "bob", "bench-1", "sim:?seed=9", "default", "", state="collecting"
    )
    store.mark_interrupted()
    snap = client.get("/api/sessions/s-old").json()
    assert snap["state"] == "failed" and snap["error"]["code"] == "interrupted" and snap["stored"]
    assert "s-old" in [s["id"] for s in client.get("/api/sessions").json()]
    _err(client.post("/api/sessions/s-old/finish"), 409, "invalid_state")
    _err(client.get("/api/sessions/s-old/result"), 409, "no_result")


def test_lookup_errors_and_their_order(api) -> None:
    """The shared lookups (station.api.lookup): an action on a session that is over is
    409, an unknown one 404, for every action; a bad body is still answered 422 first."""
    client, _, store = api
    store.create_session("s-end", None, "bob", "bench-1", "sim:?seed=9", "default", "")
    store.mark_interrupted()
    for action in ("finish", "cancel"):
        body = _err(client.post(f"/api/sessions/s-end/{action}"), 409, "invalid_state")
        assert f"cannot {action} session s-end" in body["message"]
        _err(client.post(f"/api/sessions/s-gone/{action}"), 404, "session_not_found")
    _err(client.post("/api/sessions/s-end/write", json={"confirm": True}), 409, "invalid_state")
    # the body is checked before the session is looked up
    _err(client.post("/api/sessions/s-end/write", json={}), 422, "confirm_required")
    _err(client.post("/api/sessions/s-gone/write", json={}), 422, "confirm_required")
    _err(client.post("/api/runs/r-gone/write", json={}), 422, "confirm_required")
    _err(client.post("/api/runs/r-gone/at-pose", json={"timeout_s": -1}), 422, "bad_request")
    for path in ("", "/finish", "/cancel", "/events"):
        method = client.get if path in ("", "/events") else client.post
        _err(method(f"/api/runs/r-gone{path}"), 404, "run_not_found")


def test_stored_session_keeps_its_writes_and_rollback(api) -> None:
    """After a restart a failed write is still explained: what went out, what came back."""
    client, _, store = api
    store.create_session("s-rb", None, "bob", "bench-1", "sim:", "default", "", state="writing")
    store.record_param_write("s-rb", "ACC_OFF_X", 0.0, 0.12, 0.12, True)
    store.record_param_write("s-rb", "ACC_OFF_Y", 0.0, 0.5, None, False)
    store.record_param_write("s-rb", "ACC_OFF_X", 0.12, 0.0, 0.0, True, kind="rollback")
    store.update_session("s-rb", state="failed", error={"code": "write_refused", "message": "m"})
    write = client.get("/api/sessions/s-rb").json()["write"]
    assert [w["name"] for w in write["writes"]] == ["ACC_OFF_X", "ACC_OFF_Y"]
    assert write["writes"][1]["ok"] is False and write["ok"] is False
    assert write["rollback"] == [{"name": "ACC_OFF_X", "value": 0.0, "ok": True, "message": None}]
    assert write["rolled_back"] is True
    # a session that wrote nothing has no write part
    store.create_session("s-none", None, "bob", "bench-1", "sim:", "default", "", state="failed")
    assert "write" not in client.get("/api/sessions/s-none").json()


def test_token_required_for_mutations(tmp_path: Path) -> None:
    settings = load_settings(env={"STATION_TOKEN": TOKEN}, data_dir=tmp_path)
    client, manager, store = _client(settings)
    with client:
        body = _err(client.post("/api/sessions", json={"device": "sim:"}), 401, "unauthorized")
        assert "Bearer" in body["hint"]
        _err(
            client.post(
                "/api/sessions",
                json={"device": "sim:"},
                headers={"Authorization": "Bearer wrong-token"},
            ),
            403,
        )
        _err(
            client.post("/api/sessions", json={"device": "sim:"}, headers={"Authorization": TOKEN}),
            401,
        )
        assert manager.sessions == {}, "nothing was created without the token"
        r = client.post(
            "/api/sessions", json={"device": "sim:"}, headers={"Authorization": f"Bearer {TOKEN}"}
        )
        assert r.status_code == 201
        # reads need no token (EventSource cannot send headers)
        assert client.get(f"/api/sessions/{r.json()['id']}").status_code == 200
        # with a token, other host names are fine (the station serves the network)
        assert client.get("/healthz", headers={"host": "station.lan:8000"}).status_code == 200
    store.close()


def test_dns_rebinding_guard_without_token(client: TestClient) -> None:
    _err(
        client.get("/api/sessions", headers={"host": "evil.example:8000"}), 421, "host_not_allowed"
    )
    assert client.get("/api/sessions", headers={"host": "localhost:8000"}).status_code == 200
    assert client.get("/api/sessions", headers={"host": "[::1]:8000"}).status_code == 200


def test_body_size_limit(client: TestClient, settings: Settings) -> None:
    big = {"device": "sim:", "operator": "x" * (settings.max_body_bytes + 10)}
    _err(client.post("/api/sessions", json=big), 413, "request_too_large")

    def chunks():  # no Content-Length: counted while read
        for _ in range(80):
            yield b"x" * 1024

    _err(
        client.post(
            "/api/sessions", content=chunks(), headers={"content-type": "application/json"}
        ),
        413,
    )
    assert client.post("/api/sessions", json={"device": "sim:"}).status_code == 201


def test_devices_plans_health_metrics_static(api, settings: Settings) -> None:
    client = api[0]
    devices = client.get("/api/devices").json()
    assert any(p["device"].startswith("sim:") for p in devices["ports"])
    assert isinstance(devices["profiles"], list)
    plans = client.get("/api/plans").json()
    assert {"default", "cube6"} <= {p["name"] for p in plans}
    h = client.get("/healthz").json()
    assert h["status"] == "ok" and h["database"] is True and h["station_id"] == "bench-1"

    sid = client.post("/api/sessions", json={"device": "sim:"}).json()["id"]
    client.post(f"/api/sessions/{sid}/finish")
    client.get("/api/sessions/nope")
    text = client.get("/metrics").text
    assert 'station_sessions{state="review"} 1.0' in text
    assert "station_samples_received_total 400.0" in text
    assert "station_lost_samples_total 2.0" in text
    assert 'station_fits_total{outcome="pass"} 1.0' in text
    assert "station_fit_duration_seconds_count 1.0" in text
    assert 'route="/api/sessions/{session_id}",status="404"' in text
    assert "station_param_write_failures_total 0.0" in text

    r = client.get("/")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert r.headers["x-content-type-options"] == "nosniff"
    for bad in ("/../pyproject.toml", "/%2e%2e/pyproject.toml", "/..%2fpyproject.toml"):
        assert client.get(bad).status_code == 404
    js = next(Path(settings.web_dir).rglob("*.js"), None)
    if js is not None:
        rel = js.relative_to(settings.web_dir).as_posix()
        assert client.get(f"/{rel}").headers["content-type"].startswith("text/javascript")


def test_write_failure_counts_in_metrics(settings: Settings) -> None:
    client, _, store = _client(settings, refuse_write=True)
    with client:
        sid = client.post("/api/sessions", json={"device": "sim:"}).json()["id"]
        client.post(f"/api/sessions/{sid}/finish")
        snap = client.post(f"/api/sessions/{sid}/write", json={"confirm": True}).json()
        assert snap["state"] == "failed" and snap["error"]["code"] == "write_refused"
        assert snap["write"]["rolled_back"] is True
        assert "station_param_write_failures_total 1.0" in client.get("/metrics").text
    store.close()


def test_openapi_documents_the_contract(client: TestClient) -> None:
    spec = client.get("/openapi.json").json()
    paths = spec["paths"]
    for path, method in [
        ("/api/devices", "get"),
        ("/api/sessions", "post"),
        ("/api/sessions/{session_id}", "get"),
        ("/api/sessions/{session_id}/finish", "post"),
        ("/api/sessions/{session_id}/result", "get"),
        ("/api/sessions/{session_id}/write", "post"),
        ("/api/sessions/{session_id}/cancel", "post"),
        ("/api/sessions/{session_id}/events", "get"),
        ("/api/calibrations", "get"),
        ("/api/calibrations/{calibration_id}", "get"),
        ("/api/calibrations/{calibration_id}/export", "get"),
        ("/healthz", "get"),
        ("/metrics", "get"),
    ]:
        assert method in paths[path], path
    assert "201" in paths["/api/sessions"]["post"]["responses"]
    assert "CreateSessionBody" in spec["components"]["schemas"]


# ---------------------------------------------------------------- live server
@pytest.fixture
def live(settings: Settings):
    """The app on a real uvicorn server (free port) in a thread."""
    store = Store(settings.resolved_database_url)
    manager = FakeManager(settings, store)
    app = create_app(settings.model_copy(update={"sse_keepalive_s": 0.2}), manager, store=store)
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while not server.started:
        assert time.monotonic() < deadline and thread.is_alive(), "server did not start"
        time.sleep(0.02)
    port = server.servers[0].sockets[0].getsockname()[1]
    yield f"http://127.0.0.1:{port}", manager
    server.should_exit = True
    thread.join(10)
    store.close()


def _read_events(resp: httpx.Response, until: str, out: list) -> None:
    event: dict = {}
    for line in resp.iter_lines():
        if line.startswith(":"):
            out.append(("comment", line))
        elif line.startswith("event: "):
            event["event"] = line[7:]
        elif line.startswith("id: "):
            event["id"] = int(line[4:])
        elif line.startswith("data: "):
            event["data"] = json.loads(line[6:])
        elif line == "" and event:
            out.append(("event", event))
            if event.get("event") == until:
                return
            event = {}


def test_server_sent_events(live) -> None:
    base, _ = live
    with httpx.Client(base_url=base, timeout=10) as http:
        sid = http.post("/api/sessions", json={"device": "sim:"}).json()["id"]
        got: list = []
        with http.stream("GET", f"/api/sessions/{sid}/events") as resp:
            assert resp.status_code == 200
            assert resp.headers["content-type"].startswith("text/event-stream")
            assert resp.headers["cache-control"] == "no-cache"

            def drive() -> None:
                time.sleep(0.5)  # long enough for keep-alive comments
                with httpx.Client(base_url=base, timeout=10) as other:
                    other.post(f"/api/sessions/{sid}/finish").raise_for_status()
                    other.post(
                        f"/api/sessions/{sid}/write", json={"confirm": True}
                    ).raise_for_status()

            driver = threading.Thread(target=drive, daemon=True)
            driver.start()
            _read_events(resp, "end", got)
            driver.join(10)
    events = [e for kind, e in got if kind == "event"]
    assert events[0]["event"] == "snapshot" and events[0]["data"]["id"] == sid
    assert any(kind == "comment" and "keep-alive" in e for kind, e in got)
    states = [e["data"]["to"] for e in events if e["event"] == "state"]
    assert states == ["fitting", "review", "writing", "verifying", "done"]
    assert any(e["event"] == "write" and e["data"]["ok"] for e in events)
    seqs = [e["id"] for e in events if e["event"] not in ("snapshot", "end")]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    assert all(
        {"type", "session", "seq", "time"} <= set(e["data"]) for e in events if e["event"] != "end"
    )
    assert events[-1]["event"] == "end" and events[-1]["data"]["state"] == "done"
    # a finished session's stream: the snapshot, then the end at once
    with (
        httpx.Client(base_url=base, timeout=5) as http,
        http.stream("GET", f"/api/sessions/{sid}/events") as resp,
    ):
        again: list = []
        _read_events(resp, "end", again)
    assert [e["event"] for k, e in again if k == "event"] == ["snapshot", "end"]


def test_websocket_events(client: TestClient) -> None:
    sid = client.post("/api/sessions", json={"device": "sim:"}).json()["id"]
    with client.websocket_connect(f"/api/sessions/{sid}/ws", headers={"host": "127.0.0.1"}) as ws:
        first = ws.receive_json()
        assert first["type"] == "snapshot" and first["id"] == sid
        client.post(f"/api/sessions/{sid}/cancel").raise_for_status()
        kinds = []
        while True:
            msg = ws.receive_json()
            kinds.append(msg["type"])
            if msg["type"] == "end":
                break
    assert kinds[-2:] == ["state", "end"] and msg["state"] == "cancelled"
    for path, host, code in [
        ("/api/sessions/nope/ws", "127.0.0.1", 4404),
        (f"/api/sessions/{sid}/ws", "evil.example", 4421),
    ]:
        with (
            pytest.raises(WebSocketDisconnect) as info,
            client.websocket_connect(path, headers={"host": host}),
        ):
            pass
        assert info.value.code == code


def test_healthz_reports_database_trouble(api, monkeypatch: pytest.MonkeyPatch) -> None:
    client, _, store = api
    monkeypatch.setattr(store, "ping", lambda: False)
    r = client.get("/healthz")
    assert (
        r.status_code == 503 and r.json()["status"] == "degraded" and r.json()["database"] is False
    )
