"""Receivers of the line's events: an HTTP webhook and an MQTT broker.

Each sender is a callable ``send(event)`` for :class:`station.notify.outbox.Outbox`:
it returns when the receiver has the event, raises ``RetryLater`` when it
cannot take it now and ``Undeliverable`` when it refuses it for good.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import re
import threading
import urllib.error
import urllib.request
from typing import Any
from urllib.parse import parse_qs, unquote, urlsplit

from station.errors import StationError
from station.notify.outbox import RetryLater, Undeliverable

log = logging.getLogger("station.notify")

SIGNATURE_HEADER = "X-Station-Signature"


class NotifyConfigError(StationError):
    code = "bad_settings"


def sign(body: bytes, token: str) -> str:
    """``sha256=HEX``: HMAC-SHA256 of the raw body keyed by the station token."""
    return "sha256=" + hmac.new(token.encode(), body, hashlib.sha256).hexdigest()


def verify_signature(body: bytes, token: str, header: str | None) -> bool:
    """What a receiver does: recompute the HMAC and compare in constant time."""
    return bool(header) and hmac.compare_digest(sign(body, token), header or "")


def event_body(event: dict[str, Any]) -> bytes:
    return json.dumps(event, allow_nan=False, separators=(",", ":")).encode()


class WebhookSender:
    """POST each event as JSON to ``url``; 2xx = delivered.

    Headers: ``X-Station-Signature: sha256=HMAC`` (body keyed by ``STATION_TOKEN``;
    absent without a token), ``X-Station-Event`` (kind), ``X-Station-Delivery``
    (the event id, the same on every retry). 408, 425, 429, 5xx and network errors
    are retried; any other status refuses the event for good.
    """

    RETRY_STATUSES = frozenset({408, 425, 429})

    def __init__(self, url: str, token: str | None = None, timeout_s: float = 5.0) -> None:
        parts = urlsplit(url)
        if parts.scheme not in ("http", "https") or not parts.netloc:
            raise NotifyConfigError(
                f"STATION_WEBHOOK_URL {url!r} is not an http(s) URL",
                hint="e.g. https://mes.example/station-events",
            )
        self.url = url
        self.token = token
        self.timeout_s = timeout_s
        if not token:
            log.warning("webhook events are not signed: STATION_TOKEN is not set")

    def __call__(self, event: dict[str, Any]) -> None:
        body = event_body(event)
        headers = {
            "Content-Type": "application/json",
            "User-Agent": "imu-station",
            "X-Station-Event": str(event.get("kind", "")),
            "X-Station-Delivery": str(event.get("id", "")),
        }
        if self.token:
            headers[SIGNATURE_HEADER] = sign(body, self.token)
        request = urllib.request.Request(self.url, data=body, headers=headers, method="POST")
        try:
            with urllib.request.urlopen(request, timeout=self.timeout_s) as answer:
                answer.read()
        except urllib.error.HTTPError as exc:
            if exc.code >= 500 or exc.code in self.RETRY_STATUSES:
                raise RetryLater(f"webhook answered {exc.code}") from None
            raise Undeliverable(f"webhook refused the event with {exc.code}") from None
        except (urllib.error.URLError, OSError, TimeoutError) as exc:
            reason = getattr(exc, "reason", exc)
            raise RetryLater(f"webhook unreachable: {reason}") from None


_TOPIC_SAFE = re.compile(r"[^A-Za-z0-9._-]+")


def topic_part(text: str) -> str:
    """A topic level: MQTT's wildcards and separators (+ # /) and spaces replaced."""
    return _TOPIC_SAFE.sub("_", str(text)).strip("_") or "_"


class MqttSender:
    """Publish each event (QoS 1) to ``PREFIX/{station}/session/{id}/{kind}``
    (``PREFIX/{station}/{kind}`` without a session); delivered = PUBACK received.

    ``url``: ``mqtt://[user:password@]host[:1883][/prefix][?client_id=...]`` or
    ``mqtts://`` (TLS, port 8883). The prefix defaults to ``station``.
    """

    def __init__(self, url: str, station_id: str, timeout_s: float = 5.0) -> None:
        import paho.mqtt.client as mqtt

        parts = urlsplit(url)
        if parts.scheme not in ("mqtt", "mqtts", "tcp") or not parts.hostname:
            raise NotifyConfigError(
                f"STATION_MQTT_URL {url!r} is not an mqtt:// URL",
                hint="e.g. mqtt://127.0.0.1:1883 or mqtts://user:pass@broker/station",
            )
        query = parse_qs(parts.query)
        self.prefix = (
            "/".join(topic_part(p) for p in parts.path.strip("/").split("/") if p) or "station"
        )
        self.station = topic_part(station_id)
        self.timeout_s = timeout_s
        client_id = query.get("client_id", [f"imu-station-{self.station}"])[0]
        self._connected = threading.Event()
        self.client = mqtt.Client(
            mqtt.CallbackAPIVersion.VERSION2, client_id=client_id, clean_session=True
        )
        if parts.username:
            self.client.username_pw_set(unquote(parts.username), unquote(parts.password or ""))
        if parts.scheme == "mqtts":
            self.client.tls_set()
        self.client.on_connect = self._on_connect
        self.client.on_disconnect = self._on_disconnect
        self.client.reconnect_delay_set(min_delay=1, max_delay=5)
        port = parts.port or (8883 if parts.scheme == "mqtts" else 1883)
        self.client.connect_async(parts.hostname, port, keepalive=30)
        self.client.loop_start()

    def _on_connect(self, client: Any, userdata: Any, flags: Any, reason: Any, props: Any) -> None:
        if not getattr(reason, "is_failure", False):
            self._connected.set()

    def _on_disconnect(
        self, client: Any, userdata: Any, flags: Any, reason: Any, props: Any
    ) -> None:
        self._connected.clear()

    def topic(self, event: dict[str, Any]) -> str:
        kind = topic_part(event.get("kind", "event"))
        session = event.get("session")
        if session:
            return f"{self.prefix}/{self.station}/session/{topic_part(session)}/{kind}"
        return f"{self.prefix}/{self.station}/{kind}"

    def __call__(self, event: dict[str, Any]) -> None:
        # publishing while disconnected would queue inside paho too: a second copy on
        # reconnect, out of order with our own retry. Wait for the link instead.
        if not self._connected.wait(min(self.timeout_s, 2.0)):
            raise RetryLater("MQTT broker not connected")
        info = self.client.publish(self.topic(event), event_body(event), qos=1)
        try:
            info.wait_for_publish(self.timeout_s)
        except (RuntimeError, ValueError) as exc:  # paho: the link dropped meanwhile
            raise RetryLater(f"MQTT publish failed: {exc}") from None
        if not info.is_published():
            raise RetryLater("MQTT broker did not acknowledge the event in time")

    def close(self) -> None:
        self.client.loop_stop()
        self.client.disconnect()
