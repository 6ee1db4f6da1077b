"""Thermal collect: record the temperature ramp of every IMU while the device is still.

A session whose plan has a ``[thermal]`` table (DESIGN section 13, docs/contracts.md
9.5) runs this instead of the pose collection. Every stream's live detector decides
still/moving per sample as in :mod:`station.sessions.phases.collect`; the still runs
(device clock) are kept per stream for the fit, and the temperatures of the still
samples give the progress (:func:`station.calibration.thermal_plan.thermal_progress`):
span covered against ``min_span_c``, ``bin_c`` bins with ``bin_min_s`` still seconds,
the still fraction. When the plan has pose targets and ``pose_temps_c``, each time the
temperature comes within ``pose_tolerance_c`` of a pose temperature the operator is
prompted through the targets (each held ``hold_s``), so the accelerometer scale can be
seen over temperature; between rounds the device rests on the first target.

The phase ends when every stream is ready and no pose round is open or still to come,
on request, or fails: the device sends no temperature (``no_temperature``), the span
cannot be reached in ``max_duration_min`` (``thermal_span_not_reached``), or a
self-heating board reached its plateau short of the span (``thermal_plateau``).
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from drivers.base import SampleBatch
from station.calibration.thermal_plan import ThermalPlan, thermal_progress
from station.sessions.failures import Failure
from station.sessions.recent_temperature import RecentTemperature

if TYPE_CHECKING:
    from station.sessions.session import Session
    from station.sessions.stream import SensorStream

PROGRESS_PERIOD_S = 0.5  # wall: recompute and publish the thermal progress at most this often
#: device s of temperature history the warming rate is measured over (plateau, projection)
RATE_WINDOW_S = 120.0
#: still runs shorter than this (device s) are not kept for the fit
MIN_RUN_S = 2.0


@dataclass
class Track:
    """One stream's thermal record so far (device clock)."""

    temps: list[np.ndarray] = field(default_factory=list)  # temperature of decided samples
    still: list[np.ndarray] = field(default_factory=list)  # their still verdicts
    recent: RecentTemperature = field(default_factory=RecentTemperature)
    run_t0: float | None = None  # start of the current still run
    runs: list[list[float]] = field(default_factory=list)  # [t0, t1] still runs kept
    last_t: float | None = None
    temp_now: float | None = None
    history: list[tuple[float, float]] = field(default_factory=list)  # (t, temp) ~1 per s
    #: replayed after a restart: each kept run's (t0, t1, mean temp °C, gravity unit (3,)
    #: in the stream frame), so the pose rounds done before it count (rebuild_rounds)
    replayed: list[tuple[float, float, float, np.ndarray]] = field(default_factory=list)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        if len(self.temps) > 1:  # compact: the next call concatenates one array
            self.temps = [np.concatenate(self.temps)]
            self.still = [np.concatenate(self.still)]
        if not self.temps:
            return np.empty(0), np.empty(0, bool)
        return self.temps[0], self.still[0]


@dataclass
class Round:
    """The plan's pose targets run near one pose temperature."""

    temp_c: float
    faces_total: int
    faces_done: int = 0
    state: str = "pending"  # pending | active | done | missed
    face_t: list[list[float]] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {
            "temp_c": self.temp_c,
            "faces_done": self.faces_done,
            "faces_total": self.faces_total,
            "state": self.state,
        }


