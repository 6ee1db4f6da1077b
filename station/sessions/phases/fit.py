"""Fit: each stream's recording fitted on its own (full model and the model its target stores),
its write plan read from the device, its review checks; then the session's union."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np

from station import stored_projection
from station.recordings.temperature import temperature_summary
from station.sessions.failures import Failure
from station.sessions.phases import warmup
from station.sessions.review_checks import (
    agreement_checks,
    session_review,
    stream_review,
    with_product,
)
from station.targets import build_write_plan, fit_models

if TYPE_CHECKING:
    from station.sessions.session import Session
    from station.sessions.stream import SensorStream


#: the raw gyro unit of every driver's samples: rad/s (drivers/units.py)
GYRO_NOMINAL_SCALE = 1.0


def run(s: Session) -> None:
    s.set_state("fitting", "poses done" if not s.finish_requested.is_set() else "finish requested")
    s.set_prompt("Fitting the calibration…", None)
    n = len(s.streams)
    for i, stream in enumerate(s.streams):
        _fit_stream(s, stream, i, n)
    agreement = agreement_checks(s.streams, s.cfg.limits, s.info)
    review = with_product(session_review(s.streams, agreement), _product_verdict(s))
    review["profile"] = {"name": s.cfg.profile, "limits": dict(s.cfg.limits)}
    # what the firmware will do with the values (re-learn, overwrite, bypass), and how to
    # keep them: the operator reads it before confirming the write
    overrides: list[dict[str, Any]] = []
    if s.driver is not None:
        try:
            overrides = list(s.driver.firmware_overrides())
        except Exception as exc:  # the device could not say: the review says so
            overrides = [
                {"param": None, "value": None, "effect": f"not known: {exc}", "keep": None}
            ]
    review["firmware_overrides"] = overrides
    product = review["product"]["product"] if review.get("product") else None
    publish_fit(s, _session_record(s, review), review, product)


def publish_fit(
    s: Session, record: dict[str, Any], review: dict[str, Any], product: str | None
) -> None:
    """The fit's end, for every kind of fit: the session's record and review, one stored
    calibration per IMU (now, or when the database is back), then the ``fitted`` notice."""
    with s.lock:
        s.record = record
        s.review = review
        s.progress["fit"] = 1.0
    for stream in s.streams:
        rec = dict(stream.record or {})
        rec["review"] = stream.review
        if product is not None:
            rec["product"] = product

        def saved(cid: Any, stream: Any = stream) -> None:  # now, or when the database is back
            stream.calibration_id = cid

        s.store_call(
            "save_calibration",
            s.id,
            s.cfg.serial,
            rec,
            passed=bool(review["pass"]),
            product=product,
            on_result=saved,
        )
    with s.lock:
        s.calibration_ids = [st.calibration_id for st in s.streams if st.calibration_id]
        s.calibration_id = s.streams[0].calibration_id
    s.notify("fitted", {"pass": review["pass"], "calibration_ids": s.calibration_ids})


def _fit_stream(s: Session, stream: SensorStream, i: int, n: int) -> None:
    from station.calibration import FitOptions, calibrate

    path = stream.recording_path
    if path is None:
        raise Failure("no_recording", "the session has no recording to fit")
    breaks = list(s.link.breaks) if s.link is not None else []
    rec, closed = load_stream_recording(path, [b[0] for b in breaks])
    accel_model, gyro_model = fit_models(stream.convention)
    full_accel = s.plan.accel_model  # what the poses can determine
    if full_accel == "scale_bias":
        accel_model = "scale_bias"
    init_s = s.plan.warmup_s
    det_cfg = warmup.detector_config(s)

    def progress(stage: str, fraction: float) -> None:
        s.check_cancel()
        with s.lock:
            s.progress["fit"] = round((i + float(fraction)) / n, 3)

    def fit(accel: str, gyro: str) -> dict[str, Any]:
        return calibrate(
            rec.t,
            rec.accel,
            rec.gyro,
            gravity=s.cfg.gravity,
            init_s=init_s,
            options=FitOptions(
                accel_model=accel,
                gyro_model=gyro,
                detector=det_cfg,
                gyro_bias=s.cfg.gyro_bias,
                # drivers hand the gyro in rad/s (drivers/units.py): motions that cannot
                # determine its scale (a face plan's 180° turns) fit the bias at scale 1
                gyro_nominal_scale=GYRO_NOMINAL_SCALE,
            ),
            progress=progress,
        ).to_record()

    t0 = time.monotonic()
    full = fit(full_accel, "full")
    # the values to write: the full fit projected onto what the device stores, or a
    # refit of that model (policy and reasoning: station.stored_projection)
    stored, how = stored_projection.stored_values(
        full,
        _stored_parts(stream.convention, (accel_model, gyro_model), full_accel),
        s.cfg.stored_values,
        lambda: fit(accel_model, gyro_model),
        t=rec.t, accel=rec.accel, gyro=rec.gyro, gravity=s.cfg.gravity,
    )  # fmt: skip
    fit_s = time.monotonic() - t0
    s.check_cancel()
    plan = None
    if stream.convention is not None:
        assert s.driver is not None
        plan = build_write_plan(stream.convention, stored, s.driver.get_param)
    stream.write_plan = plan
    stream.stored = stored
    stream.accel_model, stream.gyro_model = accel_model, gyro_model
    record = dict(full)
    record["sensor"] = stream.sensor()
    record["recording"] = {
        "path": str(path),
        "samples": int(rec.t.shape[0]),
        "init_s": init_s,
        "warnings": list(rec.warnings),
        "breaks": closed,
        "clock": (getattr(s.info, "details", None) or {}).get("clock"),
        "temperature": temperature_summary(rec.temp),  # °C stats of the samples fitted
    }
    record["session"] = {
        "id": s.id,
        "device": s.cfg.device,
        "profile": s.cfg.profile,
        "product": getattr(s.cfg.product, "name", None),
        "serial": s.cfg.serial,
        "operator": s.cfg.operator,
        "station_id": s.cfg.station_id,
        "plan": s.plan.name,
        "gyro_bias": s.cfg.gyro_bias,
        "poses": len(stream.poses),
        "warmup": stream.warmup_info,
        "run": s.cfg.run_id,
        "slot": s.cfg.slot,
    }
    record["target"] = {
        "convention": None if stream.convention is None else stream.convention.name,
        "accel_model": accel_model,
        "gyro_model": gyro_model,
        "stored_values": how,
        "stored_model": {
            "accelerometer": _sensor_part(stored["accelerometer"]),
            "gyroscope": _sensor_part(stored["gyroscope"]),
        },
    }
    record["params"] = {} if plan is None else plan.params()
    record["fit_wall_s"] = round(fit_s, 4)
    stream.record = record
    stream.review = stream_review(stream, full, stored, plan, s.cfg.limits, s.cfg.product)
    stream.review["stored_values"] = how


def _stored_parts(convention: Any, fit_parts: tuple[str, str], full_accel: str) -> tuple[str, str]:
    """The (accel, gyro) model parts the device stores; ``full`` where the full fit is
    already what is stored (no target, a full-model target, a face-only plan's full fit)."""
    if convention is None or fit_parts == (full_accel, "full"):
        return "full", "full"
    accel = "full" if fit_parts[0] == "full" else convention.accel_model
    return accel, "full" if fit_parts[1] == "full" else convention.gyro_model


def _product_verdict(s: Session) -> dict[str, Any] | None:
    """The product spec's verdict on every IMU's record: the product named by the request
    or the profile, else the one matching the device's kind (the same whatever way the
    device was named)."""
    from station import products

    name = getattr(s.cfg.product, "name", None)
    kind = getattr(s.info, "kind", None)
    records = [st.record for st in s.streams if st.record is not None]
    return products.product_review(records, requested=name, device_kind=kind)


def load_stream_recording(path: Any, breaks_t: list[float]) -> tuple[Any, list[dict[str, Any]]]:
    """A stream's recording, validated, with each reconnect gap closed.

    ``breaks_t``: device times (s) of the last sample before each reconnect. The gap
    after it is a gap between poses, not lost samples: the later samples are moved
    back to one nominal step after it (the still intervals on either side stay
    apart because the moving variance sees the jump, and the motion across the
    gap — unobserved — is left to the gyro fit's outlier test). Returns the
    validated recording and ``[{"t", "gap_s"}]`` of the gaps closed.
    """
    from station.recordings.imurec import read_imurec
    from station.recordings.validation import preprocess

    try:
        data = read_imurec(path)
    except OSError as exc:  # deleted, unmounted or unreadable since it was written
        raise Failure(
            "recording_failed",
            f"cannot read the session recording {path}: {exc.strerror or exc}",
            "check the data folder (space, permissions, a removed disk); what was recorded "
            "stays wherever it was written",
        ) from None
    rows = data.rows
    t = rows[:, 0].copy()
    closed: list[dict[str, Any]] = []
    if breaks_t and t.size > 2:
        dt = np.diff(t)
        step = float(np.median(dt[dt > 0])) if np.any(dt > 0) else 0.0
        for tb in breaks_t:
            i = int(np.searchsorted(t, tb + 0.5 * step, side="right")) - 1  # tb is a stamp of t
            if 0 <= i < t.size - 1 and step > 0 and t[i + 1] - t[i] > 3 * step:
                gap = float(t[i + 1] - t[i])
                t[i + 1 :] -= gap - step
                closed.append({"t": round(float(tb), 4), "gap_s": round(gap, 4)})
    temp = rows[:, 7] if rows.shape[1] > 7 and np.isfinite(rows[:, 7]).any() else None
    prep = preprocess(t, rows[:, 1:4], rows[:, 4:7], temp)
    return prep, closed


def _session_record(s: Session, review: dict[str, Any]) -> dict[str, Any]:
    """The result: the first IMU's record (DESIGN section 3), every IMU's, and the union of
    the params to write (DESIGN section 9)."""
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
            "accelerometer": (st.record or {}).get("accelerometer"),
            "gyroscope": (st.record or {}).get("gyroscope"),
            "params": (st.record or {}).get("params"),
            "target": (st.record or {}).get("target"),
            "review": st.review,
            "recording": (st.record or {}).get("recording"),
        }
        for st in s.streams
    ]
    return record


def _sensor_part(sensor: dict[str, Any]) -> dict[str, Any]:
    keys = ("misalignment", "scale", "bias", "matrix", "offset", "std", "residual_rms")
    return {k: sensor[k] for k in keys if k in sensor}
