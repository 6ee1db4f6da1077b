"""The numbers of a calibration record that a line compares across units.

One canonical key per model parameter (DESIGN section 2's order), per 1σ and
per residual, e.g. ``accelerometer.scale.s_x``, ``accelerometer.std.scale.s_x``,
``gyroscope.residual_rms``. The storage keeps them in flat float columns
(``column_name(key)``) so that the line dashboard aggregates in SQL; product
specs (``station.products``) name their limits with the same keys.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

#: (group, names) per sensor, in the record's parameter order (DESIGN section 2)
GROUPS: dict[str, tuple[tuple[str, tuple[str, ...]], ...]] = {
    "accelerometer": (
        ("misalignment", ("a_yz", "a_zy", "a_zx")),
        ("scale", ("s_x", "s_y", "s_z")),
        ("bias", ("b_x", "b_y", "b_z")),
    ),
    "gyroscope": (
        ("misalignment", ("g_yz", "g_zy", "g_xz", "g_zx", "g_xy", "g_yx")),
        ("scale", ("s_x", "s_y", "s_z")),
        ("bias", ("b_x", "b_y", "b_z")),
    ),
}

#: unit of each group, for labels (raw units depend on the device: "raw")
UNITS = {
    ("accelerometer", "misalignment"): "rad",
    ("gyroscope", "misalignment"): "rad",
    ("accelerometer", "scale"): "",
    ("gyroscope", "scale"): "",
    ("accelerometer", "bias"): "raw",
    ("gyroscope", "bias"): "raw",
}

PARAMETER_KEYS: tuple[str, ...] = tuple(
    f"{sensor}.{group}.{name}"
    for sensor, groups in GROUPS.items()
    for group, names in groups
    for name in names
)
STD_KEYS: tuple[str, ...] = tuple(
    f"{sensor}.std.{group}.{name}"
    for sensor, groups in GROUPS.items()
    for group, names in groups
    for name in names
)
RESIDUAL_KEYS: tuple[str, ...] = ("accelerometer.residual_rms", "gyroscope.residual_rms")
#: every key stored in its own column
VALUE_KEYS: tuple[str, ...] = PARAMETER_KEYS + STD_KEYS + RESIDUAL_KEYS


def column_name(key: str) -> str:
    """The column holding ``key``: ``accelerometer.std.scale.s_x`` → ``v_acc_std_scale_s_x``."""
    sensor, rest = key.split(".", 1)
    short = {"accelerometer": "acc", "gyroscope": "gyr"}[sensor]
    return "v_" + short + "_" + rest.replace(".", "_")


COLUMNS: dict[str, str] = {key: column_name(key) for key in VALUE_KEYS}


def unit_of(key: str) -> str:
    """Unit of a key's value (``raw`` = the device's raw units; residuals m/s² and rad)."""
    parts = key.split(".")
    if parts[-1] == "residual_rms":
        return "m/s^2" if parts[0] == "accelerometer" else "rad"
    group = parts[2] if parts[1] == "std" else parts[1]
    return UNITS.get((parts[0], group), "")


def _finite(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def record_values(record: Mapping[str, Any]) -> dict[str, float | None]:
    """Every ``VALUE_KEYS`` value of a record (None where the record lacks it)."""
    out: dict[str, float | None] = dict.fromkeys(VALUE_KEYS)
    for sensor, groups in GROUPS.items():
        section = record.get(sensor)
        if not isinstance(section, Mapping):
            continue
        std = section.get("std") if isinstance(section.get("std"), Mapping) else {}
        for group, names in groups:
            values = section.get(group)
            sigmas = std.get(group)
            for i, name in enumerate(names):
                if isinstance(values, (list, tuple)) and i < len(values):
                    out[f"{sensor}.{group}.{name}"] = _finite(values[i])
                if isinstance(sigmas, (list, tuple)) and i < len(sigmas):
                    out[f"{sensor}.std.{group}.{name}"] = _finite(sigmas[i])
        out[f"{sensor}.residual_rms"] = _finite(section.get("residual_rms"))
    return out
