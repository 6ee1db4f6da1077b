"""CAN driver figures: DroneCAN RawIMU decode over python-can's virtual bus, 1 kHz for 60 s.

Run: .venv/bin/python benchmarks/bench_can.py [--duration 60] [--messages 20000]

1. RawIMU decode on one core: --messages RawIMU transfers (7 frames each) are
   put on a virtual bus first; then the driver's own path is timed on the
   receiving bus — ``bus.recv()`` → the router's per-frame dispatch and
   reassembly → batched numpy decode → clock tracker → un-applied correction —
   as CPU time of that one thread. Needed ≥ 1 500 msg/s.
2. 1 kHz for --duration s: the simulated node (``SimulatedCanNode`` at 1 000 Hz)
   and the driver in one process (the virtual bus does not cross processes).
   Lost samples from the device timestamps (first..last at 1 ms) and the
   driver's own counters; CPU share = CPU time of the driver's two threads
   (router + reader) / wall time, and of the node thread.
3. A full calibration write: 24 params, each verified from the GetSet
   answer, then ExecuteOpcode SAVE, while the node streams at 200 Hz.
4. For comparison, the same transfers decoded by the ``dronecan`` package's
   own DSDL code (why the lean path exists), and the DBC IMU's path (3 frames
   a sample, vectorised signal extraction) like item 1.

Prints the figures, then one JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

import can
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from drivers.base import SampleBatch  # noqa: E402
from drivers.can import wire  # noqa: E402
from drivers.can.dbc import encode_sample_frames  # noqa: E402
from drivers.can.dronecan_driver import DroneCanDriver  # noqa: E402
from drivers.can.stream import ClockTracker  # noqa: E402
from drivers.convention import Correction  # noqa: E402
from drivers.device_string import parse_device_string  # noqa: E402
from drivers.registry import open_driver  # noqa: E402
from drivers.simulated.can_node import SimulatedCanNode  # noqa: E402
from drivers.simulated.device import SimulatedDevice  # noqa: E402


def make_frames(n: int) -> list[can.Message]:
    rng = np.random.default_rng(0)
    ts = 1000 * np.arange(n)
    payloads = wire.encode_raw_imu(
        ts, np.full(n, 1e-3), rng.normal(0, 1, (n, 3)), rng.normal(0, 9, (n, 3))
    )
    cid = wire.message_id(wire.RAW_IMU_ID, 42)
    return [
        can.Message(arbitration_id=cid, data=d, is_extended_id=True)
        for i, p in enumerate(payloads)
        for d in wire.transfer_frames(p, i, wire.RAW_IMU_BASE_CRC)
    ]


def bench_decode(n: int) -> dict[str, float]:
    frames = make_frames(n)
    best = 0.0
    for rep in range(3):
        channel = f"bench-decode-{rep}"
        tx = can.Bus(interface="virtual", channel=channel)
        rx = can.Bus(interface="virtual", channel=channel)
        for m in frames:
            tx.send(m)
        d = DroneCanDriver(parse_device_string(f"can:virtual:{channel}?node=42"))
        d._streaming = True
        d._correction = Correction(accel_matrix=np.diag([1.01, 0.99, 1.0]))
        tracker = ClockTracker(56, counter_modulo=32, period_s=1e-3)
        samples = 0
        t0 = time.thread_time()
        while True:
            for _ in range(70):  # about 10 ms of frames at 1 kHz, like the driver's batching
                msg = rx.recv(timeout=0)
                if msg is None:
                    break
                d._on_frame(msg)
            items = d._imu.take()
            if not items:
                break
            arrays, _ = wire.decode_raw_imu(items)
            batches = list(
                d._batches_from(
                    tracker,
                    arrays.timestamp_us,
                    arrays.transfer_id,
                    arrays.accel,
                    arrays.gyro,
                    None,
                )
            )
            samples += len(SampleBatch.concat(batches))
        cpu = time.thread_time() - t0
        tx.shutdown()
        rx.shutdown()
        assert samples == n, (samples, n)
        assert d.stats.gaps == 0 and d.stats.malformed == 0
        best = max(best, n / cpu)
    return {"decode_msgs_per_s": best, "decode_frames_per_s": best * 7}


def bench_dbc_decode(n: int) -> float:
    """Samples/s of the DBC IMU path (3 frames a sample) over the virtual bus, one thread."""
    from drivers.can.dbc_driver import DbcDriver

    channel = "bench-dbc"
    d = DbcDriver(parse_device_string(f"can:virtual:{channel}?protocol=dbc"))
    rng = np.random.default_rng(1)
    frames = encode_sample_frames(
        d.mapping,
        1000 * np.arange(n),
        np.arange(n),
        rng.normal(0, 9, (n, 3)),
        rng.normal(0, 1, (n, 3)),
        np.full(n, 25.0),
    )
    tx = can.Bus(interface="virtual", channel=channel)
    rx = can.Bus(interface="virtual", channel=channel)
    for fid, data in frames:
        tx.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
    d._streaming = True
    tracker = ClockTracker(32, counter_modulo=256, period_s=1e-3)
    samples = 0
    t0 = time.thread_time()
    while True:
        for _ in range(30):  # 10 ms of frames at 1 kHz
            msg = rx.recv(timeout=0)
            if msg is None:
                break
            d._on_frame(msg)
        with d._frames_lock:
            items, d._frames = d._frames, []
        if not items:
            break
        s = d._decoder.decode(items)
        for b in d._batches_from(tracker, s.timestamp_us, s.counter, s.accel, s.gyro, s.temp):
            samples += len(b)
    cpu = time.thread_time() - t0
    tx.shutdown()
    rx.shutdown()
    assert samples == n and d.stats.gaps == 0, (samples, n)
    return n / cpu


def bench_dronecan_reference(n: int) -> float:
    """Messages/s through dronecan's own Transfer.from_frames (DSDL bit strings)."""
    from dronecan import transport

    frames = make_frames(n)
    t0 = time.thread_time()
    for i in range(n):
        group = [transport.Frame(m.arbitration_id, m.data) for m in frames[7 * i : 7 * i + 7]]
        transport.Transfer().from_frames(group)
    return n / (time.thread_time() - t0)


