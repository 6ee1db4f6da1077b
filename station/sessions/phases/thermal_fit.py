"""Thermal fit: per IMU, the offset polynomials over temperature from the still runs of the
ramp, the parameters the device's firmware takes, the review and the stored record.

Each stream's recording is cut at the still runs the collect phase kept (trimmed
by the detector's window at both ends), labelled by pose
(:func:`~station.calibration.thermal.segments_from_intervals`) and fitted
(:func:`~station.calibration.thermal.fit_thermal_imus`: one call for all streams, the
drift intensity pooled over the IMUs of one kind; 1σ bands and the plot arrays in
each record). The parameters come from :func:`drivers.thermal_convention.thermal_params` for
the firmware the driver names (``Driver.thermal_firmware``), each with its old value
read from the device and its valid range, in write order (ENABLE last); the review
checks the span, the bins, the still fraction and the parameters
(:func:`~drivers.thermal_convention.check_thermal_params`), and carries the firmware's
order statement and the offsets to redo (:func:`~drivers.thermal_convention.offsets_after_thermal`).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np

from drivers.errors import DriverError
from drivers.thermal_convention import (
    ThermalParamError,
    check_thermal_params,
    offsets_after_thermal,
    order_statement,
    thermal_param_ranges,
    thermal_params,
)
from station.calibration.thermal import ThermalOptions, fit_thermal_imus, segments_from_intervals
from station.sessions.failures import Failure
from station.sessions.phases.fit import load_stream_recording, publish_fit
from station.sessions.review_checks import session_review
from station.targets import ParamChange, WritePlan

if TYPE_CHECKING:
    from station.sessions.session import Session
    from station.sessions.stream import SensorStream

#: the bins must be this full (chamber) for the review to pass (thermal_progress's "ready")
BINS_NEEDED = 0.9


def run(s: Session) -> None:
    s.set_state("fitting", "ramp done" if not s.finish_requested.is_set() else "finish requested")
    s.set_prompt("Fitting the thermal calibration…", None)
    n = len(s.streams)
    keys = _stream_keys(s.streams)
    loaded = {k: _load_stream(s, stream) for k, stream in zip(keys, s.streams, strict=True)}
    t0 = time.monotonic()
    # one ramp, several IMUs (a board's, a fixture's units): the drift intensity of each
    # sensor type is pooled over the IMUs of one kind (station.calibration.thermal_noise)
    fits = fit_thermal_imus(
        {k: segs for k, (_, _, _, segs) in loaded.items()},
        options=thermal_options(s),
    )
    fit_s = (time.monotonic() - t0) / max(n, 1)
    s.check_cancel()
    for i, (k, stream) in enumerate(zip(keys, s.streams, strict=True)):
        _publish_stream(s, stream, loaded[k], fits[k], fit_s)
        with s.lock:
            s.progress["fit"] = round((i + 1) / n, 3)
    review = session_review(s.streams, [])
    review["kind"] = "thermal"
    review["profile"] = {"name": s.cfg.profile, "limits": dict(s.cfg.limits)}
    review["firmware_overrides"] = []
    review["thermal"] = _session_thermal(s)
    publish_fit(s, _session_record(s, review), review, None)


def thermal_options(s: Session) -> ThermalOptions:
    """The fit's options: the plan's block length; the product's drift spec, if any, as
    the floor of the drift intensity (one ramp tells a slow drift poorly)."""
    walk = getattr(s.cfg.product, "thermal_drift_walk", None) or None
    return ThermalOptions(bin_s=s.plan.thermal.bin_s, drift_walk=walk)


def _stream_keys(streams: list[SensorStream]) -> list[str]:
    """One name per stream for the fit (its label, numbered where labels repeat)."""
    labels = [st.label for st in streams]
    return [
        lb if labels.count(lb) == 1 else f"{lb} (stream {i + 1})" for i, lb in enumerate(labels)
    ]


def _load_stream(s: Session, stream: SensorStream) -> tuple[Any, list, tuple, list]:
    """(recording, gaps closed, (starts, ends) of the still runs, still segments)."""
    path = stream.recording_path
    if path is None:
        raise Failure("no_recording", "the session has no recording to fit")
    breaks = list(s.link.breaks) if s.link is not None else []
    rec, closed = load_stream_recording(path, [b[0] for b in breaks])
    if rec.temp is None:
        raise Failure(
            "no_temperature",
            f"the recording of {stream.label} holds no temperature",
            "a temperature calibration needs a device that sends the IMU temperature",
        )
    starts, ends = _intervals(rec.t, stream, closed)
    if not len(starts):
        raise Failure(
            "thermal_no_still",
            f"{stream.label} was never still long enough during the ramp",
            "rest the device on a firm, vibration-free base and start a new session",
        )
    segs = segments_from_intervals(
        rec.t, rec.accel, rec.gyro, rec.temp, starts, ends, pose_tolerance_deg=10.0
    )
    return rec, closed, (starts, ends), segs


def _publish_stream(
    s: Session, stream: SensorStream, loaded: tuple[Any, list, tuple, list], fit: Any, fit_s: float
) -> None:
    """The stream's thermal record, write plan and review from its fit."""
    rec, closed, (starts, _), segs = loaded
    path = stream.recording_path
    thermal = fit.to_record()
    progress = (s.progress.get("thermal") or {}).get("imus") or [{}] * (stream.instance + 1)
    firmware = _firmware(s, stream)
    plan, params, problems = _write_plan(s, stream, thermal, firmware)
    stream.thermal_fit = fit
    stream.write_plan = plan
    record: dict[str, Any] = {
        "schema": "station.calibration/1",
        "model": "tedaldi",
        "kind": "thermal",
        "gravity": s.cfg.gravity,
        "samples": int(rec.t.shape[0]),
        "rate_hz": stream.rate,
        "static_intervals": len(segs),
        # a thermal session measures offsets over temperature, not the section-3 intrinsics
        "accelerometer": None,
        "gyroscope": None,
        "thermal": thermal,
        "sensor": stream.sensor(),
        "recording": {
            "path": str(path),
            "samples": int(rec.t.shape[0]),
            "warnings": list(rec.warnings),
            "breaks": closed,
            "still_runs": len(starts),
        },
        "session": {
            "id": s.id,
            "device": s.cfg.device,
            "profile": s.cfg.profile,
            "serial": s.cfg.serial,
            "operator": s.cfg.operator,
            "station_id": s.cfg.station_id,
            "plan": s.plan.name,
            "thermal_plan": s.plan.as_dict().get("thermal"),
            "warmup": stream.warmup_info,
            "progress": next((p for p in progress if p.get("instance") == stream.instance), None),
        },
        "target": {
            "convention": None if plan is None else plan.convention,
            "thermal_firmware": firmware,
        },
        "params": params,
        "fit_wall_s": round(fit_s, 4),
    }
    stream.record = record
    stream.review = _stream_review(s, stream, thermal, plan, firmware, problems)


