"""Freed heap goes back to the OS when a session ends (station/memory.py)."""

from __future__ import annotations

import platform

import pytest
from session_fakes import FakeDriver, fake_device
from session_helpers import poll, wait_state

import station.sessions.session as session_module
from station.memory import release_free_memory
from station.sessions import CreateSession

pytestmark = pytest.mark.timeout(120)


@pytest.mark.skipif(
    platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc only"
)
def test_glibc_hands_free_pages_back() -> None:
    assert release_free_memory() is True


def test_every_ended_session_releases_free_memory(make_manager, monkeypatch) -> None:
    calls: list[int] = []
    monkeypatch.setattr(session_module, "release_free_memory", lambda: calls.append(1) or True)
    drv = FakeDriver(fake_device(seed=3))
    m = make_manager(driver_factory=lambda device: drv)
    s = m.create(CreateSession(device="sim:?fake=1", poses=14, warmup_s=10))
    poll(lambda: s.state in ("warmup", "collecting"))
    assert calls == []  # not while it runs
    m.cancel(s.id)
    assert wait_state(s, "cancelled") == "cancelled"
    poll(lambda: calls == [1])
