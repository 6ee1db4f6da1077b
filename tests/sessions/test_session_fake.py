"""The session state machine against a fake driver (flight-controller-like parameters)."""

from __future__ import annotations

import numpy as np
import pytest
from session_fakes import FakeDriver, ScaleBiasConvention, fake_device
from session_helpers import poll, run_to_review, wait_state

from station.sessions import ConfirmRequired, CreateSession, InvalidState, TooFewPosesToFinish

pytestmark = pytest.mark.timeout(120)


def _manager(make_manager, driver):
    return make_manager(driver_factory=lambda device: driver)


def test_target_aware_fit_writes_the_stored_model(make_manager, store):
    dev = fake_device(seed=4)
    drv = FakeDriver(dev, convention=ScaleBiasConvention())
    m = _manager(make_manager, drv)
    s = run_to_review(m, CreateSession(device="sim:?fake=fc", poses=14, warmup_s=10))
    snap = s.snapshot()
    review = snap["review"]
    # both models' residuals are reported; the restricted one cannot fit better
    full, stored = review["full_model"], review["stored_model"]
    assert stored["accel_residual_rms"] >= full["accel_residual_rms"] * 0.999
    rec = s.result()
    assert rec["target"]["accel_model"] == "scale_bias" and rec["target"]["gyro_model"] == "bias"
    assert rec["target"]["stored_model"]["accelerometer"]["misalignment"] == [0.0, 0.0, 0.0]
    assert set(rec["params"]) == set(ScaleBiasConvention().param_names())
    assert [p["name"] for p in review["params"]] == ScaleBiasConvention().param_names()
    assert all(p["old"] in (0.0, 1.0) for p in review["params"])
    with pytest.raises(ConfirmRequired):
        m.write(s.id, confirm=False)
    m.write(s.id, confirm=True)
    assert wait_state(s, "done") == "done"
    intr = dev.intrinsics
    for i, a in enumerate("XYZ"):
        assert drv.params[f"ACC_SCALE_{a}"] == pytest.approx(intr.acc_scale[i], abs=3e-4)
        assert drv.params[f"ACC_OFF_{a}"] == pytest.approx(-intr.acc_bias[i], abs=3e-3)
        assert drv.params[f"GYR_OFF_{a}"] == pytest.approx(-intr.gyro_bias[i], abs=2e-3)
    assert drv.saved == drv.params  # saved after the writes
    assert s.snapshot()["verify"]["ok"]
    # guidance reached the device: one prompt per pose (targets are unit vectors)
    targets = [p for p in drv.prompts if p is not None]
    assert len(targets) >= 10
    assert np.allclose(np.linalg.norm(targets, axis=1), 1.0)


def test_warmup_restarts_when_the_device_moves(make_manager):
    # the operator holds still only 6 s at first, then 16 s per pose: the 10 s warmup
    # must restart once and then complete
    dev = fake_device(seed=1, warmup_s=6.0, hold_s=(16.0, 16.5))
    drv = FakeDriver(dev, convention=ScaleBiasConvention())
    m = _manager(make_manager, drv)
    s = m.create(CreateSession(device="sim:?fake=warm", poses=14, warmup_s=10))
    wait_state(s, "collecting")
    restarts = s.events.history("warmup_restart")
    assert len(restarts) >= 1
    assert "moved" in restarts[0]["text"]
    # the recording starts with the still start of the successful attempt, not with the first pose
    warm_pose = s.snapshot()["poses"][0]
    assert warm_pose["kind"] == "warmup" and warm_pose["t"][0] > 6.0
    m.cancel(s.id)
    assert wait_state(s, "cancelled") == "cancelled"
    assert not drv.opened  # closed on the way out


def test_finish_early_with_too_few_poses_explains_and_keeps_collecting(make_manager):
    drv = FakeDriver(fake_device(seed=2), convention=ScaleBiasConvention())
    m = _manager(make_manager, drv)
    s = m.create(CreateSession(device="sim:?fake=few", poses=20, warmup_s=10))
    with pytest.raises(InvalidState):
        m.write(s.id, confirm=True)
    wait_state(s, "collecting")
    poll(lambda: s.snapshot()["progress"]["poses_done"] >= 3)
    with pytest.raises(TooFewPosesToFinish) as err:
        m.finish(s.id)
    assert err.value.done < err.value.needed and "keeps collecting" in err.value.message
    assert s.state == "collecting"


