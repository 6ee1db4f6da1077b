"""The base driver's reader thread and bounded queue: drops are counted, errors surface
after the queued samples."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from drivers.base import DeviceInfo, Driver, SampleBatch
from drivers.device_string import parse_device_string
from drivers.errors import DeviceDisconnected, UnsupportedOperation


class FakeDriver(Driver):
    """Emits ``n_batches`` batches of ``size`` samples as fast as it can, then fails or ends."""

    scheme = "fake"
    queue_batches = 8

    def __init__(self, n_batches: int, size: int = 5, fail: bool = False) -> None:
        super().__init__(parse_device_string("sim:"))
        self.n_batches, self.size, self.fail = n_batches, size, fail
        self.produced = threading.Event()

    def open(self) -> DeviceInfo:
        self.info = DeviceInfo("fake", "FAKE-1")
        return self.info

    def close(self) -> None:
        pass

    def _read_batches(self, rate_hz: float | None) -> Iterator[SampleBatch]:
        for i in range(self.n_batches):
            t = (i * self.size + np.arange(self.size)) / 100.0
            yield SampleBatch(t, np.zeros((self.size, 3)), np.zeros((self.size, 3)))
        self.produced.set()
        if self.fail:
            raise DeviceDisconnected("cable pulled")


def drain(drv: Driver) -> list[SampleBatch]:
    out = []
    while (b := drv.read(timeout=0)) is not None:
        out.append(b)
    return out


def test_slow_consumer_drops_oldest_and_counts() -> None:
    drv = FakeDriver(n_batches=50, size=5)
    drv.open()
    drv.start()
    assert drv.produced.wait(5)
    drv._thread.join(5)
    got = drain(drv)
    # the queue holds the newest 8; the 42 oldest were dropped, each counted
    assert len(got) == FakeDriver.queue_batches
    assert drv.stats.dropped_batches == 50 - FakeDriver.queue_batches
    assert drv.stats.dropped_samples == 5 * (50 - FakeDriver.queue_batches)
    assert drv.stats.samples == 250 and drv.stats.batches == 50
    assert got[-1].t[-1] == pytest.approx(249 / 100.0)  # the newest survive
    assert got[0].t[0] == pytest.approx((50 - 8) * 5 / 100.0)


def test_every_sample_is_delivered_or_counted() -> None:
    drv = FakeDriver(n_batches=200, size=3)
    got: list[SampleBatch] = []
    drv.start()
    deadline = time.monotonic() + 5
    while (drv.streaming or drv._queue.qsize()) and time.monotonic() < deadline:
        b = drv.read(timeout=0.05)
        if b is not None:
            got.append(b)
    got += drain(drv)
    assert drv.stats.samples == 600
    assert sum(map(len, got)) + drv.stats.dropped_samples == 600
    t = np.concatenate([b.t for b in got])
    assert np.all(np.diff(t) > 0)  # what arrives is in order, drops only take the oldest


def test_stream_error_is_raised_after_the_queue_drains() -> None:
    drv = FakeDriver(n_batches=3, size=4, fail=True)
    drv.start()
    drv._thread.join(5)
    batches = [drv.read(timeout=0.1) for _ in range(3)]
    assert all(b is not None and len(b) == 4 for b in batches)
    with pytest.raises(DeviceDisconnected, match="cable pulled"):
        drv.read(timeout=0.1)
    with pytest.raises(DeviceDisconnected):
        drv.read_all()


def test_concat_and_empty_batches() -> None:
    a = SampleBatch(np.arange(2.0), np.ones((2, 3)), np.zeros((2, 3)), np.full(2, 20.0))
    b = SampleBatch(np.arange(2.0, 5.0), np.ones((3, 3)), np.zeros((3, 3)), None)
    both = SampleBatch.concat([a, b])
    assert len(both) == 5 and both.temp is None
    assert np.array_equal(both.t, np.arange(5.0))
    assert len(SampleBatch.concat([])) == 0


def test_base_params_are_unsupported() -> None:
    drv = FakeDriver(1)
    with pytest.raises(UnsupportedOperation):
        drv.get_param("X")
    with pytest.raises(UnsupportedOperation):
        drv.set_param("X", 1.0)
