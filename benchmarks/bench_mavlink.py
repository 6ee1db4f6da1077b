"""MAVLink driver figures: decode rate, 1 kHz streaming over TCP and UDP, a full ArduPilot write.

Run: .venv/bin/python benchmarks/bench_mavlink.py [--duration 60] [--udp-duration 10] [--messages 200000]

1. HIGHRES_IMU decode on one core: a pre-encoded buffer of messages through the
   driver's own path (bulk FrameParser → per-source arrays → clock tracker →
   un-applied correction), timed without threads or sockets. Needed ≥ 20 000 msg/s.
2. 1 kHz over TCP for --duration s: the simulated vehicle in a separate process
   (`station simulate mavlink --rate 1000`), the driver here. Lost samples are
   counted from the device timestamps (first..last at 1 ms); CPU share = process
   CPU time / wall time, for the driver's process and the vehicle's.
   Then the same over UDP for --udp-duration s: the vehicle sends to the station
   (`station simulate mavlink --udp-out 127.0.0.1:PORT`, one HIGHRES_IMU per
   datagram, as mavproxy --out forwards them), the driver listens (`udpin:`).
3. A full ArduPilot calibration write (9 params + INS_ACC_ID, each verified by its
   echo, then saved) against the simulated vehicle while it streams at 200 Hz.
4. Every IMU of a rotated board from one pose sequence (--skip-boards to leave out):
   a three-IMU ArduPilot (AHRS_ORIENTATION custom, CUST_ROT1 10/-25/130°, every
   sensor's INS_ACCn_ID to re-save) and a two-IMU PX4 (SENS_BOARD_ROT 44 with trims,
   slots swapped, found by device id), simulated operator posing 24+ poses. One
   connection streams all IMUs (un-rotated, un-corrected), the engine fits each
   (full model and the stored scale_bias/bias model), the station writes each IMU's
   params (+ ids), reboots the vehicle and asks its pre-arm verdict. Figures: each
   IMU's errors against the simulator's truth, start → verified in device and wall
   seconds, and the time one session per IMU would take instead (N × collection).
   This is the driver-and-engine path; the session (lead's) adds its own states.

Prints the figures, then one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import all as mav

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from drivers.base import SampleBatch  # noqa: E402
from drivers.convention import Correction  # noqa: E402
from drivers.mavlink.stream import HIGHRES, ClockTracker, FrameParser, decode_imu  # noqa: E402
from drivers.registry import open_driver  # noqa: E402
from drivers.simulated.device import OperatorConfig  # noqa: E402
from drivers.simulated.mavlink_vehicle import MavlinkVehicle  # noqa: E402


def bench_decode(n: int) -> dict[str, float]:
    tx = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    rng = np.random.default_rng(0)
    vals = rng.normal(0, 5, (n, 6)).tolist()
    frames = []
    for k in range(n):
        m = mav.MAVLink_highres_imu_message(
            1000 * k, *vals[k], 0.0, 0.0, 0.0, 1013.0, 0.0, 0.0, 25.0, 0x1E3F, 0
        )
        frames.append(m.pack(tx))
        tx.seq = (tx.seq + 1) % 256
    data = b"".join(frames)
    corr = Correction(accel_matrix=np.diag([1.01, 0.99, 1.0]), accel_offset=np.array([0.1, 0, 0]))
    best = 0.0
    for _ in range(3):
        parser, clock, samples = FrameParser(), ClockTracker(1e-6), 0
        t0 = time.process_time()
        for i in range(0, len(data), 16384):  # ~370 messages a read, like a busy link
            msgs = [m for m in parser.feed(data[i : i + 16384]) if m._type == HIGHRES and m.id == 0]
            if msgs:
                arr = decode_imu(HIGHRES, msgs)
                t, _ = clock.convert(arr.ticks)
                acc, gyr = corr.unapply(arr.accel, arr.gyro)
                samples += len(SampleBatch(t, acc, gyr, arr.temp))
        dt = time.process_time() - t0
        assert samples == n
        best = max(best, n / dt)
    return {"decode_msgs_per_s": best, "bytes_per_msg": len(data) / n}


def proc_cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def bench_stream(duration: float, udp: bool = False) -> dict[str, float]:
    where = ["--udp-out", f"127.0.0.1:{free_udp_port()}"] if udp else ["--port", "0"]
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "station",
            "simulate",
            "mavlink",
            *where,
            "--rate",
            "1000",
            "--imus",
            "1",
            "--seed",
            "3",
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stdout.readline()
        device = line.rsplit("device string: ", 1)[1].strip().split("?", 1)[0]
        driver = open_driver(f"{device}?rate=1000")
        driver.open()
        driver.start(1000)
        first = driver.read(timeout=5.0)
        assert first is not None, "no samples"
        ts = [first.t]
        cpu0, sim0, wall0 = time.process_time(), proc_cpu_s(proc.pid), time.monotonic()
        while time.monotonic() - wall0 < duration:
            b = driver.read(timeout=0.5)
            if b is not None:
                ts.append(b.t)
        cpu = time.process_time() - cpu0
        sim_cpu = proc_cpu_s(proc.pid) - sim0
        wall = time.monotonic() - wall0
        stats = driver.stats.as_dict()
        driver.stop()
        driver.close()
    finally:
        proc.terminate()
        proc.wait(timeout=5)
    t = np.concatenate(ts)
    expected = round((t[-1] - t[0]) * 1000) + 1
    return {
        "stream_s": wall,
        "stream_samples": int(t.size),
        "stream_expected": expected,
        "stream_lost": expected - int(t.size),
        "stream_gaps": stats["gaps"],
        "stream_dropped": stats["dropped_samples"],
        "stream_malformed": stats["malformed"],
        "driver_cpu_share": cpu / wall,
        "vehicle_cpu_share": sim_cpu / wall,
    }


def bench_write(repeats: int = 5) -> dict[str, float]:
    times = []
    with MavlinkVehicle(rate_hz=200, fresh=True, seed=2) as vehicle:
        driver = open_driver(vehicle.device_string(profile="ardupilot"))
        driver.open()
        driver.start(200)
        conv = driver.convention()
        current = {conv.acc_id: driver.get_param(conv.acc_id)}
        rng = np.random.default_rng(1)
        for _ in range(repeats):
            target = Correction(
                accel_matrix=np.diag(1 + rng.normal(0, 0.01, 3)),
                accel_offset=rng.normal(0, 0.2, 3),
                gyro_offset=rng.normal(0, 0.01, 3),
            )
            writes = {**conv.to_params(target), **conv.extra_writes(current)}
            t0 = time.perf_counter()
            for name, value in writes.items():
                driver.set_param(name, value)  # verified against the echo inside
            driver.save_params()
            times.append(time.perf_counter() - t0)
        driver.stop()
        driver.close()
    return {
        "write_params": len(writes),
        "write_s_median": float(np.median(times)),
        "write_s_max": float(np.max(times)),
    }


def bench_board(flavour: str, speed: float = 15.0) -> dict[str, float]:
    """Section 4 for one flavour; returns flat figures prefixed by the flavour."""
    from station.calibration import FitOptions, calibrate

    if flavour == "ardupilot":
        cfg = {"imus": 3, "board_rotation": 101, "custom_rpy": (10.0, -25.0, 130.0)}
    else:
        cfg = {"imus": 2, "board_rotation": 44, "board_trims": (1.5, -2.0, 4.0),
               "px4_swap_slots": True}  # fmt: skip
    warmup = 30.0
    op = OperatorConfig(warmup_s=warmup + 5, hold_s=(5.0, 5.5), move_s=(1.5, 2.0), poses=26)
    vehicle = MavlinkVehicle(
        flavour=flavour, rate_hz=100.0, speed=speed, seed=11, fresh=True, reboot_s=2.0,
        operator=op, **cfg,
    ).start()  # fmt: skip
    wall0 = time.perf_counter()
    try:
        options = "&param_timeout=1.0"
        if flavour == "px4":
            options += "&accel_id=" + ",".join(map(str, vehicle.detected_acc))
            options += "&gyro_id=" + ",".join(map(str, vehicle.detected_gyro))
        driver = open_driver(vehicle.device_string(profile=flavour) + options)
        driver.open()
        imus = driver.info.imu_instances()
        driver.start(100)
        collect_s = warmup + 5 + 27 * 7.0  # device seconds: still start + the poses
        got: dict[int, list[SampleBatch]] = {i: [] for i in imus}
        t_first = None
        while True:
            b = driver.read(timeout=1.0)
            if b is None:
                continue
            got[b.imu].append(b)
            t_first = b.t[0] if t_first is None else t_first
            if b.imu == imus[0] and b.t[-1] - t_first >= collect_s:
                break
        driver.stop()
        wall_collect = time.perf_counter() - wall0
        out: dict[str, float] = {}
        fit_opts = FitOptions(accel_model="scale_bias", gyro_model="bias")
        worst = {"off": 0.0, "scale": 0.0, "full_off": 0.0, "full_m": 0.0}
        writes: dict[str, float] = {}
        for imu in imus:
            batch = SampleBatch.concat(got[imu])
            truth = vehicle.intrinsics[imu]
            g = vehicle.device.gravity
            full = calibrate(batch.t, batch.accel, batch.gyro, gravity=g, init_s=warmup)
            stored = calibrate(batch.t, batch.accel, batch.gyro, gravity=g, init_s=warmup,
                               options=fit_opts)  # fmt: skip
            worst["full_off"] = max(
                worst["full_off"], float(np.abs(full.accel_offset + truth.acc_bias).max())
            )
            worst["full_m"] = max(
                worst["full_m"], float(np.abs(full.accel_matrix - truth.acc_matrix).max())
            )
            worst["off"] = max(
                worst["off"], float(np.abs(stored.accel_offset + truth.acc_bias).max())
            )
            worst["scale"] = max(
                worst["scale"],
                float(np.abs(np.diag(stored.accel_matrix) - np.diag(truth.acc_matrix)).max()),
            )
            conv = driver.convention(imu)
            corr = Correction(
                accel_matrix=np.diag(np.diag(stored.accel_matrix)),
                accel_offset=stored.accel_offset,
                gyro_offset=stored.gyro_offset,
            )
            writes.update(conv.to_params(corr))
            writes.update(conv.extra_writes({}))
        before = driver.device_checks()
        for name, value in writes.items():
            driver.set_param(name, value)
        driver.save_params()
        driver.reboot(timeout_s=30)
        checks = driver.device_checks()
        verified = all(c["pass"] for c in checks if c["name"] in ("prearm", "imu_calibration"))
        wall = time.perf_counter() - wall0
        device_s = collect_s + wall * 0  # the collection is what runs on the device clock
        out.update(
            imus=len(imus),
            stored_offset_err_max=worst["off"],
            stored_scale_err_max=worst["scale"],
            full_offset_err_max=worst["full_off"],
            full_matrix_err_max=worst["full_m"],
            params_written=len(writes),
            prearm_before=float(all(c["pass"] for c in before if c["name"] == "prearm")),
            verified_after_reboot=float(verified),
            device_s=device_s,
            wall_collect_s=wall_collect,
            wall_s=wall,
            device_s_one_session_per_imu=device_s * len(imus),
            device_s_saved=device_s * (len(imus) - 1),
        )
        driver.close()
        return {f"{flavour}_{k}": v for k, v in out.items()}
    finally:
        vehicle.stop()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="1 kHz streaming time, s (60)")
    ap.add_argument("--udp-duration", type=float, default=10.0, help="1 kHz over UDP, s (10)")
    ap.add_argument("--messages", type=int, default=200_000, help="messages to decode (200000)")
    ap.add_argument("--skip-boards", action="store_true", help="leave out section 4")
    ap.add_argument("--only-boards", action="store_true", help="only section 4")
    args = ap.parse_args()
    out: dict[str, float] = {}
    if not args.skip_boards:
        for flavour in ("ardupilot", "px4"):
            fig = bench_board(flavour)
            out.update(fig)
            f = {k.split("_", 1)[1]: v for k, v in fig.items()}
            print(
                f"{flavour}: {f['imus']:.0f} IMUs, rotated board, one pose sequence: stored model "
                f"offsets within {f['stored_offset_err_max']:.4f} m/s², scales within "
                f"{f['stored_scale_err_max']:.1e} of truth (full model: offsets "
                f"{f['full_offset_err_max']:.4f}, matrix {f['full_matrix_err_max']:.1e}); "
                f"{f['params_written']:.0f} params written, pre-arm before "
                f"{'pass' if f['prearm_before'] else 'fail'}, verified after reboot: "
                f"{bool(f['verified_after_reboot'])}; {f['device_s']:.0f} device s "
                f"(one session per IMU: {f['device_s_one_session_per_imu']:.0f} s, "
                f"{f['device_s_saved']:.0f} s saved), {f['wall_s']:.1f} wall s "
                f"(collection {f['wall_collect_s']:.1f} s)"
            )
        if args.only_boards:
            print(json.dumps({"benchmark": "mavlink", **out}))
            return
    out.update(bench_decode(args.messages))
    print(
        f"HIGHRES_IMU decode, one core: {out['decode_msgs_per_s']:,.0f} msg/s "
        f"({out['bytes_per_msg']:.0f} B/msg; needed >= 20,000)"
    )
    out.update(bench_write())
    print(
        f"ArduPilot calibration write ({out['write_params']} params, each verified, saved): "
        f"median {out['write_s_median'] * 1000:.1f} ms, max {out['write_s_max'] * 1000:.1f} ms"
    )
    out.update(bench_stream(args.duration))
    print(
        f"1 kHz over TCP for {out['stream_s']:.0f} s: {out['stream_samples']} samples, "
        f"{out['stream_lost']} lost, {out['stream_gaps']} gaps, {out['stream_dropped']} dropped; "
        f"CPU share driver {out['driver_cpu_share'] * 100:.1f} %, "
        f"vehicle {out['vehicle_cpu_share'] * 100:.1f} %"
    )
    udp = {f"udp_{k}": v for k, v in bench_stream(args.udp_duration, udp=True).items()}
    out.update(udp)
    print(
        f"1 kHz over UDP (udpin, one message a datagram) for {out['udp_stream_s']:.0f} s: "
        f"{out['udp_stream_samples']} samples, {out['udp_stream_lost']} lost, "
        f"{out['udp_stream_gaps']} gaps, {out['udp_stream_dropped']} dropped; "
        f"CPU share driver {out['udp_driver_cpu_share'] * 100:.1f} %, "
        f"vehicle {out['udp_vehicle_cpu_share'] * 100:.1f} %"
    )
    print(json.dumps({"benchmark": "mavlink", **out}))


if __name__ == "__main__":
    main()
