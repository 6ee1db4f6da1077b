"""Collect: prompt poses, see when every stream is still, hand still runs to the sequencer.

Each stream's live detector decides still/moving per sample by the offline
rule (moving variance below the stream's threshold); the session reacts per
still/moving *run*, never per sample. The sequencer accepts a pose when every
participant (every IMU of this device, and of the other devices of a fixture
run) has held still long enough at the same pose.
"""

from __future__ import annotations

import itertools
import math
from typing import TYPE_CHECKING

import numpy as np

from drivers.base import SampleBatch
from station.sessions.stream import SensorStream, StillRun

if TYPE_CHECKING:
    from station.sessions.session import Session


def run(s: Session) -> None:
    s.set_state("collecting", "warmup done")
    seq = s.sequencer
    for stream in s.streams:
        if not s.cfg.resume:
            t = stream.t_device or 0.0
            stream.run = StillRun(t, t, evaluated=True, warmup=True)  # the warm-up run goes on
    if seq.collecting:
        s.set_prompt(seq.prompt_text, seq.prompt_target)
    else:
        s.set_prompt("Waiting for the other devices of the fixture to finish warming up…", None)
    hold = s.plan.hold_s
    early = max(0.5, 0.3 * hold)
    stop_at: float | None = None
    prim = s.streams[0]
    pace = _Pace(prim.t_device or 0.0, len(s.poses))
    while True:
        if s.finish_requested.is_set() and stop_at is None:
            stop_at = -math.inf
        if stop_at is None and seq.finished:
            stop_at = -math.inf  # a fixture run was told to finish
        got = s.link.pump()  # type: ignore[union-attr]
        if got is None:
            continue
        s.update_live(got)
        if stop_at is not None and (prim.t_device or -math.inf) >= stop_at:
            break
        for inst, batch in got.items():
            advance(s, s.link.streams[inst], batch, early)  # type: ignore[union-attr]
        s.set_still(all(st.still for st in s.streams))
        h = seq.hold_fraction()
        with s.lock:
            changed = abs(h - s.progress["hold"]) >= 0.1 or (h == 0) != (s.progress["hold"] == 0)
            s.progress["hold"] = round(h, 3)
        if pace.update(s, prim.t_device or 0.0) or changed:
            s.publish_progress()
        if stop_at is None:
            _check_stuck(s, pace, prim.t_device or 0.0)
        if stop_at is None and seq.complete():
            # record a little more so the last interval ends cleanly offline
            stop_at = (prim.t_device or 0.0) + prim.window / prim.rate
    s.finish_recordings()


#: device s without an accepted pose before the operator is told why and what to do
STUCK_S = 30.0


class _Pace:
    """Time per pose so far (device clock) → time remaining; and when the last pose came."""

    def __init__(self, t0: float, poses: int) -> None:
        self.t0, self.poses0 = t0, poses
        self.last_pose_t, self.last_poses = t0, poses
        self.notified_at: float | None = None

    def update(self, s: Session, t: float) -> bool:
        with s.lock:
            done, needed = s.progress.get("poses_done", 0), s.progress.get("poses_needed", 0)
            n = len(s.poses)
        if n != self.last_poses:
            self.last_poses, self.last_pose_t, self.notified_at = n, t, None
        got = n - self.poses0
        per_pose = (t - self.t0) / got if got > 0 else s.plan.hold_s + 5.0
        with s.lock:
            to_go = s.progress.get("poses_to_go")
        left = int(to_go) if to_go is not None else max(0, int(needed) - int(done))
        remaining = left * per_pose
        with s.lock:
            old = s.progress.get("remaining_s")
            s.progress["remaining_s"] = round(remaining, 1)
            s.progress["per_pose_s"] = round(per_pose, 2)
            s.progress["collecting_s"] = round(t - self.t0, 1)
        return old is None or abs(old - remaining) >= 1.0


