"""Serial driver figures: decode throughput on one core, and a 1 kHz stream over a pty.

    .venv/bin/python benchmarks/bench_serial.py [--seconds 60] [--rate 1000] [--lines 200000]
        [--loaded-seconds 25] [--skip-stream] [--skip-loaded]

1. Decode: VectorNav ``$VNIMU`` lines (with checksum and time field), CSV lines
   and WitMotion frames fed in 64 KiB chunks to the parsers; lines (samples)
   per second of process CPU time, best of 3.
2. Stream: the simulated VectorNav (a separate process, ``station simulate
   serial``) at ``--rate`` Hz on a pseudo-terminal for ``--seconds`` wall
   seconds, read by the serial driver: samples received vs. the device clock
   span, gaps, lost, malformed, dropped, and the CPU share of the station side.

3. Loaded: the same 1 kHz VectorNav with the station's main process busy — a
   thread fitting (station.calibration.calibrate on the Xsens recording, over
   and over) and a station API (uvicorn, in this process) answered for a client
   thread hammering it with requests — while the caller reads parameters
   (``get_param``, 5 a second): reply latency p50/p99/max, samples lost (device
   clock span vs received). Once with the reader in its own process
   (``reader=process``, the default) and once on a thread (``reader=thread``,
   the design before: one interpreter for everything).

Prints the figures and finishes with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from drivers.serial import csv_format, vectornav, witmotion  # noqa: E402
from drivers.serial.frames import Parsed  # noqa: E402

CHUNK = 64 * 1024


def decode_rate(parser_cls, data: bytes, n: int, repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        parser = parser_cls()
        t0 = time.process_time()
        parts = [parser.feed(data[i : i + CHUNK]) for i in range(0, len(data), CHUNK)]
        best = min(best, time.process_time() - t0)
        got = Parsed.concat(parts)
        assert len(got) == n and got.malformed == 0, (len(got), got.malformed)
    return n / best


def bench_decode(n: int) -> dict[str, float]:
    rng = np.random.default_rng(0)
    t = np.arange(n) / 1000.0
    a, g = rng.normal(0, 9, (n, 3)), rng.normal(0, 1, (n, 3))
    temp = np.full(n, 25.0)
    vn = vectornav.encode(a, g, temp, np.round(t * 1e6).astype(np.int64))
    csv = csv_format.encode(t, a, g, temp)
    wit = witmotion.encode(a / 3, g / 3, temp, t)
    return {
        "vectornav_lines_per_s": decode_rate(vectornav.VectorNavParser, vn, n),
        "csv_lines_per_s": decode_rate(csv_format.CsvParser, csv, n),
        "witmotion_samples_per_s": decode_rate(witmotion.WitMotionParser, wit, n),
    }


def cpu_of(pid: int) -> float:
    """User+system CPU seconds of a running process (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def bench_stream(seconds: float, rate: float) -> dict[str, float]:
    from drivers.registry import open_driver

    peer = _start_peer(rate, seconds)
    try:
        device = peer.stdout.readline().strip()
        drv = open_driver(device)
        drv.open()
        drv.start()
        received, first_t, last_t = 0, None, None
        wall0, cpu0, peer_cpu0 = time.monotonic(), time.process_time(), cpu_of(peer.pid)
        while time.monotonic() - wall0 < seconds:
            b = drv.read(timeout=0.5)
            if b is None or not len(b):
                continue
            received += len(b)
            first_t = b.t[0] if first_t is None else first_t
            last_t = b.t[-1]
        wall = time.monotonic() - wall0
        cpu = time.process_time() - cpu0
        peer_cpu = cpu_of(peer.pid) - peer_cpu0
        drv.stop()
        stats = drv.stats.as_dict()
        drv.close()
    finally:
        peer.terminate()
        peer.wait(10)
    expected = round((last_t - first_t) * rate) + 1
    return {
        "stream_seconds": wall,
        "stream_rate_hz": rate,
        "samples_received": received,
        "samples_expected_from_device_clock": expected,
        "lost_samples": expected - received,
        "gaps": stats["gaps"],
        "driver_lost_samples": stats["lost_samples"],
        "malformed": stats["malformed"],
        "dropped_samples": stats["dropped_samples"],
        "station_cpu_share": cpu / wall,
        "peer_cpu_share": peer_cpu / wall,
    }


def _start_peer(rate: float, seconds: float) -> subprocess.Popen:
    cmd = [
        sys.executable, "-m", "station", "simulate", "serial", "--format", "vectornav",
        "--rate", f"{rate:g}", "--speed", "1", "--seed", "1", "--duration", f"{seconds + 30:g}",
    ]  # fmt: skip
    return subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
    )


