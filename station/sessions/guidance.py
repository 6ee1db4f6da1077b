"""What to prompt next: plain-language text and the target gravity direction.

Guided plans ask :func:`station.calibration.coverage.next_best_direction`;
fixed-target plans (a cube fixture) prompt their targets in order, skipping
those an accepted pose already covers.
"""

from __future__ import annotations

import math

import numpy as np

from station.calibration.coverage import angle_deg, coverage, next_best_direction
from station.sessions.plans import Plan

_AXES = ("X", "Y", "Z")


def describe_direction(target: np.ndarray) -> str:
    """Words for "gravity along ``target``" (body frame; the accelerometer reads +g
    along it at rest, i.e. that body direction points *up*)."""
    u = np.asarray(target, float)
    u = u / np.linalg.norm(u)
    main = int(np.argmax(np.abs(u)))
    sign = "+" if u[main] >= 0 else "-"
    tilt = math.degrees(math.acos(min(1.0, abs(u[main]))))
    text = f"its {sign}{_AXES[main]} axis points up"
    if tilt >= 5.0:
        rest = u.copy()
        rest[main] = 0.0
        parts = [
            f"{'+' if rest[i] >= 0 else '-'}{_AXES[i]}"
            for i in np.argsort(-np.abs(rest))
            if i != main and abs(rest[i]) >= 0.25 * np.linalg.norm(rest)
        ]
        text += f", tilted {tilt:.0f}° toward {' and '.join(parts)}"
    return text


def pose_prompt(target: np.ndarray, index: int, needed: int) -> str:
    return (
        f"Pose {index + 1} of {needed}: turn the device so that {describe_direction(target)}, "
        "then hold it still"
    )


class Guide:
    """Chooses prompts for one session. ``poses``: accepted gravity directions (m, 3)."""

    def __init__(self, plan: Plan, gravity: float = 9.80665) -> None:
        self.plan = plan
        self.gravity = gravity
        self.noise_std = 0.01  # m/s², replaced by the warmup's measurement
        self.samples_per_pose = 300.0

    def covered_targets(self, poses: np.ndarray) -> np.ndarray:
        """Boolean (k,) per fixed target: an accepted pose lies within the plan's tolerance."""
        targets = self.plan.targets
        if targets is None:
            return np.zeros(0, bool)
        if len(poses) == 0:
            return np.zeros(len(targets), bool)
        return angle_deg(targets, poses).min(axis=1) <= self.plan.target_tolerance_deg

    def poses_done(self, poses: np.ndarray) -> int:
        if self.plan.guided:
            return len(poses)
        return int(self.covered_targets(poses).sum())

    @property
    def poses_needed(self) -> int:
        return self.plan.poses if self.plan.guided else len(self.plan.targets)  # type: ignore[arg-type]

    def next_target(self, poses: np.ndarray, current: np.ndarray | None) -> np.ndarray | None:
        """The next gravity direction to ask for (None: a fixed plan is complete)."""
        if not self.plan.guided:
            left = np.flatnonzero(~self.covered_targets(poses))
            return None if left.size == 0 else self.plan.targets[left[0]].copy()  # type: ignore[index]
        return next_best_direction(
            poses,
            current=current,
            min_separation_deg=self.plan.min_separation_deg,
            samples_per_pose=self.samples_per_pose,
            noise_std=self.noise_std,
            gravity=self.gravity,
        )

    def coverage(self, poses: np.ndarray) -> dict[str, object]:
        cov = coverage(poses, self.samples_per_pose, self.noise_std, gravity=self.gravity)
        return cov.as_dict()

    def complete(self, poses: np.ndarray) -> bool:
        """Enough poses (and coverage) to fit by itself."""
        if not self.plan.guided:
            return bool(self.covered_targets(poses).all())
        if len(poses) >= self.plan.pose_limit:
            return True
        if len(poses) < self.plan.poses:
            return False
        score = coverage(poses, self.samples_per_pose, self.noise_std, gravity=self.gravity).score
        return score >= self.plan.min_coverage
