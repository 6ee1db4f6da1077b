"""Prometheus metrics of one app instance (its own registry, so tests may build many).

Session figures are read from the session manager when scraped: sessions by
state (gauge), and counters of samples, gaps, lost and dropped samples, fits
and failed parameter writes, summed over every session this process has seen
(kept per session id so the counters never go down when the manager forgets
a finished session). HTTP latency is a histogram by method, route template and
status.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from station.states import STATES

_STAT_KEYS = ("samples", "gaps", "lost_samples", "dropped_samples", "malformed")
LATENCY_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0)
FIT_BUCKETS = (0.05, 0.1, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0, 30.0, 60.0)


class SessionCollector:
    """Reads the manager's sessions at scrape time."""

    def __init__(
        self, snapshots: Callable[[], list[dict[str, Any]]], metrics: StationMetrics
    ) -> None:
        self._snapshots = snapshots
        self._metrics = metrics
        self._lock = threading.Lock()
        self._stats: dict[str, dict[str, int]] = {}
        self._fits_seen: set[str] = set()
        self._write_failures: dict[str, int] = {}
        self._by_state: dict[str, int] = dict.fromkeys(STATES, 0)

    def describe(self) -> Iterable[Metric]:
        return []  # unchecked collector: families vary with what is live

    def update(self) -> None:
        """Read the sessions now (called by /metrics before rendering)."""
        try:
            snaps = self._snapshots()
        except Exception:  # a scrape must never fail because of one session
            snaps = []
        by_state = dict.fromkeys(STATES, 0)
        with self._lock:
            for snap in snaps:
                sid = str(snap.get("id"))
                state = str(snap.get("state", "unknown"))
                by_state[state] = by_state.get(state, 0) + 1
                stats = snap.get("stats") or {}
                seen = self._stats.setdefault(sid, dict.fromkeys(_STAT_KEYS, 0))
                for key in _STAT_KEYS:
                    value = stats.get(key)
                    if isinstance(value, (int, float)) and value > seen[key]:
                        seen[key] = int(value)
                review = snap.get("review")
                if review is not None and sid not in self._fits_seen:
                    self._fits_seen.add(sid)
                    self._metrics.observe_fit(snap)
                writes = (snap.get("write") or {}).get("writes") or []
                failed = sum(1 for w in writes if isinstance(w, dict) and w.get("ok") is False)
                self._write_failures[sid] = max(self._write_failures.get(sid, 0), failed)
            self._by_state = by_state

    def collect(self) -> Iterable[Metric]:
        with self._lock:
            by_state = dict(self._by_state)
            totals = {k: sum(s[k] for s in self._stats.values()) for k in _STAT_KEYS}
            write_failures = sum(self._write_failures.values())
        gauge = GaugeMetricFamily("station_sessions", "sessions by state", labels=["state"])
        for state, count in by_state.items():
            gauge.add_metric([state], count)
        yield gauge
        help_text = {
            "samples": "samples received from devices",
            "gaps": "discontinuities in device streams",
            "lost_samples": "samples missing inside stream gaps",
            "dropped_samples": "samples dropped because the station consumed too slowly",
            "malformed": "frames or lines that did not parse",
        }
        for key in _STAT_KEYS:
            name = "station_samples_received" if key == "samples" else f"station_{key}"
            yield CounterMetricFamily(name, help_text[key], value=totals[key])
        yield CounterMetricFamily(
            "station_param_write_failures", "parameter writes that failed", value=write_failures
        )


class StationMetrics:
    """The app's registry and its instruments."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=False)
        self.http_latency = Histogram(
            "station_http_request_duration_seconds",
            "HTTP request latency (to the end of the answer's headers for streams)",
            ["method", "route", "status"],
            buckets=LATENCY_BUCKETS,
            registry=self.registry,
        )
        self.fits = Counter(
            "station_fits", "calibration fits completed", ["outcome"], registry=self.registry
        )
        self.fit_duration = Histogram(
            "station_fit_duration_seconds",
            "fit wall time (record timings_s.total)",
            buckets=FIT_BUCKETS,
            registry=self.registry,
        )
        self.sse_clients = Gauge(
            "station_event_clients", "connected event-stream clients", registry=self.registry
        )
        self.collector: SessionCollector | None = None
        self._result: Callable[[str], dict[str, Any] | None] | None = None

    def attach(
        self,
        snapshots: Callable[[], list[dict[str, Any]]],
        result: Callable[[str], dict[str, Any] | None] | None = None,
    ) -> None:
        """Start reading session figures from ``snapshots()`` (and each fitted
        session's ``result(id)`` for the fit time) at each scrape."""
        self._result = result
        if self.collector is not None:
            self.registry.unregister(self.collector)
        self.collector = SessionCollector(snapshots, self)
        self.registry.register(self.collector)

    def refresh(self) -> None:
        if self.collector is not None:
            self.collector.update()

    def observe_fit(self, snap: dict[str, Any]) -> None:
        review = snap.get("review") or {}
        self.fits.labels("pass" if review.get("pass") else "fail").inc()
        timings = snap.get("timings_s") or review.get("timings_s")
        if timings is None and self._result is not None:
            try:
                timings = (self._result(str(snap.get("id"))) or {}).get("timings_s")
            except Exception:  # the fit time is a nicety; the count is kept anyway
                timings = None
        total = timings.get("total") if isinstance(timings, dict) else None
        if isinstance(total, (int, float)):
            self.fit_duration.observe(float(total))


class TimingMiddleware:
    """Observes each HTTP request's latency under its route template (bounded labels)."""

    def __init__(self, app: ASGIApp, metrics: StationMetrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status = 500
        observed = False

        def observe() -> None:
            nonlocal observed
            if observed:
                return
            observed = True
            route = scope.get("route")
            template = getattr(route, "path", None) or "other"  # static files, 404s
            self.metrics.http_latency.labels(
                scope.get("method", "?"), template, str(status)
            ).observe(time.perf_counter() - start)

        async def timed_send(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
                # streams (events) are timed to their first bytes, not to the end
                if _is_stream(message):
                    observe()
            await send(message)
            if message["type"] == "http.response.body" and not message.get("more_body", False):
                observe()

        try:
            await self.app(scope, receive, timed_send)
        finally:
            observe()


def _is_stream(message: Message) -> bool:
    for key, value in message.get("headers", ()):
        if key == b"content-type" and value.startswith(b"text/event-stream"):
            return True
    return False
