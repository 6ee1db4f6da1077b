"""Fixtures of the CAN driver tests: simulated nodes on private python-can virtual channels."""

from __future__ import annotations

import itertools
import os

import pytest

from drivers.simulated.can_node import SimulatedCanNode
from drivers.simulated.device import SimulatedDevice

_channels = itertools.count()


@pytest.fixture
def channel() -> str:
    """A virtual channel no other test uses (virtual buses are shared per process)."""
    return f"cantest-{os.getpid()}-{next(_channels)}"


@pytest.fixture
def make_node(channel):
    """Factory of started simulated nodes on ``channel``; all stopped at teardown."""
    nodes: list[SimulatedCanNode] = []

    def make(
        protocol: str = "dronecan",
        *,
        rate_hz: float = 200.0,
        speed: float = 1.0,
        seed: int = 1,
        **kwargs,
    ) -> SimulatedCanNode:
        kwargs.setdefault("channel", channel)
        if protocol == "dronecan":
            kwargs.setdefault("status_hz", 10.0)
        device = SimulatedDevice(seed=seed, rate_hz=rate_hz, speed=speed)
        node = SimulatedCanNode(device, protocol=protocol, seed=seed, **kwargs)
        node.start()
        nodes.append(node)
        return node

    yield make
    for node in nodes:
        node.stop()


@pytest.fixture
def open_can(channel):
    """Factory of opened CAN drivers on ``channel``; all closed at teardown."""
    from drivers.registry import open_driver

    drivers = []

    def make(query: str, target: str | None = None):
        d = open_driver(f"can:virtual:{target or channel}?{query}")
        drivers.append(d)
        d.open()
        return d

    yield make
    for d in drivers:
        d.stop()
        d.close()
