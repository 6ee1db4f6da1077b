"""Service figures through the HTTP API of a real `station serve` process.

1. A whole calibration of the simulated device (default plan) with its clock at
   10× real time: wall time from POST /api/sessions to `done` (write confirmed
   as soon as the review is in).
2. N simulated devices (default 8) at 400 Hz, real-time clocks, in concurrent
   sessions, each with an event-stream client attached (as the bench page does),
   while a client polls the API: lost and dropped samples per session (must be
   0), API latency p50/p99 (p99 must stay under 100 ms), the server's CPU share.

Usage: .venv/bin/python benchmarks/bench_service.py [--devices 8] [--duration 30]
Prints the figures, then one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[1]
CLK_TCK = os.sysconf("SC_CLK_TCK")


def start_server(
    data_dir: Path, extra_env: dict[str, str] | None = None
) -> tuple[subprocess.Popen, str, Path]:
    log = data_dir / "serve.log"
    env = {k: v for k, v in os.environ.items() if not k.startswith("STATION_")}
    env.update(STATION_DATA_DIR=str(data_dir), STATION_ID="bench", STATION_LOG_LEVEL="warning")
    env.update(extra_env or {})
    proc = subprocess.Popen(
        [sys.executable, "-m", "station", "serve", "--port", "0", "--log-level", "info"],
        cwd=REPO,
        env=env,
        stdout=log.open("w"),
        stderr=subprocess.STDOUT,
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        match = re.search(
            r"(?:Uvicorn running on|serving on \S+ port \d+,) (http://[0-9.:]+)", log.read_text()
        )
        if match:
            return proc, match.group(1), log
        if proc.poll() is not None:
            break
        time.sleep(0.1)
    proc.kill()
    raise SystemExit(f"station serve did not start:\n{log.read_text()}")


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process and its threads, s."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def whole_calibration(http: httpx.Client, speed: float) -> dict:
    t0 = time.perf_counter()
    r = http.post(
        "/api/sessions", json={"device": f"sim:?speed={speed:g}&seed=11", "serial": "BENCH-1"}
    )
    r.raise_for_status()
    sid = r.json()["id"]
    wrote = False
    states: dict[str, float] = {}
    while True:
        snap = http.get(f"/api/sessions/{sid}").json()
        states.setdefault(snap["state"], round(time.perf_counter() - t0, 2))
        if snap["state"] == "review" and not wrote:
            http.post(f"/api/sessions/{sid}/write", json={"confirm": True}).raise_for_status()
            wrote = True
        if snap["state"] in ("done", "failed", "cancelled"):
            break
        if time.perf_counter() - t0 > 600:
            raise SystemExit("the calibration did not finish in 600 s")
        time.sleep(0.05)
    wall = time.perf_counter() - t0
    device_s = snap["live"].get("t_device") if isinstance(snap.get("live"), dict) else None
    return {
        "state": snap["state"],
        "error": snap["error"],
        "wall_s": round(wall, 2),
        "device_s": device_s,
        "poses": snap["progress"]["poses_done"],
        "state_times_s": states,
        "fit_s": (http.get(f"/api/sessions/{sid}/result").json().get("timings_s") or {}).get(
            "total"
        ),
    }


def server_fraction_under(metrics: str, limit_s: float) -> float | None:
    """From /metrics: the share of GET session reads the server answered within ``limit_s``
    (its own histogram, without the client's scheduling delays)."""
    total = under = None
    for line in metrics.splitlines():
        if (
            not line.startswith("station_http_request_duration_seconds_bucket{")
            or 'method="GET"' not in line
        ):
            continue
        if 'route="/api/sessions/{session_id}"' not in line or 'status="200"' not in line:
            continue
        le = re.search(r'le="([^"]+)"', line).group(1)
        value = float(line.rsplit(" ", 1)[1])
        if le == "+Inf":
            total = (total or 0) + value
        elif float(le) == limit_s:
            under = (under or 0) + value
    return None if not total or under is None else round(under / total, 4)


def sse_reader(base: str, sid: str, stop: threading.Event, counts: dict) -> None:
    with (
        httpx.Client(base_url=base, timeout=None) as http,
        http.stream("GET", f"/api/sessions/{sid}/events") as r,
    ):
        for line in r.iter_lines():
            if line.startswith("event: "):
                counts[sid] = counts.get(sid, 0) + 1
            if stop.is_set():
                return


def concurrent(base: str, pid: int, devices: int, rate: int, duration: float) -> dict:
    with httpx.Client(base_url=base, timeout=10) as http:
        sids = []
        for k in range(devices):
            r = http.post(
                "/api/sessions",
                json={
                    "device": f"sim:?rate={rate}&seed={100 + k}",
                    "warmup_s": 5,
                    "serial": f"B-{k}",
                },
            )
            r.raise_for_status()
            sids.append(r.json()["id"])
        stop = threading.Event()
        counts: dict[str, int] = {}
        readers = [
            threading.Thread(target=sse_reader, args=(base, s, stop, counts), daemon=True)
            for s in sids
        ]
        for t in readers:
            t.start()
        # wait until every session streams, then measure
        deadline = time.monotonic() + 30
        while any(
            http.get(f"/api/sessions/{s}").json()["state"] in ("connecting", "warmup") for s in sids
        ):
            if time.monotonic() > deadline:
                raise SystemExit("sessions did not start streaming")
            time.sleep(0.2)
        snaps0 = {s: http.get(f"/api/sessions/{s}").json() for s in sids}
        cpu0, t0 = cpu_seconds(pid), time.perf_counter()
        latencies: list[float] = []
        k = 0
        while time.perf_counter() - t0 < duration:
            path = f"/api/sessions/{sids[k % len(sids)]}" if k % 4 else "/api/sessions"
            a = time.perf_counter()
            http.get(path).raise_for_status()
            latencies.append(time.perf_counter() - a)
            k += 1
            time.sleep(0.02)
        wall = time.perf_counter() - t0
        cpu = cpu_seconds(pid) - cpu0
        server_share = server_fraction_under(http.get("/metrics").text, 0.1)
        snaps = {s: http.get(f"/api/sessions/{s}").json() for s in sids}
        stop.set()
        for s in sids:
            http.post(f"/api/sessions/{s}/cancel")
    lat = np.array(latencies) * 1000
    per = []
    for s in sids:
        st, st0 = snaps[s]["stats"], snaps0[s]["stats"]
        per.append(
            {
                "state": snaps[s]["state"],
                "samples": st["samples"] - st0["samples"],
                "lost": st["lost_samples"],
                "dropped": st["dropped_samples"],
                "gaps": st["gaps"],
                "recorded": (snaps[s].get("recording") or {}).get("samples"),
                "events": counts.get(s, 0),
            }
        )
    expected = rate * wall
    return {
        "devices": devices,
        "rate_hz": rate,
        "window_s": round(wall, 1),
        "samples_per_device_min": min(p["samples"] for p in per),
        "samples_expected_per_device": round(expected),
        "lost_samples": sum(p["lost"] for p in per),
        "dropped_samples": sum(p["dropped"] for p in per),
        "gaps": sum(p["gaps"] for p in per),
        "states": sorted({p["state"] for p in per}),
        "sse_events_min": min(p["events"] for p in per),
        "api_requests": len(latencies),
        "api_p50_ms": round(float(np.percentile(lat, 50)), 2),
        "api_p99_ms": round(float(np.percentile(lat, 99)), 2),
        "api_max_ms": round(float(lat.max()), 2),
        "server_side_share_under_100ms": server_share,
        "server_cpu_share_of_one_core": round(cpu / wall, 3),
        "server_cpu_share_of_machine": round(cpu / wall / (os.cpu_count() or 1), 3),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--devices", type=int, default=8)
    parser.add_argument("--rate", type=int, default=400)
    parser.add_argument("--duration", type=float, default=30.0, help="wall s of the concurrent run")
    parser.add_argument("--speed", type=float, default=10.0, help="device clock / wall clock")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-service-") as tmp:
        proc, base, _log = start_server(Path(tmp))
        try:
            with httpx.Client(base_url=base, timeout=30) as http:
                whole = whole_calibration(http, args.speed)
            print(
                f"whole calibration at {args.speed:g}x: {whole['state']} in {whole['wall_s']} s wall "
                f"({whole['poses']} poses, device clock {whole['device_s']} s, fit {whole['fit_s']} s)"
            )
            print(f"  states reached at (wall s): {whole['state_times_s']}")
            conc = concurrent(base, proc.pid, args.devices, args.rate, args.duration)
        finally:
            proc.terminate()
            proc.wait(30)
    print(
        f"{conc['devices']} devices at {conc['rate_hz']} Hz for {conc['window_s']} s: "
        f"lost {conc['lost_samples']}, dropped {conc['dropped_samples']}, gaps {conc['gaps']}, "
        f"min samples/device {conc['samples_per_device_min']} (expected ~{conc['samples_expected_per_device']})"
    )
    print(
        f"  API latency over {conc['api_requests']} requests: p50 {conc['api_p50_ms']} ms, "
        f"p99 {conc['api_p99_ms']} ms, max {conc['api_max_ms']} ms; server side: "
        f"{conc['server_side_share_under_100ms']} of session reads under 100 ms"
    )
    print(
        f"  server CPU: {100 * conc['server_cpu_share_of_one_core']:.1f}% of one core "
        f"({100 * conc['server_cpu_share_of_machine']:.1f}% of the machine); "
        f"event-stream events per client >= {conc['sse_events_min']}"
    )
    ok = (
        whole["state"] == "done"
        and conc["lost_samples"] == 0
        and conc["dropped_samples"] == 0
        and conc["api_p99_ms"] < 100
    )
    print(
        json.dumps({"bench": "service", "ok": ok, "whole_calibration": whole, "concurrent": conc})
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
