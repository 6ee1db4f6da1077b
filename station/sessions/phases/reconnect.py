"""Reconnecting (DESIGN section 6): the device went away during a live state; wait for it.

The session shows it plainly, tries to reopen the same connection until
``reconnect_s`` (wall) runs out, and accepts only the same device (same kind,
unique id and IMU ids). Then it goes back to the state it left: the live
detectors start again (stillness is re-checked: the run in progress is
discarded), the recordings go on in the same files (the gap is a gap between
poses), and the poses already accepted are kept.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

from drivers.errors import DeviceDisconnected, DeviceTimeout, DriverError
from station.sessions import detector as live
from station.states import RECONNECTABLE

if TYPE_CHECKING:
    from station.sessions.session import Session

RETRY_S = 0.5  # wall, between attempts to reopen
FLAP_S = 5.0  # wall: lost again sooner than this after resuming continues the same wait


def run(s: Session, exc: DriverError) -> None:
    """Wait for the device; return once it streams again, else raise."""
    left_state = s.state
    if left_state not in RECONNECTABLE or s.cfg.reconnect_s <= 0 or s.driver is None:
        raise exc
    driver = s.driver
    before = s.info.identity() if s.info is not None else None
    t_lost = max((st.t_device or 0.0) for st in s.streams) if s.streams else None
    deadline = time.monotonic() + s.cfg.reconnect_s
    prev = s.reconnect_info or {}
    if prev.get("_resumed_wall") is not None and time.monotonic() - prev["_resumed_wall"] < FLAP_S:
        # lost again right after coming back: a flapping link shares one wait, not a new one
        deadline = prev.get("_deadline_wall", deadline)
    with s.lock:
        s.reconnect_info = {
            "from": left_state,
            "reason": exc.message,
            "timeout_s": s.cfg.reconnect_s,
            "attempts": 0,
            "last_error": None,
            "t_device_lost": t_lost,
            "_deadline_wall": deadline,
        }
    # the prompt first: whoever reads the state `reconnecting` reads its prompt with it
    s.set_prompt(
        "The device was disconnected. Plug it back in (same device): the session will "
        f"continue where it was, poses kept. Waiting up to {s.cfg.reconnect_s:g} s.",
        None,
        kind="reconnect",
    )
    s.set_state("reconnecting", f"device lost: {exc.message}")
    s.events.publish("reconnecting", dict(s.reconnect_info or {}), s.t_device)
    info = None
    while time.monotonic() < deadline:
        s.check_cancel()
        with s.lock:
            s.reconnect_info["attempts"] += 1  # type: ignore[index]
        try:
            candidate = driver.reconnect()
        except DriverError as err:
            with s.lock:
                s.reconnect_info["last_error"] = err.message  # type: ignore[index]
            time.sleep(RETRY_S)
            continue
        if before is not None and candidate.identity() != before:
            other = candidate.unique_id or candidate.kind
            msg = (
                f"a different device ({other}) answered, not {before.get('unique_id')}: "
                "plug in the device this session calibrates"
            )
            with s.lock:
                s.reconnect_info["last_error"] = msg  # type: ignore[index]
            s.events.publish("reconnect_refused", {"text": msg}, s.t_device)
            s.set_prompt(msg, None, kind="reconnect")
            time.sleep(RETRY_S)
            continue
        info = candidate
        break
    if info is None:
        last = (s.reconnect_info or {}).get("last_error")
        raise DeviceDisconnected(
            f"the device did not come back within {s.cfg.reconnect_s:g} s"
            + (f" (last try: {last})" if last else ""),
            hint="the poses collected so far are kept with the session: reconnect the device "
            "and start a new session, or fit what was collected",
        )
    driver.set_corrected_output(False)
    driver.start(s.cfg.rate_hz)
    for stream in s.streams:
        stream.detector = live.LiveDetector(stream.window)
        stream.run = None
        stream.still = False
        if stream.warm is not None and not stream.warm.done:
            stream.warm.attempt = None  # a warm-up must be still without a break
        # a device powered by its cable (USB serial, a CAN node on the adapter's supply)
        # restarts when plugged back in: the link's first samples tell, a restarted clock
        # is shifted to continue after the recording, and the seam is a break between
        # poses either way (DeviceLink._continue_clock)
        stream.resume_t = stream.t_device
    if s.link is not None and not any(st.t_device is not None for st in s.streams):
        s.link.breaks.append((t_lost or 0.0, float("nan")))
    with s.lock:
        s.reconnect_info["resumed"] = True  # type: ignore[index]
        s.reconnect_info["_resumed_wall"] = time.monotonic()  # type: ignore[index]
    s.set_state(left_state, "device back")
    s.events.publish("reconnected", dict(s.reconnect_info or {}), s.t_device)
    if left_state == "collecting":
        s.sequencer.offer(s.pid(s.streams[0]), None)
        s.set_prompt(s.sequencer.prompt_text, s.sequencer.prompt_target)


__all__ = ["DeviceTimeout", "run"]
