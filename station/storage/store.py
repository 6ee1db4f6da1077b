"""The station's records: devices, sessions, calibrations, parameter writes.

``Store(url)`` opens the database, migrates it to the newest schema (Alembic),
and offers the small API of docs/contracts.md section 7. It is safe to use
from several threads at once (each call runs in its own short transaction on
a pooled connection). SQLite runs in WAL mode so readers never wait for the
session threads writing.
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Callable, Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event, func, select, text, update
from sqlalchemy.engine import make_url
from sqlalchemy.exc import ArgumentError, IntegrityError, OperationalError, SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.pool import StaticPool

from station.errors import StationError
from station.jsonsafe import json_safe as _json_safe
from station.states import TERMINAL
from station.storage.models import OUTCOMES, Calibration, Device, ParamWrite, SessionRow, utcnow
from station.storage.rollup import bump
from station.storage.values import COLUMNS, record_values

MIGRATIONS = Path(__file__).resolve().parent / "migrations"

#: states after which a session is over; anything else was live
TERMINAL_STATES = TERMINAL

INTERRUPTED_ERROR = {
    "code": "interrupted",
    "message": "the station stopped while this session was running",
    "hint": "start a new session; the raw recording of this one is kept and "
    "can be fitted offline with `station calibrate`",
}

_SESSION_FIELDS = frozenset(
    {"state", "error", "device_id", "operator", "plan", "serial", "recording_path", "device_string"}
)


class StorageError(StationError):
    """The database cannot be reached or refused the operation."""

    code = "storage_error"


def _iso(value: datetime | None) -> str | None:
    if value is None:
        return None
    if value.tzinfo is None:  # SQLite drops the zone; we only ever store UTC
        value = value.replace(tzinfo=UTC)
    return value.isoformat()


def json_safe(value: Any) -> Any:
    """A copy of ``value`` that any JSON column takes: numpy → Python, NaN/inf → None."""
    return _json_safe(value, StorageError)


def _float_or_none(value: Any) -> float | None:
    if value is None:
        return None
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise StorageError(f"parameter value {value!r} is not a number") from None
    return number if math.isfinite(number) else None


class Store:
    """Storage API of docs/contracts.md section 7 (thread-safe)."""

    def __init__(self, url: str, *, migrate: bool = True, echo: bool = False) -> None:
        try:
            parsed = make_url(url)
        except ArgumentError:
            raise StorageError(
                f"bad database URL {url!r}",
                hint="e.g. sqlite:///data/station.db or postgresql+psycopg://user@host/db",
            ) from None
        self.url = url
        self.dialect = parsed.get_backend_name()
        kwargs: dict[str, Any] = {"echo": echo, "future": True}
        if self.dialect == "sqlite":
            kwargs["connect_args"] = {"check_same_thread": False, "timeout": 30}
            database = parsed.database or ""
            if database in ("", ":memory:"):
                kwargs["poolclass"] = StaticPool  # one shared in-memory database
            else:
                Path(database).expanduser().parent.mkdir(parents=True, exist_ok=True)
        else:
            kwargs["pool_pre_ping"] = True
        self.engine: Engine = create_engine(url, **kwargs)
        if self.dialect == "sqlite":
            event.listen(self.engine, "connect", _sqlite_pragmas)
        self._sessions = sessionmaker(self.engine, expire_on_commit=False)
        self._device_lock = threading.Lock()
        if migrate:
            self.migrate()

    # ---------------------------------------------------------------- schema
    def migrate(self) -> None:
        """Bring the schema to the newest Alembic revision (idempotent)."""
        from alembic import command
        from alembic.config import Config

        cfg = Config()
        cfg.set_main_option("script_location", str(MIGRATIONS))
        try:
            with self.engine.begin() as conn:
                if self.dialect == "postgresql":
                    # several stations may start at once on one shared database
                    conn.execute(text("SELECT pg_advisory_xact_lock(7262914)"))
                cfg.attributes["connection"] = conn
                command.upgrade(cfg, "head")
        except OperationalError as exc:
            raise StorageError(
                f"cannot open the database {self._safe_url()}: {_one_line(exc.orig)}",
                hint="check STATION_DATABASE_URL and that the database server is running",
            ) from None

    def schema_revision(self) -> str | None:
        with self.engine.connect() as conn:
            try:
                return conn.execute(text("SELECT version_num FROM alembic_version")).scalar()
            except SQLAlchemyError:
                return None

    def ping(self) -> bool:
        """True when the database answers a trivial query."""
        try:
            with self.engine.connect() as conn:
                conn.execute(text("SELECT 1"))
            return True
        except SQLAlchemyError:
            return False

    def close(self) -> None:
        self.engine.dispose()

    def _safe_url(self) -> str:
        return make_url(self.url).render_as_string(hide_password=True)

    def _run(self, what: str, fn: Callable[[Session], Any]) -> Any:
        try:
            with self._sessions.begin() as s:
                return fn(s)
        except IntegrityError as exc:
            raise StorageError(f"cannot {what}: {_one_line(exc.orig)}") from None
        except OperationalError as exc:
            raise StorageError(
                f"cannot {what}: the database is unreachable ({_one_line(exc.orig)})",
                hint="check the database server; the session goes on and its recording is kept",
            ) from None

    # --------------------------------------------------------------- devices
    def upsert_device(
        self,
        unique_id: str,
        kind: str = "",
        serial: str = "",
        firmware: str = "",
        name: str = "",
    ) -> int:
        """Insert or update the device keyed by ``unique_id``; returns its id."""
        if not unique_id:
            raise StorageError("a device needs a unique id")

        def fn(s: Session) -> int:
            row = s.scalar(select(Device).where(Device.unique_id == unique_id))
            now = utcnow()
            if row is None:
                row = Device(
                    unique_id=unique_id,
                    kind=kind or "",
                    serial=serial or "",
                    firmware=firmware or "",
                    name=name or "",
                    created_at=now,
                    updated_at=now,
                )
                s.add(row)
                s.flush()
            else:
                for key, value in (
                    ("kind", kind),
                    ("serial", serial),
                    ("firmware", firmware),
                    ("name", name),
                ):
                    if value:  # an empty value never wipes what is known
                        setattr(row, key, value)
                row.updated_at = now
            return row.id

        with self._device_lock:  # two sessions of one new device: one insert
            try:
                return self._run("record the device", fn)
            except StorageError:
                return self._run("record the device", fn)  # lost a race with another station

    def get_device(self, device_id: int) -> dict[str, Any] | None:
        if not isinstance(device_id, int) or not 0 < device_id < 2**63:
            return None

        def fn(s: Session) -> dict[str, Any] | None:
            row = s.get(Device, device_id)
            return None if row is None else _device_dict(row)

        return self._run("read the device", fn)

    def list_devices(self) -> list[dict[str, Any]]:
        def fn(s: Session) -> list[dict[str, Any]]:
            rows = s.scalars(select(Device).order_by(Device.id))
            return [_device_dict(r) for r in rows]

        return self._run("list devices", fn)

    # -------------------------------------------------------------- sessions
    def create_session(
        self,
        session_id: str,
        device_id: int | None = None,
        operator: str = "",
        station_id: str = "",
        device_string: str = "",
        plan: str = "",
        recording_path: str | Path = "",
        *,
        state: str = "connecting",
        serial: str = "",
    ) -> None:
        """Record a new session (state ``connecting`` unless told)."""

        def fn(s: Session) -> None:
            now = utcnow()
            s.add(
                SessionRow(
                    id=session_id,
                    device_id=device_id,
                    state=state,
                    operator=operator or "",
                    station_id=station_id or "",
                    device_string=device_string or "",
                    plan=plan or "",
                    serial=serial or "",
                    recording_path=str(recording_path or ""),
                    error=None,
                    created_at=now,
                    updated_at=now,
                )
            )

        self._run(f"record session {session_id}", fn)

    def update_session(self, session_id: str, **fields: Any) -> None:
        """Change a session's ``state``, ``error`` (dict or None), ``device_id``, ``serial``, ..."""
        unknown = set(fields) - _SESSION_FIELDS
        if unknown:
            raise StorageError(f"sessions have no field(s) {', '.join(sorted(unknown))}")
        if "error" in fields and fields["error"] is not None:
            fields["error"] = json_safe(fields["error"])
        if "recording_path" in fields:
            fields["recording_path"] = str(fields["recording_path"] or "")

        def fn(s: Session) -> None:
            result = s.execute(
                update(SessionRow)
                .where(SessionRow.id == session_id)
                .values(**fields, updated_at=utcnow())
            )
            if result.rowcount == 0:
                raise StorageError(f"no session {session_id!r} in the database")

        self._run(f"update session {session_id}", fn)

    def get_session(self, session_id: str) -> dict[str, Any] | None:
        def fn(s: Session) -> dict[str, Any] | None:
            row = s.get(SessionRow, session_id)
            return None if row is None else _session_dict(row)

        return self._run("read the session", fn)

    def list_sessions(
        self, *, state: str | None = None, serial: str | None = None, limit: int = 100
    ) -> list[dict[str, Any]]:
        """Newest first."""

        def fn(s: Session) -> list[dict[str, Any]]:
            q = select(SessionRow).order_by(SessionRow.created_at.desc(), SessionRow.id.desc())
            if state:
                q = q.where(SessionRow.state == state)
            if serial:
                q = q.where(SessionRow.serial == serial)
            return [_session_dict(r) for r in s.scalars(q.limit(limit))]

        return self._run("list sessions", fn)

    def mark_interrupted(self, *, station_id: str | None = None) -> list[str]:
        """Mark every session that was live (not done/failed/cancelled) as failed/interrupted.

        Called at start-up: those sessions died with the last process. With
        ``station_id``, only this station's sessions (a shared database holds
        other stations' live sessions too). Returns their ids.
        """

        def fn(s: Session) -> list[str]:
            q = select(SessionRow.id).where(SessionRow.state.not_in(TERMINAL_STATES))
            if station_id is not None:
                q = q.where(SessionRow.station_id == station_id)
            ids = list(s.scalars(q))
            if ids:
                s.execute(
                    update(SessionRow)
                    .where(SessionRow.id.in_(ids))
                    .values(state="failed", error=dict(INTERRUPTED_ERROR), updated_at=utcnow())
                )
            return ids

        return self._run("mark interrupted sessions", fn)

    # ---------------------------------------------------------- calibrations
    def save_calibration(
        self,
        session_id: str | None,
        serial: str,
        record: Mapping[str, Any],
        *,
        passed: bool | None = None,
        device_id: int | None = None,
        outcome: str = "not_written",
        product: str | None = None,
        station_id: str | None = None,
    ) -> int:
        """Store a record (DESIGN section 3); returns its id.

        ``passed`` defaults to the record's ``review.pass`` (or ``pass``) when present.
        ``outcome`` (DESIGN section 7) starts ``not_written``: the session moves it on
        with :meth:`set_outcome` / :meth:`set_session_outcome` as it writes and verifies.
        ``product`` defaults to the record's ``product`` (or ``session.product``),
        ``station_id`` to the session's station.
        """
        from station import __version__

        if not isinstance(record, Mapping):
            raise StorageError("a calibration record must be a JSON object")
        _check_outcome(outcome)
        safe = json_safe(record)
        json.dumps(safe, allow_nan=False)  # fail here, not inside the database driver
        if passed is None:
            review = safe.get("review") if isinstance(safe.get("review"), dict) else {}
            value = review.get("pass", safe.get("pass"))
            passed = value if isinstance(value, bool) else None
        meta = safe.get("session") if isinstance(safe.get("session"), dict) else {}
        sensor = safe.get("sensor") if isinstance(safe.get("sensor"), dict) else {}
        if product is None:
            product = str(safe.get("product") or meta.get("product") or "")
        instance = sensor.get("instance")
        values = {COLUMNS[k]: v for k, v in record_values(safe).items()}

        def fn(s: Session) -> int:
            dev = device_id
            station = station_id
            if session_id is not None:
                row = s.get(SessionRow, session_id)
                if row is None:
                    raise StorageError(f"no session {session_id!r} in the database")
                dev = row.device_id if dev is None else dev
                station = row.station_id if station is None else station
            now = utcnow()
            cal = Calibration(
                session_id=session_id,
                device_id=dev,
                serial=serial or "",
                passed=passed,
                record=safe,
                created_at=now,
                outcome=outcome,
                outcome_at=now,
                product=(product or "")[:100],
                station_id=(station or str(meta.get("station_id") or ""))[:200],
                imu=instance
                if isinstance(instance, int) and not isinstance(instance, bool)
                else None,
                software_version=__version__,
                **values,
            )
            s.add(cal)
            s.flush()
            bump(
                s,
                self.dialect,
                created_at=now,
                product=cal.product,
                station_id=cal.station_id,
                outcome=outcome,
                passed=passed,
                values=values,
                sign=1,
            )
            return cal.id

        return self._run("store the calibration", fn)

    def _move_outcome(self, s: Session, rows: list[Calibration], outcome: str) -> None:
        """Set ``outcome`` on rows, moving each between the rollup's buckets."""
        now = utcnow()
        for row in rows:
            if row.outcome != outcome:
                values = {c: getattr(row, c) for c in COLUMNS.values()}
                common = {
                    "created_at": row.created_at,
                    "product": row.product,
                    "station_id": row.station_id,
                    "passed": row.passed,
                    "values": values,
                }
                bump(s, self.dialect, outcome=row.outcome, sign=-1, **common)
                bump(s, self.dialect, outcome=outcome, sign=1, **common)
            row.outcome = outcome
            row.outcome_at = now

    def set_outcome(self, calibration_id: int, outcome: str) -> None:
        """Set what happened on the device to one stored calibration (DESIGN section 7):
        ``verified`` | ``written`` | ``rolled_back`` | ``not_written``."""
        _check_outcome(outcome)
        if not isinstance(calibration_id, int) or not 0 < calibration_id < 2**63:
            raise StorageError(f"no calibration {calibration_id!r} in the database")

        def fn(s: Session) -> None:
            row = s.get(Calibration, calibration_id, with_for_update=True)
            if row is None:
                raise StorageError(f"no calibration {calibration_id!r} in the database")
            self._move_outcome(s, [row], outcome)

        self._run(f"set the outcome of calibration {calibration_id}", fn)

    def set_session_outcome(self, session_id: str, outcome: str) -> int:
        """Set the outcome of every calibration of a session (one per IMU: writes are
        all-or-nothing, DESIGN section 9). Returns how many rows changed."""
        _check_outcome(outcome)

        def fn(s: Session) -> int:
            q = select(Calibration).where(Calibration.session_id == session_id).with_for_update()
            rows = list(s.scalars(q))
            self._move_outcome(s, rows, outcome)
            return len(rows)

        return self._run(f"set the outcome of session {session_id}", fn)

    def list_calibrations(
        self,
        serial: str | None = None,
        *,
        session_id: str | None = None,
        limit: int = 100,
        outcome: str | None = None,
        product: str | None = None,
        station_id: str | None = None,
    ) -> list[dict[str, Any]]:
        """Summaries (no record body), newest first; each filter is an exact match."""
        if outcome is not None:
            _check_outcome(outcome)

        def fn(s: Session) -> list[dict[str, Any]]:
            q = select(Calibration).order_by(Calibration.created_at.desc(), Calibration.id.desc())
            if serial:
                q = q.where(Calibration.serial == serial)
            if session_id:
                q = q.where(Calibration.session_id == session_id)
            if outcome:
                q = q.where(Calibration.outcome == outcome)
            if product:
                q = q.where(Calibration.product == product)
            if station_id:
                q = q.where(Calibration.station_id == station_id)
            return [_calibration_dict(r, with_record=False) for r in s.scalars(q.limit(limit))]

        return self._run("list calibrations", fn)

    def get_calibration(self, calibration_id: int) -> dict[str, Any] | None:
        """The stored row with its ``record``, or None."""
        if not isinstance(calibration_id, int) or not 0 < calibration_id < 2**63:
            return None  # no such row can exist (and SQLite cannot even bind it)

        def fn(s: Session) -> dict[str, Any] | None:
            row = s.get(Calibration, calibration_id)
            return None if row is None else _calibration_dict(row, with_record=True)

        return self._run("read the calibration", fn)

    def count_calibrations(self) -> int:
        return self._run(
            "count calibrations", lambda s: int(s.scalar(select(func.count(Calibration.id))) or 0)
        )

    # --------------------------------------------------------- param writes
    def record_param_write(
        self,
        session_id: str,
        name: str,
        old: float | None,
        new: float | None,
        read_back: float | None,
        ok: bool,
        kind: str = "write",
    ) -> None:
        """One parameter write (``kind`` = ``write`` | ``rollback`` | ``save``)."""
        if kind not in ("write", "rollback", "save"):
            raise StorageError(f"unknown parameter write kind {kind!r}")
        row = ParamWrite(
            session_id=session_id,
            name=str(name),
            old=_float_or_none(old),
            new=_float_or_none(new),
            read_back=_float_or_none(read_back),
            ok=bool(ok),
            kind=kind,
            created_at=utcnow(),
        )
        self._run("record the parameter write", lambda s: s.add(row))

    def list_param_writes(self, session_id: str) -> list[dict[str, Any]]:
        def fn(s: Session) -> list[dict[str, Any]]:
            q = select(ParamWrite).where(ParamWrite.session_id == session_id)
            return [_write_dict(r) for r in s.scalars(q.order_by(ParamWrite.id))]

        return self._run("list parameter writes", fn)


