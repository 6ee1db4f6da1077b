"""Reconnecting (DESIGN section 6): the device went away during a live state; wait for it.

The session shows it plainly, tries to reopen the same connection until
``reconnect_s`` (wall) runs out, and accepts only the same device (same kind,
unique id and IMU ids). Then it goes back to the state it left: the live
detectors start again (stillness is re-checked: the run in progress is
discarded), the recordings go on in the same files (the gap is a gap between
poses), and the poses already accepted are kept.

A device known only by its port (``DeviceInfo.identity_source == "port"``: a plain
CSV serial IMU, a DBC IMU without a serial signal, a vehicle without a UID) has the
identity of any unit of its type on that port. Its *reading signature* tells them
apart (:mod:`station.sessions.signature`): once the session has poses enough, the
unit back must read gravity, still for a second, as its poses so far predict. The
samples of that check are not recorded (the seam stays where the device went away);
another unit is refused as a different device is.
"""

from __future__ import annotations

import contextlib
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from drivers.errors import DeviceDisconnected, DeviceTimeout, DriverError
from station.sessions import detector as live
from station.sessions.signature import MIN_POSES, fit_signature
from station.states import RECONNECTABLE

if TYPE_CHECKING:
    from station.sessions.session import Session

RETRY_S = 0.5  # wall, between attempts to reopen
FLAP_S = 5.0  # wall: lost again sooner than this after resuming continues the same wait
CHECK_S = 30.0  # wall: how long the reading check waits for the unit to be held still
CHECK_STILL_S = 1.0  # device s of still samples the reading check averages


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
            _refuse(s, msg)
            continue
        _restart_streams(s)
        verdict = reading_check(s, candidate, deadline)
        with s.lock:
            s.reconnect_info["reading_check"] = verdict  # type: ignore[index]
        if verdict.get("retry"):
            with s.lock:
                s.reconnect_info["last_error"] = verdict["why"]  # type: ignore[index]
            time.sleep(RETRY_S)
            continue
        if verdict.get("ok") is False:
            msg = refusal_text(verdict) + ": plug in the unit this session calibrates"
            _refuse(s, msg)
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
    for stream in s.streams:
        stream.detector = live.LiveDetector(stream.window)
        stream.run = None
        stream.still = False
        if stream.warm is not None and not stream.warm.done:
            stream.warm.attempt = None  # a warm-up must be still without a break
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


def _refuse(s: Session, msg: str) -> None:
    """Another device (or unit) answered: say so where the operator looks, wait, retry."""
    with s.lock:
        s.reconnect_info["last_error"] = msg  # type: ignore[index]
    s.events.publish("reconnect_refused", {"text": msg}, s.t_device)
    s.set_prompt(msg, None, kind="reconnect")
    time.sleep(RETRY_S)


def _restart_streams(s: Session) -> None:
    """Stream again, raw; the seam is where each stream's recording stopped."""
    assert s.driver is not None
    s.driver.set_corrected_output(False)
    s.driver.start(s.cfg.rate_hz)
    for stream in s.streams:
        # a device powered by its cable (USB serial, a CAN node on the adapter's supply)
        # restarts when plugged back in: the link's first samples tell, a restarted clock
        # is shifted to continue after the recording, and the seam is a break between
        # poses either way (DeviceLink._continue_clock)
        if stream.resume_t is None:
            stream.resume_t = stream.t_device


