"""Opening a python-can bus from a device string, errors mapped to driver errors.

``can:INTERFACE:CHANNEL?bitrate=1000000`` → ``can.Bus(interface=INTERFACE,
channel=CHANNEL, bitrate=...)``. Interfaces are python-can's (``socketcan``,
``virtual``, ``pcan``, ``slcan``, ...).

python-can's ``virtual`` interface connects buses *inside one process* only.
A peer in another process needs a real bus (``socketcan`` on Linux, also with
a ``vcan`` device where the kernel has it). python-can's ``udp_multicast``
interface is not used: it needs ``msgpack`` and multicast routing, which on a
machine whose default route is a real network sends the frames off-host.
"""

from __future__ import annotations

import can

from drivers.device_string import BadDeviceString, DeviceSpec
from drivers.errors import DeviceNotFound


def split_target(spec: DeviceSpec) -> tuple[str, str]:
    """``virtual:0`` → (``virtual``, ``0``)."""
    interface, sep, channel = spec.target.partition(":")
    if not sep or not interface or not channel:
        raise BadDeviceString(
            f"CAN device {spec.text!r} needs INTERFACE:CHANNEL",
            hint="e.g. can:virtual:0?protocol=dronecan&node=42 or can:socketcan:can0?dbc=...",
        )
    return interface, channel


def open_bus(spec: DeviceSpec) -> can.BusABC:
    """Open the bus a device string names. Raises DeviceNotFound."""
    interface, channel = split_target(spec)
    kwargs: dict[str, object] = {}
    if spec.opt("bitrate") is not None:
        kwargs["bitrate"] = spec.opt_int("bitrate", 1_000_000)
    if interface == "virtual":
        kwargs["receive_own_messages"] = False
    try:
        return can.Bus(interface=interface, channel=channel, **kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise DeviceNotFound(
            f"cannot open CAN bus {interface}:{channel}: {exc}",
            hint="check the interface name and that the adapter is up "
            "(e.g. `ip link set can0 up type can bitrate 1000000`)",
        ) from None


ARPHRD_CAN = 280  # Linux net device type of CAN interfaces (can0, vcan0, slcan0)


def socketcan_interfaces(sys_net: str = "/sys/class/net") -> list[str]:
    """Names of the CAN network interfaces Linux has (for device discovery); [] elsewhere."""
    from pathlib import Path

    out = []
    try:
        entries = sorted(Path(sys_net).iterdir())
    except OSError:
        return out
    for entry in entries:
        try:
            if int((entry / "type").read_text().strip()) == ARPHRD_CAN:
                out.append(entry.name)
        except (OSError, ValueError):
            continue
    return out