def _check_outcome(outcome: str) -> None:
    if outcome not in OUTCOMES:
        raise StorageError(
            f"unknown calibration outcome {outcome!r}", hint=f"one of {', '.join(OUTCOMES)}"
        )


def _one_line(exc: BaseException | None) -> str:
    return " ".join(str(exc).split())


# ---------------------------------------------------------------- row → dict
def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
    cursor = dbapi_connection.cursor()
    cursor.execute("PRAGMA journal_mode=WAL")  # readers never block the session threads
    cursor.execute("PRAGMA synchronous=NORMAL")  # safe with WAL; a crash loses no commit
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.execute("PRAGMA busy_timeout=30000")
    cursor.close()


def _device_dict(r: Device) -> dict[str, Any]:
    return {
        "id": r.id,
        "unique_id": r.unique_id,
        "kind": r.kind,
        "serial": r.serial,
        "firmware": r.firmware,
        "name": r.name,
        "created_at": _iso(r.created_at),
        "updated_at": _iso(r.updated_at),
    }


def _session_dict(r: SessionRow) -> dict[str, Any]:
    return {
        "id": r.id,
        "device_id": r.device_id,
        "state": r.state,
        "operator": r.operator,
        "station_id": r.station_id,
        "device_string": r.device_string,
        "plan": r.plan,
        "serial": r.serial,
        "recording_path": r.recording_path,
        "error": r.error,
        "created_at": _iso(r.created_at),
        "updated_at": _iso(r.updated_at),
    }


