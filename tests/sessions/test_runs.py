"""Fixture runs without HTTP: the quaternion convention, the shared sequencer's gating
(expect, at-pose), slot rotations from plans and requests, and a run in which one slot
fails at connect while the others go on."""

from __future__ import annotations

import math
import time
import uuid

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drivers.simulated.fixture import find_fixture, release_fixture
from station.sessions.errors import BadRequest, InvalidState
from station.sessions.plans import Plan
from station.sessions.quaternions import (
    matrix_to_quat,
    parse_rotation,
    quat_to_matrix,
    rotation_between,
)
from station.sessions.runs import CreateRun, RunManager, fixture_layout, slot_rotations
from station.sessions.sequencer import PoseSequencer
from station.sessions.stream import StillRun


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


# ------------------------------------------------------------------ quaternions
def test_quaternions_are_scalar_first_hamilton_active() -> None:
    # 90° about z takes x to y: [cos 45°, 0, 0, sin 45°]
    q = [math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)]
    assert np.allclose(quat_to_matrix(q) @ [1, 0, 0], [0, 1, 0])
    rng = np.random.default_rng(3)
    for rot in Rotation.random(20, random_state=rng):
        m = rot.as_matrix()
        q = matrix_to_quat(m)
        assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
        assert np.allclose(quat_to_matrix(q), m, atol=1e-12)
        x, y, z, w = rot.as_quat()  # scipy is scalar-last: the same rotation
        assert np.allclose(np.abs(q), np.abs([w, x, y, z]), atol=1e-12)


def test_rotation_between_turns_the_fixture_from_now_to_target() -> None:
    rng = np.random.default_rng(5)
    for _ in range(50):
        now, target = _unit(rng.normal(size=3)), _unit(rng.normal(size=3))
        rot = rotation_between(now, target)
        r = quat_to_matrix(rot["quaternion"])
        # the fixture turns by R in its own frame: gravity seen from it turns by R^T
        assert np.allclose(r.T @ now, target, atol=1e-7)
        assert np.allclose(r @ target, now, atol=1e-7)
        assert abs(rot["angle_deg"] - np.degrees(np.arccos(np.clip(now @ target, -1, 1)))) < 1e-5
        assert abs(np.asarray(rot["axis"]) @ now) < 1.0  # axis ⟂ plane of both: shortest turn
        assert abs(np.asarray(rot["axis"]) @ np.cross(target, now)) >= 0
    # half-turn and no turn are decided without rounding noise
    flip = rotation_between([0, 0, 1], [0, 0, -1])
    assert flip["angle_deg"] == pytest.approx(180) and np.allclose(flip["axis"], [1, 0, 0])
    none = rotation_between([0, 1, 0], [0, 1, 0])
    assert none["angle_deg"] == 0 and none["quaternion"] == [1, 0, 0, 0]


def test_slot_rotations_come_from_the_request_or_the_plan() -> None:
    layout = fixture_layout("fixture8", None)
    rots = slot_rotations(3, None, layout, "fixture8")
    assert np.allclose(rots[1] @ [0, 0, 1], [0, 0, -1])  # slot 2: upside down
    asked = slot_rotations(2, [[0, 0, 0, 1], np.eye(3).tolist()], layout, "fixture8")
    assert np.allclose(asked[0] @ [1, 0, 0], [-1, 0, 0]) and np.allclose(asked[1], np.eye(3))
    framed = slot_rotations(1, [[1, 0, 0, 0]], {"frame": [0, 0, 0, 1]}, "p")
    assert np.allclose(framed[0] @ [1, 0, 0], [-1, 0, 0])
    assert np.allclose(slot_rotations(2, None, {}, "default")[1], np.eye(3))
    with pytest.raises(BadRequest, match="8 fixture slots"):
        slot_rotations(9, None, layout, "fixture8")
    with pytest.raises(BadRequest, match="one rotation per device"):
        slot_rotations(2, [[1, 0, 0, 0]], layout, "fixture8")
    for bad in ([0, 0, 0, 0], [[1, 0, 0], [0, 1, 0], [0, 0, -1]], "up", [1, 2]):
        with pytest.raises(BadRequest, match="must be a rotation"):
            parse_rotation(bad, "slots[0]")


