"""Helpers shared by the MAVLink driver tests (TCP and UDP)."""

from __future__ import annotations

import time

from drivers.base import SampleBatch
from drivers.mavlink import MavlinkDriver


def collect(
    driver: MavlinkDriver, n: int, timeout: float = 10.0, imu: int | None = None
) -> SampleBatch:
    """At least n samples of IMU ``imu`` (default: the driver's first IMU; batches of
    the other IMUs are read and dropped). Fails after timeout s."""
    imu = driver.imu if imu is None else imu
    batches, total, deadline = [], 0, time.monotonic() + timeout
    while total < n:
        assert time.monotonic() < deadline, f"only {total} of {n} samples of IMU {imu}"
        b = driver.read(timeout=0.5)
        if b is not None and b.imu == imu:
            batches.append(b)
            total += len(b)
    return SampleBatch.concat(batches)


def collect_all(driver: MavlinkDriver, n: int, timeout: float = 10.0) -> dict[int, SampleBatch]:
    """At least n samples of every IMU the driver streams: ``{imu: batch}``."""
    want = driver.info.imu_instances()
    got: dict[int, list[SampleBatch]] = {i: [] for i in want}
    deadline = time.monotonic() + timeout
    while min(sum(len(b) for b in got[i]) for i in want) < n:
        counts = {i: sum(len(b) for b in got[i]) for i in want}
        assert time.monotonic() < deadline, f"samples per IMU {counts}, {n} wanted"
        b = driver.read(timeout=0.5)
        if b is not None:
            assert b.imu in got, f"a batch of IMU {b.imu}, not streamed"
            got[b.imu].append(b)
    return {i: SampleBatch.concat(bs) for i, bs in got.items()}
