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


def _natural26() -> np.ndarray:
    """Faces, edges and corners of a cube: many candidates tie by symmetry."""
    g = np.array(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1])).reshape(3, -1).T
    g = g[np.abs(g).sum(axis=1) > 0].astype(float)
    return g / np.linalg.norm(g, axis=1, keepdims=True)


@pytest.mark.parametrize("turn_rate", [None, 90.0])
def test_choice_does_not_flip_with_rounding(turn_rate):
    """Perturbing every input by ~1e-12 never changes the choice (many situations,
    symmetric ones included, where only a tie-break separates the candidates)."""
    rng = np.random.default_rng(7)
    nat = _natural26()
    grid = cov.fibonacci_sphere(300)
    checked = 0
    for trial in range(160):
        m = int(rng.integers(0, 16))
        if trial % 2:  # poses exactly on faces/edges/corners: symmetric ties
            dirs = nat[rng.choice(len(nat), size=m, replace=False)]
            cands = nat
        else:
            dirs = rng.normal(size=(m, 3))
            dirs /= np.linalg.norm(dirs, axis=1, keepdims=True) if m else 1.0
            cands = grid
        current = dirs[-1] if m else np.array([0.0, 0.0, 1.0])
        kwargs = dict(min_separation_deg=20.0, turn_rate_deg_s=turn_rate)
        base = cov.choose_next(dirs, cands, current=current, **kwargs)
        for _ in range(3):
            eps = rng.normal(size=dirs.shape) * 1e-12
            got = cov.choose_next(
                dirs + eps,
                cands + rng.normal(size=cands.shape) * 1e-12,
                current=current + rng.normal(size=3) * 1e-12,
                noise_std=0.01 * (1 + 1e-12 * rng.normal()),
                **kwargs,
            )
            assert got == base, (trial, m, base, got)
        checked += base is not None
    assert checked > 100


def test_ties_go_to_the_lowest_index():
    # from +Z every face and edge neighbour is equivalent by symmetry: the lowest index wins,
    # whatever order the candidates come in
    nat = _natural26()
    first = cov.choose_next(np.array([[0.0, 0.0, 1.0]]), nat)
    rev = cov.choose_next(np.array([[0.0, 0.0, 1.0]]), nat[::-1])
    assert first is not None and rev is not None
    a, b = nat[first], nat[::-1][rev]
    # the same kind of pose (same angle from +Z), each the lowest index of its order
    assert abs(a[2] - b[2]) < 1e-9
    assert cov.pick_deterministic(np.array([1.0, 1.0 + 1e-13, 0.5 + 1e-3, 0.5])) == 3
    assert cov.pick_deterministic(np.array([0.5 + 1e-13, 0.5, 2.0])) == 0
    assert cov.pick_deterministic(np.array([1.0, 1.0]), np.array([3.0, 2.0])) == 1


def test_planned_choice_does_not_flip_with_rounding():
    """The same with the first poses planned as a set (plan_design's exchanges)."""
    rng = np.random.default_rng(11)
    nat = _natural26()
    for _ in range(40):
        m = int(rng.integers(1, 13))
        dirs = nat[rng.choice(len(nat), size=m, replace=False)]
        if m > 3 and rng.random() < 0.5:  # an operator who missed a planned pose
            dirs[-1] = dirs[-1] + rng.normal(size=3) * 0.2
        kwargs = dict(horizon=14, turn_rate_deg_s=90.0)
        base = cov.choose_next(dirs, nat, **kwargs)
        got = cov.choose_next(
            dirs + rng.normal(size=dirs.shape) * 1e-12,
            nat + rng.normal(size=nat.shape) * 1e-12,
            **kwargs,
        )
        assert got == base
    plan = cov.plan_design(nat[:1], nat, 14)
    assert len(set(plan.tolist())) == 13 and 0 not in plan
