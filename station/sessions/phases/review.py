"""Review: show the result and wait for the operator's confirmation to write."""

from __future__ import annotations

from typing import TYPE_CHECKING

from station.sessions.failures import Failure
from station.sessions.session import copy_json

if TYPE_CHECKING:
    from station.sessions.session import Session


def run(s: Session) -> None:
    s.set_state("review", "fitted")
    s.events.publish("review", copy_json(s.review), s.t_device)
    writable = all(st.write_plan is not None for st in s.streams)
    if not writable:
        s.set_prompt("Review the result (this device stores no parameters)", None)
    else:
        s.set_prompt("Review the result, then confirm the write to the device", None)
    while not s.write_requested.is_set():
        s.link.pump(record=False)  # type: ignore[union-attr]
    if not writable:
        raise Failure(
            "unsupported",
            "this device stores no calibration parameters",
            "export the record instead (GET /api/calibrations/{id}/export)",
        )
