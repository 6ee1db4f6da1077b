"""Tables of the station's database (SQLAlchemy 2 declarative).

The schema itself is created by the Alembic migrations in
``station/storage/migrations``; these classes must match them (a test checks).
Times are timezone-aware UTC.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    Date,
    DateTime,
    Float,
    ForeignKey,
    Integer,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

from station.storage.values import COLUMNS

#: what happened to a calibration on the device (DESIGN section 7), in no particular order
OUTCOMES = ("verified", "written", "rolled_back", "not_written")


def utcnow() -> datetime:
    return datetime.now(UTC)


class Base(DeclarativeBase):
    pass


class Device(Base):
    """One device under test, keyed by the identity its driver reports."""

    __tablename__ = "devices"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    unique_id: Mapped[str] = mapped_column(String(200), unique=True)
    kind: Mapped[str] = mapped_column(String(50), default="")
    serial: Mapped[str] = mapped_column(String(200), default="", index=True)
    firmware: Mapped[str] = mapped_column(String(200), default="")
    name: Mapped[str] = mapped_column(String(200), default="")
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class SessionRow(Base):
    """One calibration session (the live state is the session engine's; this is its trace)."""

    __tablename__ = "sessions"

    id: Mapped[str] = mapped_column(String(64), primary_key=True)
    device_id: Mapped[int | None] = mapped_column(ForeignKey("devices.id"), nullable=True)
    state: Mapped[str] = mapped_column(String(32), index=True)
    operator: Mapped[str] = mapped_column(String(200), default="")
    station_id: Mapped[str] = mapped_column(String(200), default="")
    device_string: Mapped[str] = mapped_column(Text, default="")
    plan: Mapped[str] = mapped_column(String(200), default="")
    serial: Mapped[str] = mapped_column(String(200), default="", index=True)
    recording_path: Mapped[str] = mapped_column(Text, default="")
    error: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class Calibration(Base):
    """A calibration record (DESIGN section 3) as fitted by a session (or imported)."""

    __tablename__ = "calibrations"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    session_id: Mapped[str | None] = mapped_column(ForeignKey("sessions.id"), nullable=True)
    device_id: Mapped[int | None] = mapped_column(ForeignKey("devices.id"), nullable=True)
    serial: Mapped[str] = mapped_column(String(200), default="", index=True)
    passed: Mapped[bool | None] = mapped_column(Boolean, nullable=True)
    record: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(
        DateTime(timezone=True), default=utcnow, index=True
    )
    # revision 0002: what reached the device, and what the line dashboard groups by
    outcome: Mapped[str] = mapped_column(
        String(16), default="not_written", server_default="not_written", index=True
    )
    outcome_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    product: Mapped[str] = mapped_column(String(100), default="", server_default="", index=True)
    station_id: Mapped[str] = mapped_column(String(200), default="", server_default="", index=True)
    imu: Mapped[int | None] = mapped_column(Integer, nullable=True)
    software_version: Mapped[str] = mapped_column(String(50), default="", server_default="")
    # + one nullable float column per station.storage.values key (v_acc_scale_s_x, ...)


for _column in COLUMNS.values():
    setattr(Calibration, _column, mapped_column(_column, Float, nullable=True))


def rollup_columns(value_column: str) -> tuple[str, str, str]:
    """(count, sum, sum of squares) columns of ``line_daily`` for a value column."""
    base = value_column[2:]  # v_acc_scale_s_x -> acc_scale_s_x
    return f"n_{base}", f"s_{base}", f"q_{base}"


class LineDaily(Base):
    """Per UTC day, product, station, outcome and verdict: how many calibrations and,
    per value column, count / sum / sum of squares — what the line dashboard reads
    (kept in step by the store on every save and outcome change; revision 0002)."""

    __tablename__ = "line_daily"
    __table_args__ = (
        UniqueConstraint(
            "day", "product", "station_id", "outcome", "passed", name="uq_line_daily_bucket"
        ),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    day: Mapped[Any] = mapped_column(Date, index=True)
    product: Mapped[str] = mapped_column(String(100))
    station_id: Mapped[str] = mapped_column(String(200))
    outcome: Mapped[str] = mapped_column(String(16))
    #: 1 pass, 0 fail, -1 no verdict (NULL would never conflict in the unique key)
    passed: Mapped[int] = mapped_column(Integer)
    n: Mapped[int] = mapped_column(Integer, default=0)


for _column in COLUMNS.values():
    _n, _s, _q = rollup_columns(_column)
    setattr(LineDaily, _n, mapped_column(_n, Integer, nullable=False, default=0))
    setattr(LineDaily, _s, mapped_column(_s, Float, nullable=False, default=0.0))
    setattr(LineDaily, _q, mapped_column(_q, Float, nullable=False, default=0.0))


class ParamWrite(Base):
    """Every parameter write, rollback and save a session made, with its read-back."""

    __tablename__ = "param_writes"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    session_id: Mapped[str] = mapped_column(ForeignKey("sessions.id"), index=True)
    name: Mapped[str] = mapped_column(String(100))
    old: Mapped[float | None] = mapped_column(Float, nullable=True)
    new: Mapped[float | None] = mapped_column(Float, nullable=True)
    read_back: Mapped[float | None] = mapped_column(Float, nullable=True)
    ok: Mapped[bool] = mapped_column(Boolean)
    kind: Mapped[str] = mapped_column(String(16), default="write")
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
