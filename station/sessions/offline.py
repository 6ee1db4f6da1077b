"""Fit a session's recording offline (what an interrupted or failed session collected)."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def fit_recording(path: Path, gravity: float) -> dict[str, Any]:
    """The calibration record of a session recording (the full model), as the session's
    own fit would make it: the initial period from the recording's header. A recording
    with a long gap (a reconnect the session did not live to close) keeps its longest
    gap-free part, with a warning in the record."""
    from station.calibration import calibrate
    from station.recordings import load_recording
    from station.recordings.errors import LongGap
    from station.recordings.validation import ValidationPolicy

    try:
        rec = load_recording(path)
    except LongGap:
        rec = load_recording(path, policy=ValidationPolicy(long_gap="longest"))
    init_s = float((rec.metadata or {}).get("init_s") or 30.0)
    g = float((rec.metadata or {}).get("gravity") or gravity)
    record = calibrate(rec.t, rec.accel, rec.gyro, gravity=g, init_s=init_s).to_record()
    record["recording"] = {
        "path": str(path),
        "samples": len(rec),
        "init_s": init_s,
        "warnings": list(rec.warnings),
    }
    return record
