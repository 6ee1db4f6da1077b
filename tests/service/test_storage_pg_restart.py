"""A real PostgreSQL restart under a running session (issue 10, storage faults): the
server of this machine is stopped while the session collects and fits, and started
again. The session keeps its samples and goes on; every record it could not write is
written once the server is back, once each (nothing half-written, nothing twice).

Needs root and the Debian cluster tools (``pg_ctlcluster``) for the server the tests
use (``STATION_TEST_PG``, default 127.0.0.1:5432); skipped otherwise, or with
``STATION_TEST_PG_RESTART=0``. Other tests share that server: the server is down for
a few seconds at most, and only inside this test.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from urllib.parse import urlsplit

import pytest

from station.recordings.imurec import read_imurec
from station.sessions import CreateSession, SessionManager
from station.settings import Settings
from station.storage import Store

pytestmark = [pytest.mark.slow, pytest.mark.postgres, pytest.mark.timeout(240)]

DOWN_MAX_S = 8.0  # wall: the longest this test keeps the shared server down


def _cluster(pg_url: str) -> tuple[str, str]:
    """(version, name) of the local cluster serving ``pg_url``'s port, or skip saying why."""
    if os.environ.get("STATION_TEST_PG_RESTART", "1") == "0":
        pytest.skip("STATION_TEST_PG_RESTART=0: the PostgreSQL restart test is turned off")
    if os.geteuid() != 0:
        pytest.skip("restarting PostgreSQL needs root (pg_ctlcluster); run the tests as root")
    url = urlsplit(pg_url.replace("postgresql+psycopg://", "postgresql://"))
    if url.hostname not in ("127.0.0.1", "localhost", "::1"):
        pytest.skip(f"STATION_TEST_PG names another machine ({url.hostname}): not restarted")
    if shutil.which("pg_lsclusters") is None or shutil.which("pg_ctlcluster") is None:
        pytest.skip("no pg_lsclusters/pg_ctlcluster here (Debian's postgresql-common)")
    port = str(url.port or 5432)
    out = subprocess.run(["pg_lsclusters", "-h"], capture_output=True, text=True, timeout=20)
    for line in out.stdout.splitlines():
        f = line.split()
        if len(f) >= 4 and f[2] == port and f[3] == "online":
            return f[0], f[1]
    pytest.skip(f"no online local PostgreSQL cluster on port {port}: {out.stdout.strip()!r}")


def _ctl(version: str, name: str, action: str) -> None:
    subprocess.run(
        ["pg_ctlcluster", version, name, action, *(["-m", "fast"] if action == "stop" else [])],
        check=True,
        capture_output=True,
        timeout=60,
    )


def _wait(cond, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, what
        time.sleep(0.05)


def test_postgresql_restart_under_a_running_session_loses_no_record(pg_url, tmp_path: Path):
    version, name = _cluster(pg_url)
    settings = Settings(data_dir=tmp_path / "data", station_id="pg-restart")
    store = Store(pg_url)
    manager = SessionManager(settings, store, {})
    down = False
    try:
        s = manager.create(
            CreateSession(device="sim:?speed=60&seed=12", poses=14, warmup_s=15, serial="DUT-PG")
        )
        assert s.wait_for(("collecting",), 60), s.snapshot()
        _wait(lambda: s.snapshot()["progress"]["poses_done"] >= 12, 90, "12 poses")
        _ctl(version, name, "stop")
        down, t_down = True, time.monotonic()
        try:
            # the last poses, the fit and its record happen while the server is away
            _wait(lambda: s.store_errors > 0, DOWN_MAX_S, "a write missed the database")
            _wait(lambda: s.state != "collecting", max(0.5, DOWN_MAX_S - 2), "left collecting")
        finally:
            _ctl(version, name, "start")
            down = False
        down_s = time.monotonic() - t_down
        print(f"PostgreSQL down {down_s:.1f} s", file=sys.stderr)
        assert s.wait_for(("review",), 90), s.snapshot()
        snap = s.snapshot()
        assert snap["error"] is None
        assert any("written when the database is back" in w for w in snap["warnings"])
        rows = read_imurec(snap["recording"]["path"]).rows
        assert rows.shape[0] == snap["recording"]["samples"] > 0  # every sample on disk
        assert (rows[1:, 0] > rows[:-1, 0]).all()
        manager.write(s.id, confirm=True, force=True)
        assert s.wait_for(("done",), 90), (s.snapshot()["error"], s.snapshot()["warnings"])

        def written() -> bool:
            row = store.get_session(s.id)
            rows = store.list_calibrations(session_id=s.id)
            return bool(row and row["state"] == "done" and rows and rows[0]["outcome"])

        _wait(written, 60, "records written once the server is back")
        rows = store.list_calibrations(session_id=s.id)
        assert len(rows) == 1, rows  # written once, not once per retry
        assert rows[0]["outcome"] == "verified"
        writes = [w for w in store.list_param_writes(s.id) if w["kind"] == "write"]
        assert len(writes) == len(s.snapshot()["write"]["writes"]) == 24
        assert all(w["read_back"] is not None for w in writes), writes  # each row whole
    finally:
        if down:  # never leave the shared server down
            _ctl(version, name, "start")
        manager.close(timeout=10)
        store.close()
