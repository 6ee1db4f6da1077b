"""The values written to a device whose stored model is nested in the full one.

ArduPilot and PX4 hold an accelerometer offset and per-axis scale and a gyro
offset, nothing else (``drivers.mavlink.convention``); other firmware may hold
offsets only. The station fits the full model (Tedaldi: misalignment, scale,
bias). What does it write?

Policy (``stored_values``, a profile key and a session option):

* ``"projection"`` (default): the full fit *projected* onto what the device
  stores: offset = the full fit's offset (−bias), scale = the diagonal of the
  full correction matrix ``Ta Ka`` (``Ta`` has a unit diagonal, so that is the
  fitted scale ``s``), misalignment left uncorrected (0); a gyro that stores
  offsets only keeps the unit's nominal scale. The 1σ of each written value is
  the full fit's marginal 1σ of that parameter (the square root of its
  covariance's diagonal). Used per sensor only when the full fit determined
  that sensor's full model (it was fitted, nothing ``held``); otherwise that
  sensor falls back to the refit below, and ``target.stored_values`` says why
  (the gyroscope also when the accelerometer's is not determined: the gyro fit
  measures rotations against the accel fit's gravity directions). A face-only
  plan (``accel_model = "scale_bias"``) therefore keeps the refit.
* ``"refit"``: a separate fit of the restricted model (minimising
  ``| |a| − g |`` over the poses with misalignment held at 0): the station's
  behaviour before this policy, kept for comparison and for devices whose
  poses cannot determine the full model.

Why the projection. The restricted fit minimises the norm error *at the poses
recorded*; with a real (~1 %) misalignment it can only do so by moving the
offsets and scales away from the sensor's own (errors of several 1e-3 m/s²
and 1e-3 of scale on the simulated boards), i.e. it fits the misalignment
into parameters that do not describe it, and the result depends on which
poses were taken. The projection keeps the sensor's own offsets and scales
(which the full fit determines to its covariance) and leaves exactly the
misalignment uncorrected. To first order it is also the best diagonal over all
orientations: for gravity along a uniformly distributed unit vector u, the
error a diagonal D leaves against the full correction T is ``(D − T) u`` and
``E|(D − T) u|² = ‖D − T‖²_F / 3``, smallest over diagonal D at D = diag(T).
On simulated IMUs (``ImuIntrinsics.random``, 20 sensors, 24 random poses) it
is better than the restricted fit on every metric over the sphere of
orientations: vector error max 0.158 vs 0.180 m/s², RMS 0.095 vs 0.102,
``| |a| − g |`` max 0.089 vs 0.119, level tilt 0.84° vs 0.89°. Over the poses
recorded the restricted fit's ``| |a| − g |`` residual is, by construction,
smaller: the review shows the residuals of the values actually written
(:func:`accel_residual_rms`, :func:`gyro_residual_rms`).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping
from typing import Any, Literal

import numpy as np

from station.calibration import timebase, units
from station.calibration.gyro_fit import build_motions, preintegrate
from station.calibration.model import ACCEL_MISALIGNMENT_NAMES, GYRO_MISALIGNMENT_NAMES

StoredValues = Literal["projection", "refit"]
STORED_VALUES_OPTIONS: tuple[str, ...] = ("projection", "refit")
DEFAULT_STORED_VALUES: StoredValues = "projection"

#: model parts of drivers.convention.ModelPart, smallest first (each nested in the next)
_NESTED = ("none", "bias", "scale_bias", "full")
_MIS = {"accelerometer": 3, "gyroscope": 6}
_MIS_NAMES = {"accelerometer": ACCEL_MISALIGNMENT_NAMES, "gyroscope": GYRO_MISALIGNMENT_NAMES}
_AXIS_NAMES = {"scale": ("s_x", "s_y", "s_z"), "bias": ("b_x", "b_y", "b_z")}
SENSORS = ("accelerometer", "gyroscope")


class StoredValuesError(ValueError):
    """An unknown ``stored_values`` policy."""


def check_policy(value: Any, where: str = "stored_values") -> StoredValues:
    """``value`` as a policy, or StoredValuesError saying which ones exist."""
    if value not in STORED_VALUES_OPTIONS:
        raise StoredValuesError(
            f"{where} must be one of {', '.join(STORED_VALUES_OPTIONS)}, not {value!r}"
        )
    return value  # type: ignore[return-value]


def undetermined(full: Mapping[str, Any], sensor: str) -> str | None:
    """Why the full fit did not determine ``sensor``'s full model (None: it did).

    The engine fits a smaller model, and lists what it held in
    ``model_used.held``, when the poses (motions) cannot determine a group."""
    part = full.get(sensor) or {}
    used = part.get("model", (full.get("model_used") or {}).get(sensor, "full"))
    held = [
        h
        for h in (full.get("model_used") or {}).get("held") or []
        if isinstance(h, Mapping) and h.get("sensor") == sensor
    ]
    if used == "full" and not held:
        return None
    groups = ", ".join(sorted({str(h.get("group")) for h in held})) or "misalignment"
    return f"the poses do not determine the {sensor}'s full model (model {used}, {groups} held)"


def project_part(part: Mapping[str, Any], model: str, sensor: str) -> dict[str, Any]:
    """One sensor of a full-model record projected onto ``model`` (a ModelPart nested in full).

    ``full``: as it is; ``scale_bias``: misalignment 0, scale and bias kept;
    ``bias``: also the scale at the unit's nominal (what the device applies
    when it holds no scale); ``none``: nominal scale and zero bias. The 1σ of
    what is kept is the full fit's; what the model does not store has no 1σ
    (null) and a ``held`` marker (docs/contracts.md, "Held parameters"). The
    residual is left out: it depends on the recording (:func:`accel_residual_rms`)."""
    if model not in _NESTED:
        raise ValueError(f"unknown model part {model!r}")
    out = copy.deepcopy(dict(part))
    if model == "full":
        return out
    nm = _MIS[sensor]
    scale = np.asarray(part["scale"], float).reshape(3)
    bias = np.asarray(part["bias"], float).reshape(3)
    std = dict(part.get("std") or {})
    s_std = list(std.get("scale") or [None] * 3)
    b_std = list(std.get("bias") or [None] * 3)
    held = {g: dict(v) for g, v in (part.get("held") or {}).items()}
    why = f"not stored by the device (model {model})"
    dropped = ["misalignment"]
    if model in ("bias", "none"):
        scale = np.full(3, _nominal_scale(scale, sensor))
        s_std = [None] * 3
        dropped.append("scale")
    if model == "none":
        bias, b_std = np.zeros(3), [None] * 3
        dropped.append("bias")
    values = {"misalignment": [0.0] * nm, "scale": scale.tolist(), "bias": bias.tolist()}
    for group in dropped:
        names = _MIS_NAMES[sensor] if group == "misalignment" else _AXIS_NAMES[group]
        held[group] = {
            n: {"value": float(v), "why": why, "by": "stored_model"}
            for n, v in zip(names, values[group], strict=True)
        }
    out.update(
        {
            **values,
            "matrix": np.diag(scale).tolist(),
            "offset": (-bias).tolist(),
            "std": {"misalignment": [None] * nm, "scale": s_std, "bias": b_std},
            "held": held,
            "model": model,
        }
    )
    out.pop("residual_rms", None)
    return out


def _nominal_scale(scale: np.ndarray, sensor: str) -> float:
    """The unit's nominal scale (1 in SI), else the mean fitted one (as the engine holds it)."""
    unit = units.accel_units(scale) if sensor == "accelerometer" else units.gyro_units(scale)
    return float(unit[1]) if unit[1] is not None else float(np.mean(scale))


