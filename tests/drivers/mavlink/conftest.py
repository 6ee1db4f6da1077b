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


class SerialBridge:
    """A pseudo-terminal wired to a simulated vehicle's TCP port: the station opens the
    pty's slave path as a serial port (``mavlink:/dev/pts/N?baud=...``). Like a
    telemetry radio, it stays open while the vehicle reboots and reconnects to it."""

    def __init__(self, port: int) -> None:
        import os
        import threading
        import tty

        self.port = port
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._pump, daemon=True)
        self._thread.start()

    def _pump(self) -> None:
        import os
        import select
        import socket
        import time

        while not self._stop.is_set():
            try:
                sock = socket.create_connection(("127.0.0.1", self.port), timeout=0.5)
            except OSError:
                time.sleep(0.1)
                continue
            with sock:
                while not self._stop.is_set():
                    ready, _, _ = select.select([sock, self.master], [], [], 0.1)
                    if sock in ready:
                        try:
                            data = sock.recv(65536)
                        except OSError:
                            data = b""
                        if not data:
                            break  # the vehicle went away: connect again
                        os.write(self.master, data)
                    if self.master in ready:
                        data = os.read(self.master, 65536)
                        try:
                            sock.sendall(data)
                        except OSError:
                            break

    def close(self) -> None:
        import os

        self._stop.set()
        self._thread.join(timeout=2)
        os.close(self.master)
        os.close(self.slave)


@pytest.fixture
def vehicle_on() -> Iterator[Any]:
    """vehicle_on(transport, **VehicleConfig fields) → (vehicle, device string), over
    ``tcp``, ``udp`` (the vehicle sends to a listening station: udpin) or ``serial``
    (a pty bridged to the vehicle)."""
    import socket

    started: list[Any] = []

    def make(transport: str, **kw: Any) -> tuple[MavlinkVehicle, str]:
        kw.setdefault("rate_hz", 200.0)
        kw.setdefault("speed", 5.0)
        if transport == "udp":
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.bind(("127.0.0.1", 0))
                port = s.getsockname()[1]
            vehicle = MavlinkVehicle(udp_out=("127.0.0.1", port), **kw).start()
            started.append(vehicle)
            return vehicle, f"mavlink:{vehicle.url}"
        vehicle = MavlinkVehicle(port=0, **kw).start()
        started.append(vehicle)
        if transport == "serial":
            bridge = SerialBridge(vehicle.port)
            started.append(bridge)
            return vehicle, f"mavlink:{bridge.path}?baud=921600"
        return vehicle, f"mavlink:{vehicle.url}"

    yield make
    for item in reversed(started):
        item.stop() if isinstance(item, MavlinkVehicle) else item.close()


@pytest.fixture
def open_device() -> Iterator[Any]:
    """open_device(device string, **options) → an opened MavlinkDriver (closed after)."""
    opened: list[MavlinkDriver] = []

    def make(device: str, **options: Any) -> MavlinkDriver:
        options.setdefault("param_timeout", 0.3)
        sep = "&" if "?" in device else "?"
        query = "&".join(f"{k}={v}" for k, v in options.items())
        driver = open_driver(device + (sep + query if query else ""))
        assert isinstance(driver, MavlinkDriver)
        driver.open()
        opened.append(driver)
        return driver

    yield make
    for driver in opened:
        driver.stop()
        driver.close()
