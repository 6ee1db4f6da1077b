"""The abstract driver every transport implements.

A driver opens a connection, identifies the device, streams batches of samples
stamped with the *device's* clock, and reads/writes/saves calibration
parameters, confirming each write by reading it back.

Streaming runs on a reader thread owned by the base class: a subclass
implements :meth:`Driver._read_batches` (a blocking generator of batches) and
the base class moves batches to a bounded queue. When the consumer is too slow
the oldest batch is dropped *and counted* (``stats.dropped_batches`` and
``stats.dropped_samples``), never silently.
"""

from __future__ import annotations

import queue
import threading
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from drivers.convention import CalibrationConvention
from drivers.device_string import DeviceSpec
from drivers.errors import DeviceDisconnected, DriverError, UnsupportedOperation


@dataclass(frozen=True)
class SampleBatch:
    """Consecutive samples from one device.

    Attributes:
        t: shape (n,), float64 seconds on the device clock, unwrapped, monotonic
            within a batch (a reboot starts a new epoch, see ``StreamStats.reboots``).
        accel: shape (n, 3), float64 m/s², *uncorrected* (as the sensor measures,
            any correction the device applies already un-applied) unless the
            driver was asked for the device's corrected output.
        gyro: shape (n, 3), float64 rad/s, likewise.
        temp: shape (n,), float64 °C, or None when the device sends none.
        imu: the IMU instance the samples come from (the firmware's instance
            number, 0-based; see :class:`ImuInfo`). A device with several IMUs
            yields one batch per IMU and message; consumers demultiplex by it.
        corrected: True when the samples are the device's own corrected output
            (:meth:`Driver.set_corrected_output`), False when the driver un-applied
            the correction it knows, None when the driver does not say. A switch
            takes effect between batches, never inside one, so a consumer waiting
            for the corrected output skips the batches marked False.
    """

    t: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    temp: np.ndarray | None = None
    imu: int = 0
    corrected: bool | None = None

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @staticmethod
    def concat(batches: list[SampleBatch]) -> SampleBatch:
        """One batch of consecutive batches of *one* IMU (ValueError if they mix IMUs)."""
        if not batches:
            empty = np.empty((0, 3))
            return SampleBatch(np.empty(0), empty, empty.copy(), None)
        imu = batches[0].imu
        if any(b.imu != imu for b in batches):
            raise ValueError("SampleBatch.concat: batches of different IMUs (split by .imu first)")
        temps = [b.temp for b in batches]
        temp = None if any(t is None for t in temps) else np.concatenate(temps)
        marks = {b.corrected for b in batches}
        return SampleBatch(
            np.concatenate([b.t for b in batches]),
            np.concatenate([b.accel for b in batches]),
            np.concatenate([b.gyro for b in batches]),
            temp,
            imu,
            marks.pop() if len(marks) == 1 else None,
        )

    def part(self, index: slice | np.ndarray) -> SampleBatch:
        """The samples selected by ``index`` (a slice or a boolean/integer array)."""
        return SampleBatch(
            self.t[index],
            self.accel[index],
            self.gyro[index],
            None if self.temp is None else self.temp[index],
            self.imu,
            self.corrected,
        )


def split_by_imu(batch: SampleBatch | None) -> dict[int, SampleBatch]:
    """``{imu: batch}`` of one batch (a convenience for consumers of several IMUs)."""
    return {} if batch is None or len(batch) == 0 else {batch.imu: batch}


@dataclass
class ImuInfo:
    """One IMU of a device (DESIGN section 9).

    ``instance``: the firmware's instance number (ArduPilot INS_*n*, PX4 sensor
    instance, MAVLink HIGHRES_IMU ``id`` / SCALED_IMU, _IMU2, _IMU3), 0-based.
    ``accel_id`` / ``gyro_id``: the device's own ids of its sensors (ArduPilot
    INS_ACCn_ID / INS_GYRn_ID, PX4 CAL_ACCn_ID / CAL_GYROn_ID; the PX4 slot is
    the one whose id matches, not the instance). ``source``: which message or
    frame carries its samples (for the operator and the record).
    """

    instance: int = 0
    accel_id: int | None = None
    gyro_id: int | None = None
    name: str = ""
    source: str = ""

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass
class DeviceInfo:
    """Who the device is.

    ``kind`` is a short tag (``sim``, ``ardupilot``, ``px4``, ``dronecan``,
    ``serial-csv``, ...); ``unique_id`` is the identity used as the DUT's key
    when the operator enters no serial.
    """

    kind: str
    unique_id: str
    firmware: str = ""
    name: str = ""
    details: dict[str, Any] = field(default_factory=dict)
    #: the IMUs this connection streams (after any ``imu=`` selection); empty = one IMU, 0
    imus: list[ImuInfo] = field(default_factory=list)
    #: where ``unique_id`` comes from: ``device`` (the device says who it is: a UID, a
    #: serial number) or ``port`` (only where it is connected: a port path, a USB
    #: adapter, a bus channel, a MAVLink system id), which another unit of the same type
    #: on that port shares; a reconnect then also checks the reading signature
    identity_source: str = "device"

    def imu_instances(self) -> list[int]:
        return [i.instance for i in self.imus] or [0]

    def identity(self) -> dict[str, Any]:
        """What makes this the same device after a reconnect: its id and its IMUs' ids."""
        return {
            "kind": self.kind,
            "unique_id": self.unique_id,
            "imus": [[i.instance, i.accel_id, i.gyro_id] for i in self.imus],
        }


