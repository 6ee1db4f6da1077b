"""The ``line_daily`` rollup: per UTC day, product, station, outcome and verdict,
the count of calibrations and count / sum / sum of squares of every value column.

The dashboard's yield and control charts read it (a few hundred rows a quarter
instead of every calibration). The store keeps it in step inside the same
transaction as each save (``bump(+1)``) and outcome change (``-1`` on the old
bucket, ``+1`` on the new); concurrent stations on one PostgreSQL database add
with ``INSERT … ON CONFLICT DO UPDATE SET x = x + excluded.x`` (atomic).
``rebuild(conn)`` recomputes it from ``calibrations`` (migration, bulk import).
"""

from __future__ import annotations

from collections.abc import Mapping
from datetime import UTC, date, datetime
from typing import Any

from sqlalchemy import text
from sqlalchemy.engine import Connection

from station.storage.models import LineDaily, rollup_columns
from station.storage.values import COLUMNS

BUCKET = ("day", "product", "station_id", "outcome", "passed")


def passed_code(passed: bool | None) -> int:
    return -1 if passed is None else int(bool(passed))


def day_of(created_at: datetime) -> date:
    if created_at.tzinfo is None:  # SQLite hands back naive UTC
        created_at = created_at.replace(tzinfo=UTC)
    return created_at.astimezone(UTC).date()


def bump(
    session: Any,
    dialect: str,
    *,
    created_at: datetime,
    product: str,
    station_id: str,
    outcome: str,
    passed: bool | None,
    values: Mapping[str, float | None],
    sign: int,
) -> None:
    """Add (``sign`` = +1) or take away (-1) one calibration; ``values`` by value column."""
    if dialect == "postgresql":
        from sqlalchemy.dialects.postgresql import insert
    else:
        from sqlalchemy.dialects.sqlite import insert
    row: dict[str, Any] = {
        "day": day_of(created_at),
        "product": product or "",
        "station_id": station_id or "",
        "outcome": outcome,
        "passed": passed_code(passed),
        "n": sign,
    }
    for column in COLUMNS.values():
        n, s, q = rollup_columns(column)
        v = values.get(column)
        row[n], row[s], row[q] = (sign, sign * v, sign * v * v) if v is not None else (0, 0.0, 0.0)
    table = LineDaily.__table__
    stmt = insert(table).values(**row)
    added = [k for k in row if k not in BUCKET]
    stmt = stmt.on_conflict_do_update(
        index_elements=list(BUCKET), set_={k: table.c[k] + stmt.excluded[k] for k in added}
    )
    session.execute(stmt)


def rebuild(conn: Connection, columns: Mapping[str, str] | None = None) -> None:
    """Recompute ``line_daily`` from ``calibrations`` (``columns``: key → value column,
    a migration passes its frozen copy)."""
    columns = COLUMNS if columns is None else columns
    dialect = conn.dialect.name
    day = (
        "CAST(timezone('UTC', created_at) AS DATE)"
        if dialect == "postgresql"
        else "date(created_at)"
    )
    names, exprs = ["n"], ["COUNT(*)"]
    for column in columns.values():
        n, s, q = rollup_columns(column)
        names += [n, s, q]
        exprs += [
            f"COUNT({column})",
            f"COALESCE(SUM({column}), 0)",
            f"COALESCE(SUM({column} * {column}), 0)",
        ]
    passed = "CASE WHEN passed IS NULL THEN -1 WHEN passed THEN 1 ELSE 0 END"
    conn.execute(text("DELETE FROM line_daily"))
    conn.execute(
        text(
            f"INSERT INTO line_daily (day, product, station_id, outcome, passed, {', '.join(names)}) "
            f"SELECT {day}, product, station_id, outcome, {passed}, {', '.join(exprs)} "
            f"FROM calibrations GROUP BY {day}, product, station_id, outcome, {passed}"
        )
    )