class _Load:
    """Keeps this interpreter busy: fits in a loop, and HTTP traffic to a station
    served from this process (both hold the GIL much of the time)."""

    def __init__(self, tmp: Path) -> None:
        import threading

        self.stop = threading.Event()
        self.fits = 0
        self.requests = 0
        self.threads = [
            threading.Thread(target=self._fits, daemon=True),
            threading.Thread(target=self._serve, args=(tmp,), daemon=True),
        ]
        self.port = None

    def __enter__(self) -> _Load:
        for t in self.threads:
            t.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(timeout=30)

    def _fits(self) -> None:
        from station.calibration import calibrate
        from station.recordings import load_recording

        xs = Path("/work/shared/data/xsens")
        if (xs / "xsens_acc.mat").exists():
            rec = load_recording([xs / "xsens_acc.mat", xs / "xsens_gyro.mat"])
            t, a, g, grav = rec.t, rec.accel, rec.gyro, 9.81
        else:  # a simulated recording if the shared data is not here
            from drivers.simulated.device import SimulatedDevice

            s = SimulatedDevice(seed=1, rate_hz=100.0).samples(30000)
            t, a, g, grav = s["t"], s["accel"], s["gyro"], 9.80665
        while not self.stop.is_set():
            calibrate(t, a, g, gravity=grav, init_s=30.0)
            self.fits += 1

    def _serve(self, tmp: Path) -> None:
        import socket
        import threading

        import httpx
        import uvicorn

        from station.api import create_app
        from station.settings import Settings

        settings = Settings(data_dir=tmp, station_id="bench")
        app = create_app(settings)
        sock = socket.socket()
        sock.bind(("127.0.0.1", 0))
        self.port = sock.getsockname()[1]
        server = uvicorn.Server(uvicorn.Config(app, log_level="warning"))
        th = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
        th.start()
        base = f"http://127.0.0.1:{self.port}"
        with httpx.Client(base_url=base, headers={"host": "127.0.0.1"}, timeout=10) as c:
            while not server.started and not self.stop.is_set():
                time.sleep(0.05)
            paths = ["/healthz", "/api/sessions", "/api/devices", "/openapi.json", "/metrics"]
            i = 0
            while not self.stop.is_set():
                c.get(paths[i % len(paths)])
                self.requests += 1
                i += 1
        server.should_exit = True
        th.join(timeout=10)