def run(s: Session) -> None:
    tp: ThermalPlan = s.plan.thermal
    s.set_state("collecting", "warmup done")
    # a resumed session goes on with the tracks rebuilt from its recording (phases.resume)
    tracks = {st.instance: st.thermal_track or Track() for st in s.streams}
    for st in s.streams:
        st.thermal_runs = tracks[st.instance].runs  # the fit reads them
        att = st.warm.attempt  # the warm-up's still run goes on: the fit gets it too
        if att is not None and st.still and st.thermal_track is None:
            tracks[st.instance].run_t0 = float(att["t0"])
    targets = _targets(s)
    rounds = [Round(float(t), len(targets)) for t in tp.pose_temps_c] if targets else []
    prim_track = s.streams[0].thermal_track
    if rounds and prim_track is not None:  # resumed: the rounds held before the restart
        rebuild_rounds(
            rounds,
            targets,
            prim_track,
            rotation=s.frame_rotation(),
            tolerance_c=tp.pose_tolerance_c,
            tolerance_deg=s.plan.target_tolerance_deg,
            hold_s=s.plan.hold_s,
        )
    direction = _direction(tp)
    prim = s.streams[0]
    t_start = prim.t_device or 0.0
    history = tracks[prim.instance].history
    if prim.thermal_track is not None and history:
        t_start = history[0][0]  # resumed: the ramp's time limit counts from its start
    deadline = t_start + tp.max_duration_min * 60.0
    rest = targets[0] if targets else None
    s.set_prompt(_rest_text(tp), rest)
    face = {"round": None, "index": 0}
    last_wall = -math.inf
    notified: set[str] = set()
    progress: dict[str, Any] = {}
    checked_temp = False
    while True:
        got = s.link.pump()  # type: ignore[union-attr]
        if got is None:
            continue
        if not checked_temp:
            _require_temperature(s, got)
            checked_temp = True
        s.update_live(got)
        for inst, batch in got.items():
            _advance(s.link.streams[inst], tracks[inst], batch)  # type: ignore[union-attr]
        s.set_still(all(st.still for st in s.streams))
        t_now = prim.t_device or 0.0
        temp_now = tracks[prim.instance].temp_now
        if rounds and temp_now is not None:
            _poses(s, tp, rounds, targets, face, tracks, temp_now, t_now, direction, rest)
        now = time.monotonic()
        if now - last_wall >= PROGRESS_PERIOD_S:
            last_wall = now
            progress = _progress(s, tp, tracks, rounds, t_now - t_start)
            s.publish_progress()
            _notices(s, tp, tracks[prim.instance], progress, t_now, deadline, notified)
        if s.finish_requested.is_set():
            break
        open_rounds = any(r.state in ("pending", "active") for r in rounds)
        plateau = tp.mode == "selfheat" and _plateau(tracks[prim.instance], tp)
        if progress.get("ready") and not open_rounds and (tp.mode == "chamber" or plateau):
            break
        if plateau and not progress.get("ready"):
            raise Failure(
                "thermal_plateau",
                f"the board stopped warming at {temp_now:.1f} °C after covering "
                f"{progress.get('covered_c', 0.0):.1f} of {tp.min_span_c:g} °C",
                "cool the board first (a fridge, or leave it unpowered in a cold room), then "
                "start a new session; the recording is kept",
            )
        if t_now >= deadline:
            if progress.get("ready") or progress.get("covered_c", 0.0) >= tp.min_span_c:
                break  # the span is in: the review says what is short (bins, pose rounds)
            raise Failure(
                "thermal_span_not_reached",
                f"after {tp.max_duration_min:g} min the temperature covered "
                f"{progress.get('covered_c', 0.0):.1f} of the {tp.min_span_c:g} °C the plan needs",
                "check the chamber (set points, ramp) or use a plan with a smaller min_span_c; "
                "the recording is kept",
            )
    for st in s.streams:  # close the open still runs
        tr = tracks[st.instance]
        if tr.run_t0 is not None and tr.last_t is not None:
            _keep_run(tr, tr.run_t0, tr.last_t)
            tr.run_t0 = None
    with s.lock:
        s.progress["thermal"] = _progress(s, tp, tracks, rounds, (prim.t_device or 0.0) - t_start)
    s.publish_progress()
    s.finish_recordings()


# ---------------------------------------------------------------- samples
def _require_temperature(s: Session, got: dict[int, SampleBatch]) -> None:
    for inst, batch in got.items():
        temp = batch.temp
        if temp is None or not np.isfinite(np.asarray(temp, float)).any():
            label = s.link.streams[inst].label  # type: ignore[union-attr]
            raise Failure(
                "no_temperature",
                f"the device sends no temperature with the samples of {label}: a temperature "
                "calibration needs it",
                "use a device (or stream, e.g. SCALED_IMU instead of HIGHRES_IMU) that reports "
                "the IMU temperature, or a multi-position plan",
            )


def _advance(stream: SensorStream, tr: Track, batch: SampleBatch) -> None:
    """One batch: still verdicts (the offline rule), temperatures, still runs."""
    known = tr.recent.extend(batch.t, batch.temp)
    if known[0].size:
        tr.temp_now = float(np.mean(known[1][-16:]))
        _extend_history(tr, *known)
    dec = stream.detector.push(batch.t, batch.accel, batch.gyro)  # type: ignore[union-attr]
    if not len(dec):
        return
    mask = dec.variance < stream.threshold
    temps = tr.recent.at(dec.t, known)
    tr.temps.append(temps.astype(np.float32))
    tr.still.append(mask)
    # still runs: edges of the mask (per run, not per sample)
    edges = np.flatnonzero(np.diff(mask.view(np.int8))) + 1
    bounds = np.concatenate([[0], edges, [mask.size]])
    for a, b in itertools.pairwise(bounds):
        if mask[a]:
            if tr.run_t0 is None:
                tr.run_t0 = float(dec.t[a])
        elif tr.run_t0 is not None:
            _keep_run(tr, tr.run_t0, float(dec.t[a - 1]) if a > 0 else tr.last_t or tr.run_t0)
            tr.run_t0 = None
        tr.last_t = float(dec.t[b - 1])
    stream.still = bool(mask[-1])


