"""Request guard (pure ASGI, so streaming answers are untouched).

- Token: with ``STATION_TOKEN`` set, every mutating request (POST, PUT, PATCH,
  DELETE) needs ``Authorization: Bearer TOKEN`` — 401 without, 403 with a
  wrong one; compared in constant time.
- Host: without a token the station only listens on loopback, and only answers
  requests addressed to a loopback name, so a web page elsewhere cannot reach it
  by DNS rebinding (421 otherwise).
- Size: request bodies over ``max_body_bytes`` get 413 before any handler runs.
"""

from __future__ import annotations

import hmac
import json

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from station.settings import is_loopback

MUTATING = frozenset({"POST", "PUT", "PATCH", "DELETE"})


async def send_error(
    send: Send,
    status: int,
    code: str,
    message: str,
    hint: str | None,
    headers: dict[str, str] | None = None,
) -> None:
    body = json.dumps({"error": {"code": code, "message": message, "hint": hint}}).encode()
    raw_headers = [
        (b"content-type", b"application/json"),
        (b"content-length", str(len(body)).encode()),
    ]
    raw_headers += [(k.lower().encode(), v.encode()) for k, v in (headers or {}).items()]
    await send({"type": "http.response.start", "status": status, "headers": raw_headers})
    await send({"type": "http.response.body", "body": body})


def _header(scope: Scope, name: bytes) -> str | None:
    for key, value in scope.get("headers", ()):
        if key == name:
            return value.decode("latin-1")
    return None


def _host_name(host_header: str) -> str:
    host = host_header.strip()
    if host.startswith("["):  # [::1]:8000
        return host[1 : host.find("]")] if "]" in host else host
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


class RequestGuard:
    """Token, host and body-size checks in front of the app."""

    def __init__(self, app: ASGIApp, *, token: str | None, max_body_bytes: int) -> None:
        self.app = app
        self.token = token.encode() if token else None
        self.max_body = int(max_body_bytes)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        if self.token is None:
            host = _header(scope, b"host")
            if host is not None and not is_loopback(_host_name(host)):
                if scope["type"] == "websocket":
                    await send(
                        {"type": "websocket.close", "code": 4421, "reason": "host not allowed"}
                    )
                    return
                await send_error(
                    send,
                    421,
                    "host_not_allowed",
                    f"this station answers only requests addressed to a loopback name, not {host!r}",
                    "use http://127.0.0.1:PORT/, or set STATION_TOKEN to serve other addresses",
                )
                return
        if scope["type"] == "websocket":
            await self.app(scope, receive, send)
            return
        method = scope.get("method", "GET")
        if method in MUTATING and self.token is not None:
            auth = _header(scope, b"authorization")
            if not auth or not auth.lower().startswith("bearer "):
                await send_error(
                    send,
                    401,
                    "unauthorized",
                    "this station needs an API token for changes",
                    "send the header 'Authorization: Bearer TOKEN' (the station's STATION_TOKEN)",
                    {"WWW-Authenticate": 'Bearer realm="station"'},
                )
                return
            given = auth[7:].strip().encode("latin-1")
            if not hmac.compare_digest(given, self.token):
                await send_error(
                    send,
                    403,
                    "forbidden",
                    "the API token is wrong",
                    "ask for the station's token (STATION_TOKEN)",
                )
                return
        length = _header(scope, b"content-length")
        if length is not None:
            try:
                too_big = int(length) > self.max_body
            except ValueError:
                await send_error(send, 400, "bad_request", "bad Content-Length header", None)
                return
            if too_big:
                await self._too_large(send)
                return
        if method in MUTATING or _header(scope, b"transfer-encoding"):
            await self._buffered(scope, receive, send)
            return
        await self.app(scope, receive, send)

    async def _too_large(self, send: Send) -> None:
        await send_error(
            send,
            413,
            "request_too_large",
            f"the request body is over {self.max_body} bytes",
            "requests to the station are small JSON objects",
        )

    async def _buffered(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Read the whole (small) body first, counting, then replay it to the app."""
        chunks: list[bytes] = []
        size = 0
        more = True
        while more:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_body:
                await self._too_large(send)
                return
            chunks.append(chunk)
            more = message.get("more_body", False)
        body = b"".join(chunks)
        sent = False

        async def replay() -> Message:
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()  # later calls wait for the disconnect, as the server's would

        await self.app(scope, replay, send)
