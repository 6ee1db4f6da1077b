"""An on-disk FIFO of events with one delivery thread, retried with back-off.

``Outbox(folder, send)``: ``put(event)`` writes the event as one file
(``000000000042.json``, written to a temporary name and renamed, so a crash
leaves either the whole event or none) and returns at once; a thread hands the
files to ``send(event)`` strictly in order, deleting each once ``send``
returned. ``send`` raises :class:`RetryLater` (receiver down, timeout, 5xx) —
the same event is tried again after a back-off that doubles from
``backoff_initial_s`` to ``backoff_max_s`` — or :class:`Undeliverable` (the
receiver refused it for good): the file moves to ``dead/`` and the next goes.
Events left from an earlier run are delivered first, so nothing produced is
lost across a restart. Delivery is at least once: each event carries an
``id`` for the receiver to drop repeats.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

log = logging.getLogger("station.notify")


class RetryLater(Exception):
    """The receiver cannot take the event now; try the same one again later."""


class Undeliverable(Exception):
    """The receiver refused this event for good; set it aside and go on."""


class Outbox:
    """Durable in-order delivery of JSON events to one receiver (thread-safe ``put``)."""

    def __init__(
        self,
        folder: str | os.PathLike[str],
        send: Callable[[dict[str, Any]], None],
        *,
        name: str = "outbox",
        backoff_initial_s: float = 0.5,
        backoff_max_s: float = 10.0,
        fsync: bool = False,
    ) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        (self.folder / "dead").mkdir(exist_ok=True)
        self.name = name
        self._send = send
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        self.fsync = fsync
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        for tmp in self.folder.glob("*.tmp"):  # torn writes of a crash: never renamed
            tmp.unlink(missing_ok=True)
        existing = sorted(self.folder.glob("*.json"))
        self._pending: deque[Path] = deque(existing)
        last = max((int(p.stem) for p in existing), default=0)
        dead = [int(p.stem) for p in (self.folder / "dead").glob("*.json") if p.stem.isdigit()]
        self._seq = max([last, *dead])
        self.produced = 0
        self.delivered = 0
        self.attempts_failed = 0
        self.dead = 0
        self.last_error: str | None = None
        self._thread = threading.Thread(target=self._run, name=f"notify-{name}", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ put
    def put(self, event: dict[str, Any]) -> None:
        """Queue ``event`` (JSON-serialisable) on disk; never waits for the receiver."""
        body = json.dumps(event, allow_nan=False, separators=(",", ":")).encode()
        with self._lock:
            self._seq += 1
            path = self.folder / f"{self._seq:012d}.json"
            tmp = path.with_suffix(".tmp")
            with tmp.open("wb") as fh:
                fh.write(body)
                if self.fsync:
                    fh.flush()
                    os.fsync(fh.fileno())
            os.replace(tmp, path)
            self._pending.append(path)
            self.produced += 1
        self._wake.set()

    @property
    def pending(self) -> int:
        with self._lock:
            return len(self._pending)

    def stats(self) -> dict[str, Any]:
        return {
            "produced": self.produced,
            "delivered": self.delivered,
            "pending": self.pending,
            "failed_attempts": self.attempts_failed,
            "dead": self.dead,
            "last_error": self.last_error,
        }

    def wait_empty(self, timeout: float) -> bool:
        """Block until everything queued was delivered (or set aside); False on timeout."""
        end = time.monotonic() + timeout
        while self.pending:
            if time.monotonic() > end:
                return False
            time.sleep(0.02)
        return True

    def close(self, timeout: float = 5.0) -> None:
        """Stop the delivery thread; undelivered events stay on disk for the next start."""
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout)

    # --------------------------------------------------------------- worker
    def _run(self) -> None:
        backoff = self.backoff_initial_s
        while not self._stop.is_set():
            with self._lock:
                head = self._pending[0] if self._pending else None
            if head is None:
                self._wake.wait(1.0)
                self._wake.clear()
                continue
            try:
                event = json.loads(head.read_bytes())
            except (OSError, ValueError) as exc:  # a damaged file must not stop the queue
                log.warning("%s: cannot read %s (%s): set aside", self.name, head.name, exc)
                self._set_aside(head)
                continue
            try:
                self._send(event)
            except RetryLater as exc:
                self.attempts_failed += 1
                self.last_error = str(exc)
                if self.attempts_failed == 1 or backoff >= self.backoff_max_s:
                    log.info("%s: receiver unavailable (%s); retrying", self.name, exc)
                self._stop.wait(backoff)
                backoff = min(backoff * 2, self.backoff_max_s)
                continue
            except Undeliverable as exc:
                log.warning("%s: event %s refused for good: %s", self.name, head.name, exc)
                self.last_error = str(exc)
                self._set_aside(head)
                continue
            except Exception as exc:  # a bug in a sender: keep the event, slow down
                log.exception("%s: sender failed", self.name)
                self.attempts_failed += 1
                self.last_error = f"{type(exc).__name__}: {exc}"
                self._stop.wait(backoff)
                backoff = min(backoff * 2, self.backoff_max_s)
                continue
            backoff = self.backoff_initial_s
            self._done(head)

    def _done(self, head: Path) -> None:
        with self._lock:
            self._pending.popleft()
            self.delivered += 1
        head.unlink(missing_ok=True)

    def _set_aside(self, head: Path) -> None:
        with self._lock:
            self._pending.popleft()
            self.dead += 1
        try:
            os.replace(head, self.folder / "dead" / head.name)
        except OSError:
            head.unlink(missing_ok=True)
