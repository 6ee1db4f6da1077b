"""End-to-end runs over the HTTP API (in-process app, real session engine) against
the simulated peers. Each test creates a session, lets the simulated operator
pose the device, fits, writes, verifies, and checks what the peer now holds."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from station.api.app import create_app
from station.settings import Settings


@pytest.fixture
def api(tmp_path: Path) -> Iterator[TestClient]:
    settings = Settings(data_dir=tmp_path / "data", station_id="e2e")
    with TestClient(create_app(settings), base_url="http://127.0.0.1") as client:
        yield client
