"""Export a stored calibration in the formats other tools read (DESIGN section 6).

Formats (``FORMATS``):

- ``json``: the record (DESIGN section 3), pretty-printed.
- ``ardupilot``: Mission Planner ``.parm``, ``NAME,VALUE`` lines; ``#`` comment lines.
- ``ardupilot-mavproxy``: MAVProxy ``param save`` style, ``NAME VALUE`` with the
  name padded to 16 columns.
- ``px4``: QGroundControl ``.params``: tab-separated ``vehicle-id component-id
  name value type`` (type 9 = float, 6 = int32) under the header comment
  ``# Vehicle-Id Component-Id Name Value Type``.
- ``imutk``: imu_tk's ``.calib``: the 3×3 misalignment T, the 3×3 scale K and
  the bias vector B, whitespace-separated, with ``X' = T K (X − B)``
  (B = −bias of DESIGN section 2 = the record's ``offset``). One sensor per
  file, as imu_tk writes them (``sensor=accelerometer`` | ``gyroscope``).

The ArduPilot and PX4 files hold what those firmwares can store: accelerometer
offsets and per-axis scale, gyroscope offsets (DESIGN section 5). When the
record carries the parameters the session wrote for that firmware, those are
exported unchanged; else the session's values for that restricted model
(``target.stored_model``: the full fit projected onto it, or a refit of it,
as ``target.stored_values`` says) when present; else values derived from the
full model by dropping what the firmware cannot hold (misalignment, gyro scale).
The file says which in a comment. The device's raw units must be SI for those two formats.

Every export of a stored row says what happened on the device (its ``outcome``,
DESIGN section 7) in its header: a comment block in ``.parm`` / ``.params``
(a ``# WARNING`` line when the calibration was not verified on the device), an
``export`` object first in the JSON; ``.calib`` holds numbers only (imu_tk reads
21 numbers), so for it — and every format — ``Export.outcome`` lets the HTTP
layer send an ``X-Calibration-Outcome`` header.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.convention import Correction
from drivers.mavlink.convention import ArdupilotConvention, Px4Convention
from station.calibration.model import accel_t, gyro_t
from station.errors import StationError

FORMATS = ("json", "ardupilot", "ardupilot-mavproxy", "px4", "imutk")
SENSORS = ("accelerometer", "gyroscope")

#: ArduPilot's own valid ranges (INS_ACCOFFS_*: m/s², INS_ACCSCAL_*)


class ExportError(StationError):
    """The calibration cannot be exported in the format asked for."""

    code = "export_unavailable"


@dataclass(frozen=True)
class Export:
    """A file to hand out: its text, media type and suggested file name."""

    content: str
    media_type: str
    filename: str
    #: the stored row's outcome (None: the row did not say)
    outcome: str | None = None


#: what each outcome means, for the header of a file
OUTCOME_TEXT = {
    "verified": "written to the device, read back and verified",
    "written": "written to the device and read back, NOT verified",
    "rolled_back": "NOT on the device: the write failed and the old values were put back",
    "not_written": "NOT on the device: fitted only (never written)",
}


def outcome_lines(meta: Mapping[str, Any]) -> list[str]:
    """Header lines (without ``#``) saying what reached the device and the spec verdict."""
    outcome = meta.get("outcome")
    if outcome is None:
        return []
    passed = meta.get("pass")
    verdict = "none" if passed is None else ("PASS" if passed else "FAIL")
    lines = [
        f"outcome: {outcome} ({OUTCOME_TEXT.get(str(outcome), 'unknown outcome')})",
        f"spec verdict: {verdict} (the fit met the limits; says nothing about the device)",
    ]
    if outcome != "verified":
        lines.append(
            "WARNING: this calibration was NOT verified on the device; "
            "do not treat these values as the device's"
        )
    return lines


# ----------------------------------------------------------------- helpers
def _num(value: float) -> str:
    """A parameter value as text (enough digits for the device's float32)."""
    value = float(value)
    if not math.isfinite(value):
        raise ExportError(f"the record holds a non-finite value ({value!r})")
    if value == 0.0:
        return "0"
    return f"{value:.9g}"  # float32 (what the firmware holds) round-trips in 9 digits


def _vec(section: Mapping[str, Any], key: str, n: int, where: str) -> np.ndarray:
    raw = section.get(key)
    try:
        arr = np.asarray(raw, dtype=float)
    except (TypeError, ValueError):
        arr = np.empty(0)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ExportError(
            f"the record's {where}.{key} is not {n} finite numbers",
            hint="the stored record is incomplete; re-run the fit",
        )
    return arr


def _sensor(record: Mapping[str, Any], name: str) -> Mapping[str, Any]:
    section = record.get(name)
    if not isinstance(section, Mapping):
        raise ExportError(f"the record has no {name} section", hint="re-run the fit")
    return section


def safe_filename(text: str, default: str = "calibration") -> str:
    cleaned = re.sub(r"[^A-Za-z0-9._-]+", "_", text or "").strip("._")
    return cleaned[:80] or default


def sensor_model(
    record: Mapping[str, Any], sensor: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T (3,3), K (3,3), offset (3,)) of one sensor: ``body = T K (raw − offset)``.

    Raises ExportError when the record's ``matrix`` disagrees with T·K (a
    corrupt record must not be exported as if it were fine).
    """
    section = _sensor(record, sensor)
    n_mis = 3 if sensor == "accelerometer" else 6
    mis = _vec(section, "misalignment", n_mis, sensor)
    t = accel_t(mis) if sensor == "accelerometer" else gyro_t(mis)
    k = np.diag(_vec(section, "scale", 3, sensor))
    if section.get("offset") is not None:
        offset = _vec(section, "offset", 3, sensor)
    else:
        offset = -_vec(section, "bias", 3, sensor)
    if section.get("matrix") is not None:
        matrix = np.asarray(section["matrix"], dtype=float)
        if matrix.shape != (3, 3) or not np.allclose(
            matrix, t @ k, rtol=1e-6, atol=1e-9 * max(1.0, float(np.abs(matrix).max()))
        ):
            raise ExportError(
                f"the record's {sensor} matrix is not T·K of its misalignment and scale",
                hint="the stored record is inconsistent; re-run the fit",
            )
    return t, k, offset


def _units_si(record: Mapping[str, Any]) -> None:
    units = record.get("units") if isinstance(record.get("units"), Mapping) else {}
    acc_u, gyr_u = units.get("accelerometer"), units.get("gyroscope")
    if acc_u is None and gyr_u is None:
        # no units stated: only a scale near 1 means the raw values were already SI
        scale = _vec(_sensor(record, "accelerometer"), "scale", 3, "accelerometer")
        if np.all((scale > 0.5) & (scale < 2.0)):
            return
        acc_u = "not m/s^2"
    if acc_u not in (None, "m/s^2", "m/s²") or gyr_u not in (None, "rad/s"):
        raise ExportError(
            f"this calibration maps raw {acc_u or '?'} / {gyr_u or '?'} values; flight-controller "
            "parameters need a device that streams m/s² and rad/s",
            hint="export it as json or imutk instead",
        )


def _stored_params(record: Mapping[str, Any], prefix: str) -> dict[str, float] | None:
    params = record.get("params")
    if not isinstance(params, Mapping):
        return None
    picked = {
        str(k): float(v)
        for k, v in params.items()
        if str(k).startswith(prefix) and isinstance(v, (int, float)) and not isinstance(v, bool)
    }
    return picked or None


def _flight_controller_model(
    record: Mapping[str, Any], firmware: str
) -> tuple[Mapping[str, Any], str]:
    """The model to export for a firmware holding offsets + per-axis accel scale + gyro
    offsets: the session's restricted ("stored model") fit when the record has one,
    else the full model with what the firmware cannot hold dropped."""
    target = record.get("target") if isinstance(record.get("target"), Mapping) else {}
    stored = target.get("stored_model") if isinstance(target.get("stored_model"), Mapping) else None
    if (
        stored
        and target.get("accel_model") in ("scale_bias", "bias")
        and all(isinstance(stored.get(k), Mapping) for k in SENSORS)
    ):
        model = {**stored, "units": record.get("units")}
        how = (
            target.get("stored_values") if isinstance(target.get("stored_values"), Mapping) else {}
        )
        if how.get("accelerometer") == "projection":
            return model, (
                "the session's values for this firmware: the full fit's offsets and accel "
                "scales (misalignment left uncorrected)"
            )
        return model, "from the fit of the model the firmware stores (offsets and accel scale)"
    return record, (
        f"derived from the full model: {firmware} stores no misalignment and no gyro scale "
        "(those parts are dropped)"
    )


# -------------------------------------------------------------- ArduPilot
def ardupilot_params(record: Mapping[str, Any], imu: int = 1) -> tuple[dict[str, float], list[str]]:
    """ArduPilot's calibration parameters for IMU ``imu`` (1..3) and notes for the file."""
    if imu not in (1, 2, 3):
        raise ExportError(f"ArduPilot has IMUs 1 to 3, not {imu}")
    stored = _stored_params(record, "INS_")
    if stored is not None and imu == 1:
        return stored, ["parameters as fitted for this ArduPilot device (stored model)"]
    _units_si(record)
    model, note = _flight_controller_model(record, "ArduPilot")
    convention = ArdupilotConvention(imu - 1)
    params = convention.to_params(_offset_scale_correction(model))
    notes = [note]
    limits = convention.limits()
    for name in [*convention.acc_offs, *convention.acc_scal]:
        lo, hi = limits[name]
        if not lo <= params[name] <= hi:
            notes.append(
                f"WARNING: {name}={_num(params[name])} is outside ArduPilot's range {lo}..{hi}"
            )
    return params, notes


