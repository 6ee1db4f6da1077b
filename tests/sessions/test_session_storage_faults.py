"""Storage faults: the database goes away under a running session and comes back; the data
folder cannot take the recording. The session keeps its samples or fails cleanly, and every
record is written once the database is back (nothing half-written)."""

from __future__ import annotations

import threading

from session_helpers import poll, wait_state

from station.sessions import CreateSession


class FlakyStore:
    """The real store behind a switch: while ``down``, every call fails as a lost server."""

    def __init__(self, store) -> None:
        self._store = store
        self.down = threading.Event()
        self.refused = 0

    def __getattr__(self, name):
        real = getattr(self._store, name)
        if not callable(real):
            return real

        def call(*args, **kwargs):
            if self.down.is_set():
                self.refused += 1
                raise ConnectionError("database server closed the connection")
            return real(*args, **kwargs)

        return call


def test_the_database_going_away_and_back_loses_no_record(make_manager, store):
    flaky = FlakyStore(store)
    m = make_manager()
    m.store = flaky
    s = m.create(CreateSession(device="sim:?speed=100&seed=12", poses=14, warmup_s=15))
    assert wait_state(s, "collecting", timeout=60) == "collecting"
    flaky.down.set()  # the server restarts: state changes, the fit's record and writes miss it
    assert wait_state(s, "review", timeout=90) == "review"
    m.write(s.id, confirm=True, force=True)
    poll(lambda: s.state in ("verifying", "done", "failed"), timeout=60)
    assert flaky.refused > 0
    assert any("written when the database is back" in w for w in s.snapshot()["warnings"])
    flaky.down.clear()  # back
    assert wait_state(s, "done", timeout=60) == "done"
    poll(lambda: bool(store.list_calibrations(session_id=s.id)), timeout=30)
    rows = store.list_calibrations(session_id=s.id)
    assert len(rows) == 1 and rows[0]["outcome"] == "verified"
    writes = [w for w in store.list_param_writes(s.id) if w["kind"] == "write"]
    assert len(writes) == len(s.snapshot()["write"]["writes"]) == 24
    poll(lambda: store.get_session(s.id)["state"] == "done", timeout=30)


class _NoDisk:
    """A recording writer that keeps nothing; full after ``full_after`` samples (None:
    never), however the station batches them."""

    full_after: int | None = None

    def __init__(self, path, meta):
        self.n = 0

    def append(self, t, *a, **k):
        self.n += len(t)
        if self.full_after is not None and self.n > self.full_after:
            raise OSError(28, "No space left on device")

    def flush(self):
        pass

    def close(self):
        pass


def test_a_recording_that_cannot_be_written_fails_cleanly(make_manager, tmp_path):
    class FullDisk(_NoDisk):
        full_after = 2000  # ~20 device s

    m = make_manager(recording_factory=FullDisk)
    s = m.create(CreateSession(device="sim:?speed=100&seed=13", poses=14, warmup_s=15))
    assert wait_state(s, "failed", timeout=60) == "failed"
    err = s.snapshot()["error"]
    assert err["code"] == "recording_failed", err
    assert "No space left" in err["message"] and "free" in err["hint"]


def test_a_recording_gone_before_the_fit_fails_with_its_cause(make_manager, tmp_path):
    """The recording vanishes between collecting and the fit (a removed disk, a cleanup
    job): a typed failure naming the file, not an internal error."""
    Vanishing = _NoDisk  # nothing reaches the disk

    m = make_manager(recording_factory=Vanishing)
    s = m.create(CreateSession(device="sim:?speed=100&seed=13", poses=12, warmup_s=5))
    assert wait_state(s, "failed", timeout=90) == "failed"
    err = s.snapshot()["error"]
    assert err["code"] == "recording_failed", err
    assert "cannot read the session recording" in err["message"] and ".imurec" in err["message"]