def reading_check(s: Session, info: Any, deadline: float) -> dict[str, Any]:
    """The reading signature of a device known only by its port (see the module text):
    ``{"checked": False, "why"}`` when it needs none or cannot be made, else
    ``{"checked": True, "ok", "imus": {instance: {"ok", "error", "limit", "poses"}}}``.
    A failed check leaves the streams as they were before it (nothing recorded)."""
    if getattr(info, "identity_source", "device") != "port":
        return {"checked": False, "why": "the device says who it is"}
    g = float(s.cfg.gravity)
    sigs = {}
    for stream in s.streams:
        means = [p["accel"] for p in stream.poses if p.get("accel") is not None]
        sig = fit_signature(np.asarray(means, float).reshape(-1, 3), g)
        if sig is not None:
            sigs[stream.instance] = sig
    if not sigs or s.link is None:
        return {
            "checked": False,
            "why": f"fewer than {MIN_POSES} poses spread enough to tell this unit from "
            "another of its type: accepted by where it is connected",
        }
    saved = [(st, st.t_device, st.t_offset, st.resume_t, st.clock_may_restart) for st in s.streams]
    n_breaks = len(s.link.breaks)
    s.set_prompt(
        "The device is back. Hold it still for a moment: the station checks it is the "
        "same unit before it goes on.",
        None,
        kind="reconnect",
    )
    by_inst = {st.instance: st for st in s.streams}
    dets = {i: live.LiveDetector(by_inst[i].window) for i in sigs}
    carried = {i: np.empty((0, 3)) for i in sigs}  # the still run at the end of the last batch
    done: dict[int, dict[str, Any]] = {}
    end = min(deadline, time.monotonic() + CHECK_S)
    try:
        with s.link.losses_raise():  # lost again: this attempt failed, the wait goes on
            while time.monotonic() < end and len(done) < len(sigs):
                s.check_cancel()
                out = s.link.pump(record=False) or {}
                for inst, batch in out.items():
                    if inst not in sigs or inst in done:
                        continue
                    stream = by_inst[inst]
                    dec = dets[inst].push(batch.t, batch.accel, batch.gyro)
                    need = max(10, int(CHECK_STILL_S * stream.rate))
                    run, carried[inst] = _still_run(
                        carried[inst], dec.accel, dec.variance < stream.threshold, need
                    )
                    if run is not None:
                        noise = float(np.linalg.norm(run.std(axis=0))) / np.sqrt(len(run))
                        done[inst] = sigs[inst].check(run.mean(axis=0), g, noise)
    except DriverError as exc:
        lost, why = True, f"the device went away again during the check ({exc.message})"
    else:
        lost, why = False, "the device was not held still for a second"
    if lost:
        _restore(s, saved, n_breaks)
        return {"checked": False, "why": why, "retry": True}
    if len(done) < len(sigs):
        return {"checked": False, "why": why + f" within {CHECK_S:g} s: accepted unchecked"}
    ok = all(v["ok"] for v in done.values())
    if not ok:
        _restore(s, saved, n_breaks)
    return {"checked": True, "ok": ok, "imus": {str(k): v for k, v in done.items()}}


def _still_run(
    carried: np.ndarray, accel: np.ndarray, still: np.ndarray, need: int
) -> tuple[np.ndarray | None, np.ndarray]:
    """The first ``need`` samples (need, 3) of a still run, continuing the run ``carried``
    from earlier batches, or None and the run still open at the end of ``accel`` (n, 3)
    (``still`` (n,) bool per sample)."""
    a = np.concatenate([carried, accel])
    m = np.concatenate([np.ones(len(carried), bool), still])
    if not m.size:
        return None, carried
    edges = np.flatnonzero(np.diff(m.view(np.int8))) + 1
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [m.size]])
    keep = m[starts] & (ends - starts >= need)
    if keep.any():
        lo = int(starts[np.argmax(keep)])
        return a[lo : lo + need], np.empty((0, 3))
    return None, a[starts[-1] :] if m[-1] else np.empty((0, 3))


def refusal_text(verdict: dict[str, Any]) -> str:
    """What a failed :func:`reading_check` says: the worst IMU's miss and its limit."""
    worst = max(verdict["imus"].values(), key=lambda v: abs(v["error"]) - v["limit"])
    return (
        "a different unit seems to be connected: still, it reads gravity "
        f"{worst['error']:+.3f} m/s² off what this unit's {worst['poses']} poses "
        f"predict (the same unit stays within {worst['limit']:.3f})"
    )


def _restore(s: Session, saved: list, n_breaks: int) -> None:
    """The streams as before a reading check that failed: its samples never were."""
    for st, t_device, t_offset, resume_t, may_restart in saved:
        st.t_device, st.t_offset, st.resume_t, st.clock_may_restart = (
            t_device,
            t_offset,
            resume_t,
            may_restart,
        )
    if s.link is not None:
        del s.link.breaks[n_breaks:]
    with contextlib.suppress(DriverError):  # the next attempt reopens it anyway
        s.driver.stop()  # type: ignore[union-attr]


__all__ = ["DeviceTimeout", "run"]
