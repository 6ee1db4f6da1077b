"""Named box poses, plan format, the guide's tiles / orientation hints, the adaptive
stop and hold / warm-up sizing, and the guided design against fixed designs."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from station.calibration import coverage as cov
from station.sessions.errors import BadPlan
from station.sessions.guidance import Guide
from station.sessions.plans import Plan, box_poses, load_plan, nearest_named

LEVEL = np.array([0.0, 0.0, -1.0])


def test_box_poses_are_named_and_spread():
    poses = box_poses()
    assert len(poses) == 26
    assert len({p.id for p in poses}) == 26 and len({p.name for p in poses}) == 26
    g = np.array([p.gravity for p in poses])
    np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0)
    by_id = {p.id: np.array(p.gravity) for p in poses}
    # x forward, y right, z down: level reads -z up, "left side down" has +y up
    np.testing.assert_allclose(by_id["face-bottom"], [0, 0, -1])
    np.testing.assert_allclose(by_id["face-left"], [0, 1, 0])
    np.testing.assert_allclose(by_id["face-front"], [-1, 0, 0])
    kinds = [p.kind for p in poses]
    assert kinds.count("face") == 6 and kinds.count("edge") == 12 and kinds.count("corner") == 8
    # an edge is 45° from its two faces, a corner 54.7° from three
    ang = cov.angle_deg(g, g)
    assert np.isclose(np.sort(ang[6, :6])[:2], 45.0).all()
    assert np.isclose(np.sort(ang[18, :6])[:3], np.degrees(np.arccos(1 / np.sqrt(3)))).all()
    assert "45°" in poses[6].name and "edge" in poses[6].name
    near, off = nearest_named(np.array([0.1, 0.0, -1.0]))
    assert near.id == "face-bottom" and 5.0 < off < 6.5


def test_shipped_named_plans_load():
    box18 = load_plan("box18")
    assert not box18.guided and box18.targets.shape == (18, 3) and box18.order == "nearest"
    assert [t.id for t in box18.target_info][:2] == ["face-bottom", "face-left"]
    guided = load_plan("guided")
    assert guided.guided and guided.adaptive and len(guided.candidates) == 26
    assert set(guided.target_std) == {"misalignment", "scale", "bias", "gyro_bias"}
    tiles = guided.as_dict()["tiles"]
    assert len(tiles) == 26 and tiles[0]["name"] == "level (bottom down)"
    # an old plan of bare targets gets names from the nearest box pose
    cube = load_plan("cube6")
    assert cube.target_info[0].name == "upside down (top down)"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('pose_sets = ["faces", "spheres"]', "unknown pose set"),
        ('order = "random"', "order"),
        ("[[target]]\nid='a'\ngravity=[0,0,1]\n[[target]]\nid='a'\ngravity=[1,0,0]", "unique"),
        ("[[target]]\ngravity=[0,0,0]", "non-zero"),
        ('pose_sets = ["faces"]\ntargets = [[0,0,1]]', "not both"),
        ('order = "guided"\ntargets = [[0,0,1]]', "guided"),
        ("target_std = {accuracy = 1}", "target_std"),
        ("target_std = {bias = -1}", "bias"),
    ],
)
def test_bad_named_plans_are_refused(tmp_path, text, message):
    (tmp_path / "bad.toml").write_text(text)
    with pytest.raises(BadPlan, match=message):
        load_plan("bad", tmp_path)


def test_custom_targets_keep_their_tolerance(tmp_path):
    (tmp_path / "jig.toml").write_text(
        'pose_sets = ["faces"]\ntarget_tolerance_deg = 20\n'
        '[[target]]\nid = "jig-a"\nname = "on the jig, cable up"\n'
        "gravity = [0.5, 0, -0.866]\ntolerance_deg = 5\n"
    )
    plan = load_plan("jig", tmp_path)
    guide = Guide(plan)
    assert plan.targets.shape == (7, 3) and plan.target_info[-1].tolerance_deg == 5
    jig = np.array(plan.target_info[-1].gravity)
    rot = np.array([np.sin(np.radians(8)), 0, 0])  # 8° off the jig target: outside its 5°
    off = jig + np.cross(rot, jig)
    assert not guide.covered_targets(off[None])[-1]
    assert guide.covered_targets(jig[None])[-1]
    assert guide.prompt(jig, 3) == (
        "Pose 4 of 7: on the jig, cable up (within 5°), then hold it still"
    )


def test_tiles_and_wrong_orientation_hint():
    plan = load_plan("box18")
    guide = Guide(plan)
    done = np.array([LEVEL])
    target = guide.next_target(done, LEVEL)
    # nearest open target from level: an edge 45° away, not the opposite face
    assert np.degrees(np.arccos(target @ LEVEL)) == pytest.approx(45.0)
    tiles = guide.tiles(done, target)
    states = {t["id"]: t["state"] for t in tiles}
    assert states["face-bottom"] == "done"
    assert sum(s == "current" for s in states.values()) == 1
    assert sum(s == "todo" for s in states.values()) == 16
    # still, but 30° from the prompted pose: says so, and which tile it is near
    hint = guide.orientation_hint(LEVEL, target)
    assert not hint["on_target"] and hint["angle_off_deg"] == pytest.approx(45.0, abs=0.1)
    assert hint["nearest"]["id"] == "face-bottom" and hint["nearest"]["angle_deg"] == 0.0
    assert "Wrong orientation" in hint["text"] and "turn until the tile lights" in hint["text"]
    close = target + np.array([0.05, 0.0, 0.0])
    close /= np.linalg.norm(close)
    ok = guide.orientation_hint(close, target)
    assert ok["on_target"] and "hold still" in ok["text"]


def _perturbed(a: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return a + rng.normal(size=a.shape) * 1e-12


def test_named_guide_is_deterministic_under_rounding():
    rng = np.random.default_rng(3)
    guide = Guide(load_plan("guided"))
    seq = LEVEL[None, :].copy()
    for _ in range(16):
        nxt = guide.next_target(seq, seq[-1])
        again = guide.next_target(_perturbed(seq, rng), _perturbed(seq[-1], rng))
        np.testing.assert_array_equal(nxt, again)
        assert guide.named_target(nxt) is not None  # a pose with a name
        # the operator misses by a few degrees: still a deterministic choice
        miss = nxt + rng.normal(size=3) * 0.05
        seq = np.vstack([seq, miss / np.linalg.norm(miss)])


def _worst(dirs: np.ndarray) -> float:
    return float(cov.coverage(dirs).normalised_std.max())


def _icosahedron() -> np.ndarray:
    p = (1 + 5**0.5) / 2
    v = np.array(
        [c for a in (-1, 1) for b in (-p, p) for c in ((0, a, b), (a, b, 0), (b, 0, a))], float
    )
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_guided_beats_fixed_and_random_designs():
    """The named guide (turn-weighted) reaches the worst 1σ of 24 spread poses in no
    more poses than the best fixed design and <= 60 % of random poses, and is at least
    as good as the icosahedron at 12 and faces+edges at 18 (Ye & Su 2015: the
    icosahedron is D- and G-optimal for this model)."""
    ref = _worst(cov.fibonacci_sphere(24))
    named = load_plan("guided").candidates
    guide = Guide(Plan(name="t", poses=24, candidates=named, turn_rate_deg_s=90.0))
    seq = LEVEL[None, :].copy()
    for _ in range(25):
        seq = np.vstack([seq, guide.next_target(seq, seq[-1])])
    need = next(n for n in range(9, 27) if _worst(seq[:n]) <= ref)
    rand = []
    for seed in range(15):
        r = np.random.default_rng(seed).normal(size=(80, 3))
        r[0] = LEVEL
        rand.append(next(n for n in range(9, 81) if _worst(r[:n]) <= ref))
    assert need <= 0.6 * np.median(rand)
    ico = _icosahedron()
    fib_need = next(n for n in range(9, 60) if _worst(cov.fibonacci_sphere(n)) <= ref)
    ico_need = next(n for n in range(9, 60) if _worst(np.vstack([ico] * 5)[:n]) <= ref)
    assert need <= min(fib_need, ico_need)
    # at least as good as every fixed design of the same count, from the fit's minimum (12)
    box = np.array([t.gravity for t in named])
    fixed = {12: [ico], 18: [box[:18]], 24: [np.vstack([ico, ico])], 26: [box]}
    for n in range(12, 27):
        designs = [cov.fibonacci_sphere(n), *fixed.get(n, [])]
        assert _worst(seq[:n]) <= min(_worst(d) for d in designs), n
    turns = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", seq[1:], seq[:-1]), -1, 1)))
    assert turns[: need - 1].mean() < 80.0  # shorter turns than information alone (~90°)


def test_predicted_std_matches_monte_carlo():
    """The predicted 1σ is what repeated norm-residual fits of noisy poses scatter by."""
    rng = np.random.default_rng(5)
    dirs = cov.fibonacci_sphere(14)
    n, sigma = 50.0, 0.02
    pred = cov.predicted_std(dirs, n, sigma)
    jac = cov.accel_jacobian(dirs)
    # linearised fit at the truth (theta = nominal): theta_hat = (J^T J)^-1 J^T e
    e = rng.normal(size=(4000, len(dirs))) * sigma / np.sqrt(n)
    est = e @ np.linalg.pinv(jac).T
    np.testing.assert_allclose(est.std(axis=0), pred, rtol=0.08)
    groups = cov.group_std(pred)
    assert set(groups) == {"misalignment", "scale", "bias"}
    assert groups["bias"] == pytest.approx(pred[6:].max())


def test_adaptive_stop_follows_the_predicted_std():
    plan = load_plan("guided")
    guide = Guide(plan)
    guide.noise_std, guide.samples_per_pose = 0.01, 600.0
    seq = LEVEL[None, :].copy()
    ratios = []
    to_go = guide.poses_to_go(seq, LEVEL)
    while not guide.complete(seq):
        u = guide.uncertainty(seq)
        ratios.append(u["ratio"])
        assert not u["reached"]
        seq = np.vstack([seq, guide.next_target(seq, seq[-1])])
        assert len(seq) <= plan.pose_limit
    assert len(seq) - 1 == to_go  # the playing-ahead estimate is what happens
    assert len(seq) >= guide.min_poses
    assert all(b <= a * (1 + 1e-9) for a, b in itertools.pairwise(ratios))
    u = guide.uncertainty(seq)
    assert u["reached"] and u["ratio"] <= 1.0
    # more noise: more poses
    noisy = Guide(plan)
    noisy.noise_std, noisy.samples_per_pose = 0.02, 600.0
    assert noisy.poses_to_go(LEVEL[None], LEVEL) > to_go


def test_hold_and_warmup_follow_the_noise():
    target = {"misalignment": 5e-5, "scale": 3e-5, "bias": 2.1e-4}
    h1 = cov.hold_time_needed(12, 0.01, 100.0, target, hold_max_s=100)
    h2 = cov.hold_time_needed(12, 0.02, 100.0, target, hold_max_s=100)
    assert h2 == pytest.approx(4 * h1, rel=1e-3)  # variance ∝ noise² / samples
    # the held samples then reach the target with that many spread poses
    std = cov.predicted_std(cov.fibonacci_sphere(12), h1 * 100.0, 0.01)
    assert cov.target_ratio(std, target) == pytest.approx(1.0, rel=1e-3)
    assert cov.hold_time_needed(12, 1e-4, 100.0, target) == cov.MIN_HOLD_S
    assert cov.warmup_time_needed(100.0) == 5.0
    w_quiet = cov.warmup_time_needed(100.0, gyro_noise_std=0.002, target_gyro_bias_std=1e-4)
    w_noisy = cov.warmup_time_needed(100.0, gyro_noise_std=0.004, target_gyro_bias_std=1e-4)
    assert w_quiet == 5.0  # 400 samples = 4 s: the 5 s minimum
    assert w_noisy == pytest.approx(16.0) and w_noisy > w_quiet
    guide = Guide(load_plan("guided"))
    assert guide.hold_needed(100.0) >= load_plan("guided").hold_min_s
    assert Guide(load_plan("default")).hold_needed(100.0) == 3.0
    with pytest.raises(ValueError):
        cov.hold_time_needed(5, 0.01, 100.0, target)
