"""Fixtures of the MAVLink driver tests: simulated vehicles on free loopback ports."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from drivers.mavlink import MavlinkDriver
from drivers.registry import open_driver
from drivers.simulated.mavlink_vehicle import MavlinkVehicle


@pytest.fixture
def make_vehicle() -> Iterator[Any]:
    """make_vehicle(**VehicleConfig fields) → a started vehicle on a free port."""
    started: list[MavlinkVehicle] = []

    def make(**kw: Any) -> MavlinkVehicle:
        kw.setdefault("rate_hz", 200.0)
        kw.setdefault("speed", 5.0)
        vehicle = MavlinkVehicle(port=0, **kw).start()
        started.append(vehicle)
        return vehicle

    yield make
    for vehicle in started:
        vehicle.stop()


@pytest.fixture
def connect() -> Iterator[Any]:
    """connect(vehicle or device string, **options) → an opened MavlinkDriver."""
    opened: list[MavlinkDriver] = []

    def make(vehicle: MavlinkVehicle | str, **options: Any) -> MavlinkDriver:
        options.setdefault("param_timeout", 0.3)
        if isinstance(vehicle, str):  # e.g. udpin: before any vehicle exists
            query = "&".join(f"{k}={v}" for k, v in options.items())
            device = vehicle + (f"?{query}" if query else "")
        else:
            device = vehicle.device_string(**options)
        driver = open_driver(device)
        assert isinstance(driver, MavlinkDriver)
        driver.open()
        opened.append(driver)
        return driver

    yield make
    for driver in opened:
        driver.stop()
        driver.close()
