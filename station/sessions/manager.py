"""The service's sessions: several at once, one live session per device.

``SessionManager(settings, store, profiles)`` (docs/contracts.md section 6)
resolves a request into a device string, a profile (limits, plan, rate) and a
plan, starts a :class:`Session` thread, and routes finish / write / cancel.
All methods are synchronous and return at once; ``await shutdown()`` cancels
the live sessions and waits for their threads without blocking the event loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import re
import secrets
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlencode

from drivers.base import Driver
from drivers.device_string import BadDeviceString, parse_device_string
from drivers.registry import open_driver
from station.calibration.engine import GYRO_BIAS_OPTIONS
from station.sessions.errors import (
    BadRequest,
    ConfirmRequired,
    DeviceBusy,
    InvalidState,
    ReviewFailed,
    SessionNotFound,
    SpanTooSmallToFinish,
    TooFewPosesToFinish,
    UnknownProfile,
)
from station.sessions.plans import Plan, load_plan
from station.sessions.session import TERMINAL, Session, SessionConfig
from station.stored_projection import STORED_VALUES_OPTIONS

log = logging.getLogger(__name__)

_TEXT = re.compile(r"^[^\x00-\x1f\x7f]{0,200}$")


@dataclass
class CreateSession:
    """A session request. ``device``: a profile NAME, a device string, or
    ``{"driver": "mavlink", "url": "tcp:127.0.0.1:5760", "profile": "ardupilot"}``.
    ``poses``/``warmup_s`` (device s) override the plan's; ``plan`` names
    configs/plans/NAME.toml (default: the profile's plan, else ``default``)."""

    device: str | Mapping[str, Any]
    poses: int | None = None
    warmup_s: float | None = None
    operator: str = ""
    serial: str = ""
    plan: str | None = None
    #: FitOptions.gyro_bias (pooled | interpolated | auto); None: the profile's, else pooled
    gyro_bias: str | None = None
    #: the values written to a device storing a nested model (station.stored_projection):
    #: projection | refit; None: the profile's, else projection
    stored_values: str | None = None
    #: wall s to wait for a lost device (state ``reconnecting``); None: the profile's, else 60
    reconnect_s: float | None = None
    #: a product spec (configs/products/NAME.toml); None: the profile's, else none
    product: str | None = None


def _get(obj: Any, key: str, default: Any = None) -> Any:
    """A profile field whether profiles are dicts or objects."""
    if obj is None:
        return default
    if isinstance(obj, Mapping):
        return obj.get(key, default)
    return getattr(obj, key, default)


#: ended sessions kept whole (driver, link, detectors); older ended ones are compacted
KEEP_WHOLE = 8


class SessionManager:
    """One per service. Thread-safe."""

    def __init__(
        self,
        settings: Any = None,
        store: Any = None,
        profiles: Mapping[str, Any] | None = None,
        *,
        plans_dir: Path | str | None = None,
        driver_factory: Callable[[str], Driver] = open_driver,
        recording_factory: Callable[[Path, dict[str, Any]], Any] | None = None,
        keep_ended: int = 200,
        notifier: Any = None,
    ) -> None:
        self.settings = settings
        self.store = store
        if profiles is None:
            profiles = self._load_profiles()
        self.profiles: dict[str, Any] = dict(profiles or {})
        self.plans_dir = Path(plans_dir) if plans_dir else _get(settings, "plans_dir", None)
        self._driver_factory = driver_factory
        if recording_factory is None:
            from station.recordings import RecordingWriter

            recording_factory = RecordingWriter
        self._recording_factory = recording_factory
        self.keep_ended = keep_ended
        self.notifier = notifier
        self._lock = threading.Lock()
        self._sessions: dict[str, Session] = {}
        self._live_by_device: dict[str, str] = {}

    # ----------------------------------------------------------- resolution
    def _load_profiles(self) -> dict[str, Any]:
        devices_dir = _get(self.settings, "devices_dir", None)
        if devices_dir is None:
            return {}
        try:
            from station.profiles import load_profiles
        except ImportError:
            return {}
        try:
            return dict(load_profiles(devices_dir))
        except Exception as exc:  # a broken profile folder must not stop the service
            log.warning("device profiles not loaded from %s: %s", devices_dir, exc)
            return {}

    def _product_for(self, name: Any) -> Any:
        """The product spec named by the request or the profile (None: none named)."""
        if name is None or name == "":
            return None
        if not isinstance(name, str):
            raise BadRequest("product must be the name of a spec in configs/products/")
        try:
            from station import products
        except ImportError:  # pragma: no cover - products arrive with the production-line work
            raise BadRequest(f"no product specs on this station (asked for {name!r})") from None
        return products.load_product(name, _get(self.settings, "products_dir", None))

    @property
    def gravity(self) -> float:
        return float(_get(self.settings, "gravity", 9.80665) or 9.80665)

    @property
    def recordings_dir(self) -> Path | None:
        rec = _get(self.settings, "recordings_dir", None)
        if rec is not None:
            return Path(rec)
        data = _get(self.settings, "data_dir", None)
        return None if data is None else Path(data) / "recordings"

    def resolve_device(self, device: str | Mapping[str, Any]) -> tuple[str, str | None, Any]:
        """(device string, profile name or None, profile or None) for a request's ``device``."""
        if isinstance(device, Mapping):
            driver = device.get("driver")
            url = device.get("url", "")
            prof_name = device.get("profile")
            if not isinstance(driver, str) or not driver:
                raise BadRequest(
                    "device needs a 'driver' (sim, mavlink, can, serial)",
                    hint='e.g. {"driver": "mavlink", "url": "tcp:127.0.0.1:5760"}',
                )
            if not isinstance(url, str):
                raise BadRequest("device 'url' must be a string")
            text = f"{driver}:{url}"
            profile = None
            if prof_name is not None:
                if not isinstance(prof_name, str):
                    raise BadRequest("device 'profile' must be a string")
                profile = self.profiles.get(prof_name)
                flavour = prof_name
                if profile is not None:
                    with contextlib.suppress(BadDeviceString):
                        flavour = (
                            parse_device_string(str(_get(profile, "device", ""))).opt("profile")
                            or prof_name
                        )
                if driver == "mavlink" and "profile=" not in url:
                    sep = "&" if "?" in url else "?"
                    text += sep + urlencode({"profile": flavour})
            spec = parse_device_string(text)
            return spec.text, prof_name if profile is not None else None, profile
        if not isinstance(device, str) or not device.strip():
            raise BadRequest(
                "device must be a profile name or a device string",
                hint=f"profiles: {', '.join(sorted(self.profiles)) or 'none'}; or e.g. 'sim:'",
            )
        name = device.strip()
        if ":" in name:
            spec = parse_device_string(name)
            named = spec.opt("profile")
            if named and named in self.profiles:
                # one set of pass criteria per device: a device string naming a profile gets
                # that profile's limits, as if the profile had been picked by name
                return spec.text, named, self.profiles[named]
        if name in self.profiles:
            profile = self.profiles[name]
            text = _get(profile, "device")
            if not isinstance(text, str) or not text:
                raise UnknownProfile(f"profile {name!r} names no device")
            return parse_device_string(text).text, name, profile
        if ":" not in name:
            raise UnknownProfile(
                f"no device profile {name!r}",
                hint=f"profiles: {', '.join(sorted(self.profiles)) or 'none'}; "
                "or give a device string such as 'sim:'",
            )
        return parse_device_string(name).text, None, None

    @staticmethod
    def device_key(device: str) -> str:
        """What makes two device strings the same device (for one live session per device).

        For transports, the scheme and target (options such as the rate do not
        make another device); every ``sim:`` string with its options is a device.
        """
        spec = parse_device_string(device)
        if spec.scheme == "sim":
            return "sim:?" + urlencode(sorted(spec.options.items()))
        return f"{spec.scheme}:{spec.target}"

    def _plan_for(self, req: CreateSession, profile: Any) -> Plan:
        name = req.plan or _get(profile, "plan", None) or "default"
        plan = load_plan(str(name), self.plans_dir)
        poses, warmup = req.poses, req.warmup_s
        if poses is not None and (
            isinstance(poses, bool) or not isinstance(poses, int) or not 1 <= poses <= 200
        ):
            raise BadRequest(f"poses must be an integer 1..200, not {poses!r}")
        if warmup is not None and (
            isinstance(warmup, bool)
            or not isinstance(warmup, int | float)
            or not 2 <= warmup <= 600
        ):
            raise BadRequest(f"warmup_s must be 2..600 s (device clock), not {warmup!r}")
        if not plan.guided and poses is not None:
            poses = None  # a fixed plan's pose count is its target list
        return plan.with_overrides(poses, warmup)

    # ----------------------------------------------------------------- API
    def create(
        self,
        req: CreateSession,
        *,
        sequencer: Any = None,
        plan: Plan | None = None,
        run_id: str | None = None,
        slot: int | None = None,
        slot_rotation: Any = None,
        start: bool = True,
        resume_id: str | None = None,
        recording_path: Path | None = None,
    ) -> Session:
        """Start a session; raises BadRequest, UnknownProfile, UnknownPlan, DeviceBusy.

        A fixture run (station.sessions.runs) passes its shared ``sequencer`` and
        ``plan``, the session's ``run_id`` and ``slot``, the slot's rotation
        (3, 3) from the device's body frame to the fixture frame, and
        ``start=False`` to start every session of the run once all are created."""
        for field_name in ("operator", "serial"):
            value = getattr(req, field_name)
            if not isinstance(value, str) or not _TEXT.match(value):
                raise BadRequest(f"{field_name} must be text of at most 200 characters")
        device, prof_name, profile = self.resolve_device(req.device)
        plan = plan if plan is not None else self._plan_for(req, profile)
        gyro_bias = req.gyro_bias or _get(profile, "gyro_bias", None) or "pooled"
        if gyro_bias not in GYRO_BIAS_OPTIONS:
            raise BadRequest(
                f"gyro_bias must be one of {', '.join(GYRO_BIAS_OPTIONS)}, not {gyro_bias!r}"
            )
        stored_values = req.stored_values or _get(profile, "stored_values", None) or "projection"
        if stored_values not in STORED_VALUES_OPTIONS:
            raise BadRequest(
                f"stored_values must be one of {', '.join(STORED_VALUES_OPTIONS)}, "
                f"not {stored_values!r}"
            )
        reconnect_s = req.reconnect_s
        if reconnect_s is None:
            reconnect_s = _get(profile, "reconnect_s", None)
        if reconnect_s is None:
            reconnect_s = _get(self.settings, "reconnect_s", None)
        reconnect_s = 60.0 if reconnect_s is None else reconnect_s
        if (
            isinstance(reconnect_s, bool)
            or not isinstance(reconnect_s, int | float)
            or not (0 <= reconnect_s <= 3600)
        ):
            raise BadRequest(f"reconnect_s must be 0..3600 s (wall clock), not {reconnect_s!r}")
        product = self._product_for(req.product or _get(profile, "product", None))
        key = self.device_key(device)
        session_id = resume_id or (
            f"s-{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}-{secrets.token_hex(3)}"
        )
        rec_dir = self.recordings_dir
        limits = _get(profile, "limits", None) or {}
        rate = _get(profile, "rate_hz", None)
        cfg = SessionConfig(
            session_id=session_id,
            device=device,
            plan=plan,
            profile=prof_name,
            limits=dict(limits) if isinstance(limits, Mapping) else dict(vars(limits)),
            rate_hz=float(rate) if rate else None,
            operator=req.operator,
            serial=req.serial,
            gravity=self.gravity,
            station_id=str(_get(self.settings, "station_id", "") or ""),
            recording_path=recording_path
            or (None if rec_dir is None else rec_dir / f"{session_id}.imurec"),
            gyro_bias=gyro_bias,
            stored_values=stored_values,
            reconnect_s=float(reconnect_s),
            product=product,
            run_id=run_id,
            slot=slot,
            slot_rotation=slot_rotation,
            resume=resume_id is not None,
            request={
                "device": req.device if isinstance(req.device, str) else dict(req.device),
                "poses": req.poses,
                "warmup_s": req.warmup_s,
                "plan": req.plan,
                "gyro_bias": req.gyro_bias,
                "stored_values": req.stored_values,
                "reconnect_s": req.reconnect_s,
                "product": req.product,
                "operator": req.operator,
                "serial": req.serial,
            },
        )
        with self._lock:
            other = self._live_by_device.get(key)
            if other is not None and self._sessions[other].live:
                raise DeviceBusy(device, other)
            session = Session(
                cfg,
                store=self.store,
                driver_factory=self._driver_factory,
                recording_factory=self._recording_factory if rec_dir is not None else None,
                on_end=self._ended,
                notifier=self.notifier,
                sequencer=sequencer,
            )
            self._sessions[session_id] = session
            self._live_by_device[key] = session_id
            self._prune()
        if start:
            session.start()
        return session

    def resume(self, session_id: str) -> Session | None:
        """Start again a session that was live when the station stopped (DESIGN section 6).

        Its request is read back from its recording's header; the session reconnects
        to its device (the same one), rebuilds its poses from the recording and goes
        on collecting. When that is impossible it ends ``failed`` with
        ``error.code = "interrupted"`` and can be fitted from what it collected
        (:meth:`fit_recorded`). Returns None when there is nothing to resume from.
        """
        if self.store is None:
            return None
        row = self.store.get_session(session_id)
        path = Path(row["recording_path"]) if row and row.get("recording_path") else None
        if path is None or not path.exists():
            return None
        from station.recordings.imurec import read_imurec

        try:
            meta = read_imurec(path).metadata
        except Exception as exc:  # unreadable: it stays interrupted, with the reason logged
            log.warning("session %s cannot be resumed: %s", session_id, exc)
            return None
        asked = meta.get("request") or {}
        req = CreateSession(
            device=asked.get("device") or row.get("device_string") or meta.get("device"),
            poses=asked.get("poses"),
            warmup_s=asked.get("warmup_s"),
            operator=asked.get("operator") or row.get("operator") or "",
            serial=asked.get("serial") or row.get("serial") or "",
            plan=asked.get("plan") or row.get("plan"),
            gyro_bias=asked.get("gyro_bias"),
            stored_values=asked.get("stored_values"),
            reconnect_s=asked.get("reconnect_s"),
            product=asked.get("product"),
        )
        try:
            return self.create(req, resume_id=session_id, recording_path=path)
        except Exception as exc:  # a config that changed since: stays interrupted
            log.warning("session %s cannot be resumed: %s", session_id, exc)
            return None

    def fit_recorded(self, session_id: str) -> dict[str, Any]:
        """Fit what an ended session collected (not written: outcome ``not_written``).

        For a session that failed or was interrupted, offline, from its recording."""
        from station.sessions.offline import fit_recording

        path: Path | None = None
        with self._lock:
            live = self._sessions.get(session_id)
        if live is not None:
            if live.live:
                raise InvalidState("fit", live.state, ("failed", "cancelled"))
            path = live.cfg.recording_path
            gravity, serial = live.cfg.gravity, live.cfg.serial
        else:
            row = self.store.get_session(session_id) if self.store is not None else None
            if row is None:
                raise SessionNotFound(session_id)
            if row.get("state") not in ("failed", "cancelled"):
                raise InvalidState("fit", str(row.get("state")), ("failed", "cancelled"))
            path = Path(row["recording_path"]) if row.get("recording_path") else None
            gravity, serial = self.gravity, row.get("serial") or ""
        if path is None or not path.exists():
            raise BadRequest("this session has no recording to fit", hint="start a new session")
        record = fit_recording(path, gravity)
        record.setdefault("session", {})["id"] = session_id
        record["outcome"] = "not_written"
        cid = None
        if self.store is not None:
            cid = self.store.save_calibration(session_id, serial, record, passed=None)
        record["calibration_id"] = cid
        return record

    def discard(self, session_id: str) -> None:
        """The operator gives up an ended session without a result (its recording stays)."""
        with self._lock:
            live = self._sessions.get(session_id)
        if live is not None and live.live:
            raise InvalidState("discard", live.state, ("failed",))
        error = {"code": "discarded", "message": "discarded by the operator", "hint": None}
        if live is not None:
            if live.state != "failed":
                raise InvalidState("discard", live.state, ("failed",))
            live.mark_discarded(error)
            return
        if self.store is None:
            raise SessionNotFound(session_id)
        row = self.store.get_session(session_id)
        if row is None:
            raise SessionNotFound(session_id)
        if row.get("state") != "failed":
            raise InvalidState("discard", str(row.get("state")), ("failed",))
        self.store.update_session(session_id, state="cancelled", error=error)

    def _ended(self, session: Session) -> None:
        with self._lock:
            for key, sid in list(self._live_by_device.items()):
                if sid == session.id:
                    del self._live_by_device[key]
            older = [s for s in self._sessions.values() if not s.live and s is not session]
            for s in older[: max(0, len(older) + 1 - KEEP_WHOLE)]:
                s.compact()

    def _prune(self) -> None:
        ended = [s for s in self._sessions.values() if not s.live]
        for s in ended[: max(0, len(ended) - self.keep_ended)]:
            del self._sessions[s.id]
        # the newest few ended sessions stay whole (their driver: a test's or a demo's
        # truth); older ones keep only what the API reads
        for s in ended[: max(0, len(ended) - KEEP_WHOLE)]:
            s.compact()

    def get(self, session_id: str) -> Session:
        with self._lock:
            session = self._sessions.get(session_id)
        if session is None:
            raise SessionNotFound(session_id)
        return session

    def list(self) -> list[Session]:
        """All known sessions, oldest first."""
        with self._lock:
            return list(self._sessions.values())

    def finish(self, session_id: str) -> Session:
        """Stop collecting now and fit (state ``collecting`` only)."""
        session = self.get(session_id)
        if session.state != "collecting":
            raise InvalidState("finish", session.state, ("collecting",))
        if session.plan.thermal is not None:  # a thermal session: the span decides
            from station.calibration.thermal import ThermalOptions

            covered = float(((session.progress or {}).get("thermal") or {}).get("covered_c") or 0.0)
            if covered < ThermalOptions().min_span_c:
                raise SpanTooSmallToFinish(covered, ThermalOptions().min_span_c)
            session.request_finish()
            return session
        done, needed = session.poses_for_fit()
        if done < needed:
            raise TooFewPosesToFinish(done, needed)  # nothing is lost: it keeps collecting
        session.request_finish()
        return session

    def write(
        self, session_id: str, confirm: bool = False, *, force: bool = False, reboot: bool = True
    ) -> Session:
        """Confirm the write (state ``review``). Returns at once; the session goes on to
        ``writing``, ``verifying`` and ends ``done`` or ``failed``
        (:meth:`Session.wait_for` / the events tell when). ``force`` writes even
        when the review failed the profile's limits."""
        if confirm is not True:
            raise ConfirmRequired()
        session = self.get(session_id)
        if session.state != "review":
            raise InvalidState("write", session.state, ("review",))
        review = session.review or {}
        if not review.get("writable", False):
            raise InvalidState("write", "review (this device stores no parameters)", ("review",))
        if not review.get("pass", False) and not force:
            failed = [c["name"] for c in review.get("checks", []) if not c.get("pass")]
            raise ReviewFailed(failed)
        session.request_write(force=force, reboot=reboot)
        return session

    def cancel(self, session_id: str) -> Session:
        session = self.get(session_id)
        if session.state in TERMINAL:
            raise InvalidState("cancel", session.state, ("any live state",))
        session.request_cancel()
        return session

    def result(self, session_id: str) -> dict[str, Any] | None:
        """The calibration record plus ``params`` once fitted, else None."""
        return self.get(session_id).result()

    def live_count(self) -> int:
        with self._lock:
            return sum(1 for s in self._sessions.values() if s.live)

    def close(self, timeout: float = 10.0) -> None:
        """Cancel every live session and wait for the threads (blocking)."""
        sessions = self.list()
        for s in sessions:
            if s.live:
                s.request_cancel("the station is shutting down")
        deadline = time.monotonic() + timeout
        for s in sessions:
            s.join(max(0.0, deadline - time.monotonic()))

    async def shutdown(self, timeout: float = 10.0) -> None:
        await asyncio.get_running_loop().run_in_executor(None, self.close, timeout)
