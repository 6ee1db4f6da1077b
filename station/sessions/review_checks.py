"""The review of a session: each stream's checks, the agreement between IMUs, the union.

One set of pass criteria per device: the profile's limits (the same whether
the profile was picked by name or detected from the device string), plus the
product spec's checks when the session names a product (station.products).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from station.targets import review_checks

if TYPE_CHECKING:
    from station.sessions.stream import SensorStream

#: the vehicles' own accelerometer consistency limits between IMUs, m/s², used when
#: the profile gives none (ArduPilot ARMING_ACCTHRESH default 0.75 m/s²:
#: libraries/AP_Arming/AP_Arming.cpp; PX4 COM_ARM_IMU_ACC default 0.7 m/s²:
#: src/modules/commander/commander_params.c)
DEFAULT_AGREEMENT_M_S2 = {"ardupilot": 0.75, "px4": 0.7}


def stream_review(
    stream: SensorStream,
    full: dict[str, Any],
    stored: dict[str, Any],
    plan: Any,
    limits: dict[str, Any],
    product: Any = None,
) -> dict[str, Any]:
    """The review of one IMU (the session's review when there is one IMU)."""
    checks = review_checks(stored, limits, plan, full=full, gyro_model=stream.gyro_model)
    return {
        "pass": all(c["pass"] for c in checks),
        "checks": checks,
        "params": [] if plan is None else [c.as_dict() for c in plan.changes],
        "full_model": _residuals(full),
        "stored_model": _residuals(stored),
        "writable": plan is not None,
        "reboot_required": bool(plan and plan.reboot_required),
        "flags": (full.get("quality") or {}).get("flags", []),
        # what the poses and motions could not determine and was held (engine
        # _fit_*_observable): the models fitted, and per group the value held and why
        "models": _models(full),
    }


def _models(record: dict[str, Any]) -> dict[str, Any]:
    used = record.get("model_used") or {}
    return {
        "accelerometer": used.get("accelerometer"),
        "gyroscope": used.get("gyroscope"),
        "requested": used.get("requested"),
        "held": [
            {k: h.get(k) for k in ("sensor", "group", "parameters", "value", "why")}
            for h in used.get("held", [])
        ],
    }


def agreement_checks(
    streams: list[SensorStream], limits: dict[str, Any], info: Any = None
) -> list[dict[str, Any]]:
    """How well the IMUs agree after calibration: the largest difference between each IMU's
    corrected still specific force and the first IMU's, over the poses they share (m/s²).

    This is what the vehicle's own consistency check compares before arming.
    """
    if len(streams) < 2:
        return []
    kind = str(getattr(info, "kind", "") or "")
    limit = limits.get("imu_agreement_max", DEFAULT_AGREEMENT_M_S2.get(kind, 0.75))
    ref = _corrected_pose_means(streams[0])
    checks = []
    for st in streams[1:]:
        other = _corrected_pose_means(st)
        common = sorted(set(ref) & set(other))
        if not common:
            continue
        diff = max(float(np.linalg.norm(ref[k] - other[k])) for k in common)
        checks.append(
            {
                "name": f"imu_agreement:{streams[0].label}-{st.label}",
                "label": f"{st.label} agrees with {streams[0].label} (after calibration)",
                "value": diff,
                "limit": float(limit),
                "unit": "m/s²",
                "pass": bool(diff <= float(limit)),
            }
        )
    return checks


def _corrected_pose_means(stream: SensorStream) -> dict[int, np.ndarray]:
    """Pose index → mean specific force (3,) corrected by the stored model, m/s²."""
    stored = stream.stored or {}
    acc = stored.get("accelerometer") or {}
    if "matrix" not in acc or stream.recording_path is None:
        return {}
    from station.recordings import load_recording

    try:
        rec = load_recording(stream.recording_path)
    except Exception:  # the review still shows every other check
        return {}
    m = np.asarray(acc["matrix"], float)
    o = np.asarray(acc["offset"], float)
    out: dict[int, np.ndarray] = {}
    for pose in stream.poses:
        t0, t1 = pose["t"]
        sel = (rec.t >= t0) & (rec.t <= t1)
        if sel.sum() >= 5:
            out[int(pose["index"])] = m @ (rec.accel[sel].mean(axis=0) - o)
    return out


def session_review(streams: list[SensorStream], agreement: list[dict[str, Any]]) -> dict[str, Any]:
    """The session's review: one IMU's as it is; several IMUs' checks prefixed, plus agreement."""
    reviews = [st.review or {} for st in streams]
    if len(streams) == 1:
        return dict(reviews[0])
    checks: list[dict[str, Any]] = []
    params: list[dict[str, Any]] = []
    for st, rv in zip(streams, reviews, strict=True):
        for c in rv.get("checks", []):
            checks.append({**c, "name": f"{st.label}: {c['name']}", "imu": st.instance})
        for p in rv.get("params", []):
            params.append({**p, "imu": st.instance})
    checks += agreement
    first = reviews[0]
    return {
        "pass": all(c["pass"] for c in checks),
        "checks": checks,
        "params": params,
        "full_model": first.get("full_model"),
        "stored_model": first.get("stored_model"),
        "writable": all(rv.get("writable") for rv in reviews),
        "reboot_required": any(rv.get("reboot_required") for rv in reviews),
        "flags": first.get("flags", []),
        "models": first.get("models"),
        "imus": [
            {"instance": st.instance, "label": st.label, **rv}
            for st, rv in zip(streams, reviews, strict=True)
        ],
        "agreement": agreement,
    }


def with_product(review: dict[str, Any], product: dict[str, Any] | None) -> dict[str, Any]:
    """The review plus the product spec's verdict (station.products.product_review): its
    checks join the review's (with both limits), and the review passes only if both do."""
    if product is None:
        return review
    out = dict(review)
    out["product"] = product
    out["checks"] = list(review.get("checks", [])) + [
        {
            **c,
            "limit": c.get("high") if c.get("high") is not None else c.get("low"),
            "label": c["name"],
        }
        for c in product["checks"]
    ]
    out["pass"] = bool(review.get("pass")) and bool(product["pass"])
    return out


def _residuals(record: dict[str, Any]) -> dict[str, Any]:
    return {
        "accel_residual_rms": record.get("accelerometer", {}).get("residual_rms"),
        "gyro_residual_rms": record.get("gyroscope", {}).get("residual_rms"),
    }