def _extend_history(tr: Track, t: np.ndarray, temp: np.ndarray) -> None:
    """About one (t, temperature) point per device second, each a mean of up to 16
    samples, however long the batch (the rate and plateau estimates read them)."""
    start = tr.history[-1][0] + 1.0 if tr.history else float(t[0])
    marks = np.arange(start, float(t[-1]) + 1e-9, 1.0)
    if not len(marks):
        return
    end = np.searchsorted(t, marks, side="right")  # samples up to each mark
    csum = np.concatenate([[0.0], np.cumsum(temp)])
    begin = np.maximum(end - 16, 0)
    ok = end > begin
    means = (csum[end[ok]] - csum[begin[ok]]) / (end[ok] - begin[ok])
    tr.history.extend(zip(t[end[ok] - 1].tolist(), means.tolist(), strict=True))


def replay_track(stream: SensorStream, rows: np.ndarray) -> Track:
    """The thermal track of a recording (rows (n, 8) in the imurec column order), as the
    live phase would have built it; for a session resumed after a station restart.

    The still run going on at the end of the recording is closed there and the stream
    gets a fresh detector: no still run spans the restart (the device may have been
    power-cycled, its clock restarted, its turn-on bias changed)."""
    from station.sessions import detector as live

    stream.detector = live.LiveDetector(stream.window)
    tr = Track()
    step = 2000  # samples per replayed batch (_advance takes batches of any length)
    for a in range(0, rows.shape[0], step):
        part = rows[a : a + step]
        temp = part[:, 7] if part.shape[1] > 7 else None
        _advance(
            stream, tr, SampleBatch(part[:, 0], part[:, 1:4], part[:, 4:7], temp, stream.instance)
        )
    if tr.run_t0 is not None and tr.last_t is not None:
        _keep_run(tr, tr.run_t0, tr.last_t)
    tr.run_t0 = None
    stream.detector = live.LiveDetector(stream.window)
    stream.still = False  # until the live samples say otherwise
    if tr.runs and rows.shape[1] > 7:
        # each run's mean reading and temperature, by prefix sums (no loop over samples)
        runs = np.asarray(tr.runs, float)
        a = np.searchsorted(rows[:, 0], runs[:, 0], side="left")
        b = np.searchsorted(rows[:, 0], runs[:, 1], side="right")
        csum = np.vstack([np.zeros(4), np.cumsum(rows[:, [1, 2, 3, 7]], axis=0)])
        n = np.maximum(b - a, 1)[:, None]
        means = (csum[b] - csum[a]) / n
        g = means[:, :3] / np.maximum(np.linalg.norm(means[:, :3], axis=1, keepdims=True), 1e-12)
        tr.replayed = [
            (float(r[0]), float(r[1]), float(m[3]), gk)
            for r, m, gk in zip(runs, means, g, strict=True)
        ]
    return tr


def rebuild_rounds(
    rounds: list[Round],
    targets: list[np.ndarray],
    tr: Track,
    *,
    rotation: np.ndarray,
    tolerance_c: float,
    tolerance_deg: float,
    hold_s: float,
) -> None:
    """The pose rounds held before a station restart, from the replayed still runs: in
    each round, in order, a target counts when a run after the previous target's was
    held ``hold_s`` at it (``rotation`` (3, 3): stream frame → the plan's, as the live
    view) within ``tolerance_c`` of the round's temperature. A complete round is done;
    a part-done one goes on at its next target."""
    if not tr.replayed:
        return
    cos_tol = math.cos(math.radians(tolerance_deg))
    t_after = -math.inf
    for r in rounds:
        for target in targets[r.faces_done :]:
            hit = next(
                (
                    (t0, t1)
                    for t0, t1, temp, g in tr.replayed
                    if t0 >= t_after
                    and t1 - t0 >= hold_s
                    and abs(temp - r.temp_c) <= tolerance_c
                    and float(np.dot(rotation @ g, target)) >= cos_tol
                ),
                None,
            )
            if hit is None:
                break
            r.face_t.append([hit[0], hit[0] + hold_s])
            r.faces_done += 1
            t_after = hit[1]
        if r.faces_done >= r.faces_total:
            r.state = "done"


