"""Helpers shared by the MAVLink driver tests (TCP and UDP)."""

from __future__ import annotations

import time

from drivers.base import SampleBatch
from drivers.mavlink import MavlinkDriver


def collect(driver: MavlinkDriver, n: int, timeout: float = 10.0) -> SampleBatch:
    """At least n samples (fails after timeout s)."""
    batches, total, deadline = [], 0, time.monotonic() + timeout
    while total < n:
        assert time.monotonic() < deadline, f"only {total} of {n} samples"
        b = driver.read(timeout=0.5)
        if b is not None:
            batches.append(b)
            total += len(b)
    return SampleBatch.concat(batches)
