"""Coverage and next-best-pose math (station.calibration.coverage) and the guide."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.simulated.physics import accel_matrix
from station.calibration import coverage as cov
from station.sessions.guidance import Guide, describe_direction
from station.sessions.plans import load_plan

G = 9.80665


def _residual(theta: np.ndarray, a_raw: np.ndarray) -> np.ndarray:
    m = accel_matrix(theta[:3], theta[3:6])
    return np.linalg.norm((a_raw + theta[6:]) @ m.T, axis=1) - G


@given(st.integers(0, 10_000))
@settings(max_examples=25, deadline=None)
def test_jacobian_matches_finite_differences(seed):
    rng = np.random.default_rng(seed)
    mis, scale, bias = rng.normal(0, 0.02, 3), 1 + rng.normal(0, 0.05, 3), rng.normal(0, 0.3, 3)
    u = rng.normal(size=(6, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    a_raw = np.linalg.solve(accel_matrix(mis, scale), (G * u).T).T - bias
    theta = np.concatenate([mis, scale, bias])
    jac = cov.accel_jacobian(u, mis, scale, gravity=G)
    h = 1e-6
    num = np.column_stack(
        [
            (_residual(theta + d, a_raw) - _residual(theta - d, a_raw)) / (2 * h)
            for d in np.eye(9) * h
        ]
    )
    np.testing.assert_allclose(jac, num, atol=1e-6)


def test_coverage_score_rewards_spread_poses():
    sphere = cov.fibonacci_sphere(24)
    assert cov.coverage(sphere).score > 0.95
    assert cov.coverage(sphere[:8]).score == 0.0  # fewer poses than parameters
    # all poses in one plane (z = 0): misalignments with z are unobservable
    phi = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    planar = np.column_stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)])
    planar_cov = cov.coverage(planar)
    assert planar_cov.score < 0.05
    # the worst parameter then involves z
    assert planar_cov.worst_parameter.endswith(("a_zy", "a_zx", "s_z", "b_z"))
    # one hemisphere only is worse than the whole sphere
    half = sphere[sphere[:, 2] > 0]
    assert cov.coverage(half).score < cov.coverage(sphere[: len(half) * 2]).score


def test_next_best_direction_goes_where_no_pose_is():
    # poses on the upper hemisphere only: the next pose must point down
    rng = np.random.default_rng(1)
    up = rng.normal(size=(12, 3))
    up[:, 2] = np.abs(up[:, 2]) + 0.3
    up /= np.linalg.norm(up, axis=1, keepdims=True)
    nxt = cov.next_best_direction(up, current=up[-1])
    assert nxt[2] < 0.0
    assert np.degrees(np.arccos(np.clip(up @ nxt, -1, 1))).min() >= 20.0
    # and it helps the worst parameter more than any other well-separated candidate
    worst_after = cov.coverage(np.vstack([up, nxt])).normalised_std.max()
    grid = cov.fibonacci_sphere(300)
    far = np.degrees(np.arccos(np.clip(grid @ up.T, -1, 1))).min(axis=1) >= 25.0
    others = [cov.coverage(np.vstack([up, c])).normalised_std.max() for c in grid[far]]
    assert worst_after <= min(others) * 1.06


def test_next_best_direction_leaves_a_plane():
    phi = np.linspace(0, 2 * np.pi, 10, endpoint=False)
    planar = np.column_stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)])
    nxt = cov.next_best_direction(planar, current=planar[-1])
    assert abs(nxt[2]) > 0.4


def test_greedy_guidance_builds_a_well_conditioned_design():
    poses = [np.array([0.0, 0.0, 1.0])]
    for _ in range(13):
        poses.append(cov.next_best_direction(np.array(poses), current=poses[-1]))
    dirs = np.array(poses)
    assert cov.coverage(dirs).score > 0.8
    # every pose respects the separation
    ang = np.degrees(np.arccos(np.clip(dirs @ dirs.T, -1, 1)))
    assert ang[~np.eye(len(dirs), dtype=bool)].min() >= 20.0


def test_fixed_plan_prompts_targets_in_order():
    plan = load_plan("cube6")
    guide = Guide(plan)
    first = guide.next_target(np.empty((0, 3)), None)
    np.testing.assert_allclose(first, plan.targets[0])
    # a pose near +Z covers the first target: the next is -Z
    done = np.array([[0.05, 0.0, 0.999]])
    np.testing.assert_allclose(guide.next_target(done, done[-1]), plan.targets[1])
    assert guide.poses_done(done) == 1
    assert not guide.complete(done)
    assert guide.complete(plan.targets + 0.01)
    assert guide.next_target(plan.targets, plan.targets[-1]) is None


@pytest.mark.parametrize(
    ("u", "words"),
    [
        ([0, 0, 1], "its +Z axis points up"),
        ([0, -1, 0], "its -Y axis points up"),
        ([0.5, 0, 0.866], "its +Z axis points up, tilted 30° toward +X"),
    ],
)
def test_prompt_words(u, words):
    assert describe_direction(np.array(u, float)) == words
