"""Transports to devices under test: serial, MAVLink, CAN and simulated.

One abstract :class:`drivers.base.Driver`; each transport is a small plugin
module registered in :mod:`drivers.registry`. Nothing here imports ``station``.
"""

from drivers.base import DeviceInfo, Driver, SampleBatch, StreamStats
from drivers.device_string import DeviceSpec, parse_device_string
from drivers.errors import (
    DeviceDisconnected,
    DeviceTimeout,
    DriverError,
    MalformedInput,
    UnknownParameter,
    WriteMismatch,
    WriteRefused,
)
from drivers.registry import open_driver

__all__ = [
    "DeviceDisconnected",
    "DeviceInfo",
    "DeviceSpec",
    "DeviceTimeout",
    "Driver",
    "DriverError",
    "MalformedInput",
    "SampleBatch",
    "StreamStats",
    "UnknownParameter",
    "WriteMismatch",
    "WriteRefused",
    "open_driver",
    "parse_device_string",
]