def _intervals(full: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """starts, ends (exclusive) and the accel fit's used mask of the record's poses."""
    poses = full.get("poses") or []
    if not poses:
        raise ValueError("the record has no poses")
    iv = np.asarray([p["interval"] for p in poses], dtype=np.int64).reshape(-1, 2)
    used = np.asarray([not p.get("outlier", False) for p in poses], dtype=bool)
    return iv[:, 0], iv[:, 1] + 1, used


def _corrected(part: Mapping[str, Any], x: np.ndarray) -> np.ndarray:
    """``matrix @ (x − offset)`` for x (n, 3)."""
    m = np.asarray(part["matrix"], float).reshape(3, 3)
    o = np.asarray(part["offset"], float).reshape(3)
    return (x - o) @ m.T


def accel_residual_rms(
    full: Mapping[str, Any], accel_part: Mapping[str, Any], accel: np.ndarray, gravity: float
) -> float:
    """RMS of ``|a| − g`` (m/s²) of the static samples of the poses the full fit used,
    corrected by ``accel_part`` — the engine's ``residual_rms`` for other values."""
    starts, ends, used = _intervals(full)
    s, e = starts[used], ends[used]
    lens = e - s
    idx = np.arange(int(lens.sum())) + np.repeat(s - (np.cumsum(lens) - lens), lens)
    err = np.linalg.norm(_corrected(accel_part, accel[idx]), axis=1) - gravity
    return float(np.sqrt(np.mean(err * err)))


def gyro_residual_rms(
    full: Mapping[str, Any],
    accel_part: Mapping[str, Any],
    gyro_part: Mapping[str, Any],
    t: np.ndarray,
    accel: np.ndarray,
    gyro: np.ndarray,
) -> float:
    """RMS angle (rad) between each pose's gravity direction and the previous pose's
    carried through the motion by ``gyro_part`` (directions from ``accel_part``), over
    the motions the full fit used — the engine's gyro ``residual_rms`` for other values."""
    starts, ends, used = _intervals(full)
    t_reg, _ = timebase.regularise(np.asarray(t, float))  # the clock the engine integrated on
    mo = build_motions(t_reg, gyro, starts, ends, used)
    csum = np.concatenate([np.zeros((1, 3)), np.cumsum(accel, axis=0)])
    means = (csum[ends] - csum[starts]) / (ends - starts)[:, None]
    u = _corrected(accel_part, means)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    theta = np.concatenate(
        [
            np.asarray(gyro_part["misalignment"], float),
            np.asarray(gyro_part["scale"], float),
            np.asarray(gyro_part["bias"], float),
        ]
    )
    rot = preintegrate(theta, mo, with_jacobian=False).rot
    x = np.einsum("kji,kj->ki", rot, u[mo.src])
    ang = np.arctan2(np.linalg.norm(np.cross(x, u[mo.dst]), axis=1), np.sum(x * u[mo.dst], axis=1))
    motions = full.get("motions") or []
    keep = np.ones(len(ang), bool)
    if len(motions) == len(ang):
        keep = ~np.asarray([bool(m.get("outlier", False)) for m in motions])
    return float(np.sqrt(np.mean(ang[keep] ** 2))) if keep.any() else math.nan


def stored_values(
    full: Mapping[str, Any],
    target: tuple[str, str],
    policy: str,
    refit: Callable[[], dict[str, Any]],
    *,
    t: np.ndarray,
    accel: np.ndarray,
    gyro: np.ndarray,
    gravity: float,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The record of the values to write, and how they were obtained.

    ``full``: the full-model record; ``target``: the (accel, gyro) ModelPart the
    device stores; ``refit()``: the restricted fit (called only when needed);
    ``t``/``accel``/``gyro``: the recording the full fit was made from (for the
    residuals of projected values). Returns ``(record, how)`` with ``how`` =
    ``{"policy", "accelerometer", "gyroscope", "reasons"}``, each sensor's method
    ``full`` (the device stores the full model), ``projection`` or ``refit``.
    """
    policy = check_policy(policy)
    methods: dict[str, str] = {}
    reasons: dict[str, str] = {}
    for sensor, model in zip(SENSORS, target, strict=True):
        if model == "full":
            methods[sensor] = "full"
            continue
        why = undetermined(full, sensor) if policy == "projection" else "policy refit"
        if not why and sensor == "gyroscope" and policy == "projection":
            # the gyro fit carries gravity directions from the accel fit: an accel
            # model that misses its misalignment bends them, so both fall back
            acc_why = undetermined(full, "accelerometer")
            why = None if acc_why is None else f"{acc_why} (the gyro fit uses its directions)"
        methods[sensor] = "refit" if why else "projection"
        if why:
            reasons[sensor] = why
    how = {"policy": policy, **methods, "reasons": reasons}
    if all(m == "full" for m in methods.values()):
        return dict(full), how
    record = refit() if "refit" in methods.values() else copy.deepcopy(dict(full))
    for sensor, model in zip(SENSORS, target, strict=True):
        if methods[sensor] == "full":
            record[sensor] = copy.deepcopy(full[sensor])
        elif methods[sensor] == "projection":
            record[sensor] = project_part(full[sensor], model, sensor)
    acc, gyr = record["accelerometer"], record["gyroscope"]
    if methods["accelerometer"] == "projection":
        acc["residual_rms"] = accel_residual_rms(full, acc, accel, gravity)
    if methods["gyroscope"] == "projection" or methods["accelerometer"] == "projection":
        # the gyro residual uses the gravity directions of the written accel values
        gyr["residual_rms"] = gyro_residual_rms(full, acc, gyr, t, accel, gyro)
    record["model_used"] = {
        **dict(record.get("model_used") or {}),
        "accelerometer": acc.get("model"),
        "gyroscope": gyr.get("model"),
    }
    return record, how
