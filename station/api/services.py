"""What the API runs on: settings, the store and the session manager, opened at start-up.

Start-up order: open the Store (migrates the schema), mark the sessions that
were live when the last process died as interrupted, then build the
SessionManager. Shutdown: cancel the live sessions (the manager closes their
drivers and flushes their recordings), then close the store.
"""

from __future__ import annotations

import asyncio
import inspect
import logging
import threading
from pathlib import Path
from typing import Any

from fastapi import Request

from station.api.catalog import load_device_profiles
from station.api.errors import ApiError
from station.settings import Settings
from station.storage import Store

log = logging.getLogger("station.api")
_RUNS_LOCK = threading.Lock()  # one RunManager per Services, however many requests race


def _not_found_types() -> tuple[type[BaseException], ...]:
    try:
        from station.sessions.errors import SessionNotFound
    except ImportError:  # pragma: no cover - the sessions package is part of the product
        return (KeyError,)
    return (SessionNotFound, KeyError)


def build_manager(settings: Settings, store: Store, notifier: Any = None) -> Any | None:
    """The session engine's manager, or None when ``station.sessions`` is not installed."""
    try:
        from station.sessions import SessionManager
    except ImportError as exc:
        log.warning("session engine unavailable (%s): the API serves stored records only", exc)
        return None
    params = inspect.signature(SessionManager).parameters
    kwargs: dict[str, Any] = {}
    if "profiles" in params:
        kwargs["profiles"] = _profiles_for_manager(settings)
    if "notifier" in params and notifier is not None:
        kwargs["notifier"] = notifier
    if "keep_ended" in params:
        kwargs["keep_ended"] = settings.keep_ended_sessions
    return SessionManager(settings, store, **kwargs)


def _profiles_for_manager(settings: Settings) -> Any:
    try:
        from station.profiles import load_profiles
    except ImportError:
        return load_device_profiles(settings.devices_dir)
    try:
        return load_profiles(settings.devices_dir)
    except Exception as exc:  # a broken profile file must not stop the station
        log.warning("cannot load device profiles from %s: %s", settings.devices_dir, exc)
        return {}


