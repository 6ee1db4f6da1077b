"""A simulated fixture: one motion shared by several simulated devices mounted in slots.

A fixture (a robot's tool plate, a turntable, a jig turned by hand) has one
orientation over time, world-from-fixture ``R_wf(t)``; a device mounted in a
slot with rotation ``M`` (body → fixture: ``v_fixture = M @ v_body``) has
world-from-body ``R_wf(t) @ M`` and body rate ``M.T @ w_fixture``. Devices
naming the same fixture (``sim:?fixture=NAME&mount=w,x,y,z``) share one
:class:`SimulatedFixture` from a process-wide registry.

Time: the fixture's clock is the wall clock times ``speed`` from its creation;
each device maps its own device clock onto it with an offset taken when its
stream starts (devices start at different wall times, as real ones do).

Motion: the fixture holds still until told to move, either by a prompt
(``follow=prompt``: the station's gravity target, which every mounted device
passes on; the first one counts, repeats are ignored) or by a command
(``follow=command``: :meth:`SimulatedFixture.rotate_by` with a quaternion in
the fixture frame, as a robot controller does). ``pace=robot`` moves along the
shortest rotation in exactly ``move`` device s; ``pace=human`` takes 0.8..1.2
``move`` with a random twist about the gravity direction (all gyro axes move).

Quaternions are scalar-first Hamilton ``[w, x, y, z]``.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from drivers.simulated.physics import (
    GRAVITY,
    UP,
    ImuIntrinsics,
    MotionSchedule,
    NoiseModel,
    SimulatedImu,
)

#: device s of still the fixture appends at a time while it waits (its reaction lag)
WAIT_CHUNK_S = 0.1
#: a prompt within this angle of the pose it last went to is that pose again: the other
#: slots pass the same prompt on, and "keep still here" prompts (verify) give the pose as
#: each device's uncalibrated sensor sees it, a few degrees off (pose prompts are ≥ 20° apart)
SAME_PROMPT_DEG = 6.0

_registry: dict[str, SimulatedFixture] = {}
_registry_lock = threading.Lock()


def quat_to_rotation(q: Any) -> Rotation:
    """scipy Rotation of a scalar-first ``[w, x, y, z]`` (normalised; not all zero)."""
    arr = np.asarray(q, float).reshape(4)
    n = float(np.linalg.norm(arr))
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError(f"quaternion {list(arr)} has no length")
    return Rotation.from_quat(arr[[1, 2, 3, 0]] / n)


class SimulatedFixture:
    """Thread-safe: the streaming threads of the mounted devices sample it while
    session threads pass prompts and a test (the robot controller) commands it."""

    def __init__(
        self,
        name: str,
        *,
        speed: float = 1.0,
        pace: str = "robot",
        follow: str = "prompt",
        move_s: float = 2.0,
        seed: int = 0,
    ) -> None:
        if pace not in ("robot", "human"):
            raise ValueError(f"pace must be robot or human, not {pace!r}")
        if follow not in ("prompt", "command"):
            raise ValueError(f"follow must be prompt or command, not {follow!r}")
        self.name = name
        self.speed = float(speed)
        self.pace = pace
        self.follow = follow
        self.move_s = float(move_s)
        self.rng = np.random.default_rng([seed, 7])
        self.schedule = MotionSchedule(Rotation.random(random_state=self.rng))
        self.schedule.hold(WAIT_CHUNK_S)
        self._lock = threading.Lock()
        self._wall0 = time.monotonic()
        self._pending: np.ndarray | None = None  # gravity target, fixture frame
        self._pending_rot: Rotation | None = None  # a commanded rotation, fixture frame
        self._followed: np.ndarray | None = None
        self.moves = 0  # motions started (tests: one per prompt, not one per slot)

    # ----------------------------------------------------------------- clock
    def time(self) -> float:
        """The fixture clock now (device s: wall s × speed since creation)."""
        return (time.monotonic() - self._wall0) * self.speed

    def extend(self, t: float) -> None:
        """Append motions so the schedule covers fixture time ``t`` (s)."""
        with self._lock:
            while self.schedule.t_end <= t:
                if self._pending_rot is not None:
                    rot, self._pending_rot = self._pending_rot, None
                    rotvec = rot.as_rotvec()
                    angle = float(np.linalg.norm(rotvec))
                    if angle > 1e-9:
                        self.schedule.rotate(rotvec / angle, angle, self._move_duration())
                        self.moves += 1
                    self._hold_more()
                elif self._pending is not None:
                    target, self._pending = self._pending, None
                    twist = 0.6 if self.pace == "human" else 0.0
                    rng = self.rng if self.pace == "human" else None
                    self.schedule.move_to(target, self._move_duration(), rng, twist)
                    self.moves += 1
                    self._hold_more()
                else:
                    self._hold_more()

    def _hold_more(self) -> None:
        """Still for WAIT_CHUNK_S more (lock held): the last hold grows, so waiting adds no
        segments (evaluating the schedule costs time per segment)."""
        segs = self.schedule.segments
        if segs and segs[-1].angle == 0.0:
            segs[-1].duration += WAIT_CHUNK_S
            self.schedule._t_end = segs[-1].t1  # MotionSchedule keeps its end time apart
        else:
            self.schedule.hold(WAIT_CHUNK_S)

    def _move_duration(self) -> float:
        if self.pace == "human":
            return float(self.rng.uniform(0.8, 1.2) * self.move_s)
        return self.move_s

    # ----------------------------------------------------------------- orders
    def request_pose(self, gravity_fixture: np.ndarray | None) -> None:
        """A prompt passed on by a mounted device: gravity along this (fixture frame)."""
        if self.follow != "prompt" or gravity_fixture is None:
            return
        g = np.asarray(gravity_fixture, float)
        g = g / (np.linalg.norm(g) or 1.0)
        with self._lock:
            for seen in (self._followed, self._pending):
                if seen is not None and float(seen @ g) > math.cos(math.radians(SAME_PROMPT_DEG)):
                    return  # the same prompt from another slot
            self._pending = g
            self._followed = g

    def rotate_by(self, quat_fixture: Any) -> None:
        """A robot command: turn by ``quat_fixture`` ([w, x, y, z], fixture frame:
        ``R_wf_new = R_wf_now @ R(q)``) once the current motion is over."""
        rot = quat_to_rotation(quat_fixture)
        with self._lock:
            self._pending_rot = rot if self._pending_rot is None else self._pending_rot * rot

    # ------------------------------------------------------------------ truth
    def gravity_now(self) -> np.ndarray:
        """Unit specific-force direction in the fixture frame at the fixture clock now."""
        return self.gravity_at(self.time())

    def gravity_at(self, t: float) -> np.ndarray:
        with self._lock:
            rot, _ = self.schedule.evaluate(np.array([t]))
        return rot.inv().apply(UP)[0]

    def still_at(self, t: float) -> bool:
        """Whether no motion is under way or queued at fixture time ``t``."""
        with self._lock:
            pending = self._pending is not None or self._pending_rot is not None
            moving = any(s.angle != 0 and s.t1 > t for s in self.schedule.segments[-4:])
        return not pending and not moving


class MountedSchedule:
    """The fixture's schedule seen by one device: its clock offset and slot rotation."""

    def __init__(self, fixture: SimulatedFixture, mount: Rotation) -> None:
        self.fixture = fixture
        self.mount = mount
        self.offset = 0.0  # fixture time − device time

    def evaluate(self, t: np.ndarray) -> tuple[Rotation, np.ndarray]:
        """World-from-body (n,) and body rate (n, 3) rad/s at device times ``t`` (n,) s."""
        tf = np.asarray(t, float) + self.offset
        if not len(tf):
            with self.fixture._lock:
                return self.fixture.schedule.evaluate(tf)
        self.fixture.extend(float(tf.max()))
        with self.fixture._lock:
            rot_f, rate_f = self.fixture.schedule.evaluate(tf)
        return rot_f * self.mount, self.mount.inv().apply(rate_f)

    @property
    def t_end(self) -> float:
        return math.inf