# ------------------------------------------------------------------ sequencer
class _Ear:
    def __init__(self) -> None:
        self.accepted: list[dict] = []
        self.rejected: list[str] = []
        self.prompts: list = []

    def on_pose_accepted(self, pose, runs) -> None:
        self.accepted.append(pose)

    def on_pose_rejected(self, reason, text) -> None:
        self.rejected.append(reason)

    def on_prompt(self, text, target) -> None:
        self.prompts.append(target)


def _still(g, t0=0.0, dur=4.0) -> StillRun:
    run = StillRun(t0, t0 + dur, n=100)
    run.sum_a = np.asarray(g, float) * 100
    return run


def test_sequencer_waits_for_every_expected_slot_then_gates_on_at_pose() -> None:
    seq = PoseSequencer(Plan(poses=6, hold_s=3.0))
    ear = _Ear()
    seq.listen("run", ear)
    seq.expect(["a", "b", "c"])
    seq.join("a", _Ear(), "a/0")
    seq.warm_done("a/0", [0, 0, 1], (0.0, 5.0))
    assert not seq.collecting  # b and c have not even connected
    flip = np.diag([1.0, -1.0, -1.0])  # slot b is mounted upside down
    seq.join("b", _Ear(), "b/0", flip)
    seq.warm_done("b/0", [0, 0, -1], (0.0, 5.0))
    assert not seq.collecting
    seq.leave("c")  # c failed before connecting: it no longer holds the run up
    assert seq.collecting and len(ear.accepted) == 1 and ear.prompts[-1] is not None
    assert np.allclose(seq.prompt_from, [0, 0, 1])
    rot = seq.prompt_rotation(ear.prompts[-1])
    assert np.allclose(quat_to_matrix(rot["quaternion"]).T @ [0, 0, 1], ear.prompts[-1])
    seq.gated = True
    g = _unit([1, 0, 0.2])
    seq.offer("a/0", _still(g, 10))
    seq.offer("b/0", _still(flip.T @ g, 10))
    assert len(ear.accepted) == 1  # still long enough, but the robot has not said "at pose"
    seq.moved_early("a/0", 2.0)
    assert ear.rejected == []  # on its way: no "moved too early"
    seq.arm()
    assert len(ear.accepted) == 2 and np.allclose(ear.accepted[-1]["gravity"], g, atol=1e-6)
    # one decision per at-pose: the next still runs wait for the next one
    seq.offer("a/0", _still([0, 1, 0], 20))
    seq.offer("b/0", _still(flip.T @ np.array([0, 1.0, 0]), 20))
    assert len(ear.accepted) == 2
    seq.arm()
    assert len(ear.accepted) == 3
    # the slots disagree (one of them is not mounted as the plan says): rejected
    seq.offer("a/0", _still([0, 0, -1], 30))
    seq.offer("b/0", _still([0, 0, -1], 30))
    seq.arm()
    assert ear.rejected == ["disagree"] and len(ear.accepted) == 3


# ------------------------------------------------------------------ a run
@pytest.mark.slow
def test_a_slot_failing_at_connect_does_not_hold_up_the_others(make_manager) -> None:
    name = f"fx-{uuid.uuid4().hex[:8]}"
    try:
        runs = RunManager(make_manager())
        fast = f"&speed=20&rate=100&fixture={name}"
        run = runs.create(
            CreateRun(
                devices=[
                    f"sim:?seed=1{fast}",
                    "mavlink:tcp:127.0.0.1:9?timeout=1",  # nothing listens: fails connecting
                    f"sim:?seed=3{fast}&mount=0,1,0,0",
                ],
                slots=[[1, 0, 0, 0], [1, 0, 0, 0], [0, 1, 0, 0]],
                poses=12,
                warmup_s=5,
            )
        )
        assert run.wait_done(0.1) is False
        end = time.monotonic() + 120
        while run.state not in ("review", "done") and time.monotonic() < end:
            time.sleep(0.05)
        snap = run.snapshot()
        assert snap["state"] == "review", snap
        assert [s["state"] for s in snap["slots"]] == ["review", "failed", "review"]
        assert snap["slots"][1]["error"]["code"] == "device_not_found"
        with pytest.raises(InvalidState):
            run.finish()
        out = run.write(force=True, wait_s=1)
        assert [e["action"] for e in out] == ["writing", "skipped", "writing"]
        assert run.wait_done(60)
        assert run.snapshot()["summary"]["verified"] == 2
        assert find_fixture(name).moves >= 9  # the fixture followed the prompts
    finally:
        release_fixture(name)