class Services:
    """Holds the app's store and manager; ``start``/``stop`` run in the app's lifespan."""

    def __init__(
        self, settings: Settings, store: Store | None = None, manager: Any | None = None
    ) -> None:
        self.settings = settings
        self.store = store
        self._manager = manager
        self._own_store = store is None
        self._own_manager = manager is None
        self.interrupted: list[str] = []
        self.resumed: list[str] = []
        self.notifier: Any = None
        self.started = False
        #: set when the server begins to shut down: event streams end at once, so the
        #: server's connection draining does not wait for them
        self.closing: asyncio.Event | None = None
        self.not_found = _not_found_types()

    # --------------------------------------------------------------- lifecycle
    def _open(self) -> None:
        s = self.settings
        Path(s.data_dir).mkdir(parents=True, exist_ok=True)
        s.recordings_dir.mkdir(parents=True, exist_ok=True)
        if self.store is None:
            self.store = Store(s.resolved_database_url)
        if self._own_manager:
            # a shared (PostgreSQL) database holds other stations' live sessions: only ours died
            mine = None if self.store.dialect == "sqlite" else s.station_id
            self.interrupted = self.store.mark_interrupted(station_id=mine)
            if self.interrupted:
                log.warning(
                    "marked %d session(s) interrupted by the last shutdown: %s",
                    len(self.interrupted),
                    ", ".join(self.interrupted),
                )
            from station.notify import Notifier

            # events to the line (STATION_WEBHOOK_URL / STATION_MQTT_URL); off when unset
            self.notifier = Notifier.from_settings(s)
            self._manager = build_manager(s, self.store, self.notifier)
            # sessions that were live are started again where their device is reachable
            # (else they end failed/interrupted and can still be fitted or discarded)
            self.resumed = [sid for sid in self.interrupted if self._manager.resume(sid)]

    async def start(self) -> None:
        if self.started:
            return
        self.closing = asyncio.Event()
        await asyncio.to_thread(self._open)
        self.started = True

    def begin_close(self) -> None:
        """Ask open event streams to end (call on the server's loop)."""
        if self.closing is not None:
            self.closing.set()

    async def stop(self) -> None:
        self.begin_close()
        manager = self._manager
        if manager is not None and self._own_manager and hasattr(manager, "shutdown"):
            try:
                result = manager.shutdown()
                if inspect.isawaitable(result):
                    await asyncio.wait_for(result, timeout=15)
            except Exception as exc:  # shutting down: log and go on closing
                log.warning("session manager shutdown: %s", exc)
        if self.notifier is not None:
            try:
                await asyncio.to_thread(self.notifier.close)
            except Exception as exc:  # shutting down: log and go on closing
                log.warning("notifier close: %s", exc)
        if self.store is not None and self._own_store:
            self.store.close()
        self.started = False

    # ------------------------------------------------------------------ access
    @property
    def has_manager(self) -> bool:
        return self._manager is not None

    @property
    def manager(self) -> Any:
        if self._manager is None:
            raise ApiError(
                503,
                "sessions_unavailable",
                "the session engine is not running on this station",
                hint="stored calibrations are still available; check the station's log",
            )
        return self._manager

    def require_manager(self) -> Any:
        return self.manager

    @property
    def runs(self) -> Any:
        """The fixture runs (station.sessions.runs.RunManager) on the session manager."""
        with _RUNS_LOCK:
            runs = getattr(self, "_runs", None)
            if runs is None:
                from station.sessions.runs import RunManager

                runs = self._runs = RunManager(self.manager)
            return runs

    def require_store(self) -> Store:
        if self.store is None:
            raise ApiError(
                503, "storage_error", "the database is not open yet", hint="retry shortly"
            )
        return self.store

    def live_session(self, session_id: str) -> Any | None:
        """The manager's session of that id, or None."""
        if self._manager is None:
            return None
        try:
            return self._manager.get(session_id)
        except self.not_found:
            return None

    def live_snapshots(self) -> list[dict[str, Any]]:
        if self._manager is None:
            return []
        return [s.snapshot() if hasattr(s, "snapshot") else dict(s) for s in self._manager.list()]

    def live_result(self, session_id: str) -> dict[str, Any] | None:
        if self._manager is None:
            return None
        try:
            return self._manager.result(session_id)
        except Exception:  # not fitted, gone: no figure
            return None

    def stored_snapshot(self, session_id: str) -> dict[str, Any] | None:
        """A session known only from the database, shaped like a snapshot."""
        if self.store is None:
            return None
        row = self.store.get_session(session_id)
        if row is None:
            return None
        snap = stored_snapshot(row, self.store)
        write = stored_write(self.store.list_param_writes(session_id))
        if write is not None:
            snap["write"] = write
        return snap


def stored_snapshot(row: dict[str, Any], store: Store | None = None) -> dict[str, Any]:
    device: dict[str, Any] = {"string": row.get("device_string", "")}
    if store is not None and row.get("device_id") is not None:
        dev = store.get_device(row["device_id"]) or {}
        device.update(
            {k: dev.get(k) for k in ("kind", "unique_id", "firmware", "name") if k in dev}
        )
    return {
        "id": row["id"],
        "state": row["state"],
        "device": device,
        "serial": row.get("serial", ""),
        "operator": row.get("operator", ""),
        "plan": row.get("plan", ""),
        "station_id": row.get("station_id", ""),
        "prompt": None,
        "progress": None,
        "error": row.get("error"),
        "created_at": row.get("created_at"),
        "updated_at": row.get("updated_at"),
        "stored": True,
    }


def stored_write(rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The snapshot's ``write`` part rebuilt from the stored parameter writes.

    After a restart the session object is gone but every write, rollback and
    save is in the database, so a reloaded page can still say what was written
    and what was put back. None when the session wrote nothing.
    """
    if not rows:
        return None
    writes = [
        {k: r.get(k) for k in ("name", "old", "new", "read_back", "ok")}
        for r in rows
        if r.get("kind") == "write"
    ]
    # rows are in the order they happened, which is the live list's order (newest
    # write restored first); a rollback row stores the restored value as `new`
    rollback = [
        {"name": r["name"], "value": r.get("new"), "ok": bool(r.get("ok")), "message": None}
        for r in rows
        if r.get("kind") == "rollback"
    ]
    saved = any(r.get("kind") == "save" and r.get("ok") for r in rows)
    ok = bool(writes) and all(w["ok"] for w in writes) and saved and not rollback
    return {
        "ok": ok,
        "writes": writes,
        "rolled_back": bool(rollback) and all(r["ok"] for r in rollback),
        "reason": None,
        "rollback": rollback,
        "stored": True,
    }


def get_services(request: Request) -> Services:
    return request.app.state.services
