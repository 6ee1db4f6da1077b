"""Server-sent events of one session (``GET /api/sessions/{id}/events``).

Wire format per event::

    id: <seq>
    event: <type>
    data: <one line of JSON>

First comes a ``snapshot`` event (the whole session), then every event the
session publishes; a ``: keep-alive`` comment every ``keepalive_s`` seconds of
silence keeps proxies from closing the stream; when the session has ended the
stream sends ``event: end`` and closes (clients should then close their
EventSource instead of reconnecting).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import AsyncIterator
from typing import Any

from station.api.metrics import StationMetrics
from station.storage import json_safe

_END = object()


def format_event(event: dict[str, Any]) -> str:
    kind = str(event.get("type", "message")).replace("\n", " ")
    data = json.dumps(json_safe(event), separators=(",", ":"), allow_nan=False)
    head = f"id: {event['seq']}\n" if isinstance(event.get("seq"), int) else ""
    return f"{head}event: {kind}\ndata: {data}\n\n"


def end_event(session_id: str, state: str | None, reason: str = "session_over") -> str:
    return format_event({"type": "end", "session": session_id, "state": state, "reason": reason})


async def stored_stream(snapshot: dict[str, Any]) -> AsyncIterator[str]:
    """A session known only from the database: its snapshot, then the end."""
    yield "retry: 5000\n\n"
    yield format_event({**snapshot, "type": "snapshot", "session": snapshot["id"], "seq": 0})
    yield end_event(snapshot["id"], snapshot.get("state"))


async def session_stream(
    session: Any,
    session_id: str,
    keepalive_s: float,
    metrics: StationMetrics | None = None,
    closing: asyncio.Event | None = None,
) -> AsyncIterator[str]:
    """The live stream of one session (see the module docstring). ``closing`` set
    (the station shuts down) ends the stream with ``end`` at once."""
    # a one-slot hand-over: a slow client backs up into the bus's own bounded
    # queue, which drops the oldest events and counts them
    handover: asyncio.Queue[Any] = asyncio.Queue(maxsize=1)

    async def pump() -> None:
        try:
            async for event in session.events.subscribe():
                await handover.put(event)
        finally:
            await handover.put(_END)

    task = asyncio.create_task(pump())
    closed: asyncio.Task[Any] | None = None
    getter: asyncio.Future[Any] | None = None
    if metrics is not None:
        metrics.sse_clients.inc()
    try:
        yield "retry: 2000\n\n"
        if closing is not None:
            closed = asyncio.create_task(closing.wait())
        while True:
            getter = asyncio.ensure_future(handover.get())
            waiting = {getter} if closed is None else {getter, closed}
            done, _ = await asyncio.wait(
                waiting, timeout=keepalive_s, return_when=asyncio.FIRST_COMPLETED
            )
            if getter not in done:
                getter.cancel()
                if closed is not None and closed in done:
                    yield end_event(session_id, _state(session), "station_shutdown")
                    return
                yield ": keep-alive\n\n"
                continue
            item = getter.result()
            if item is _END:
                if task.done() and not task.cancelled() and task.exception() is not None:
                    raise task.exception()  # type: ignore[misc]
                yield end_event(session_id, _state(session))
                return
            yield format_event(item)
    finally:
        for pending in (task, closed, getter):
            if pending is not None and not pending.done():
                pending.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await task
        if metrics is not None:
            metrics.sse_clients.dec()


def _state(session: Any) -> str | None:
    try:
        return session.snapshot().get("state")
    except Exception:  # the stream's last words must not fail
        return None
