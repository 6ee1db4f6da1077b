"""Simulated sessions with chosen pose directions (the observability tests).

A module of its own (not conftest.py) so that tests can import it by a unique name.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from drivers.simulated.physics import ImuIntrinsics, MotionSchedule, NoiseModel, SimulatedImu

FACES = np.array([[0, 0, 1], [0, 0, -1], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]], dtype=float)


def session(
    dirs: np.ndarray,
    seed: int = 0,
    tilt_deg: float = 0.0,
    units: str = "si",
    hold_s: tuple[float, float] = (3.0, 5.0),
    init_s: float = 30.0,
    rate: float = 100.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, ImuIntrinsics]:
    """t (n,) s, accel, gyro (n, 3) raw and the truth of a session that holds the
    body-frame gravity directions ``dirs`` (K, 3) in order (the first is the initial
    still period), each tilted by a random N(0, tilt_deg) angle (a hand's error)."""
    rng = np.random.default_rng(seed)
    intr = ImuIntrinsics.random(rng, units)
    dirs = np.asarray(dirs, float)

    def tilt(d: np.ndarray) -> np.ndarray:
        d = d / np.linalg.norm(d)
        if tilt_deg <= 0:
            return d
        ax = np.cross(d, rng.normal(size=3))
        ax /= np.linalg.norm(ax)
        return Rotation.from_rotvec(ax * math.radians(rng.normal(0, tilt_deg))).apply(d)

    first = MotionSchedule(Rotation.identity())
    first.move_to(tilt(dirs[0]), 1.0)
    sched = MotionSchedule(first.final)
    sched.hold(init_s)
    for d in dirs[1:]:
        sched.move_to(tilt(d), float(rng.uniform(1.5, 3.0)), rng)
        sched.hold(float(rng.uniform(*hold_s)))
    n = math.ceil(sched.t_end * rate) + 1
    imu = SimulatedImu(intr, sched, rate, NoiseModel(), seed=int(rng.integers(2**31)))
    s = imu.sample(n)
    return s["t"], s["accel"], s["gyro"], intr


def planar(n: int = 14) -> np.ndarray:
    """n gravity directions in the body y–z plane: the x axis stays horizontal."""
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    return np.column_stack([np.zeros(n), np.cos(a), np.sin(a)])


def xy_turns_session(
    seed: int = 0, poses: int = 16, units: str = "counts", rate: float = 100.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, ImuIntrinsics]:
    """A session whose motions turn the device about its x and y axes only (never
    about z): the poses still cover the sphere, the gyro z scale is never excited."""
    rng = np.random.default_rng(seed)
    intr = ImuIntrinsics.random(rng, units)
    sched = MotionSchedule(Rotation.random(random_state=rng))
    sched.hold(30.0)
    for k in range(poses):
        axis = np.array([1.0, 0, 0]) if k % 2 == 0 else np.array([0, 1.0, 0])
        angle = math.radians(rng.uniform(60, 150)) * rng.choice([-1, 1])
        sched.rotate(axis, angle, float(rng.uniform(1.5, 3.0)))
        sched.hold(float(rng.uniform(3.0, 5.0)))
    n = math.ceil(sched.t_end * rate) + 1
    imu = SimulatedImu(intr, sched, rate, NoiseModel(), seed=int(rng.integers(2**31)))
    s = imu.sample(n)
    return s["t"], s["accel"], s["gyro"], intr
