"""Soak (issue 10, point 7): N simulated devices at R Hz calibrated back to back for an hour
against one `station serve`, each session with its cable pulled once while collecting
(`unplug_after` device seconds, `replug_s` wall seconds away), so reconnects arrive every
few minutes per device.

Per session: whether it went `reconnecting` and resumed, its end state, and the samples
missing from its recording outside the reconnect gaps (goal 0). For the server process:
RSS, threads and open file descriptors over time, and the RSS slope over the second half
(a leak shows as a slope; the first minutes are allocator warm-up).

    .venv/bin/python benchmarks/bench_soak.py                      # 8 × 400 Hz, 60 min
    .venv/bin/python benchmarks/bench_soak.py --devices 2 --minutes 3   # a quick check

Prints one line per session, the resource curve every few minutes, then a JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_service import start_server

from station.recordings.imurec import read_imurec


def lost_outside_breaks(path: str, breaks: list[float], gap_s: float = 0.2) -> tuple[int, int]:
    """(samples missing between consecutive recorded samples, gaps ≥ gap_s).

    The step at each reconnect (device time the link was lost, `breaks`) is the gap itself:
    the simulated device's clock pauses while unplugged, so that gap can be a few samples
    short rather than seconds long. Every other missing sample counts as lost.
    """
    t = read_imurec(path).rows[:, 0]
    dt = np.diff(t)
    step = float(np.median(dt))
    at_break = np.zeros(len(dt), bool)
    for tb in breaks:
        at_break |= np.abs(t[:-1] - tb) <= 2 * step
    small = (dt < gap_s) & ~at_break
    missing = np.rint(dt[small] / step).astype(int) - 1
    return int(np.clip(missing, 0, None).sum()), int((dt >= gap_s).sum())


def process_usage(pid: int) -> dict[str, float]:
    """RSS (MB), threads and open file descriptors of a live process, from /proc."""
    status = Path(f"/proc/{pid}/status").read_text().splitlines()
    fields = dict(line.split(":", 1) for line in status if ":" in line)
    return {
        "rss_mb": int(fields["VmRSS"].split()[0]) / 1024,
        "threads": int(fields["Threads"]),
        "fds": len(os.listdir(f"/proc/{pid}/fd")),
    }


def one_session(http: httpx.Client, device: str, serial: str, timeout_s: float) -> dict:
    """Start → (pull, resume) → review → write → done; what happened, and the samples lost."""
    t0 = time.monotonic()
    r = http.post("/api/sessions", json={"device": device, "serial": serial, "reconnect_s": 60})
    r.raise_for_status()
    sid = r.json()["id"]
    went_reconnecting = resumed = wrote = False
    breaks: set[float] = set()
    snap: dict = {}
    while time.monotonic() - t0 < timeout_s:
        try:
            snap = http.get(f"/api/sessions/{sid}").json()
        except httpx.HTTPError:
            time.sleep(0.5)  # the server is busy: ask again, the session goes on
            continue
        went_reconnecting |= snap["state"] == "reconnecting"
        reconnect = snap.get("reconnect") or {}
        resumed |= bool(reconnect.get("resumed"))
        if reconnect.get("t_device_lost") is not None:
            breaks.add(float(reconnect["t_device_lost"]))
        if snap["state"] == "review" and not wrote:
            http.post(f"/api/sessions/{sid}/write", json={"confirm": True}).raise_for_status()
            wrote = True
        if snap["state"] in ("done", "failed", "cancelled"):
            break
        time.sleep(0.25)
    else:
        http.post(f"/api/sessions/{sid}/cancel")
        snap["state"] = "timeout"
    path = (snap.get("recording") or {}).get("path")
    exists = path is not None and Path(path).exists()
    lost, gaps = lost_outside_breaks(path, sorted(breaks)) if exists else (-1, -1)
    return {
        "id": sid,
        "state": snap.get("state"),
        "error": (snap.get("error") or {}).get("code"),
        "went_reconnecting": went_reconnecting,
        "resumed": resumed,
        "poses": (snap.get("progress") or {}).get("poses_done"),
        "lost_outside_gaps": lost,
        "gaps": gaps,
        "recorded": (snap.get("recording") or {}).get("samples"),
        "wall_s": round(time.monotonic() - t0, 1),
    }


def device_loop(
    base: str, k: int, args: argparse.Namespace, deadline: float, out: list, lock
) -> None:
    rng = random.Random(1000 + k)
    n = 0
    with httpx.Client(base_url=base, timeout=30) as http:
        while time.monotonic() < deadline:
            unplug = rng.uniform(*args.unplug_after)
            device = (
                f"sim:?rate={args.rate}&seed={100 + k}&unplug_after={unplug:.1f}"
                f"&replug_s={args.replug_s:g}"
            )
            res = one_session(http, device, f"SOAK-{k}-{n}", args.session_timeout)
            res.update(device=k, n=n, unplug_after_s=round(unplug, 1))
            with lock:
                out.append(res)
                print(
                    f"dev {k} #{n}: {res['state']:<9} {res['error'] or '':<14} "
                    f"reconnect={res['went_reconnecting']} resumed={res['resumed']} "
                    f"poses={res['poses']} lost={res['lost_outside_gaps']} "
                    f"gaps={res['gaps']} {res['wall_s']} s",
                    flush=True,
                )
            n += 1


def slope_per_hour(t_s: np.ndarray, y: np.ndarray) -> float:
    """Least-squares slope of y over t, per hour (0 with fewer than 3 points)."""
    if len(t_s) < 3:
        return 0.0
    return float(np.polyfit(t_s / 3600.0, y, 1)[0])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--devices", type=int, default=8)
    parser.add_argument("--rate", type=int, default=400, help="Hz per device")
    parser.add_argument("--minutes", type=float, default=60.0, help="soak length (wall)")
    parser.add_argument(
        "--unplug-after",
        type=float,
        nargs=2,
        default=(45.0, 150.0),
        metavar=("MIN", "MAX"),
        help="device seconds into each session before its cable is pulled (uniform)",
    )
    parser.add_argument("--replug-s", type=float, default=5.0, help="wall s unplugged")
    parser.add_argument("--session-timeout", type=float, default=900.0)
    parser.add_argument("--sample-s", type=float, default=10.0, help="resource sampling")
    parser.add_argument(
        "--keep-ended",
        type=int,
        default=None,
        help="the station's keep_ended_sessions (default its own, 200): a small store "
        "shows the memory plateau in a short soak",
    )
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="soak-") as tmp:
        extra = (
            {} if args.keep_ended is None else {"STATION_KEEP_ENDED_SESSIONS": str(args.keep_ended)}
        )
        proc, base, _log = start_server(Path(tmp), extra)
        try:
            start = time.monotonic()
            deadline = start + args.minutes * 60
            sessions: list[dict] = []
            lock = threading.Lock()
            threads = [
                threading.Thread(
                    target=device_loop,
                    args=(base, k, args, deadline, sessions, lock),
                    daemon=True,
                )
                for k in range(args.devices)
            ]
            for t in threads:
                t.start()
            curve: list[dict] = []
            next_print = start
            while any(t.is_alive() for t in threads):
                use = process_usage(proc.pid)
                use["t_s"] = round(time.monotonic() - start, 1)
                curve.append(use)
                if time.monotonic() >= next_print:
                    print(
                        f"t={use['t_s']:7.0f} s rss={use['rss_mb']:.0f} MB "
                        f"threads={use['threads']} fds={use['fds']}",
                        flush=True,
                    )
                    next_print += 300
                time.sleep(args.sample_s)
            for t in threads:
                t.join()
            end_use = process_usage(proc.pid)  # all sessions over: what stays behind
        finally:
            proc.terminate()
            proc.wait(30)

    t = np.array([c["t_s"] for c in curve])
    rss = np.array([c["rss_mb"] for c in curve])
    half = t >= t[-1] / 2
    warm = t >= min(120.0, t[-1] / 4)
    summary = {
        "bench": "soak",
        "devices": args.devices,
        "rate_hz": args.rate,
        "minutes": args.minutes,
        "sessions": len(sessions),
        "done": sum(s["state"] == "done" for s in sessions),
        "states": sorted({str(s["state"]) for s in sessions}),
        "errors": sorted({s["error"] for s in sessions if s["error"]}),
        "reconnects": sum(s["went_reconnecting"] for s in sessions),
        "resumed": sum(s["resumed"] for s in sessions),
        "samples_lost_outside_gaps": sum(max(s["lost_outside_gaps"], 0) for s in sessions),
        "recordings_unreadable": sum(s["lost_outside_gaps"] < 0 for s in sessions),
        "samples_recorded": sum(s["recorded"] or 0 for s in sessions),
        "rss_mb_start": round(float(rss[warm][0]), 1),
        "rss_mb_end": round(float(rss[-1]), 1),
        "rss_mb_max": round(float(rss.max()), 1),
        "rss_slope_mb_per_h_second_half": round(slope_per_hour(t[half], rss[half]), 1),
        "rss_curve_mb_every_5min": [
            round(float(rss[np.argmin(np.abs(t - m))]), 1) for m in np.arange(0, t[-1] + 1, 300)
        ],
        "threads_start_end": [curve[0]["threads"], end_use["threads"]],
        "fds_start_end": [curve[0]["fds"], end_use["fds"]],
    }
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
