"""A simulated IMU device: the physics core on a paced device clock with an operator.

Every simulated peer (``sim:`` in-process, the MAVLink vehicle, the DroneCAN
node, the serial device) wraps one :class:`SimulatedDevice` and adds its own
protocol, parameter semantics and corrected output on top.

The device clock runs ``speed`` times faster than the wall clock. The operator
is either *scripted* (an initial still period, then poses spread over the
sphere, each held long enough, forever) or follows prompts given with
:meth:`SimulatedDevice.request_pose` (a bench operator doing what the station
asks). Both may be used at once: a prompt replaces the scripted next pose.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from drivers.simulated.physics import (
    GRAVITY,
    ImuIntrinsics,
    MotionSchedule,
    NoiseModel,
    SimulatedImu,
    sphere_directions,
)


@dataclass
class OperatorConfig:
    """How the simulated operator moves the device."""

    warmup_s: float = 35.0  # initial still period (device clock)
    hold_s: tuple[float, float] = (5.0, 6.0)
    move_s: tuple[float, float] = (1.5, 2.5)
    scripted: bool = True  # pose by itself when no prompt arrives
    poses: int = 30  # scripted poses per sphere sweep (repeats with a new rotation)
    #: times the operator, after holding a new pose, goes back to the new pose before
    #: it (the still start at first) and holds that again: a pose the station refuses
    repeat: int = 0


class SimulatedDevice:
    """Thread-safe: a protocol peer's streaming thread calls :meth:`due_samples`
    while another thread may call :meth:`request_pose` or :meth:`hold_still`."""

    def __init__(
        self,
        intrinsics: ImuIntrinsics | None = None,
        *,
        seed: int = 0,
        rate_hz: float = 100.0,
        speed: float = 1.0,
        noise: NoiseModel | None = None,
        operator: OperatorConfig | None = None,
        gravity: float = GRAVITY,
        units: str = "si",
    ) -> None:
        self.rng = np.random.default_rng(seed)
        self.intrinsics = (
            intrinsics if intrinsics is not None else ImuIntrinsics.random(self.rng, units)
        )
        self.operator = operator or OperatorConfig()
        self.speed = float(speed)
        self.rate_hz = float(rate_hz)
        self.gravity = float(gravity)
        self.schedule = MotionSchedule(Rotation.random(random_state=self.rng))
        self.schedule.hold(self.operator.warmup_s)
        self.imu = SimulatedImu(
            self.intrinsics,
            self.schedule,
            rate_hz,
            noise,
            gravity,
            seed=int(self.rng.integers(2**31)),
        )
        self._lock = threading.Lock()
        self._pending_prompt: np.ndarray | None = None
        self._script: list[np.ndarray] = []
        self._repeats_left = int(self.operator.repeat)
        self._return_to: np.ndarray | None = None  # the pose to go back to next
        self._last_pose: np.ndarray | None = None  # the last new pose (not a return)
        self._wall0 = time.monotonic()

    # -------------------------------------------------------------------- clock
    def device_time(self) -> float:
        """Device clock now (s); 0 at construction or at the last :meth:`reset_clock`."""
        return (time.monotonic() - self._wall0) * self.speed

    def reset_clock(self) -> None:
        """Restart pacing from now (a peer calls it when its stream starts)."""
        with self._lock:
            self._wall0 = time.monotonic() - self.imu.index / self.rate_hz / self.speed

    def due_samples(self, max_samples: int | None = None) -> dict[str, np.ndarray]:
        """All samples whose device time has come since the last call
        (keys as :meth:`SimulatedImu.sample`)."""
        with self._lock:
            due = int(self.device_time() * self.rate_hz) + 1 - self.imu.index
            if max_samples is not None:
                due = min(due, max_samples)
            due = max(due, 0)
            self._extend_schedule(self.imu.index + due)
            return self.imu.sample(due)

    def samples(self, n: int) -> dict[str, np.ndarray]:
        """The next ``n`` samples regardless of the wall clock (for unpaced use)."""
        with self._lock:
            self._extend_schedule(self.imu.index + n)
            return self.imu.sample(n)

    # ----------------------------------------------------------------- operator
    def request_pose(self, gravity_dir: np.ndarray | None) -> None:
        """The station prompts: put gravity along ``gravity_dir`` (body frame).
        Takes effect after the current hold; None clears the prompt."""
        with self._lock:
            self._pending_prompt = None if gravity_dir is None else np.asarray(gravity_dir, float)

    def hold_still(self, duration_s: float) -> None:
        """Stay in the current pose for ``duration_s`` more device seconds from now."""
        with self._lock:
            now = self.imu.index / self.rate_hz
            if self.schedule.t_end < now + duration_s:
                self.schedule.hold(now + duration_s - max(self.schedule.t_end, now) + 1e-9)

    def gravity_dir(self) -> np.ndarray:
        """True gravity direction in the body frame at the current device time."""
        rot, _ = self.schedule.evaluate(np.array([self.imu.index / self.rate_hz]))
        return rot.inv().apply([0.0, 0.0, 1.0])[0]

    def _next_scripted(self) -> np.ndarray:
        if not self._script:
            self._script = list(sphere_directions(self.operator.poses, self.rng))
        return self._script.pop()

    def _extend_schedule(self, until_index: int) -> None:
        """Append motions so the schedule covers sample ``until_index`` (lock held)."""
        t_needed = until_index / self.rate_hz
        while self.schedule.t_end <= t_needed:
            if self._return_to is not None:
                # going back: a prompt that came meanwhile waits for the next pose
                target, self._return_to = self._return_to, None
                self._repeats_left -= 1
            else:
                target = self._pending_prompt
                self._pending_prompt = None
                if target is None:
                    if not self.operator.scripted:
                        self.schedule.hold(1.0)
                        continue
                    target = self._next_scripted()
                if self._last_pose is None:
                    self._last_pose = self.schedule.gravity_dir_at_end()  # the still start
                if self._repeats_left > 0:
                    self._return_to = self._last_pose
                self._last_pose = np.asarray(target, float)
            self.schedule.move_to(target, float(self.rng.uniform(*self.operator.move_s)), self.rng)
            self.schedule.hold(float(self.rng.uniform(*self.operator.hold_s)))