def _calibration_dict(r: Calibration, *, with_record: bool) -> dict[str, Any]:
    out: dict[str, Any] = {
        "id": r.id,
        "session": r.session_id,
        "device_id": r.device_id,
        "serial": r.serial,
        "pass": r.passed,
        "outcome": r.outcome,
        "outcome_at": _iso(r.outcome_at),
        "product": r.product,
        "station_id": r.station_id,
        "imu": r.imu,
        "software_version": r.software_version,
        "created_at": _iso(r.created_at),
    }
    record = r.record or {}
    out["summary"] = _summary(record)
    if with_record:
        out["record"] = record
    return out


def _summary(record: Mapping[str, Any]) -> dict[str, Any]:
    acc = record.get("accelerometer") or {}
    gyr = record.get("gyroscope") or {}
    return {
        "schema": record.get("schema"),
        "samples": record.get("samples"),
        "static_intervals": record.get("static_intervals"),
        "accel_residual_rms": acc.get("residual_rms") if isinstance(acc, dict) else None,
        "gyro_residual_rms": gyr.get("residual_rms") if isinstance(gyr, dict) else None,
    }


def _write_dict(r: ParamWrite) -> dict[str, Any]:
    return {
        "session": r.session_id,
        "name": r.name,
        "old": r.old,
        "new": r.new,
        "read_back": r.read_back,
        "ok": r.ok,
        "kind": r.kind,
        "time": _iso(r.created_at),
    }
