"""Helpers of the session tests: drive a session to a state, poll a condition."""

from __future__ import annotations

import time
from collections.abc import Callable

from station.sessions import CreateSession, Session, SessionManager


def wait_state(session: Session, *states: str, timeout: float = 60.0) -> str:
    """Wait for one of ``states`` (or an end); fail with the snapshot if it does not come."""
    ok = session.wait_for(states, timeout)
    snap = session.snapshot()
    assert ok, (
        f"wanted {states}, session is {snap['state']}: error={snap['error']} "
        f"progress={snap['progress']} live={snap['live']} stats={snap['stats']}"
    )
    return snap["state"]


def run_to_review(
    manager: SessionManager, request: CreateSession, timeout: float = 60.0
) -> Session:
    session = manager.create(request)
    wait_state(session, "review", timeout=timeout)
    return session


def poll(cond: Callable[[], bool], timeout: float = 30.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.02)
    raise AssertionError("condition not met in time")
