"""A small in-memory session manager honouring docs/contracts.md section 6, for API tests
that must not depend on device timing. The real SessionManager is tested end to end
in test_e2e_sim.py."""

from __future__ import annotations

import itertools
import threading
from datetime import UTC, datetime
from typing import Any

import numpy as np

from station.sessions.errors import ConfirmRequired, DeviceBusy, InvalidState, SessionNotFound
from station.sessions.events import EventBus

TERMINAL = ("done", "failed", "cancelled")


def make_record(seed: int = 0, *, units: str = "si") -> dict[str, Any]:
    """A DESIGN section-3 record with random but consistent parameters."""
    rng = np.random.default_rng(seed)
    a_mis = rng.normal(0, 0.01, 3)
    g_mis = rng.normal(0, 0.01, 6)
    if units == "si":
        a_scale, g_scale = 1 + rng.normal(0, 0.02, 3), 1 + rng.normal(0, 0.02, 3)
        a_bias, g_bias = rng.normal(0, 0.2, 3), rng.normal(0, 0.01, 3)
    else:
        a_scale, g_scale = 1 / (413 + rng.normal(0, 5, 3)), 1 / (4772 + rng.normal(0, 30, 3))
        a_bias, g_bias = -32768 + rng.normal(0, 50, 3), -32768 + rng.normal(0, 20, 3)
    ay, az, ax = a_mis
    ta = np.array([[1, -ay, az], [0, 1, -ax], [0, 0, 1]])
    gyz, gzy, gxz, gzx, gxy, gyx = g_mis
    tg = np.array([[1, -gyz, gzy], [gxz, 1, -gzx], [-gxy, gyx, 1]])

    def sensor(
        t: np.ndarray, mis: np.ndarray, scale: np.ndarray, bias: np.ndarray
    ) -> dict[str, Any]:
        return {
            "misalignment": mis.tolist(),
            "scale": scale.tolist(),
            "bias": bias.tolist(),
            "matrix": (t @ np.diag(scale)).tolist(),
            "offset": (-bias).tolist(),
            "std": {"misalignment": [1e-4] * len(mis), "scale": [1e-4] * 3, "bias": [1e-3] * 3},
            "residual_rms": 0.01,
        }

    return {
        "schema": "station.calibration/1",
        "model": "tedaldi",
        "gravity": 9.80665,
        "samples": 51175,
        "rate_hz": 100.0,
        "static_intervals": 24,
        "accelerometer": sensor(ta, a_mis, a_scale, a_bias),
        "gyroscope": sensor(tg, g_mis, g_scale, g_bias),
        "timings_s": {"detect": 0.01, "accelerometer": 0.1, "gyroscope": 0.2, "total": 0.31},
        "units": {
            "accelerometer": "m/s^2" if units == "si" else "counts",
            "gyroscope": "rad/s" if units == "si" else "counts",
        },
    }


def _now() -> str:
    return datetime.now(UTC).isoformat()


class FakeSession:
    def __init__(self, manager: FakeManager, session_id: str, request: Any, device: str) -> None:
        self.id = session_id
        self.manager = manager
        get = request.get if isinstance(request, dict) else lambda k: getattr(request, k)
        self.device = device
        self.serial = get("serial") or ""
        self.operator = get("operator") or ""
        self.poses_needed = get("poses") or 24
        self.state = "collecting"
        self.created = self.updated = _now()
        self.error: dict[str, Any] | None = None
        self.review: dict[str, Any] | None = None
        self.write: dict[str, Any] | None = None
        self.record: dict[str, Any] | None = None
        self.samples = 0
        self.recording_path = manager.settings.recordings_dir / f"{session_id}.imurec"
        self.recording_path.parent.mkdir(parents=True, exist_ok=True)
        self.recording_path.write_bytes(b"IMUREC fake recording\n")
        self.events = EventBus(session_id, self.snapshot)

    def snapshot(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "state": self.state,
            "created_at": self.created,
            "updated_at": self.updated,
            "device": {
                "string": self.device,
                "profile": None,
                "kind": "sim",
                "unique_id": "FAKE-1",
            },
            "serial": self.serial,
            "operator": self.operator,
            "plan": "default",
            "prompt": {
                "text": "Turn the device so that the arrow points down",
                "target": [0, 0, 1],
            },
            "progress": {
                "poses_done": 0,
                "poses_needed": self.poses_needed,
                "hold": 0.0,
                "warmup": 1.0,
            },
            "live": {"gravity": [0, 0, 9.8], "accel_norm": 9.8, "still": True, "t_device": 1.0},
            "poses": [],
            "coverage": {"score": 0.0, "worst_parameter": None},
            "stats": {
                "samples": self.samples,
                "gaps": 1,
                "lost_samples": 2,
                "dropped_samples": 0,
                "malformed": 0,
            },
            "review": self.review,
            "write": self.write,
            "verify": None,
            "error": self.error,
            "recording": {"path": str(self.recording_path), "samples": self.samples},
        }

    def move(self, to: str, reason: str = "") -> None:
        old, self.state, self.updated = self.state, to, _now()
        self.manager.store.update_session(self.id, state=to, error=self.error)
        self.events.publish("state", {"from": old, "to": to, "reason": reason})
        if to in TERMINAL:
            self.events.close()


