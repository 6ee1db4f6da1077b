"""Error bodies of the HTTP API: ``{"error": {"code", "message", "hint"}}``.

Every typed error of the station, the drivers and the engine maps to a status
by its ``code`` (or its class, for codes not listed): 404 unknown id, 409
wrong state, 422 bad request, 503 device or database trouble. Nothing leaves
the API as a bare traceback.
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from starlette.exceptions import HTTPException as StarletteHTTPException

from drivers.errors import DriverError
from station.calibration.errors import CalibrationError
from station.errors import StationError

log = logging.getLogger("station.api")

#: error code → HTTP status
STATUS_BY_CODE: dict[str, int] = {
    "session_not_found": 404,
    "run_not_found": 404,
    "not_found": 404,
    "calibration_not_found": 404,
    "recording_not_found": 404,
    "invalid_state": 409,
    "device_busy": 409,
    "no_result": 409,
    "review_failed": 409,
    "unsupported": 409,
    "not_thermal": 409,
    "confirm_required": 422,
    "bad_request": 422,
    "bad_input": 422,
    "bad_plan": 422,
    "unknown_plan": 422,
    "unknown_profile": 422,
    "bad_device_string": 422,
    "export_unavailable": 422,
    "storage_error": 503,
    "sessions_unavailable": 503,
}

_HTTP_CODES = {
    400: "bad_request",
    401: "unauthorized",
    403: "forbidden",
    404: "not_found",
    405: "method_not_allowed",
    406: "not_acceptable",
    409: "conflict",
    413: "request_too_large",
    415: "unsupported_media_type",
    421: "misdirected_request",
    422: "bad_request",
    503: "unavailable",
}


class ErrorDetail(BaseModel):
    code: str
    message: str
    hint: str | None = None


class ErrorBody(BaseModel):
    """The body of every error answer."""

    error: ErrorDetail


class ApiError(StationError):
    """An error raised by the API layer itself, with its status."""

    def __init__(self, status: int, code: str, message: str, *, hint: str | None = None) -> None:
        super().__init__(message, hint=hint)
        self.status = status
        self.code = code


def error_body(code: str, message: str, hint: str | None = None, **extra: Any) -> dict[str, Any]:
    return {"error": {"code": code, "message": message, "hint": hint, **extra}}


def error_response(
    status: int,
    code: str,
    message: str,
    hint: str | None = None,
    headers: dict[str, str] | None = None,
) -> JSONResponse:
    return JSONResponse(error_body(code, message, hint), status_code=status, headers=headers)


def status_for(exc: Exception) -> int:
    """The HTTP status of a typed error."""
    status = getattr(exc, "status", None) or getattr(exc, "http_status", None)
    if isinstance(status, int) and 400 <= status < 600:
        return status
    code = getattr(exc, "code", "")
    if code in STATUS_BY_CODE:
        return STATUS_BY_CODE[code]
    name = type(exc).__name__
    if name.endswith("NotFound"):
        return 404
    if "State" in name or "Busy" in name:
        return 409
    if isinstance(exc, DriverError):
        return 503  # the device: unplugged, not answering, refusing
    if isinstance(exc, CalibrationError):
        return 422  # the data cannot give a fit
    return 422


def _typed_error(request: Request, exc: Exception) -> JSONResponse:
    status = status_for(exc)
    code = getattr(exc, "code", "error")
    message = getattr(exc, "message", str(exc))
    if code == "recording_not_found" and _live_session(request) is not None:
        # the session exists and is live: its recording starts once the device streams
        sid = request.path_params.get("session_id", "")
        return error_response(
            409,
            "recording_not_started",
            f"session {sid} has no recording yet: it starts once the device is connected",
            f"retry in a moment (GET /api/sessions/{sid} shows the state)",
        )
    if status >= 500:
        log.warning("%s: %s", code, message)
    return error_response(status, code, message, getattr(exc, "hint", None))


def _validation_error(_: Request, exc: RequestValidationError) -> JSONResponse:
    errors = exc.errors()
    if any(tuple(e.get("loc", ())) == ("body", "confirm") for e in errors):
        return error_response(
            422,
            "confirm_required",
            "writing parameters to the device needs an explicit confirm",
            'send {"confirm": true} after checking the review',
        )
    parts = []
    for err in errors[:3]:
        loc = ".".join(str(p) for p in err.get("loc", ()) if p != "body") or "body"
        parts.append(f"{loc}: {err.get('msg', 'invalid')}")
    message = "; ".join(parts) or "the request is not valid"
    details = [
        {
            "loc": [str(p) for p in e.get("loc", ())],
            "msg": str(e.get("msg", "")),
            "type": e.get("type"),
        }
        for e in errors[:20]
    ]
    body = error_body(
        "bad_request", message, "check the request body against /openapi.json", details=details
    )
    return JSONResponse(body, status_code=422)


def _live_session(request: Request) -> Any:
    sid = request.path_params.get("session_id")
    services = getattr(request.app.state, "services", None)
    if not sid or services is None:
        return None
    try:
        return services.live_session(sid)
    except Exception:  # only a better status is at stake: never fail the error answer
        return None


def allowed_methods(request: Request) -> list[str]:
    """The methods the API documents at this path (HEAD with GET), for ``Allow``;
    elsewhere the bench page's static files (the catch-all mount) take GET and HEAD."""
    import re

    methods: set[str] = set()
    try:
        paths = request.app.openapi().get("paths", {})
    except Exception:  # only the header is at stake
        paths = {}
    for template, item in paths.items():
        pattern = "^" + re.sub(r"\\\{[^/]+?\\\}", "[^/]+", re.escape(template)) + "$"
        if re.match(pattern, request.url.path):
            methods |= {m.upper() for m in item if m.lower() in _HTTP_METHODS}
    if not methods:
        methods = {"GET", "HEAD"}
    if "GET" in methods:
        methods.add("HEAD")
    order = ["GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS"]
    return sorted(methods, key=lambda m: order.index(m) if m in order else len(order))


