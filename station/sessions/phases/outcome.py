"""Outcome: what the stored calibration records say happened (DESIGN section 7).

``verified`` (written, read back, and the device's own check passed), ``written``
(written and read back, not verified), ``rolled_back`` (a write failed and the old
values were put back), ``not_written`` (fitted only: discarded, cancelled, offline).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from station.sessions.session import Session


def of_session(s: Session, final_state: str) -> str:
    write = s.write_result or {}
    verify = s.verify or {}
    if write.get("ok"):
        return "verified" if final_state == "done" and verify.get("ok") else "written"
    if write.get("writes"):
        return "rolled_back" if write.get("rolled_back") else "written"
    return "not_written"


def settle(s: Session, final_state: str) -> None:
    """Store the outcome of every record of the session and tell the line."""
    ids = [st.calibration_id for st in s.streams if st.calibration_id is not None]
    outcome = of_session(s, final_state)
    _outcome_when_saved(s, outcome)
    if not ids:
        return
    if s.store is not None and hasattr(s.store, "set_outcome"):
        for cid in ids:
            s.store_call("set_outcome", cid, outcome)
    with s.lock:
        if s.record is not None:
            s.record["outcome"] = outcome
    publish = getattr(s.notifier, "publish_calibration", None)
    if publish is not None and s.store is not None:
        for cid in ids:  # each stored record with its outcome and verdict, to the line
            row = s.store_call("get_calibration", cid)
            if row is not None:
                publish(row)
        return
    s.notify(
        "calibration",
        {
            "outcome": outcome,
            "state": final_state,
            "calibration_ids": ids,
            "pass": (s.review or {}).get("pass"),
            "record": s.record,
        },
    )


def _outcome_when_saved(s: Session, outcome: str) -> None:
    """Records still waiting for the database get their outcome when they are saved."""
    store = s.store
    for i, (name, args, kwargs, on_result) in enumerate(list(s._store_pending)):
        if name != "save_calibration":
            continue

        def then(cid: object, first: object = on_result) -> None:
            if callable(first):
                first(cid)
            if cid is not None and hasattr(store, "set_outcome"):
                store.set_outcome(cid, outcome)

        s._store_pending[i] = (name, args, kwargs, then)
