"""A human-like operator following the station's prompts (benchmarks, tests, demos).

Used by ``sim:?operator=human`` (drivers/sim.py) at any speed: the model acts
on the device clock, so speed 1 and speed 50 give the same trajectory.

What a person does with a box in the hand when the page asks for a pose:

* reads the prompt and starts to turn after ``reaction_s`` (≈ 1 s, ± jitter);
* turns along the shortest rotation with a smooth (minimum-jerk) profile whose
  peak rate is at most ``max_rate_deg_s`` (90°/s): a turn of θ takes
  ``max(min_turn_s, 1.875 θ / rate)`` (1.875 = peak / mean rate of that profile);
* may miss the target by up to ``miss_deg`` (uniform, in a random direction);
* then holds until the next prompt (the station's "accepted"), with a small
  sway (``tremor_deg`` per half period; 0 for a box resting on a table).

:class:`HumanOperator` appends to the :class:`~drivers.simulated.device.SimulatedDevice`'s
motion schedule; it logs every prompt (device time, turn start/end, angle) in
:attr:`HumanOperator.log` for the time-per-pose figures (benchmarks/bench_guidance.py).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.spatial.transform import Rotation

if TYPE_CHECKING:
    from drivers.simulated.device import SimulatedDevice

#: peak / mean angular rate of the minimum-jerk profile s(τ) = 10τ³ − 15τ⁴ + 6τ⁵
MIN_JERK_PEAK = 1.875


@dataclass(frozen=True)
class HumanConfig:
    """How the simulated person moves (times in device seconds, angles in degrees)."""

    reaction_s: float = 1.0
    reaction_jitter_s: float = 0.2  # uniform ± around reaction_s
    max_rate_deg_s: float = 90.0
    min_turn_s: float = 0.5
    miss_deg: float = 0.0
    tremor_deg: float = 0.02
    tremor_period_s: float = 0.5
    #: start orientation: "level" (box flat, body z down) or "random"
    start: str = "level"

    def __post_init__(self) -> None:
        if (
            self.reaction_s < 0
            or self.reaction_jitter_s < 0
            or self.reaction_jitter_s > self.reaction_s
        ):
            raise ValueError("reaction_s >= reaction_jitter_s >= 0 is needed")
        if not (self.max_rate_deg_s > 0 and self.min_turn_s > 0 and self.tremor_period_s > 0):
            raise ValueError("max_rate_deg_s, min_turn_s and tremor_period_s must be > 0")
        if self.miss_deg < 0 or self.tremor_deg < 0:
            raise ValueError("miss_deg and tremor_deg must be >= 0")
        if self.start not in ("level", "random"):
            raise ValueError("start must be 'level' or 'random'")

    def turn_s(self, angle_deg: float) -> float:
        """Seconds for a turn of ``angle_deg`` at the peak-rate limit."""
        return max(self.min_turn_s, MIN_JERK_PEAK * abs(angle_deg) / self.max_rate_deg_s)

    def pose_s(self, angle_deg: float, hold_s: float, settle_s: float = 0.8) -> float:
        """Expected seconds from one prompt to the next: react, turn, the station seeing
        stillness (``settle_s``) and the hold it asks for."""
        return self.reaction_s + self.turn_s(angle_deg) + settle_s + hold_s


def _level() -> Rotation:
    # world-from-body with body z pointing down (x forward, y right, z down): the
    # accelerometer reads +g along body -z, i.e. gravity_dir = [0, 0, -1]
    return Rotation.from_euler("x", 180.0, degrees=True)


class HumanOperator:
    """Drives a :class:`SimulatedDevice` like a person following prompts.

    Call :meth:`attach` once before the first sample, :meth:`prompt` on every
    station prompt, :meth:`tick` before each read of due samples (keeps the
    sway just ahead of the device clock). Thread-safe with the device's lock.
    """

    def __init__(self, config: HumanConfig | None = None, seed: int = 0) -> None:
        self.config = config or HumanConfig()
        self.rng = np.random.default_rng(seed)
        self.log: list[dict[str, Any]] = []
        self._target: np.ndarray | None = None
        self._moving_until = 0.0
        self._lock = threading.Lock()

    def attach(self, device: SimulatedDevice) -> None:
        """Start the device's trajectory at the operator's start orientation, held."""
        with device._lock:
            if device.imu.index == 0 and self.config.start == "level":
                # the schedule object is shared with the IMU: restart it in place
                type(device.schedule).__init__(device.schedule, _level(), 0.0)

    def prompt(self, device: SimulatedDevice, target: np.ndarray | None) -> None:
        """The station asks for gravity along ``target`` (3,) (None: nothing to do)."""
        if target is None:
            return
        tgt = np.asarray(target, float)
        tgt = tgt / np.linalg.norm(tgt)
        with self._lock, device._lock:
            if self._target is not None and np.allclose(tgt, self._target, atol=1e-9):
                return  # the same prompt again: already there (or on the way)
            self._target = tgt
            sched = device.schedule
            now = max(device.imu.index / device.rate_hz, device.device_time())
            c = self.config
            react = c.reaction_s + float(self.rng.uniform(-1, 1)) * c.reaction_jitter_s
            start = max(now + react, sched.t_end)
            if start > sched.t_end:
                sched.hold(start - sched.t_end)
            aim = self._missed(tgt)
            current = sched.gravity_dir_at_end()
            angle = math.degrees(math.acos(float(np.clip(current @ aim, -1.0, 1.0))))
            duration = c.turn_s(angle)
            sched.move_to(aim, duration, None, twist=0.0)  # the shortest rotation
            self._moving_until = sched.t_end
            self.log.append(
                {
                    "t_prompt": round(now, 4),
                    "t_turn_start": round(start, 4),
                    "t_turn_end": round(sched.t_end, 4),
                    "turn_deg": round(angle, 2),
                    "miss_deg": round(math.degrees(math.acos(float(np.clip(aim @ tgt, -1, 1)))), 3),
                }
            )

    def _missed(self, tgt: np.ndarray) -> np.ndarray:
        if self.config.miss_deg <= 0:
            return tgt
        perp = np.cross(tgt, self.rng.normal(size=3))
        perp /= np.linalg.norm(perp)
        off = math.radians(float(self.rng.uniform(0.0, self.config.miss_deg)))
        return math.cos(off) * tgt + math.sin(off) * perp

    def tick(self, device: SimulatedDevice) -> None:
        """Append sway segments so the schedule covers the device clock plus one period."""
        c = self.config
        if c.tremor_deg <= 0:
            return  # resting on a table: the device holds by itself
        with device._lock:
            sched = device.schedule
            until = max(device.imu.index / device.rate_hz, device.device_time()) + c.tremor_period_s
            half = c.tremor_period_s / 2.0
            while sched.t_end < until:
                axis = self.rng.normal(size=3)
                axis /= np.linalg.norm(axis)
                amp = math.radians(c.tremor_deg) * float(self.rng.uniform(0.5, 1.0))
                sched.rotate(axis, amp, half)  # sway and back: no drift off the pose
                sched.rotate(axis, -amp, half)


def operator_from_options(options: dict[str, str], seed: int) -> HumanOperator | None:
    """``operator=human`` with optional ``react``, ``turn_rate``, ``miss``, ``tremor``,
    ``start`` (device-string options of ``sim:``); None without ``operator``.

    Raises ValueError with the option at fault for bad values.
    """
    kind = options.get("operator")
    if kind is None or kind == "scripted":
        return None
    if kind != "human":
        raise ValueError(f"operator must be 'human' or 'scripted', not {kind!r}")

    def num(key: str, default: float) -> float:
        try:
            return float(options.get(key, default))
        except ValueError:
            raise ValueError(f"{key} must be a number, not {options[key]!r}") from None

    react = num("react", 1.0)
    config = HumanConfig(
        reaction_s=react,
        reaction_jitter_s=min(0.2, react),
        max_rate_deg_s=num("turn_rate", 90.0),
        miss_deg=num("miss", 0.0),
        tremor_deg=num("tremor", 0.02),
        start=str(options.get("start", "level")),
    )
    return HumanOperator(config, seed)
