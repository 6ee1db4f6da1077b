"""One sensor stream of a session: one IMU of the device, with everything that is its own.

A board with several IMUs and a fixture of several devices are the same shape
(DESIGN sections 9 and 12): one pose sequence, many streams, each with its own
live detector and threshold, raw recording, accepted poses (on its own device
clock), fit, write plan, review and verification. A :class:`SensorStream`
holds that per-IMU state; the phases in :mod:`station.sessions.phases` work on
a session's list of streams, and :class:`station.sessions.sequencer.PoseSequencer`
accepts a pose only when every stream it serves is still at it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drivers.base import ImuInfo, SampleBatch
from station.sessions import detector as live
from station.sessions.failures import Failure

log = logging.getLogger(__name__)


@dataclass
class StillRun:
    """A still run of decided samples of one stream: sums for its mean gravity direction."""

    t0: float
    t1: float
    n: int = 0
    sum_a: np.ndarray = field(default_factory=lambda: np.zeros(3))
    sum_g: np.ndarray = field(default_factory=lambda: np.zeros(3))
    #: the sequencer has decided on this run (accepted or rejected): it is not offered again
    evaluated: bool = False
    #: index of the pose this run was accepted as (the hold's end time follows the run)
    pose_index: int | None = None
    #: still samples before ``t0`` that the detector's trailing window needed to call the
    #: first one still (window − 1): the offline interval starts there (static_detection)
    lead: int = 0
    #: the warm-up's still run going on into collecting (its samples add to pose 0's)
    warmup: bool = False

    @property
    def duration(self) -> float:
        return self.t1 - self.t0

    @property
    def samples(self) -> int:
        """Still samples of the interval as the offline fit will see it (lead included)."""
        return self.n + self.lead

    @property
    def mean_accel(self) -> np.ndarray:
        """(3,) mean raw reading of the run, as streamed (raw units)."""
        return self.sum_a / max(self.n, 1)

    @property
    def gravity(self) -> np.ndarray:
        """Unit vector (3,) of the run's mean specific force, stream (stored) frame."""
        g = self.sum_a / max(self.n, 1)
        return g / (np.linalg.norm(g) or 1.0)

    def add(self, t: np.ndarray, accel: np.ndarray, gyro: np.ndarray) -> None:
        self.t1 = float(t[-1])
        self.n += int(t.shape[0])
        self.sum_a += accel.sum(axis=0)
        self.sum_g += gyro.sum(axis=0)


@dataclass
class WarmupState:
    """The warm-up attempt of one stream (see :mod:`station.sessions.phases.warmup`)."""

    floor: float = float("inf")
    leftover: np.ndarray = field(default_factory=lambda: np.empty(0))
    attempt: dict[str, Any] | None = None
    chunks: list[SampleBatch] = field(default_factory=list)
    block: int = 1
    done: bool = False
    restarts: int = 0