def _offset_scale_correction(model: Mapping[str, Any]) -> Correction:
    """The part of a record an offset-and-scale autopilot holds (accel K, offsets)."""
    _, ka, oa = sensor_model(model, "accelerometer")
    _, _, og = sensor_model(model, "gyroscope")
    return Correction(accel_matrix=ka, accel_offset=oa, gyro_offset=og)


def _header(record: Mapping[str, Any], meta: Mapping[str, Any], notes: list[str]) -> list[str]:
    lines = ["# IMU calibration exported by the calibration station"]
    for key in ("serial", "created_at", "session", "id", "product"):
        if meta.get(key) not in (None, ""):
            lines.append(f"# {key}: {meta[key]}")
    lines += [f"# {line}" for line in outcome_lines(meta)]
    acc = record.get("accelerometer") or {}
    if isinstance(acc, Mapping) and acc.get("residual_rms") is not None:
        lines.append(f"# accelerometer residual rms (full model): {acc['residual_rms']} m/s^2")
    lines += [f"# {n}" for n in notes]
    return lines


def render_ardupilot(
    record: Mapping[str, Any], meta: Mapping[str, Any], *, mavproxy: bool = False, imu: int = 1
) -> str:
    params, notes = ardupilot_params(record, imu)
    lines = _header(record, meta, notes)
    for name, value in params.items():
        lines.append(f"{name:<16} {_num(value)}" if mavproxy else f"{name},{_num(value)}")
    return "\n".join(lines) + "\n"


