"""``station simulate can``: a simulated CAN IMU node (DroneCAN or the DBC IMU).

python-can's ``virtual`` interface links buses inside one process only, so on
``--interface virtual`` the node is useful with ``--monitor`` (the station's
own CAN driver reads it in this process and prints what it sees) or inside
``station serve`` / ``station record`` through the device-string option
``simulate=1`` (``can:virtual:0?protocol=dronecan&node=42&simulate=1``). To
reach the node from another process, use a real bus: ``--interface socketcan
--channel vcan0`` where the kernel has vcan, or a CAN adapter.
"""

from __future__ import annotations

import argparse
import sys
import time

from station.cli.thermal_args import add_thermal_args, thermal_options


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "can",
        help="a simulated CAN IMU node (DroneCAN or DBC) on a python-can bus",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--interface", default="virtual", help="python-can interface (default virtual)")
    p.add_argument("--channel", default="0", help="python-can channel (default 0)")
    p.add_argument("--protocol", choices=("dronecan", "dbc"), default="dronecan")
    p.add_argument("--node", type=int, default=42, help="DroneCAN node id (1..127, default 42)")
    p.add_argument("--rate", type=float, default=200.0, help="sample rate, Hz (default 200)")
    p.add_argument("--speed", type=float, default=1.0, help="device clock / wall clock (default 1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated sensor errors")
    p.add_argument("--status-hz", type=float, default=1.0, help="NodeStatus rate (default 1)")
    p.add_argument("--dbc", default=None, help="DBC file (protocol dbc; default the mapping's)")
    p.add_argument("--map", default=None, help="TOML mapping (default configs/can/imu.toml)")
    p.add_argument("--refuse", action="append", default=[], metavar="NAME", help="a locked param")
    p.add_argument("--duration", type=float, default=None, help="stop after S wall seconds")
    p.add_argument(
        "--monitor", action="store_true", help="read the node with the station's driver and print"
    )
    add_thermal_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from drivers.can.dbc import DbcMapping
    from drivers.simulated.can_node import DEFAULT_MAP, SimulatedCanNode
    from drivers.simulated.device import SimulatedDevice
    from station.errors import InputError

    if not 1 <= args.node <= 127:
        raise InputError(f"--node {args.node} is not a DroneCAN node id", hint="use 1..127")
    if args.rate <= 0 or args.speed <= 0:
        raise InputError("--rate and --speed must be positive")
    mapping = None
    if args.protocol == "dbc":
        mapping = DbcMapping.load(args.map or DEFAULT_MAP, args.dbc)
    device = SimulatedDevice(seed=args.seed, rate_hz=args.rate, speed=args.speed)
    node = SimulatedCanNode(
        device,
        interface=args.interface,
        channel=args.channel,
        protocol=args.protocol,
        node_id=args.node,
        status_hz=args.status_hz,
        refuse=args.refuse,
        mapping=mapping,
        seed=args.seed,
        thermal=thermal_options(args),
    )
    try:
        node.start()
    except Exception as exc:  # python-can raises several types for a missing interface
        raise InputError(f"cannot open CAN {args.interface}:{args.channel}: {exc}") from None
    where = f"{args.interface}:{args.channel}"
    print(
        f"simulated {args.protocol} IMU on {where}"
        + (f", node {args.node}" if args.protocol == "dronecan" else "")
        + f", {args.rate:g} Hz, speed {args.speed:g}",
        flush=True,
    )
    if args.interface == "virtual" and not args.monitor:
        print(
            "note: the virtual bus is visible inside this process only; add --monitor, "
            "or use the device string option simulate=1 in `station serve`/`station record`",
            file=sys.stderr,
        )
    driver = None
    try:
        if args.monitor:
            driver = _open_monitor(args)
        deadline = None if args.duration is None else time.monotonic() + args.duration
        last = time.monotonic()
        while deadline is None or time.monotonic() < deadline:
            time.sleep(0.05 if driver is not None else 0.2)
            if node.error is not None:
                raise InputError(f"the simulated node stopped: {node.error}")
            if driver is not None:
                batch = driver.read_all()
                if len(batch) and time.monotonic() - last >= 1.0:
                    last = time.monotonic()
                    a = batch.accel[-1]
                    print(
                        f"t={batch.t[-1]:9.3f} s  accel=[{a[0]:+.3f} {a[1]:+.3f} {a[2]:+.3f}] m/s²  "
                        f"samples={driver.stats.samples} gaps={driver.stats.gaps} "
                        f"malformed={driver.stats.malformed}",
                        flush=True,
                    )
    finally:
        if driver is not None:
            driver.stop()
            driver.close()
        node.stop()
    print(f"sent {node.sent_samples} samples, answered {node.requests} param requests")
    return 0


def _open_monitor(args: argparse.Namespace):
    from drivers.registry import open_driver

    query = f"protocol={args.protocol}"
    if args.protocol == "dronecan":
        query += f"&node={args.node}"
    else:
        if args.map:
            query += f"&map={args.map}"
        if args.dbc:
            query += f"&dbc={args.dbc}"
    driver = open_driver(f"can:{args.interface}:{args.channel}?{query}")
    info = driver.open()
    print(f"monitor: {info.kind} {info.name!r} id={info.unique_id} firmware={info.firmware}")
    driver.start(args.rate)
    return driver
