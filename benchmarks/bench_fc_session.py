"""Flight controllers in one session (issue 9 figures): a rotated 3-IMU ArduPilot board and a
rotated 2-IMU PX4 board, each calibrated in ONE session over MAVLink/TCP against the simulated
vehicle: every IMU's offsets and scales against truth (the full fit's, and the values written:
``stored_*``, obtained as ``stored_values`` says, station/stored_projection.py), start →
verified after the reboot in device and wall seconds, and the device time saved against one
session per IMU.

    .venv/bin/python benchmarks/bench_fc_session.py [--speed 25]

Prints one line per board, then a JSON line.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
from fastapi.testclient import TestClient

from drivers.simulated.device import OperatorConfig
from drivers.simulated.mavlink_vehicle import ROTATED_BOARDS, MavlinkVehicle
from station.api.app import create_app
from station.settings import Settings

BOARDS = ROTATED_BOARDS


def _wait(client: TestClient, sid: str, states: set[str], timeout: float) -> dict:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        snap = client.get(f"/api/sessions/{sid}").json()
        if snap["state"] in states | {"failed", "cancelled"}:
            return snap
        time.sleep(0.1)
    raise TimeoutError(f"{sid} stayed {snap['state']}")


def bench_board(flavour: str, speed: float) -> dict:
    op = OperatorConfig(warmup_s=300.0, hold_s=(5.0, 5.5), move_s=(1.5, 2.0), poses=40)
    vehicle = MavlinkVehicle(
        flavour=flavour, rate_hz=100.0, speed=speed, seed=11, fresh=True, reboot_s=1.0,
        operator=op, **BOARDS[flavour],
    ).start()  # fmt: skip
    try:
        device = vehicle.device_string(profile=flavour)
        if flavour == "px4":
            device += "&accel_id=" + ",".join(map(str, vehicle.detected_acc))
            device += "&gyro_id=" + ",".join(map(str, vehicle.detected_gyro))
        settings = Settings(data_dir=Path(tempfile.mkdtemp()) / "data", station_id="bench")
        with TestClient(create_app(settings), base_url="http://127.0.0.1") as client:
            wall0 = time.monotonic()
            sid = client.post(
                "/api/sessions", json={"device": device, "poses": 14, "warmup_s": 20}
            ).json()["id"]
            vehicle.device.hold_still(0.0)
            snap = _wait(client, sid, {"review"}, 300)
            t_dev0 = min(p["t"][0] for p in snap["poses"] if p.get("t"))
            result = client.get(f"/api/sessions/{sid}/result").json()
            errs = {
                "full_offset": 0.0,
                "full_matrix": 0.0,
                "stored_offset": 0.0,
                "stored_scale": 0.0,
            }
            methods: set[str] = set()  # how the written values were obtained (stored_projection)
            for imu in result["imus"]:
                methods.add(str((imu["target"].get("stored_values") or {}).get("accelerometer")))
                truth = vehicle.intrinsics[imu["sensor"]["instance"]]
                acc = imu["accelerometer"]
                st = imu["target"]["stored_model"]["accelerometer"]
                errs["full_offset"] = max(
                    errs["full_offset"],
                    float(np.abs(np.asarray(acc["offset"]) + truth.acc_bias).max()),
                )
                errs["full_matrix"] = max(
                    errs["full_matrix"],
                    float(np.abs(np.asarray(acc["matrix"]) - truth.acc_matrix).max()),
                )
                errs["stored_offset"] = max(
                    errs["stored_offset"],
                    float(np.abs(np.asarray(st["offset"]) + truth.acc_bias).max()),
                )
                errs["stored_scale"] = max(
                    errs["stored_scale"],
                    float(
                        np.abs(np.diag(np.asarray(st["matrix"])) - np.diag(truth.acc_matrix)).max()
                    ),
                )
            client.post(f"/api/sessions/{sid}/write", json={"confirm": True, "force": True})
            snap = _wait(client, sid, {"done"}, 300)
            wall = time.monotonic() - wall0
            verify = snap["verify"] or {}
            t_dev1 = float(snap["live"]["t_device"] or 0.0)
            review_dev = max(p["t"][1] for p in snap["poses"] if p.get("t")) - t_dev0
            n = len(result["imus"])
            return {
                "board": flavour,
                "imus": n,
                "state": snap["state"],
                "error": (snap.get("error") or {}).get("message"),
                "verified": bool(verify.get("ok")),
                "reboot_ok": bool((verify.get("reboot") or {}).get("ok")),
                "device_checks_pass": all(c["pass"] for c in verify.get("device_checks", [])),
                "relearned_at_boot": len((verify.get("reboot") or {}).get("relearned", [])),
                **{f"{k}_err_max": v for k, v in errs.items()},
                "stored_values": sorted(methods),
                "collect_device_s": round(review_dev, 1),
                "start_to_verified_wall_s": round(wall, 1),
                "device_clock_at_end_s": round(t_dev1, 1),
                "device_s_saved_vs_one_session_per_imu": round(review_dev * (n - 1), 1),
            }
    finally:
        vehicle.stop()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speed", type=float, default=25.0, help="device clock / wall clock (25)")
    ap.add_argument("--boards", default="ardupilot,px4", help="which boards (ardupilot,px4)")
    args = ap.parse_args()
    out = [bench_board(f, args.speed) for f in args.boards.split(",")]
    for row in out:
        print(", ".join(f"{k}={v}" for k, v in row.items()))
    print(json.dumps({"bench": "fc_session", "speed": args.speed, "boards": out}))


if __name__ == "__main__":
    main()
