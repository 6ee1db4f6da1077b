"""The session's side of the device: read what the driver queued, split it per IMU, record it.

:meth:`DeviceLink.pump` is the one place samples enter a session: it waits for
the driver (at most ~50 times a second), splits batches by ``SampleBatch.imu``
into the session's streams, appends each stream's samples to its raw recording
(before anything else looks at them, so a crash loses at most the last
moments), checks the device clock, and counts. A lost link is handed to the
session's reconnect step (DESIGN section 6, ``reconnecting``) when the state
allows it, else raised.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any

import numpy as np

from drivers.base import Driver, SampleBatch
from drivers.errors import DeviceDisconnected, DeviceTimeout, DriverError
from station.sessions.failures import Failure

if TYPE_CHECKING:
    from station.sessions.stream import SensorStream

LOOP_PERIOD_S = 0.02  # wall: the loop wakes at most 50 times a second


class DeviceLink:
    """Reads one driver for one session. ``streams``: instance → stream."""

    def __init__(
        self,
        driver: Driver,
        streams: dict[int, SensorStream],
        *,
        check_cancel: Callable[[], None],
        no_data_timeout_s: float,
        on_lost: Callable[[DriverError], None] | None = None,
        state_fn: Callable[[], str] = lambda: "the session",
    ) -> None:
        self._state_fn = state_fn
        self.driver = driver
        self.streams = streams
        self._check_cancel = check_cancel
        self.no_data_timeout_s = no_data_timeout_s
        self._on_lost = on_lost
        self._last_pump_wall = 0.0
        self.last_data_wall = time.monotonic()
        self.samples = 0
        self.foreign = 0  # samples of IMUs the session does not calibrate (not selected)
        #: device-clock gaps the link bridged by reconnecting: [(t_before, t_after), ...]
        self.breaks: list[tuple[float, float]] = []
        self.resumed = False

    @contextlib.contextmanager
    def losses_raise(self) -> Iterator[None]:
        """Within: a lost device raises from :meth:`pump` instead of waiting for it
        (a check that runs while the session already waits, as the reading check)."""
        on_lost, self._on_lost = self._on_lost, None
        try:
            yield
        finally:
            self._on_lost = on_lost

    def pump(self, record: bool = True) -> dict[int, SampleBatch] | None:
        """Everything queued now (waiting up to 0.2 s wall), per IMU instance; None if nothing."""
        self._check_cancel()
        pause = LOOP_PERIOD_S - (time.monotonic() - self._last_pump_wall)
        if pause > 0:
            time.sleep(pause)
        self._last_pump_wall = time.monotonic()
        try:
            batches = self._read()
        except DriverError as exc:
            if isinstance(exc, DeviceDisconnected | DeviceTimeout) and self._on_lost is not None:
                self._on_lost(exc)  # waits for the device (or raises); then go on
                self.last_data_wall = time.monotonic()
                return None
            raise
        if not batches:
            silent = time.monotonic() - self.last_data_wall
            if silent > self.no_data_timeout_s:
                exc = DeviceTimeout(
                    f"no samples for {silent:.0f} s",
                    hint="check that the device is streaming (rate, link, power)",
                )
                if self._on_lost is not None:
                    self._on_lost(exc)
                    self.last_data_wall = time.monotonic()
                    return None
                raise exc
            return None
        self.last_data_wall = time.monotonic()
        per_imu = _group(batches)
        out: dict[int, SampleBatch] = {}
        for imu, batch in per_imu.items():
            stream = self.streams.get(imu)
            if stream is None:
                self.foreign += len(batch)
                continue
            batch = self._continue_clock(stream, batch)
            self._check_clock(stream, batch)
            if record:
                stream.append(batch)
            stream.t_device = float(batch.t[-1])
            self.samples += len(batch)
            out[imu] = batch
        return out or None

    def _read(self) -> list[SampleBatch]:
        first = self.driver.read(timeout=0.2)
        if first is None:
            return []
        batches = [first]
        while True:  # drain what is queued; an error comes back at the next read
            try:
                nxt = self.driver.read(timeout=0)
            except DriverError:
                break
            if nxt is None:
                break
            batches.append(nxt)
        return batches

    def _continue_clock(self, stream: SensorStream, batch: SampleBatch) -> SampleBatch:
        """After a resume, the first samples decide whether the device clock went on or
        restarted (a power cycle): a restarted clock is shifted to continue after the
        recording. Either way the seam is a break between poses."""
        if stream.resume_t is not None:
            last = stream.resume_t
            stream.resume_t = None
            # compared as recorded (with the offset of an earlier restart): a clock that
            # went on keeps its gap, one that restarted continues one step after
            if float(batch.t[0]) + stream.t_offset <= last:
                stream.t_offset = last + 1.0 / max(stream.rate, 1e-9) - float(batch.t[0])
            self.breaks.append((last, float("nan")))
        if stream.clock_may_restart:
            last = stream.t_device
            back = np.flatnonzero(np.diff(batch.t) < 0)
            if back.size:  # samples from before the reboot, then the new epoch
                batch = batch.part(slice(int(back[-1]) + 1, None))
                stream.clock_may_restart = False
                stream.t_device = None
            elif last is not None and batch.t[0] < last:
                stream.clock_may_restart = False
                stream.t_device = None
        if stream.t_offset:
            batch = dataclasses.replace(batch, t=batch.t + stream.t_offset)
        return batch

    def _check_clock(self, stream: SensorStream, batch: SampleBatch) -> None:
        last = stream.t_device
        if (last is not None and batch.t[0] < last) or np.any(np.diff(batch.t) < 0):
            # the recording and every duration need one monotonic device clock (repeated
            # stamps of a quantised clock are fine: the recording's reader re-times them)
            raise Failure(
                "device_rebooted",
                f"the device clock went back during {self._state_fn()} "
                f"({stream.label}; the device restarted?)",
                "keep the device powered and start a new session"
                + (
                    f"; the samples before the restart are saved in {stream.recording_path}"
                    if stream.recorded
                    else ""
                ),
            )

    def stats(self) -> dict[str, Any]:
        st = self.driver.stats
        return {
            "samples": self.samples,
            "gaps": st.gaps,
            "lost_samples": st.lost_samples,
            "dropped_samples": st.dropped_samples,
            "malformed": st.malformed,
            "reconnects": st.reconnects,
        }


def _group(batches: list[SampleBatch]) -> dict[int, SampleBatch]:
    """Consecutive batches per IMU, in arrival order within each IMU."""
    parts: dict[int, list[SampleBatch]] = defaultdict(list)
    for b in batches:
        if len(b):
            parts[b.imu].append(b)
    return {imu: SampleBatch.concat(bs) for imu, bs in parts.items()}
