"""Initial schema: devices, sessions, calibrations, param_writes.

Revision ID: 0001
Revises:
Create Date: 2026-12-12
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None


def _ts(name: str) -> sa.Column:
    return sa.Column(name, sa.DateTime(timezone=True), nullable=False)


def upgrade() -> None:
    op.create_table(
        "devices",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("unique_id", sa.String(200), nullable=False, unique=True),
        sa.Column("kind", sa.String(50), nullable=False),
        sa.Column("serial", sa.String(200), nullable=False),
        sa.Column("firmware", sa.String(200), nullable=False),
        sa.Column("name", sa.String(200), nullable=False),
        _ts("created_at"),
        _ts("updated_at"),
    )
    op.create_index("ix_devices_serial", "devices", ["serial"])
    op.create_table(
        "sessions",
        sa.Column("id", sa.String(64), primary_key=True),
        sa.Column("device_id", sa.Integer(), sa.ForeignKey("devices.id"), nullable=True),
        sa.Column("state", sa.String(32), nullable=False),
        sa.Column("operator", sa.String(200), nullable=False),
        sa.Column("station_id", sa.String(200), nullable=False),
        sa.Column("device_string", sa.Text(), nullable=False),
        sa.Column("plan", sa.String(200), nullable=False),
        sa.Column("serial", sa.String(200), nullable=False),
        sa.Column("recording_path", sa.Text(), nullable=False),
        sa.Column("error", sa.JSON(), nullable=True),
        _ts("created_at"),
        _ts("updated_at"),
    )
    op.create_index("ix_sessions_state", "sessions", ["state"])
    op.create_index("ix_sessions_serial", "sessions", ["serial"])
    op.create_table(
        "calibrations",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("session_id", sa.String(64), sa.ForeignKey("sessions.id"), nullable=True),
        sa.Column("device_id", sa.Integer(), sa.ForeignKey("devices.id"), nullable=True),
        sa.Column("serial", sa.String(200), nullable=False),
        sa.Column("passed", sa.Boolean(), nullable=True),
        sa.Column("record", sa.JSON(), nullable=False),
        _ts("created_at"),
    )
    op.create_index("ix_calibrations_serial", "calibrations", ["serial"])
    op.create_table(
        "param_writes",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("session_id", sa.String(64), sa.ForeignKey("sessions.id"), nullable=False),
        sa.Column("name", sa.String(100), nullable=False),
        sa.Column("old", sa.Float(), nullable=True),
        sa.Column("new", sa.Float(), nullable=True),
        sa.Column("read_back", sa.Float(), nullable=True),
        sa.Column("ok", sa.Boolean(), nullable=False),
        sa.Column("kind", sa.String(16), nullable=False),
        _ts("created_at"),
    )
    op.create_index("ix_param_writes_session_id", "param_writes", ["session_id"])


def downgrade() -> None:
    op.drop_table("param_writes")
    op.drop_table("calibrations")
    op.drop_table("sessions")
    op.drop_table("devices")