# -------------------------------------------------------------------- PX4
def px4_params(record: Mapping[str, Any], slot: int = 0) -> tuple[dict[str, float], list[str]]:
    """PX4's calibration parameters for calibration slot ``slot`` (0..3)."""
    if slot not in (0, 1, 2, 3):
        raise ExportError(f"PX4 has calibration slots 0 to 3, not {slot}")
    stored = _stored_params(record, "CAL_")
    if stored is not None and all(
        f"CAL_ACC{slot}_" in k or f"CAL_GYRO{slot}_" in k for k in stored
    ):
        return stored, ["parameters as fitted for this PX4 device (stored model)"]
    _units_si(record)
    model, note = _flight_controller_model(record, "PX4")
    params = Px4Convention(slot).to_params(_offset_scale_correction(model))
    return params, [note]


def render_px4(
    record: Mapping[str, Any], meta: Mapping[str, Any], *, slot: int = 0, vehicle: int = 1
) -> str:
    params, notes = px4_params(record, slot)
    lines = [*_header(record, meta, notes), "#", "# Vehicle-Id Component-Id Name Value Type"]
    for name, value in params.items():
        is_int = name.endswith("_ID") or name.endswith("_PRIO")
        text = str(int(value)) if is_int else _num(value)
        lines.append(f"{vehicle}\t1\t{name}\t{text}\t{6 if is_int else 9}")
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------- imu_tk
def _matrix_text(m: np.ndarray) -> str:
    cells = [[f"{float(v):.10g}" for v in row] for row in np.atleast_2d(m)]
    width = max(len(c) for row in cells for c in row)
    return "\n".join(" ".join(c.rjust(width) for c in row) for row in cells)


