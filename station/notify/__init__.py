"""Events to the production line: webhooks and MQTT, never blocking a session.

``notifier = Notifier.from_settings(settings)`` (reads ``STATION_WEBHOOK_URL``,
``STATION_MQTT_URL``, ``STATION_TOKEN``); ``notifier.publish(kind, payload)``
from anywhere (a session thread, the API): the event goes to an on-disk queue
per receiver (``DATA_DIR/outbox/webhook``, ``DATA_DIR/outbox/mqtt``) and a
thread per receiver delivers it, in order, retried with back-off while the
receiver is down. ``publish`` costs one small file write and never raises.

Every event (webhook body, MQTT payload)::

    {"id": "…uuid…", "kind": "state", "station": "line-3", "session": "s-…" | null,
     "seq": 7,                 # per session (or per station without one), from 1
     "time": "ISO8601 UTC", "payload": {...}}

Kinds the station publishes: ``state`` (a session changed state: ``{"session",
"from", "to", "reason"}``), ``calibration`` (a record stored or its outcome
changed: ``{"calibration_id", "session", "serial", "product", "outcome", "pass",
"record"}``; see :meth:`Notifier.publish_calibration`), and any other kind a
caller names (``run``, ``error``, ...).
"""

from __future__ import annotations

import logging
import os
import threading
import uuid
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from station.notify.outbox import Outbox, RetryLater, Undeliverable
from station.notify.senders import (
    SIGNATURE_HEADER,
    MqttSender,
    NotifyConfigError,
    WebhookSender,
    sign,
    verify_signature,
)
from station.storage.store import json_safe

log = logging.getLogger("station.notify")

__all__ = [
    "SIGNATURE_HEADER",
    "MqttSender",
    "Notifier",
    "NotifyConfigError",
    "Outbox",
    "RetryLater",
    "Undeliverable",
    "WebhookSender",
    "sign",
    "verify_signature",
]


class Notifier:
    """Fan-out of the station's events to the configured receivers (none: a no-op)."""

    def __init__(
        self,
        station_id: str,
        data_dir: str | os.PathLike[str],
        *,
        webhook_url: str | None = None,
        mqtt_url: str | None = None,
        token: str | None = None,
        backoff_initial_s: float = 0.5,
        backoff_max_s: float = 5.0,
    ) -> None:
        self.station_id = station_id
        self.outboxes: dict[str, Outbox] = {}
        self._mqtt: MqttSender | None = None
        self._lock = threading.Lock()
        self._seq: dict[str, int] = {}
        root = Path(data_dir) / "outbox"
        kw = {"backoff_initial_s": backoff_initial_s, "backoff_max_s": backoff_max_s}
        if webhook_url:
            sender = WebhookSender(webhook_url, token)
            self.outboxes["webhook"] = Outbox(root / "webhook", sender, name="webhook", **kw)
        if mqtt_url:
            self._mqtt = MqttSender(mqtt_url, station_id)
            self.outboxes["mqtt"] = Outbox(root / "mqtt", self._mqtt, name="mqtt", **kw)

    @classmethod
    def from_settings(cls, settings: Any, env: Mapping[str, str] | None = None) -> Notifier:
        """From the station's settings plus ``STATION_WEBHOOK_URL`` / ``STATION_MQTT_URL``
        (settings fields ``webhook_url`` / ``mqtt_url`` win when the settings have them)."""
        env = os.environ if env is None else env
        return cls(
            settings.station_id,
            settings.data_dir,
            webhook_url=getattr(settings, "webhook_url", None) or env.get("STATION_WEBHOOK_URL"),
            mqtt_url=getattr(settings, "mqtt_url", None) or env.get("STATION_MQTT_URL"),
            token=settings.token,
        )

    @property
    def enabled(self) -> bool:
        return bool(self.outboxes)

    def publish(self, kind: str, payload: Mapping[str, Any]) -> dict[str, Any] | None:
        """Queue one event for every receiver; returns it (None when no receiver is set).

        ``payload["session"]`` (a session id), when present, puts the event on that
        session's topic and sequence. Never raises: a full disk is logged.
        """
        if not self.outboxes:
            return None
        try:
            session = payload.get("session") or payload.get("session_id")
            key = str(session or "")
            with self._lock:
                seq = self._seq.get(key, 0) + 1
                self._seq[key] = seq
            event = {
                "id": uuid.uuid4().hex,
                "kind": str(kind),
                "station": self.station_id,
                "session": str(session) if session else None,
                "seq": seq,
                "time": datetime.now(UTC).isoformat(timespec="milliseconds"),
                "payload": json_safe(dict(payload)),
            }
            for outbox in self.outboxes.values():
                outbox.put(event)
            return event
        except Exception as exc:  # the line's events must never stop a calibration
            log.error("cannot queue the %s event: %s", kind, exc)
            return None

    def publish_calibration(self, row: Mapping[str, Any]) -> dict[str, Any] | None:
        """Publish a stored calibration (``Store.get_calibration`` row, with ``record``)
        as a ``calibration`` event: the record with its outcome and spec verdict."""
        return self.publish(
            "calibration",
            {
                "session": row.get("session"),
                "calibration_id": row.get("id"),
                "serial": row.get("serial"),
                "product": row.get("product"),
                "station_id": row.get("station_id"),
                "imu": row.get("imu"),
                "outcome": row.get("outcome"),
                "pass": row.get("pass"),
                "created_at": row.get("created_at"),
                "record": row.get("record"),
            },
        )

    def stats(self) -> dict[str, dict[str, Any]]:
        return {name: box.stats() for name, box in self.outboxes.items()}

    def wait_empty(self, timeout: float) -> bool:
        return all(box.wait_empty(timeout) for box in self.outboxes.values())

    def close(self, timeout: float = 5.0) -> None:
        """Stop delivering (what is left stays queued on disk for the next start)."""
        for box in self.outboxes.values():
            box.close(timeout)
        if self._mqtt is not None:
            self._mqtt.close()
