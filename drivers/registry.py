"""Scheme → driver class. Modules are imported lazily so that opening a serial
device does not import pymavlink or python-can."""

from __future__ import annotations

import importlib

from drivers.base import Driver
from drivers.device_string import BadDeviceString, DeviceSpec, parse_device_string

_DRIVERS: dict[str, str] = {
    "sim": "drivers.sim:SimDriver",
    "mavlink": "drivers.mavlink:MavlinkDriver",
    "can": "drivers.can:CanDriver",
    "serial": "drivers.serial:SerialDriver",
}


def driver_class(scheme: str) -> type[Driver]:
    try:
        path = _DRIVERS[scheme]
    except KeyError:
        raise BadDeviceString(f"no driver for scheme {scheme!r}") from None
    module_name, _, attr = path.partition(":")
    return getattr(importlib.import_module(module_name), attr)


def open_driver(device: str | DeviceSpec) -> Driver:
    """Build (not yet open) the driver for a device string. Call ``.open()`` next."""
    spec = parse_device_string(device) if isinstance(device, str) else device
    return driver_class(spec.scheme)(spec)
