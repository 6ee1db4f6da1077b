"""Warm-up: the initial still period of every stream (noise level, gyro bias, threshold).

Before a stream's threshold is known, each moving variance is compared with
k × the quietest 0.5 s block of moving variance seen so far (the noise floor).
An attempt whose largest variance exceeds that restarts the stream's warm-up
(``warmup_restart``) and its recording, which always begins with the still
start so that ``station calibrate --init-s <init_s>`` on it sees the same
initial period.

How long: a plan without ``target_std`` has a fixed warm-up (``warmup_s``).
An adaptive plan's warm-up lasts as long as the measured noise needs
(:meth:`station.sessions.guidance.Guide.warmup_needed`: the still variance
to 10 % for the live threshold and, with a ``gyro_bias`` target, the gyro
bias of the still period to that 1σ), never shorter than ``warmup_min_s``
(the floor) nor longer than ``warmup_s`` (the ceiling). The need is
recomputed from each stream's gyro noise over the attempt so far (the worst
stream decides for all: the fit's ``init_s`` is one number), and the phase
ends when every stream has been still that long. The length it ended with
becomes the session's ``warmup_s`` (the fit's ``init_s``, the recording
header's ``init_s``), and the snapshot's ``warmup`` says why it ended.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from drivers.base import SampleBatch
from station.sessions import detector as live
from station.sessions.failures import Failure
from station.sessions.guidance import REACTION_STILL_S
from station.sessions.stream import SensorStream, WarmupState

if TYPE_CHECKING:
    from station.sessions.session import Session

FIRST_SAMPLES = 32  # per stream, to measure its rate
#: after this many restarts the operator is told the likely cause and what to do
WARMUP_STUCK_RESTARTS = 3


def detector_config(s: Session) -> Any:
    """The static detector's settings: the session's, with the plan's ``min_intervals``."""
    from station.calibration import FitOptions

    cfg = s.cfg.detector or FitOptions().detector  # the engine's own default (its pose minimum)
    if s.plan.min_intervals is not None:
        cfg = dataclasses.replace(cfg, min_intervals=s.plan.min_intervals)
    return cfg


def recording_meta(s: Session, stream: SensorStream) -> dict[str, Any]:
    info = s.info
    return {
        "schema": "station.session-recording/1",
        "session": s.id,
        "device": s.cfg.device,
        "kind": getattr(info, "kind", ""),
        "unique_id": getattr(info, "unique_id", ""),
        "serial": s.cfg.serial,
        "plan": s.plan.name,
        "warmup_s": s.plan.warmup_s,
        "init_s": s.plan.warmup_s,
        "gravity": s.cfg.gravity,
        "units": {"accelerometer": "m/s^2", "gyroscope": "rad/s"},
        "rate_hz": s.cfg.rate_hz,
        "sensor": stream.sensor(),
        "request": s.cfg.request,
        # how the device's samples were timed (streams without device time: the
        # sample-index clock disciplined by arrival times, drivers/serial/clock.py)
        "clock": (getattr(info, "details", None) or {}).get("clock"),
        "note": "fit with: station calibrate FILE --init-s <init_s> --gravity <gravity>",
    }


def run(s: Session) -> None:
    s.set_state("warmup", "connected")
    info = s.info
    warm = s.plan.warmup_s
    adaptive = bool(getattr(s.plan, "adaptive", False))
    how_long = (
        f"for {min(s.plan.warmup_min_s, warm):g}-{warm:g} s (as long as its noise needs)"
        if adaptive
        else f"for {warm:g} s"
    )
    s.set_prompt(
        f"Put the device down and keep it completely still {how_long} "
        f"({getattr(info, 'name', '') or getattr(info, 'kind', 'device')})",
        None,
    )
    cfg = detector_config(s)
    k = live.live_k(cfg)
    first = _first_samples(s)
    for stream in s.streams:
        rate = stream.rate
        stream.window = live.window_for(rate, cfg)
        stream.k = k
        stream.detector = live.LiveDetector(stream.window)
        stream.warm = WarmupState(block=max(1, round(0.5 * rate)))
        stream.open_recording(
            s.recording_factory, recording_meta(s, stream), first[stream.instance]
        )
        stream.warm.chunks = [first[stream.instance]]
    pending: dict[int, SampleBatch] | None = first
    last_progress = -1.0
    while True:
        if pending is None:
            pending = s.link.pump()  # type: ignore[union-attr]
            if pending is None:
                continue
            s.update_live(pending)
            for inst, batch in pending.items():
                s.link.streams[inst].warm.chunks.append(batch)  # type: ignore[union-attr]
        for inst, batch in pending.items():
            _advance(s, s.link.streams[inst], batch)  # type: ignore[union-attr]
        pending = None
        warm = _goal(s)
        for st in s.streams:  # the need may have fallen below what a stream has held
            att = st.warm.attempt
            if not st.warm.done and att is not None and att["t1"] - att["t0"] >= warm:
                st.warm.done = True
        done = min(_fraction(st, warm) for st in s.streams)
        s.set_still(all(st.still for st in s.streams))
        with s.lock:
            s.progress["warmup"] = round(min(1.0, max(0.0, done)), 4)
        if done - last_progress >= 0.05 or done >= 1.0 or done < last_progress:
            last_progress = done
            s.publish_progress()
        if all(st.warm.done for st in s.streams):
            break
    length = _settle_length(s, _goal(s))
    for stream in s.streams:
        _finish(s, stream, length)


