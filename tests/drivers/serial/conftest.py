"""Fixtures of the serial driver tests: a simulated device on a pseudo-terminal."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from drivers.registry import open_driver
from drivers.simulated.serial_peer import SerialPeer


@pytest.fixture
def serial_pair() -> Iterator[Any]:
    """serial_pair(fmt, options="", **peer_kw) → (peer, opened SerialDriver)."""
    made: list[tuple[SerialPeer, Any]] = []

    def make(fmt: str = "vectornav", options: str = "", **kw: Any):
        kw.setdefault("rate_hz", 400.0)
        peer = SerialPeer(fmt, **kw)
        path = peer.start()
        drv = open_driver(f"serial:{path}?format={fmt}&baud=921600&param_timeout=0.15{options}")
        made.append((peer, drv))
        drv.open()
        return peer, drv

    yield make
    for peer, drv in made:
        drv.stop()
        drv.close()
        peer.stop()
