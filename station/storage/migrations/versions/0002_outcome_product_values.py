"""Calibration outcome (DESIGN section 7), product, station, IMU, software version,
and the record's parameters / 1σ / residuals as float columns (line dashboard).

Existing rows become ``not_written`` (nothing recorded whether they reached the
device) with their values, product and station filled from the record and the
session.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-17
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from station.storage.values import record_values

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None

#: frozen copy of station.storage.values.COLUMNS at this revision (key → column)
COLUMNS = {
    "accelerometer.misalignment.a_yz": "v_acc_misalignment_a_yz",
    "accelerometer.misalignment.a_zy": "v_acc_misalignment_a_zy",
    "accelerometer.misalignment.a_zx": "v_acc_misalignment_a_zx",
    "accelerometer.scale.s_x": "v_acc_scale_s_x",
    "accelerometer.scale.s_y": "v_acc_scale_s_y",
    "accelerometer.scale.s_z": "v_acc_scale_s_z",
    "accelerometer.bias.b_x": "v_acc_bias_b_x",
    "accelerometer.bias.b_y": "v_acc_bias_b_y",
    "accelerometer.bias.b_z": "v_acc_bias_b_z",
    "gyroscope.misalignment.g_yz": "v_gyr_misalignment_g_yz",
    "gyroscope.misalignment.g_zy": "v_gyr_misalignment_g_zy",
    "gyroscope.misalignment.g_xz": "v_gyr_misalignment_g_xz",
    "gyroscope.misalignment.g_zx": "v_gyr_misalignment_g_zx",
    "gyroscope.misalignment.g_xy": "v_gyr_misalignment_g_xy",
    "gyroscope.misalignment.g_yx": "v_gyr_misalignment_g_yx",
    "gyroscope.scale.s_x": "v_gyr_scale_s_x",
    "gyroscope.scale.s_y": "v_gyr_scale_s_y",
    "gyroscope.scale.s_z": "v_gyr_scale_s_z",
    "gyroscope.bias.b_x": "v_gyr_bias_b_x",
    "gyroscope.bias.b_y": "v_gyr_bias_b_y",
    "gyroscope.bias.b_z": "v_gyr_bias_b_z",
    "accelerometer.std.misalignment.a_yz": "v_acc_std_misalignment_a_yz",
    "accelerometer.std.misalignment.a_zy": "v_acc_std_misalignment_a_zy",
    "accelerometer.std.misalignment.a_zx": "v_acc_std_misalignment_a_zx",
    "accelerometer.std.scale.s_x": "v_acc_std_scale_s_x",
    "accelerometer.std.scale.s_y": "v_acc_std_scale_s_y",
    "accelerometer.std.scale.s_z": "v_acc_std_scale_s_z",
    "accelerometer.std.bias.b_x": "v_acc_std_bias_b_x",
    "accelerometer.std.bias.b_y": "v_acc_std_bias_b_y",
    "accelerometer.std.bias.b_z": "v_acc_std_bias_b_z",
    "gyroscope.std.misalignment.g_yz": "v_gyr_std_misalignment_g_yz",
    "gyroscope.std.misalignment.g_zy": "v_gyr_std_misalignment_g_zy",
    "gyroscope.std.misalignment.g_xz": "v_gyr_std_misalignment_g_xz",
    "gyroscope.std.misalignment.g_zx": "v_gyr_std_misalignment_g_zx",
    "gyroscope.std.misalignment.g_xy": "v_gyr_std_misalignment_g_xy",
    "gyroscope.std.misalignment.g_yx": "v_gyr_std_misalignment_g_yx",
    "gyroscope.std.scale.s_x": "v_gyr_std_scale_s_x",
    "gyroscope.std.scale.s_y": "v_gyr_std_scale_s_y",
    "gyroscope.std.scale.s_z": "v_gyr_std_scale_s_z",
    "gyroscope.std.bias.b_x": "v_gyr_std_bias_b_x",
    "gyroscope.std.bias.b_y": "v_gyr_std_bias_b_y",
    "gyroscope.std.bias.b_z": "v_gyr_std_bias_b_z",
    "accelerometer.residual_rms": "v_acc_residual_rms",
    "gyroscope.residual_rms": "v_gyr_residual_rms",
}


def upgrade() -> None:
    with op.batch_alter_table("calibrations") as batch:
        batch.add_column(
            sa.Column("outcome", sa.String(16), nullable=False, server_default="not_written")
        )
        batch.add_column(sa.Column("outcome_at", sa.DateTime(timezone=True), nullable=True))
        batch.add_column(sa.Column("product", sa.String(100), nullable=False, server_default=""))
        batch.add_column(sa.Column("station_id", sa.String(200), nullable=False, server_default=""))
        batch.add_column(sa.Column("imu", sa.Integer(), nullable=True))
        batch.add_column(
            sa.Column("software_version", sa.String(50), nullable=False, server_default="")
        )
        for column in COLUMNS.values():
            batch.add_column(sa.Column(column, sa.Float(), nullable=True))
        batch.create_index("ix_calibrations_outcome", ["outcome"])
        batch.create_index("ix_calibrations_product", ["product"])
        batch.create_index("ix_calibrations_station_id", ["station_id"])
        batch.create_index("ix_calibrations_created_at", ["created_at"])
    _backfill()
    rollup = []
    for column in COLUMNS.values():
        base = column[2:]
        rollup += [
            sa.Column(f"n_{base}", sa.Integer(), nullable=False),
            sa.Column(f"s_{base}", sa.Float(), nullable=False),
            sa.Column(f"q_{base}", sa.Float(), nullable=False),
        ]
    op.create_table(
        "line_daily",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("day", sa.Date(), nullable=False),
        sa.Column("product", sa.String(100), nullable=False),
        sa.Column("station_id", sa.String(200), nullable=False),
        sa.Column("outcome", sa.String(16), nullable=False),
        sa.Column("passed", sa.Integer(), nullable=False),
        sa.Column("n", sa.Integer(), nullable=False),
        *rollup,
        sa.UniqueConstraint(
            "day", "product", "station_id", "outcome", "passed", name="uq_line_daily_bucket"
        ),
    )
    op.create_index("ix_line_daily_day", "line_daily", ["day"])
    from station.storage.rollup import rebuild

    rebuild(op.get_bind(), COLUMNS)


def _backfill() -> None:
    conn = op.get_bind()
    cal = sa.table(
        "calibrations",
        sa.column("id", sa.Integer),
        sa.column("session_id", sa.String),
        sa.column("record", sa.JSON),
        sa.column("product", sa.String),
        sa.column("station_id", sa.String),
        sa.column("imu", sa.Integer),
        *(sa.column(c, sa.Float) for c in COLUMNS.values()),
    )
    ses = sa.table("sessions", sa.column("id", sa.String), sa.column("station_id", sa.String))
    stations = dict(conn.execute(sa.select(ses.c.id, ses.c.station_id)).all())
    for row in conn.execute(sa.select(cal.c.id, cal.c.session_id, cal.c.record)).all():
        record = row.record if isinstance(row.record, dict) else {}
        session = record.get("session") if isinstance(record.get("session"), dict) else {}
        sensor = record.get("sensor") if isinstance(record.get("sensor"), dict) else {}
        values = {COLUMNS[k]: v for k, v in record_values(record).items() if k in COLUMNS}
        instance = sensor.get("instance")
        conn.execute(
            sa.update(cal)
            .where(cal.c.id == row.id)
            .values(
                product=str(record.get("product") or session.get("product") or "")[:100],
                station_id=str(stations.get(row.session_id) or session.get("station_id") or "")[
                    :200
                ],
                imu=instance if isinstance(instance, int) else None,
                **values,
            )
        )


def downgrade() -> None:
    op.drop_table("line_daily")
    with op.batch_alter_table("calibrations") as batch:
        for name in ("created_at", "station_id", "product", "outcome"):
            batch.drop_index(f"ix_calibrations_{name}")
        for column in COLUMNS.values():
            batch.drop_column(column)
        for name in ("software_version", "imu", "station_id", "product", "outcome_at", "outcome"):
            batch.drop_column(name)
