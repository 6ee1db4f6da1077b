"""Queries of the line dashboard, aggregated in SQL (SQLite or a shared PostgreSQL).

All take a :class:`station.storage.Store` and a :class:`LineFilter` (time
window, product, station, outcome) and read the flat columns of the
calibrations table (``outcome``, ``passed``, ``product``, ``station_id``,
``created_at`` and one float column per ``station.storage.values`` key), so a
query over 100 000 calibrations never loads a record.

- :func:`line_yield`: per day / product / station (any combination): total,
  passed (spec verdict), verified (outcome), verified and passed, yield =
  verified-and-passed / total (distinct serials on request).

Yield, control charts and the summary read the ``line_daily`` rollup
(``station.storage.rollup``; whole UTC days); distributions read the value
columns of the calibrations (a histogram needs every value).
- :func:`distribution`: count, mean, σ, min, max and a histogram of one key.
- :func:`control_chart`: x̄ chart of one key per day (or per station): each
  subgroup's mean and n, the centre line (grand mean), the pooled within-day σ,
  3σ/√n limits per subgroup, the points outside, and a drift flag (7 subgroups
  in a row on one side of the centre, the Western Electric run rule).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy import Date, Integer, and_, case, cast, func, select
from sqlalchemy.sql import ColumnElement

from station.errors import InputError
from station.storage.models import OUTCOMES, Calibration, LineDaily, rollup_columns
from station.storage.rollup import day_of
from station.storage.values import COLUMNS, VALUE_KEYS

DIMENSIONS = ("day", "product", "station")
#: subgroups in a row on one side of the centre line that flag a drift
RUN_RULE = 7


class LineQueryError(InputError):
    code = "bad_request"


@dataclass(frozen=True)
class LineFilter:
    """Which calibrations: the last ``days`` days (None: all), exact product/station/outcome."""

    days: float | None = 30.0
    product: str | None = None
    station: str | None = None
    outcome: str | None = None
    until: datetime | None = None

    def where(self) -> list[ColumnElement[bool]]:
        c = Calibration
        out: list[ColumnElement[bool]] = []
        until = self.until or datetime.now(UTC)
        if self.days is not None:
            if not self.days > 0:
                raise LineQueryError(f"days must be > 0, not {self.days}")
            out.append(c.created_at >= until - timedelta(days=self.days))
        if self.until is not None:
            out.append(c.created_at <= self.until)
        if self.product:
            out.append(c.product == self.product)
        if self.station:
            out.append(c.station_id == self.station)
        if self.outcome:
            if self.outcome not in OUTCOMES:
                raise LineQueryError(
                    f"unknown outcome {self.outcome!r}", hint=f"one of {', '.join(OUTCOMES)}"
                )
            out.append(c.outcome == self.outcome)
        return out

    def where_daily(self) -> list[ColumnElement[bool]]:
        """The same filter on the ``line_daily`` rollup (whole UTC days)."""
        d = LineDaily
        out: list[ColumnElement[bool]] = []
        until = self.until or datetime.now(UTC)
        if self.days is not None:
            if not self.days > 0:
                raise LineQueryError(f"days must be > 0, not {self.days}")
            out.append(d.day >= day_of(until - timedelta(days=self.days)))
        if self.until is not None:
            out.append(d.day <= day_of(self.until))
        if self.product:
            out.append(d.product == self.product)
        if self.station:
            out.append(d.station_id == self.station)
        if self.outcome:
            if self.outcome not in OUTCOMES:
                raise LineQueryError(
                    f"unknown outcome {self.outcome!r}", hint=f"one of {', '.join(OUTCOMES)}"
                )
            out.append(d.outcome == self.outcome)
        return out


def _column(key: str) -> Any:
    if key not in COLUMNS:
        raise LineQueryError(
            f"unknown parameter key {key!r}",
            hint="e.g. accelerometer.scale.s_x, gyroscope.std.bias.b_z, accelerometer.residual_rms",
        )
    return Calibration.__table__.c[COLUMNS[key]]


def _day(dialect: str) -> Any:
    if dialect == "postgresql":
        return cast(func.timezone("UTC", Calibration.created_at), Date)
    return func.date(Calibration.created_at)  # SQLite holds UTC text


def _dims(dialect: str, by: Sequence[str]) -> list[tuple[str, Any]]:
    out = []
    for d in by:
        if d not in DIMENSIONS:
            raise LineQueryError(f"cannot group by {d!r}", hint=f"one of {', '.join(DIMENSIONS)}")
        col = {
            "day": _day(dialect),
            "product": Calibration.product,
            "station": Calibration.station_id,
        }[d]
        out.append((d, col))
    return out


def _text(value: Any) -> str:
    return value.isoformat() if hasattr(value, "isoformat") else str(value)


def _daily_dims(by: Sequence[str]) -> list[tuple[str, Any]]:
    out = []
    for d in by:
        if d not in DIMENSIONS:
            raise LineQueryError(f"cannot group by {d!r}", hint=f"one of {', '.join(DIMENSIONS)}")
        out.append(
            (
                d,
                {
                    "day": LineDaily.day,
                    "product": LineDaily.product,
                    "station": LineDaily.station_id,
                }[d],
            )
        )
    return out


def line_yield(
    store: Any,
    by: Sequence[str] = ("day",),
    flt: LineFilter | None = None,
    *,
    units: bool = False,
) -> list[dict[str, Any]]:
    """Yield per group (``by`` ⊆ day, product, station), groups sorted, from the
    ``line_daily`` rollup (whole UTC days). ``units=True`` also counts distinct
    serials per group — from the calibrations themselves, so it scans them."""
    flt = flt or LineFilter()
    dims = _daily_dims(by)
    d = LineDaily
    total = lambda cond: func.sum(case((cond, d.n), else_=0))  # noqa: E731
    verified = d.outcome == "verified"
    labels = [col.label(name) for name, col in dims]
    group = [col for _, col in dims]
    q = select(
        *labels,
        func.sum(d.n).label("total"),
        total(d.passed == 1).label("passed"),
        total(verified).label("verified"),
        total(and_(verified, d.passed == 1)).label("verified_passed"),
        total(d.outcome == "rolled_back").label("rolled_back"),
    ).where(*flt.where_daily())
    if labels:
        q = q.group_by(*group).order_by(*group)
    q_units = None
    if units:
        raw = _dims(store.dialect, by)
        rlabels = [col.label(name) for name, col in raw]
        pairs = (
            select(*rlabels, Calibration.serial.label("serial"))
            .where(*flt.where())
            .distinct()
            .subquery()
        )
        q_units = select(*[pairs.c[name] for name, _ in raw], func.count().label("units"))
        if rlabels:
            q_units = q_units.group_by(*[pairs.c[name] for name, _ in raw])

    def fn(s: Any) -> list[dict[str, Any]]:
        counted = {}
        if q_units is not None:
            counted = {tuple(_text(v) for v in r[:-1]): int(r[-1]) for r in s.execute(q_units)}
        rows = []
        for r in s.execute(q):
            m = r._mapping
            n = int(m["total"] or 0)
            if n <= 0:
                continue  # every calibration of the group moved to another bucket
            row: dict[str, Any] = {name: _text(m[name]) for name, _ in dims}
            row.update(
                total=n,
                passed=int(m["passed"] or 0),
                verified=int(m["verified"] or 0),
                verified_passed=int(m["verified_passed"] or 0),
                rolled_back=int(m["rolled_back"] or 0),
            )
            row["yield"] = row["verified_passed"] / n
            if q_units is not None:
                row["units"] = counted.get(tuple(row[name] for name, _ in dims), 0)
            rows.append(row)
        return rows

    return store._run("compute the line yield", fn)


def _moments(dialect: str, col: Any) -> list[Any]:
    n = func.count(col).label("n")
    mean = func.avg(col).label("mean")
    if dialect == "postgresql":
        sd = func.stddev_samp(col).label("sd")
        return [n, mean, sd]
    return [n, mean, func.avg(col * col).label("m2")]


def _sd(m: Any, dialect: str) -> float | None:
    n = int(m["n"] or 0)
    if n < 2:
        return None
    if dialect == "postgresql":
        return None if m["sd"] is None else float(m["sd"])
    var = (float(m["m2"]) - float(m["mean"]) ** 2) * n / (n - 1)
    return math.sqrt(max(var, 0.0))


def distribution(
    store: Any, key: str, flt: LineFilter | None = None, bins: int = 30
) -> dict[str, Any]:
    """Statistics and a histogram (``bins`` equal bins over [min, max]) of one key."""
    flt = flt or LineFilter()
    if not 1 <= bins <= 500:
        raise LineQueryError(f"bins must be 1..500, not {bins}")
    col = _column(key)
    where = [*flt.where(), col.is_not(None)]
    dialect = store.dialect

    def fn(s: Any) -> dict[str, Any]:
        m = (
            s.execute(
                select(
                    *_moments(dialect, col), func.min(col).label("lo"), func.max(col).label("hi")
                ).where(*where)
            )
            .one()
            ._mapping
        )
        n = int(m["n"] or 0)
        out: dict[str, Any] = {
            "key": key,
            "count": n,
            "mean": None if not n else float(m["mean"]),
            "std": _sd(m, dialect),
            "min": None if not n else float(m["lo"]),
            "max": None if not n else float(m["hi"]),
            "bins": [],
        }
        if not n:
            return out
        lo, hi = float(m["lo"]), float(m["hi"])
        width = (hi - lo) / bins if hi > lo else 1.0
        scaled = (col - lo) / width
        index = func.floor(scaled) if dialect == "postgresql" else cast(scaled, Integer)
        counts = [0] * bins
        for idx, count in s.execute(
            select(cast(index, Integer).label("b"), func.count()).where(*where).group_by("b")
        ):
            counts[min(max(int(idx), 0), bins - 1)] += int(count)  # the max lands in the last bin
        out["bins"] = [
            {"low": lo + i * width, "high": lo + (i + 1) * width, "count": counts[i]}
            for i in range(bins)
        ]
        return out

    return store._run("compute the distribution", fn)


def control_chart(
    store: Any, key: str, flt: LineFilter | None = None, by: str = "day"
) -> dict[str, Any]:
    """x̄ chart of one key, one subgroup per day (or per station / product), from
    the ``line_daily`` rollup."""
    flt = flt or LineFilter()
    _column(key)  # a typed error for an unknown key
    ((name, group),) = _daily_dims([by])
    where = flt.where_daily()

    def fn(s: Any) -> list[dict[str, Any]]:
        n_col, s_col, q_col = (LineDaily.__table__.c[c] for c in rollup_columns(COLUMNS[key]))
        q = (
            select(
                group.label("g"),
                func.sum(n_col).label("n"),
                func.sum(s_col).label("s"),
                func.sum(q_col).label("q"),
            )
            .where(*where)
            .group_by(group)
            .order_by(group)
        )
        points = []
        for r in s.execute(q):
            n = int(r.n or 0)
            if n <= 0:
                continue
            mean = float(r.s) / n
            sd = None
            if n > 1:
                # Σv² − (Σv)²/n: exact enough in float64 for these magnitudes; clamp the
                # rounding below zero of a constant subgroup
                sd = math.sqrt(max(float(r.q) - float(r.s) * mean, 0.0) / (n - 1))
            points.append({"group": _text(r.g), "n": n, "mean": mean, "std": sd})
        return points

    points = store._run("compute the control chart", fn)
    total = sum(p["n"] for p in points)
    out: dict[str, Any] = {"key": key, "by": name, "points": points, "center": None, "sigma": None}
    if not total:
        out.update(out_of_control=[], drift=False)
        return out
    center = sum(p["mean"] * p["n"] for p in points) / total
    # pooled within-subgroup σ (subgroups of one unit carry no within spread)
    dof = sum(p["n"] - 1 for p in points if p["std"] is not None)
    ss = sum((p["n"] - 1) * p["std"] ** 2 for p in points if p["std"] is not None)
    sigma = math.sqrt(ss / dof) if dof > 0 else None
    flagged = []
    for p in points:
        if sigma is None:
            p["ucl"] = p["lcl"] = None
            p["out"] = False
            continue
        half = 3.0 * sigma / math.sqrt(p["n"])
        p["ucl"], p["lcl"] = center + half, center - half
        # a tolerance so that a point on its limit never flips with the last bits
        tol = 1e-12 * max(1.0, abs(center))
        p["out"] = p["mean"] > p["ucl"] + tol or p["mean"] < p["lcl"] - tol
        if p["out"]:
            flagged.append(p["group"])
    run, side, drift_at = 0, 0, None
    for p in points:
        s = 1 if p["mean"] > center else (-1 if p["mean"] < center else 0)
        run = run + 1 if s != 0 and s == side else (1 if s != 0 else 0)
        side = s
        if run >= RUN_RULE and drift_at is None:
            drift_at = p["group"]
    out.update(
        center=center,
        sigma=sigma,
        out_of_control=flagged,
        drift=drift_at is not None,
        drift_at=drift_at,
    )
    return out


def line_summary(store: Any, flt: LineFilter | None = None) -> dict[str, Any]:
    """What the dashboard can filter on: products, stations, keys, count, first and
    last day (from the rollup)."""
    flt = flt or LineFilter()
    d = LineDaily
    q = (
        select(d.product, d.station_id, func.sum(d.n), func.min(d.day), func.max(d.day))
        .where(*flt.where_daily())
        .group_by(d.product, d.station_id)
    )

    def fn(s: Any) -> dict[str, Any]:
        rows = [r for r in s.execute(q).all() if (r[2] or 0) > 0]
        firsts = [r[3] for r in rows if r[3] is not None]
        lasts = [r[4] for r in rows if r[4] is not None]
        return {
            "count": int(sum(r[2] for r in rows)),
            "first": _text(min(firsts)) if firsts else None,
            "last": _text(max(lasts)) if lasts else None,
            "products": sorted({r[0] for r in rows}),
            "stations": sorted({r[1] for r in rows}),
            "keys": list(VALUE_KEYS),
        }

    return store._run("summarise the line", fn)


def products_seen(store: Any, flt: LineFilter | None = None) -> list[str]:
    """The products of the calibrations a filter selects."""
    flt = flt or LineFilter()
    q = (
        select(LineDaily.product)
        .where(*flt.where_daily())
        .group_by(LineDaily.product)
        .having(func.sum(LineDaily.n) > 0)
    )
    return store._run("list the line's products", lambda s: sorted(s.scalars(q)))


__all__ = [
    "DIMENSIONS",
    "LineFilter",
    "LineQueryError",
    "control_chart",
    "distribution",
    "line_summary",
    "line_yield",
    "products_seen",
]


def bulk_insert_calibrations(store: Any, rows: Sequence[dict[str, Any]], chunk: int = 2000) -> int:
    """Insert many calibrations at once (imports, tests, benchmarks): each row has
    ``record`` and optional ``serial``, ``product``, ``station_id``, ``outcome``,
    ``passed``, ``created_at`` (aware datetime), ``session_id``. Returns the count."""
    from sqlalchemy import insert

    from station import __version__
    from station.storage.rollup import rebuild
    from station.storage.store import json_safe
    from station.storage.values import record_values

    now = datetime.now(UTC)
    table = Calibration.__table__
    values = []
    for r in rows:
        outcome = r.get("outcome", "not_written")
        if outcome not in OUTCOMES:
            raise LineQueryError(f"unknown outcome {outcome!r}")
        record = json_safe(r["record"])
        created = r.get("created_at") or now
        values.append(
            {
                "session_id": r.get("session_id"),
                "device_id": r.get("device_id"),
                "serial": r.get("serial", ""),
                "passed": r.get("passed"),
                "record": record,
                "created_at": created,
                "outcome": outcome,
                "outcome_at": created,
                "product": r.get("product", ""),
                "station_id": r.get("station_id", ""),
                "imu": r.get("imu"),
                "software_version": __version__,
                **{COLUMNS[k]: v for k, v in record_values(record).items()},
            }
        )

    def fn(s: Any) -> int:
        for i in range(0, len(values), chunk):
            s.execute(insert(table), values[i : i + chunk])
        rebuild(s.connection())  # whole-table: for imports, not beside live stations
        return len(values)

    return store._run("import calibrations", fn)