def _keep_run(tr: Track, t0: float, t1: float) -> None:
    if t1 - t0 >= MIN_RUN_S:
        tr.runs.append([round(t0, 6), round(t1, 6)])


# ------------------------------------------------------------------ poses
def _targets(s: Session) -> list[np.ndarray]:
    if s.plan.targets is None or not s.plan.thermal.pose_temps_c:
        return []
    return [np.asarray(t, float) for t in s.plan.targets]


def _direction(tp: ThermalPlan) -> float:
    if tp.mode == "chamber" and tp.t_start_c is not None and tp.t_end_c is not None:
        return 1.0 if tp.t_end_c >= tp.t_start_c else -1.0
    return 1.0  # self-heating warms


def _rest_text(tp: ThermalPlan) -> str:
    what = (
        f"the chamber ramps {tp.t_start_c:g} → {tp.t_end_c:g} °C"
        if tp.mode == "chamber"
        else "the board warms by itself"
    )
    return f"Keep the device still on its base while {what} (at least {tp.min_span_c:g} °C)"


def _poses(
    s: Session,
    tp: ThermalPlan,
    rounds: list[Round],
    targets: list[np.ndarray],
    face: dict[str, Any],
    tracks: dict[int, Track],
    temp: float,
    t_now: float,
    direction: float,
    rest: np.ndarray | None,
) -> None:
    """Open a round at its temperature, accept each target held still, close the round."""
    tol = tp.pose_tolerance_c
    active = face["round"]
    if active is None:
        for k, r in enumerate(rounds):
            if r.state != "pending":
                continue
            if direction * (temp - r.temp_c) > tol:
                r.state = "missed"  # the temperature went past it
                s.events.publish(
                    "thermal_notice",
                    {
                        "reason": "pose_round_missed",
                        "text": f"The poses at {r.temp_c:g} °C were missed (now {temp:.1f} °C)",
                    },
                    s.t_device,
                )
            elif abs(temp - r.temp_c) <= tol:
                r.state = "active"  # (a round part-done before a restart goes on)
                face["round"], face["index"] = k, r.faces_done
                _prompt_face(s, r, targets, r.faces_done)
                return
        return
    r = rounds[active]
    if direction * (temp - r.temp_c) > tol:  # went past the window before every target
        r.state = "missed" if r.faces_done < r.faces_total else "done"
        face["round"] = None
        s.set_prompt(_rest_text(tp), rest)
        return
    target = targets[face["index"]]
    live_g = s.live_view.get("gravity")
    if live_g is None or not all(st.still for st in s.streams):
        return
    ang = math.degrees(math.acos(float(np.clip(np.dot(target, live_g), -1.0, 1.0))))
    starts = [tracks[st.instance].run_t0 for st in s.streams]
    if ang > s.plan.target_tolerance_deg or any(t0 is None for t0 in starts):
        return
    held = t_now - max(starts)  # type: ignore[type-var]
    if held < s.plan.hold_s:
        return
    r.face_t.append([max(starts), t_now])  # type: ignore[list-item]
    r.faces_done += 1
    face["index"] += 1
    s.events.publish(
        "pose_accepted",
        {"index": r.faces_done - 1, "gravity": list(map(float, live_g)), "t": [max(starts), t_now],
         "text": f"pose {r.faces_done} of {r.faces_total} at {r.temp_c:g} °C", "temp_c": temp},
        s.t_device,
    )  # fmt: skip
    if face["index"] >= len(targets):
        r.state = "done"
        face["round"] = None
        s.set_prompt("Poses done at this temperature. " + _rest_text(tp), rest)
    else:
        _prompt_face(s, r, targets, face["index"])


def _prompt_face(s: Session, r: Round, targets: list[np.ndarray], j: int) -> None:
    info = s.plan.target_info[j] if j < len(s.plan.target_info) else None
    name = info.name if info is not None else f"pose {j + 1}"
    s.set_prompt(
        f"At {r.temp_c:g} °C: turn the device {name} and hold it still "
        f"{s.plan.hold_s:g} s ({j + 1} of {len(targets)})",
        targets[j],
        temperature_c=r.temp_c,
    )