def bench_loaded(seconds: float, rate: float, reader: str) -> dict[str, float]:
    """Reply latency and samples lost with the main process busy."""
    import tempfile

    from drivers.errors import DriverError
    from drivers.registry import open_driver

    peer = _start_peer(rate, seconds)
    lat: list[float] = []
    try:
        device = peer.stdout.readline().strip() + f"&reader={reader}"
        with tempfile.TemporaryDirectory() as tmp, _Load(Path(tmp)) as load:
            time.sleep(2.0)  # the load is up
            drv = open_driver(device)
            drv.open()
            drv.start()
            failed = 0
            params = bool(drv.info.details.get("params"))  # the open's probe was answered
            received, first_t, last_t = 0, None, None
            wall0 = time.monotonic()
            next_get = wall0
            while time.monotonic() - wall0 < seconds:
                if time.monotonic() >= next_get and params:
                    t0 = time.perf_counter()
                    try:
                        drv.get_param("ACC_M11")
                        lat.append(time.perf_counter() - t0)
                    except DriverError:
                        failed += 1  # 3 tries of 0.5 s without an answer
                    next_get += 0.2
                for b in iter(lambda: drv.read(timeout=0), None):
                    if len(b):
                        received += len(b)
                        first_t = b.t[0] if first_t is None else first_t
                        last_t = b.t[-1]
                time.sleep(0.01)
            for b in iter(lambda: drv.read(timeout=0.2), None):
                received += len(b)
                last_t = b.t[-1] if len(b) else last_t
            drv.stop()
            stats = drv.stats.as_dict()
            drv.close()
            fits, requests = load.fits, load.requests
    finally:
        peer.terminate()
        peer.wait(10)
    expected = round((last_t - first_t) * rate) + 1
    ms = np.asarray(lat or [float("nan")]) * 1e3
    return {
        f"loaded_{reader}_probe_answered": params,
        f"loaded_{reader}_get_param_failed": failed,
        f"loaded_{reader}_reply_p50_ms": float(np.percentile(ms, 50)),
        f"loaded_{reader}_reply_p99_ms": float(np.percentile(ms, 99)),
        f"loaded_{reader}_reply_max_ms": float(ms.max()),
        f"loaded_{reader}_replies": len(lat),
        f"loaded_{reader}_samples_lost": int(expected - received),
        f"loaded_{reader}_driver_lost": int(stats["lost_samples"]),
        f"loaded_{reader}_dropped": int(stats["dropped_samples"]),
        f"loaded_{reader}_fits": fits,
        f"loaded_{reader}_http_requests": requests,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--lines", type=int, default=200_000)
    ap.add_argument("--skip-stream", action="store_true")
    ap.add_argument("--skip-loaded", action="store_true")
    ap.add_argument("--loaded-seconds", type=float, default=25.0)
    args = ap.parse_args()
    figures: dict[str, float] = {}
    figures.update(bench_decode(args.lines))
    print(
        f"VectorNav decode: {figures['vectornav_lines_per_s']:,.0f} lines/s (one core, need ≥ 100,000)"
    )
    print(f"CSV decode:       {figures['csv_lines_per_s']:,.0f} lines/s")
    print(f"WitMotion decode: {figures['witmotion_samples_per_s']:,.0f} samples/s")
    if not args.skip_stream:
        figures.update(bench_stream(args.seconds, args.rate))
        print(
            f"{args.rate:g} Hz VectorNav over a pty for {figures['stream_seconds']:.1f} s: "
            f"{figures['samples_received']} samples, lost {figures['lost_samples']} "
            f"(gaps {figures['gaps']}, malformed {figures['malformed']}, dropped "
            f"{figures['dropped_samples']}); station CPU {100 * figures['station_cpu_share']:.1f} %, "
            f"simulated device CPU {100 * figures['peer_cpu_share']:.1f} %"
        )
    if not args.skip_loaded:
        for reader in ("process", "thread"):
            f = bench_loaded(args.loaded_seconds, args.rate, reader)
            figures.update(f)
            p = f"loaded_{reader}_"
            print(
                f"{args.rate:g} Hz with fits + HTTP busy in this process, reader={reader}: "
                f"get_param p50 {f[p + 'reply_p50_ms']:.1f} ms, p99 {f[p + 'reply_p99_ms']:.1f} ms, "
                f"max {f[p + 'reply_max_ms']:.1f} ms over {f[p + 'replies']} replies "
                f"({f[p + 'get_param_failed']} timed out; the open's probe "
                f"{'answered' if f[p + 'probe_answered'] else 'NOT answered'}); samples "
                f"lost {f[p + 'samples_lost']} (dropped {f[p + 'dropped']}); "
                f"{f[p + 'fits']} fits, {f[p + 'http_requests']} HTTP requests meanwhile"
            )
    usage = resource.getrusage(resource.RUSAGE_SELF)
    figures["max_rss_mb"] = usage.ru_maxrss / 1024
    print(
        json.dumps(
            {
                "benchmark": "serial",
                **{k: round(v, 4) if isinstance(v, float) else v for k, v in figures.items()},
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