class FakeManager:
    """Sessions jump straight to collecting; finish → review; write → done."""

    def __init__(self, settings: Any, store: Any, *, refuse_write: bool = False) -> None:
        self.settings = settings
        self.store = store
        self.refuse_write = refuse_write
        self.sessions: dict[str, FakeSession] = {}
        self._ids = itertools.count(1)
        self._lock = threading.Lock()
        self.shut_down = False

    def create(self, request: Any) -> FakeSession:
        device = request["device"] if isinstance(request, dict) else request.device
        if isinstance(device, dict):
            device = f"{device['driver']}:{device['url']}?profile={device.get('profile')}"
        with self._lock:
            for s in self.sessions.values():
                if s.device == device and s.state not in TERMINAL:
                    raise DeviceBusy(device, s.id)
            sid = f"s-fake{next(self._ids)}"
            session = FakeSession(self, sid, request, device)
            self.sessions[sid] = session
        dev = self.store.upsert_device("FAKE-1", "sim", session.serial, "fake 1", "fake")
        self.store.create_session(
            sid,
            dev,
            session.operator,
            self.settings.station_id,
            device,
            "default",
            str(session.recording_path),
            state="collecting",
            serial=session.serial,
        )
        session.samples = 400
        session.events.publish("prompt", {"text": "Turn the device", "target": [0, 0, 1]})
        return session

    def get(self, session_id: str) -> FakeSession:
        try:
            return self.sessions[session_id]
        except KeyError:
            raise SessionNotFound(session_id) from None

    def list(self) -> list[FakeSession]:
        return list(self.sessions.values())

    def finish(self, session_id: str) -> None:
        s = self.get(session_id)
        if s.state not in ("warmup", "collecting"):
            raise InvalidState("finish", s.state, ("warmup", "collecting"))
        s.move("fitting")
        s.record = make_record(1)
        s.review = {
            "pass": True,
            "checks": [{"name": "accel_residual_rms", "value": 0.01, "limit": 0.03, "pass": True}],
            "params": [{"name": "ACC_OFF_X", "old": 0.0, "new": 0.1}],
            "full_model": {"accel_residual_rms": 0.01, "gyro_residual_rms": 0.002},
            "stored_model": {"accel_residual_rms": 0.01, "gyro_residual_rms": 0.002},
        }
        s.events.publish("review", s.review)
        s.move("review")
        self.store.save_calibration(s.id, s.serial, {**s.record, "params": {"ACC_OFF_X": 0.1}})

    def write(
        self, session_id: str, confirm: bool = False, *, force: bool = False, reboot: bool = True
    ) -> None:
        if not confirm:
            raise ConfirmRequired()
        s = self.get(session_id)
        if s.state != "review":
            raise InvalidState("write", s.state, ("review",))
        s.move("writing")
        ok = not self.refuse_write
        w = {"name": "ACC_OFF_X", "old": 0.0, "new": 0.1, "read_back": 0.1 if ok else 0.0, "ok": ok}
        self.store.record_param_write(s.id, **w)
        s.events.publish("write", w)
        s.write = {
            "ok": ok,
            "writes": [w],
            "rolled_back": not ok,
            "reason": None if ok else "refused",
        }
        if ok:
            s.move("verifying")
            s.move("done")
        else:
            s.error = {
                "code": "write_refused",
                "message": "the device refused ACC_OFF_X",
                "hint": "check",
            }
            s.move("failed")

    def cancel(self, session_id: str) -> None:
        s = self.get(session_id)
        if s.state in TERMINAL:
            raise InvalidState("cancel", s.state, ("a live state",))
        s.move("cancelled")

    def fit_recorded(self, session_id: str) -> dict[str, Any]:
        s = self.get(session_id)
        if s.state not in ("failed", "cancelled"):
            raise InvalidState("fit", s.state, ("failed", "cancelled"))
        return {**(s.record or {"schema": "station.calibration/1"}), "outcome": "not_written"}

    def discard(self, session_id: str) -> None:
        s = self.get(session_id)
        if s.state != "failed":
            raise InvalidState("discard", s.state, ("failed",))
        s.move("cancelled")

    def result(self, session_id: str) -> dict[str, Any] | None:
        s = self.get(session_id)
        return None if s.record is None else {**s.record, "params": {"ACC_OFF_X": 0.1}}

    async def shutdown(self) -> None:
        self.shut_down = True
        for s in self.sessions.values():
            if s.state not in TERMINAL:
                s.move("cancelled", "station shutting down")
