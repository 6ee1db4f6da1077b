"""The device clock across reconnect seams (DeviceLink._continue_clock): a restarted clock
continues one step after the recording, a clock that went on keeps its gap — also after
an earlier restart shifted the stream."""

from __future__ import annotations

import numpy as np

from drivers.base import ImuInfo, SampleBatch
from station.sessions.link import DeviceLink
from station.sessions.stream import SensorStream

RATE = 100.0


def batch(t0: float, n: int = 5) -> SampleBatch:
    t = t0 + np.arange(n) / RATE
    return SampleBatch(t, np.zeros((n, 3)), np.zeros((n, 3)))


def seam(link: DeviceLink, stream: SensorStream, b: SampleBatch) -> np.ndarray:
    stream.resume_t = stream.t_device  # what a reconnect sets
    out = link._continue_clock(stream, b)
    stream.t_device = float(out.t[-1])
    return out.t


def test_restart_then_a_clock_that_went_on() -> None:
    stream = SensorStream(ImuInfo(0), None, primary=True)
    stream.rate = RATE
    link = DeviceLink(None, {0: stream}, check_cancel=lambda: None, no_data_timeout_s=5.0)  # type: ignore[arg-type]
    stream.t_device = 50.0
    # plugged back in power-cycled: its clock from 0 continues one step after 50 s
    t = seam(link, stream, batch(0.0))
    assert np.isclose(t[0], 50.0 + 1 / RATE)
    # pulled again, back without a power cycle 3 s (device clock) later: the gap stays
    last = stream.t_device
    t = seam(link, stream, batch(0.04 + 3.0 + 1 / RATE))
    assert np.isclose(t[0] - last, 3.0 + 1 / RATE)
    assert [b[0] for b in link.breaks] == [50.0, last]