class SensorStream:
    """Per-IMU state of a session. Not thread-safe by itself: the session's lock guards
    what other threads read (poses, review, verify) through the session's snapshot."""

    def __init__(self, imu: ImuInfo, recording_path: Path | None, *, primary: bool) -> None:
        self.imu = imu
        self.instance = imu.instance
        self.primary = primary
        self.recording_path = recording_path
        self.writer: Any = None
        self.recorded = 0
        self.convention: Any = None
        self.rate = 100.0
        self.window = 2
        self.k = live.LIVE_K
        self.threshold = float("inf")
        self.detector: live.LiveDetector | None = None
        self.warm = WarmupState()
        self.warmup_info: dict[str, Any] | None = None
        self.t_device: float | None = None
        #: resumed after a restart: the last recorded device time (the clock may restart)
        self.resume_t: float | None = None
        #: added to this stream's device times (a device clock that restarted during a resume)
        self.t_offset = 0.0
        #: the station rebooted the device: its clock restarts once (not a fault)
        self.clock_may_restart = False
        self.run: StillRun | None = None
        self.still = False
        self.last_gravity: np.ndarray | None = None
        self.poses: list[dict[str, Any]] = []
        self.noise_std = 0.01
        # results of the fit and after
        self.record: dict[str, Any] | None = None
        self.stored: dict[str, Any] | None = None
        self.write_plan: Any = None
        self.review: dict[str, Any] | None = None
        self.verify: dict[str, Any] | None = None
        self.calibration_id: int | None = None
        self.accel_model = "full"
        self.gyro_model = "full"
        # thermal sessions (station.sessions.phases.thermal_*): still runs [t0, t1] (device
        # clock) recorded during the ramp, and the ThermalFit of this IMU
        self.thermal_runs: list[list[float]] = []
        self.thermal_fit: Any = None
        #: a resumed thermal session: the track rebuilt from the recording (thermal_collect)
        self.thermal_track: Any = None

    # ------------------------------------------------------------- naming
    @property
    def label(self) -> str:
        """How the operator sees this stream: ``IMU 1`` for instance 0 (firmware-style)."""
        return f"IMU {self.instance + 1}"

    def sensor(self) -> dict[str, Any]:
        """The record's ``sensor`` part (DESIGN section 9)."""
        return {
            "instance": self.instance,
            "device_id": self.imu.accel_id,
            "accel_id": self.imu.accel_id,
            "gyro_id": self.imu.gyro_id,
            "kind": self.imu.name or None,
            "source": self.imu.source or None,
        }

    # ---------------------------------------------------------- recording
    def open_recording(
        self, factory: Any, meta: dict[str, Any], first: SampleBatch | None, *, append: bool = False
    ) -> None:
        """(Re)start the raw recording with ``first``; ``append`` reopens an existing file."""
        if not append:
            self.finish_recording(delete=True)
        if self.recording_path is None or factory is None:
            return
        self.recording_path.parent.mkdir(parents=True, exist_ok=True)
        self.writer = factory(self.recording_path, meta)
        if not append:
            self.recorded = 0
        if first is not None and len(first):
            self.append(first)

    def append(self, batch: SampleBatch) -> None:
        if self.writer is not None and len(batch):
            try:
                self.writer.append(batch.t, batch.accel, batch.gyro, batch.temp)
            except OSError as exc:  # a full or read-only data folder: say so, keep what is on disk
                raise Failure(
                    "recording_failed",
                    f"cannot write the session recording {self.recording_path}: {exc.strerror or exc}",
                    "free space in the data folder or fix its permissions, then start a new "
                    f"session; the {self.recorded} samples written so far are kept",
                ) from None
            self.recorded += len(batch)

    def finish_recording(self, delete: bool = False) -> None:
        writer, self.writer = self.writer, None
        if writer is not None:
            try:
                writer.flush()
                writer.close()
            except Exception as exc:  # the samples already handed to the OS stay on disk
                log.warning("closing the recording %s failed: %s", self.recording_path, exc)
        if delete and self.recording_path is not None:
            self.recording_path.unlink(missing_ok=True)

    # ------------------------------------------------------------ results
    def result_summary(self) -> dict[str, Any]:
        """One line of the session's per-IMU table (snapshot ``imus``)."""
        rec = self.record or {}
        acc, gyr = rec.get("accelerometer") or {}, rec.get("gyroscope") or {}
        return {
            "instance": self.instance,
            "label": self.label,
            "sensor": self.sensor(),
            "poses": len(self.poses),
            "recording": None if self.recording_path is None else str(self.recording_path),
            "samples": self.recorded,
            "still": self.still,
            "calibration_id": self.calibration_id,
            "accelerometer": {k: acc.get(k) for k in ("scale", "bias", "misalignment")}
            if acc
            else None,
            "gyroscope": {k: gyr.get(k) for k in ("scale", "bias", "misalignment")}
            if gyr
            else None,
            "review": self.review,
            "verify": self.verify,
        }
