"""The warm-up of an adaptive plan lasts as long as the measured noise needs
(Guide.warmup_needed), between the plan's warmup_min_s and warmup_s, and says why
it ended; the fit and the recording then use the length it ended with."""

from __future__ import annotations

import pytest
from session_helpers import run_to_review, wait_state

from station.recordings.imurec import read_imurec
from station.sessions import CreateSession

pytestmark = pytest.mark.timeout(180)


def _warmup(make_manager, noise: float):
    m = make_manager()
    s = m.create(
        CreateSession(device=f"sim:?operator=human&speed=50&seed=4&noise={noise:g}", plan="guided")
    )
    wait_state(s, "collecting", timeout=90)
    return m, s, s.snapshot()["warmup"]


def test_a_quiet_sensor_ends_the_warmup_at_the_plans_shortest(make_manager):
    m, s, w = _warmup(make_manager, 0.5)  # gyro 0.001 rad/s: 100 samples reach 1e-4 rad/s
    assert w["ended"] == "floor" and w["warmup_s"] == pytest.approx(5.0)
    assert "shortest warm-up" in w["why"]
    # the white noise and the hand's sway (drivers/simulated/operator.py tremor_deg)
    assert 0.0008 < w["gyro_noise_std"] < 0.0017
    assert w["longest_s"] == 30.0
    m.cancel(s.id)


def test_a_noisy_sensor_warms_up_as_long_as_its_noise_needs_and_the_fit_uses_it(make_manager):
    # gyro 0.004 rad/s per sample for the plan's 1e-4 rad/s: (0.004 / 1e-4)² = 1600
    # samples, 16 s at 100 Hz (between the plan's 5 s and 30 s)
    m, s, w = _warmup(make_manager, 2.0)
    assert w["ended"] == "noise", w
    assert 12.0 < w["warmup_s"] < 21.0
    assert w["why"].startswith("what gyro noise")
    # the still start's samples and what the fit and an offline fit take as init_s
    header = read_imurec(s.streams[0].recording_path).metadata
    assert header["init_s"] == pytest.approx(w["warmup_s"], abs=1e-3)
    assert s.plan.warmup_s == pytest.approx(w["warmup_s"], abs=1e-3)
    m.cancel(s.id)
    assert wait_state(s, "cancelled") == "cancelled"


def test_a_plan_without_target_keeps_its_fixed_warmup(make_manager):
    m = make_manager()
    s = run_to_review(
        m,
        CreateSession(device="sim:?operator=human&speed=50&seed=4", plan="box18", warmup_s=6),
        timeout=120,
    )
    w = s.snapshot()["warmup"]
    assert w["ended"] == "fixed" and w["warmup_s"] == 6.0
    assert s.result()["recording"]["init_s"] == 6.0