def _intervals(
    t: np.ndarray, stream: SensorStream, closed: list[dict[str, Any]] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Sample index ranges of the kept still runs, trimmed by the detector's window.

    ``closed``: the gaps :func:`load_stream_recording` closed (reconnects, a resume
    whose device clock went on): the samples after each were moved back to one step
    after it, so the run times (device clock as streamed) after it move back too."""
    runs = np.asarray(stream.thermal_runs, float).reshape(-1, 2).copy()
    if not runs.size:
        return np.empty(0, int), np.empty(0, int)
    if closed and t.size > 2:
        dt = np.diff(t)
        step = float(np.median(dt[dt > 0])) if np.any(dt > 0) else 0.0
        streamed = runs.copy()
        for gap in closed:  # its "t" is rounded: half a step keeps a run ending there before
            runs[streamed > gap["t"] + 0.5 * step] -= gap["gap_s"] - step
    trim = stream.window / max(stream.rate, 1e-9)
    a = np.searchsorted(t, runs[:, 0] + trim, side="left")
    b = np.searchsorted(t, runs[:, 1] - trim, side="right")
    keep = b - a >= max(10, int(stream.rate))  # at least a second of samples
    return a[keep], b[keep]


def _firmware(s: Session, stream: SensorStream) -> str | None:
    if s.driver is None:
        return None
    try:
        return s.driver.thermal_firmware(stream.instance)
    except DriverError:
        return None


def _write_plan(
    s: Session, stream: SensorStream, thermal: dict[str, Any], firmware: str | None
) -> tuple[WritePlan | None, dict[str, float], list[str]]:
    """The thermal parameters of this IMU with their old values; problems found."""
    if firmware is None:
        return None, {}, []
    ids = {"accel": stream.imu.accel_id or 0, "gyro": stream.imu.gyro_id or 0}
    try:
        params = thermal_params(
            thermal, firmware, stream.instance, ids if firmware == "px4" else None
        )
    except ThermalParamError as exc:
        return None, {}, [exc.message]
    problems = check_thermal_params(firmware, params)
    ranges = thermal_param_ranges(firmware, list(params))
    assert s.driver is not None
    changes = [
        ParamChange(name, float(s.driver.get_param(name)), float(value), range=ranges.get(name))
        for name, value in params.items()
    ]
    reboot = bool(getattr(stream.convention, "reboot_required", False)) and firmware == "ardupilot"
    return WritePlan(f"{firmware}-thermal", changes, reboot), params, problems


def _stream_review(
    s: Session,
    stream: SensorStream,
    thermal: dict[str, Any],
    plan: WritePlan | None,
    firmware: str | None,
    problems: list[str],
) -> dict[str, Any]:
    tp = s.plan.thermal
    prog = next(
        (
            p
            for p in ((s.progress.get("thermal") or {}).get("imus") or [])
            if p.get("instance") == stream.instance
        ),
        {},
    )
    top = s.progress.get("thermal") or {}
    span = float(thermal["temperature"]["span"])
    checks = [
        _check("thermal_span_c", span, tp.min_span_c, span >= tp.min_span_c, "low"),
        _check(
            "thermal_params",
            len(problems),
            0,
            not problems,
            "high",
            problems=problems,
        ),
    ]
    if tp.mode == "chamber" and top.get("bins_total"):
        frac = float(top.get("bins_filled", 0)) / float(top["bins_total"])
        checks.insert(
            1, _check("thermal_bins", round(frac, 4), BINS_NEEDED, frac >= BINS_NEEDED, "low")
        )
    warnings = [f["message"] for f in thermal.get("flags", []) if f.get("message")]
    still = top.get("still_fraction")
    if still is not None and still < tp.still_fraction_min:
        warnings.append(
            f"the device was still {100 * still:.0f} % of the time (plan: at least "
            f"{100 * tp.still_fraction_min:.0f} %): knocks and handling cost samples"
        )
    acc, gyr = thermal["accelerometer"], thermal["gyroscope"]
    return {
        "pass": all(c["pass"] for c in checks),
        "checks": checks,
        "params": [] if plan is None else [c.as_dict() for c in plan.changes],
        "writable": plan is not None,
        "reboot_required": bool(plan and plan.reboot_required),
        "flags": thermal.get("flags", []),
        "warnings": warnings,
        "thermal": {
            "firmware": firmware,
            "temperature": thermal["temperature"],
            "progress": prog,
            "accelerometer": {k: acc[k] for k in ("coefficients", "std", "residual_rms", "scale_tc_per_c")},
            "gyroscope": {k: gyr[k] for k in ("coefficients", "std", "residual_rms")},
        },
    }  # fmt: skip


def _check(
    name: str, value: float, limit: float, ok: bool, side: str, **extra: Any
) -> dict[str, Any]:
    return {"name": name, "value": value, "limit": limit, "pass": bool(ok), "side": side, **extra}


def _session_thermal(s: Session) -> dict[str, Any]:
    """The firmware's order statement and, per IMU, the offsets to redo after writing."""
    out: dict[str, Any] = {"firmware": None, "order": None, "redo": []}
    for st in s.streams:
        fw = (st.record or {}).get("target", {}).get("thermal_firmware")
        if fw is None or st.thermal_fit is None:
            continue
        out["firmware"] = fw
        out["order"] = order_statement(fw)
        params = (st.record or {}).get("params") or {}
        fit = st.thermal_fit
        t_cal = float(fit.t_center)
        n_or_slot = st.instance + 1 if fw == "ardupilot" else st.instance
        gyro_offset = fit.offset("gyroscope", np.array([t_cal]))[0]  # absolute: c0 is known
        try:
            gyro = offsets_after_thermal(fw, params, n_or_slot, "gyroscope", gyro_offset, t_cal)
        except (ThermalParamError, KeyError) as exc:
            gyro = {"error": str(exc)}
        out["redo"].append(
            {
                "instance": st.instance,
                "label": st.label,
                "gyroscope": {**gyro, "t_cal": t_cal},
                "accelerometer": {
                    "t_cal": t_cal,
                    "text": (
                        "keep INS_ACCn offsets and set INS_ACCn_CALTEMP to the temperature "
                        "they were measured at (or redo the accel calibration after enabling)"
                        if fw == "ardupilot"
                        else "redo the multi-position (six-point) calibration with TC_* "
                        "enabled: CAL_ACCn offsets = multi-position offset − TC(T_cal)"
                    ),
                },
            }
        )
    return out


def _session_record(s: Session, review: dict[str, Any]) -> dict[str, Any]:
    """The result: the first IMU's record, every IMU's, and the union of the params."""
    first = s.streams[0]
    record = dict(first.record or {})
    params: dict[str, float] = {}
    for st in s.streams:
        params.update((st.record or {}).get("params") or {})
    record["params"] = params
    record["review"] = review
    record["imus"] = [
        {
            "sensor": st.sensor(),
            "thermal": (st.record or {}).get("thermal"),
            "params": (st.record or {}).get("params"),
            "target": (st.record or {}).get("target"),
            "review": st.review,
            "recording": (st.record or {}).get("recording"),
        }
        for st in s.streams
    ]
    return record
