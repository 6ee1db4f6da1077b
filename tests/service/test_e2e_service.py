"""The real service: `station serve` as a process, the real session engine, `sim:` at a
fast device clock. A whole calibration over HTTP with its event stream and exports;
bind refusal; a hard kill and a restart."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest

from station.exports import parse_imutk

REPO = Path(__file__).resolve().parents[2]
STATION = [sys.executable, "-m", "station"]


class Served:
    def __init__(self, proc: subprocess.Popen, base: str, log: Path) -> None:
        self.proc, self.base, self.log = proc, base, log

    def stop(self, sig: int = signal.SIGTERM) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            return self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait(5)


def serve(data_dir: Path, *extra: str, env: dict[str, str] | None = None) -> Served:
    log = data_dir.parent / f"serve-{time.monotonic_ns()}.log"
    base_env = {k: v for k, v in os.environ.items() if not k.startswith("STATION_")}
    full_env = {**base_env, "STATION_DATA_DIR": str(data_dir), "STATION_ID": "e2e", **(env or {})}
    fh = log.open("w")
    proc = subprocess.Popen(
        [*STATION, "serve", "--port", "0", *extra],
        cwd=REPO,
        env=full_env,
        stdout=fh,
        stderr=subprocess.STDOUT,
    )
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        match = re.search(
            r"(?:Uvicorn running on|serving on \S+ port \d+,) (http://[0-9.:]+)", log.read_text()
        )
        if match:
            return Served(proc, match.group(1), log)
        if proc.poll() is not None:
            break
        time.sleep(0.1)
    proc.kill()
    raise AssertionError(f"station serve did not start:\n{log.read_text()}")


@pytest.fixture
def server(tmp_path: Path) -> Iterator[Served]:
    s = serve(tmp_path / "data")
    yield s
    s.stop()


def _wait_state(http: httpx.Client, sid: str, states: set[str], timeout: float) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        snap = http.get(f"/api/sessions/{sid}").json()
        if snap["state"] in states:
            return snap
        assert snap["state"] not in {"failed", "cancelled"} - states, snap["error"]
        time.sleep(0.1)
    raise AssertionError(f"session {sid} stayed {snap['state']}")


@pytest.mark.slow
def test_whole_calibration_over_http(server: Served) -> None:
    events: list[dict] = []
    with httpx.Client(base_url=server.base, timeout=30) as http:
        r = http.post(
            "/api/sessions",
            json={
                "device": "sim:?speed=50&seed=4",
                "poses": 12,
                "warmup_s": 10,
                "operator": "e2e",
                "serial": "DUT-E2E",
            },
        )
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        with http.stream("GET", f"/api/sessions/{sid}/events") as stream:
            kind = None
            for line in stream.iter_lines():
                if line.startswith("event: "):
                    kind = line[7:]
                elif line.startswith("data: "):
                    data = json.loads(line[6:])
                    events.append(data)
                    if kind == "review":
                        w = http.post(f"/api/sessions/{sid}/write", json={"confirm": True})
                        assert w.status_code == 202, w.text
                    if kind == "end":
                        break
        snap = http.get(f"/api/sessions/{sid}").json()
        assert snap["state"] == "done", snap["error"]
        assert snap["write"]["ok"] and not snap["write"]["rolled_back"]
        assert snap["verify"]["ok"]
        assert snap["stats"]["lost_samples"] == 0 and snap["stats"]["dropped_samples"] == 0

        result = http.get(f"/api/sessions/{sid}/result").json()
        assert result["schema"] == "station.calibration/1" and result["params"]
        cals = http.get("/api/calibrations", params={"serial": "DUT-E2E"}).json()
        assert [c["session"] for c in cals] == [sid] and cals[0]["pass"] is True
        cid = cals[0]["id"]
        stored = http.get(f"/api/calibrations/{cid}").json()["record"]
        assert np.allclose(stored["accelerometer"]["matrix"], result["accelerometer"]["matrix"])

        # the exports read back as their tools read them
        t, k, b = parse_imutk(http.get(f"/api/calibrations/{cid}/export?format=imutk").text)
        assert np.allclose(t @ k, result["accelerometer"]["matrix"], rtol=1e-8)
        assert np.allclose(b, result["accelerometer"]["offset"], rtol=1e-8, atol=1e-12)
        parm = http.get(f"/api/calibrations/{cid}/export?format=ardupilot").text
        values = dict(
            line.split(",") for line in parm.splitlines() if line and not line.startswith("#")
        )
        assert float(values["INS_ACCSCAL_Y"]) == pytest.approx(
            result["accelerometer"]["scale"][1], rel=1e-8
        )
        qgc = http.get(f"/api/calibrations/{cid}/export?format=px4").text
        rows = [line.split("\t") for line in qgc.splitlines() if not line.startswith("#")]
        assert {r[2] for r in rows} >= {"CAL_ACC0_XOFF", "CAL_GYRO0_ZOFF"} and {
            r[4] for r in rows
        } == {"9"}
        assert json.loads(http.get(f"/api/calibrations/{cid}/export?format=json").text)["schema"]

        rec = http.get(f"/api/sessions/{sid}/recording")
        assert rec.status_code == 200 and len(rec.content) > 10_000
        metrics = http.get("/metrics").text
        assert re.search(r"station_samples_received_total [1-9]", metrics)
        assert 'station_sessions{state="done"} 1.0' in metrics
        assert 'station_fits_total{outcome="pass"} 1.0' in metrics

    types = [e["type"] for e in events]
    assert types[0] == "snapshot"
    states = [e["to"] for e in events if e["type"] == "state"]
    for state in ("warmup", "collecting", "fitting", "review", "writing", "verifying", "done"):
        assert state in states
    assert states.index("collecting") < states.index("review") < states.index("done")
    assert "pose_accepted" in types and "prompt" in types and "write" in types
    assert types[-1] == "end"


@pytest.mark.slow
@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--host", "0.0.0.0"], "refusing to listen on '0.0.0.0' without an API token"),
        (
            ["--database-url", "postgresql+psycopg://nobody@127.0.0.1:1/none"],
            "cannot open the database postgresql+psycopg://nobody@127.0.0.1:1/none",
        ),
    ],
)
def test_refuses_to_start_with_a_clear_reason(
    tmp_path: Path, args: list[str], message: str
) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("STATION_")}
    env["STATION_DATA_DIR"] = str(tmp_path)
    r = subprocess.run(
        [*STATION, "serve", "--port", "0", *args],
        env=env,
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    lines = [line for line in r.stderr.splitlines() if line.startswith("station serve: error:")]
    assert len(lines) == 1 and message in lines[0], r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.slow
def test_token_server_and_graceful_shutdown(tmp_path: Path) -> None:
    """Bearer token over a real socket; SIGTERM with an event stream open ends the
    stream, cancels the live session and exits within seconds."""
    auth = {"Authorization": "Bearer e2e-token-xyz"}
    s = serve(tmp_path / "data", env={"STATION_TOKEN": "e2e-token-xyz"})
    lines: list[str] = []
    try:
        with httpx.Client(base_url=s.base, timeout=10) as http:
            assert http.post("/api/sessions", json={"device": "sim:"}).status_code == 401
            ok = http.post("/api/sessions", json={"device": "sim:?speed=5"}, headers=auth)
            assert ok.status_code == 201
            sid = ok.json()["id"]
            with http.stream("GET", f"/api/sessions/{sid}/events") as stream:
                it = stream.iter_lines()
                while not any(line.startswith("event: snapshot") for line in lines):
                    lines.append(next(it))
                t0 = time.monotonic()
                s.proc.send_signal(signal.SIGTERM)
                lines.extend(it)  # ends when the server closes the stream
            ended_in = time.monotonic() - t0
    finally:
        code = s.stop()
    # uvicorn shuts down gracefully, then re-raises the signal it caught
    assert code in (0, -signal.SIGTERM), code
    assert "event: end" in lines and any("station_shutdown" in line for line in lines)
    assert ended_in < 5, f"the event stream held the shutdown for {ended_in:.1f} s"
    assert "Application shutdown complete" in s.log.read_text()
    from station.storage import Store

    store = Store(f"sqlite:///{tmp_path / 'data' / 'station.db'}")
    assert store.get_session(sid)["state"] == "cancelled", "live sessions are cancelled, not lost"
    store.close()


def _wait_poses(http: httpx.Client, sid: str, n: int, timeout: float) -> dict:
    """The snapshot once the session is collecting with ``n`` poses (or the last one)."""
    snap = _wait_state(http, sid, {"collecting"}, 60)
    deadline = time.monotonic() + timeout
    while snap["progress"]["poses_done"] < n and time.monotonic() < deadline:
        time.sleep(0.1)
        snap = http.get(f"/api/sessions/{sid}").json()
    return snap


@pytest.mark.slow
def test_kill_and_restart_resumes_the_session_with_its_poses(tmp_path: Path) -> None:
    from station.recordings.imurec import read_imurec

    data = tmp_path / "data"
    first = serve(data)
    device = "sim:?speed=20&seed=6"
    with httpx.Client(base_url=first.base, timeout=10) as http:
        sid = http.post(
            "/api/sessions", json={"device": device, "warmup_s": 5, "poses": 14}
        ).json()["id"]
        snap = _wait_poses(http, sid, 4, 60)
        before = snap["progress"]["poses_done"]
        assert before >= 4, snap["progress"]
        path = Path(snap["recording"]["path"])
        time.sleep(1.0)  # the recording reaches the disk every 0.5 s wall (20 device s here)
    first.stop(signal.SIGKILL)  # a hard kill: no shutdown code runs
    rows_before = read_imurec(path).rows.shape[0]
    assert rows_before > 1000

    t_restart = time.monotonic()
    second = serve(data)
    try:
        with httpx.Client(base_url=second.base, timeout=10) as http:
            snap = _wait_state(http, sid, {"collecting"}, 60)
            resumed_in = time.monotonic() - t_restart
            # every pose held before the kill is accepted again from the recording
            assert snap["progress"]["poses_done"] >= before, (snap["progress"], before)
            assert snap["warmup"]["resumed"] is True
            snap = _wait_state(http, sid, {"review"}, 120)
            assert snap["progress"]["poses_done"] >= 14
        assert "interrupted by the last shutdown" in second.log.read_text()
    finally:
        second.stop()
    rows = read_imurec(path).rows
    assert rows.shape[0] > rows_before  # one file, appended across the restart
    assert np.all(np.diff(rows[:, 0]) > 0), "one monotonic device clock across the restart"
    assert resumed_in < 30


@pytest.mark.slow
def test_kill_and_restart_with_the_device_gone_offers_fit_or_discard(tmp_path: Path) -> None:
    from drivers.simulated.mavlink_vehicle import MavlinkVehicle

    data = tmp_path / "data"
    from drivers.simulated.device import OperatorConfig

    vehicle = MavlinkVehicle(
        flavour="ardupilot",
        rate_hz=100.0,
        speed=25.0,
        seed=7,
        imus=1,
        operator=OperatorConfig(warmup_s=25.0, hold_s=(5.0, 5.5), move_s=(1.5, 2.0)),
    ).start()
    vehicle.device.hold_still(3000.0)  # still while the station starts and warms up
    first = serve(data)
    try:
        with httpx.Client(base_url=first.base, timeout=10) as http:
            sid = http.post(
                "/api/sessions",
                json={
                    "device": vehicle.device_string(profile="ardupilot"),
                    "warmup_s": 20,
                    "poses": 14,
                },
            ).json()["id"]
            _wait_state(http, sid, {"collecting"}, 60)
            time.sleep(3.0)
        first.stop(signal.SIGKILL)
    finally:
        vehicle.stop()  # the device is gone when the station comes back
    second = serve(data)
    try:
        with httpx.Client(base_url=second.base, timeout=20) as http:
            deadline = time.monotonic() + 60
            snap = http.get(f"/api/sessions/{sid}").json()
            while snap["state"] != "failed" and time.monotonic() < deadline:
                time.sleep(0.3)
                snap = http.get(f"/api/sessions/{sid}").json()
            assert snap["state"] == "failed" and snap["error"]["code"] == "interrupted"
            assert "/fit" in snap["error"]["hint"] and "/discard" in snap["error"]["hint"]
            r = http.post(f"/api/sessions/{sid}/fit")
            assert r.status_code in (200, 422), r.text
            if r.status_code == 200:
                assert r.json()["outcome"] == "not_written"
            r = http.post(f"/api/sessions/{sid}/discard")
            assert r.status_code == 200 and r.json()["state"] == "cancelled", r.text
    finally:
        second.stop()


@pytest.mark.slow
@pytest.mark.parametrize("same_unit", [True, False], ids=["same-unit", "another-unit"])
def test_kill_and_restart_with_a_device_known_only_by_its_port(
    tmp_path: Path, same_unit: bool
) -> None:
    """A plain CSV serial IMU (no id: ``params=none``) on the same port after a station
    restart: its reading of gravity decides. The same unit goes on with its poses;
    another unit of the type is refused as a different device, the recording kept."""
    from drivers.simulated.serial_peer import SerialPeer

    link = tmp_path / "usb-Plain_CSV_IMU-if00-port0"
    peer = SerialPeer("csv", rate_hz=50.0, speed=20.0, seed=43, warmup_s=60.0, link=str(link))
    peer.start()
    data = tmp_path / "data"
    first = serve(data)
    device = f"serial:{peer.path}?baud=921600&format=csv&rate=50&params=none"
    try:
        with httpx.Client(base_url=first.base, timeout=10) as http:
            peer.device.hold_still(40.0)  # still for the warm-up (the station took a while)
            sid = http.post(
                "/api/sessions", json={"device": device, "warmup_s": 20, "poses": 24}
            ).json()["id"]
            snap = _wait_poses(http, sid, 13, 120)
            assert snap["progress"]["poses_done"] >= 13, snap["progress"]
            assert snap["device"]["identity_source"] == "port"
            time.sleep(1.0)  # the recording reaches the disk
        first.stop(signal.SIGKILL)
        peer.unplug()
        peer.replug(unit_seed=43 if same_unit else 4343, power_cycle=True)
        second = serve(data)
        try:
            with httpx.Client(base_url=second.base, timeout=10) as http:
                if same_unit:
                    snap = _wait_state(http, sid, {"collecting", "review"}, 90)
                    check = snap["progress"]["resume_reading_check"]
                    assert check["checked"] is True and check["ok"] is True, check
                else:
                    snap = _wait_state(http, sid, {"failed"}, 90)
                    assert snap["error"]["code"] == "different_device", snap["error"]
                    assert "different unit" in snap["error"]["message"]
                    check = snap["progress"]["resume_reading_check"]
                    assert check["checked"] is True and check["ok"] is False
                    assert Path(snap["recording"]["path"]).exists()
        finally:
            second.stop()
    finally:
        first.stop()
        peer.stop()
