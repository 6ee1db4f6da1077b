"""``station devices``: configured profiles (configs/devices) and discovered ports."""

from __future__ import annotations

import argparse
import json


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "devices",
        help="list device profiles and serial ports",
        description="List the device profiles in configs/devices and the devices found on "
        "this machine (serial ports, the simulated IMU).",
    )
    p.add_argument("--dir", default=None, metavar="DIR", help="profiles folder")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from drivers.discovery import discover
    from station.profiles import load_profiles

    profiles = load_profiles(args.dir)
    found = discover()
    if args.json:
        print(
            json.dumps(
                {
                    "profiles": [p.as_dict() for p in profiles.values()],
                    "ports": [d.as_dict() for d in found],
                }
            )
        )
        return 0
    print("profiles:")
    width = max((len(n) for n in profiles), default=0)
    for name, p in profiles.items():
        print(f"  {name:<{width}}  {p.device}")
        if p.description:
            print(f"  {'':<{width}}  {p.description}")
    if not profiles:
        print("  (none)")
    print("discovered:")
    for d in found:
        print(f"  {d.device}  {d.description}")
    return 0
