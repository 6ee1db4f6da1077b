"""Per-session event bus: session threads publish, asyncio clients subscribe.

Each subscriber has its own bounded queue living on its own event loop; the
publishing thread hands events over with ``loop.call_soon_threadsafe``. A slow
client loses its *oldest* events, counted in ``Subscription.dropped`` and the
bus's ``dropped`` total, never the session's work. Every event dict carries
``type``, ``session``, ``seq`` (1, 2, ...), ``time`` (wall clock, ISO 8601
UTC) and ``t_device`` (device clock, s, or None), plus the type's fields
(docs/contracts.md section 6).
"""

from __future__ import annotations

import asyncio
import threading
from collections import deque
from collections.abc import AsyncIterator, Callable
from datetime import UTC, datetime
from typing import Any

#: the stream ends after this event (a terminal state was reached)
_END = object()


def utc_now_iso() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


class Subscription:
    """One client's queue. Iterate it with ``async for``."""

    def __init__(self, loop: asyncio.AbstractEventLoop, maxsize: int) -> None:
        self.loop = loop
        self.maxsize = maxsize
        self.queue: asyncio.Queue[Any] = asyncio.Queue()
        self.dropped = 0

    def _put(self, item: Any) -> None:  # runs on the subscriber's loop
        if item is not _END:
            while self.queue.qsize() >= self.maxsize:
                self.queue.get_nowait()
                self.dropped += 1
        self.queue.put_nowait(item)


class EventBus:
    """Thread-safe publish, asyncio subscribe. ``snapshot_fn`` gives the first event's data."""

    def __init__(
        self,
        session_id: str,
        snapshot_fn: Callable[[], dict[str, Any]] | None = None,
        *,
        maxsize: int = 1000,
        history: int = 2000,
    ) -> None:
        self.session_id = session_id
        self._snapshot_fn = snapshot_fn
        self.maxsize = maxsize
        self._lock = threading.Lock()
        self._subs: list[Subscription] = []
        self._seq = 0
        self._history: deque[dict[str, Any]] = deque(maxlen=history)
        self._closed = False
        self._dropped_gone = 0  # drops of subscribers that have left
        self.published = 0

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def dropped(self) -> int:
        """Events dropped for slow subscribers, all subscribers together."""
        with self._lock:
            return self._dropped_gone + sum(s.dropped for s in self._subs)

    def publish(
        self, type_: str, data: dict[str, Any] | None = None, t_device: float | None = None
    ) -> dict[str, Any]:
        """Publish one event from any thread; returns the event dict."""
        with self._lock:
            self._seq += 1
            event = {
                **(data or {}),
                "type": type_,
                "session": self.session_id,
                "seq": self._seq,
                "time": utc_now_iso(),
                "t_device": None if t_device is None else round(float(t_device), 4),
            }
            self._history.append(event)
            self.published += 1
            subs = list(self._subs)
        for sub in subs:
            self._deliver(sub, event)
        return event

    def close(self) -> None:
        """End every subscription after the events already published."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            subs = list(self._subs)
        for sub in subs:
            self._deliver(sub, _END)

    def history(self, type_: str | None = None) -> list[dict[str, Any]]:
        """Recent events (oldest first), optionally of one type."""
        with self._lock:
            events = list(self._history)
        return events if type_ is None else [e for e in events if e["type"] == type_]

    def forget(self, type_: str) -> int:
        """Drop the events of one type from the history; how many were dropped. Events
        already delivered to subscribers and the sequence numbers are untouched."""
        with self._lock:
            kept = [e for e in self._history if e["type"] != type_]
            dropped = len(self._history) - len(kept)
            self._history = deque(kept, maxlen=self._history.maxlen)
        return dropped

    def _deliver(self, sub: Subscription, item: Any) -> None:
        try:
            sub.loop.call_soon_threadsafe(sub._put, item)
        except RuntimeError:  # the client's loop is closed: forget it
            self._remove(sub)

    def _remove(self, sub: Subscription) -> None:
        with self._lock:
            if sub in self._subs:
                self._subs.remove(sub)
                self._dropped_gone += sub.dropped

    async def subscribe(self, *, snapshot: bool = True) -> AsyncIterator[dict[str, Any]]:
        """Async iterator of events: first a ``snapshot`` event (the whole session
        state), then every event published from now on, until the session ends."""
        sub = Subscription(asyncio.get_running_loop(), self.maxsize)
        with self._lock:
            closed = self._closed
            if not closed:
                self._subs.append(sub)
            seq = self._seq
        try:
            if snapshot and self._snapshot_fn is not None:
                yield {
                    **self._snapshot_fn(),
                    "type": "snapshot",
                    "session": self.session_id,
                    "seq": seq,
                    "time": utc_now_iso(),
                    "t_device": None,
                }
            if closed:
                return
            while True:
                item = await sub.queue.get()
                if item is _END:
                    return
                yield item
        finally:
            self._remove(sub)

    def subscriber_count(self) -> int:
        with self._lock:
            return len(self._subs)
