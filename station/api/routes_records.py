"""Stored calibrations and their exports; devices and plans; health and metrics."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Path, Query, Request
from fastapi.responses import HTMLResponse, JSONResponse, PlainTextResponse, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from station import __version__
from station.api.catalog import discover_ports, load_device_profiles, load_plans
from station.api.errors import ApiError, responses
from station.api.models import CalibrationOut, CalibrationSummary, DevicesOut, Health, PlanOut
from station.api.services import Services, get_services
from station.exports import export_calibration, safe_filename
from station.reports import certificate_data, render_html, render_pdf
from station.storage import TERMINAL_STATES
from station.thermal_exports import export_thermal_calibration

router = APIRouter()
Svc = Annotated[Services, Depends(get_services)]
CalId = Annotated[int, Path(ge=1, le=2**31 - 1, description="calibration id")]


def _calibration(svc: Services, calibration_id: int) -> dict[str, Any]:
    row = svc.require_store().get_calibration(calibration_id)
    if row is None:
        raise ApiError(
            404,
            "calibration_not_found",
            f"no calibration {calibration_id}",
            hint="list them with GET /api/calibrations?serial=...",
        )
    return row


@router.get(
    "/api/calibrations",
    response_model=list[CalibrationSummary],
    tags=["calibrations"],
    summary="stored calibrations, newest first",
)
def list_calibrations(
    svc: Svc,
    serial: Annotated[str | None, Query(max_length=200)] = None,
    session: Annotated[str | None, Query(max_length=64)] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    outcome: Annotated[
        Literal["verified", "written", "rolled_back", "not_written"] | None,
        Query(description="what reached the device (DESIGN section 7)"),
    ] = None,
    product: Annotated[str | None, Query(max_length=100)] = None,
    station: Annotated[str | None, Query(max_length=200)] = None,
) -> list[dict[str, Any]]:
    """Each row has ``pass`` (the spec verdict) and ``outcome`` (what reached the device)."""
    return svc.require_store().list_calibrations(
        serial or None,
        session_id=session,
        limit=limit,
        outcome=outcome,
        product=product or None,
        station_id=station or None,
    )


@router.get(
    "/api/calibrations/{calibration_id}",
    response_model=CalibrationOut,
    responses=responses(404),
    tags=["calibrations"],
    summary="one stored calibration with its record",
)
def get_calibration(calibration_id: CalId, svc: Svc) -> dict[str, Any]:
    return _calibration(svc, calibration_id)


@router.get(
    "/api/calibrations/{calibration_id}/export",
    response_class=PlainTextResponse,
    responses={200: {"content": {"text/plain": {}, "application/json": {}, "image/svg+xml": {}}}}
    | responses(404, 409, 422),
    tags=["calibrations"],
    summary="the calibration as a file for another tool",
)
def export(
    calibration_id: CalId,
    svc: Svc,
    format: Annotated[
        Literal[
            "json",
            "ardupilot",
            "ardupilot-mavproxy",
            "px4",
            "imutk",
            "thermal-ardupilot",
            "thermal-ardupilot-mavproxy",
            "thermal-px4",
            "thermal-svg",
        ],
        Query(),
    ] = "json",
    sensor: Annotated[Literal["accelerometer", "gyroscope"] | None, Query()] = None,
    imu: Annotated[
        int | None, Query(ge=1, le=3, description="ArduPilot IMU 1..3 / PX4 slot + 1")
    ] = None,
) -> Response:
    """``ardupilot``: Mission Planner ``NAME,VALUE``; ``ardupilot-mavproxy``: ``NAME VALUE``;
    ``px4``: QGroundControl ``.params``; ``imutk``: ``.calib`` of one ``sensor``.
    ``thermal-*`` (records of a thermal session; 409 ``not_thermal`` for others): the
    INS_TCALn_* ``.parm`` (Mission Planner / MAVProxy), the TC_* ``.params``, the SVG plot
    of one ``sensor``'s offset over temperature (default gyroscope)."""
    row = _calibration(svc, calibration_id)
    if format.startswith("thermal-"):
        out = export_thermal_calibration(row, format, sensor=sensor or "gyroscope", imu=imu)
    else:
        out = export_calibration(row, format, sensor=sensor or "accelerometer", imu=imu or 1)
    headers = {"Content-Disposition": f'attachment; filename="{out.filename}"'}
    if out.outcome:
        headers["X-Calibration-Outcome"] = out.outcome
    return Response(out.content, media_type=out.media_type, headers=headers)


@router.get(
    "/api/calibrations/{calibration_id}/report",
    response_class=HTMLResponse,
    responses={200: {"content": {"text/html": {}, "application/pdf": {}}}} | responses(404),
    tags=["calibrations"],
    summary="the unit's calibration certificate (printable HTML, or PDF)",
)
def report(
    calibration_id: CalId,
    svc: Svc,
    format: Annotated[Literal["html", "pdf"], Query()] = "html",
) -> Response:
    """Serial, product, station, operator, firmware, software version, recording
    SHA-256, parameters ± 1σ, the product's checks with both limits, the outcome,
    residual plots and the date. ``format=pdf`` for the PDF (reportlab)."""
    data = certificate_data(
        svc.require_store(), calibration_id, products_dir=svc.settings.configs_dir / "products"
    )
    headers = {"X-Calibration-Outcome": str(data["outcome"])}
    if format == "pdf":
        name = safe_filename(f"certificate-{data['serial'] or 'unit'}-{calibration_id}")
        headers["Content-Disposition"] = f'inline; filename="{name}.pdf"'
        return Response(render_pdf(data), media_type="application/pdf", headers=headers)
    return HTMLResponse(render_html(data), headers=headers)


@router.get("/api/devices", response_model=DevicesOut, tags=["devices"])
def devices(svc: Svc) -> dict[str, Any]:
    """Configured device profiles (configs/devices) and discovered ports."""
    profiles = load_device_profiles(svc.settings.devices_dir)
    return {"profiles": list(profiles.values()), "ports": discover_ports()}


@router.get("/api/plans", response_model=list[PlanOut], tags=["devices"])
def plans(svc: Svc) -> list[dict[str, Any]]:
    """Pose plans (configs/plans)."""
    return load_plans(svc.settings.plans_dir)


@router.get(
    "/healthz",
    response_model=Health,
    responses={503: {"model": Health, "description": "database unreachable"}},
    tags=["service"],
)
def healthz(svc: Svc) -> JSONResponse:
    """Liveness, and whether the database answers."""
    db = svc.store is not None and svc.store.ping()
    try:
        live = sum(1 for s in svc.live_snapshots() if s.get("state") not in TERMINAL_STATES)
    except Exception:
        live = 0
    body = Health(
        status="ok" if db else "degraded",
        database=db,
        sessions_engine=svc.has_manager,
        version=__version__,
        station_id=svc.settings.station_id,
        live_sessions=live,
    )
    return JSONResponse(body.model_dump(), status_code=200 if db else 503)


@router.get(
    "/metrics",
    response_class=PlainTextResponse,
    responses={200: {"content": {"text/plain": {}}}},
    tags=["service"],
)
def metrics(request: Request) -> Response:
    """Prometheus text exposition."""
    metrics = request.app.state.metrics
    metrics.refresh()
    return Response(generate_latest(metrics.registry), media_type=CONTENT_TYPE_LATEST)
