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


def test_older_ended_sessions_are_compacted_newest_kept_whole(make_manager, monkeypatch) -> None:
    import station.sessions.manager as manager_module

    monkeypatch.setattr(manager_module, "KEEP_WHOLE", 1)
    drivers = iter([FakeDriver(fake_device(seed=k)) for k in range(3)])
    m = make_manager(driver_factory=lambda device: next(drivers))
    ended = []
    for k in range(3):
        s = m.create(CreateSession(device=f"sim:?fake={k}", poses=14, warmup_s=10))
        poll(lambda s=s: s.state in ("warmup", "collecting"))
        m.cancel(s.id)
        assert wait_state(s, "cancelled") == "cancelled"
        ended.append(s)
    poll(lambda: ended[0].driver is None and ended[1].driver is None)
    assert ended[2].driver is not None  # the newest stays whole
    for s in ended[:2]:
        assert s.link is None and all(st.detector is None for st in s.streams)
        snap = s.snapshot()  # what the API reads still works, with the link's last counts
        assert snap["state"] == "cancelled" and snap["stats"]["samples"] > 0
        assert m.get(s.id) is s
