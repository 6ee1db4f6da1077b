"""One pose sequence for many sensor streams (DESIGN sections 9 and 12).

The IMUs of one board and the devices of one fixture are moved together, so
they share one sequence of poses: one prompt at a time, and a pose is accepted
only when *every* participant is still at it, each measured on its own device
clock. Participants are streams (``"<session>/<imu>"``); each has a fixed
rotation ``R`` from its own (stored) frame to the sequence's frame — the board
rotation for a flight controller (prompts in the vehicle frame), the slot
rotation of a fixture plan (prompts in the fixture frame).

Thread-safe: session threads :meth:`offer` their current still runs after each
read; the last offer that makes every participant still long enough decides.
Listeners (one per session) hear accepted and rejected poses and prompts; they
are called with the sequencer's lock held and must not call back into it.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from station.jsonsafe import plain_json
from station.sessions.guidance import Guide, describe_direction
from station.sessions.plans import Plan
from station.sessions.stream import StillRun

#: participants must agree on the pose within this angle (IMUs of one board differ by
#: their raw misalignment, a few degrees at most; a wrong fixture slot by far more)
AGREEMENT_DEG = 12.0
#: one "moved too early" notice per this many wall seconds, whoever moved
REJECT_REPEAT_S = 1.0


class Listener(Protocol):
    def on_pose_accepted(self, pose: dict[str, Any], runs: dict[str, StillRun]) -> None: ...
    def on_pose_rejected(self, reason: str, text: str) -> None: ...
    def on_prompt(self, text: str, target: np.ndarray | None) -> None: ...


@dataclass
class _Participant:
    pid: str
    rotation: np.ndarray  # (3, 3) own frame → sequence frame
    run: StillRun | None = None
    warm: dict[str, Any] | None = None
    active: bool = True


@dataclass
class _Listener:
    key: str
    target: Listener
    pids: set[str] = field(default_factory=set)


class PoseSequencer:
    """The shared pose sequence. ``plan`` gives hold, separation, targets and pose count."""

    def __init__(self, plan: Plan, gravity: float = 9.80665) -> None:
        self.plan = plan
        self.guide = Guide(plan, gravity)
        self._lock = threading.RLock()
        self._participants: dict[str, _Participant] = {}
        self._listeners: dict[str, _Listener] = {}
        self.poses: list[dict[str, Any]] = []
        self._dirs = np.empty((0, 3))
        self.collecting = False
        self.prompt_target: np.ndarray | None = None
        self.prompt_text = ""
        self._last_reject_wall = -math.inf
        self.finished = False
        #: still samples behind each accepted pose (the slowest participant's): the
        #: adaptive stop's information per pose
        self._samples: list[float] = []
        #: ... as counted when each pose was accepted, and per pose the participants'
        #: whole still intervals once their runs ended (:meth:`pose_held`)
        self._accepted_samples: list[float] = []
        self._held: dict[int, dict[str, float]] = {}
        #: fixture runs: listener keys that must join (or leave) before collecting starts
        self._expected: set[str] = set()
        self._left: set[str] = set()
        #: gated (a robot's run): a pose is decided only after :meth:`arm` ("at pose")
        self.gated = False
        self._armed = False
        #: the gravity (sequence frame) the current prompt's target is reached from
        self.prompt_from: np.ndarray | None = None
        #: decisions so far (accepted + rejected): lets a waiter see that one happened
        self.decisions = 0
        #: the poses are enough (Guide.complete when the last was accepted or ended): no
        #: more poses are decided, however many still runs a late batch still holds
        self._enough = False

    # ----------------------------------------------------------- membership
    def join(self, listener_key: str, listener: Listener, pid: str, rotation: Any = None) -> None:
        """Add participant ``pid`` (frame rotation (3, 3), default identity) heard by ``listener``."""
        rot = np.eye(3) if rotation is None else np.asarray(rotation, float).reshape(3, 3)
        with self._lock:
            self._participants[pid] = _Participant(pid, rot)
            entry = self._listeners.setdefault(listener_key, _Listener(listener_key, listener))
            entry.pids.add(pid)

    def listen(self, listener_key: str, listener: Listener) -> None:
        """Hear poses and prompts without being a participant (a fixture run)."""
        with self._lock:
            self._listeners.setdefault(listener_key, _Listener(listener_key, listener))

    def expect(self, listener_keys: Any) -> None:
        """Collecting starts only once every one of ``listener_keys`` has joined (and
        warmed up) or left: a fast device must not start the sequence without the others."""
        with self._lock:
            self._expected |= set(listener_keys)

    def arm(self) -> None:
        """Gated runs: the robot says it is at the prompted pose; decide on the next
        still runs that hold long enough (runs under way count from their start)."""
        with self._lock:
            self._armed = True
            if self.collecting and not self.finished and not self._enough:
                active = self._active()
                runs = [p.run for p in active]
                if active and not any(
                    r is None or r.evaluated or r.duration < self.plan.hold_s for r in runs
                ):
                    self._evaluate(active)

    def leave(self, listener_key: str) -> None:
        """A session failed or ended: its participants no longer hold the others up."""
        with self._lock:
            self._left.add(listener_key)
            entry = self._listeners.pop(listener_key, None)
            if entry is None:
                self._maybe_start()  # an expected slot that never joined: stop waiting for it
                return
            for pid in entry.pids:
                part = self._participants.get(pid)
                if part is not None:
                    part.active = False
            self._maybe_start()

    def rotation(self, pid: str) -> np.ndarray:
        with self._lock:
            return self._participants[pid].rotation.copy()

    def _active(self) -> list[_Participant]:
        return [p for p in self._participants.values() if p.active]

    # -------------------------------------------------------------- warm-up
    def warm_done(
        self, pid: str, gravity: np.ndarray, t: tuple[float, float], samples: float | None = None
    ) -> None:
        """``pid`` finished its warm-up still at ``gravity`` (own frame), ``samples`` long."""
        with self._lock:
            self._participants[pid].warm = {
                "gravity": np.asarray(gravity, float),
                "t": t,
                "n": samples,
            }
            self._maybe_start()

    def _maybe_start(self) -> None:
        if self.collecting:
            return
        if any(k not in self._listeners and k not in self._left for k in self._expected):
            return  # a device of the fixture has not connected yet
        active = self._active()
        if not active or any(p.warm is None for p in active):
            return
        self.collecting = True
        dirs = np.array([p.rotation @ p.warm["gravity"] for p in active])  # type: ignore[index]
        g = _unit(dirs.mean(axis=0))
        pose = {
            "index": 0,
            "gravity": [round(float(x), 6) for x in g],
            "kind": "warmup",
            "text": "Warmup done: the still start counts as the first pose",
            "t": {p.pid: [round(p.warm["t"][0], 4), round(p.warm["t"][1], 4)] for p in active},  # type: ignore[index]
        }
        counts = [p.warm.get("n") for p in active]  # type: ignore[union-attr]
        self._pending_samples = (
            float(min(counts)) if counts and all(c for c in counts) else self.guide.samples_per_pose
        )
        self._append(pose, {})
        self._prompt_next()

    # ------------------------------------------------------------ collecting
    @property
    def dirs(self) -> np.ndarray:
        with self._lock:
            return self._dirs.copy()

    def progress(self) -> dict[str, Any]:
        with self._lock:
            dirs = self._dirs.copy()
            out: dict[str, Any] = {
                "poses_done": self.guide.poses_done(dirs),
                "poses_needed": self.guide.poses_needed,
                "coverage": self.guide.coverage(dirs),
                "tiles": self.tiles(),
            }
            try:
                out["uncertainty"] = plain_json(self.guide.uncertainty(dirs, self._sample_array()))
                out["poses_to_go"] = int(
                    self.guide.poses_to_go(dirs, self.prompt_target, self._sample_array())
                )
            except Exception:  # an estimate only: the session goes on without it
                pass
            return out

    def uncertainty(self) -> dict[str, Any] | None:
        """The guide's predicted 1σ from the poses and their still samples so far."""
        with self._lock:
            try:
                return plain_json(self.guide.uncertainty(self._dirs, self._sample_array()))
            except Exception:  # an estimate only
                return None

    def tiles(self) -> list[dict[str, Any]]:
        """The plan's named poses (done / current / to do) for the page; [] without names."""
        with self._lock:
            try:
                return plain_json(self.guide.tiles(self._dirs, self.prompt_target))
            except Exception:
                return []

    def orientation_hint(self, gravity: np.ndarray) -> dict[str, Any] | None:
        with self._lock:
            try:
                return plain_json(self.guide.orientation_hint(gravity, self.prompt_target))
            except Exception:
                return None

    def _sample_array(self) -> np.ndarray | None:
        return np.asarray(self._samples, float) if len(self._samples) == len(self._dirs) else None

    def complete(self) -> bool:
        with self._lock:
            if self.finished or self._enough:
                return True
            return self.collecting and self.guide.complete(self._dirs, self._sample_array())

    def hold_fraction(self) -> float:
        """How far the slowest participant is into the hold (0 when any is moving)."""
        with self._lock:
            runs = [p.run for p in self._active()]
            if not runs or any(r is None or r.evaluated for r in runs):
                return 0.0
            return min(1.0, min(r.duration for r in runs) / self.plan.hold_s)  # type: ignore[union-attr]

    def offer(self, pid: str, run: StillRun | None) -> None:
        """``pid``'s current still run (None: moving); decides when everyone is still."""
        with self._lock:
            part = self._participants.get(pid)
            if part is None:
                return
            part.run = run
            if not self.collecting or self.finished or self._enough:
                return
            if self.gated and not self._armed:
                return
            active = self._active()
            runs = [p.run for p in active]
            if any(r is None or r.evaluated or r.duration < self.plan.hold_s for r in runs):
                return
            self._evaluate(active)

    def pose_held(self, pid: str, index: int, samples: float, *, extends: bool = False) -> None:
        """``pid``'s still run of accepted pose ``index`` ended after ``samples`` still
        samples (``extends``: samples after those counted at acceptance, the warm-up's run
        going on). The adaptive stop counts each pose's whole still interval, as the fit
        does (the operator stays still while reacting to the next prompt); reaching the
        target that way ends the sequence now, without the pose being turned to."""
        with self._lock:
            if not 0 <= index < len(self._samples):
                return
            accepted = self._accepted_samples[index]
            n = accepted + float(samples) if extends else max(accepted, float(samples))
            held = self._held.setdefault(index, {})
            held[pid] = n
            self._samples[index] = max(accepted, min(held.values()))
            if (
                self.collecting
                and not self.finished
                and not self._enough
                and self.guide.plan.adaptive
                and self.guide.complete(self._dirs, self._sample_array())
            ):
                self._enough = True
                self._prompt(
                    "Enough poses: the calibration reaches its target. Keep the device still "
                    "while the station fits",
                    None,
                )

    def moved_early(self, pid: str, held_s: float) -> None:
        """``pid``'s run ended after ``held_s`` still but before the pose was accepted."""
        with self._lock:
            if self.gated and not self._armed:
                return  # a robot on its way: it has not said it is at the pose
            now = time.monotonic()
            if now - self._last_reject_wall < REJECT_REPEAT_S:
                return
            self._last_reject_wall = now
            self._reject(
                "moved_too_early",
                f"Moved after {held_s:.1f} s: hold each pose still for "
                f"{self.plan.hold_s:g} s until it is accepted",
            )

    def _evaluate(self, active: list[_Participant]) -> None:
        self._armed = False  # one decision per "at pose"
        runs = {p.pid: p.run for p in active}
        for r in runs.values():
            r.evaluated = True  # type: ignore[union-attr]
        dirs_now = np.array([p.rotation @ p.run.gravity for p in active])  # type: ignore[union-attr]
        g = _unit(dirs_now.mean(axis=0))
        spread = float(np.degrees(np.arccos(np.clip(dirs_now @ g, -1.0, 1.0))).max())
        if spread > AGREEMENT_DEG:
            self._reject(
                "disagree",
                f"The sensors disagree on this pose by {spread:.0f}°: check that every device "
                "sits in its slot as the plan says, then hold the pose again",
            )
            return
        dirs = self._dirs
        on_target = False
        if not self.plan.guided:
            # a pose on a target not yet covered counts, however near an extra pose it is
            on_target = bool(self.guide.on_open_target(dirs, g))
        if len(dirs) and not on_target:
            ang = np.degrees(np.arccos(np.clip(dirs @ g, -1.0, 1.0)))
            nearest = int(np.argmin(ang))
            if ang[nearest] < self.plan.min_separation_deg:
                self._reject(
                    "too_close",
                    f"This pose is {ang[nearest]:.0f}° from pose {nearest + 1}; "
                    f"turn at least {self.plan.min_separation_deg:g}° away from every earlier pose",
                )
                return
        index = len(self.poses)
        pose = {
            "index": index,
            "gravity": [round(float(x), 6) for x in g],
            "t": {pid: [round(r.t0, 4), round(r.t1, 4)] for pid, r in runs.items()},  # type: ignore[union-attr]
            "text": f"Pose {index + 1} accepted ({describe_direction(g)})",
        }
        for r in runs.values():
            r.pose_index = index  # type: ignore[union-attr]
        self._pending_samples = float(min(r.samples for r in runs.values()))  # type: ignore[union-attr]
        self._append(pose, runs)  # type: ignore[arg-type]
        if not self.guide.complete(self._dirs, self._sample_array()):
            self._prompt_next()
        else:
            self._enough = True
            self._prompt("All poses done: keep the device still while the station fits", None)

    def _append(self, pose: dict[str, Any], runs: dict[str, StillRun]) -> None:
        self.decisions += 1
        self.poses.append(pose)
        self._dirs = np.vstack([self._dirs, pose["gravity"]])
        self._samples.append(getattr(self, "_pending_samples", self.guide.samples_per_pose))
        self._accepted_samples.append(self._samples[-1])
        for entry in list(self._listeners.values()):
            mine = {pid: r for pid, r in runs.items() if pid in entry.pids}
            entry.target.on_pose_accepted(pose, mine)

    def _reject(self, reason: str, text: str) -> None:
        self.decisions += 1
        for entry in list(self._listeners.values()):
            entry.target.on_pose_rejected(reason, text)

    def _prompt_next(self) -> None:
        dirs = self._dirs
        target = self.guide.next_target(dirs, dirs[-1] if len(dirs) else None)
        if target is None:
            return
        done = self.guide.poses_done(dirs)
        self._prompt(self.guide.prompt(target, done), target)

    def _prompt(self, text: str, target: np.ndarray | None) -> None:
        self.prompt_from = self._dirs[-1].copy() if len(self._dirs) else None
        self.prompt_text = text
        self.prompt_target = None if target is None else np.asarray(target, float)
        for entry in list(self._listeners.values()):
            entry.target.on_prompt(text, self.prompt_target)

    def prompt_rotation(self, target: Any) -> dict[str, Any] | None:
        """The fixture's motion to ``target`` (sequence frame) from the last accepted pose
        (:func:`station.sessions.quaternions.rotation_between`, with ``from`` and ``to``)."""
        from station.sessions.quaternions import rotation_between

        with self._lock:
            start = self.prompt_from
            if start is None and len(self._dirs):
                start = self._dirs[-1]
        if start is None or target is None:
            return None
        rot = rotation_between(start, target)
        rot["from"] = [round(float(x), 6) for x in start]
        rot["to"] = [round(float(x), 6) for x in np.asarray(target, float)]
        rot["frame"] = "fixture"
        return rot

    def finish(self) -> None:
        """Stop collecting now (finish requested)."""
        with self._lock:
            self.finished = True


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v


Callback = Callable[..., None]
