"""Line dashboard: yield, distributions with spec limits, control charts; two stations
sharing one PostgreSQL database."""

from __future__ import annotations

import copy
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest
from fastapi.testclient import TestClient
from service_fakes import FakeManager, make_record

from station.api import create_app
from station.settings import Settings, load_settings
from station.storage import Store
from station.storage.line import (
    LineFilter,
    LineQueryError,
    bulk_insert_calibrations,
    control_chart,
    distribution,
    line_yield,
)

NOW = datetime(2026, 12, 10, 12, 0, tzinfo=UTC)


def _rec(scale_x: float) -> dict:
    r = make_record(1)
    r["accelerometer"]["scale"][0] = scale_x
    return r


def _day(k: int) -> datetime:
    return NOW - timedelta(days=k)


def test_yield_by_day_product_station(store: Store) -> None:
    rows = []
    # two days ago, line-A, sim-imu: 3 verified+pass, 1 rolled back (pass), 1 verified but FAIL
    for outcome, passed in [("verified", True)] * 3 + [("rolled_back", True), ("verified", False)]:
        rows.append(
            dict(
                record=_rec(1.0),
                serial=f"U{len(rows)}",
                product="sim-imu",
                station_id="line-A",
                outcome=outcome,
                passed=passed,
                created_at=_day(2),
            )
        )
    # yesterday, line-B, px4-fc: 2 verified+pass, 2 not written
    for outcome in ["verified", "verified", "not_written", "not_written"]:
        rows.append(
            dict(
                record=_rec(1.0),
                serial=f"U{len(rows)}",
                product="px4-fc",
                station_id="line-B",
                outcome=outcome,
                passed=True,
                created_at=_day(1),
            )
        )
    assert bulk_insert_calibrations(store, rows) == 9
    flt = LineFilter(days=10, until=NOW)
    by_day = line_yield(store, ["day"], flt)
    assert [r["day"] for r in by_day] == ["2026-12-08", "2026-12-09"]
    assert [(r["total"], r["verified_passed"], r["rolled_back"]) for r in by_day] == [
        (5, 3, 1),
        (4, 2, 0),
    ]
    assert by_day[0]["yield"] == pytest.approx(3 / 5) and by_day[1]["yield"] == pytest.approx(0.5)
    assert by_day[1]["passed"] == 4, "PASS alone is not yield: two never reached the device"
    by_station = {r["station"]: r for r in line_yield(store, ["station"], flt, units=True)}
    assert set(by_station) == {"line-A", "line-B"} and by_station["line-A"]["units"] == 5
    both = line_yield(store, ["product", "station"], flt)
    assert [(r["product"], r["station"]) for r in both] == [
        ("px4-fc", "line-B"),
        ("sim-imu", "line-A"),
    ]
    only = line_yield(store, ["day"], LineFilter(days=10, until=NOW, product="px4-fc"))
    assert [r["total"] for r in only] == [4]
    assert line_yield(store, ["day"], LineFilter(days=0.5, until=NOW)) == []
    with pytest.raises(LineQueryError):
        line_yield(store, ["colour"], flt)


def test_distribution_statistics_and_histogram(store: Store) -> None:
    rng = np.random.default_rng(7)
    scales = 1 + rng.normal(0, 0.01, 200)
    bulk_insert_calibrations(
        store, [dict(record=_rec(float(s)), product="sim-imu", created_at=_day(1)) for s in scales]
    )
    d = distribution(store, "accelerometer.scale.s_x", LineFilter(days=5, until=NOW), bins=20)
    assert d["count"] == 200
    assert d["mean"] == pytest.approx(scales.mean(), rel=1e-12)
    assert d["std"] == pytest.approx(scales.std(ddof=1), rel=1e-6)
    assert d["min"] == pytest.approx(scales.min()) and d["max"] == pytest.approx(scales.max())
    counts = [b["count"] for b in d["bins"]]
    assert sum(counts) == 200 and len(counts) == 20
    expected, _ = np.histogram(scales, bins=20, range=(scales.min(), scales.max()))
    assert np.abs(np.array(counts) - expected).max() <= 1  # bin edges: last bits may differ
    with pytest.raises(LineQueryError, match="unknown parameter key"):
        distribution(store, "accelerometer.tilt", LineFilter())


