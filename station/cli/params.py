"""``station params DEVICE get NAME... | set NAME=VALUE... [--save] | list | save``.

Every write is confirmed by the value the device holds afterwards (read back);
a refused, mismatched or unanswered write stops the command with its typed
error after saying which writes went through before it.

Before anything is sent, every value of ``set`` is checked against the
parameter's documented range (the device's calibration conventions'
``limits()``; for ArduPilot and PX4 the firmware's parameter metadata,
drivers/mavlink/param_meta.py): one value outside it refuses the whole command
with one line and exit 2, nothing written, unless ``--force`` (neither
firmware checks ranges itself on PARAM_SET).
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from station.errors import InputError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "params",
        help="read, write and save device parameters",
        description="Read, write (verified by read-back) and save a device's parameters. "
        "DEVICE is a device string or a profile name.",
    )
    p.add_argument("device", metavar="DEVICE")
    p.add_argument("action", choices=("get", "set", "list", "save"))
    p.add_argument("items", nargs="*", metavar="NAME|NAME=VALUE")
    p.add_argument("--save", action="store_true", help="save after the writes (set)")
    p.add_argument(
        "--force",
        action="store_true",
        help="write values outside the parameter's documented range (set)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def _fmt(value: float) -> str:
    return f"{value:.9g}"


def parse_assignments(items: list[str]) -> list[tuple[str, float]]:
    from station.errors import InputError

    out = []
    for item in items:
        name, sep, text = item.partition("=")
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not sep or not name.strip() or not math.isfinite(value):
            raise InputError(f"cannot read {item!r} as NAME=VALUE", hint="e.g. ACC_OFF_X=0.12")
        out.append((name.strip(), value))
    return out


class ParamOutOfRange(InputError):
    """A value outside the parameter's documented range (nothing was written)."""

    code = "out_of_range"


def param_limits(drv: object) -> dict[str, tuple[float, float, str]]:
    """``{name: (lo, hi, description)}``: the ranges of every parameter the device's
    conventions know (each IMU's; for ArduPilot and PX4 their documented ranges)."""
    out: dict[str, tuple[float, float, str]] = {}
    info = getattr(drv, "info", None)
    instances = info.imu_instances() if info is not None else [0]
    for imu in instances:
        conv = drv.convention(imu)  # type: ignore[attr-defined]
        if conv is None:
            continue
        described = conv.ranges() if callable(getattr(conv, "ranges", None)) else {}
        for name, (lo, hi) in conv.limits().items():
            r = described.get(name)
            out[name] = (lo, hi, r.describe() if r is not None else f"{lo:g}..{hi:g}")

    return out


def check_ranges(
    writes: list[tuple[str, float]], limits: dict[str, tuple[float, float, str]]
) -> list[str]:
    """One line per value outside its range (empty: all in range or unknown)."""
    from drivers.mavlink.param_meta import param_range

    bad = []
    for name, value in writes:
        entry = limits.get(name)
        if entry is None:  # a calibration parameter of an IMU not streamed: the metadata's
            r = param_range(name)
            entry = None if r is None else (r.lo, r.hi, r.describe())
        if entry is None:
            continue
        lo, hi, text = entry
        if not lo <= value <= hi:
            bad.append(f"{name}={_fmt(value)} is outside {text}")
    return bad


def run(args: argparse.Namespace) -> int:
    from drivers.errors import DriverError
    from drivers.registry import open_driver
    from station.errors import InputError
    from station.profiles import resolve_device

    if args.action in ("get", "set") and not args.items:
        raise InputError(f"params {args.action} needs at least one parameter")
    writes = parse_assignments(args.items) if args.action == "set" else []
    drv = open_driver(resolve_device(args.device))
    drv.open()
    result: dict[str, object] = {}
    try:
        if args.action == "get":
            values = {name: drv.get_param(name) for name in args.items}
            result = {"values": values}
            lines = [f"{k}={_fmt(v)}" for k, v in values.items()]
        elif args.action == "list":
            values = dict(sorted(drv.list_params().items()))
            result = {"values": values}
            lines = [f"{k}={_fmt(v)}" for k, v in values.items()]
        elif args.action == "save":
            drv.save_params()
            result, lines = {"saved": True}, ["saved"]
        else:
            bad = check_ranges(writes, param_limits(drv))
            if bad and not args.force:
                raise ParamOutOfRange(
                    "; ".join(bad) + ": nothing written",
                    hint="check the value, or add --force to write it anyway",
                )
            done: list[dict[str, float | str]] = []
            lines = [f"warning (--force): {line}" for line in bad]
            try:
                for name, value in writes:
                    old = drv.get_param(name)
                    stored = drv.set_param(name, value)
                    done.append({"name": name, "old": old, "new": value, "read_back": stored})
                    lines.append(f"{name}: {_fmt(old)} -> {_fmt(stored)} (read back)")
                if args.save:
                    drv.save_params()
                    lines.append("saved")
            except DriverError:
                for line in lines:
                    print(line)
                if done:
                    print(
                        f"{len(done)} of {len(writes)} writes went through before the error"
                        + ("; nothing was saved" if args.save else ""),
                        file=sys.stderr,
                    )
                raise
            result = {"writes": done, "saved": bool(args.save)}
    finally:
        drv.close()
    if args.json:
        print(json.dumps(result))
    else:
        for line in lines:
            print(line)
    return 0