# --------------------------------------------------------------- progress
def _progress(
    s: Session, tp: ThermalPlan, tracks: dict[int, Track], rounds: list[Round], elapsed: float
) -> dict[str, Any]:
    per: list[dict[str, Any]] = []
    for st in s.streams:
        tr = tracks[st.instance]
        temp, still = tr.arrays()
        ok = np.isfinite(temp)
        p = thermal_progress(temp[ok], still[ok], st.rate, tp)
        p["instance"] = st.instance
        p["label"] = st.label
        p["temp_c"] = None if tr.temp_now is None else round(tr.temp_now, 3)
        p["bins"] = _bins(temp[ok], still[ok], st.rate, tp)
        per.append(p)
    first = per[0]
    out = {
        "mode": tp.mode,
        "temp_c": first["temp_c"],
        "covered_c": round(min(p["covered_c"] for p in per), 3),
        "span_needed_c": tp.min_span_c,
        "bin_c": tp.bin_c,
        "bin_min_s": tp.bin_min_s,
        "bins_filled": min(p["bins_filled"] for p in per),
        "bins_total": first["bins_total"],
        "bins": first["bins"],
        "still_fraction": round(min(p["still_fraction"] for p in per), 4),
        "still_fraction_min": tp.still_fraction_min,
        "fraction": round(min(p["fraction"] for p in per), 4),
        "ready": all(p["ready"] for p in per),
        "elapsed_s": round(elapsed, 1),
        "max_duration_s": tp.max_duration_min * 60.0,
        "rate_c_per_min": _rate(tracks[s.streams[0].instance]),
        "pose_rounds": [r.as_dict() for r in rounds],
        "imus": [
            {k: p[k] for k in ("instance", "label", "temp_c", "covered_c", "ready")} for p in per
        ],
    }
    faces_done = sum(r.faces_done for r in rounds)
    faces_total = sum(r.faces_total for r in rounds)
    with s.lock:
        s.progress["thermal"] = out  # a new dict each time: snapshots copy shallowly
        s.progress["poses_done"] = faces_done
        s.progress["poses_needed"] = faces_total
    return out


def _bins(temp: np.ndarray, still: np.ndarray, rate: float, tp: ThermalPlan) -> list[dict]:
    """Still seconds per ``bin_c`` bin over the planned (or covered) range, for the bar."""
    ts = temp[still]
    if tp.mode == "chamber":
        lo, hi = sorted((float(tp.t_start_c), float(tp.t_end_c)))  # type: ignore[arg-type]
    elif ts.size:
        lo, hi = float(ts.min()), max(float(ts.max()), float(ts.min()) + tp.min_span_c)
    else:
        return []
    nb = max(1, math.ceil((hi - lo) / tp.bin_c - 1e-9))
    idx = np.clip(np.floor((ts - lo) / tp.bin_c).astype(np.int64), 0, nb - 1)
    secs = np.bincount(idx, minlength=nb) / rate
    return [
        {"lo": round(lo + k * tp.bin_c, 3), "s": round(float(secs[k]), 1), "filled": bool(secs[k] >= tp.bin_min_s)}
        for k in range(nb)
    ]  # fmt: skip


def _rate(tr: Track) -> float | None:
    """Warming rate °C/min over the last RATE_WINDOW_S device seconds."""
    h = tr.history
    if len(h) < 2:
        return None
    t_end = h[-1][0]
    pts = [p for p in h if p[0] >= t_end - RATE_WINDOW_S]
    if len(pts) < 2 or pts[-1][0] - pts[0][0] < 0.5 * RATE_WINDOW_S:
        return None
    t = np.array([p[0] for p in pts])
    y = np.array([p[1] for p in pts])
    return round(float(np.polyfit(t, y, 1)[0] * 60.0), 4)


def _plateau(tr: Track, tp: ThermalPlan) -> bool:
    r = _rate(tr)
    return r is not None and abs(r) < tp.plateau_c_per_min


def _notices(
    s: Session,
    tp: ThermalPlan,
    tr: Track,
    progress: dict[str, Any],
    t_now: float,
    deadline: float,
    notified: set[str],
) -> None:
    """Tell the operator early when the span will not be reached in time."""
    rate = _rate(tr)
    if rate is None or progress.get("ready") or "span_projection" in notified:
        return
    left_min = max(0.0, (deadline - t_now) / 60.0)
    projected = progress["covered_c"] + abs(rate) * left_min
    if projected < tp.min_span_c:
        notified.add("span_projection")
        notice = {
            "reason": "span_not_reachable",
            "text": f"At {abs(rate):.2f} °C/min the span will reach about {projected:.1f} of "
            f"{tp.min_span_c:g} °C before the {tp.max_duration_min:g} min limit: speed up "
            "the chamber ramp (or cool the board further), or cancel",
        }
        with s.lock:
            if s.prompt is not None:
                s.prompt["notice"] = notice
        s.events.publish("thermal_notice", notice, s.t_device)
