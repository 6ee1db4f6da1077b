"""Fixture runs (DESIGN section 12): several devices in one fixture, one pose sequence.

A :class:`FixtureRun` owns one :class:`~station.sessions.sequencer.PoseSequencer`
and one :class:`~station.sessions.session.Session` per slot (created through
:meth:`SessionManager.create` with the shared sequencer and the slot's
rotation body → fixture). The sequence starts once every slot has connected
and warmed up (or failed); a pose is accepted when every live slot is still at
it. Each session then fits, reviews, writes and verifies on its own: a slot
that fails leaves the sequence (``leave``) and the others go on.

Prompts carry the fixture's motion as a quaternion (:mod:`station.sessions.quaternions`).
A *robot* run is gated: a pose is decided only after :meth:`FixtureRun.at_pose`
(the robot says it is there), so stops on the way do not count.

Thread-safe. Runs live in memory (their sessions and records are stored as usual).
"""

from __future__ import annotations

import contextlib
import logging
import secrets
import threading
import time
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from station.sessions.errors import BadRequest, InvalidState, SessionError
from station.sessions.events import EventBus, utc_now_iso
from station.sessions.plans import DEFAULT_PLANS_DIR, Plan
from station.sessions.quaternions import matrix_to_quat, parse_rotation, rotation_between
from station.sessions.sequencer import PoseSequencer
from station.sessions.session import TERMINAL, Session
from station.sessions.stream import StillRun

log = logging.getLogger(__name__)

MAX_SLOTS = 32
#: wall s the run's monitor waits between looks at its sessions
MONITOR_PERIOD_S = 0.05
#: the longest an at-pose or write call may wait (wall s)
MAX_WAIT_S = 120.0
_BEFORE_COLLECT = ("connecting", "warmup", "reconnecting")
_BEFORE_REVIEW = ("connecting", "warmup", "collecting", "fitting", "reconnecting")


class RunNotFound(SessionError):
    """No fixture run of that id on this station (runs live in memory)."""

    code = "run_not_found"

    def __init__(self, run_id: str) -> None:
        super().__init__(
            f"no fixture run {run_id!r}",
            hint="list the runs with GET /api/runs; runs are kept in memory until a restart "
            "(their sessions and records stay in the database)",
        )


class RunsUnavailable(SessionError):
    """The station's session engine cannot run fixtures (e.g. a test double)."""

    code = "sessions_unavailable"


@dataclass
class CreateRun:
    """A run request. ``devices``: one device per slot (as a session's ``device``);
    ``serials``: the units' serials by slot (optional, else the devices' ids);
    ``slots``: rotations body → fixture by slot (quaternion [w, x, y, z] or 3×3),
    overriding the plan's ``[fixture] slots``; ``robot``: gate poses on at-pose."""

    devices: list[Any]
    serials: list[str] = field(default_factory=list)
    plan: str | None = None
    product: str | None = None
    slots: list[Any] | None = None
    operator: str = ""
    poses: int | None = None
    warmup_s: float | None = None
    robot: bool = False
    gyro_bias: str | None = None
    reconnect_s: float | None = None


def fixture_layout(plan_name: str, plans_dir: Path | str | None) -> dict[str, Any]:
    """The plan's ``[fixture]`` table: ``slots`` (rotations body → fixture) and ``frame``
    (a rotation applied after each slot's: jig frame → the robot's fixture frame)."""
    folder = Path(plans_dir) if plans_dir is not None else DEFAULT_PLANS_DIR
    path = folder / f"{plan_name}.toml"
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError):
        return {}  # load_plan already said what is wrong with an unreadable plan
    table = data.get("fixture") or {}
    if not isinstance(table, dict):
        raise BadRequest(f"{path.name}: [fixture] must be a table")
    return table


