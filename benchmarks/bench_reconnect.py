"""Nothing lost (issue 10 figures): unplug/replug while collecting, per transport (the
embedded sim, MAVLink over TCP, MAVLink over UDP, serial — the simulated CSV and VectorNav
devices on a pty, unplugged and back at the same stable path — and DroneCAN on a python-can
virtual bus, the node falling silent and put back): time to resume, poses kept, samples lost
outside the gap; and a hard kill of `station serve` while collecting: time until the session
collects again, poses kept.

    .venv/bin/python benchmarks/bench_reconnect.py [--cases sim,mavlink,serial,can,kill]

Prints one line per case, then a JSON line.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
from fastapi.testclient import TestClient

from drivers.simulated.can_node import _SHARED, SimulatedCanNode
from drivers.simulated.device import OperatorConfig
from drivers.simulated.mavlink_vehicle import MavlinkVehicle
from drivers.simulated.serial_peer import SerialPeer
from station.api.app import create_app
from station.recordings.imurec import read_imurec
from station.settings import Settings

REPO = Path(__file__).resolve().parents[1]


def _snap(client, sid: str) -> dict:
    return client.get(f"/api/sessions/{sid}").json()


def _wait(client, sid: str, cond, timeout: float) -> dict:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        snap = _snap(client, sid)
        if cond(snap) or snap["state"] in ("failed", "cancelled"):
            return snap
        time.sleep(0.05)
    raise TimeoutError(sid)


def _lost_outside_gaps(path: str, gap_s: float = 0.2) -> tuple[int, int]:
    """(samples missing between consecutive samples, not counting gaps ≥ gap_s; gaps)."""
    t = read_imurec(path).rows[:, 0]
    dt = np.diff(t)
    step = float(np.median(dt))
    small = dt < gap_s
    missing = np.rint(dt[small] / step).astype(int) - 1
    return int(np.clip(missing, 0, None).sum()), int((~small).sum())


def reconnect_case(name: str, device: str, pull, put_back, client) -> dict:
    row = _reconnect_case(name, device, pull, put_back, client)
    print(", ".join(f"{k}={v}" for k, v in row.items()), flush=True)
    return row


def _reconnect_case(name: str, device: str, pull, put_back, client) -> dict:
    sid = client.post(
        "/api/sessions", json={"device": device, "poses": 14, "warmup_s": 20, "reconnect_s": 60}
    ).json()["id"]
    snap = _wait(client, sid, lambda s: s["progress"]["poses_done"] >= 4, 120)
    if snap["state"] in ("failed", "cancelled"):
        return {"case": name, "state": snap["state"], "error": snap["error"]}
    before = snap["progress"]["poses_done"]
    t0 = time.monotonic()
    pull()
    # (the sim pulls itself: on a loaded machine it may be back before this looks)
    _wait(client, sid, lambda s: s["state"] == "reconnecting" or s.get("reconnect"), 60)
    put_back()
    t_back = time.monotonic()
    snap = _wait(client, sid, lambda s: (s.get("reconnect") or {}).get("resumed"), 60)
    resume_s = time.monotonic() - t0
    after_back_s = time.monotonic() - t_back
    snap = _wait(client, sid, lambda s: s["state"] == "review", 180)
    if snap["state"] != "review":  # a row that says what went wrong, not a traceback
        return {"case": name, "state": snap["state"], "error": snap["error"]}
    lost, gaps = _lost_outside_gaps(snap["recording"]["path"])
    return {
        "case": name,
        "state": snap["state"],
        "poses_before_pull": before,
        "poses_at_review": snap["progress"]["poses_done"],
        "poses_kept": snap["progress"]["poses_done"] >= before,
        "time_to_resume_wall_s": round(resume_s, 2),
        "resume_after_put_back_wall_s": round(after_back_s, 2),
        "samples_lost_outside_gap": lost,
        "gaps": gaps,
    }


def mavlink_case(udp: bool, client) -> dict:
    v = MavlinkVehicle(
        flavour="ardupilot", rate_hz=100.0, speed=25.0, seed=7, imus=1, udp=udp,
        operator=OperatorConfig(warmup_s=300.0, hold_s=(5.0, 5.5), move_s=(1.5, 2.0)),
    ).start()  # fmt: skip
    try:
        device = v.device_string(profile="ardupilot", link_timeout=3)
        v.device.hold_still(0.0)
        return reconnect_case(
            "mavlink-udp" if udp else "mavlink-tcp",
            device,
            v.unplug,
            (lambda: (time.sleep(1.0), v.resume())) if udp else (lambda: None),
            client,
        )
    finally:
        v.stop()


def serial_case(fmt: str, power_cycle: bool, client) -> dict:
    """The simulated serial device (station firmware) at 50 Hz × 20; the stable path is a
    symlink the peer points at its current pty (as udev's /dev/serial/by-id)."""
    link = Path(tempfile.mkdtemp()) / f"usb-Station_SIM_IMU_{fmt}-if00-port0"
    peer = SerialPeer(fmt, rate_hz=50.0, speed=20.0, seed=31, warmup_s=60.0, link=str(link))
    peer.start()
    try:
        return reconnect_case(
            f"serial-{fmt}" + ("-power-cycled" if power_cycle else ""),
            f"serial:{peer.path}?baud=921600&format={fmt}&rate=50&param_timeout=1",
            peer.unplug,
            lambda: (time.sleep(1.0), peer.replug(power_cycle=power_cycle)),
            client,
        )
    finally:
        peer.stop()


def can_case(power_cycle: bool, client) -> dict:
    """The in-process simulated DroneCAN node (simulate=1) on a virtual bus, 50 Hz × 50:
    pulled = it falls silent (its NodeStatus stops; offline after 3 s)."""
    channel = f"bench-{time.monotonic_ns()}"

    def node() -> SimulatedCanNode:
        return next(n for key, n in _SHARED.items() if key[0] == f"virtual:{channel}")

    try:
        return reconnect_case(
            "dronecan" + ("-power-cycled" if power_cycle else ""),
            f"can:virtual:{channel}?protocol=dronecan&node=42&simulate=1&speed=50&seed=3&rate=50"
            "&timeout=2",  # a loaded machine: the node answers late, not never
            lambda: node().unplug(),
            lambda: (time.sleep(1.0), node().replug(power_cycle=power_cycle)),
            client,
        )
    finally:
        SimulatedCanNode.stop_shared()


def kill_case() -> dict:
    data = Path(tempfile.mkdtemp()) / "data"

    def serve() -> tuple[subprocess.Popen, str]:
        log = data.parent / f"serve-{time.monotonic_ns()}.log"
        env = {k: v for k, v in os.environ.items() if not k.startswith("STATION_")}
        env.update(STATION_DATA_DIR=str(data), STATION_ID="bench")
        proc = subprocess.Popen(
            [sys.executable, "-m", "station", "serve", "--port", "0"],
            cwd=REPO, env=env, stdout=log.open("w"), stderr=subprocess.STDOUT,
        )  # fmt: skip
        end = time.monotonic() + 30
        while time.monotonic() < end:
            m = re.search(
                r"(?:Uvicorn running on|serving on \S+ port \d+,) (http://[0-9.:]+)",
                log.read_text(),
            )
            if m:
                return proc, m.group(1)
            time.sleep(0.05)
        raise RuntimeError(log.read_text())

    proc, base = serve()
    with httpx.Client(base_url=base, timeout=10) as http:
        sid = http.post(
            "/api/sessions", json={"device": "sim:?speed=20&seed=6", "warmup_s": 5, "poses": 14}
        ).json()["id"]
        snap = _wait(http, sid, lambda s: s["progress"]["poses_done"] >= 4, 120)
        time.sleep(1.0)  # on disk
        before = _snap(http, sid)["progress"]["poses_done"]
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    t0 = time.monotonic()
    proc, base = serve()
    try:
        with httpx.Client(base_url=base, timeout=10) as http:
            snap = _wait(http, sid, lambda s: s["state"] == "collecting", 60)
            back_s = time.monotonic() - t0
            return {
                "case": "kill -9 + restart (sim)",
                "state": snap["state"],
                "poses_before_kill": before,
                "poses_after_restart": snap["progress"]["poses_done"],
                "time_to_collecting_wall_s": round(back_s, 2),
            }
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(20)


CASES = ("sim", "mavlink", "serial", "can", "kill")


def main(argv: list[str] | None = None) -> None:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--cases", default=",".join(CASES), help=f"comma-separated subset of {', '.join(CASES)}"
    )
    want = set(ap.parse_args(argv).cases.split(","))
    out = []
    settings = Settings(data_dir=Path(tempfile.mkdtemp()) / "data", station_id="bench")
    with TestClient(create_app(settings), base_url="http://127.0.0.1") as client:
        if "sim" in want:
            out.append(
                reconnect_case(
                    "sim",
                    "sim:?speed=50&seed=4&unplug_after=60&replug_s=2",
                    lambda: None,
                    lambda: None,
                    client,
                )
            )
        if "mavlink" in want:
            out.append(mavlink_case(False, client))
            out.append(mavlink_case(True, client))
        if "serial" in want:
            out.append(serial_case("csv", True, client))
            out.append(serial_case("vectornav", False, client))
        if "can" in want:
            out.append(can_case(True, client))
            out.append(can_case(False, client))
    if "kill" in want:
        out.append(kill_case())
        print(", ".join(f"{k}={v}" for k, v in out[-1].items()), flush=True)
    print(json.dumps({"bench": "reconnect", "cases": out}))


if __name__ == "__main__":
    main()