def render_imutk(record: Mapping[str, Any], sensor: str = "accelerometer") -> str:
    """imu_tk ``.calib``: T (3×3), blank line, K (3×3), blank line, B (3 rows)."""
    if sensor not in SENSORS:
        raise ExportError(f"unknown sensor {sensor!r}", hint="accelerometer or gyroscope")
    t, k, offset = sensor_model(record, sensor)
    return (
        "\n\n".join([_matrix_text(t), _matrix_text(k), _matrix_text(offset.reshape(3, 1))]) + "\n\n"
    )


def parse_imutk(text: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a ``.calib`` back as imu_tk does (21 whitespace-separated numbers)."""
    values = np.array(text.split(), dtype=float)
    if values.size != 21:
        raise ExportError(f"an imu_tk .calib holds 21 numbers, this one {values.size}")
    return values[:9].reshape(3, 3), values[9:18].reshape(3, 3), values[18:]


# ---------------------------------------------------------------- entry point
def export_calibration(
    stored: Mapping[str, Any],
    fmt: str,
    *,
    sensor: str = "accelerometer",
    imu: int = 1,
) -> Export:
    """Render a stored calibration (``Store.get_calibration`` row with ``record``).

    ``imu`` is ArduPilot's IMU number (1..3) or PX4's slot + 1.
    """
    if fmt not in FORMATS:
        raise ExportError(f"unknown export format {fmt!r}", hint=f"one of {', '.join(FORMATS)}")
    record = stored.get("record")
    if not isinstance(record, Mapping):
        raise ExportError("this calibration holds no record")
    meta = {
        "id": stored.get("id"),
        "serial": stored.get("serial"),
        "created_at": stored.get("created_at"),
        "session": stored.get("session"),
        "product": stored.get("product"),
        "outcome": stored.get("outcome"),
        "pass": stored.get("pass"),
    }
    outcome = meta["outcome"]
    base = safe_filename(f"{stored.get('serial') or 'calibration'}-{stored.get('id', '')}")
    if fmt == "json":
        body_obj: Any = record
        if outcome is not None:  # the header first, then the record unchanged
            header = {"outcome": outcome, "pass": meta["pass"], "notes": outcome_lines(meta)}
            body_obj = {"export": header, **{k: v for k, v in record.items() if k != "export"}}
        body = json.dumps(body_obj, indent=2, sort_keys=False, allow_nan=False) + "\n"
        return Export(body, "application/json", f"{base}.json", outcome)
    if fmt in ("ardupilot", "ardupilot-mavproxy"):
        body = render_ardupilot(record, meta, mavproxy=fmt.endswith("mavproxy"), imu=imu)
        return Export(body, "text/plain; charset=utf-8", f"{base}.parm", outcome)
    if fmt == "px4":
        body = render_px4(record, meta, slot=imu - 1)
        return Export(body, "text/plain; charset=utf-8", f"{base}.params", outcome)
    short = "acc" if sensor == "accelerometer" else "gyro"
    return Export(
        render_imutk(record, sensor), "text/plain; charset=utf-8", f"{base}-{short}.calib", outcome
    )
