"""Scheme → driver class. Modules are imported lazily so that opening a serial
device does not import pymavlink or python-can."""

from __future__ import annotations

import importlib

from drivers.base import Driver
from drivers.device_string import BadDeviceString, DeviceSpec, parse_device_string
from drivers.errors import UnsupportedOperation

_DRIVERS: dict[str, str] = {
    "sim": "drivers.sim:SimDriver",
    "mavlink": "drivers.mavlink:MavlinkDriver",
    "can": "drivers.can:CanDriver",
    "serial": "drivers.serial:SerialDriver",
}


#: import name → distribution to install
_PACKAGES = {"serial": "pyserial", "can": "python-can", "pymavlink": "pymavlink",
             "dronecan": "dronecan", "cantools": "cantools"}  # fmt: skip


def driver_class(scheme: str) -> type[Driver]:
    try:
        path = _DRIVERS[scheme]
    except KeyError:
        raise BadDeviceString(f"no driver for scheme {scheme!r}") from None
    module_name, _, attr = path.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:  # a transport's library is missing: say which, not a traceback
        missing = (exc.name or str(exc)).split(".")[0]
        package = _PACKAGES.get(missing, missing)
        raise UnsupportedOperation(
            f"the {scheme} driver needs the Python package {package!r}, which is not installed",
            hint=f"install it (pip install {package}) in the station's environment",
        ) from None
    return getattr(module, attr)


def open_driver(device: str | DeviceSpec) -> Driver:
    """Build (not yet open) the driver for a device string. Call ``.open()`` next.

    Every option is checked first (:mod:`drivers.options`), also for a
    :class:`DeviceSpec` built by hand: unknown names and bad values raise
    :class:`BadDeviceString` naming the valid ones.
    """
    if isinstance(device, str):
        spec = parse_device_string(device)
    else:
        spec = device
        check_device_spec(spec)
    return driver_class(spec.scheme)(spec)


def check_device_spec(spec: DeviceSpec) -> None:
    """Check a parsed device string's target and options (BadDeviceString)."""
    from drivers.device_string import check_target
    from drivers.errors import DriverError
    from drivers.options import check_options

    text = spec.text or f"{spec.scheme}:{spec.target}"
    check_target(spec.scheme, spec.target, text)
    try:
        check_options(spec.scheme, spec.options, text)
    except DriverError as exc:
        raise BadDeviceString(exc.message, hint=exc.hint) from None