def _check_stuck(s: Session, pace: _Pace, t: float) -> None:
    """No pose accepted for STUCK_S device s: say the likely cause and the way out."""
    since = t - pace.last_pose_t
    if since < STUCK_S or (pace.notified_at is not None and t - pace.notified_at < STUCK_S):
        return
    pace.notified_at = t
    seq = s.sequencer
    still = all(st.still for st in s.streams)
    target = seq.prompt_target
    live_g = s.live_view.get("gravity")
    if still and target is not None and live_g is not None:
        ang = float(np.degrees(np.arccos(np.clip(np.dot(target, live_g), -1.0, 1.0))))
        if ang > s.plan.min_separation_deg:
            reason = "wrong_orientation"
            hint = seq.orientation_hint(np.asarray(live_g, float)) or {}
            text = hint.get("text") or (
                f"The device is still but {ang:.0f}° away from the asked pose: turn it as the "
                "prompt says until the target lights up"
            )
        else:
            reason = "too_close"
            text = (
                "The device is still at the asked pose but it is too close to an earlier one: "
                f"turn at least {s.plan.min_separation_deg:g}° further"
            )
    else:
        reason = "not_still"
        text = (
            f"The device does not stay still for {s.plan.hold_s:g} s: rest it on a firm surface "
            "or hold it steadier, and let go of the cable"
        )
    done, needed = s.poses_for_fit()
    way_out = (
        f"; or finish now to fit the {done} poses so far"
        if done >= needed
        else f"; {needed - done} more pose(s) are needed before a fit is possible (or cancel)"
    )
    notice = {"reason": reason, "text": text + way_out, "since_s": round(since, 1)}
    with s.lock:
        if s.prompt is not None:
            s.prompt["notice"] = notice
    s.events.publish("stuck", notice, s.t_device)


def advance(s: Session, stream: SensorStream, batch: SampleBatch, early: float) -> None:
    """One batch of a stream: extend or end its still run; offer it to the sequencer."""
    det = stream.detector
    dec = det.push(batch.t, batch.accel, batch.gyro)  # type: ignore[union-attr]
    if not len(dec):
        return
    pid = s.pid(stream)
    mask = dec.variance < stream.threshold  # the offline rule: still below the threshold
    cuts = np.flatnonzero(np.diff(mask.view(np.int8))) + 1
    bounds = np.concatenate([[0], cuts, [mask.size]])
    for a, b in itertools.pairwise(bounds):
        run = stream.run
        if not mask[a]:
            if run is not None:
                if not run.evaluated and run.duration >= early:
                    s.sequencer.moved_early(pid, run.duration)
                _close_pose(s, stream, run)
                stream.run = None
                s.sequencer.offer(pid, None)
            continue
        if run is None:
            run = stream.run = StillRun(float(dec.t[a]), float(dec.t[a]), lead=stream.window - 1)
        run.add(dec.t[a:b], dec.accel[a:b], dec.gyro[a:b])
        stream.last_gravity = run.gravity
        if not run.evaluated:
            s.sequencer.offer(pid, run)
    stream.still = bool(mask[-1])


def _close_pose(s: Session, stream: SensorStream, run: StillRun) -> None:
    """The hold of an accepted pose ended: its final end time on this stream's clock, and
    its whole still interval for the adaptive stop (the fit uses all of it, not just the
    samples up to the acceptance)."""
    if run.warmup:
        s.sequencer.pose_held(s.pid(stream), 0, run.n, extends=True)
    elif run.pose_index is not None:
        s.sequencer.pose_held(s.pid(stream), run.pose_index, run.samples)
    if stream.primary and (run.warmup or run.pose_index is not None):
        unc = s.sequencer.uncertainty()
        if unc is not None:
            with s.lock:
                s.uncertainty = unc
    if run.pose_index is None:
        return
    end = round(run.t1, 4)
    for pose in stream.poses:
        if pose["index"] == run.pose_index:
            pose["t"][1] = end
    if stream.primary:
        with s.lock:
            for pose in s.poses:
                if pose["index"] == run.pose_index and pose.get("t"):
                    pose["t"][1] = end
