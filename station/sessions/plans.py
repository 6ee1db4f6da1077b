"""Pose plans as data (configs/plans/NAME.toml, schema in docs/contracts.md section 5).

A plan without ``targets`` is *guided*: the station picks each next pose
(station.calibration.coverage). A plan with ``targets`` (gravity directions,
body frame) prompts them in order, as a cube fixture's faces.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from station.sessions.errors import BadPlan, UnknownPlan

#: configs/plans of the source tree (used when the settings name no configs folder)
DEFAULT_PLANS_DIR = Path(__file__).resolve().parents[2] / "configs" / "plans"
_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


@dataclass(frozen=True)
class Plan:
    """Durations in device-clock seconds, angles in degrees."""

    name: str = "default"
    description: str = ""
    poses: int = 24
    hold_s: float = 3.0
    min_separation_deg: float = 20.0
    warmup_s: float = 30.0
    min_coverage: float = 0.5
    targets: np.ndarray | None = field(default=None, compare=False)  # (m, 3) unit vectors
    target_tolerance_deg: float = 30.0
    #: a guided plan fits anyway after this many poses even if coverage is short
    max_poses: int | None = None
    #: static intervals the offline detector needs (None: the engine's default)
    min_intervals: int | None = None
    #: the accelerometer model the plan's poses can determine ("full" or "scale_bias":
    #: face poses of a cube cannot see misalignment); the fit uses the smaller of this
    #: and what the device stores
    accel_model: str = "full"

    @property
    def guided(self) -> bool:
        return self.targets is None

    @property
    def pose_limit(self) -> int:
        return self.max_poses if self.max_poses is not None else 2 * self.poses

    def with_overrides(self, poses: int | None = None, warmup_s: float | None = None) -> Plan:
        """A copy with the session request's pose count / warmup."""
        changes: dict[str, Any] = {}
        if poses is not None:
            changes["poses"] = int(poses)
        if warmup_s is not None:
            changes["warmup_s"] = float(warmup_s)
        return replace(self, **changes) if changes else self

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "description": self.description,
            "poses": self.poses,
            "hold_s": self.hold_s,
            "min_separation_deg": self.min_separation_deg,
            "warmup_s": self.warmup_s,
            "min_coverage": self.min_coverage,
            "guided": self.guided,
            "targets": None if self.targets is None else self.targets.tolist(),
            "accel_model": self.accel_model,
        }


def _positive(
    data: dict[str, Any], key: str, default: float, path: Path, *, zero_ok: bool = False
) -> float:
    value = data.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise BadPlan(f"{path.name}: {key} must be a number, not {value!r}")
    if value < 0 or (value == 0 and not zero_ok):
        raise BadPlan(f"{path.name}: {key} must be {'>= 0' if zero_ok else '> 0'}, not {value}")
    return float(value)


def parse_plan(data: dict[str, Any], path: Path) -> Plan:
    """Validate one plan's TOML table; raises :class:`BadPlan` with the file name."""
    targets = data.get("targets")
    arr = None
    if targets is not None:
        try:
            arr = np.asarray(targets, dtype=float)
        except (TypeError, ValueError):
            raise BadPlan(f"{path.name}: targets must be a list of [x, y, z]") from None
        if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
            raise BadPlan(f"{path.name}: targets must be a non-empty list of [x, y, z]")
        norm = np.linalg.norm(arr, axis=1)
        if np.any(norm < 1e-9) or not np.all(np.isfinite(arr)):
            raise BadPlan(f"{path.name}: a target has zero length or is not finite")
        arr = arr / norm[:, None]
    poses = data.get("poses", len(arr) if arr is not None else 24)
    if isinstance(poses, bool) or not isinstance(poses, int) or poses < 1:
        raise BadPlan(f"{path.name}: poses must be a positive integer, not {poses!r}")
    max_poses = data.get("max_poses")
    if max_poses is not None and (not isinstance(max_poses, int) or max_poses < poses):
        raise BadPlan(f"{path.name}: max_poses must be an integer >= poses")
    min_intervals = data.get("min_intervals")
    if min_intervals is not None and (
        isinstance(min_intervals, bool) or not isinstance(min_intervals, int) or min_intervals < 3
    ):
        raise BadPlan(f"{path.name}: min_intervals must be an integer >= 3")
    accel_model = data.get("accel_model", "full")
    if accel_model not in ("full", "scale_bias"):
        raise BadPlan(f"{path.name}: accel_model must be 'full' or 'scale_bias'")
    return Plan(
        name=str(data.get("name", path.stem)),
        description=str(data.get("description", "")),
        poses=poses,
        hold_s=_positive(data, "hold_s", 3.0, path),
        min_separation_deg=_positive(data, "min_separation_deg", 20.0, path, zero_ok=True),
        warmup_s=_positive(data, "warmup_s", 30.0, path),
        min_coverage=min(1.0, _positive(data, "min_coverage", 0.5, path, zero_ok=True)),
        targets=arr,
        target_tolerance_deg=_positive(data, "target_tolerance_deg", 30.0, path),
        max_poses=max_poses,
        min_intervals=min_intervals,
        accel_model=accel_model,
    )


def load_plan(name: str, plans_dir: Path | str | None = None) -> Plan:
    """The plan ``NAME`` from ``plans_dir`` (default: the source tree's configs/plans)."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise UnknownPlan(
            f"plan name {name!r} is not valid",
            hint="a plan is named by letters, digits, '-', '_' (a file in configs/plans/)",
        )
    folder = Path(plans_dir) if plans_dir is not None else DEFAULT_PLANS_DIR
    path = folder / f"{name}.toml"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in folder.glob("*.toml"))) or "none"
        raise UnknownPlan(f"no plan {name!r} in {folder}", hint=f"known plans: {known}")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise BadPlan(f"{path.name} is not valid TOML: {exc}") from None
    return parse_plan(data, path)


def list_plans(plans_dir: Path | str | None = None) -> dict[str, Plan]:
    """Every valid plan of the folder, by name (invalid files are skipped)."""
    folder = Path(plans_dir) if plans_dir is not None else DEFAULT_PLANS_DIR
    plans: dict[str, Plan] = {}
    for path in sorted(folder.glob("*.toml")):
        try:
            plans[path.stem] = load_plan(path.stem, folder)
        except (BadPlan, UnknownPlan):
            continue
    return plans