def slot_rotations(
    n: int, requested: list[Any] | None, layout: Mapping[str, Any], plan_name: str
) -> list[np.ndarray]:
    """(3, 3) body → fixture rotation of each of ``n`` slots (request, else plan, else identity)."""
    frame = np.eye(3)
    if layout.get("frame") is not None:
        frame = parse_rotation(layout["frame"], f"plan {plan_name}: fixture.frame")
    if requested is not None:
        if not isinstance(requested, list) or len(requested) != n:
            raise BadRequest(
                f"slots must give one rotation per device ({n}), not {requested!r}",
                hint="leave slots out to use the plan's, or give [w, x, y, z] per device",
            )
        return [frame @ parse_rotation(r, f"slots[{i}]") for i, r in enumerate(requested)]
    planned = layout.get("slots")
    if planned is None:
        return [frame.copy() for _ in range(n)]
    if not isinstance(planned, list) or len(planned) < n:
        raise BadRequest(
            f"plan {plan_name} has {len(planned) if isinstance(planned, list) else 0} fixture "
            f"slots, the run has {n} devices",
            hint="use a plan with enough slots, or give the rotations in 'slots'",
        )
    return [
        frame @ parse_rotation(r, f"plan {plan_name}: fixture.slots[{i}]")
        for i, r in enumerate(planned[:n])
    ]


