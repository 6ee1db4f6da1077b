"""Session engine figures (no HTTP): run with ``.venv/bin/python benchmarks/bench_sessions.py``.

1. One whole calibration of ``sim:`` through SessionManager, create → done, with
   the device clock at 10× real time (and 50×): wall time.
2. N simulated devices at 400 Hz (real time) in concurrent sessions for a while:
   lost/dropped samples, CPU share of this process (one core = 1.0), and the
   latency of ``session.snapshot()`` (what every API GET does) while they stream.

Prints the figures and finishes with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import resource
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from station.sessions import CreateSession, SessionManager


def _manager(tmp: Path) -> SessionManager:
    return SessionManager(
        SimpleNamespace(data_dir=tmp, gravity=9.80665, station_id="bench"), None, {}
    )


def whole_calibration(speed: float, seed: int = 3) -> dict:
    with tempfile.TemporaryDirectory() as d:
        m = _manager(Path(d))
        t0 = time.monotonic()
        s = m.create(
            CreateSession(device=f"sim:?speed={speed:g}&seed={seed}", poses=24, warmup_s=30)
        )
        if not s.wait_for({"review"}, 600):
            raise SystemExit(f"no review: {s.snapshot()['error']}")
        t_review = time.monotonic() - t0
        m.write(s.id, confirm=True)
        s.wait_for({"done"}, 120)
        wall = time.monotonic() - t0
        snap = s.snapshot()
        m.close()
    return {
        "speed": speed,
        "state": snap["state"],
        "wall_s": round(wall, 2),
        "to_review_s": round(t_review, 2),
        "device_s": snap["live"]["t_device"],
        "poses": snap["progress"]["poses_done"],
        "fit_wall_s": (s.result() or {}).get("fit_wall_s"),
    }


def concurrent(n: int, rate: float, seconds: float) -> dict:
    with tempfile.TemporaryDirectory() as d:
        m = _manager(Path(d))
        sessions = [
            m.create(
                CreateSession(device=f"sim:?rate={rate:g}&speed=1&seed={k}", poses=24, warmup_s=10)
            )
            for k in range(n)
        ]
        time.sleep(12.0)  # connected, warmed up (10 s) and collecting
        r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
        lat = []
        while time.monotonic() - t0 < seconds:
            for s in sessions:
                a = time.perf_counter()
                s.snapshot()
                lat.append(time.perf_counter() - a)
            time.sleep(0.05)
        r1, t1 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
        snaps = [s.snapshot() for s in sessions]
        m.close()
    cpu = (r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime) / (t1 - t0)
    lat_ms = np.array(lat) * 1e3
    return {
        "devices": n,
        "rate_hz": rate,
        "seconds": seconds,
        "states": sorted({s["state"] for s in snaps}),
        "samples": int(sum(s["stats"]["samples"] for s in snaps)),
        "lost_samples": int(sum(s["stats"]["lost_samples"] for s in snaps)),
        "dropped_samples": int(sum(s["stats"]["dropped_samples"] for s in snaps)),
        "cpu_share": round(cpu, 3),
        "snapshot_p99_ms": round(float(np.percentile(lat_ms, 99)), 3),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--devices", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=30.0)
    args = ap.parse_args()
    out = {"whole": [whole_calibration(10.0), whole_calibration(50.0)]}
    for w in out["whole"]:
        print(
            f"whole calibration at {w['speed']:g}x: {w['state']} in {w['wall_s']} s wall "
            f"(review after {w['to_review_s']} s, {w['device_s']:.0f} s device, {w['poses']} poses, "
            f"fit {w['fit_wall_s']} s)"
        )
    c = concurrent(args.devices, 400.0, args.seconds)
    out["concurrent"] = c
    print(
        f"{c['devices']} devices at {c['rate_hz']:g} Hz for {c['seconds']:g} s: {c['samples']} samples, "
        f"lost {c['lost_samples']}, dropped {c['dropped_samples']}, CPU {c['cpu_share']:.2f} core, "
        f"snapshot p99 {c['snapshot_p99_ms']} ms"
    )
    print(json.dumps({"bench": "sessions", **out}))


if __name__ == "__main__":
    main()
