"""Fixtures of the session tests: a SessionManager on a temporary data folder
with a real SQLite store, and helpers to drive sessions to a state."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from station.sessions import SessionManager
from station.settings import Settings
from station.storage import Store


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    return Settings(data_dir=tmp_path, station_id="test-station")


@pytest.fixture
def store(settings: Settings):
    s = Store(settings.resolved_database_url)
    yield s
    s.close()


@pytest.fixture
def make_manager(settings: Settings, store) -> Callable[..., SessionManager]:
    managers: list[SessionManager] = []

    def make(**kwargs) -> SessionManager:
        m = SessionManager(settings, store, {}, **kwargs)
        managers.append(m)
        return m

    yield make
    for m in managers:
        m.close(timeout=10)
