"""Pose plans as data (configs/plans/NAME.toml, schema in docs/contracts.md section 5).

A plan without fixed targets is *guided*: the station picks each next pose
(station.calibration.coverage), over the whole sphere or among the plan's named
``candidates``. A plan with fixed targets (gravity directions, body frame)
prompts them in its order (``listed``, as a cube fixture's faces) or the nearest
open one first (``nearest``).

Named poses (:func:`box_poses`): the six faces of a box, its twelve edges (the
box leaning on a 45° wedge) and its eight corners (a fixture), named by what
points *down* in the vehicle frame of ArduPilot and PX4 (x forward, y right,
z down; the accelerometer at rest reads +g along the body direction that
points *up*, so gravity_dir = -down).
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


#: the six faces by the body axis that points *down* (x forward, y right, z down)
_FACE_WORDS = {(0, 1): "front", (0, -1): "back", (1, 1): "right", (1, -1): "left",
               (2, 1): "bottom", (2, -1): "top"}  # fmt: skip
_FACE_NAMES = {
    "bottom": "level (bottom down)",
    "top": "upside down (top down)",
    "left": "left side down",
    "right": "right side down",
    "front": "nose down (front down)",
    "back": "nose up (back down)",
}
POSE_SETS = ("faces", "edges", "corners")


@dataclass(frozen=True)
class Target:
    """One pose a person can name and a tile on the page.

    ``gravity``: (3,) unit gravity direction in the body frame (the body direction
    pointing up); ``tolerance_deg``: a still pose this close counts for it.
    """

    id: str
    name: str
    gravity: tuple[float, float, float]
    tolerance_deg: float
    kind: str = "custom"  # face | edge | corner | custom

    def as_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "name": self.name,
            "gravity": [round(x, 6) for x in self.gravity],
            "tolerance_deg": self.tolerance_deg,
            "kind": self.kind,
        }


def _down_words(down: np.ndarray) -> list[str]:
    # x, y, z order: front/back, left/right, top/bottom
    return [_FACE_WORDS[(i, 1 if down[i] > 0 else -1)] for i in range(3) if down[i] != 0]


def box_poses(
    sets: tuple[str, ...] | list[str] = POSE_SETS, tolerance_deg: float = 15.0
) -> list[Target]:
    """Named poses of a box: ``faces`` (6), ``edges`` (12, 45° wedge), ``corners`` (8).

    Faces in ArduPilot's six-face order (level, left, right, nose down, nose up,
    back: the ACCELCAL_VEHICLE_POS enum of MAVLink's ardupilotmega.xml that
    ArduPilot's libraries/AP_AccelCal prompts), then edges and corners, bottom first.
    """
    out: list[Target] = []
    for kind in sets:
        if kind not in POSE_SETS:
            raise BadPlan(f"unknown pose set {kind!r}", hint=f"pose sets: {', '.join(POSE_SETS)}")
        if kind == "faces":
            downs = [(0, 0, 1), (0, -1, 0), (0, 1, 0), (1, 0, 0), (-1, 0, 0), (0, 0, -1)]
        elif kind == "edges":
            downs = [d for d in _grid() if sum(map(abs, d)) == 2]
        else:
            downs = [d for d in _grid() if sum(map(abs, d)) == 3]
        for d in downs:
            down = np.array(d, float)
            words = _down_words(down)
            if kind == "faces":
                name, tid = _FACE_NAMES[words[0]], f"face-{words[0]}"
            elif kind == "edges":
                name, tid = f"{'-'.join(words)} edge down, 45°", f"edge-{'-'.join(words)}"
            else:
                name, tid = f"{'-'.join(words)} corner down", f"corner-{'-'.join(words)}"
            g = -down / np.linalg.norm(down) + 0.0  # + 0.0: no -0.0 in the JSON
            out.append(
                Target(tid, name, (float(g[0]), float(g[1]), float(g[2])), tolerance_deg, kind[:-1])
            )
    return out


def _grid() -> list[tuple[int, int, int]]:
    # bottom half first so a box starts near level; deterministic order
    cells = [(x, y, z) for z in (1, 0, -1) for x in (1, 0, -1) for y in (-1, 0, 1)]
    return [c for c in cells if any(c)]


def nearest_named(
    gravity_dir: np.ndarray, poses: list[Target] | tuple[Target, ...] | None = None
) -> tuple[Target, float]:
    """The named pose nearest to ``gravity_dir`` (3,) and the angle to it, degrees."""
    poses = list(poses) if poses else box_poses()
    dirs = np.array([p.gravity for p in poses])
    u = np.asarray(gravity_dir, float)
    u = u / np.linalg.norm(u)
    ang = np.degrees(np.arccos(np.clip(dirs @ u, -1.0, 1.0)))
    i = int(np.argmin(np.round(ang, 6)))  # ties (rounding) to the first listed
    return poses[i], float(ang[i])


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
    #: names, ids and tolerances of the fixed targets (same order as ``targets``)
    target_info: tuple[Target, ...] = field(default=(), compare=False)
    #: fixed plans: "listed" (in order) or "nearest" (the open target nearest the
    #: current pose first); guided plans: "guided"
    order: str = "listed"
    #: guided plans: named poses to choose among (empty: anywhere on the sphere)
    candidates: tuple[Target, ...] = field(default=(), compare=False)
    #: stop when the predicted 1σ of each accelerometer group reaches this
    #: ({"misalignment": rad, "scale": relative, "bias": m/s²}); None: stop by count
    target_std: dict[str, float] | None = field(default=None, compare=False)
    #: an adaptive stop never fits with fewer poses than this (None: the detector's minimum)
    min_poses: int | None = None
    #: weigh a pose's information against the turn it costs (operator turn rate, °/s)
    turn_rate_deg_s: float | None = None
    #: adaptive holds / warm-up (with ``target_std``): never shorter than these
    hold_min_s: float = 2.0
    warmup_min_s: float = 5.0
    #: a temperature calibration (the plan's ``[thermal]`` table, DESIGN section 13): a
    #: station.calibration.thermal_plan.ThermalPlan; None: a multi-position plan
    thermal: Any = field(default=None, compare=False)

    @property
    def guided(self) -> bool:
        return self.targets is None

    @property
    def adaptive(self) -> bool:
        """The session may stop (and size holds and warm-up) by the target uncertainty."""
        return self.target_std is not None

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
            "order": self.order,
            "tiles": [t.as_dict() for t in (self.target_info or self.candidates)],
            "target_std": self.target_std,
            "min_poses": self.min_poses,
            "target_tolerance_deg": self.target_tolerance_deg,
            "thermal": None if self.thermal is None else _thermal_dict(self.thermal),
        }


def _thermal_dict(plan: Any) -> dict[str, Any]:
    from dataclasses import asdict

    out = asdict(plan)
    out["pose_temps_c"] = list(out["pose_temps_c"])
    return out


def _parse_thermal(data: dict[str, Any], path: Path) -> Any:
    """The ``[thermal]`` table as a ThermalPlan (None when absent); BadPlan names the file."""
    table = data.get("thermal")
    if table is None:
        return None
    from station.calibration.errors import InvalidInputError
    from station.calibration.thermal_plan import ThermalPlan

    if not isinstance(table, dict):
        raise BadPlan(f"{path.name}: [thermal] must be a table")
    try:
        return ThermalPlan.from_dict(table)
    except (InvalidInputError, TypeError) as exc:
        raise BadPlan(f"{path.name}: {getattr(exc, 'message', exc)}") from None


def _positive(
    data: dict[str, Any], key: str, default: float, path: Path, *, zero_ok: bool = False
) -> float:
    value = data.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise BadPlan(f"{path.name}: {key} must be a number, not {value!r}")
    if value < 0 or (value == 0 and not zero_ok):
        raise BadPlan(f"{path.name}: {key} must be {'>= 0' if zero_ok else '> 0'}, not {value}")
    return float(value)


_GROUPS = ("misalignment", "scale", "bias", "gyro_bias")


def _parse_targets(data: dict[str, Any], path: Path, tolerance: float) -> list[Target]:
    """Named targets: ``pose_sets`` then ``[[target]]`` tables, in that order."""
    sets = data.get("pose_sets", [])
    if isinstance(sets, str):
        sets = [sets]
    if not isinstance(sets, list) or not all(isinstance(x, str) for x in sets):
        raise BadPlan(f"{path.name}: pose_sets must be a list of {', '.join(POSE_SETS)}")
    try:
        out = box_poses(sets, tolerance)
    except BadPlan as exc:
        raise BadPlan(f"{path.name}: {exc.message}", hint=exc.hint) from None
    tables = data.get("target", [])
    if not isinstance(tables, list):
        raise BadPlan(f"{path.name}: [[target]] must be an array of tables")
    for k, t in enumerate(tables):
        if not isinstance(t, dict) or "gravity" not in t:
            raise BadPlan(f"{path.name}: target {k + 1} needs gravity = [x, y, z]")
        try:
            g = np.asarray(t["gravity"], dtype=float)
        except (TypeError, ValueError):
            raise BadPlan(f"{path.name}: target {k + 1}: gravity must be [x, y, z]") from None
        if g.shape != (3,) or not np.all(np.isfinite(g)) or np.linalg.norm(g) < 1e-9:
            raise BadPlan(f"{path.name}: target {k + 1}: gravity must be a non-zero [x, y, z]")
        g = g / np.linalg.norm(g)
        tol = _positive(t, "tolerance_deg", tolerance, path)
        out.append(
            Target(
                str(t.get("id", f"target-{k + 1}")),
                str(t.get("name", f"target {k + 1}")),
                (float(g[0]), float(g[1]), float(g[2])),
                tol,
                "custom",
            )
        )
    ids = [t.id for t in out]
    if len(set(ids)) != len(ids):
        raise BadPlan(f"{path.name}: target ids must be unique ({', '.join(ids)})")
    return out


def _parse_target_std(data: dict[str, Any], path: Path) -> dict[str, float] | None:
    raw = data.get("target_std")
    if raw is None:
        return None
    if not isinstance(raw, dict) or not raw or not set(raw) <= set(_GROUPS):
        raise BadPlan(
            f"{path.name}: target_std must be a table of {', '.join(_GROUPS)}",
            hint="e.g. target_std = {misalignment = 2e-4, scale = 2e-4, bias = 0.002}",
        )
    return {k: _positive(raw, k, 1.0, path) for k in _GROUPS if k in raw}


def parse_plan(data: dict[str, Any], path: Path) -> Plan:
    """Validate one plan's TOML table; raises :class:`BadPlan` with the file name."""
    targets = data.get("targets")
    arr = None
    tolerance = _positive(data, "target_tolerance_deg", 30.0, path)
    named = _parse_targets(data, path, tolerance)
    order = data.get("order", "listed")
    if order not in ("listed", "nearest", "guided"):
        raise BadPlan(f"{path.name}: order must be 'listed', 'nearest' or 'guided', not {order!r}")
    if targets is not None and order == "guided":
        raise BadPlan(
            f"{path.name}: a guided plan names its candidates with pose_sets or [[target]]"
        )
    if targets is not None and named:
        raise BadPlan(f"{path.name}: give targets = [...] or named targets, not both")
    if named and order != "guided":
        targets = [list(t.gravity) for t in named]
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
    if arr is not None and not named:  # legacy targets: name them after the nearest box pose
        named = []
        for k, g in enumerate(arr):
            near, ang = nearest_named(g)
            label = near.name if ang < 1.0 else f"target {k + 1}"
            named.append(
                Target(
                    f"target-{k + 1}",
                    label,
                    tuple(map(float, g)),
                    tolerance,
                    near.kind if ang < 1.0 else "custom",
                )
            )  # type: ignore[arg-type]
    min_poses = data.get("min_poses")
    if min_poses is not None and (
        isinstance(min_poses, bool) or not isinstance(min_poses, int) or min_poses < 1
    ):
        raise BadPlan(f"{path.name}: min_poses must be a positive integer")
    turn_rate = data.get("turn_rate_deg_s")
    if turn_rate is not None:
        turn_rate = _positive(data, "turn_rate_deg_s", 90.0, path)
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
        target_tolerance_deg=tolerance,
        max_poses=max_poses,
        min_intervals=min_intervals,
        accel_model=accel_model,
        target_info=tuple(named) if arr is not None else (),
        order=order if arr is not None else "guided",
        candidates=tuple(named) if arr is None else (),
        target_std=_parse_target_std(data, path),
        min_poses=min_poses,
        turn_rate_deg_s=turn_rate,
        hold_min_s=_positive(data, "hold_min_s", 2.0, path),
        warmup_min_s=_positive(data, "warmup_min_s", 5.0, path),
        thermal=_parse_thermal(data, path),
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
