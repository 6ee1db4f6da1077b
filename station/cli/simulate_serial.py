"""``station simulate serial``: a simulated serial IMU on a pseudo-terminal.

Prints the device string to open it with (``serial:/dev/pts/N?format=...``),
then streams until interrupted, ``--duration`` runs out or ``--unplug-after``.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time

from station.cli.thermal_args import add_thermal_args, thermal_options


def _names(text: str) -> list[str]:
    return [x.strip() for x in (text or "").split(",") if x.strip()]


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "serial",
        help="a simulated serial IMU on a pseudo-terminal (csv, vectornav, witmotion)",
        description="Run a simulated IMU on a pseudo-terminal. It streams the chosen format at "
        "the given rate on its own device clock and answers the station's parameter protocol "
        "(text formats). Prints the device string to use.",
    )
    p.add_argument("--format", choices=("csv", "vectornav", "witmotion"), default="vectornav")
    p.add_argument(
        "--rate", type=float, default=400.0, metavar="HZ", help="output rate (%(default)s)"
    )
    p.add_argument(
        "--speed", type=float, default=1.0, help="device clock / wall clock (%(default)s)"
    )
    p.add_argument("--seed", type=int, default=1, help="intrinsics, poses, noise (%(default)s)")
    p.add_argument("--warmup", type=float, default=35.0, metavar="S", help="initial still time")
    p.add_argument(
        "--no-time-field",
        action="store_true",
        help="vectornav: send plain $VNIMU lines without the T<µs> field (open with rate=HZ)",
    )
    p.add_argument(
        "--clock-offset",
        type=float,
        default=0.0,
        metavar="S",
        help="device clock at the first sample, s (e.g. 4290 to see the 32-bit µs wrap)",
    )
    p.add_argument("--refuse", default="", metavar="NAMES", help="refuse writes of these params")
    p.add_argument("--silent", default="", metavar="NAMES", help="never answer writes of these")
    p.add_argument("--mismatch", default="", metavar="NAMES", help="store wrong values for these")
    p.add_argument(
        "--garbage", type=float, default=0.0, metavar="P", help="share of corrupted lines"
    )
    p.add_argument("--unplug-after", type=float, default=None, metavar="S", help="device seconds")
    p.add_argument(
        "--reboot-after", type=float, default=None, metavar="S", help="restart once (device s)"
    )
    p.add_argument("--duration", type=float, default=None, metavar="S", help="wall seconds")
    p.add_argument(
        "--link",
        default=None,
        metavar="PATH",
        help="also make PATH a symlink to the port (stable name for a profile)",
    )
    add_thermal_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from drivers.simulated.serial_peer import SerialPeer
    from station.errors import InputError

    if args.rate <= 0 or args.speed <= 0:
        raise InputError("--rate and --speed must be positive")
    peer = SerialPeer(
        args.format,
        rate_hz=args.rate,
        speed=args.speed,
        seed=args.seed,
        time_field=not args.no_time_field,
        clock_offset_s=args.clock_offset,
        refuse=_names(args.refuse),
        silent=_names(args.silent),
        mismatch=_names(args.mismatch),
        garbage=args.garbage,
        unplug_after=args.unplug_after,
        reboot_after=args.reboot_after,
        warmup_s=args.warmup,
        thermal=thermal_options(args),
    )
    path = peer.start()
    if args.link:
        if os.path.islink(args.link):
            os.unlink(args.link)
        os.symlink(path, args.link)
    port = args.link or path
    options = f"format={args.format}&baud=921600"
    if args.format == "witmotion":
        options += f"&rate={args.rate:g}&params=none"
    elif args.no_time_field:
        options += f"&rate={args.rate:g}"
    print(f"serial:{port}?{options}", flush=True)
    print(
        f"simulated {args.format} IMU on {path}: {args.rate:g} Hz, speed {args.speed:g}, "
        f"seed {args.seed}; Ctrl-C to stop",
        file=sys.stderr,
        flush=True,
    )

    def _terminate(signum: int, frame: object) -> None:
        raise KeyboardInterrupt  # stop cleanly on SIGTERM too (removes the link)

    signal.signal(signal.SIGTERM, _terminate)
    t0 = time.monotonic()
    try:
        while not peer.unplugged.is_set():
            if args.duration is not None and time.monotonic() - t0 >= args.duration:
                break
            peer.unplugged.wait(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        peer.stop()
        if args.link and os.path.islink(args.link):
            os.unlink(args.link)
    if peer.unplugged.is_set():
        print("unplugged", file=sys.stderr)
    return 0