class FixtureRun:
    """One run. Listener of its sequencer (poses, prompts); a monitor thread follows
    the slots' sessions, publishes run events and ends the event stream."""

    def __init__(
        self,
        run_id: str,
        plan: Plan,
        sequencer: PoseSequencer,
        *,
        product: str | None,
        robot: bool,
        operator: str,
        manager: Any,
    ) -> None:
        self.id = run_id
        self.plan = plan
        self.sequencer = sequencer
        self.product = product
        self.robot = robot
        self.operator = operator
        self.manager = manager
        self.created_at = utc_now_iso()
        self.started_wall = time.monotonic()
        self.ended_wall: float | None = None
        self.sessions: list[Session] = []
        self.rotations: list[np.ndarray] = []
        self.events = EventBus(run_id, self.snapshot)
        self._cond = threading.Condition()
        self.prompt: dict[str, Any] = {
            "seq": 0,
            "text": "Hold the fixture still: the devices are connecting and warming up",
            "target": None,
            "rotation": None,
        }
        self.decisions: list[dict[str, Any]] = []
        self._progress: dict[str, Any] = {
            "poses_done": 0,
            "poses_needed": plan.poses,
            "coverage": {"score": 0.0, "worst_parameter": None},
        }
        self.state = "starting"
        self.cancel_requested = False
        self._slot_states: list[str] = []
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------- sequencer listener
    # called with the sequencer's lock held: no calls back into it
    def on_pose_accepted(self, pose: dict[str, Any], runs: dict[str, StillRun]) -> None:
        entry = {
            "result": "accepted",
            "prompt": self.prompt["seq"],
            "pose": {k: pose[k] for k in ("index", "gravity", "text") if k in pose},
            "reason": None,
            "text": pose.get("text", ""),
        }
        if pose.get("kind") == "warmup":
            entry["result"] = "warmup"
        progress = self.sequencer.progress()  # re-entrant: we are called under its lock
        with self._cond:
            self._progress = progress
        self._decide(entry)
        self.events.publish("pose_accepted", {"run": self.id, **entry["pose"]})

    def on_pose_rejected(self, reason: str, text: str) -> None:
        entry = {
            "result": "rejected",
            "prompt": self.prompt["seq"],
            "pose": None,
            "reason": reason,
            "text": text,
        }
        self._decide(entry)
        self.events.publish("pose_rejected", {"run": self.id, "reason": reason, "text": text})

    def on_prompt(self, text: str, target: np.ndarray | None) -> None:
        rotation = None if target is None else self.sequencer.prompt_rotation(target)
        with self._cond:
            self.prompt = {
                "seq": self.prompt["seq"] + 1,
                "text": text,
                "target": None if target is None else [round(float(x), 6) for x in target],
                "rotation": rotation,
            }
            prompt = dict(self.prompt)
            self._cond.notify_all()
        self.events.publish("prompt", {"run": self.id, **prompt})

    def _decide(self, entry: dict[str, Any]) -> None:
        with self._cond:
            entry["at"] = utc_now_iso()
            self.decisions.append(entry)
            del self.decisions[:-200]
            self._cond.notify_all()

    # ------------------------------------------------------------- snapshot
    def snapshot(self) -> dict[str, Any]:
        """The run as docs/contracts.md ("Fixture runs") describes it."""
        slots = [self._slot_summary(i, s) for i, s in enumerate(self.sessions)]
        with self._cond:
            prompt = dict(self.prompt)
            last = dict(self.decisions[-1]) if self.decisions else None
            state = self.state
        with self._cond:
            progress = dict(self._progress)  # coverage is costly: computed once per pose
        progress["hold"] = round(self.sequencer.hold_fraction(), 3)
        by_state: dict[str, int] = {}
        for slot in slots:
            by_state[slot["state"]] = by_state.get(slot["state"], 0) + 1
        results = [slot["result"] for slot in slots]
        end = self.ended_wall if self.ended_wall is not None else time.monotonic()
        return {
            "id": self.id,
            "state": state,
            "created_at": self.created_at,
            "elapsed_s": round(end - self.started_wall, 3),
            "plan": self.plan.name,
            "product": self.product,
            "robot": self.robot,
            "operator": self.operator,
            "prompt": prompt,
            "live": self._live(prompt.get("target")),
            "last_decision": last,
            "progress": progress,
            "slots": slots,
            "summary": {
                "slots": len(slots),
                "by_state": by_state,
                "verified": results.count("verified"),
                "written": results.count("written"),
                "failed": results.count("failed"),
                "cancelled": results.count("cancelled"),
            },
        }

    def _slot_summary(self, index: int, session: Session) -> dict[str, Any]:
        with session.lock:
            state = session.state
            review = session.review or {}
            verify = session.verify
            write = session.write_result
            error = None if session.error is None else dict(session.error)
            serial = session.cfg.serial
            ids = list(session.calibration_ids)
            live = dict(session.live_view)
            info = session.info
        result = None
        if state == "done":
            result = "verified" if (verify or {}).get("ok") else "written"
        elif state in ("failed", "cancelled"):
            result = state
        return {
            "slot": index,
            "session": session.id,
            "device": session.cfg.device,
            "serial": serial,
            "unique_id": getattr(info, "unique_id", None),
            "rotation": matrix_to_quat(self.rotations[index]),
            "state": state,
            "result": result,
            "still": bool(live.get("still")),
            "gravity": live.get("gravity"),
            "review": None
            if not review
            else {"pass": review.get("pass"), "writable": review.get("writable")},
            "write": None if write is None else {"ok": write.get("ok")},
            "verify": None if verify is None else {"ok": verify.get("ok")},
            "error": error,
            "calibration_ids": ids,
        }

    def _live(self, target: Any) -> dict[str, Any]:
        """Mean live gravity of the slots (fixture frame) and the motion from it to the target."""
        gs = []
        for s in self.sessions:
            if s.live:
                with s.lock:
                    g = s.live_view.get("gravity")
                if g is not None:
                    gs.append(g)
        if not gs:
            return {"gravity": None, "rotation": None}
        mean = np.mean(np.asarray(gs, float), axis=0)
        mean = mean / (np.linalg.norm(mean) or 1.0)
        rot = None
        if target is not None:
            rot = rotation_between(mean, target)
            rot["frame"] = "fixture"
        return {"gravity": [round(float(x), 5) for x in mean], "rotation": rot}

    # ------------------------------------------------------------- requests
    def at_pose(self, prompt: int | None = None, timeout_s: float = 30.0) -> dict[str, Any]:
        """The robot is at the prompted pose: wait (≤ ``timeout_s`` wall s) for the decision.

        ``prompt``: the ``seq`` of the prompt the robot answers; if that pose was
        accepted already the answer comes at once. Returns ``{"result":
        "accepted" | "rejected" | "pending", "reason", "text", "pose", "prompt"
        (the current prompt, the next one after an acceptance), "run" (state)}``.
        Raises InvalidState before the first prompt and once the sequence is over."""
        timeout_s = min(max(0.0, float(timeout_s)), MAX_WAIT_S)
        # our lock is taken inside the sequencer's (listener calls): never hold it while
        # calling the sequencer (arm, progress), or the two threads deadlock
        with self._cond:
            if prompt is not None:
                for entry in reversed(self.decisions):
                    if entry["prompt"] == prompt and entry["result"] == "accepted":
                        found = entry
                        break
                else:
                    found = None
            else:
                found = None
            seen = len(self.decisions)
            seen_last = self.decisions[-1] if self.decisions else None  # the log is trimmed
        if found is not None:
            return self._answer(found)  # that prompt's pose was accepted: say so again
        if not self.sequencer.collecting or self.sequencer.complete():
            # before the first prompt there is no pose to be at (the warm-up is the first)
            raise InvalidState("report a pose for a run", self.state, ("collecting",))
        self.sequencer.arm()
        deadline = time.monotonic() + timeout_s
        decided = None
        with self._cond:
            while True:
                fresh = self._after(seen_last, seen)
                fresh = [e for e in fresh if e["result"] in ("accepted", "rejected")]
                if fresh:
                    decided = fresh[0]
                    break
                left = deadline - time.monotonic()
                if left <= 0 or self.state not in ("starting", "collecting"):
                    break
                self._cond.wait(min(left, 0.5))
        if decided is not None:
            return self._answer(decided)
        return self._answer(
            {
                "result": "pending",
                "reason": None,
                "text": "no decision yet: hold the pose" if self.state == "collecting" else "",
                "pose": None,
            }
        )

    def _after(self, last: dict[str, Any] | None, seen: int) -> list[dict[str, Any]]:
        if last is None:
            return list(self.decisions)
        for i in range(len(self.decisions) - 1, -1, -1):
            if self.decisions[i] is last:
                return self.decisions[i + 1 :]
        return self.decisions[seen:]

    def _answer(self, entry: dict[str, Any]) -> dict[str, Any]:
        """The at-pose answer (call without our lock: progress takes the sequencer's)."""
        progress = self.sequencer.progress()
        with self._cond:
            prompt = dict(self.prompt)
        return {
            "result": entry["result"],
            "reason": entry.get("reason"),
            "text": entry.get("text", ""),
            "pose": entry.get("pose"),
            "prompt": prompt,
            "progress": progress,
            "run": self.state,
        }

    def finish(self) -> None:
        """Stop collecting now; every slot fits what it has."""
        if self.state not in ("collecting",):
            raise InvalidState("finish a run", self.state, ("collecting",))
        self.sequencer.finish()

    def write(
        self,
        *,
        force: bool = False,
        reboot: bool = True,
        wait_s: float = 30.0,
    ) -> list[dict[str, Any]]:
        """Write every slot in review, each on its own (confirm checked by the caller).

        Waits (≤ ``wait_s`` wall s) for slots still collecting or fitting to reach
        review or end. Per slot: ``{"slot", "session", "action": "writing" |
        "skipped", "state", "reason"}``. Raises InvalidState when no slot is in review."""
        deadline = time.monotonic() + min(max(0.0, float(wait_s)), MAX_WAIT_S)
        for s in self.sessions:
            while s.state in _BEFORE_REVIEW and time.monotonic() < deadline:
                s.wait_for(("review",), timeout=max(0.0, min(0.5, deadline - time.monotonic())))
        out = []
        for i, s in enumerate(self.sessions):
            entry = {"slot": i, "session": s.id, "action": "skipped", "state": s.state}
            if s.state != "review":
                entry["reason"] = f"not in review (state {s.state})"
            else:
                try:
                    self.manager.write(s.id, confirm=True, force=force, reboot=reboot)
                    entry["action"] = "writing"
                    entry["reason"] = None
                except SessionError as exc:  # a failed review, a read-only device: this slot
                    entry["reason"] = exc.message
                    entry["code"] = exc.code
            out.append(entry)
        if not any(e["action"] == "writing" for e in out) and not any(e.get("code") for e in out):
            raise InvalidState("write a run", self.state, ("review (at least one slot)",))
        self.events.publish("write", {"run": self.id, "slots": out})
        return out

    def cancel(self) -> None:
        if self.state in ("done", "cancelled"):
            raise InvalidState("cancel a run", self.state, ("any live state",))
        self.cancel_requested = True
        for s in self.sessions:
            if s.live:
                s.request_cancel("the fixture run was cancelled")

    def wait_done(self, timeout: float | None = None) -> bool:
        """Block until every slot has ended (True) or ``timeout`` wall s passed."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while self.state not in ("done", "cancelled"):
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return False
                self._cond.wait(left if left is not None else 1.0)
        return True

    # --------------------------------------------------------------- monitor
    def start(self) -> None:
        self._slot_states = [s.state for s in self.sessions]
        for s in self.sessions:
            s.start()
        self._thread = threading.Thread(target=self._monitor, name=f"run-{self.id}", daemon=True)
        self._thread.start()

    def _run_state(self, states: list[str]) -> str:
        if all(st in TERMINAL for st in states):
            return "cancelled" if self.cancel_requested else "done"
        live = [st for st in states if st not in TERMINAL]
        seq = self.sequencer
        if not seq.collecting:
            return "starting"
        if any(st in ("collecting", "reconnecting") for st in live) and not seq.complete():
            return "collecting"
        if any(st in ("writing", "verifying") for st in live):
            return "writing"
        if all(st == "review" for st in live):
            return "review"
        return "fitting"

    def _monitor(self) -> None:
        try:
            while True:
                states = [s.state for s in self.sessions]
                for i, (old, new) in enumerate(zip(self._slot_states, states, strict=True)):
                    if old != new:
                        self.events.publish(
                            "slot",
                            {"run": self.id, "slot": i, "session": self.sessions[i].id,
                             "from": old, "to": new},
                        )  # fmt: skip
                self._slot_states = states
                new_state = self._run_state(states)
                if new_state != self.state:
                    old_state = self.state
                    with self._cond:
                        self.state = new_state
                        if new_state in ("done", "cancelled"):
                            self.ended_wall = time.monotonic()
                        self._cond.notify_all()
                    self.events.publish("state", {"run": self.id, "from": old_state,
                                                  "to": new_state})  # fmt: skip
                if new_state in ("done", "cancelled"):
                    self.sequencer.leave(self.id)
                    return
                time.sleep(MONITOR_PERIOD_S)
        except Exception:  # the monitor must not die silently: the run would never end
            log.exception("fixture run %s: monitor failed", self.id)
            with self._cond:
                self.state = "done"
                self.ended_wall = time.monotonic()
                self._cond.notify_all()
        finally:
            self.events.close()


class RunManager:
    """The station's fixture runs, on top of its :class:`SessionManager`. Thread-safe."""

    def __init__(self, sessions: Any, *, keep: int = 50) -> None:
        self.sessions = sessions
        self.keep = keep
        self._lock = threading.Lock()
        self._runs: dict[str, FixtureRun] = {}

    def create(self, req: CreateRun) -> FixtureRun:
        """Validate, create one session per slot, then start them all. Raises BadRequest,
        UnknownProfile, UnknownPlan, BadDeviceString, DeviceBusy (nothing is started then)."""
        from station.sessions.manager import CreateSession

        m = self.sessions
        needed = ("resolve_device", "device_key", "_plan_for", "gravity", "plans_dir", "write")
        if not all(hasattr(m, name) for name in needed):
            raise RunsUnavailable(
                "this station's session engine cannot run fixtures",
                hint="start the station with its own session engine (station serve)",
            )
        devices = req.devices
        if not isinstance(devices, list) or not 1 <= len(devices) <= MAX_SLOTS:
            raise BadRequest(f"devices must list 1..{MAX_SLOTS} devices, one per fixture slot")
        n = len(devices)
        serials = list(req.serials or [])
        if len(serials) > n or not all(isinstance(x, str) for x in serials):
            raise BadRequest(f"serials must be at most {n} strings, one per slot")
        serials += [""] * (n - len(serials))
        filled = [x for x in serials if x]
        if len(set(filled)) != len(filled):
            raise BadRequest("two slots have the same serial", hint="one unit per slot")
        resolved = [m.resolve_device(d) for d in devices]
        keys = [m.device_key(text) for text, _, _ in resolved]
        if len(set(keys)) != n:
            dup = next(k for k in keys if keys.count(k) > 1)
            raise BadRequest(
                f"the device {dup!r} is in two slots",
                hint="every slot holds its own device (sim: give each its own seed)",
            )
        first = CreateSession(
            device=devices[0],
            poses=req.poses,
            warmup_s=req.warmup_s,
            plan=req.plan,
            product=req.product,
        )
        plan = m._plan_for(first, resolved[0][2])
        rotations = slot_rotations(n, req.slots, fixture_layout(plan.name, m.plans_dir), plan.name)
        run_id = f"r-{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}-{secrets.token_hex(3)}"
        seq = PoseSequencer(plan, m.gravity)
        seq.gated = bool(req.robot)
        run = FixtureRun(
            run_id,
            plan,
            seq,
            product=req.product,
            robot=bool(req.robot),
            operator=req.operator,
            manager=m,
        )
        run.rotations = rotations
        seq.listen(run_id, run)
        created: list[Session] = []
        try:
            for i, device in enumerate(devices):
                sreq = CreateSession(
                    device=device,
                    poses=req.poses,
                    warmup_s=req.warmup_s,
                    operator=req.operator,
                    serial=serials[i],
                    plan=plan.name,
                    gyro_bias=req.gyro_bias,
                    reconnect_s=req.reconnect_s,
                    product=req.product,
                )
                created.append(
                    m.create(
                        sreq,
                        sequencer=seq,
                        plan=plan,
                        run_id=run_id,
                        slot=i,
                        slot_rotation=rotations[i],
                        start=False,
                    )
                )
        except Exception:
            for s in created:  # never started: end them at once, freeing their devices
                s.request_cancel("the fixture run could not be created")
                s.start()
            raise
        seq.expect(s.id for s in created)
        run.sessions = created
        with self._lock:
            self._runs[run_id] = run
            ended = [r for r in self._runs.values() if r.state in ("done", "cancelled")]
            for old in ended[: max(0, len(ended) - self.keep)]:
                del self._runs[old.id]
        run.start()
        return run

    def get(self, run_id: str) -> FixtureRun:
        with self._lock:
            run = self._runs.get(run_id)
        if run is None:
            raise RunNotFound(run_id)
        return run

    def list(self) -> list[FixtureRun]:
        with self._lock:
            return list(self._runs.values())

    def close(self, timeout: float = 10.0) -> None:
        """Cancel the live runs (their sessions end through the session manager)."""
        for run in self.list():
            with contextlib.suppress(SessionError):
                run.cancel()
        deadline = time.monotonic() + timeout
        for run in self.list():
            run.wait_done(max(0.0, deadline - time.monotonic()))
