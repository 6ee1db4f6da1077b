"""Serial driver figures: decode throughput on one core, and a 1 kHz stream over a pty.

    .venv/bin/python benchmarks/bench_serial.py [--seconds 60] [--rate 1000] [--lines 200000]

1. Decode: VectorNav ``$VNIMU`` lines (with checksum and time field), CSV lines
   and WitMotion frames fed in 64 KiB chunks to the parsers; lines (samples)
   per second of process CPU time, best of 3.
2. Stream: the simulated VectorNav (a separate process, ``station simulate
   serial``) at ``--rate`` Hz on a pseudo-terminal for ``--seconds`` wall
   seconds, read by the serial driver: samples received vs. the device clock
   span, gaps, lost, malformed, dropped, and the CPU share of the station side.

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

    cmd = [
        sys.executable, "-m", "station", "simulate", "serial", "--format", "vectornav",
        "--rate", f"{rate:g}", "--speed", "1", "--seed", "1", "--duration", f"{seconds + 30:g}",
    ]  # fmt: skip
    peer = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
    )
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--lines", type=int, default=200_000)
    ap.add_argument("--skip-stream", action="store_true")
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
