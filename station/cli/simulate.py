"""``station simulate KIND ...``: simulated recordings and simulated device peers.

Each kind is a module ``station.cli.simulate_<kind>`` exposing ``register(subparsers)``.
"""

from __future__ import annotations

import argparse
import importlib

KINDS = ("recording", "mavlink", "can", "serial")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "simulate",
        help="simulated recordings and simulated devices (MAVLink, CAN, serial)",
        description="Run a simulated device peer, or write a simulated recording with known truth.",
    )
    kinds = parser.add_subparsers(dest="kind", metavar="KIND")
    for kind in KINDS:
        try:
            module = importlib.import_module(f"station.cli.simulate_{kind}")
        except ModuleNotFoundError as exc:
            if exc.name == f"station.cli.simulate_{kind}":
                continue
            raise
        module.register(kinds)
    parser.set_defaults(func=lambda args: parser.print_help() or 2)