def test_control_chart_flags_a_shift_and_a_drift(store: Store) -> None:
    rng = np.random.default_rng(3)
    rows = []
    for k in range(20, 0, -1):  # 20 days, 10 units a day; the last 8 days shifted by +2σ/√n·...
        shift = 0.004 if k <= 8 else 0.0
        spike = 0.02 if k == 15 else 0.0
        for s in 1 + shift + spike + rng.normal(0, 0.002, 10):
            rows.append(dict(record=_rec(float(s)), created_at=_day(k)))
    bulk_insert_calibrations(store, rows)
    cc = control_chart(store, "accelerometer.scale.s_x", LineFilter(days=30, until=NOW))
    assert len(cc["points"]) == 20 and all(p["n"] == 10 for p in cc["points"])
    assert cc["sigma"] == pytest.approx(0.002, rel=0.25)
    spike_day = _day(15).date().isoformat()
    assert spike_day in cc["out_of_control"]
    assert cc["drift"] is True and cc["drift_at"] >= _day(8).date().isoformat()
    p = cc["points"][0]
    assert p["ucl"] - cc["center"] == pytest.approx(3 * cc["sigma"] / np.sqrt(10))
    stable = control_chart(store, "accelerometer.scale.s_x", LineFilter(days=30, until=_day(16)))
    assert stable["drift"] is False and stable["out_of_control"] == []


# ------------------------------------------------------------------- HTTP
@pytest.fixture
def client(settings: Settings, store: Store) -> Iterator[TestClient]:
    app = create_app(settings, FakeManager(settings, store), store=store)
    with TestClient(app, base_url="http://127.0.0.1") as c:
        yield c


def test_http_endpoints_and_page(client: TestClient, store: Store) -> None:
    now = datetime.now(UTC)
    bulk_insert_calibrations(
        store,
        [
            dict(
                record=_rec(1.0 + 0.001 * i),
                product="sim-imu",
                station_id="bench-1",
                outcome="verified",
                passed=True,
                created_at=now - timedelta(hours=i),
            )
            for i in range(30)
        ],
    )
    s = client.get("/api/line/summary").json()
    assert s["count"] == 30 and s["products"] == ["sim-imu"] and "sim-imu" in s["spec_products"]
    assert s["names"]["accelerometer.scale.s_x"] == "accelerometer scale s_x"
    y = client.get("/api/line/yield", params={"by": "product,station"}).json()
    units = client.get("/api/line/yield", params={"by": "station", "units": "true"}).json()
    assert units["rows"][0]["units"] == 1 and units["rows"][0]["total"] == 30
    assert y["rows"] == [
        {
            "product": "sim-imu",
            "station": "bench-1",
            "total": 30,
            "passed": 30,
            "verified": 30,
            "verified_passed": 30,
            "rolled_back": 0,
            "yield": 1.0,
        }
    ]
    d = client.get(
        "/api/line/distribution", params={"key": "accelerometer.scale.s_x", "bins": 10}
    ).json()
    assert d["count"] == 30 and d["spec"] == {"product": "sim-imu", "low": 0.9, "high": 1.1}
    assert d["unit"] == ""
    c = client.get("/api/line/control", params={"key": "accelerometer.scale.s_x"}).json()
    assert sum(p["n"] for p in c["points"]) == 30 and c["spec"]["high"] == 1.1
    assert client.get("/api/line/distribution", params={"key": "nope"}).status_code == 422
    assert client.get("/api/line/yield", params={"by": "colour"}).status_code == 422
    assert client.get("/api/line/yield", params={"days": 0}).status_code == 422
    page = client.get("/line")
    assert page.status_code == 200 and "line.js" in page.text