class MountedDevice:
    """A :class:`~drivers.simulated.device.SimulatedDevice` look-alike whose motion is its
    fixture's: what :class:`drivers.sim.SimDriver` needs (``imu``, ``schedule``,
    ``gravity``, ``reset_clock``, ``due_samples``, ``request_pose``, ``hold_still``)."""

    def __init__(
        self,
        fixture: SimulatedFixture,
        mount: Rotation,
        *,
        seed: int = 0,
        rate_hz: float = 100.0,
        noise: NoiseModel | None = None,
        gravity: float = GRAVITY,
    ) -> None:
        self.fixture = fixture
        self.mount = mount
        self.rng = np.random.default_rng(seed)
        self.intrinsics = ImuIntrinsics.random(self.rng)
        self.rate_hz = float(rate_hz)
        self.speed = fixture.speed
        self.gravity = float(gravity)
        self.schedule = MountedSchedule(fixture, mount)
        self.imu = SimulatedImu(
            self.intrinsics,
            self.schedule,  # type: ignore[arg-type]  (evaluate() is all it uses)
            rate_hz,
            noise,
            gravity,
            seed=int(self.rng.integers(2**31)),
        )
        self._lock = threading.Lock()
        self._wall0 = time.monotonic()

    def device_time(self) -> float:
        return (time.monotonic() - self._wall0) * self.speed

    def reset_clock(self) -> None:
        """The stream (re)starts: pace from now and map the device clock onto the fixture's."""
        with self._lock:
            self._wall0 = time.monotonic() - self.imu.index / self.rate_hz / self.speed
            self.schedule.offset = self.fixture.time() - self.imu.index / self.rate_hz

    def due_samples(self, max_samples: int | None = None) -> dict[str, np.ndarray]:
        with self._lock:
            due = int(self.device_time() * self.rate_hz) + 1 - self.imu.index
            if max_samples is not None:
                due = min(due, max_samples)
            return self.imu.sample(max(due, 0))

    def samples(self, n: int) -> dict[str, np.ndarray]:
        with self._lock:
            return self.imu.sample(n)

    def request_pose(self, gravity_dir: np.ndarray | None) -> None:
        """A prompt in this device's body frame, passed to the fixture in its frame."""
        if gravity_dir is not None:
            self.fixture.request_pose(self.mount.apply(np.asarray(gravity_dir, float)))

    def hold_still(self, duration_s: float) -> None:
        """The fixture holds still unless told to move: nothing to do."""

    def gravity_dir(self) -> np.ndarray:
        """True gravity direction in the body frame now."""
        rot, _ = self.schedule.evaluate(np.array([self.imu.index / self.rate_hz]))
        return rot.inv().apply(UP)[0]


def get_fixture(name: str, **config: Any) -> SimulatedFixture:
    """The fixture ``name`` (created with ``config`` by the first device naming it).

    Raises ValueError when a later device asks for another speed (one motion
    cannot run at two paces)."""
    with _registry_lock:
        fixture = _registry.get(name)
        if fixture is None:
            fixture = _registry[name] = SimulatedFixture(name, **config)
        elif "speed" in config and not math.isclose(fixture.speed, float(config["speed"])):
            raise ValueError(
                f"fixture {name!r} runs at speed {fixture.speed:g}, not {config['speed']:g}"
            )
        return fixture


def find_fixture(name: str) -> SimulatedFixture | None:
    """The fixture ``name`` if a device has created it (tests, benchmarks)."""
    with _registry_lock:
        return _registry.get(name)


def release_fixture(name: str) -> None:
    """Forget the fixture ``name`` (its devices keep their reference)."""
    with _registry_lock:
        _registry.pop(name, None)
