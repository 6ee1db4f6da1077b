"""What a unit's calibration certificate states, gathered from the store.

``certificate_data(store, calibration_id, products_dir=...)`` → a plain dict
(serial, product, station, operator, firmware, software version, recording
checksum, parameters ± 1σ, checks, outcome, date, plot series) that the HTML
and PDF renderers lay out; nothing here draws.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from station.errors import StationError
from station.exports import OUTCOME_TEXT
from station.products import ProductError, load_products, verdict
from station.storage.values import GROUPS


class ReportError(StationError):
    code = "report_unavailable"


class CalibrationNotFound(ReportError):
    code = "calibration_not_found"


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str | None:
    """Hex SHA-256 of a file (None when it is not there)."""
    p = Path(path)
    if not p.is_file():
        return None
    digest = hashlib.sha256()
    with p.open("rb") as fh:
        while block := fh.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def _parameters(record: Mapping[str, Any]) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    for sensor, groups in GROUPS.items():
        section = record.get(sensor)
        if not isinstance(section, Mapping):
            continue
        std = section.get("std") if isinstance(section.get("std"), Mapping) else {}
        marks = section.get("held") if isinstance(section.get("held"), Mapping) else {}
        for group, names in groups:
            values = section.get(group) or []
            sigmas = std.get(group) or []
            held = marks.get(group) if isinstance(marks.get(group), Mapping) else {}
            for i, name in enumerate(names):
                rows.append(
                    {
                        "sensor": sensor,
                        "group": group,
                        "name": name,
                        "key": f"{sensor}.{group}.{name}",
                        "value": values[i] if i < len(values) else None,
                        "std": sigmas[i] if i < len(sigmas) else None,
                        # held, not measured (no 1σ): the reason, else None
                        "held": ((held.get(name) or {}).get("why") or "not fitted")
                        if name in held
                        else None,
                    }
                )
    return rows


def _review_checks(record: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The session's own review checks (profile limits), in the product-check shape."""
    review = record.get("review") if isinstance(record.get("review"), Mapping) else {}
    out = []
    for c in review.get("checks") or []:
        if not isinstance(c, Mapping):
            continue
        out.append(
            {
                "name": str(c.get("name", "")),
                "key": c.get("key"),
                "value": c.get("value"),
                "low": c.get("low"),
                "high": c.get("high", c.get("limit")),
                "unit": c.get("unit", ""),
                "pass": bool(c.get("pass")),
            }
        )
    return out


def _plots(record: Mapping[str, Any]) -> dict[str, Any]:
    poses = [p for p in record.get("poses") or [] if isinstance(p, Mapping)]
    motions = [m for m in record.get("motions") or [] if isinstance(m, Mapping)]
    return {
        "accel_before": [p.get("accel_residual_rms_before") for p in poses],
        "accel_after": [p.get("accel_residual_rms_after") for p in poses],
        "gyro": [m.get("gyro_residual_rad") for m in motions],
    }


def certificate_data(
    store: Any, calibration_id: int, *, products_dir: str | Path | None = None
) -> dict[str, Any]:
    """Everything a certificate shows for stored calibration ``calibration_id``.

    Checks: the product's (``station.products.evaluate``) when the row names a
    known product, else the session's review checks. Raises CalibrationNotFound.
    """
    from station import __version__

    row = store.get_calibration(calibration_id)
    if row is None:
        raise CalibrationNotFound(
            f"no calibration {calibration_id}", hint="list them with GET /api/calibrations"
        )
    record = row.get("record") or {}
    meta = record.get("session") if isinstance(record.get("session"), Mapping) else {}
    session = store.get_session(row["session"]) if row.get("session") else None
    session = session or {}
    device = store.get_device(row["device_id"]) if row.get("device_id") else None
    device = device or {}
    recording = record.get("recording") if isinstance(record.get("recording"), Mapping) else {}
    rec_path = recording.get("path") or session.get("recording_path") or ""
    checksum = sha256_file(rec_path) if rec_path else None

    product_name = row.get("product") or ""
    checks: list[dict[str, Any]]
    check_source = "review"
    product_info: dict[str, Any] | None = None
    try:
        products = load_products(products_dir) if product_name else {}
    except ProductError:
        products = {}
    if product_name and product_name in products:
        v = verdict(products[product_name], record)
        checks, check_source = v["checks"], "product"
        product_info = {"name": product_name, "description": products[product_name].description}
        passed = v["pass"]
    else:
        checks = _review_checks(record)
        passed = row.get("pass")
    outcome = row.get("outcome") or "not_written"
    sensor = record.get("sensor") if isinstance(record.get("sensor"), Mapping) else {}
    return {
        "id": row["id"],
        "serial": row.get("serial") or "",
        "product": product_name,
        "product_info": product_info,
        "station": row.get("station_id")
        or session.get("station_id")
        or meta.get("station_id")
        or "",
        "operator": session.get("operator") or meta.get("operator") or "",
        "firmware": device.get("firmware") or "",
        "device": {
            "kind": device.get("kind") or "",
            "unique_id": device.get("unique_id") or "",
            "name": device.get("name") or "",
            "string": session.get("device_string") or meta.get("device") or "",
        },
        "imu": row.get("imu", sensor.get("instance")),
        "software_version": row.get("software_version") or "",
        "report_software_version": __version__,
        "session": row.get("session"),
        "recording": {"path": str(rec_path), "sha256": checksum},
        "date": row.get("created_at"),
        "generated_at": datetime.now(UTC).isoformat(timespec="seconds"),
        "outcome": outcome,
        "outcome_text": OUTCOME_TEXT.get(outcome, outcome),
        "verified": outcome == "verified",
        "pass": passed,
        "check_source": check_source,
        "checks": checks,
        "parameters": _parameters(record),
        "residuals": {
            "accelerometer": (record.get("accelerometer") or {}).get("residual_rms"),
            "gyroscope": (record.get("gyroscope") or {}).get("residual_rms"),
        },
        "model": {
            "samples": record.get("samples"),
            "rate_hz": record.get("rate_hz"),
            "static_intervals": record.get("static_intervals"),
            "gravity": record.get("gravity"),
            "units": record.get("units") or {},
        },
        "plots": _plots(record),
    }


def fmt(value: Any, digits: int = 6) -> str:
    """A number as the certificate prints it (``—`` for none)."""
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, float)):
        return f"{float(value):.{digits}g}"
    return str(value)