@dataclass
class StreamStats:
    """Counters of one stream, all since ``start()``."""

    samples: int = 0  # samples delivered to the queue
    batches: int = 0
    gaps: int = 0  # discontinuities seen (sequence numbers / timestamp jumps)
    lost_samples: int = 0  # samples estimated missing inside those gaps
    dropped_batches: int = 0  # batches dropped because the consumer was too slow
    dropped_samples: int = 0
    malformed: int = 0  # frames/lines that did not parse (skipped)
    reboots: int = 0  # device clock went backwards: the device restarted
    reconnects: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class Driver(ABC):
    """Base class of all transports. Use as a context manager or call open/close."""

    scheme: ClassVar[str] = ""
    #: bounded queue length in batches; a driver batching 10 ms holds ~40 s.
    queue_batches: ClassVar[int] = 4096

    def __init__(self, spec: DeviceSpec) -> None:
        self.spec = spec
        self.stats = StreamStats()
        self._queue: queue.Queue[SampleBatch] = queue.Queue(maxsize=self.queue_batches)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._stream_error: DriverError | None = None
        self._stats_lock = threading.Lock()
        self.info: DeviceInfo | None = None

    # ----------------------------------------------------------------- lifecycle
    @abstractmethod
    def open(self) -> DeviceInfo:
        """Connect and identify the device. Sets and returns ``self.info``."""

    @abstractmethod
    def close(self) -> None:
        """Release the connection. Safe to call twice."""

    def __enter__(self) -> Driver:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
        self.close()

    def reconnect(self) -> DeviceInfo:
        """Close and open again (after an unplug); counted in ``stats.reconnects``."""
        self.stop()
        self.close()
        info = self.open()
        self._count(reconnects=1)
        return info

    # ----------------------------------------------------------------- streaming
    @abstractmethod
    def _read_batches(self, rate_hz: float | None) -> Iterator[SampleBatch]:
        """Blocking generator of batches, run on the reader thread.

        Return when ``self._stop`` is set. Raise a :class:`DriverError` (usually
        :class:`DeviceDisconnected`) when the stream cannot go on. Count gaps,
        malformed input and reboots in ``self.stats`` via :meth:`_count`.
        """

    def _handed_over(self, handoff: queue.Queue[Any] | queue.SimpleQueue[Any]) -> Iterator[Any]:
        """What a link thread puts on ``handoff``, until ``self._stop``: batches are
        yielded, a :class:`DriverError` (the link thread's verdict) is raised."""
        while not self._stop.is_set():
            try:
                item = handoff.get(timeout=0.1)
            except queue.Empty:
                continue
            if isinstance(item, DriverError):
                raise item
            yield item

    def start(self, rate_hz: float | None = None) -> None:
        """Start streaming on a reader thread (asks the device for ``rate_hz`` if it can)."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._stream_error = None
        self._thread = threading.Thread(
            target=self._reader, args=(rate_hz,), name=f"{self.scheme}-reader", daemon=True
        )
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=5.0)
        self._thread = None

    @property
    def streaming(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def read(self, timeout: float | None = None) -> SampleBatch | None:
        """Next batch, or None after ``timeout`` seconds with none.

        Raises the stream's error (e.g. :class:`DeviceDisconnected`) once the
        queue is drained and the reader has died, so no sample is lost to it.
        """
        try:
            return self._queue.get(timeout=timeout) if timeout != 0 else self._queue.get_nowait()
        except queue.Empty:
            if self._stream_error is not None:
                raise self._stream_error from None
            return None

    def read_all(self) -> SampleBatch:
        """Everything queued now, concatenated (possibly empty)."""
        batches: list[SampleBatch] = []
        while True:
            try:
                batches.append(self._queue.get_nowait())
            except queue.Empty:
                break
        if not batches and self._stream_error is not None:
            raise self._stream_error
        return SampleBatch.concat(batches)

    @property
    def stream_error(self) -> DriverError | None:
        return self._stream_error

    def _count(self, **deltas: int) -> None:
        with self._stats_lock:
            for key, value in deltas.items():
                setattr(self.stats, key, getattr(self.stats, key) + value)

    def _emit(self, batch: SampleBatch) -> None:
        if len(batch) == 0:
            return
        while True:
            try:
                self._queue.put_nowait(batch)
                break
            except queue.Full:
                try:
                    old = self._queue.get_nowait()
                except queue.Empty:
                    continue
                self._count(dropped_batches=1, dropped_samples=len(old))
        self._count(samples=len(batch), batches=1)

    def _reader(self, rate_hz: float | None) -> None:
        try:
            for batch in self._read_batches(rate_hz):
                self._emit(batch)
                if self._stop.is_set():
                    break
        except DriverError as exc:
            self._stream_error = exc
        except Exception as exc:  # a bug or an unexpected OS error: still typed for the caller
            self._stream_error = DeviceDisconnected(f"stream stopped: {exc!r}")

    # ---------------------------------------------------------------- parameters
    def get_param(self, name: str) -> float:
        """Read one parameter. Raises UnknownParameter, DeviceTimeout."""
        raise UnsupportedOperation(f"{self.scheme} device holds no parameters")

    def set_param(self, name: str, value: float) -> float:
        """Write one parameter and return the value the device now holds (read back).

        Raises WriteRefused, WriteMismatch, UnknownParameter, DeviceTimeout.
        """
        raise UnsupportedOperation(f"{self.scheme} device takes no parameters")

    def save_params(self) -> None:
        """Persist parameters where the device needs an explicit save (no-op otherwise)."""

    def list_params(self) -> dict[str, float]:
        raise UnsupportedOperation(f"{self.scheme} device holds no parameters")

    # ------------------------------------------------------------------- extras
    def set_corrected_output(self, corrected: bool) -> None:
        """Ask for the device's own corrected output instead of uncorrected samples.

        Used by the verification step after a write. Drivers of devices that
        apply no correction ignore it.
        """

    def require_temperature(self) -> None:
        """The session needs each IMU's temperature with its samples (a thermal
        calibration); called after ``open``, before ``start``. A driver with a choice of
        messages picks those that carry it; one that cannot be made to send it raises
        a DriverError saying what to change. Drivers without a choice ignore it (a
        stream without temperature is refused by the session, ``no_temperature``)."""

    def convention(self, imu: int = 0) -> CalibrationConvention | None:
        """How this device stores the calibration of IMU ``imu`` (None: it stores none)."""
        return None

    def thermal_firmware(self, imu: int = 0) -> str | None:
        """Whose thermal-compensation parameters IMU ``imu`` holds: ``"ardupilot"``
        (INS_TCALn_*) or ``"px4"`` (TC_A*/TC_G*), as drivers/thermal_convention.py maps
        them; None: the device holds none (a thermal fit can only be exported)."""
        return None

    def board_rotation(self) -> np.ndarray | None:
        """(3, 3) rotation from the frame the calibration is stored in to the vehicle frame
        (``v_vehicle = R @ v_stored``; ArduPilot AHRS_ORIENTATION, PX4 SENS_BOARD_ROT with
        its trims), or None for none. Streamed samples are in the stored frame: the driver
        un-applies the rotation exactly as the firmware applies it."""
        return None

    def reboot(self, timeout_s: float = 60.0) -> DeviceInfo:
        """Reboot the device and reconnect to it (for parameters that take effect at boot).

        Returns the device's identity after the reboot. Raises UnsupportedOperation
        when the device cannot be rebooted remotely, DeviceTimeout when it does not
        come back within ``timeout_s``."""
        raise UnsupportedOperation(f"{self.scheme} device cannot be rebooted by the station")

    def device_checks(self) -> list[dict[str, Any]]:
        """The device's own verdict on its calibration, asked for now: a list of
        ``{"name", "pass", "message"}`` (ArduPilot's pre-arm accelerometer checks, PX4's
        calibration state); [] when the device has no such check."""
        return []

    def firmware_overrides(self) -> list[dict[str, Any]]:
        """Firmware settings that will override or bypass written calibration values:
        ``{"param", "value", "effect", "keep"}`` (``keep``: the value that keeps them)."""
        return []

    def follow_prompt(self, target_gravity: np.ndarray | None) -> None:
        """Hint that the operator was asked to put gravity along ``target_gravity``
        (unit vector, body frame). Real devices ignore it; simulated devices move there."""
