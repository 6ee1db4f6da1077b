"""The FastAPI application: ``create_app(settings, manager=None) -> FastAPI``.

Without a manager the app builds its own at start-up (Store → mark interrupted
sessions → SessionManager); tests pass a manager (and a store) of their own.
The bench page (``web/``) is served at ``/`` as static files when present.
"""

from __future__ import annotations

import mimetypes
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI
from fastapi.responses import FileResponse, HTMLResponse, Response
from starlette.staticfiles import StaticFiles

from station import __version__
from station.api.errors import ErrorBody, install_error_handlers
from station.api.metrics import StationMetrics, TimingMiddleware
from station.api.routes_line import router as line_router
from station.api.routes_records import router as records_router
from station.api.routes_runs import router as runs_router
from station.api.routes_sessions import router as sessions_router
from station.api.security import RequestGuard
from station.api.services import Services
from station.settings import Settings
from station.storage import Store

# the page's ES modules must be served as JavaScript whatever the host's mime.types says
for _ext, _type in {
    ".js": "text/javascript",
    ".mjs": "text/javascript",
    ".css": "text/css",
    ".svg": "image/svg+xml",
    ".json": "application/json",
    ".map": "application/json",
    ".wasm": "application/wasm",
    ".woff2": "font/woff2",
}.items():
    mimetypes.add_type(_type, _ext)

_SECURITY_HEADERS = [
    (b"x-content-type-options", b"nosniff"),
    (b"x-frame-options", b"DENY"),
    (b"referrer-policy", b"no-referrer"),
]

_LANDING = """<!doctype html><html lang="en"><meta charset="utf-8"><title>Calibration station</title>
<body style="font:18px system-ui;margin:3em"><h1>Calibration station</h1>
<p>The bench page is not installed here (no <code>web/</code> folder).</p>
<p>API: <a href="/docs">/docs</a> · <a href="/openapi.json">/openapi.json</a> ·
<a href="/healthz">/healthz</a> · <a href="/metrics">/metrics</a></p></body></html>"""


class SecurityHeaders:
    """Adds nosniff / no-framing / no-referrer headers to every answer."""

    def __init__(self, app: Any) -> None:
        self.app = app

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_with_headers(message: Any) -> None:
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", ()), *_SECURITY_HEADERS]}
            await send(message)

        await self.app(scope, receive, send_with_headers)


def create_app(
    settings: Settings, manager: Any | None = None, *, store: Store | None = None
) -> FastAPI:
    """The station's HTTP API (DESIGN section 6). Start it with uvicorn or a TestClient."""
    services = Services(settings, store=store, manager=manager)
    metrics = StationMetrics()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await services.start()
        metrics.attach(services.live_snapshots, services.live_result)
        try:
            yield
        finally:
            await services.stop()

    app = FastAPI(
        title="IMU calibration station",
        version=__version__,
        description="Guided multi-position IMU calibration: sessions, live events, stored "
        'records and exports. Errors are JSON `{"error": {"code", "message", "hint"}}`. '
        "With a token set, POST requests need `Authorization: Bearer TOKEN`.",
        lifespan=lifespan,
    )
    app.state.services = services
    app.state.metrics = metrics
    app.state.settings = settings
    install_error_handlers(app)
    app.include_router(sessions_router)
    app.include_router(records_router)
    app.include_router(line_router)
    app.include_router(runs_router)
    _mount_web(app, Path(settings.web_dir))
    _use_error_body_in_openapi(app)
    # outermost last: timing sees everything, the guard runs before any handler
    app.add_middleware(RequestGuard, token=settings.token, max_body_bytes=settings.max_body_bytes)
    app.add_middleware(SecurityHeaders)
    app.add_middleware(TimingMiddleware, metrics=metrics)
    return app


def _use_error_body_in_openapi(app: FastAPI) -> None:
    """Document the real error body: every operation's errors (its own, 422 and the
    guard's 401/403/413/421) are ``ErrorBody``, not FastAPI's default ``{"detail"}``."""
    default_openapi = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is not None:
            return app.openapi_schema
        spec = default_openapi()
        schemas = spec.setdefault("components", {}).setdefault("schemas", {})
        schemas["ErrorBody"] = ErrorBody.model_json_schema(
            ref_template="#/components/schemas/{model}"
        )
        for name, sub in schemas["ErrorBody"].pop("$defs", {}).items():
            schemas.setdefault(name, sub)
        error = {
            "description": "error",
            "content": {"application/json": {"schema": {"$ref": "#/components/schemas/ErrorBody"}}},
        }
        declared = {
            "404": "unknown id",
            "409": "the session is not in a state that allows this "
            "(recording: none yet, it starts once the device is connected)",
            "422": "bad request: the body or a parameter is not valid (error.code says which)",
        }
        for path, item in spec.get("paths", {}).items():
            for op in item.values():
                responses = op.setdefault("responses", {})
                params = op.get("parameters", [])
                # every answer the route can give is declared, not only covered by "default"
                wanted = []
                if params or "requestBody" in op:
                    wanted.append("422")
                if any(p.get("in") == "path" for p in params):
                    wanted.append("404")
                if path.endswith("/recording"):
                    wanted.append("409")
                for status in wanted:
                    responses.setdefault(status, {"description": declared[status]})
                for status, answer in responses.items():
                    if not status.startswith("2"):  # errors are JSON whatever the route serves
                        answer["content"] = error["content"]
                responses.setdefault("default", error)
        schemas.pop("HTTPValidationError", None)
        schemas.pop("ValidationError", None)
        app.openapi_schema = spec
        return spec

    app.openapi = openapi  # type: ignore[method-assign]


def _mount_web(app: FastAPI, web_dir: Path) -> None:
    index = web_dir / "index.html"

    @app.get("/", include_in_schema=False)
    def root() -> Response:
        if index.is_file():
            return FileResponse(index, media_type="text/html; charset=utf-8")
        return HTMLResponse(_LANDING)

    # StaticFiles refuses paths that leave the folder (../, symlinks out) itself
    app.mount("/", StaticFiles(directory=web_dir, html=True, check_dir=False), name="web")
