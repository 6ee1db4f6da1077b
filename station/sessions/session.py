"""One calibration of one device: the state machine of DESIGN section 6 on its own thread.

``connecting → warmup → collecting → fitting → review → writing → verifying → done``;
``failed`` / ``cancelled`` from any state, ``reconnecting`` while a lost device
is waited for. Every change is an event on :attr:`Session.events`. All
durations are on the device clock; the wall clock only paces the loop and
times out a silent device.

This class is the shell: state, snapshot, requests from other threads, and
the order of the phases. Each phase is a module of :mod:`station.sessions.phases`
working on the session's :class:`~station.sessions.stream.SensorStream` list
(one per IMU of the device), and the poses come from a
:class:`~station.sessions.sequencer.PoseSequencer` — the session's own, or a
fixture run's shared by several sessions.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drivers.base import Driver
from drivers.errors import DeviceDisconnected, DeviceTimeout, DriverError
from station.calibration.errors import CalibrationError
from station.errors import StationError
from station.jsonsafe import copy_json
from station.memory import release_free_memory
from station.sessions.events import EventBus, utc_now_iso
from station.sessions.failures import Cancelled, Failure
from station.sessions.link import DeviceLink
from station.sessions.plans import Plan
from station.sessions.sequencer import PoseSequencer
from station.sessions.stream import SensorStream, StillRun
from station.states import STATES, TERMINAL  # noqa: F401  (STATES re-exported)

log = logging.getLogger(__name__)

LIVE_EVENT_PERIOD_S = 0.1  # wall: `live` events at most 10 Hz
#: store calls that change the database: kept and retried in order when it is away
STORE_WRITES = frozenset(
    {
        "create_session",
        "update_session",
        "upsert_device",
        "save_calibration",
        "record_param_write",
        "set_outcome",
        "set_session_outcome",
    }
)
STORE_RETRY_S = 2.0  # wall s between attempts to write what the database missed
STORE_GIVE_UP_S = 3600.0  # wall s a finished session keeps retrying in the background


@dataclass
class SessionConfig:
    """A resolved session request (see SessionManager.create)."""

    session_id: str
    device: str
    plan: Plan
    profile: str | None = None
    limits: dict[str, Any] = field(default_factory=dict)
    rate_hz: float | None = None
    operator: str = ""
    serial: str = ""
    gravity: float = 9.80665
    station_id: str = ""
    recording_path: Path | None = None
    verify_s: float = 2.0  # device s of still corrected output to verify
    verify_timeout_s: float = 60.0  # device s
    no_data_timeout_s: float = 10.0  # wall s without a sample: the device is silent
    detector: Any = None  # a station.calibration.static_detection.DetectorConfig
    gyro_bias: str = "pooled"  # FitOptions.gyro_bias: interpolated for a drifting gyro bias
    #: how the values written to a device storing a nested model are obtained
    #: (station.stored_projection): "projection" of the full fit, or a "refit"
    stored_values: str = "projection"
    #: wall s to wait for a lost device to come back (DESIGN state ``reconnecting``); 0: fail
    reconnect_s: float = 60.0
    #: a product spec (station.products) whose checks the review adds; None: the profile's limits
    product: Any = None
    #: fixture runs: the run this session belongs to and its slot rotation (body → fixture)
    run_id: str | None = None
    slot: int | None = None
    slot_rotation: Any = None
    #: reboot the device after writing when its parameters need it (the operator may say no)
    reboot: bool = True
    #: resumed after a station restart: rebuild from the recordings instead of warming up
    resume: bool = False
    #: what the session was asked for (kept in the recordings so a restart can resume it)
    request: dict[str, Any] = field(default_factory=dict)


class Session:
    """Thread-safe: the session thread runs the state machine; any thread may call
    :meth:`snapshot`, :meth:`request_finish`, :meth:`request_write`,
    :meth:`request_cancel` and :meth:`wait_for`."""

    def __init__(
        self,
        cfg: SessionConfig,
        *,
        store: Any = None,
        driver_factory: Callable[[str], Driver],
        recording_factory: Callable[[Path, dict[str, Any]], Any] | None = None,
        on_end: Callable[[Session], None] | None = None,
        sequencer: PoseSequencer | None = None,
        notifier: Any = None,
    ) -> None:
        self.cfg = cfg
        self.id = cfg.session_id
        self.plan = cfg.plan
        self.store = store
        self.driver_factory = driver_factory
        self.recording_factory = recording_factory
        self._on_end = on_end
        self.notifier = notifier
        self.lock = threading.RLock()
        self._changed = threading.Condition(self.lock)
        self.events = EventBus(self.id, self.snapshot)
        self.state = "connecting"
        self._settled = "connecting"
        self.created_at = utc_now_iso()
        self.updated_at = self.created_at
        self.driver: Driver | None = None
        self.link: DeviceLink | None = None
        self._final_stats: dict[str, Any] | None = None  # the link's, once compacted
        self.info: Any = None
        self.board_rotation: np.ndarray | None = None
        self.streams: list[SensorStream] = []
        self.shared_sequencer = sequencer is not None
        self.sequencer = sequencer or PoseSequencer(self.plan, cfg.gravity)
        self.error: dict[str, Any] | None = None
        self.prompt: dict[str, Any] | None = None
        self.review: dict[str, Any] | None = None
        self.write_result: dict[str, Any] | None = None
        self.verify: dict[str, Any] | None = None
        self.record: dict[str, Any] | None = None
        self.warnings: list[str] = []
        self.calibration_id: int | None = None
        self.calibration_ids: list[int] = []
        self.poses: list[dict[str, Any]] = []
        #: the plan's named poses (done / current / to do) and the predicted 1σ so far
        self.tiles: list[dict[str, Any]] = []
        self.uncertainty: dict[str, Any] | None = None
        self.coverage: dict[str, Any] = {"score": 0.0, "worst_parameter": None}
        self.progress: dict[str, Any] = {"poses_done": 0, "poses_needed": 0, "hold": 0.0}
        self.progress["warmup"] = 0.0
        self.live_view: dict[str, Any] = {
            "gravity": None,
            "accel_norm": None,
            "still": False,
            "t_device": None,
        }
        self.reconnect_info: dict[str, Any] | None = None
        self.finish_requested = threading.Event()
        self.cancel_requested = threading.Event()
        self.write_requested = threading.Event()
        self.write_force = False
        self.cancel_reason = "cancelled by request"
        self._thread: threading.Thread | None = None
        self.t_device: float | None = None
        self._last_live_wall = 0.0
        self.warmup_info: dict[str, Any] | None = None
        #: (driver, stored-frame target, sequencer decisions) last handed to
        #: driver.follow_prompt: an unchanged prompt is not handed again (see set_prompt)
        self._sent_prompt: tuple[Any, np.ndarray | None, int] | None = None
        self.store_errors = 0
        self._store_pending: list[tuple[str, tuple, dict, Any]] = []
        self._store_retry_wall = -math.inf
        self.state_before_reconnect: str | None = None
        if cfg.resume:
            self.store_call("update_session", self.id, state="connecting", error=None)
        else:
            self._create_stored()

    def _create_stored(self) -> None:
        cfg = self.cfg
        self.store_call(
            "create_session",
            self.id,
            None,
            cfg.operator,
            cfg.station_id,
            cfg.device,
            self.plan.name,
            str(cfg.recording_path or ""),
            serial=cfg.serial,
        )

    # ================================================================ public API
    def start(self) -> None:
        self._thread = threading.Thread(target=self._main, name=f"session-{self.id}", daemon=True)
        self._thread.start()

    @property
    def live(self) -> bool:
        return self.state not in TERMINAL

    @property
    def device_key(self) -> str:
        return self.cfg.device

    @property
    def primary(self) -> SensorStream | None:
        return self.streams[0] if self.streams else None

    def snapshot(self) -> dict[str, Any]:
        """The session as docs/contracts.md section 6 describes it (a deep copy)."""
        with self.lock:
            info = self.info
            prim = self.primary
            snap = {
                "id": self.id,
                "state": self.state,
                "created_at": self.created_at,
                "updated_at": self.updated_at,
                "device": {
                    "string": self.cfg.device,
                    "profile": self.cfg.profile,
                    "kind": getattr(info, "kind", None),
                    "unique_id": getattr(info, "unique_id", None),
                    "identity_source": getattr(info, "identity_source", None),
                    "firmware": getattr(info, "firmware", None),
                    "name": getattr(info, "name", None),
                },
                "serial": self.cfg.serial,
                "operator": self.cfg.operator,
                "plan": self.plan.name,
                "product": getattr(self.cfg.product, "name", None),
                "run": self.cfg.run_id,
                "slot": self.cfg.slot,
                "prompt": None if self.prompt is None else copy_json(self.prompt),
                "progress": dict(self.progress),
                "live": dict(self.live_view),
                "poses": [copy_json(p) for p in self.poses],
                "coverage": dict(self.coverage),
                "tiles": copy_json(self.tiles),
                "uncertainty": copy_json(self.uncertainty),
                "stats": self.stats(),
                "review": copy_json(self.review),
                "write": copy_json(self.write_result),
                "verify": copy_json(self.verify),
                "error": None if self.error is None else dict(self.error),
                "recording": {
                    "path": str(self.cfg.recording_path) if self.cfg.recording_path else None,
                    "samples": prim.recorded if prim is not None else 0,
                },
                "imus": [copy_json(s.result_summary()) for s in self.streams],
                "calibration_id": self.calibration_id,
                "calibration_ids": list(self.calibration_ids),
                "warmup": copy_json(self.warmup_info),
                "reconnect": copy_json(self.reconnect_info),
                "warnings": list(self.warnings),
            }
            return snap

    def stats(self) -> dict[str, Any]:
        base = {"samples": 0, "gaps": 0, "lost_samples": 0, "dropped_samples": 0, "malformed": 0}
        if self.link is not None:
            with contextlib.suppress(Exception):
                base.update(self.link.stats())
        elif self._final_stats is not None:
            base.update(self._final_stats)
        return base

    def compact(self) -> None:
        """Drop what only a live session needs: the driver (with its queue and, for a
        simulated device, its whole motion schedule), the link and the live detectors'
        running sums, and the 10 Hz ``live`` events of its history (~2 000 small dicts,
        ~1 MB: the live view is over once it has ended). An ended session stays listed
        (``SessionManager.keep_ended``) for the page and the API, which read only its
        snapshot, result and events; kept whole, each held ~3–5 MB at 400 Hz
        (benchmarks/bench_soak.py)."""
        if self.live:
            return
        with self.lock:
            if self.link is not None:
                with contextlib.suppress(Exception):
                    self._final_stats = self.link.stats()
            self.link = None
            self.driver = None
            self._sent_prompt = None
            for stream in self.streams:
                stream.detector = None
                stream.run = None
        self.events.forget("live")

    def result(self) -> dict[str, Any] | None:
        """The calibration record plus ``params`` (what will be written), once fitted."""
        with self.lock:
            return None if self.record is None else copy_json(self.record)

    def poses_for_fit(self) -> tuple[int, int]:
        """(still poses so far, the fewest the fit takes): finishing below it would fail."""
        from station.sessions.phases.warmup import detector_config

        with self.lock:
            done = len(self.poses)
        return done, int(detector_config(self).min_intervals)

    def request_finish(self) -> None:
        self.finish_requested.set()

    def request_write(self, force: bool = False, reboot: bool | None = None) -> None:
        self.write_force = bool(force)
        if reboot is not None:
            self.cfg.reboot = bool(reboot)
        self.write_requested.set()

    def request_cancel(self, reason: str = "cancelled by request") -> None:
        self.cancel_reason = reason
        self.cancel_requested.set()

    def mark_discarded(self, error: dict[str, Any]) -> None:
        """An ended (failed) session given up by the operator: ``cancelled``, recording kept."""
        with self.lock:
            self.state = self._settled = "cancelled"
            self.error = dict(error)
            self.updated_at = utc_now_iso()
        self.store_call("update_session", self.id, state="cancelled", error=dict(error))

    def wait_for(self, states: Iterable[str], timeout: float | None = None) -> bool:
        """Block until the session is in one of ``states`` (or ended); True if it is."""
        wanted = set(states)
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._changed:
            while self._settled not in wanted and self._settled not in TERMINAL:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    break
                self._changed.wait(left)
            return self._settled in wanted

    def join(self, timeout: float | None = None) -> None:
        if self._thread is not None:
            self._thread.join(timeout)

    # ============================================================ state changes
    def set_state(self, new: str, reason: str = "") -> None:
        with self.lock:
            old = self.state
            if old == new:
                return
            self.state = new
            self.updated_at = utc_now_iso()
        self.store_call("update_session", self.id, state=new, error=self.error)
        self.events.publish("state", {"from": old, "to": new, "reason": reason}, self.t_device)
        self.notify("state", {"from": old, "to": new, "reason": reason})
        with self.lock:  # waiters see a state once it is stored and announced
            self._settled = new
            self._changed.notify_all()

    def publish_progress(self) -> None:
        with self.lock:
            progress = dict(self.progress)
        self.events.publish("progress", progress, self.t_device)

    def set_prompt(self, text: str, target: np.ndarray | None, **extra: Any) -> None:
        """Prompt the operator; ``target`` is in the sequence's frame (vehicle / fixture)."""
        tgt = None if target is None else [round(float(x), 6) for x in target]
        if target is not None and self.cfg.run_id is not None and "rotation" not in extra:
            # a fixture run: the motion from the current pose, for a robot (quaternions.py)
            extra["rotation"] = self.sequencer.prompt_rotation(target)
        prompt = {"text": text, "target": tgt, **extra}
        with self.lock:
            self.prompt = prompt
        self.events.publish("prompt", copy_json(prompt), self.t_device)
        driver, prim = self.driver, self.primary
        if driver is not None:
            local = None
            if target is not None:
                rot = np.eye(3)
                if prim is not None:
                    with contextlib.suppress(KeyError):
                        rot = self.sequencer.rotation(self.pid(prim))
                local = rot.T @ np.asarray(target, float)  # sequence frame → stored frame
            decisions = self.sequencer.decisions
            if self._prompt_unchanged(driver, local, decisions):
                # the device has this prompt already and no pose was decided since: a
                # simulated operator or a robot told again would do the pose again, so a
                # hold would look twice as long (the prompt repeated when collecting
                # starts after the warm-up prompted it). After a decision the same target
                # is a new request (the pose was taken elsewhere) and is handed over.
                return
            self._sent_prompt = (driver, local, decisions)
            with contextlib.suppress(DriverError):  # a hint only
                driver.follow_prompt(local)

    def _prompt_unchanged(self, driver: Any, local: np.ndarray | None, decisions: int) -> bool:
        sent = self._sent_prompt
        if sent is None or sent[0] is not driver or sent[2] != decisions:
            return False  # never sent, a new driver (after a reconnect), or a new request
        if sent[1] is None or local is None:
            return sent[1] is None and local is None
        return bool(np.array_equal(sent[1], local))

    def store_call(
        self, name: str, *args: Any, on_result: Callable[[Any], None] | None = None, **kwargs: Any
    ) -> Any:
        """Storage must not stop a calibration: failures are logged and shown as warnings,
        and writes are kept in order and written when the database is back (a database
        restarted under a running session loses nothing; ``on_result`` gets the answer of
        a write done later, e.g. the id of a saved calibration)."""
        if self.store is None:
            return None
        if self._store_pending and not self._flush_store():
            if name in STORE_WRITES:
                self._store_pending.append((name, args, kwargs, on_result))
            return None
        try:
            result = getattr(self.store, name)(*args, **kwargs)
        except Exception as exc:
            self._store_failed(name, exc)
            if name in STORE_WRITES:
                self._store_pending.append((name, args, kwargs, on_result))
            return None
        if on_result is not None:
            on_result(result)
        return result

    def _store_failed(self, name: str, exc: Exception) -> None:
        self.store_errors += 1
        msg = f"storage: {name} failed: {exc} (kept: written when the database is back)"
        log.warning("session %s: %s", self.id, msg)
        with self.lock:
            if len(self.warnings) < 20:
                self.warnings.append(msg)

    def _flush_store(self, force: bool = False) -> bool:
        """Write what the database missed, oldest first; True when nothing is left.
        Tries at most every STORE_RETRY_S (wall) unless ``force``."""
        now = time.monotonic()
        if not force and now - self._store_retry_wall < STORE_RETRY_S:
            return not self._store_pending
        self._store_retry_wall = now
        while self._store_pending:
            name, args, kwargs, on_result = self._store_pending[0]
            try:
                result = getattr(self.store, name)(*args, **kwargs)
            except Exception:
                return False
            self._store_pending.pop(0)
            if on_result is not None:
                on_result(result)
        with self.lock:
            self.warnings.append("storage: the database is back; every record was written")
        return True

    def notify(self, kind: str, payload: dict[str, Any]) -> None:
        """Events to the line (webhooks / MQTT); never blocks or fails the session."""
        if self.notifier is None:
            return
        try:
            self.notifier.publish(
                kind,
                {"session": self.id, "serial": self.cfg.serial, "run": self.cfg.run_id, **payload},
            )
        except Exception as exc:  # a broken notifier is a warning, not a failed calibration
            log.warning("session %s: notify %s failed: %s", self.id, kind, exc)

    def check_cancel(self) -> None:
        if self.cancel_requested.is_set():
            raise Cancelled

    def pid(self, stream: SensorStream) -> str:
        """The stream's participant id in the pose sequence."""
        return f"{self.id}/{stream.instance}"

    # ============================================================ live view
    def frame_rotation(self) -> np.ndarray:
        """(3, 3) the primary stream's frame → the pose sequence's (board rotation, then
        the fixture slot's), as the live view's gravity and the prompts use."""
        rot = self.board_rotation if self.board_rotation is not None else np.eye(3)
        if self.cfg.slot_rotation is not None:  # the sequence's frame, as in connect
            rot = np.asarray(self.cfg.slot_rotation, float).reshape(3, 3) @ rot
        return rot

    def update_live(self, batches: dict[int, Any]) -> None:
        prim = self.primary
        if prim is None or prim.instance not in batches:
            return
        batch = batches[prim.instance]
        self.t_device = prim.t_device
        mean = batch.accel[-min(len(batch), 16) :].mean(axis=0)
        norm = float(np.linalg.norm(mean))
        g = mean / (norm or 1.0)
        rot = self.frame_rotation()
        with self.lock:
            self.live_view = {
                "gravity": [round(float(x), 5) for x in rot @ g],
                "accel_norm": round(norm, 5),
                "still": self.live_view.get("still", False),
                "t_device": round(float(batch.t[-1]), 4),
            }
            live_now = dict(self.live_view)
        now = time.monotonic()
        if now - self._last_live_wall >= LIVE_EVENT_PERIOD_S:
            self._last_live_wall = now
            self.events.publish("live", live_now, self.t_device)

    def set_still(self, still: bool) -> None:
        with self.lock:
            self.live_view["still"] = bool(still)

    # ================================================= sequencer listener
    def on_pose_accepted(self, pose: dict[str, Any], runs: dict[str, StillRun]) -> None:
        prim = self.primary
        times = pose.get("t") or {}
        own_t = times.get(self.pid(prim)) if prim is not None else None
        mine = {
            "index": pose["index"],
            "gravity": pose["gravity"],
            "t": own_t if own_t is not None else [],
        }
        if pose.get("kind"):
            mine["kind"] = pose["kind"]
        for stream in self.streams:
            st = times.get(self.pid(stream))
            if st is not None:
                entry: dict[str, Any] = {"index": pose["index"], "t": list(st)}
                run = runs.get(self.pid(stream))
                if run is not None:  # its mean raw reading: the unit's reading signature
                    entry["accel"] = run.mean_accel.tolist()
                stream.poses.append(entry)
        prog = self.sequencer.progress()
        with self.lock:
            self.poses.append(mine)
            self.tiles = prog.get("tiles") or []
            self.uncertainty = prog.get("uncertainty")
            if "poses_to_go" in prog:
                self.progress["poses_to_go"] = prog["poses_to_go"]
            self.coverage = prog["coverage"]
            self.progress["poses_done"] = prog["poses_done"]
            self.progress["poses_needed"] = prog["poses_needed"]
            self.progress["hold"] = 0.0
        self.events.publish(
            "pose_accepted",
            {
                "index": mine["index"],
                "gravity": mine["gravity"],
                "t": mine["t"],
                "text": pose["text"],
            },
            self.t_device,
        )
        self.publish_progress()

    def on_pose_rejected(self, reason: str, text: str) -> None:
        self.events.publish("pose_rejected", {"reason": reason, "text": text}, self.t_device)

    def on_prompt(self, text: str, target: np.ndarray | None) -> None:
        tiles = self.sequencer.tiles()  # the current tile changed
        with self.lock:
            self.tiles = tiles
        if self.plan.thermal is not None:
            return  # a thermal session prompts its own poses (phases.thermal_collect)
        if self.state in ("collecting", "warmup", "reconnecting"):
            self.set_prompt(text, target)

    # ================================================================= the run
    def _main(self) -> None:
        from station.sessions import phases

        final = ("failed", "")
        try:
            phases.connect.run(self)
            if self.cfg.resume:
                phases.resume.run(self)
            else:
                phases.warmup.run(self)
            if self.plan.thermal is not None:  # a temperature calibration (DESIGN section 13)
                phases.thermal_collect.run(self)
                phases.thermal_fit.run(self)
                phases.review.run(self)
                phases.thermal_write.run(self)
                phases.thermal_verify.run(self)
            else:
                phases.collect.run(self)
                phases.fit.run(self)
                phases.review.run(self)
                phases.write.run(self)
                phases.verify.run(self)
            final = ("done", "verified" if (self.verify or {}).get("ok") else "written")
        except Cancelled:
            final = ("cancelled", self.cancel_reason)
        except Failure as exc:
            final = self.fail(exc.code, exc.message, exc.hint)
        except DriverError as exc:
            if self.cfg.resume and self.state == "connecting":
                final = self.fail(
                    "interrupted",
                    "the session was interrupted by a station restart and its device is not "
                    f"reachable now ({exc.message})",
                    "fit what it collected (POST /api/sessions/{id}/fit) or discard it "
                    "(POST /api/sessions/{id}/discard)",
                )
            else:
                final = self.fail(exc.code, self.driver_message(exc), self.driver_hint(exc))
        except CalibrationError as exc:
            final = self.fail(
                exc.code,
                f"the fit failed: {exc.message}",
                exc.hint or "collect more, better separated still poses and try again",
            )
        except StationError as exc:
            final = self.fail(exc.code, exc.message, exc.hint)
        except Exception as exc:  # a bug: still a clear, typed end for the operator
            log.exception("session %s crashed", self.id)
            final = self.fail(
                "internal_error",
                f"the station hit an internal error: {exc!r}",
                "the recording is kept; report this with the session id",
            )
        finally:
            # release everything first: whoever sees the end state may reuse the device
            self.finish_recordings()
            self.close_driver()
            if self.shared_sequencer:
                self.sequencer.leave(self.id)
            self._flush_store(force=True)
            phases.outcome.settle(self, final[0])
            if self._on_end is not None:
                self._on_end(self)
            self.set_state(*final)
            self.events.close()
            if self._store_pending:
                self._retry_store_in_background()
            release_free_memory()  # the fit's temporaries: see station/memory.py

    def _retry_store_in_background(self) -> None:
        """The session is over but the database is still away: keep trying on a thread of
        its own until it is back (or STORE_GIVE_UP_S), so the records are not lost."""

        def retry() -> None:
            end = time.monotonic() + STORE_GIVE_UP_S
            while self._store_pending and time.monotonic() < end:
                time.sleep(STORE_RETRY_S)
                self._flush_store(force=True)
            if self._store_pending:
                log.error(
                    "session %s: %d database write(s) lost after %g s; the recording is kept",
                    self.id,
                    len(self._store_pending),
                    STORE_GIVE_UP_S,
                )

        threading.Thread(target=retry, name=f"store-retry-{self.id}", daemon=True).start()

    def fail(self, code: str, message: str, hint: str | None) -> tuple[str, str]:
        """Record the error (and its event); the state becomes ``failed`` after cleanup."""
        self.finish_recordings()
        error = {"code": code, "message": message, "hint": hint}
        with self.lock:
            self.error = error
        self.events.publish("error", dict(error), self.t_device)
        return "failed", message

    def driver_message(self, exc: DriverError) -> str:
        where = self.state
        if isinstance(exc, DeviceDisconnected):
            return f"the device disconnected during {where}: {exc.message}"
        if isinstance(exc, DeviceTimeout):
            return f"the device stopped answering during {where}: {exc.message}"
        return f"device error during {where}: {exc.message}"

    def driver_hint(self, exc: DriverError) -> str:
        prim = self.primary
        recorded = prim.recorded if prim is not None else 0
        keep = (
            f"; the {recorded} samples received so far are kept with the session "
            "(they can be fitted later)"
            if recorded
            else ""
        )
        if isinstance(exc, DeviceDisconnected | DeviceTimeout):
            return (exc.hint or "check the cable, power and link, then start a new session") + keep
        return (exc.hint or "check the device and start a new session") + keep

    def finish_recordings(self) -> None:
        for stream in self.streams:
            stream.finish_recording()

    def close_driver(self) -> None:
        driver = self.driver
        if driver is None:
            return
        with contextlib.suppress(Exception):
            driver.stop()
        with contextlib.suppress(Exception):
            driver.close()
