"""A readable text summary of a calibration record (DESIGN section 3).

``format_summary(record)`` works on the record dict alone (what the CLI
writes, the API returns and the store keeps), so any stored record can be
printed again. Optional fields (``quality``, ``noise``, ``input``, ...) are
shown when present.
"""

from __future__ import annotations

import math
from typing import Any

#: one-line meanings printed with the numbers (the record's own definitions)
BIAS_NOTE = (
    "bias is added to the raw reading (calibrated = T·K·(raw + bias)), so bias = −offset; "
    "imu_tk's B is the offset (X' = T·K·(X − B)): compare its B with −bias"
)
ACCEL_RESIDUAL_NOTE = "|calibrated acceleration| − g over every still sample"
GYRO_RESIDUAL_NOTE = (
    "angle between gravity as the gyro predicts it after each motion (integrated from the "
    "pose before) and as the accelerometer measures it at the pose after"
)

ACC_MIS = ("a_yz", "a_zy", "a_zx")
GYRO_MIS = ("g_yz", "g_zy", "g_xz", "g_zx", "g_xy", "g_yx")
AXES = ("x", "y", "z")


def _num(x: Any, digits: int = 6) -> str:
    if x is None:
        return "—"
    try:
        v = float(x)
    except (TypeError, ValueError):
        return str(x)
    if not math.isfinite(v):
        return str(v)
    return f"{v:.{digits}g}"


def _param_lines(
    sensor: dict[str, Any], group: str, names: tuple[str, ...], held: set[str] | None = None
) -> list[str]:
    """One line per parameter of ``group``; those named in ``held`` say so."""
    values = sensor.get(group) or []
    stds = (sensor.get("std") or {}).get(group) or [None] * len(values)
    held = held or set()
    lines = []
    for i, (name, value) in enumerate(zip(names, values, strict=False)):
        std = stds[i] if i < len(stds) else None
        label = f"{group if i == 0 else '':<13}{name:<5}"
        tail = "held (not determined by the poses)" if name in held else f"± {_num(std, 2)}"
        lines.append(f"    {label}{_num(value, 7):>14} {tail}")
    return lines


def _held_groups(record: dict[str, Any], sensor: str) -> dict[str, set[str]]:
    """Group → the names of its held parameters (the fit holds only those the poses
    do not determine; an entry without ``parameters`` holds its whole group: "*")."""
    held = (record.get("model_used") or {}).get("held") or []
    out: dict[str, set[str]] = {}
    for h in held:
        if isinstance(h, dict) and h.get("sensor") == sensor:
            out.setdefault(h.get("group", ""), set()).update(h.get("parameters") or ["*"])
    return out


def _sensor_block(
    title: str,
    sensor: dict[str, Any] | None,
    mis: tuple[str, ...],
    unit: str,
    rms_unit: str,
    held: dict[str, set[str]] | None = None,
) -> list[str]:
    if not sensor:
        return []
    held = held or {}

    def names_held(group: str, names: tuple[str, ...]) -> set[str]:
        h = held.get(group, set())
        return set(names) if "*" in h else h

    model = f", model {sensor['model']}" if sensor.get("model") else ""
    out = [f"{title} (raw unit: {unit}{model})" if unit else f"{title}{model}"]
    out += _param_lines(sensor, "misalignment", mis, names_held("misalignment", mis))
    scale_names = tuple(f"s_{a}" for a in AXES)
    out += _param_lines(sensor, "scale", scale_names, names_held("scale", scale_names))
    out += _param_lines(sensor, "bias", tuple(f"b_{a}" for a in AXES))
    if unit == "counts" and sensor.get("scale"):
        si = "m/s²" if title.startswith("Acc") else "rad/s"
        inv = ", ".join(_num(1 / float(v), 5) if v else "—" for v in sensor["scale"])
        out.append(f"    1/scale      [{inv}] counts per {si}")
    rms = sensor.get("residual_rms")
    if rms is not None:
        note = ACCEL_RESIDUAL_NOTE if title.startswith("Acc") else GYRO_RESIDUAL_NOTE
        out.append(f"    residual RMS {_num(rms, 4)} {rms_unit}: {note}")
    return out


def _vec(v: Any) -> str:
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_num(x, 3) for x in v) + "]"
    return _num(v, 3)


