"""Reconnect and resume (DESIGN section 6, state ``reconnecting``): a pulled cable costs a wait,
not the session."""

from __future__ import annotations

from session_helpers import poll, wait_state

from station.recordings.imurec import read_imurec
from station.sessions import CreateSession


def _states(session) -> list[str]:
    return [e["to"] for e in session.events.history() if e["type"] == "state"]


def test_unplug_and_replug_while_collecting_keeps_every_pose(make_manager):
    m = make_manager()
    s = m.create(
        CreateSession(
            device="sim:?speed=100&seed=4&unplug_after=60&replug_s=1.5",
            poses=14,
            warmup_s=15,
            reconnect_s=30,
        )
    )
    # the wait may be short (1.5 s): on a loaded machine the state can be gone before this
    # thread looks, so the events tell that it happened and what the prompt said
    poll(lambda: "reconnecting" in _states(s) or s.state in ("failed", "review"), timeout=90)
    assert "reconnecting" in _states(s), s.snapshot()["error"]
    lost = next(e for e in s.events.history("state") if e["to"] == "reconnecting")
    poses_before = sum(
        1 for e in s.events.history() if e["type"] == "pose_accepted" and e["seq"] < lost["seq"]
    )
    assert poses_before >= 1
    # the reconnect prompt goes out with the state (just before it: a snapshot that reads
    # `reconnecting` reads its prompt too)
    prompts = [
        e
        for e in s.events.history()
        if e["type"] == "prompt" and e.get("kind") == "reconnect" and e["seq"] >= lost["seq"] - 1
    ]
    assert prompts and "Plug it back in" in prompts[0]["text"]
    assert wait_state(s, "review", timeout=120) == "review"
    snap = s.snapshot()
    assert snap["reconnect"]["resumed"] is True and snap["reconnect"]["attempts"] >= 2
    assert snap["progress"]["poses_done"] >= 14 >= poses_before
    states = _states(s)
    i = states.index("reconnecting")
    assert states[i - 1] == "collecting" and states[i + 1] == "collecting"
    rows = read_imurec(snap["recording"]["path"]).rows
    assert rows.shape[0] == snap["recording"]["samples"]  # one file across the gap
    t = rows[:, 0]
    assert (t[1:] >= t[:-1]).all()  # one monotonic device clock
    assert snap["review"] is not None


def test_device_that_does_not_come_back_fails_after_the_wait(make_manager):
    m = make_manager()
    s = m.create(
        CreateSession(
            device="sim:?speed=100&seed=5&unplug_after=40&replug_s=600",
            poses=14,
            warmup_s=15,
            reconnect_s=2,
        )
    )
    assert wait_state(s, "failed", timeout=90) == "failed"
    err = s.snapshot()["error"]
    assert err["code"] == "device_disconnected"
    assert "did not come back within 2 s" in err["message"]
    assert "reconnecting" in _states(s)
