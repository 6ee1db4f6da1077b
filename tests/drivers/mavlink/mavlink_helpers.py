"""Helpers shared by the MAVLink driver tests (TCP and UDP)."""

from __future__ import annotations

import itertools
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


def match_raw(vehicle, batch: SampleBatch, imu: int | None = None):
    """The simulator's raw samples of the batch's IMU at its device timestamps. A
    reboot restarts the device clock: the epoch (latest first) holding them all is used."""
    import numpy as np

    usec, acc, gyr = vehicle.raw_samples(batch.imu if imu is None else imu)
    want = np.rint(batch.t * 1e6).astype(np.int64)
    cuts = [0, *(np.flatnonzero(np.diff(usec) < 0) + 1).tolist(), len(usec)]
    for a, b in reversed(list(itertools.pairwise(cuts))):
        idx = a + np.searchsorted(usec[a:b], want)
        if np.all(idx < b) and np.array_equal(usec[idx], want):
            return acc[idx], gyr[idx]
    raise AssertionError("the batch's timestamps are not those of samples the vehicle sent")
