"""The calibration record carries the temperature the samples were taken at, per IMU
(``recording.temperature``: mean/min/max/std/span in °C), from the session recording's
``temp`` column — here of the embedded sim warming up by itself (``thermal=selfheat``)."""

from __future__ import annotations

import numpy as np
import pytest
from session_helpers import run_to_review

from station.recordings import read_imurec
from station.recordings.temperature import temperature_summary
from station.sessions import CreateSession

pytestmark = pytest.mark.timeout(180)

DEVICE = (
    "sim:?speed=50&seed=4&imus=2&thermal=selfheat&thermal_from=20&thermal_to=40&thermal_tau=300"
)


def test_temperature_summary() -> None:
    assert temperature_summary(None) is None
    assert temperature_summary(np.full(3, np.nan)) is None
    s = temperature_summary(np.array([20.0, np.nan, 22.0, 24.0]))
    assert s == {"mean_c": 22.0, "min_c": 20.0, "max_c": 24.0, "std_c": pytest.approx(1.633, abs=1e-3),
                 "span_c": 4.0, "samples": 3, "missing": 1}  # fmt: skip


@pytest.mark.slow
def test_record_has_the_temperature_of_each_imu(make_manager) -> None:
    m = make_manager()
    s = run_to_review(m, CreateSession(device=DEVICE, poses=24, warmup_s=30), timeout=240)
    rec = s.result()
    first = rec["recording"]["temperature"]
    assert first is not None and 19.9 <= first["min_c"] < first["max_c"] <= 40.5  # ± noise
    assert first["span_c"] > 2.0 and first["missing"] == 0
    assert len(rec["imus"]) == 2
    for imu in rec["imus"]:
        t = imu["recording"]["temperature"]
        rows = read_imurec(imu["recording"]["path"]).rows
        assert t["samples"] == imu["recording"]["samples"] <= rows.shape[0]
        eps = 1e-4  # the record rounds to 0.1 m°C
        assert rows[:, 7].min() - eps <= t["min_c"] <= t["mean_c"] <= t["max_c"]
        assert t["max_c"] <= rows[:, 7].max() + eps
        assert t["span_c"] > 2.0  # every IMU of the board warms up (its own thermal truth)