#: still samples before the noise-based need is trusted (below: the ceiling applies)
_MIN_NOISE_SAMPLES = 50


def _gyro_std(stream: SensorStream) -> np.ndarray | None:
    """(3,) gyro noise per sample over the current attempt's still samples (None: too few)."""
    att = stream.warm.attempt
    if att is None or att.get("n", 0) < _MIN_NOISE_SAMPLES:
        return None
    n = float(att["n"])
    mean = att["sg"] / n
    return np.sqrt(np.clip(att["sg2"] / n - mean * mean, 0.0, None))


def _goal(s: Session) -> float:
    """Seconds of still warm-up the noise measured so far needs (the worst stream's;
    the plan's fixed ``warmup_s`` for plans without ``target_std``)."""
    guide = s.sequencer.guide
    if not getattr(s.plan, "adaptive", False):
        return float(s.plan.warmup_s)
    need = 0.0
    for stream in s.streams:
        std = _gyro_std(stream)
        if std is None and not stream.warm.done:
            return float(s.plan.warmup_s)  # nothing measured yet: the longest
        need = max(need, float(guide.warmup_needed(stream.rate, std)))
    return min(need, float(s.plan.warmup_s))  # the plan's (or the request's) longest


def _settle_length(s: Session, goal: float) -> dict[str, Any]:
    """The warm-up's length becomes the session's ``warmup_s`` (the fit's ``init_s``);
    the snapshot's ``warmup`` says why it ended then."""
    plan = s.plan
    floor, ceiling = min(plan.warmup_min_s, plan.warmup_s), plan.warmup_s
    target = (plan.target_std or {}).get("gyro_bias")
    stds = [st_ for st_ in (_gyro_std(st) for st in s.streams) if st_ is not None]
    gyro = float(max(np.max(x) for x in stds)) if stds else None
    if not getattr(plan, "adaptive", False):
        ended, why = "fixed", f"the plan's fixed warm-up of {ceiling:g} s"
    else:
        noise = (f"gyro noise {gyro:.2g} rad/s per sample" if gyro is not None else "the noise") + (
            f" for the plan's gyro bias 1σ of {target:g} rad/s" if target else ""
        )
        if goal <= floor + 1e-9:
            ended = "floor"
            why = f"the shortest warm-up the plan allows ({floor:g} s): {noise} needs no more"
        elif goal >= ceiling - 1e-9:
            ended = "ceiling"
            why = f"the longest warm-up the plan allows ({ceiling:g} s): {noise} would need more"
        else:
            ended = "noise"
            why = f"what {noise} needs ({goal:.1f} s)"
    info = {
        "warmup_s": round(goal, 3),
        "shortest_s": floor if getattr(plan, "adaptive", False) else ceiling,
        "longest_s": ceiling,
        "ended": ended,
        "why": why,
        "gyro_noise_std": gyro,
    }
    with s.lock:
        s.progress["warmup_s"] = round(goal, 2)
        s.progress["warmup_ended"] = ended
    if goal != plan.warmup_s:
        s.plan = dataclasses.replace(plan, warmup_s=goal)
        if not s.shared_sequencer:  # a fixture's plan is the run's: each session keeps its own
            s.sequencer.plan = s.plan
            s.sequencer.guide.plan = s.plan
    return info


def _fraction(stream: SensorStream, warm: float) -> float:
    if stream.warm.done:
        return 1.0
    att = stream.warm.attempt
    return 0.0 if att is None else (att["t1"] - att["t0"]) / warm


