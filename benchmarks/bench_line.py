"""Line dashboard query time over N stored calibrations in PostgreSQL (default 100 000).

Fills a fresh schema of the PostgreSQL database (``STATION_TEST_PG``, default
``postgresql+psycopg://postgres@127.0.0.1:5432/test``, as the tests) with N
calibrations of 3 products and 4 stations over 90 days (one INSERT … SELECT;
records of the size a session stores without its poses), then times each dashboard query — in the
store, and through the HTTP API (JSON included) — median and worst of R runs.
The schema is dropped at the end.

    .venv/bin/python benchmarks/bench_line.py [--n 100000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np
import psycopg
from sqlalchemy import text

from station.storage import Store
from station.storage.line import (
    LineFilter,
    control_chart,
    distribution,
    line_summary,
    line_yield,
)
from station.storage.rollup import rebuild

PG = os.environ.get("STATION_TEST_PG", "postgresql+psycopg://postgres@127.0.0.1:5432/test")


def _template() -> dict:
    """A record shaped like a session's (poses, motions, noise with Allan curves,
    review, stored model), cut to ~4 kB of JSON: above PostgreSQL's ~2 kB TOAST
    threshold, so kept out of the main heap as real records (10-50 kB) are."""
    rng = np.random.default_rng(1)

    def sensor(n_mis: int) -> dict:
        bias = rng.normal(0, 0.1, 3)
        return {
            "misalignment": rng.normal(0, 0.005, n_mis).tolist(),
            "scale": (1 + rng.normal(0, 0.01, 3)).tolist(),
            "bias": bias.tolist(),
            "offset": (-bias).tolist(),
            "std": {"misalignment": [1e-4] * n_mis, "scale": [2e-4] * 3, "bias": [1e-3] * 3},
            "residual_rms": 0.01,
        }

    taus = np.logspace(-2, 2, 8)
    poses = [
        {
            "interval": [i * 1000, i * 1000 + 600],
            "t": [i * 5.0, i * 5.0 + 3.0],
            "gravity_dir": rng.normal(0, 1, 3).tolist(),
            "accel_residual_rms_before": float(rng.uniform(0.05, 0.3)),
            "accel_residual_rms_after": float(rng.uniform(0.001, 0.01)),
            "outlier": False,
        }
        for i in range(8)
    ]
    return {
        "schema": "station.calibration/1",
        "model": "tedaldi",
        "gravity": 9.80665,
        "samples": 60000,
        "rate_hz": 200.0,
        "static_intervals": 24,
        "accelerometer": sensor(3),
        "gyroscope": sensor(6),
        "units": {"accelerometer": "m/s^2", "gyroscope": "rad/s"},
        "poses": poses,
        "motions": [{"from": k, "to": k + 1, "gyro_residual_rad": 0.002} for k in range(7)],
        "noise": {
            s: {"allan": {"tau_s": taus.tolist(), "adev": rng.uniform(1e-4, 1e-2, (8, 3)).tolist()}}
            for s in ("accelerometer", "gyroscope")
        },
        "review": {
            "pass": True,
            "checks": [
                {"name": f"check {k}", "value": 0.01, "limit": 0.03, "pass": True} for k in range(8)
            ],
        },
        "target": {"stored_model": {"accelerometer": sensor(3), "gyroscope": sensor(6)}},
    }


def _fill(store: Store, n: int, template: dict) -> None:
    """N rows in one INSERT … SELECT generate_series: the same record body for all
    (the dashboard never reads it), random values in the flat columns, 90 days."""
    from station.storage.values import COLUMNS

    cols, exprs = [], []
    for key, col in COLUMNS.items():
        if ".std." in key:
            centre, spread = 2e-4, 1e-4
        elif key.endswith("residual_rms"):
            centre, spread = 0.01, 0.005
        elif ".scale." in key:
            centre, spread = 1.0, 0.02
        else:
            centre, spread = 0.0, 0.2
        cols.append(col)
        # the sum of 3 uniforms: bell-shaped, centre ± spread
        exprs.append(f"{centre} + {spread} * (random() + random() + random() - 1.5)")
    sql = f"""
        INSERT INTO calibrations (serial, passed, record, created_at, outcome, outcome_at,
                                  product, station_id, software_version, {", ".join(cols)})
        SELECT 'U' || lpad(g::text, 7, '0'), random() > 0.05, CAST(:record AS JSON),
               now() - random() * interval '90 days',
               (ARRAY['verified','verified','verified','written','rolled_back','not_written'])[1 + g % 6],
               now(), (ARRAY['sim-imu','ardupilot-fc','px4-fc'])[1 + g % 3],
               'line-' || (1 + g % 4), 'bench', {", ".join(exprs)}
        FROM generate_series(1, :n) AS g
    """
    with store.engine.begin() as conn:
        conn.execute(text(sql), {"record": json.dumps(template), "n": n})


def _time(fn, repeat: int) -> dict:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return {
        "median_ms": round(statistics.median(times) * 1e3, 1),
        "max_ms": round(max(times) * 1e3, 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    schema = f"bench_{uuid.uuid4().hex[:10]}"
    admin = PG.replace("postgresql+psycopg://", "postgresql://")
    with psycopg.connect(admin, autocommit=True) as conn:
        conn.execute(f'CREATE SCHEMA "{schema}"')
    url = f"{PG}?options=-csearch_path%3D{schema}"
    try:
        store = Store(url)
        t0 = time.perf_counter()
        _fill(store, args.n, _template())
        fill_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        with store.engine.begin() as conn:  # what the stations keep in step on every save
            rebuild(conn)
        rollup_s = time.perf_counter() - t0
        with store.engine.begin() as conn:
            conn.execute(text("ANALYZE calibrations"))
            size = conn.execute(text("SELECT pg_total_relation_size('calibrations')")).scalar()
        key = "accelerometer.scale.s_x"
        flt90 = LineFilter(days=90)
        flt30 = LineFilter(days=30, product="px4-fc")
        queries = {
            "summary_90d": lambda: line_summary(store, flt90),
            "yield_by_day_90d": lambda: line_yield(store, ["day"], flt90),
            "yield_by_product_station_90d": lambda: line_yield(
                store, ["product", "station"], flt90
            ),
            "distribution_90d": lambda: distribution(store, key, flt90, 30),
            "control_chart_90d": lambda: control_chart(store, key, flt90),
            "control_chart_30d_one_product": lambda: control_chart(store, key, flt30),
        }
        results = {name: _time(fn, args.repeat) for name, fn in queries.items()}
        # the page's whole refresh through HTTP: summary + 2 yields + distribution + control chart
        from fastapi.testclient import TestClient

        from station.api import create_app
        from station.settings import load_settings

        with tempfile.TemporaryDirectory() as tmp:
            settings = load_settings(
                env={}, data_dir=Path(tmp), station_id="bench", database_url=url
            )
            app = create_app(settings, manager=object(), store=store)
            with TestClient(app, base_url="http://127.0.0.1") as client:

                def page_refresh() -> None:
                    q = {"days": 90}
                    for path, extra in [
                        ("/api/line/summary", {}),
                        ("/api/line/yield", {"by": "day"}),
                        ("/api/line/yield", {"by": "product,station"}),
                        ("/api/line/distribution", {"key": key}),
                        ("/api/line/control", {"key": key}),
                    ]:
                        r = client.get(path, params={**q, **extra})
                        r.raise_for_status()

                results["http_page_refresh_90d"] = _time(page_refresh, args.repeat)
        count = store.count_calibrations()
        store.close()
    finally:
        with psycopg.connect(admin, autocommit=True) as conn:
            conn.execute(f'DROP SCHEMA "{schema}" CASCADE')
    for name, r in results.items():
        print(f"{name:34s} median {r['median_ms']:8.1f} ms   max {r['max_ms']:8.1f} ms")
    print(
        f"{count} calibrations, table {size / 1e6:.0f} MB, filled in {fill_s:.0f} s,"
        f" rollup rebuilt in {rollup_s:.1f} s"
    )
    print(
        json.dumps(
            {
                "bench": "line_dashboard",
                "calibrations": count,
                "database": "postgresql",
                "table_mb": round(size / 1e6, 1),
                "fill_s": round(fill_s, 1),
                "rollup_rebuild_s": round(rollup_s, 1),
                "queries": results,
            }
        )
    )


if __name__ == "__main__":
    main()
