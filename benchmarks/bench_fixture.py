"""Fixture-run figures over HTTP: ``.venv/bin/python benchmarks/bench_fixture.py``.

1. One fixture run of N (8) simulated devices at RATE (400) Hz moved by one
   simulated fixture (human-like pace), plan ``fixture8``: wall time from
   ``POST /api/runs`` to every slot verified; latency of the API (GET of the run
   and of a slot's session, polled every 50 ms by another thread) during it.
2. The same N devices calibrated one after another as single sessions (same
   plan, same clock speed, the same simulated motion: each its own one-slot
   fixture): wall time from the first ``POST /api/sessions`` to the last verified.

The app runs in process (FastAPI TestClient), as the station runs its sessions in
the server's process. Prints the figures and finishes with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import threading
import time
import uuid
from pathlib import Path

import numpy as np
from fastapi.testclient import TestClient

from drivers.simulated.fixture import release_fixture
from station.api import create_app
from station.sessions.runs import fixture_layout
from station.settings import load_settings

PLAN = "fixture8"


def _device(i: int, fixture: str, speed: float, rate: float, mount: list[float]) -> str:
    m = ",".join(f"{x:g}" for x in mount)
    return (
        f"sim:?seed={60 + i}&speed={speed:g}&rate={rate:g}&fixture={fixture}&mount={m}&pace=human"
    )


def _wait(client: TestClient, url: str, states: set[str], timeout: float) -> dict:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        snap = client.get(url).json()
        if snap["state"] in states:
            return snap
        time.sleep(0.05)
    raise SystemExit(f"{url} stuck in {snap['state']}")


class Poller(threading.Thread):
    """GETs ``urls`` in turn every ``period`` s; keeps each answer's latency (ms)."""

    def __init__(self, client: TestClient, urls: list[str], period: float = 0.05) -> None:
        super().__init__(daemon=True)
        self.client, self.urls, self.period = client, urls, period
        self.lat: list[float] = []
        self.errors = 0
        self.stop = threading.Event()

    def run(self) -> None:
        k = 0
        while not self.stop.is_set():
            t0 = time.perf_counter()
            r = self.client.get(self.urls[k % len(self.urls)])
            self.lat.append((time.perf_counter() - t0) * 1000)
            self.errors += r.status_code != 200
            k += 1
            self.stop.wait(self.period)


def fixture_run(client: TestClient, n: int, speed: float, rate: float) -> dict:
    slots = fixture_layout(PLAN, None)["slots"]
    name = f"bench-{uuid.uuid4().hex[:6]}"
    devices = [_device(i, name, speed, rate, slots[i % len(slots)]) for i in range(n)]
    t0 = time.monotonic()
    r = client.post(
        "/api/runs",
        json={"devices": devices, "plan": PLAN, "slots": [slots[i % len(slots)] for i in range(n)]},
    )
    if r.status_code != 201:
        raise SystemExit(r.text)
    run = r.json()
    rid = run["id"]
    poller = Poller(client, [f"/api/runs/{rid}", f"/api/sessions/{run['slots'][0]['session']}"])
    poller.start()
    snap = _wait(client, f"/api/runs/{rid}", {"review", "done"}, 600)
    t_review = time.monotonic() - t0
    client.post(f"/api/runs/{rid}/write", json={"confirm": True})
    snap = _wait(client, f"/api/runs/{rid}", {"done"}, 300)
    wall = time.monotonic() - t0
    poller.stop.set()
    poller.join()
    release_fixture(name)
    lat = np.asarray(poller.lat)
    return {
        "devices": n,
        "rate_hz": rate,
        "speed": speed,
        "wall_s": round(wall, 2),
        "to_review_s": round(t_review, 2),
        "poses": snap["progress"]["poses_done"],
        "verified": snap["summary"]["verified"],
        "not_verified": [
            {
                "slot": sl["slot"],
                "result": sl["result"],
                "error": sl["error"],
                "verify": client.get(f"/api/sessions/{sl['session']}").json().get("verify"),
            }
            for sl in snap["slots"]
            if sl["result"] != "verified"
        ],
        "api_requests": int(lat.size),
        "api_errors": poller.errors,
        "api_p50_ms": round(float(np.percentile(lat, 50)), 2),
        "api_p99_ms": round(float(np.percentile(lat, 99)), 2),
        "api_max_ms": round(float(lat.max()), 2),
    }


def one_after_another(client: TestClient, n: int, speed: float, rate: float) -> dict:
    slots = fixture_layout(PLAN, None)["slots"]
    t0 = time.monotonic()
    verified = 0
    each = []
    for i in range(n):
        name = f"bench-seq-{uuid.uuid4().hex[:6]}"
        ts = time.monotonic()
        r = client.post(
            "/api/sessions",
            json={"device": _device(i, name, speed, rate, slots[i % len(slots)]), "plan": PLAN},
        )
        if r.status_code != 201:
            raise SystemExit(r.text)
        sid = r.json()["id"]
        _wait(client, f"/api/sessions/{sid}", {"review", "failed"}, 600)
        client.post(f"/api/sessions/{sid}/write", json={"confirm": True})
        snap = _wait(client, f"/api/sessions/{sid}", {"done", "failed"}, 300)
        verified += bool(snap["state"] == "done" and (snap.get("verify") or {}).get("ok"))
        each.append(round(time.monotonic() - ts, 2))
        release_fixture(name)
    return {
        "devices": n,
        "wall_s": round(time.monotonic() - t0, 2),
        "verified": verified,
        "each_s": each,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--devices", type=int, default=8)
    ap.add_argument("--rate", type=float, default=400.0)
    ap.add_argument("--speed", type=float, default=20.0)
    ap.add_argument("--no-sequential", action="store_true", help="skip part 2")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        settings = load_settings(env={}, data_dir=Path(d) / "data", station_id="bench")
        with TestClient(create_app(settings), base_url="http://127.0.0.1") as client:
            run = fixture_run(client, args.devices, args.speed, args.rate)
            print(
                f"fixture run: {run['devices']} devices at {run['rate_hz']:g} Hz, speed "
                f"{run['speed']:g}: {run['wall_s']} s to all verified ({run['verified']} "
                f"verified, {run['poses']} poses, review after {run['to_review_s']} s); API "
                f"p50 {run['api_p50_ms']} ms, p99 {run['api_p99_ms']} ms, max "
                f"{run['api_max_ms']} ms over {run['api_requests']} requests"
            )
            seq = None
            if not args.no_sequential:
                seq = one_after_another(client, args.devices, args.speed, args.rate)
                print(
                    f"one after another: {seq['devices']} sessions: {seq['wall_s']} s "
                    f"({seq['verified']} verified; each {seq['each_s']})"
                )
    ok = run["verified"] == args.devices and (seq is None or seq["verified"] == args.devices)
    # the machine's load: API latency here is mostly waiting for a core (and the GIL)
    out = {"bench": "fixture", "ok": ok, "load_avg_1m": round(os.getloadavg()[0], 2), "run": run,
           "sequential": seq, "cores": os.cpu_count()}  # fmt: skip
    if seq is not None:
        out["speedup"] = round(seq["wall_s"] / run["wall_s"], 2)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
