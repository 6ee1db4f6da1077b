"""Poses the station must refuse, with a plain-language reason: moved too early, too
close to an earlier pose. The operator is simulated doing it wrong on purpose."""

from __future__ import annotations

import numpy as np
import pytest
from session_fakes import FakeDriver, ScaleBiasConvention, fake_device
from session_helpers import poll, wait_state

from station.sessions import CreateSession

pytestmark = pytest.mark.timeout(120)


class StubbornOperator(FakeDriver):
    """Ignores every prompt and goes back to (almost) the warm-up pose instead."""

    def follow_prompt(self, target_gravity: np.ndarray | None) -> None:
        self.prompts.append(None if target_gravity is None else np.array(target_gravity))
        if target_gravity is None:
            return
        home = self.device.gravity_dir()
        if not hasattr(self, "home"):
            self.home = home
        # 8° away from the warm-up pose: well inside the plan's 20° separation
        tilt = np.cross(self.home, [1.0, 0.0, 0.0])
        tilt /= np.linalg.norm(tilt)
        self.device.request_pose(self.home * np.cos(np.radians(8)) + tilt * np.sin(np.radians(8)))


def test_pose_too_close_to_an_earlier_one_is_rejected(make_manager):
    dev = fake_device(seed=2, warmup_s=12.0, hold_s=(6.0, 6.5), scripted=False)
    drv = StubbornOperator(dev, convention=ScaleBiasConvention())
    m = make_manager(driver_factory=lambda device: drv)
    s = m.create(CreateSession(device="sim:?fake=close", poses=14, warmup_s=10))
    wait_state(s, "collecting")
    poll(lambda: len(s.events.history("pose_rejected")) >= 1)
    rejected = s.events.history("pose_rejected")
    assert {r["reason"] for r in rejected} == {"too_close"}
    assert "from pose 1" in rejected[0]["text"] and "turn at least 20" in rejected[0]["text"]
    assert len(s.snapshot()["poses"]) == 1  # only the warm-up pose counts
    m.cancel(s.id)
    assert wait_state(s, "cancelled") == "cancelled"


def test_pose_left_before_the_hold_time_is_rejected(make_manager):
    # the operator holds each pose ~2.5 s; the plan wants 3 s of stillness
    dev = fake_device(seed=3, warmup_s=12.0, hold_s=(2.4, 2.6), scripted=True)
    drv = FakeDriver(dev, convention=ScaleBiasConvention())
    m = make_manager(driver_factory=lambda device: drv)
    s = m.create(CreateSession(device="sim:?fake=early", poses=14, warmup_s=10))
    wait_state(s, "collecting")
    poll(lambda: len(s.events.history("pose_rejected")) >= 2)
    rejected = s.events.history("pose_rejected")
    assert {r["reason"] for r in rejected} == {"moved_too_early"}
    assert "hold each pose still for 3 s" in rejected[0]["text"]
    assert len(s.snapshot()["poses"]) == 1
    m.cancel(s.id)
    assert wait_state(s, "cancelled") == "cancelled"


class EagerOperator(FakeDriver):
    """Takes each prompt into its motion schedule at once: what the device thread of a
    loaded machine does when it reads samples between two of the session's calls (the
    race behind an intermittent failure of the test above)."""

    def follow_prompt(self, target_gravity: np.ndarray | None) -> None:
        super().follow_prompt(target_gravity)
        dev = self.device
        with dev._lock:
            # extend the schedule just past its end: the pending prompt becomes the next move
            dev._extend_schedule(int(dev.schedule.t_end * dev.rate_hz) + 1)


def test_a_prompt_is_handed_to_the_device_once_however_the_phases_repeat_it(make_manager):
    # the warm-up's end prompts the first pose and collecting prompts it again: a device
    # (operator, robot) told twice does the pose twice — a 0° "move" between two short
    # holds is one still stretch longer than the hold, and was accepted as a pose
    dev = fake_device(seed=3, warmup_s=12.0, hold_s=(2.4, 2.6), scripted=True)
    drv = EagerOperator(dev, convention=ScaleBiasConvention())
    m = make_manager(driver_factory=lambda device: drv)
    s = m.create(CreateSession(device="sim:?fake=eager", poses=14, warmup_s=10))
    wait_state(s, "collecting")
    poll(lambda: len(s.events.history("pose_rejected")) >= 3)
    targets = [p for p in drv.prompts if p is not None]
    assert len(targets) == 1  # one prompt so far, handed over once
    assert {r["reason"] for r in s.events.history("pose_rejected")} == {"moved_too_early"}
    assert len(s.snapshot()["poses"]) == 1
    m.cancel(s.id)
    assert wait_state(s, "cancelled") == "cancelled"