def thread_cpu(ident: int | None) -> float:
    if ident is None:
        return 0.0
    try:
        return time.clock_gettime(time.pthread_getcpuclockid(ident))
    except (OSError, ProcessLookupError):
        return 0.0


def bench_stream(duration: float) -> dict[str, float]:
    channel = "bench-stream"
    node = SimulatedCanNode(
        SimulatedDevice(seed=0, rate_hz=1000.0), channel=channel, node_id=42, status_hz=1.0
    )
    node.start()
    d = open_driver(f"can:virtual:{channel}?protocol=dronecan&node=42")
    d.open()
    d.start(1000)
    time.sleep(0.3)
    d.read_all()  # the rate switch settles; count from here
    idents = [d._router.ident, d._thread.ident]
    cpu0 = sum(thread_cpu(i) for i in idents)
    node_cpu0 = thread_cpu(node._thread.ident)
    wall0 = time.monotonic()
    stats0 = d.stats.as_dict()
    t_first = t_last = None
    samples = 0
    while time.monotonic() - wall0 < duration:
        b = d.read(timeout=0.1)
        if b is None or len(b) == 0:
            continue
        t_first = b.t[0] if t_first is None else t_first
        t_last = b.t[-1]
        samples += len(b)
    wall = time.monotonic() - wall0
    cpu = sum(thread_cpu(i) for i in idents) - cpu0
    node_cpu = thread_cpu(node._thread.ident) - node_cpu0
    stats = {k: v - stats0[k] for k, v in d.stats.as_dict().items()}
    d.stop()
    d.close()
    node.stop()
    expected = round((t_last - t_first) * 1000) + 1 if t_first is not None else 0
    return {
        "stream_rate_hz": 1000.0,
        "stream_duration_s": wall,
        "stream_samples": samples,
        "stream_expected_samples": expected,
        "stream_lost_samples": expected - samples + stats["dropped_samples"],
        "stream_counted_lost": stats["lost_samples"],
        "stream_gaps": stats["gaps"],
        "stream_dropped_samples": stats["dropped_samples"],
        "stream_malformed": stats["malformed"],
        "driver_cpu_share": cpu / wall,
        "node_cpu_share": node_cpu / wall,
    }


def bench_write() -> dict[str, float]:
    """A full calibration write (24 params, each verified from the GetSet answer, then SAVE)
    against the simulated DroneCAN node while it streams at 200 Hz."""
    from drivers.can.convention import CanImuConvention
    from drivers.convention import Correction as Corr

    channel = "bench-write"
    node = SimulatedCanNode(SimulatedDevice(seed=2, rate_hz=200.0), channel=channel, node_id=42)
    node.start()
    d = open_driver(f"can:virtual:{channel}?protocol=dronecan&node=42")
    d.open()
    d.start()
    conv = CanImuConvention()
    params = conv.to_params(
        Corr(np.eye(3) * 1.01, np.array([0.1, -0.2, 0.05]), np.eye(3) * 0.99, np.full(3, 0.01))
    )
    t0 = time.monotonic()
    for name, value in params.items():
        d.set_param(name, value)
    d.save_params()
    elapsed = time.monotonic() - t0
    ok = all(abs(node.params[k].value - v) < 1e-6 for k, v in params.items()) and node.saves == 1
    d.stop()
    d.close()
    node.stop()
    return {"write_24_params_and_save_s": elapsed, "write_ok": float(ok)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--messages", type=int, default=20000)
    args = ap.parse_args()
    out: dict[str, float] = {}
    out.update(bench_decode(args.messages))
    print(
        f"RawIMU decode over the virtual bus: {out['decode_msgs_per_s']:,.0f} msg/s "
        f"({out['decode_frames_per_s']:,.0f} frames/s) on one thread (need >= 1 500)"
    )
    out["dbc_decode_samples_per_s"] = bench_dbc_decode(args.messages)
    print(f"DBC IMU decode over the virtual bus: {out['dbc_decode_samples_per_s']:,.0f} samples/s")
    out["dronecan_dsdl_msgs_per_s"] = bench_dronecan_reference(min(args.messages, 2000))
    print(
        f"  for comparison, dronecan's own DSDL decode: {out['dronecan_dsdl_msgs_per_s']:,.0f} msg/s"
    )
    out.update(bench_write())
    print(
        f"full calibration write (24 params verified + SAVE): {out['write_24_params_and_save_s']:.2f} s"
    )
    if args.duration > 0:
        out.update(bench_stream(args.duration))
        print(
            f"1 kHz for {out['stream_duration_s']:.1f} s: {out['stream_samples']} samples, "
            f"lost {out['stream_lost_samples']} (driver counted {out['stream_counted_lost']} in "
            f"{out['stream_gaps']} gaps), dropped {out['stream_dropped_samples']}, "
            f"malformed {out['stream_malformed']}; driver CPU {100 * out['driver_cpu_share']:.1f} %, "
            f"simulated node CPU {100 * out['node_cpu_share']:.1f} %"
        )
    print(
        json.dumps(
            {
                "benchmark": "can",
                **{k: round(v, 4) if isinstance(v, float) else v for k, v in out.items()},
            }
        )
    )


if __name__ == "__main__":
    threading.current_thread().name = "bench"
    main()
