"""Guidance figures: how many poses the guide needs, and how far the operator turns.

Run with ``.venv/bin/python benchmarks/bench_guidance.py`` (about a minute).

Reference: the worst prior-normalised accelerometer 1σ that 24 poses evenly
spread over the sphere give (Fibonacci lattice, 300 samples per pose, 0.01 m/s²
noise). For every way of choosing poses, the number of poses until the worst 1σ
is at least as good as that reference (the first pose is the warm-up, level):

* random directions (median over seeds);
* fixed designs, cycled when more poses are needed: the icosahedron (vertex
  at level; D- and G-optimal for this model, Ye & Su 2015), the box's faces
  + edges (box18, nearest open first), faces + edges + corners (box26), and
  the Fibonacci lattice of n points for every n;
* the guide: over the sphere (information only), and among the named box
  poses weighing information against the turn (the ``guided`` plan's rule).

Also the worst 1σ at each count against the best fixed design of that count,
and the mean turn per pose. Ends with one JSON line.
"""

from __future__ import annotations

import json
import time

import numpy as np

from station.calibration import coverage as cov
from station.sessions.guidance import Guide
from station.sessions.plans import Plan, box_poses, load_plan

LEVEL = np.array([0.0, 0.0, -1.0])  # the warm-up pose: the box level
SAMPLES, NOISE = 300.0, 0.01
MAX_N = 40


def worst(dirs: np.ndarray) -> float:
    return float(cov.coverage(dirs, SAMPLES, NOISE).normalised_std.max())


def needed(seq: np.ndarray, target: float) -> int | None:
    for n in range(9, len(seq) + 1):
        if worst(seq[:n]) <= target:
            return n
    return None


def icosahedron() -> np.ndarray:
    """12 vertices, rotated so that one is at level."""
    p = (1 + 5**0.5) / 2
    v = []
    for a in (-1, 1):
        for b in (-p, p):
            v += [(0, a, b), (a, b, 0), (b, 0, a)]
    v = np.array(v, float)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    z = v[np.argmax(-v[:, 2])]  # the vertex to put at level
    axis = np.cross(z, LEVEL)
    s, c = np.linalg.norm(axis), float(z @ LEVEL)
    k = axis / s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    rot = np.eye(3) + s * kx + (1 - c) * kx @ kx
    v = v @ rot.T
    # the level vertex first, then by nearest neighbour (a fixed tour)
    return _nearest_tour(v)


def _nearest_tour(v: np.ndarray) -> np.ndarray:
    order = [int(np.argmin(cov.angle_deg(v, LEVEL)[:, 0]))]
    left = set(range(len(v))) - set(order)
    while left:
        rest = sorted(left)
        ang = cov.angle_deg(v[rest], v[order[-1]])[:, 0]
        nxt = rest[int(np.argmin(np.round(ang, 6)))]
        order.append(nxt)
        left.remove(nxt)
    return v[order]


def cycled(v: np.ndarray, n: int = MAX_N) -> np.ndarray:
    return np.vstack([v] * (n // len(v) + 1))[:n]


def guide_sequence(plan: Plan, n: int = MAX_N) -> np.ndarray:
    guide = Guide(plan)
    guide.samples_per_pose, guide.noise_std = SAMPLES, NOISE
    seq = LEVEL[None, :].copy()
    for _ in range(n - 1):
        nxt = guide.next_target(seq, seq[-1])
        seq = np.vstack([seq, nxt])
    return seq


def turns(seq: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", seq[1:], seq[:-1]), -1, 1)))


def main() -> None:
    t0 = time.perf_counter()
    target = worst(cov.fibonacci_sphere(24))
    rand = []
    for seed in range(25):
        r = np.random.default_rng(seed).normal(size=(80, 3))
        r /= np.linalg.norm(r, axis=1, keepdims=True)
        r[0] = LEVEL
        rand.append(needed(r, target) or 80)
    random_median = float(np.median(rand))

    named = box_poses(("faces", "edges", "corners"))
    nat = np.array([t.gravity for t in named])
    fixed = {
        "icosahedron": cycled(icosahedron()),
        "faces+edges": cycled(_nearest_tour(nat[:18])),
        "faces+edges+corners": cycled(_nearest_tour(nat)),
    }
    fixed_needed = {k: needed(v, target) for k, v in fixed.items()}
    fib_needed = next(n for n in range(9, 80) if worst(cov.fibonacci_sphere(n)) <= target)
    fixed_needed["fibonacci(n)"] = fib_needed
    best_fixed = min(v for v in fixed_needed.values() if v is not None)

    sphere_plan = Plan(name="sphere", poses=24)
    named_plan = load_plan("guided")
    # the guided plan's rule with the reference's prior-normalised criterion
    named_plan_ref = Plan(
        name="named", poses=24, candidates=named_plan.candidates,
        turn_rate_deg_s=named_plan.turn_rate_deg_s, min_separation_deg=20.0,
    )  # fmt: skip
    named_info_only = Plan(name="named-info", poses=24, candidates=named_plan.candidates)
    guided = {
        "sphere": guide_sequence(sphere_plan),
        "named": guide_sequence(named_plan_ref),
        "named_information_only": guide_sequence(named_info_only),
    }
    guided_needed = {k: needed(v, target) for k, v in guided.items()}
    per_count = {}
    for n in range(12, 27):
        fixed_at_n = {k: worst(v[:n]) / target for k, v in fixed.items()}
        fixed_at_n["fibonacci(n)"] = worst(cov.fibonacci_sphere(n)) / target
        per_count[n] = {
            "best_fixed": round(min(fixed_at_n.values()), 3),
            "best_fixed_design": min(fixed_at_n, key=fixed_at_n.__getitem__),
            **{f"guided_{k}": round(worst(v[:n]) / target, 3) for k, v in guided.items()},
        }
    every_count = all(row["guided_named"] <= row["best_fixed"] + 1e-9 for row in per_count.values())
    turn = {}
    for k, v in {**guided, **fixed}.items():
        n = guided_needed.get(k) or fixed_needed.get(k) or 24
        turn[k] = round(float(turns(v[:n]).mean()), 1)

    print(f"reference worst normalised 1σ (24 spread poses): {target:.3e}")
    print(f"random poses needed (median of 25 seeds): {random_median:g}")
    for k, v in fixed_needed.items():
        print(f"fixed {k:24s} needs {v}")
    for k, v in guided_needed.items():
        print(f"guided {k:23s} needs {v}  ({v / random_median:.0%} of random)")
    print("worst 1σ / reference at each count (lower is better):")
    for n, row in per_count.items():
        print(f"  {n:2d}: {row}")
    print(
        "guided (named) at least as good as the best fixed design at every count 12-26:",
        every_count,
    )
    print("mean turn per pose until the reference, degrees:", turn)
    out = {
        "bench": "guidance",
        "reference_worst_std": target,
        "random_median": random_median,
        "fixed_needed": fixed_needed,
        "best_fixed_needed": best_fixed,
        "guided_needed": guided_needed,
        "guided_named_vs_random": round(guided_needed["named"] / random_median, 3),
        "guided_named_at_least_best_fixed_at_every_count_12_26": every_count,
        "per_count": per_count,
        "turn_deg_per_pose": turn,
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