def _first_samples(s: Session) -> dict[int, SampleBatch]:
    """The first samples of every stream; sets each stream's rate from its timestamps."""
    parts: dict[int, list[SampleBatch]] = {st.instance: [] for st in s.streams}
    counts = dict.fromkeys(parts, 0)
    while min(counts.values()) < FIRST_SAMPLES:
        got = s.link.pump()  # type: ignore[union-attr]
        if got is None:
            continue
        s.update_live(got)
        for inst, batch in got.items():
            parts[inst].append(batch)
            counts[inst] += len(batch)
    first = {inst: SampleBatch.concat(bs) for inst, bs in parts.items()}
    for stream in s.streams:
        dt = np.diff(first[stream.instance].t)
        dt = dt[dt > 0]
        if dt.size == 0:
            raise Failure(
                "bad_timestamps",
                f"the device timestamps of {stream.label} do not advance",
                "check the device clock / the driver's timestamp source",
            )
        stream.rate = 1.0 / float(np.median(dt))
    s.cfg.rate_hz = s.cfg.rate_hz or s.streams[0].rate
    return first


def _advance(s: Session, stream: SensorStream, batch: SampleBatch) -> None:
    """One batch of the stream's warm-up attempt."""
    w = stream.warm
    if w.done:
        return
    dec = stream.detector.push(batch.t, batch.accel, batch.gyro)  # type: ignore[union-attr]
    if not len(dec):
        return
    v = dec.variance
    # noise floor: the quietest whole block of moving variance so far
    w.leftover = np.concatenate([w.leftover, v])
    nblocks = w.leftover.size // w.block
    if nblocks:
        means = w.leftover[: nblocks * w.block].reshape(nblocks, w.block).mean(axis=1)
        w.floor = min(w.floor, float(means.min()))
        w.leftover = w.leftover[nblocks * w.block :]
    if not math.isfinite(w.floor):
        return
    limit = stream.k * max(w.floor, live.VARIANCE_FLOOR)
    if w.attempt is not None and w.attempt["max_var"] > limit:
        _restart(s, stream)  # the floor dropped: the attempt was not still
    if w.attempt is None:
        still = np.flatnonzero(v <= limit)
        if still.size == 0:
            stream.still = False
            return
        dec = dec.part(slice(int(still[0]), None))
        v = dec.variance
        w.attempt = {
            "t0": float(dec.t[0]),
            "t1": float(dec.t[0]),
            "max_var": 0.0,
            "n": 0,
            "g0": dec.gyro[0].copy(),
            "sg": np.zeros(3),
            "sg2": np.zeros(3),
        }  # fmt: skip  (gyro sums relative to g0: no cancellation against the bias)
        _restart_recording_at(s, stream, float(dec.t[0]) - (stream.window - 1) / stream.rate)
    att = w.attempt
    moved = bool(np.any(v > limit))
    upto = int(np.argmax(v > limit)) if moved else v.size  # the still prefix
    if upto:
        att["max_var"] = max(att["max_var"], float(v[:upto].max()))
        att["t1"] = float(dec.t[upto - 1])
        g = dec.gyro[:upto] - att["g0"]  # the gyro noise of the still samples: how long
        att["n"] += upto
        att["sg"] = att["sg"] + g.sum(axis=0)
        att["sg2"] = att["sg2"] + (g * g).sum(axis=0)
    goal = _goal(s)
    if moved and att["t1"] - att["t0"] < goal:
        att["t1"] = float(dec.t[upto])
        _restart(s, stream)
        stream.still = False
        return
    stream.still = True
    if att["t1"] - att["t0"] >= goal:
        w.done = True


def _restart_recording_at(s: Session, stream: SensorStream, t_start: float) -> None:
    """Re-create the stream's recording so that it starts at ``t_start`` (the still start)."""
    chunks = [c for c in stream.warm.chunks if len(c)]
    if not chunks:
        return
    if float(chunks[0].t[0]) >= t_start - 1e-9:
        return  # the recording already starts there
    allb = SampleBatch.concat(chunks)
    first = allb.part(allb.t >= t_start - 1e-9)
    stream.warm.chunks = [first]
    stream.open_recording(s.recording_factory, recording_meta(s, stream), first)


