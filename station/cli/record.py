"""``station record DEVICE --duration S --output REC.csv``: stream a device to a recording.

DEVICE is a device string or a profile name (configs/devices). The recording
holds the device's own timestamps and the *uncorrected* samples (``--corrected``
records what the device itself outputs). ``S`` is wall-clock seconds. A CSV
(DESIGN section 4) or, for a ``.imurec`` name, a session recording. Progress
goes to stderr; stream statistics (gaps, lost, dropped, malformed samples) at
the end. A disconnect keeps everything received so far and exits non-zero.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "record",
        help="stream a device to a recording (CSV or .imurec)",
        description="Stream DEVICE (a device string or a profile name) for S wall-clock "
        "seconds and write its samples, stamped with the device clock and uncorrected, "
        "to a recording.",
    )
    p.add_argument("device", metavar="DEVICE", help="device string (e.g. sim:) or profile name")
    p.add_argument(
        "--duration", "-d", type=float, required=True, metavar="S", help="wall-clock seconds"
    )
    p.add_argument("--output", "-o", required=True, metavar="REC.csv", help="file to write")
    p.add_argument("--rate", type=float, default=None, metavar="HZ", help="ask for this rate")
    p.add_argument(
        "--corrected", action="store_true", help="record the device's own corrected output"
    )
    p.add_argument("--quiet", "-q", action="store_true", help="no progress lines")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON line")
    p.set_defaults(func=run)


class _Fallback:
    """A minimal CSV writer used only when station.recordings is absent."""

    def __init__(self, path: Path) -> None:
        self._fh = open(path, "w", encoding="utf-8")  # noqa: SIM115
        self._fh.write("t,ax,ay,az,gx,gy,gz,temp\n")
        self.samples = 0

    def append(self, t, accel, gyro, temp=None) -> None:
        import numpy as np

        temp = np.full(t.shape[0], np.nan) if temp is None else temp
        rows = np.column_stack([t, accel, gyro, temp]).tolist()
        self._fh.write("".join(",".join(map(repr, r)) + "\n" for r in rows))
        self.samples += len(rows)

    def close(self) -> None:
        self._fh.close()


def _writer(path: Path, info: dict):
    try:
        from station.recordings import CsvWriter, RecordingWriter
    except ImportError:
        return _Fallback(path)
    if path.suffix == ".imurec":
        if path.exists():
            path.unlink()  # a new recording, not an append to an old one
        return RecordingWriter(path, info)
    comments = [f"{k}: {v}" for k, v in info.items()]
    return CsvWriter(path, temp=True, comments=comments)


def run(args: argparse.Namespace) -> int:
    from drivers.errors import DriverError
    from drivers.registry import open_driver
    from station.errors import InputError
    from station.profiles import load_profiles, resolve_device

    if args.duration <= 0:
        raise InputError("--duration must be positive", hint="e.g. --duration 60")
    device = resolve_device(args.device)
    rate = args.rate
    if rate is None and device != args.device:
        rate = getattr(load_profiles().get(args.device), "rate_hz", None)
    out = Path(args.output)
    if not out.parent.is_dir():
        raise InputError(f"folder {out.parent} does not exist", hint="create it first")
    drv = open_driver(device)
    info = drv.open()
    meta = {
        "device": device,
        "kind": info.kind,
        "unique_id": info.unique_id,
        "firmware": info.firmware,
        "samples": "corrected by the device" if args.corrected else "uncorrected",
        "recorded": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    writer = _writer(out, meta)
    error: DriverError | None = None
    t_first = t_last = None
    try:
        drv.set_corrected_output(args.corrected)
        drv.start(rate)
        t0 = time.monotonic()
        next_report = t0 + 1.0
        while (now := time.monotonic()) - t0 < args.duration:
            try:
                batch = drv.read(timeout=min(0.2, max(args.duration - (now - t0), 0.01)))
            except DriverError as exc:
                error = exc
                break
            if batch is not None and len(batch):
                writer.append(batch.t, batch.accel, batch.gyro, batch.temp)
                t_first = batch.t[0] if t_first is None else t_first
                t_last = batch.t[-1]
            if not args.quiet and now >= next_report:
                next_report += 1.0
                span = (t_last - t_first) if t_first is not None else 0.0
                print(
                    f"\r{now - t0:5.1f}/{args.duration:g} s  {writer.samples} samples  "
                    f"device t={span:.2f} s",
                    end="",
                    file=sys.stderr,
                    flush=True,
                )
    finally:
        drv.stop()
        try:
            for batch in [drv.read_all()] if error is None else []:
                if len(batch):
                    writer.append(batch.t, batch.accel, batch.gyro, batch.temp)
                    t_last = batch.t[-1]
        except DriverError as exc:
            error = error or exc
        writer.close()
        drv.close()
    stats = drv.stats.as_dict()
    summary = {
        "output": str(out),
        "device": device,
        "unique_id": info.unique_id,
        "samples": writer.samples,
        "device_seconds": float(t_last - t_first) if t_first is not None else 0.0,
        **{
            k: stats[k] for k in ("gaps", "lost_samples", "dropped_samples", "malformed", "reboots")
        },
    }
    if not args.quiet:
        print(file=sys.stderr)
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"wrote {summary['samples']} samples ({summary['device_seconds']:.2f} s of device "
            f"time) to {out}; gaps {stats['gaps']}, lost {stats['lost_samples']}, "
            f"dropped {stats['dropped_samples']}, malformed {stats['malformed']}, "
            f"reboots {stats['reboots']}"
        )
    if error is not None:
        raise error
    return 0
