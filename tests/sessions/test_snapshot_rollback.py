"""The snapshot's ``write.rollback`` list: after a failed write, the snapshot alone
(what a reloaded page gets) says which parameters were put back, to what, and
which could not be."""

from __future__ import annotations

import json

import pytest
from session_helpers import run_to_review, wait_state

from drivers.sim import StationConvention
from station.sessions import CreateSession

pytestmark = pytest.mark.timeout(120)


def _failed_write(make_manager, fault: str, param: str) -> dict:
    m = make_manager()
    dev = f"sim:?speed=100&seed=5&{fault}={param}"
    s = run_to_review(m, CreateSession(device=dev, poses=14, warmup_s=15))
    m.write(s.id, confirm=True)
    assert wait_state(s, "failed") == "failed"
    snap = s.snapshot()
    json.dumps(snap)  # what GET /api/sessions/{id} sends
    return {"session": s, "snap": snap}


def test_refused_write_lists_every_restored_parameter_with_its_old_value(make_manager, store):
    run = _failed_write(make_manager, "refuse", "ACC_OFF_Y")
    s, snap = run["session"], run["snap"]
    write = snap["write"]
    assert snap["error"]["code"] == "write_refused"
    assert write["rolled_back"] is True
    rollback = write["rollback"]
    # the ones written before the refusal, newest first; the refused one was never written
    written = [w for w in write["writes"] if w["ok"]]
    assert written, write["writes"]
    assert [r["name"] for r in rollback] == [w["name"] for w in reversed(written)]
    assert "ACC_OFF_Y" not in {r["name"] for r in rollback}
    defaults = StationConvention().defaults()
    for r in rollback:
        assert set(r) == {"name", "value", "ok", "message"}
        assert r["ok"] is True and r["message"] is None
        assert r["value"] == pytest.approx(defaults[r["name"]], abs=1e-7)  # the old value
        old = next(w["old"] for w in write["writes"] if w["name"] == r["name"])
        assert r["value"] == old
    # the same as the live events and the stored rows say
    events = s.events.history("rollback")
    assert [{k: e[k] for k in ("name", "value", "ok", "message")} for e in events] == rollback
    stored = [w["name"] for w in store.list_param_writes(s.id) if w["kind"] == "rollback"]
    assert stored == [r["name"] for r in rollback]
    # the snapshot is a copy: changing it does not change the session
    rollback.clear()
    assert s.snapshot()["write"]["rollback"]


def test_a_parameter_that_cannot_be_restored_is_listed_as_failed_with_why(make_manager):
    # the firmware stores a wrong value for ACC_M22: its write and its restore both mismatch
    snap = _failed_write(make_manager, "mismatch", "ACC_M22")["snap"]
    write = snap["write"]
    assert snap["error"]["code"] == "write_mismatch"
    assert write["rolled_back"] is False
    by_name = {r["name"]: r for r in write["rollback"]}
    bad = by_name.pop("ACC_M22")
    assert bad["ok"] is False and bad["value"] == pytest.approx(1.0)
    assert "ACC_M22" in bad["message"] and bad["message"].strip()
    assert by_name and all(r["ok"] and r["message"] is None for r in by_name.values())


def test_a_write_that_never_failed_has_an_empty_rollback_list(make_manager):
    m = make_manager()
    s = run_to_review(m, CreateSession(device="sim:?speed=100&seed=11", poses=14, warmup_s=15))
    assert s.snapshot()["write"] is None  # nothing written yet
    m.write(s.id, confirm=True)
    assert wait_state(s, "done", "failed") == "done", s.snapshot()["error"]
    write = s.snapshot()["write"]
    assert write["ok"] is True and write["rollback"] == []
