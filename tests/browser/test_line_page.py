"""The line dashboard (/line) and the history's outcome, in Chromium against a real
``station serve`` whose database holds calibrations of two stations."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import pytest

from station.storage import Store
from station.storage.line import bulk_insert_calibrations

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def _record(scale_x: float) -> dict:
    mis = [0.0, 0.0, 0.0]
    sensor = {
        "misalignment": mis,
        "scale": [scale_x, 1.0, 1.0],
        "bias": [0.01, 0.02, 0.03],
        "std": {"misalignment": [1e-4] * 3, "scale": [1e-4] * 3, "bias": [1e-3] * 3},
        "residual_rms": 0.01,
    }
    gyro = {
        **sensor,
        "misalignment": [0.0] * 6,
        "std": {**sensor["std"], "misalignment": [1e-4] * 6},
    }
    return {"schema": "station.calibration/1", "accelerometer": sensor, "gyroscope": gyro}


def test_line_dashboard_and_history_outcome(page: object, own_station: object) -> None:
    store = Store(f"sqlite:///{own_station.data_dir / 'station.db'}")
    now = datetime.now(UTC)
    # ten days of calibrations, today's on today's date whatever the time (at 00:30 UTC,
    # "now - 1 h" was yesterday and the chart rightly showed 11 days)
    today = now.replace(hour=0, minute=0, second=0, microsecond=0)
    earlier_today = today + (now - today) / 2
    rows = []
    for day in range(10):
        for k in range(6):
            rows.append(
                dict(
                    record=_record(1.0 + 0.002 * k + (0.01 if day < 3 else 0.0)),
                    serial=f"U-{day}-{k}",
                    product="sim-imu",
                    station_id="line-A" if k % 2 else "line-B",
                    outcome="verified" if k else "rolled_back",
                    passed=True,
                    created_at=earlier_today - timedelta(days=day),
                )
            )
    rows.append(
        dict(
            record=_record(1.0),
            serial="DUT-LINE-1",
            product="sim-imu",
            station_id="line-A",
            outcome="not_written",
            passed=True,
            created_at=now,
        )
    )
    bulk_insert_calibrations(store, rows)
    store.close()

    page.goto(own_station.url + "/line")  # type: ignore[attr-defined]
    page.wait_for_selector("#dist svg line[data-limit='low']", state="attached")  # type: ignore[attr-defined]
    page.wait_for_selector("#cc svg circle")  # type: ignore[attr-defined]
    assert "61 calibrations" in page.inner_text("#line-count")  # type: ignore[attr-defined]
    groups = page.inner_text("#yield-groups")  # type: ignore[attr-defined]
    assert "line-A" in groups and "line-B" in groups
    assert len(page.query_selector_all("#yield-day svg rect")) == 10  # type: ignore[attr-defined]
    assert "spec sim-imu" in page.inner_text("#dist")  # type: ignore[attr-defined]
    # the last three days moved by +0.01: the chart says so
    assert "outside 3σ" in page.inner_text("#cc-note") or "drift" in page.inner_text("#cc-note")  # type: ignore[attr-defined]
    page.select_option("#f-station", "line-A")  # type: ignore[attr-defined]
    page.wait_for_function(  # type: ignore[attr-defined]
        "!document.querySelector('#yield-groups').innerText.includes('line-B')"
    )
    page.shots("line")  # type: ignore[attr-defined]

    # the bench page's history: PASS is shown with what reached the device
    page.goto(own_station.url + "/")  # type: ignore[attr-defined]
    page.fill("#serial", "DUT-LINE-1")  # type: ignore[attr-defined]
    row = page.wait_for_selector("#history-start tr[data-outcome='not_written']")  # type: ignore[attr-defined]
    assert "PASS · not written to the device" in row.inner_text()
    assert row.query_selector("a[data-format='pdf']") is not None
