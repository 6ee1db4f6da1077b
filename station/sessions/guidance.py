"""What to prompt next: plain-language text, the target gravity direction, the tiles.

Guided plans ask :func:`station.calibration.coverage.choose_next` (over the
sphere, or among the plan's named candidate poses, weighing the information a
pose adds against the turn it costs); fixed-target plans prompt their targets
in order (or the nearest open one), skipping those an accepted pose already
covers. With a plan ``target_std`` the guide predicts the 1σ per parameter
group and says when the calibration is good enough (adaptive stop), and how
long holds and the warm-up must be for the measured noise.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from station.calibration.coverage import (
    DEFAULT_PRIOR_STD,
    angle_deg,
    choose_next,
    coverage,
    fibonacci_sphere,
    group_std,
    hold_time_needed,
    pick_deterministic,
    predicted_std,
    target_ratio,
    target_vector,
    warmup_time_needed,
)
from station.sessions.plans import Plan, Target

_AXES = ("X", "Y", "Z")
#: the offline detector's default minimum of static intervals (warm-up included):
#: station.calibration.static_detection.DetectorConfig.min_intervals
DETECTOR_MIN_INTERVALS = 12
#: the first poses of a guided plan over named candidates are planned as one set of
#: this many (coverage.plan_design), then one at a time: 14 reaches the reference of
#: bench_guidance.py in the fewest poses while beating every fixed design at each count
PLAN_HORIZON = 14
#: seconds a pose costs besides the turn for a person: ~1 s to react, ~0.8 s until
#: stillness is seen, the hold (measured with drivers.simulated.operator; bench_guidance.py)
POSE_OVERHEAD_S = 1.8
#: of that, still time the fit uses: a person reads the next prompt before turning
#: (drivers/simulated/operator.py HumanConfig.reaction_s); the adaptive stop counts it
#: once the pose's still run ends (PoseSequencer.pose_held), holds are sized with it
REACTION_STILL_S = 1.0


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


def pose_prompt(target: np.ndarray, index: int, needed: int, named: Target | None = None) -> str:
    """The prompt for pose ``index`` (0-based) of ``needed``; a named target by its name."""
    if named is not None:
        return (
            f"Pose {index + 1} of {needed}: {named.name} (within {named.tolerance_deg:g}°), "
            "then hold it still"
        )
    return (
        f"Pose {index + 1} of {needed}: turn the device so that {describe_direction(target)}, "
        "then hold it still"
    )


class Guide:
    """Chooses prompts for one session. ``poses``: accepted gravity directions (m, 3).

    ``noise_std`` (m/s², per sample) and ``samples_per_pose`` are replaced by the
    session from the warm-up's measurement.
    """

    def __init__(self, plan: Plan, gravity: float = 9.80665) -> None:
        self.plan = plan
        self.gravity = gravity
        self.noise_std = 0.01  # m/s², replaced by the warmup's measurement
        self.samples_per_pose = 300.0
        self.prior_std = DEFAULT_PRIOR_STD
        self._tiles: tuple[Target, ...] = plan.target_info or plan.candidates
        self._tile_dirs = (
            np.array([t.gravity for t in self._tiles]) if self._tiles else np.zeros((0, 3))
        )
        self._tile_tol = np.array([t.tolerance_deg for t in self._tiles])

    # ------------------------------------------------------------------ targets
    def covered_targets(self, poses: np.ndarray) -> np.ndarray:
        """Boolean (k,) per fixed target: an accepted pose lies within its tolerance."""
        if self.plan.targets is None:
            return np.zeros(0, bool)
        return self._covered(self.plan.targets, self._target_tolerances(), poses)

    def _target_tolerances(self) -> np.ndarray:
        n = len(self.plan.targets)  # type: ignore[arg-type]
        if len(self.plan.target_info) == n:
            return np.array([t.tolerance_deg for t in self.plan.target_info])
        return np.full(n, self.plan.target_tolerance_deg)

    @staticmethod
    def _covered(dirs: np.ndarray, tol: np.ndarray, poses: np.ndarray) -> np.ndarray:
        poses = np.asarray(poses, float).reshape(-1, 3)
        if len(poses) == 0 or len(dirs) == 0:
            return np.zeros(len(dirs), bool)
        return angle_deg(dirs, poses).min(axis=1) <= tol

    def on_open_target(self, poses: np.ndarray, gravity_dir: np.ndarray) -> bool:
        """A fixed plan: ``gravity_dir`` (3,) lies within the tolerance of a target no
        accepted pose covers yet (it then counts however near an earlier pose it is)."""
        if self.plan.targets is None:
            return False
        open_ = ~self.covered_targets(poses)
        if not open_.any():
            return False
        ang = angle_deg(self.plan.targets[open_], np.asarray(gravity_dir, float))[:, 0]
        return bool(np.any(ang <= self._target_tolerances()[open_]))

    def poses_done(self, poses: np.ndarray) -> int:
        if self.plan.guided:
            return len(poses)
        return int(self.covered_targets(poses).sum())

    @property
    def poses_needed(self) -> int:
        return self.plan.poses if self.plan.guided else len(self.plan.targets)  # type: ignore[arg-type]

    @property
    def min_poses(self) -> int:
        """Fewest poses (warm-up included) an adaptive stop fits with."""
        floor = self.plan.min_intervals or DETECTOR_MIN_INTERVALS
        return max(9, floor, self.plan.min_poses or 0)

    def next_target(self, poses: np.ndarray, current: np.ndarray | None) -> np.ndarray | None:
        """The next gravity direction (3,) to ask for (None: a fixed plan is complete)."""
        poses = np.asarray(poses, float).reshape(-1, 3)
        if not self.plan.guided:
            left = np.flatnonzero(~self.covered_targets(poses))
            if left.size == 0:
                return None
            if self.plan.order == "nearest" and current is not None:
                ang = angle_deg(self.plan.targets[left], np.asarray(current, float))[:, 0]  # type: ignore[index]
                return self.plan.targets[left[pick_deterministic(ang)]].copy()  # type: ignore[index]
            return self.plan.targets[left[0]].copy()  # type: ignore[index]
        kwargs: dict[str, Any] = dict(
            current=current,
            samples_per_pose=self.samples_per_pose,
            noise_std=self.noise_std,
            prior_std=self.prior_std,
            gravity=self.gravity,
            target_std=self._target_vec(),
            turn_rate_deg_s=self.plan.turn_rate_deg_s,
            pose_overhead_s=self._pose_overhead_s(),
            horizon=max(self.min_poses, PLAN_HORIZON) if self.plan.candidates else None,
        )
        sep = self.plan.min_separation_deg
        if self.plan.candidates:
            # named poses not too near a pose so far (the whole list every time: the
            # plan of the first poses is made over it and must not change with what is left)
            i = choose_next(
                poses, self._tile_dirs, min_separation_deg=max(sep, self._tile_tol.max()), **kwargs
            )
            if i is not None:
                return self._tile_dirs[i].copy()
        grid = fibonacci_sphere(1000)
        for s in (sep + 5.0, sep, 0.0):  # every named pose used: anywhere on the sphere
            i = choose_next(poses, grid, min_separation_deg=s, **kwargs)
            if i is not None:
                return grid[i].copy()
        return None  # pragma: no cover - separation 0 allows every candidate

    def _target_vec(self) -> np.ndarray | None:
        """(9,) target 1σ for the criterion (groups without a target: inf, ignored)."""
        accel = {k: v for k, v in (self.plan.target_std or {}).items() if k != "gyro_bias"}
        return target_vector(accel) if accel else None

    def _pose_overhead_s(self) -> float:
        return POSE_OVERHEAD_S + self.plan.hold_s

    def named_target(self, target: np.ndarray | None) -> Target | None:
        """The plan's named pose at ``target`` (3,), if it is one (within 0.01°)."""
        if target is None or not self._tiles:
            return None
        ang = angle_deg(self._tile_dirs, np.asarray(target, float))[:, 0]
        i = int(np.argmin(ang))
        return self._tiles[i] if ang[i] < 0.01 else None

    def prompt(self, target: np.ndarray, poses_done: int) -> str:
        """Prompt text for ``target`` with the count of poses done so far."""
        return pose_prompt(target, poses_done, self.poses_needed, self.named_target(target))

    # -------------------------------------------------------------------- tiles
    def tiles(self, poses: np.ndarray, current_target: np.ndarray | None) -> list[dict[str, Any]]:
        """One dict per named pose of the plan, for the page's tiles:
        ``{"id", "name", "gravity", "tolerance_deg", "kind", "state"}`` with state
        ``done`` (an accepted pose lies within the tolerance), ``current`` (being
        prompted) or ``todo``. Guided plans over the sphere have no tiles ([])."""
        if not self._tiles:
            return []
        done = self._covered(self._tile_dirs, self._tile_tol, poses)
        cur = self.named_target(current_target)
        out = []
        for k, t in enumerate(self._tiles):
            state = (
                "done" if done[k] else ("current" if cur is not None and cur.id == t.id else "todo")
            )
            out.append({**t.as_dict(), "state": state})
        return out

    def orientation_hint(
        self, gravity_dir: np.ndarray, current_target: np.ndarray | None
    ) -> dict[str, Any]:
        """For a still device: is it where it is asked to be, and if not, how far off.

        Returns ``{"on_target": bool, "angle_off_deg": float | None (to the
        prompted target), "tolerance_deg", "nearest": {"id", "name",
        "angle_deg"} | None (the nearest tile), "text"}``; the text says
        "Wrong orientation: … turn until the tile lights" when off target.
        """
        g = np.asarray(gravity_dir, float)
        named = self.named_target(current_target)
        tol = named.tolerance_deg if named is not None else self.plan.target_tolerance_deg
        off = None
        if current_target is not None:
            off = float(angle_deg(np.asarray(current_target, float), g)[0, 0])
        nearest = None
        if self._tiles:
            ang = angle_deg(self._tile_dirs, g)[:, 0]
            k = pick_deterministic(ang, rtol=1e-9)
            nearest = {"id": self._tiles[k].id, "name": self._tiles[k].name,
                       "angle_deg": round(float(ang[k]), 1)}  # fmt: skip
        on_target = off is not None and off <= tol
        if current_target is None:
            text = ""
        elif on_target:
            text = f"On target ({off:.0f}° off, within {tol:g}°): hold still"
        else:
            want = named.name if named is not None else describe_direction(current_target)
            where = ""
            if nearest is not None and nearest["angle_deg"] <= 20.0:
                where = f" (now near '{nearest['name']}')"
            text = (
                f"Wrong orientation: {off:.0f}° from '{want}'{where}; "
                f"turn until the tile lights (within {tol:g}°)"
            )
        return {
            "on_target": bool(on_target),
            "angle_off_deg": None if off is None else round(off, 1),
            "tolerance_deg": tol,
            "nearest": nearest,
            "text": text,
        }

    # ----------------------------------------------------------- good enough?
    def coverage(self, poses: np.ndarray) -> dict[str, object]:
        cov = coverage(poses, self.samples_per_pose, self.noise_std, gravity=self.gravity)
        return cov.as_dict()

    def _samples(self, poses: np.ndarray, samples: np.ndarray | None) -> np.ndarray | float:
        if samples is None:
            return self.samples_per_pose
        arr = np.asarray(samples, float).reshape(-1)
        if arr.shape[0] != len(poses):
            raise ValueError(f"samples has {arr.shape[0]} entries for {len(poses)} poses")
        return arr

    def predicted_std(
        self, poses: np.ndarray, samples: np.ndarray | None = None
    ) -> dict[str, float]:
        """Predicted worst 1σ per accelerometer group (misalignment rad, scale
        relative, bias m/s²) from the poses so far, the measured noise and the
        samples per pose (``samples``: (m,) per pose, e.g. each still interval's
        length × rate, the warm-up's included; default :attr:`samples_per_pose`)."""
        poses = np.asarray(poses, float).reshape(-1, 3)
        n = self._samples(poses, samples)
        return group_std(predicted_std(poses, n, self.noise_std, self.prior_std, self.gravity))

    def uncertainty(self, poses: np.ndarray, samples: np.ndarray | None = None) -> dict[str, Any]:
        """``{"std": {group: 1σ}, "target": {group: 1σ} | None, "ratio": worst
        1σ / target (None without a target), "reached": bool}``; ``samples`` as
        for :meth:`predicted_std`."""
        poses = np.asarray(poses, float).reshape(-1, 3)
        n = self._samples(poses, samples)
        std9 = predicted_std(poses, n, self.noise_std, self.prior_std, self.gravity)
        target = self.plan.target_std
        accel_target = {k: v for k, v in (target or {}).items() if k != "gyro_bias"}
        ratio = target_ratio(std9, accel_target) if accel_target else None
        return {
            "std": group_std(std9),
            "target": target,
            "ratio": ratio,
            "reached": bool(ratio is not None and ratio <= 1.0 and len(poses) >= self.min_poses),
        }

    def target_reached(self, poses: np.ndarray, samples: np.ndarray | None = None) -> bool:
        """The plan's target 1σ is reached (and there are enough poses to fit)."""
        return bool(self.uncertainty(poses, samples)["reached"])

    def complete(self, poses: np.ndarray, samples: np.ndarray | None = None) -> bool:
        """Enough poses (and coverage, or the target uncertainty) to fit by itself;
        ``samples`` (m,) per pose for the adaptive stop (see :meth:`predicted_std`)."""
        if not self.plan.guided:
            return bool(self.covered_targets(poses).all())
        if len(poses) >= self.plan.pose_limit:
            return True
        if self.plan.adaptive:
            return self.target_reached(poses, samples)
        if len(poses) < self.plan.poses:
            return False
        score = coverage(poses, self.samples_per_pose, self.noise_std, gravity=self.gravity).score
        return score >= self.plan.min_coverage

    def poses_to_go(
        self,
        poses: np.ndarray,
        current: np.ndarray | None = None,
        samples: np.ndarray | None = None,
    ) -> int:
        """Predicted poses still to take before :meth:`complete` (the guide's own
        choices played ahead, each with :attr:`samples_per_pose`; for the time
        remaining: this × the pace so far)."""
        sim = np.asarray(poses, float).reshape(-1, 3).copy()
        n = np.broadcast_to(np.asarray(self._samples(sim, samples), float), (len(sim),)).copy()
        cur = current
        for k in range(self.plan.pose_limit + 1):
            if self.complete(sim, n):
                return k
            nxt = self.next_target(sim, cur)
            if nxt is None:
                return k
            sim = np.vstack([sim, nxt])
            n = np.append(n, self.samples_per_pose)
            cur = nxt
        return self.plan.pose_limit

    def hold_needed(self, rate_hz: float, extra_still_s: float = 0.0) -> float:
        """Seconds to hold each pose (adaptive plans: what the measured noise needs
        for the target with :attr:`min_poses` poses; otherwise the plan's hold).
        ``extra_still_s``: still time per pose besides the hold (see
        :func:`~station.calibration.coverage.hold_time_needed`)."""
        target = {k: v for k, v in (self.plan.target_std or {}).items() if k != "gyro_bias"}
        if not target:
            return self.plan.hold_s
        return hold_time_needed(
            self.min_poses, self.noise_std, rate_hz, target,
            hold_min_s=self.plan.hold_min_s, hold_max_s=max(self.plan.hold_s, self.plan.hold_min_s) * 3,
            extra_still_s=extra_still_s, prior_std=self.prior_std, gravity=self.gravity,
        )  # fmt: skip

    def warmup_needed(self, rate_hz: float, gyro_noise_std: np.ndarray | float | None) -> float:
        """Seconds of still warm-up the noise measured so far needs (adaptive plans;
        otherwise the plan's fixed ``warmup_s``)."""
        if not self.plan.adaptive:
            return self.plan.warmup_s
        return warmup_time_needed(
            rate_hz,
            gyro_noise_std=gyro_noise_std,
            target_gyro_bias_std=(self.plan.target_std or {}).get("gyro_bias"),
            warmup_min_s=self.plan.warmup_min_s,
            warmup_max_s=max(self.plan.warmup_s, self.plan.warmup_min_s),
        )