def _restart(s: Session, stream: SensorStream) -> None:
    att = stream.warm.attempt or {"t0": 0.0, "t1": 0.0}
    held = att["t1"] - att["t0"]
    stream.warm.attempt = None
    stream.warm.restarts += 1
    text = (
        f"The device moved after {held:.1f} s still: the warmup starts again. "
        f"Keep it completely still for {_asked(s)}."
    )
    with s.lock:
        s.progress["warmup"] = 0.0
        s.progress["warmup_restarts"] = max(st.warm.restarts for st in s.streams)
    if stream.primary or len(s.streams) == 1:
        s.events.publish("warmup_restart", {"text": text}, s.t_device)
        s.publish_progress()
        if stream.warm.restarts % WARMUP_STUCK_RESTARTS == 0:
            _warmup_stuck(s, stream, held)
    # keep only what the next attempt can start from (the last windows)
    recent = SampleBatch.concat(stream.warm.chunks)
    keep = 4 * stream.window + 10_000
    stream.warm.chunks = [recent.part(slice(max(0, len(recent) - keep), None))]


def _asked(s: Session) -> str:
    """How long the operator is asked to keep still (adaptive plans: up to the longest)."""
    if getattr(s.plan, "adaptive", False):
        return f"up to {s.plan.warmup_s:g} s (as long as its noise needs)"
    return f"{s.plan.warmup_s:g} s"


def _warmup_stuck(s: Session, stream: SensorStream, held: float) -> None:
    n = stream.warm.restarts
    text = (
        f"The warm-up restarted {n} times (the last still stretch lasted {held:.1f} s of "
        f"{_asked(s)}). Likely cause: the device is touched, on a vibrating bench, "
        "or its cable pulls on it. Put it down on a firm surface and let go; or cancel and "
        "start with a shorter warm-up."
    )
    notice = {"reason": "warmup_restarts", "text": text, "restarts": n}
    with s.lock:
        if s.prompt is not None:
            s.prompt["notice"] = notice
    s.events.publish("warmup_stuck", notice, s.t_device)


def _finish(s: Session, stream: SensorStream, length: dict[str, Any]) -> None:
    rec = SampleBatch.concat(stream.warm.chunks)
    stream.warm.chunks = []
    if s.plan.warmup_s != length["longest_s"]:
        # the header was written with the longest warm-up: the recording starts again
        # with the same samples and the init_s the warm-up ended with (an offline fit of
        # the file must see the same initial period as the session's)
        stream.open_recording(s.recording_factory, recording_meta(s, stream), rec)
    att = stream.warm.attempt
    init = rec.t - rec.t[0] < s.plan.warmup_s  # the offline fit's initial period
    acc, gyr = rec.accel[init], rec.gyro[init]
    noise = acc.std(axis=0)
    gyro_bias = gyr.mean(axis=0)
    stream.threshold = live.threshold_from_still(acc, stream.k)
    stream.noise_std = float(max(np.mean(noise), 1e-5))
    info = {
        "noise_std": [float(x) for x in noise],
        "gyro_bias": [float(x) for x in gyro_bias],
        "threshold": stream.threshold,
        "k": stream.k,
        "window": stream.window,
        "rate_hz": stream.rate,
        **length,
    }
    stream.warmup_info = info
    if stream.primary:
        s.sequencer.guide.noise_std = stream.noise_std
        if getattr(s.plan, "adaptive", False) and not s.shared_sequencer:
            # hold each pose as long as the measured noise needs for the plan's target
            # still time per pose besides the hold: the detector window's lead (counted at
            # acceptance, StillRun.lead) and the operator reading the next prompt (counted
            # when the pose's run ends)
            extra_s = (stream.window - 1) / stream.rate + REACTION_STILL_S
            hold = float(s.sequencer.guide.hold_needed(stream.rate, extra_still_s=extra_s))
            s.plan = dataclasses.replace(s.plan, hold_s=hold)
            s.sequencer.plan = s.plan
            s.sequencer.guide.plan = s.plan
            info_hold = {"hold_s": round(hold, 2), "why": "what the measured noise needs"}
            with s.lock:
                s.progress["hold_s"] = info_hold["hold_s"]
        s.sequencer.guide.samples_per_pose = max(10.0, s.plan.hold_s * stream.rate) + (
            stream.window - 1
        )  # what a pose's count at acceptance holds (StillRun.samples)
        with s.lock:
            s.progress["warmup"] = 1.0
            s.warmup_info = dict(info)
    gravity = acc.mean(axis=0)
    gravity = gravity / (np.linalg.norm(gravity) or 1.0)
    stream.last_gravity = gravity
    # the warm-up run goes on into collecting: it is the first pose
    stream.run = None
    s.sequencer.warm_done(
        s.pid(stream),
        gravity,
        (float(att["t0"]), float(att["t1"])),  # type: ignore[index]
        samples=float(acc.shape[0]),
    )