def test_http_filters_reach_every_line_query(client: TestClient, store: Store) -> None:
    """days, product, station (and outcome where taken) filter each endpoint alike; an
    empty product or station is no filter."""
    now = datetime.now(UTC)
    rows = [
        ("sim-imu", "bench-1", "verified", 1),
        ("sim-imu", "bench-2", "rolled_back", 2),
        ("other", "bench-1", "verified", 3),
        ("sim-imu", "bench-1", "verified", 24 * 10),  # ten days ago
    ]
    bulk_insert_calibrations(
        store,
        [
            dict(
                record=_rec(1.0 + 0.001 * k),
                product=product,
                station_id=station,
                outcome=outcome,
                passed=True,
                created_at=now - timedelta(hours=hours),
            )
            for k, (product, station, outcome, hours) in enumerate(rows)
        ],
    )
    key = "accelerometer.scale.s_x"

    def count(path: str, **params) -> int:
        r = client.get(f"/api/line/{path}", params=params)
        assert r.status_code == 200, r.text
        body = r.json()
        if path == "summary":
            return body["count"]
        if path == "yield":
            return sum(row["total"] for row in body["rows"])
        if path == "control":
            return sum(p["n"] for p in body["points"])
        return body["count"]

    for path, extra in [("summary", {}), ("yield", {}), ("distribution", {"key": key}),
                        ("control", {"key": key})]:  # fmt: skip
        assert count(path, **extra) == 4, path
        assert count(path, days=5, **extra) == 3, path
        assert count(path, product="sim-imu", **extra) == 3, path
        assert count(path, product="", station="", **extra) == 4, path
        assert count(path, station="bench-1", days=5, **extra) == 2, path
    for path in ("distribution", "control"):
        assert count(path, key=key, outcome="rolled_back") == 1
        assert count(path, key=key, outcome="verified", product="sim-imu") == 2
    # outcome is not a filter of summary and yield: ignored there, as any unknown parameter
    assert count("summary", outcome="rolled_back") == 4
    assert client.get("/api/line/control", params={"key": key, "outcome": "x"}).status_code == 422


@pytest.mark.postgres
def test_two_stations_share_one_postgres_database(pg_url: str, tmp_path) -> None:
    stations = {}
    for name in ("line-A", "line-B"):
        st = load_settings(env={}, data_dir=tmp_path / name, station_id=name, database_url=pg_url)
        store = Store(pg_url)
        stations[name] = (st, store)
        dev = store.upsert_device(f"SIM-{name}", "sim")
        for k in range(3 if name == "line-A" else 2):
            sid = f"{name}-s{k}"
            store.create_session(sid, dev, "op", name, "sim:", "default", serial=f"{name}-U{k}")
            cid = store.save_calibration(
                sid, f"{name}-U{k}", {**copy.deepcopy(make_record(k)), "product": "sim-imu"}
            )
            store.set_outcome(cid, "verified" if k else "rolled_back")
    st_a, store_a = stations["line-A"]
    app = create_app(st_a, FakeManager(st_a, store_a), store=store_a)
    with TestClient(app, base_url="http://127.0.0.1") as client:
        rows = client.get("/api/line/yield", params={"by": "station"}).json()["rows"]
        cal_b = client.get("/api/calibrations", params={"station": "line-B"}).json()
    assert {r["station"]: (r["total"], r["verified"]) for r in rows} == {
        "line-A": (3, 2),
        "line-B": (2, 1),
    }
    assert len(cal_b) == 2 and all(c["station_id"] == "line-B" for c in cal_b)
    for _, store in stations.values():
        store.close()


def test_rollup_follows_saves_and_outcome_changes(store: Store) -> None:
    """The line_daily rollup kept by save/set_outcome equals one rebuilt from the rows."""
    from sqlalchemy import select

    from station.storage.models import LineDaily
    from station.storage.rollup import rebuild

    dev = store.upsert_device("SIM-R", "sim")
    for k in range(4):
        store.create_session(f"s-r{k}", dev, station_id=f"line-{k % 2}")
    ids = [
        store.save_calibration(
            f"s-r{k % 4}", f"R{k}", {**_rec(1 + 0.001 * k), "product": "sim-imu"}, passed=k % 3 != 0
        )
        for k in range(10)
    ]
    store.set_session_outcome("s-r1", "written")
    store.set_outcome(ids[1], "verified")
    store.set_outcome(ids[2], "rolled_back")
    store.set_outcome(ids[2], "rolled_back")  # again: no double count

    def snapshot() -> list[tuple]:
        with store.engine.connect() as conn:
            rows = conn.execute(
                select(LineDaily).order_by(
                    LineDaily.product, LineDaily.station_id, LineDaily.outcome, LineDaily.passed
                )
            ).all()
        return [
            (
                r.product,
                r.station_id,
                r.outcome,
                r.passed,
                r.n,
                r.n_acc_scale_s_x,
                round(r.s_acc_scale_s_x, 9),
            )
            for r in rows
            if r.n
        ]

    kept = snapshot()
    with store.engine.begin() as conn:
        rebuild(conn)
    assert snapshot() == kept
    ys = line_yield(store, ["station"], LineFilter(days=2))
    assert sum(r["total"] for r in ys) == 10
    assert sum(r["verified"] for r in ys) == 1 and sum(r["rolled_back"] for r in ys) == 1
