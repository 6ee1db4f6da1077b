"""The pose sequence stops deciding once the poses are enough: a late, large batch of a
loaded station (many still runs in one read) must not add poses past the plan's count,
and a pose's whole still interval counts for the adaptive stop once it ends."""

from __future__ import annotations

import numpy as np

from station.calibration.coverage import fibonacci_sphere
from station.sessions.plans import Plan
from station.sessions.sequencer import PoseSequencer
from station.sessions.stream import StillRun


class Ear:
    def __init__(self) -> None:
        self.accepted: list[dict] = []
        self.prompts: list = []

    def on_pose_accepted(self, pose, runs) -> None:
        self.accepted.append(pose)

    def on_pose_rejected(self, reason, text) -> None:
        pass

    def on_prompt(self, text, target) -> None:
        self.prompts.append((text, target))


def _run(g: np.ndarray, n: int = 400, t0: float = 0.0) -> StillRun:
    run = StillRun(t0, t0 + n / 100.0, n=n, lead=99)
    run.sum_a = np.asarray(g, float) * 9.8 * n
    return run


def _sequencer(plan: Plan) -> tuple[PoseSequencer, Ear]:
    seq, ear = PoseSequencer(plan), Ear()
    seq.join("s", ear, "s/0")
    seq.warm_done("s/0", np.array([0.0, 0.0, -1.0]), (0.0, 5.0), samples=500.0)
    return seq, ear


def test_no_pose_is_decided_after_the_count_is_reached():
    seq, ear = _sequencer(Plan(name="t", poses=10, min_coverage=0.0, hold_s=2.0))
    for k, g in enumerate(fibonacci_sphere(30)):  # one big batch: 30 still runs in a row
        seq.offer("s/0", _run(g, t0=10.0 * k))
        seq.offer("s/0", None)
    assert len(ear.accepted) == 10 and seq.complete()
    assert ear.prompts[-1][1] is None and "All poses done" in ear.prompts[-1][0]


def test_a_poses_whole_interval_counts_for_the_adaptive_stop():
    plan = Plan(
        name="t", poses=12, hold_s=2.0, min_coverage=0.0, max_poses=40,
        target_std={"misalignment": 5e-5, "scale": 4e-5, "bias": 2.5e-4},
    )  # fmt: skip
    seq, ear = _sequencer(plan)
    seq.guide.noise_std = 0.01
    dirs = fibonacci_sphere(40)
    k = 0
    while not seq.complete() and k < 39:
        seq.offer("s/0", _run(dirs[k], n=201, t0=10.0 * k))  # accepted after 2 s
        k += 1
    short = len(ear.accepted)
    # again, each pose's still interval ending 10× longer than what was counted at acceptance
    seq2, ear2 = _sequencer(plan)
    seq2.guide.noise_std = 0.01
    k = 0
    while not seq2.complete() and k < 39:
        seq2.offer("s/0", _run(dirs[k], n=201, t0=10.0 * k))
        if not seq2.complete():
            seq2.pose_held("s/0", len(ear2.accepted) - 1, 2000)
        k += 1
    assert len(ear2.accepted) < short  # fewer poses: the intervals counted in full
    assert seq2.uncertainty()["reached"]