def test_device_without_parameters_reviews_but_cannot_write(make_manager):
    drv = FakeDriver(fake_device(seed=3), convention=None)
    m = _manager(make_manager, drv)
    s = run_to_review(m, CreateSession(device="sim:?fake=ro", poses=13, warmup_s=10))
    snap = s.snapshot()
    assert snap["review"]["writable"] is False
    assert s.result()["params"] == {}
    with pytest.raises(InvalidState):
        m.write(s.id, confirm=True)
    m.cancel(s.id)
    assert wait_state(s, "cancelled") == "cancelled"


def test_disconnect_during_warmup(make_manager, store):
    drv = FakeDriver(fake_device(seed=5), convention=ScaleBiasConvention(), unplug_at=5.0)
    m = _manager(make_manager, drv)
    s = m.create(CreateSession(device="sim:?fake=unplug", warmup_s=10, reconnect_s=0))
    assert wait_state(s, "failed") == "failed"
    err = s.snapshot()["error"]
    assert err["code"] == "device_disconnected"
    assert "warmup" in err["message"]
    assert store.get_session(s.id)["state"] == "failed"


def test_events_subscription_sees_snapshot_then_states(make_manager):
    import asyncio

    drv = FakeDriver(fake_device(seed=6), convention=ScaleBiasConvention())
    m = _manager(make_manager, drv)
    s = m.create(CreateSession(device="sim:?fake=ev", warmup_s=10))

    async def collect() -> list[dict]:
        out = []
        async for ev in s.events.subscribe():
            out.append(ev)
            if ev["type"] == "state" and ev["to"] == "collecting":
                m.cancel(s.id)
        return out

    events = asyncio.run(asyncio.wait_for(collect(), 30))
    assert events[0]["type"] == "snapshot" and "progress" in events[0]
    types = [e["type"] for e in events]
    assert "prompt" in types and "pose_accepted" in types
    assert events[-1]["type"] == "state" and events[-1]["to"] == "cancelled"
    assert all(e["session"] == s.id for e in events)


def test_cube6_plan_prompts_the_faces_in_order(make_manager):
    # a sensor without misalignment: face poses then determine it completely; the
    # operator holds each pose until prompted (a fixture), so a busy machine cannot
    # make it wander off to poses of its own
    dev = fake_device(seed=8, speed=40.0, warmup_s=20.0, hold_s=(5.0, 5.5), scripted=False)
    drv = FakeDriver(dev, convention=ScaleBiasConvention())
    m = _manager(make_manager, drv)
    s = run_to_review(m, CreateSession(device="sim:?fake=cube", warmup_s=15, plan="cube6"))
    snap = s.snapshot()
    assert snap["plan"] == "cube6" and snap["progress"]["poses_done"] == 6
    targets = [tuple(e["target"]) for e in s.events.history("prompt") if e["target"]]
    faces = [(0, 0, 1), (0, 0, -1), (1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0)]
    order = [faces.index(t) for t in dict.fromkeys(targets)]  # first time each was prompted
    assert order == list(range(6))
    # every face has an accepted pose within the plan's tolerance
    dirs = np.array([p["gravity"] for p in snap["poses"]])
    assert (np.degrees(np.arccos(np.clip(np.array(faces) @ dirs.T, -1, 1))).min(axis=1) < 30).all()
    rec = s.result()
    # face poses cannot see misalignment: the plan's model is scale + bias
    assert rec["target"]["accel_model"] == "scale_bias"
    assert rec["accelerometer"]["misalignment"] == [0.0, 0.0, 0.0]
    m.write(s.id, confirm=True)
    assert wait_state(s, "done") == "done"
    intr = dev.intrinsics
    for i, a in enumerate("XYZ"):
        assert drv.params[f"ACC_SCALE_{a}"] == pytest.approx(intr.acc_scale[i], abs=5e-4)
        assert drv.params[f"ACC_OFF_{a}"] == pytest.approx(-intr.acc_bias[i], abs=5e-3)


def test_device_restart_mid_session_fails_clearly(make_manager):
    drv = FakeDriver(fake_device(seed=9), convention=ScaleBiasConvention(), reboot_at=30.0)
    m = _manager(make_manager, drv)
    s = m.create(CreateSession(device="sim:?fake=reboot", warmup_s=10))
    assert wait_state(s, "failed") == "failed"
    snap = s.snapshot()
    assert snap["error"]["code"] == "device_rebooted"
    assert "collecting" in snap["error"]["message"]
    # what was recorded before the restart is intact and monotonic
    from station.recordings import load_recording

    rec = load_recording(snap["recording"]["path"])
    assert len(rec) == snap["recording"]["samples"] and rec.t[-1] < 30.0
