"""The operator is never stranded: finishing too early keeps collecting, a pose that cannot be
reached and a warm-up that keeps restarting each raise a notice with the cause and a way out,
and the time remaining follows the pace."""

from __future__ import annotations

import pytest
from session_helpers import poll, wait_state

from station.sessions import CreateSession, TooFewPosesToFinish


def _events(session, kind):
    return [e for e in session.events.history() if e["type"] == kind]


def test_finish_below_the_minimum_explains_and_keeps_collecting(make_manager):
    m = make_manager()
    s = m.create(CreateSession(device="sim:?speed=50&seed=3", poses=24, warmup_s=15))
    assert wait_state(s, "collecting", timeout=60) == "collecting"
    with pytest.raises(TooFewPosesToFinish) as err:
        m.finish(s.id)
    assert err.value.code == "too_few_poses" and "keeps collecting" in err.value.message
    assert s.state == "collecting"  # nothing lost
    poll(lambda: s.snapshot()["progress"]["poses_done"] >= 13, timeout=60)
    m.finish(s.id)  # enough now
    assert wait_state(s, "review", timeout=60) == "review"


def test_a_pose_that_is_not_reached_raises_a_notice_with_cause_and_way_out(make_manager):
    m = make_manager()
    # the simulated operator holds its first pose for 10 minutes, whatever is prompted
    s = m.create(CreateSession(device="sim:?speed=100&seed=8&hold=600", poses=14, warmup_s=15))
    poll(lambda: bool(_events(s, "stuck")), timeout=60)
    notice = _events(s, "stuck")[0]
    assert notice["reason"] in ("wrong_orientation", "too_close")
    assert "more pose(s) are needed" in notice["text"]
    assert s.snapshot()["prompt"]["notice"]["reason"] == notice["reason"]
    progress = s.snapshot()["progress"]
    assert progress["remaining_s"] > 0 and progress["collecting_s"] >= 30
    m.cancel(s.id)


def test_a_warmup_that_keeps_restarting_says_why(make_manager):
    m = make_manager()
    # the simulated device moves every ~3 s: a 30 s warm-up can never complete
    s = m.create(
        CreateSession(device="sim:?speed=100&seed=9&warmup=3&hold=3", poses=14, warmup_s=30)
    )
    poll(lambda: bool(_events(s, "warmup_stuck")), timeout=60)
    notice = _events(s, "warmup_stuck")[0]
    assert notice["restarts"] == 3 and "firm surface" in notice["text"]
    assert s.state == "warmup"
    m.cancel(s.id)
