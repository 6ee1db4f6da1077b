"""The station's memory stays bounded (station/memory.py): few malloc arenas when it
serves, freed heap back to the OS when a session ends, old sessions compacted."""

from __future__ import annotations

import platform
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from session_fakes import FakeDriver, fake_device
from session_helpers import poll, wait_state

import station.sessions.session as session_module
from station.memory import release_free_memory
from station.sessions import CreateSession

pytestmark = pytest.mark.timeout(120)


glibc_only = pytest.mark.skipif(
    platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc only"
)
REPO = Path(__file__).resolve().parents[2]

# 8 threads allocating at once (as 8 sessions do), then glibc's count of arenas
THREADS = """
import threading
from station.memory import arena_count
def allocate_together(n=8):
    gate = threading.Barrier(n)
    def work():
        gate.wait()
        keep = [bytearray(1000) for _ in range(2000)]
        gate.wait()
    threads = [threading.Thread(target=work) for _ in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return arena_count()
"""


def run_python(code: str, tmp_path: Path, **env: str) -> str:
    """Run ``code`` in a fresh interpreter (arenas are per process); its stdout."""
    import os

    clean = {k: v for k, v in os.environ.items() if not k.startswith(("STATION_", "MALLOC_"))}
    proc = subprocess.run(
        [sys.executable, "-c", THREADS + textwrap.dedent(code)],
        cwd=REPO,
        env={**clean, "STATION_DATA_DIR": str(tmp_path / "data"), **env},
        capture_output=True,
        text=True,
        timeout=90,
    )
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


@glibc_only
def test_glibc_hands_free_pages_back() -> None:
    assert release_free_memory() is True


@glibc_only
def test_arena_cap_holds_for_threads_allocating_at_once(tmp_path) -> None:
    free = run_python("print(allocate_together())", tmp_path)
    capped = run_python(
        "from station.memory import limit_arenas\nprint(limit_arenas(2), allocate_together())",
        tmp_path,
    )
    assert int(free) > 2  # the test can tell: uncapped, the threads take arenas of their own
    assert capped.split() == ["2", "2"]


@glibc_only
@pytest.mark.parametrize(("env", "cap"), [({}, 2), ({"MALLOC_ARENA_MAX": "1"}, 1)])
def test_station_serve_caps_arenas_before_it_serves(tmp_path, env, cap) -> None:
    """The real `station serve` path up to the server's loop, which is replaced by 8
    threads allocating at once: they share the capped arenas (a MALLOC_ARENA_MAX given
    by whoever starts the station wins)."""
    from station.memory import ARENA_MAX

    assert ARENA_MAX == 2
    out = run_python(
        """
        import uvicorn
        from station.cli import main
        def fake_run(self, sockets=None):
            print("arenas", allocate_together())
            self.started = True
        uvicorn.Server.run = fake_run
        raise SystemExit(main(["serve", "--port", "0"]))
        """,
        tmp_path,
        **env,
    )
    assert out.split() == ["arenas", str(cap)]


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
        poll(lambda s=s: s.state in ("warmup", "collecting") and s.events.history("live"))
        m.cancel(s.id)
        assert wait_state(s, "cancelled") == "cancelled"
        ended.append(s)
    poll(lambda: ended[0].driver is None and ended[1].driver is None)
    assert ended[2].driver is not None  # the newest stays whole
    assert ended[2].events.history("live")  # with its live view
    for s in ended[:2]:
        assert s.link is None and all(st.detector is None for st in s.streams)
        # the 10 Hz live view is gone from the history; what happened is kept
        assert s.events.history("live") == []
        assert [e["to"] for e in s.events.history("state")][-1] == "cancelled"
        snap = s.snapshot()  # what the API reads still works, with the link's last counts
        assert snap["state"] == "cancelled" and snap["stats"]["samples"] > 0
        assert m.get(s.id) is s
