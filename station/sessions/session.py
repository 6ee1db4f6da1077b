"""One calibration of one device: the state machine of DESIGN section 6 on its own thread.

``connecting → warmup → collecting → fitting → review → writing → verifying → done``;
``failed`` / ``cancelled`` from any state. Every change is an event on
:attr:`Session.events`. All durations are on the device clock; the wall clock
only paces the loop and times out a silent device.

The session thread reads the driver in chunks (whatever is queued, at most
~50 times a second), appends each chunk to the session's raw recording, feeds
the live detector and reacts per still/moving *run*, never per sample.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import math
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drivers.base import Driver, SampleBatch
from drivers.errors import (
    DeviceDisconnected,
    DeviceTimeout,
    DriverError,
    UnknownParameter,
    WriteMismatch,
    WriteRefused,
)
from station.calibration.errors import CalibrationError
from station.errors import StationError
from station.sessions import detector as live
from station.sessions.events import EventBus, utc_now_iso
from station.sessions.guidance import Guide, describe_direction, pose_prompt
from station.sessions.plans import Plan
from station.states import STATES, TERMINAL  # noqa: F401  (STATES re-exported)
from station.targets import (
    WritePlan,
    build_write_plan,
    fit_models,
    read_back_matches,
    review_checks,
    verify_checks,
)

log = logging.getLogger(__name__)

LIVE_EVENT_PERIOD_S = 0.1  # wall: `live` events at most 10 Hz
LOOP_PERIOD_S = 0.02  # wall: the loop wakes at most 50 times a second


class _Cancelled(BaseException):
    """Raised in the session thread when a cancel was requested (a BaseException so
    that no ``except Exception`` on the way, e.g. inside the engine, swallows it)."""


class _Failure(Exception):
    """Ends the session ``failed`` with this code, message and hint."""

    def __init__(self, code: str, message: str, hint: str | None = None) -> None:
        super().__init__(message)
        self.code, self.message, self.hint = code, message, hint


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


@dataclass
class _Run:
    """A still run of decided samples: sums for its mean gravity direction."""

    t0: float
    t1: float
    n: int = 0
    sum_a: np.ndarray = field(default_factory=lambda: np.zeros(3))
    sum_g: np.ndarray = field(default_factory=lambda: np.zeros(3))
    evaluated: bool = False

    @property
    def duration(self) -> float:
        return self.t1 - self.t0

    @property
    def gravity(self) -> np.ndarray:
        g = self.sum_a / max(self.n, 1)
        return g / (np.linalg.norm(g) or 1.0)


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
    ) -> None:
        self.cfg = cfg
        self.id = cfg.session_id
        self.plan = cfg.plan
        self._store = store
        self._driver_factory = driver_factory
        self._recording_factory = recording_factory
        self._on_end = on_end
        self._lock = threading.RLock()
        self._changed = threading.Condition(self._lock)
        self.events = EventBus(self.id, self.snapshot)
        self.state = "connecting"
        self._settled = "connecting"
        self.created_at = utc_now_iso()
        self.updated_at = self.created_at
        self.driver: Driver | None = None
        self.info: Any = None
        self.error: dict[str, Any] | None = None
        self.prompt: dict[str, Any] | None = None
        self.review: dict[str, Any] | None = None
        self.write_result: dict[str, Any] | None = None
        self.verify: dict[str, Any] | None = None
        self.record: dict[str, Any] | None = None
        self.write_plan: WritePlan | None = None
        self.warnings: list[str] = []
        self.calibration_id: int | None = None
        self._poses: list[dict[str, Any]] = []
        self._pose_dirs = np.empty((0, 3))
        self._coverage: dict[str, Any] = {"score": 0.0, "worst_parameter": None}
        self._progress: dict[str, Any] = {
            "poses_done": 0,
            "poses_needed": 0,
            "hold": 0.0,
            "warmup": 0.0,
        }
        self._live: dict[str, Any] = {
            "gravity": None,
            "accel_norm": None,
            "still": False,
            "t_device": None,
        }
        self._stats: dict[str, int] = {
            "samples": 0,
            "gaps": 0,
            "lost_samples": 0,
            "dropped_samples": 0,
            "malformed": 0,
        }
        self._finish = threading.Event()
        self._cancel = threading.Event()
        self._write = threading.Event()
        self._write_force = False
        self._cancel_reason = "cancelled by request"
        self._thread: threading.Thread | None = None
        self._writer: Any = None
        self._recorded = 0
        self._t_device: float | None = None
        self._last_live_wall = 0.0
        self._last_pump_wall = 0.0
        self._last_data_wall = time.monotonic()
        self._warm_chunks: list[SampleBatch] = []
        self._convention: Any = None
        self._window = 2
        self._rate = 100.0
        self._k = live.LIVE_K
        self._threshold = math.inf
        self.warmup_info: dict[str, Any] | None = None
        self._guide = Guide(self.plan, cfg.gravity)
        self.store_errors = 0
        self._store_call(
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

    def snapshot(self) -> dict[str, Any]:
        """The session as docs/contracts.md section 6 describes it (a deep copy)."""
        with self._lock:
            info = self.info
            return {
                "id": self.id,
                "state": self.state,
                "created_at": self.created_at,
                "updated_at": self.updated_at,
                "device": {
                    "string": self.cfg.device,
                    "profile": self.cfg.profile,
                    "kind": getattr(info, "kind", None),
                    "unique_id": getattr(info, "unique_id", None),
                    "firmware": getattr(info, "firmware", None),
                    "name": getattr(info, "name", None),
                },
                "serial": self.cfg.serial,
                "operator": self.cfg.operator,
                "plan": self.plan.name,
                "prompt": None if self.prompt is None else dict(self.prompt),
                "progress": dict(self._progress),
                "live": dict(self._live),
                "poses": [_copy(p) for p in self._poses],
                "coverage": dict(self._coverage),
                "stats": dict(self._stats),
                "review": _copy(self.review),
                "write": _copy(self.write_result),
                "verify": _copy(self.verify),
                "error": None if self.error is None else dict(self.error),
                "recording": {
                    "path": str(self.cfg.recording_path) if self.cfg.recording_path else None,
                    "samples": self._recorded,
                },
                "calibration_id": self.calibration_id,
                "warmup": _copy(self.warmup_info),
                "warnings": list(self.warnings),
            }

    def result(self) -> dict[str, Any] | None:
        """The calibration record plus ``params`` (what will be written), once fitted."""
        with self._lock:
            return None if self.record is None else _copy(self.record)

    def request_finish(self) -> None:
        self._finish.set()

    def request_write(self, force: bool = False) -> None:
        self._write_force = bool(force)
        self._write.set()

    def request_cancel(self, reason: str = "cancelled by request") -> None:
        self._cancel_reason = reason
        self._cancel.set()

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
    def _set_state(self, new: str, reason: str = "") -> None:
        with self._lock:
            old = self.state
            if old == new:
                return
            self.state = new
            self.updated_at = utc_now_iso()
        self._store_call("update_session", self.id, state=new, error=self.error)
        self.events.publish("state", {"from": old, "to": new, "reason": reason}, self._t_device)
        with self._lock:  # waiters see a state once it is stored and announced
            self._settled = new
            self._changed.notify_all()

    def _publish_progress(self) -> None:
        with self._lock:
            progress = dict(self._progress)
        self.events.publish("progress", progress, self._t_device)

    def _set_prompt(self, text: str, target: np.ndarray | None) -> None:
        tgt = None if target is None else [round(float(x), 6) for x in target]
        with self._lock:
            self.prompt = {"text": text, "target": tgt}
        self.events.publish("prompt", {"text": text, "target": tgt}, self._t_device)
        if self.driver is not None:
            with contextlib.suppress(DriverError):  # a hint only
                self.driver.follow_prompt(None if target is None else np.asarray(target, float))

    def _store_call(self, name: str, *args: Any, **kwargs: Any) -> Any:
        """Storage must not stop a calibration: failures are logged and shown as warnings."""
        if self._store is None:
            return None
        try:
            return getattr(self._store, name)(*args, **kwargs)
        except Exception as exc:
            self.store_errors += 1
            msg = f"storage: {name} failed: {exc}"
            log.warning("session %s: %s", self.id, msg)
            with self._lock:
                if len(self.warnings) < 20:
                    self.warnings.append(msg)
            return None

    # ================================================================= the run
    def _main(self) -> None:
        final = ("failed", "")
        try:
            self._connect()
            self._warmup()
            self._collect()
            self._fit()
            self._review()
            self._write_params()
            self._verify()
            final = ("done", "verified")
        except _Cancelled:
            final = ("cancelled", self._cancel_reason)
        except _Failure as exc:
            final = self._fail(exc.code, exc.message, exc.hint)
        except DriverError as exc:
            final = self._fail(exc.code, self._driver_message(exc), self._driver_hint(exc))
        except CalibrationError as exc:
            final = self._fail(
                exc.code,
                f"the fit failed: {exc.message}",
                exc.hint or "collect more, better separated still poses and try again",
            )
        except StationError as exc:
            final = self._fail(exc.code, exc.message, exc.hint)
        except Exception as exc:  # a bug: still a clear, typed end for the operator
            log.exception("session %s crashed", self.id)
            final = self._fail(
                "internal_error",
                f"the station hit an internal error: {exc!r}",
                "the recording is kept; report this with the session id",
            )
        finally:
            # release everything first: whoever sees the end state may reuse the device
            self._finish_recording()
            self._close_driver()
            if self._on_end is not None:
                self._on_end(self)
            self._set_state(*final)
            self.events.close()

    def _fail(self, code: str, message: str, hint: str | None) -> tuple[str, str]:
        """Record the error (and its event); the state becomes ``failed`` after cleanup."""
        self._finish_recording()
        error = {"code": code, "message": message, "hint": hint}
        with self._lock:
            self.error = error
        self.events.publish("error", dict(error), self._t_device)
        return "failed", message

    def _driver_message(self, exc: DriverError) -> str:
        where = self.state
        if isinstance(exc, DeviceDisconnected):
            return f"the device disconnected during {where}: {exc.message}"
        if isinstance(exc, DeviceTimeout):
            return f"the device stopped answering during {where}: {exc.message}"
        return f"device error during {where}: {exc.message}"

    def _driver_hint(self, exc: DriverError) -> str:
        rec = self.cfg.recording_path
        keep = (
            f"; the {self._recorded} samples received so far are saved in {rec} "
            "(station calibrate can fit them offline)"
            if rec is not None and self._recorded
            else ""
        )
        if isinstance(exc, DeviceDisconnected | DeviceTimeout):
            return (exc.hint or "check the cable, power and link, then start a new session") + keep
        return (exc.hint or "check the device and start a new session") + keep

    # ---------------------------------------------------------------- connect
    def _connect(self) -> None:
        self.events.publish("state", {"from": None, "to": "connecting", "reason": "created"})
        self._set_prompt("Connecting to the device…", None)
        driver = self._driver_factory(self.cfg.device)
        self.driver = driver
        self._check_cancel()
        info = driver.open()
        with self._lock:
            self.info = info
            if not self.cfg.serial:
                self.cfg.serial = info.unique_id
        device_id = self._store_call(
            "upsert_device", info.unique_id, info.kind, self.cfg.serial, info.firmware, info.name
        )
        self._store_call("update_session", self.id, device_id=device_id, serial=self.cfg.serial)
        with self._lock:
            self._convention = driver.convention()
        driver.set_corrected_output(False)
        driver.start(self.cfg.rate_hz)
        self._last_data_wall = time.monotonic()

    def _open_recording(self, first: SampleBatch | None) -> None:
        """(Re)start the raw recording, beginning with ``first`` (the still start)."""
        self._finish_recording(delete=True)
        path = self.cfg.recording_path
        if path is None or self._recording_factory is None:
            return
        path.parent.mkdir(parents=True, exist_ok=True)
        info = self.info
        meta = {
            "schema": "station.session-recording/1",
            "session": self.id,
            "device": self.cfg.device,
            "kind": getattr(info, "kind", ""),
            "unique_id": getattr(info, "unique_id", ""),
            "serial": self.cfg.serial,
            "plan": self.plan.name,
            "warmup_s": self.plan.warmup_s,
            "init_s": self.plan.warmup_s,
            "gravity": self.cfg.gravity,
            "units": {"accelerometer": "m/s^2", "gyroscope": "rad/s"},
            "rate_hz": self.cfg.rate_hz,
            "note": "fit with: station calibrate FILE --init-s <init_s> --gravity <gravity>",
        }
        self._writer = self._recording_factory(path, meta)
        self._recorded = 0
        if first is not None and len(first):
            self._writer.append(first.t, first.accel, first.gyro, first.temp)
            self._recorded += len(first)

    def _finish_recording(self, delete: bool = False) -> None:
        writer, self._writer = self._writer, None
        if writer is None:
            return
        try:
            writer.flush()
            writer.close()
        except Exception as exc:
            log.warning("session %s: closing the recording failed: %s", self.id, exc)
        if delete and self.cfg.recording_path is not None:
            self.cfg.recording_path.unlink(missing_ok=True)

    def _close_driver(self) -> None:
        driver = self.driver
        if driver is None:
            return
        with contextlib.suppress(Exception):
            driver.stop()
        with contextlib.suppress(Exception):
            driver.close()

    # ----------------------------------------------------------------- stream
    def _check_cancel(self) -> None:
        if self._cancel.is_set():
            raise _Cancelled

    def _pump(self, record: bool = True) -> SampleBatch | None:
        """Everything the driver has queued (waiting up to 0.2 s wall), recorded and counted."""
        self._check_cancel()
        pause = LOOP_PERIOD_S - (time.monotonic() - self._last_pump_wall)
        if pause > 0:
            time.sleep(pause)
        self._last_pump_wall = time.monotonic()
        driver = self.driver
        assert driver is not None
        batch = driver.read(timeout=0.2)
        if batch is None:
            silent = time.monotonic() - self._last_data_wall
            if silent > self.cfg.no_data_timeout_s:
                raise DeviceTimeout(
                    f"no samples for {silent:.0f} s",
                    hint="check that the device is streaming (rate, link, power)",
                )
            self._check_cancel()
            return None
        try:
            rest = driver.read_all()
        except DriverError:
            rest = None  # raised again by the next read, after this batch is used
        if rest is not None and len(rest):
            batch = SampleBatch.concat([batch, rest])
        self._last_data_wall = time.monotonic()
        last = self._t_device
        if (last is not None and batch.t[0] < last) or np.any(np.diff(batch.t) < 0):
            # the recording and every duration need one monotonic device clock (repeated
            # stamps of a quantised clock are fine: the recording's reader re-times them)
            raise _Failure(
                "device_rebooted",
                f"the device clock went back during {self.state} (the device restarted?)",
                "keep the device powered and start a new session"
                + (
                    f"; the samples before the restart are saved in {self.cfg.recording_path}"
                    if self._recorded
                    else ""
                ),
            )
        if record and self._writer is not None:
            self._writer.append(batch.t, batch.accel, batch.gyro, batch.temp)
            self._recorded += len(batch)
        self._t_device = float(batch.t[-1])
        st = driver.stats
        with self._lock:
            self._stats = {
                "samples": self._stats["samples"] + len(batch),
                "gaps": st.gaps,
                "lost_samples": st.lost_samples,
                "dropped_samples": st.dropped_samples,
                "malformed": st.malformed,
            }
        self._update_live(batch)
        return batch

    def _update_live(self, batch: SampleBatch, still: bool | None = None) -> None:
        mean = batch.accel[-min(len(batch), 16) :].mean(axis=0)
        norm = float(np.linalg.norm(mean))
        with self._lock:
            self._live = {
                "gravity": [round(float(x), 5) for x in mean / (norm or 1.0)],
                "accel_norm": round(norm, 5),
                "still": self._live.get("still", False) if still is None else bool(still),
                "t_device": round(float(batch.t[-1]), 4),
            }
            live_now = dict(self._live)
        now = time.monotonic()
        if now - self._last_live_wall >= LIVE_EVENT_PERIOD_S:
            self._last_live_wall = now
            self.events.publish("live", live_now, self._t_device)

    def _set_still(self, still: bool) -> None:
        with self._lock:
            self._live["still"] = bool(still)

    def _detector_config(self) -> Any:
        """The static detector's settings: the session's, with the plan's ``min_intervals``."""
        import dataclasses

        from station.calibration import static_detection as sd

        cfg = self.cfg.detector or sd.DetectorConfig()
        if self.plan.min_intervals is not None:
            cfg = dataclasses.replace(cfg, min_intervals=self.plan.min_intervals)
        return cfg

    # ----------------------------------------------------------------- warmup
    def _warmup(self) -> None:
        """Wait for ``warmup_s`` of stillness; measure noise, gyro bias and the threshold.

        Before the threshold is known, each moving variance is compared with
        k × the quietest 0.5 s block of moving variance seen so far (the noise
        floor). An attempt whose largest variance exceeds that restarts the
        warmup (``warmup_restart``) and the recording, which always begins with
        the still start so that ``station calibrate --init-s warmup_s`` on it
        sees the same initial period.
        """

        self._set_state("warmup", "connected")
        info = self.info
        warm = self.plan.warmup_s
        self._set_prompt(
            f"Put the device down and keep it completely still for {warm:g} s "
            f"({getattr(info, 'name', '') or getattr(info, 'kind', 'device')})",
            None,
        )
        cfg = self._detector_config()
        k = live.live_k(cfg)
        first = self._first_samples()
        rate = self._rate
        self._window = live.window_for(rate, cfg)
        self._k = k
        det = self._det = live.LiveDetector(self._window)
        block = max(1, round(0.5 * rate))
        floor = math.inf
        leftover = np.empty(0)
        attempt: dict[str, Any] | None = None
        last_progress = -1.0
        self._open_recording(first)
        self._warm_chunks = [first]
        batch: SampleBatch | None = first
        while True:
            if batch is None:
                batch = self._pump()
                if batch is None:
                    continue
                self._warm_chunks.append(batch)
            dec = det.push(batch.t, batch.accel, batch.gyro)
            batch = None
            if not len(dec):
                continue
            v = dec.variance
            # noise floor: the quietest whole block of moving variance so far
            leftover = np.concatenate([leftover, v])
            nblocks = leftover.size // block
            if nblocks:
                means = leftover[: nblocks * block].reshape(nblocks, block).mean(axis=1)
                floor = min(floor, float(means.min()))
                leftover = leftover[nblocks * block :]
            if not math.isfinite(floor):
                continue
            limit = k * max(floor, live.VARIANCE_FLOOR)
            if attempt is not None and attempt["max_var"] > limit:
                self._warmup_restart(attempt)  # the floor dropped: the attempt was not still
                attempt = None
            if attempt is None:
                still = np.flatnonzero(v <= limit)
                if still.size == 0:
                    self._set_still(False)
                    continue
                dec = dec.part(slice(int(still[0]), None))
                v = dec.variance
                attempt = {"t0": float(dec.t[0]), "t1": float(dec.t[0]), "max_var": 0.0}
                self._restart_recording_at(float(dec.t[0]) - (self._window - 1) / rate)
            moved = bool(np.any(v > limit))
            upto = int(np.argmax(v > limit)) if moved else v.size  # the still prefix
            if upto:
                attempt["max_var"] = max(attempt["max_var"], float(v[:upto].max()))
                attempt["t1"] = float(dec.t[upto - 1])
            if moved and attempt["t1"] - attempt["t0"] < warm:
                attempt["t1"] = float(dec.t[upto])
                self._warmup_restart(attempt)
                attempt = None
                self._set_still(False)
                continue
            self._set_still(True)
            done = (attempt["t1"] - attempt["t0"]) / warm
            with self._lock:
                self._progress["warmup"] = round(min(1.0, max(0.0, done)), 4)
            if done - last_progress >= 0.05 or done >= 1.0:
                last_progress = done
                self._publish_progress()
            if done >= 1.0:
                break
        self._finish_warmup(attempt, rate)

    def _first_samples(self) -> SampleBatch:
        """The first samples; sets ``_rate`` from their device timestamps."""
        batches: list[SampleBatch] = []
        n = 0
        while n < 32:
            b = self._pump()
            if b is not None:
                batches.append(b)
                n += len(b)
        first = SampleBatch.concat(batches)
        dt = np.diff(first.t)
        dt = dt[dt > 0]
        if dt.size == 0:
            raise _Failure(
                "bad_timestamps",
                "the device timestamps do not advance",
                "check the device clock / the driver's timestamp source",
            )
        self._rate = 1.0 / float(np.median(dt))
        self.cfg.rate_hz = self.cfg.rate_hz or self._rate
        return first

    def _restart_recording_at(self, t_start: float) -> None:
        """Re-create the recording so that it starts at ``t_start`` (the still start)."""
        chunks = [c for c in self._warm_chunks if len(c)]
        if not chunks:
            return
        if float(chunks[0].t[0]) >= t_start - 1e-9:
            return  # the recording already starts there
        allb = SampleBatch.concat(chunks)
        keep = allb.t >= t_start - 1e-9
        first = SampleBatch(
            allb.t[keep],
            allb.accel[keep],
            allb.gyro[keep],
            None if allb.temp is None else allb.temp[keep],
        )
        self._warm_chunks = [first]
        self._open_recording(first)

    def _warmup_restart(self, attempt: dict[str, Any]) -> None:
        held = attempt["t1"] - attempt["t0"]
        text = (
            f"The device moved after {held:.1f} s still: the warmup starts again. "
            f"Keep it completely still for {self.plan.warmup_s:g} s."
        )
        with self._lock:
            self._progress["warmup"] = 0.0
        self.events.publish("warmup_restart", {"text": text}, self._t_device)
        self._publish_progress()
        # keep only what the next attempt can start from (the last window)
        recent = SampleBatch.concat(self._warm_chunks)
        self._warm_chunks = [_tail(recent, 4 * self._window + 10_000)]

    def _finish_warmup(self, attempt: dict[str, Any], rate: float) -> None:
        rec = SampleBatch.concat(self._warm_chunks)
        self._warm_chunks = []
        init = rec.t - rec.t[0] < self.plan.warmup_s  # the offline fit's initial period
        acc, gyr = rec.accel[init], rec.gyro[init]
        noise = acc.std(axis=0)
        gyro_bias = gyr.mean(axis=0)
        self._threshold = live.threshold_from_still(acc, self._k)
        self._guide.noise_std = float(max(np.mean(noise), 1e-5))
        self._guide.samples_per_pose = max(10.0, self.plan.hold_s * rate)
        with self._lock:
            self._progress["warmup"] = 1.0
            self.warmup_info = {
                "noise_std": [float(x) for x in noise],
                "gyro_bias": [float(x) for x in gyro_bias],
                "threshold": self._threshold,
                "k": self._k,
                "window": self._window,
                "rate_hz": rate,
            }
        warm_pose = {
            "index": 0,
            "gravity": [round(float(x), 6) for x in _unit(acc.mean(axis=0))],
            "t": [round(attempt["t0"], 4), round(attempt["t1"], 4)],
            "kind": "warmup",
        }
        self._add_pose(warm_pose, "Warmup done: the still start counts as the first pose")

    # ------------------------------------------------------------- collecting
    def _add_pose(self, pose: dict[str, Any], text: str) -> None:
        with self._lock:
            self._poses.append(pose)
            self._pose_dirs = np.vstack([self._pose_dirs, pose["gravity"]])
            dirs = self._pose_dirs.copy()
            self._coverage = self._guide.coverage(dirs)
            self._progress["poses_done"] = self._guide.poses_done(dirs)
            self._progress["poses_needed"] = self._guide.poses_needed
            self._progress["hold"] = 0.0
        self.events.publish(
            "pose_accepted",
            {"index": pose["index"], "gravity": pose["gravity"], "t": pose["t"], "text": text},
            self._t_device,
        )
        self._publish_progress()

    def _prompt_next(self) -> bool:
        """Prompt the next pose; False when a fixed plan has nothing left to ask."""
        with self._lock:
            dirs = self._pose_dirs.copy()
            done = self._progress["poses_done"]
        target = self._guide.next_target(dirs, dirs[-1] if len(dirs) else None)
        if target is None:
            return False
        self._set_prompt(pose_prompt(target, done, self._guide.poses_needed), target)
        return True

    def _collect(self) -> None:
        self._set_state("collecting", "warmup done")
        self._prompt_next()
        det = self._det
        thr = self._threshold
        hold = self.plan.hold_s
        early = max(0.5, 0.3 * hold)
        run: _Run | None = _Run(0.0, 0.0, evaluated=True)  # the warmup run goes on
        stop_at: float | None = None
        while True:
            if self._finish.is_set() and stop_at is None:
                stop_at = -math.inf
            batch = self._pump()
            if batch is None:
                continue
            if stop_at is not None and float(batch.t[-1]) >= stop_at:
                break
            dec = det.push(batch.t, batch.accel, batch.gyro)
            if not len(dec):
                continue
            mask = dec.variance < thr  # the offline rule: still below the threshold
            cuts = np.flatnonzero(np.diff(mask.view(np.int8))) + 1
            bounds = np.concatenate([[0], cuts, [mask.size]])
            for s, e in itertools.pairwise(bounds):
                if not mask[s]:
                    if run is not None and not run.evaluated and run.duration >= early:
                        self._reject(
                            "moved_too_early",
                            f"Moved after {run.duration:.1f} s: hold each pose still for "
                            f"{hold:g} s until it is accepted",
                        )
                    if run is not None and self._poses and self._poses[-1].get("_run") is run:
                        with self._lock:  # the pose's hold ended: its final end time
                            self._poses[-1]["t"][1] = round(run.t1, 4)
                    run = None
                    continue
                if run is None:
                    run = _Run(float(dec.t[s]), float(dec.t[s]))
                run.t1 = float(dec.t[e - 1])
                run.n += e - s
                run.sum_a += dec.accel[s:e].sum(axis=0)
                run.sum_g += dec.gyro[s:e].sum(axis=0)
                if not run.evaluated and run.duration >= hold:
                    run.evaluated = True
                    self._evaluate_pose(run)
                    if stop_at is None and self._guide.complete(self._pose_dirs):
                        # record a little more so the last interval ends cleanly offline
                        stop_at = float(batch.t[-1]) + self._window / self._rate
            self._set_still(bool(mask[-1]))
            with self._lock:
                h = 0.0 if run is None or run.evaluated else min(1.0, run.duration / hold)
                changed = abs(h - self._progress["hold"]) >= 0.1 or (h == 0) != (
                    self._progress["hold"] == 0
                )
                self._progress["hold"] = round(h, 3)
            if changed:
                self._publish_progress()
        self._finish_recording()

    def _evaluate_pose(self, run: _Run) -> None:
        g = run.gravity
        with self._lock:
            dirs = self._pose_dirs.copy()
        on_target = False
        if not self.plan.guided:
            # a pose on a target not yet covered counts, however near an extra pose it is
            open_targets = self.plan.targets[~self._guide.covered_targets(dirs)]  # type: ignore[index]
            if len(open_targets):
                ang_t = np.degrees(np.arccos(np.clip(open_targets @ g, -1.0, 1.0)))
                on_target = bool(ang_t.min() <= self.plan.target_tolerance_deg)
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
        index = len(self._poses)
        pose = {
            "index": index,
            "gravity": [round(float(x), 6) for x in g],
            "t": [round(run.t0, 4), round(run.t1, 4)],
            "_run": run,
        }
        self._add_pose(pose, f"Pose {index + 1} accepted ({describe_direction(g)})")
        if not self._guide.complete(self._pose_dirs):
            self._prompt_next()
        else:
            self._set_prompt("All poses done: keep the device still while the station fits", None)

    def _reject(self, reason: str, text: str) -> None:
        self.events.publish("pose_rejected", {"reason": reason, "text": text}, self._t_device)

    # ---------------------------------------------------------------- fitting
    def _fit(self) -> None:
        from station.calibration import FitOptions, calibrate
        from station.recordings import load_recording

        self._set_state(
            "fitting", "poses done" if not self._finish.is_set() else "finish requested"
        )
        self._set_prompt("Fitting the calibration…", None)
        for pose in self._poses:
            pose.pop("_run", None)
        path = self.cfg.recording_path
        if path is None:
            raise _Failure("no_recording", "the session has no recording to fit")
        rec = load_recording(path)
        accel_model, gyro_model = fit_models(self._convention)
        full_accel = self.plan.accel_model  # what the poses can determine
        if full_accel == "scale_bias":
            accel_model = "scale_bias"
        init_s = self.plan.warmup_s
        det_cfg = self._detector_config()

        def progress(stage: str, fraction: float) -> None:
            self._check_cancel()
            with self._lock:
                self._progress["fit"] = round(float(fraction), 3)

        t0 = time.monotonic()
        full = calibrate(
            rec.t,
            rec.accel,
            rec.gyro,
            gravity=self.cfg.gravity,
            init_s=init_s,
            options=FitOptions(
                accel_model=full_accel,
                gyro_model="full",
                detector=det_cfg,
                gyro_bias=self.cfg.gyro_bias,
            ),
            progress=progress,
        ).to_record()
        if (accel_model, gyro_model) == (full_accel, "full"):
            stored = full
        else:
            stored = calibrate(
                rec.t,
                rec.accel,
                rec.gyro,
                gravity=self.cfg.gravity,
                init_s=init_s,
                options=FitOptions(
                    accel_model=accel_model,
                    gyro_model=gyro_model,
                    detector=det_cfg,
                    gyro_bias=self.cfg.gyro_bias,
                ),
                progress=progress,
            ).to_record()
        fit_s = time.monotonic() - t0
        self._check_cancel()
        plan = None
        if self._convention is not None:
            assert self.driver is not None
            plan = build_write_plan(self._convention, stored, self.driver.get_param)
        self.write_plan = plan
        record = _copy(full)
        record["recording"] = {
            "path": str(path),
            "samples": len(rec),
            "init_s": init_s,
            "warnings": list(rec.warnings),
        }
        record["session"] = {
            "id": self.id,
            "device": self.cfg.device,
            "profile": self.cfg.profile,
            "serial": self.cfg.serial,
            "operator": self.cfg.operator,
            "station_id": self.cfg.station_id,
            "plan": self.plan.name,
            "gyro_bias": self.cfg.gyro_bias,
            "poses": len(self._poses),
            "warmup": self.warmup_info,
        }
        record["target"] = {
            "convention": None if self._convention is None else self._convention.name,
            "accel_model": accel_model,
            "gyro_model": gyro_model,
            "stored_model": {
                "accelerometer": _sensor_part(stored["accelerometer"]),
                "gyroscope": _sensor_part(stored["gyroscope"]),
            },
        }
        record["params"] = {} if plan is None else plan.params()
        record["fit_wall_s"] = round(fit_s, 4)
        checks = review_checks(stored, self.cfg.limits, plan, full=full, gyro_model=gyro_model)
        review = {
            "pass": all(c["pass"] for c in checks),
            "checks": checks,
            "params": [] if plan is None else [c.as_dict() for c in plan.changes],
            "full_model": _residuals(full),
            "stored_model": _residuals(stored),
            "writable": plan is not None,
            "reboot_required": bool(plan and plan.reboot_required),
            "flags": (full.get("quality") or {}).get("flags", []),
        }
        record["review"] = review
        with self._lock:
            self.record = record
            self.review = review
            self._progress["fit"] = 1.0
        self.calibration_id = self._store_call(
            "save_calibration", self.id, self.cfg.serial, record, passed=review["pass"]
        )

    # ----------------------------------------------------------------- review
    def _review(self) -> None:
        self._set_state("review", "fitted")
        self.events.publish("review", _copy(self.review), self._t_device)
        if self.write_plan is None:
            self._set_prompt("Review the result (this device stores no parameters)", None)
        else:
            self._set_prompt("Review the result, then confirm the write to the device", None)
        while not self._write.is_set():
            self._pump(record=False)
        if self.write_plan is None:
            raise _Failure(
                "unsupported",
                "this device stores no calibration parameters",
                "export the record instead (GET /api/calibrations/{id}/export)",
            )

    # ---------------------------------------------------------------- writing
    def _write_params(self) -> None:
        plan = self.write_plan
        assert plan is not None and self.driver is not None
        driver = self.driver
        self._set_state("writing", "confirmed")
        self._set_prompt("Writing the parameters to the device: do not disconnect it", None)
        if plan.out_of_range:
            names = ", ".join(f"{c.name}={c.new:g}" for c in plan.out_of_range)
            raise _Failure(
                "out_of_range",
                f"the fit gives values the device cannot hold: {names}",
                "nothing was written; check the sensor and the fixture, then calibrate again",
            )
        writes: list[dict[str, Any]] = []
        with self._lock:
            self.write_result = {
                "ok": False,
                "writes": writes,
                "rolled_back": False,
                "reason": None,
                "rollback": [],  # filled by _rollback: a reloaded page can still list them
            }
        written: list[Any] = []
        failure: tuple[str, str, str | None] | None = None
        for change in plan.changes:
            self._check_cancel()
            read_back: float | None = None
            try:
                read_back = float(driver.set_param(change.name, change.new))
                ok = read_back_matches(change.new, read_back)
            except WriteMismatch as exc:
                read_back, ok = float(exc.read_back), False
            except (WriteRefused, UnknownParameter) as exc:
                self._log_write(writes, change, None, False)
                failure = (exc.code, exc.message, exc.hint)
                break
            except DeviceDisconnected:
                raise
            except DriverError as exc:  # timeout: the value may or may not have landed
                written.append(change)
                self._log_write(writes, change, None, False)
                failure = (exc.code, exc.message, exc.hint)
                break
            written.append(change)
            self._log_write(writes, change, read_back, ok)
            if not ok:
                failure = (
                    "write_mismatch",
                    f"{change.name}: wrote {change.new!r} but the device holds {read_back!r}",
                    "the device may clamp or round this parameter; check its valid range",
                )
                break
            self._pump(record=False)  # keep draining the stream between writes
        if failure is None:
            try:
                driver.save_params()
                self._store_call(
                    "record_param_write", self.id, "(save)", None, None, None, True, kind="save"
                )
            except DeviceDisconnected:
                raise
            except DriverError as exc:
                self._store_call(
                    "record_param_write", self.id, "(save)", None, None, None, False, kind="save"
                )
                failure = (exc.code, f"saving the parameters failed: {exc.message}", exc.hint)
        if failure is not None:
            rolled = self._rollback(written)
            with self._lock:
                self.write_result.update(
                    {"ok": False, "rolled_back": rolled, "reason": failure[1], "code": failure[0]}
                )
            hint = (
                "the parameters already written were restored to their old values"
                if rolled
                else "restoring the old values failed too: check the device's parameters by hand"
            )
            raise _Failure(
                failure[0], f"writing failed: {failure[1]}", f"{hint}. {failure[2] or ''}".strip()
            )
        with self._lock:
            self.write_result["ok"] = True

    def _log_write(
        self, writes: list[dict[str, Any]], change: Any, read_back: float | None, ok: bool
    ) -> None:
        entry = {
            "name": change.name,
            "old": change.old,
            "new": change.new,
            "read_back": read_back,
            "ok": bool(ok),
        }
        with self._lock:
            writes.append(entry)
        self.events.publish("write", dict(entry), self._t_device)
        self._store_call(
            "record_param_write",
            self.id,
            change.name,
            change.old,
            change.new,
            read_back,
            bool(ok),
            kind="write",
        )

    def _rollback(self, written: list[Any]) -> bool:
        """Restore the old values of ``written`` (newest first); True if all came back."""
        assert self.driver is not None
        all_ok = True
        for change in reversed(written):
            if change.old is None:
                continue
            read_back: float | None = None
            message: str | None = None
            try:
                read_back = float(self.driver.set_param(change.name, change.old))
                ok = read_back_matches(change.old, read_back)
                if not ok:
                    message = (
                        f"{change.name}: wrote {change.old!r} but the device holds {read_back!r}"
                    )
            except WriteMismatch as exc:
                read_back, ok, message = float(exc.read_back), False, exc.message
            except DriverError as exc:
                ok, message = False, exc.message
            all_ok &= ok
            entry = {"name": change.name, "value": change.old, "ok": bool(ok), "message": message}
            with self._lock:
                if self.write_result is not None:
                    self.write_result.setdefault("rollback", []).append(dict(entry))
            self.events.publish("rollback", entry, self._t_device)
            self._store_call(
                "record_param_write",
                self.id,
                change.name,
                change.new,
                change.old,
                read_back,
                ok,
                kind="rollback",
            )
        if written:
            try:
                self.driver.save_params()
            except DriverError:
                all_ok = False
        return all_ok

    # -------------------------------------------------------------- verifying
    def _verify(self) -> None:
        assert self.driver is not None
        driver = self.driver
        self._set_state("verifying", "written")
        current = self._live.get("gravity")
        tgt = None if current is None else np.asarray(current, float)
        self._set_prompt(f"Verifying: keep the device still for {self.cfg.verify_s:g} s", tgt)
        driver.set_corrected_output(True)
        # samples queued before the switch are uncorrected: drop them and a little more
        self._pump(record=False)
        t_switch = self._t_device if self._t_device is not None else -math.inf
        skip_until = t_switch + 0.25
        det = live.LiveDetector(self._window)
        run_t: list[np.ndarray] = []
        run_a: list[np.ndarray] = []
        run_g: list[np.ndarray] = []
        t_run0: float | None = None
        deadline = t_switch + self.cfg.verify_timeout_s
        result: dict[str, Any] | None = None
        while result is None:
            batch = self._pump(record=False)
            if batch is None:
                continue
            if float(batch.t[-1]) > deadline:
                result = {
                    "ok": False,
                    "accel_norm_error": None,
                    "gyro_norm": None,
                    "message": f"the device did not hold still for {self.cfg.verify_s:g} s "
                    f"within {self.cfg.verify_timeout_s:g} s",
                }
                break
            keep = batch.t > skip_until
            if not keep.any():
                continue
            dec = det.push(batch.t[keep], batch.accel[keep], batch.gyro[keep])
            if not len(dec):
                continue
            mask = dec.variance < self._threshold
            if not mask.all():
                last_moving = int(np.flatnonzero(~mask)[-1])
                run_t, run_a, run_g, t_run0 = [], [], [], None
                sl = slice(last_moving + 1, None)
            else:
                sl = slice(0, None)
            if dec.t[sl].size:
                run_t.append(dec.t[sl])
                run_a.append(dec.accel[sl])
                run_g.append(dec.gyro[sl])
                t_run0 = float(run_t[0][0]) if t_run0 is None else t_run0
            if t_run0 is not None and float(run_t[-1][-1]) - t_run0 >= self.cfg.verify_s:
                result = verify_checks(
                    np.concatenate(run_a), np.concatenate(run_g), self.cfg.gravity, self.cfg.limits
                )
                result["t"] = [round(t_run0, 4), round(float(run_t[-1][-1]), 4)]
        with contextlib.suppress(DriverError):
            driver.set_corrected_output(False)
        with self._lock:
            self.verify = result
        self.events.publish("verify", _copy(result), self._t_device)
        if not result["ok"]:
            raise _Failure(
                "verify_failed",
                f"the new calibration did not verify: {result['message']}",
                "the parameters stay written; check the fixture and the pose, then calibrate again",
            )
        self._set_prompt("Done: the device is calibrated", None)


# ------------------------------------------------------------------ helpers
def _copy(value: Any) -> Any:
    """A deep copy of JSON-like data (dicts, lists, scalars)."""
    if isinstance(value, dict):
        return {k: _copy(v) for k, v in value.items() if not str(k).startswith("_")}
    if isinstance(value, list | tuple):
        return [_copy(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.floating | np.integer | np.bool_):
        return value.item()
    return value


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v


def _tail(batch: SampleBatch, n: int) -> SampleBatch:
    if len(batch) <= n:
        return batch
    return SampleBatch(
        batch.t[-n:],
        batch.accel[-n:],
        batch.gyro[-n:],
        None if batch.temp is None else batch.temp[-n:],
    )


def _sensor_part(sensor: dict[str, Any]) -> dict[str, Any]:
    keys = ("misalignment", "scale", "bias", "matrix", "offset", "std", "residual_rms")
    return {k: _copy(sensor[k]) for k in keys if k in sensor}


def _residuals(record: dict[str, Any]) -> dict[str, Any]:
    return {
        "accel_residual_rms": record.get("accelerometer", {}).get("residual_rms"),
        "gyro_residual_rms": record.get("gyroscope", {}).get("residual_rms"),
    }