def _noise_lines(noise: dict[str, Any] | None) -> list[str]:
    if not noise:
        return []
    out = ["Noise (initial still period, calibrated; Allan deviation)"]
    names = {
        "velocity_random_walk": "velocity random walk",
        "angle_random_walk": "angle random walk",
        "bias_instability": "bias instability",
    }
    units = {
        ("accelerometer", "velocity_random_walk"): " m/s/√s",
        ("accelerometer", "bias_instability"): " m/s²",
        ("gyroscope", "angle_random_walk"): " rad/√s",
        ("gyroscope", "bias_instability"): " rad/s",
    }
    for sensor in ("accelerometer", "gyroscope"):
        part = noise.get(sensor) or {}
        items = [
            f"{names[k]} {_vec(part[k])}{units.get((sensor, k), '')}" for k in names if k in part
        ]
        if items:
            out.append(f"    {sensor}: " + "; ".join(items))
    return out if len(out) > 1 else []


def _held_lines(record: dict[str, Any]) -> list[str]:
    """One line per parameter group the fit held at nominal, with why."""
    held = (record.get("model_used") or {}).get("held") or []
    out = []
    for h in held:
        if not isinstance(h, dict):
            continue
        value = h.get("value")
        params = h.get("parameters") or []
        names = f" {', '.join(params)}" if params else ""
        out.append(
            f"Held: {h.get('sensor')} {h.get('group')}{names} at {_num(value, 6)} "
            f"({h.get('why', '')}); "
            "see the quality flags for the poses that would determine it"
        )
    return out


def format_summary(record: dict[str, Any], warnings: list[str] | None = None) -> str:
    """Multi-line summary: input, intervals, parameters ± std, residuals, flags, noise, timings."""
    lines: list[str] = []
    inp = record.get("input") or {}
    files = " + ".join(inp.get("files", [])) or "recording"
    fmt = f" ({inp['format']})" if inp.get("format") else ""
    samples, rate = record.get("samples"), record.get("rate_hz")
    duration = f", {_num(inp['duration_s'], 5)} s" if inp.get("duration_s") is not None else ""
    lines.append(f"Recording: {files}{fmt}, {samples} samples at {_num(rate, 5)} Hz{duration}")
    for w in warnings if warnings is not None else inp.get("warnings", []):
        lines.append(f"    warning: {w}")
    lines.append(
        f"Static intervals: {record.get('static_intervals')} (still poses, the initial still "
        f"period included), gravity {_num(record.get('gravity'), 7)} m/s²"
        + (f", model {record['model']}" if record.get("model") else "")
    )
    lines += _held_lines(record)
    units = record.get("units") or {}
    lines += _sensor_block(
        "Accelerometer",
        record.get("accelerometer"),
        ACC_MIS,
        units.get("accelerometer", ""),
        "m/s²",
        _held_groups(record, "accelerometer"),
    )
    lines += _sensor_block(
        "Gyroscope",
        record.get("gyroscope"),
        GYRO_MIS,
        units.get("gyroscope", ""),
        "rad",
        _held_groups(record, "gyroscope"),
    )
    if record.get("accelerometer") or record.get("gyroscope"):
        lines.append(f"Note: {BIAS_NOTE}")
    poses = record.get("poses") or []
    outliers = [i for i, p in enumerate(poses) if isinstance(p, dict) and p.get("outlier")]
    if outliers:
        lines.append(
            "Poses left out of the fit (they did not agree with the others): "
            + ", ".join(str(i) for i in outliers)
        )
    flags = (record.get("quality") or {}).get("flags") or []
    if flags:
        lines.append("Quality")
        rank = {"error": 0, "warning": 1, "info": 2}  # what must be acted on first
        for f in sorted(flags, key=lambda f: rank.get(f.get("severity", "info"), 3)):
            lines.append(f"    [{f.get('severity', 'info')}] {f.get('message', f.get('code', ''))}")
    else:
        lines.append("Quality: no flags")
    lines += _noise_lines(record.get("noise"))
    timings = record.get("timings_s") or {}
    if timings:
        lines.append(
            "Time: "
            + ", ".join(f"{k} {float(v):.3f} s" for k, v in timings.items() if v is not None)
        )
    return "\n".join(lines)
