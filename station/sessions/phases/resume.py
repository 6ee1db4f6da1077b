"""Resume after a station restart (DESIGN section 6): rebuild a session from its recordings.

A session that was live when the station stopped is started again at the next
start. After :mod:`connect` has opened the device (the same device: its
identity must match the recording's), this phase takes the place of the
warm-up: each stream's recording is reopened for appending (a torn last row is
cut), its threshold is measured again from its still start exactly as the
warm-up did, and the recorded samples are replayed through the live detector
and the pose sequencer, so the poses already held are accepted again. The
device clock may have restarted meanwhile (a power cycle): later samples are
then shifted to continue after the recorded ones, and the seam is a break
between poses for the fit (as a reconnect gap).

A thermal session replays its recording through the thermal track instead
(:func:`station.sessions.phases.thermal_collect.replay_track`): the still runs, the
temperatures and their history before the restart are kept, so the progress and
the fit cover the whole ramp, not only what follows the restart.
"""

from __future__ import annotations

import dataclasses
import time
from typing import TYPE_CHECKING

import numpy as np

from drivers.base import SampleBatch
from station.sessions import detector as live
from station.sessions.failures import Failure
from station.sessions.phases import collect, reconnect, thermal_collect, warmup
from station.sessions.stream import SensorStream, StillRun

if TYPE_CHECKING:
    from station.sessions.session import Session

REPLAY_CHUNK = 2000  # samples per replayed batch (the detector is chunk-size independent)


def run(s: Session) -> None:
    """Rebuild every stream from its recording; the session goes on in ``collecting``."""
    from station.recordings.imurec import read_imurec

    cfg = warmup.detector_config(s)
    s.set_state("warmup", "resumed after a station restart")
    for stream in s.streams:
        if stream.recording_path is None or not stream.recording_path.exists():
            raise Failure(
                "interrupted",
                f"the recording of {stream.label} is missing: the session cannot be resumed",
                "start a new session",
            )
        data = read_imurec(stream.recording_path)
        meta_id = data.metadata.get("unique_id")
        if meta_id and s.info is not None and meta_id != s.info.unique_id:
            raise Failure(
                "different_device",
                f"a different device ({s.info.unique_id}) is connected than the one this session "
                f"recorded ({meta_id})",
                "connect the device this session calibrates, or discard the session",
            )
        rows = data.rows
        if rows.shape[0] < 32:
            raise Failure("interrupted", f"the recording of {stream.label} holds too little")
        t = rows[:, 0]
        dt = np.diff(t)
        stream.rate = 1.0 / float(np.median(dt[dt > 0]))
        stream.window = live.window_for(stream.rate, cfg)
        stream.k = live.live_k(cfg)
        # the warm-up's length as it ended (an adaptive plan's is shorter than warmup_s)
        init_s = float(data.metadata.get("init_s") or s.plan.warmup_s)
        if init_s != s.plan.warmup_s:
            s.plan = dataclasses.replace(s.plan, warmup_s=init_s)
        init = t - t[0] < s.plan.warmup_s
        acc = rows[init, 1:4]
        stream.threshold = live.threshold_from_still(acc, stream.k)
        stream.noise_std = float(max(np.mean(acc.std(axis=0)), 1e-5))
        stream.warmup_info = {
            "noise_std": [float(x) for x in acc.std(axis=0)],
            "gyro_bias": [float(x) for x in rows[init, 4:7].mean(axis=0)],
            "threshold": stream.threshold,
            "k": stream.k,
            "window": stream.window,
            "rate_hz": stream.rate,
            "resumed": True,
        }
        stream.warm.done = True
        if stream.primary:
            s.sequencer.guide.noise_std = stream.noise_std
            s.sequencer.guide.samples_per_pose = max(10.0, s.plan.hold_s * stream.rate)
            with s.lock:
                s.warmup_info = dict(stream.warmup_info)
                s.progress["warmup"] = 1.0
        g = acc.mean(axis=0)
        s.sequencer.warm_done(
            s.pid(stream),
            g / (np.linalg.norm(g) or 1.0),
            (float(t[0]), float(t[init][-1])),
            samples=float(init.sum()),
        )
        stream.open_recording(
            s.recording_factory, warmup.recording_meta(s, stream), None, append=True
        )
        stream.recorded = rows.shape[0]
        if s.plan.thermal is not None:
            stream.thermal_track = thermal_collect.replay_track(stream, rows)
        else:
            _replay(s, stream, rows, int(init.sum()))
        stream.t_device = float(t[-1])
        stream.resume_t = float(t[-1])
    if s.link is not None:
        s.link.resumed = True
    # a device known only by its port: is it the unit the poses were taken with?
    verdict = reconnect.reading_check(s, s.info, time.monotonic() + reconnect.CHECK_S)
    with s.lock:
        s.progress["resumed_poses"] = len(s.poses)
        s.progress["resume_reading_check"] = verdict
    if verdict.get("ok") is False or verdict.get("retry"):
        raise Failure(
            "different_device",
            reconnect.refusal_text(verdict) if verdict.get("imus") else verdict["why"],
            "connect the unit this session calibrates and restart the station, or fit what "
            "was collected, or discard the session",
        )


def _replay(s: Session, stream: SensorStream, rows: np.ndarray, n_init: int) -> None:
    """Feed the recorded samples after the still start through the detector and the sequencer."""
    stream.detector = live.LiveDetector(stream.window)
    t0 = float(rows[0, 0])
    stream.run = StillRun(t0, t0, evaluated=True)  # the still start goes on, as live
    hold = s.plan.hold_s
    early = max(0.5, 0.3 * hold)
    for a in range(0, rows.shape[0], REPLAY_CHUNK):
        part = rows[a : a + REPLAY_CHUNK]
        batch = SampleBatch(part[:, 0], part[:, 1:4], part[:, 4:7], None, stream.instance)
        collect.advance(s, stream, batch, early)
    # whatever run was going on when the station stopped is not trusted to go on
    stream.run = None
    s.sequencer.offer(s.pid(stream), None)