_HTTP_METHODS = {"get", "head", "post", "put", "patch", "delete", "options", "trace"}


def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
    code = _HTTP_CODES.get(exc.status_code, "error")
    message = exc.detail if isinstance(exc.detail, str) else code.replace("_", " ")
    if exc.status_code == 404 and message == "Not Found":
        message = "no such resource"
    headers = dict(getattr(exc, "headers", None) or {})
    if exc.status_code == 405:
        # RFC 9110 §15.5.6: a 405 lists the methods the resource takes (the static-files
        # mount that catches unknown methods would otherwise say GET, HEAD everywhere)
        allow = allowed_methods(request)
        headers = {k: v for k, v in headers.items() if k.lower() != "allow"}
        headers["Allow"] = ", ".join(allow)
        message = f"{request.method} is not allowed here; use {' or '.join(allow)}"
    return error_response(exc.status_code, code, message, headers=headers or None)


def _internal_error(_: Request, exc: Exception) -> JSONResponse:
    log.exception("unexpected error", exc_info=exc)
    return error_response(
        500,
        "internal_error",
        f"the station hit an unexpected error ({type(exc).__name__})",
        "this is a bug: the log holds the details; retry or restart the station",
    )


def install_error_handlers(app: FastAPI) -> None:
    for cls in (StationError, DriverError, CalibrationError):
        app.add_exception_handler(cls, _typed_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(Exception, _internal_error)


#: OpenAPI ``responses=`` entries
def responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    text = {
        401: "no token (when STATION_TOKEN is set)",
        403: "wrong token",
        404: "unknown id",
        405: "method not allowed (the Allow header lists the methods)",
        409: "the session is not in a state that allows this",
        413: "request body too large",
        422: "bad request",
        503: "device or database trouble",
    }
    return {s: {"model": ErrorBody, "description": text.get(s, "error")} for s in statuses}
