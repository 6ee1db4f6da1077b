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
and the mean turn per pose.

With ``--sessions`` also whole sessions on ``sim:?operator=human`` (the
human-like operator of drivers/simulated/operator.py: ~1 s to react, turns at
<= 90°/s peak, holds until accepted) to review, at ``--speed`` (device clock /
wall clock; 1 = real time): the guided plan (holds sized by
``Guide.hold_needed`` for its target_std, the adaptive stop of ``Guide.complete``)
against box18 (faces + edges), cube6 (six faces) and today's default (24 poses
over the sphere, 30 s warm-up). Per plan: device seconds to review, poses, time
per pose split into reaction / turn / station (stillness seen + hold), and the
accelerometer 1σ and true error of the fit. Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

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


def session_figures(plan: str, speed: float, rate: float, warmup_s: float, plans_dir: Path) -> dict:
    """One session by the human model to review; timings from the operator's log."""
    from station.sessions import CreateSession, SessionManager

    with tempfile.TemporaryDirectory() as d:
        settings = SimpleNamespace(data_dir=Path(d), gravity=9.80665, station_id="bench")
        m = SessionManager(settings, None, {}, plans_dir=plans_dir)
        device = f"sim:?operator=human&speed={speed:g}&seed=3&rate={rate:g}"
        t0 = time.monotonic()
        s = m.create(CreateSession(device=device, plan=plan, warmup_s=warmup_s))
        s.wait_for({"review", "failed"}, 600)
        snap = s.snapshot()
        log = s.driver._operator.log
        truth = s.driver.device.intrinsics
        result = s.result() or {}
        m.close()
    acc = result.get("accelerometer") or {}
    prompts = np.array([e["t_prompt"] for e in log] + [snap["live"]["t_device"]])
    react = np.array([e["t_turn_start"] - e["t_prompt"] for e in log])
    turn = np.array([e["t_turn_end"] - e["t_turn_start"] for e in log])
    station = prompts[1:] - np.array([e["t_turn_end"] for e in log])
    err = {}
    if acc:
        err = {
            "misalignment": float(np.abs(np.subtract(acc["misalignment"], truth.acc_misalignment)).max()),
            "scale": float(np.abs(np.subtract(acc["scale"], truth.acc_scale)).max()),
            "bias": float(np.abs(np.subtract(acc["bias"], truth.acc_bias)).max()),
        }  # fmt: skip
    std = {k: float(np.max(v)) for k, v in (acc.get("std") or {}).items()}
    return {
        "plan": plan,
        "state": snap["state"],
        "error": snap.get("error"),
        "device_s_to_review": snap["live"]["t_device"],
        "wall_s": round(time.monotonic() - t0, 1),
        "poses": snap["progress"]["poses_done"],
        "warmup_s": warmup_s,
        "first_prompt_s": round(float(prompts[0]), 2) if log else None,
        "pose_s": round(float(np.mean(np.diff(prompts))), 2) if log else None,
        "react_s": round(float(react.mean()), 2) if log else None,
        "turn_s": round(float(turn.mean()), 2) if log else None,
        "turn_deg": round(float(np.mean([e["turn_deg"] for e in log])), 1) if log else None,
        "station_s": round(float(station.mean()), 2) if log else None,
        "accel_std": std,
        "accel_error": err,
    }


#: still time per pose besides the hold, measured with the human model (box18 runs:
#: ~1.5 s until the station sees stillness after the turn + ~1 s reaction to the next prompt)
EXTRA_STILL_S = 2.5


def sessions(speed: float, rate: float) -> list[dict]:
    from station.sessions.guidance import Guide

    with tempfile.TemporaryDirectory() as d:
        plans_dir = Path(d)
        src = Path(__file__).resolve().parents[1] / "configs" / "plans"
        for p in src.glob("*.toml"):
            (plans_dir / p.name).write_text(p.read_text())
        # The guided plan as the session will run it once it sizes holds by
        # Guide.hold_needed and counts each pose's whole still interval: emulated
        # here by the sized hold and a target scaled by sqrt((hold + extra) / hold)
        # (today's session counts hold × rate samples per pose only).
        plan = load_plan("guided")
        guide = Guide(plan)
        guide.noise_std = 0.01
        hold = guide.hold_needed(rate, extra_still_s=EXTRA_STILL_S)
        k = ((hold + EXTRA_STILL_S) / hold) ** 0.5
        tstd = ", ".join(f"{g} = {v * k:.3g}" for g, v in (plan.target_std or {}).items())
        text = (src / "guided.toml").read_text()
        text = text.replace("hold_s = 3.0", f"hold_s = {hold:.2f}")
        text = text.replace('name = "guided"', 'name = "guided_sized"')
        text = "\n".join(
            f"target_std = {{ {tstd} }}" if line.startswith("target_std") else line
            for line in text.splitlines()
        )
        (plans_dir / "guided_sized.toml").write_text(text)
        kw = dict(speed=speed, rate=rate, plans_dir=plans_dir)
        out = [
            session_figures("guided_sized", warmup_s=5.0, **kw),
            session_figures("box18", warmup_s=5.0, **kw),
            session_figures("cube6", warmup_s=5.0, **kw),
            session_figures("default", warmup_s=30.0, **{**kw, "speed": speed * 2}),
        ]
        out[0]["hold_s"] = round(hold, 2)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sessions", action="store_true", help="also run whole sessions (minutes)")
    ap.add_argument("--speed", type=float, default=4.0, help="device clock / wall clock")
    ap.add_argument("--rate", type=float, default=100.0, help="sim sample rate, Hz")
    args = ap.parse_args()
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
    for n in range(9, 27):
        fixed_at_n = {k: worst(v[:n]) / target for k, v in fixed.items()}
        fixed_at_n["fibonacci(n)"] = worst(cov.fibonacci_sphere(n)) / target
        per_count[n] = {
            "best_fixed": round(min(fixed_at_n.values()), 3),
            "best_fixed_design": min(fixed_at_n, key=fixed_at_n.__getitem__),
            **{f"guided_{k}": round(worst(v[:n]) / target, 3) for k, v in guided.items()},
        }
    # from 12 poses, the fewest the fit accepts (the detector's min_intervals); below it
    # the guide takes the short turns first and completes the conditioning later
    every_count = all(
        row["guided_named"] <= row["best_fixed"] for n, row in per_count.items() if n >= 12
    )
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
        "guided (named) at least as good as the best fixed design at every count 12-26 (the fit needs >= 12):",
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
    }
    if args.sessions:
        runs = sessions(args.speed, args.rate)
        for r in runs:
            print(
                f"session {r['plan']:12s} {r['state']}: {r['device_s_to_review']:.1f} s to review, "
                f"{r['poses']} poses, {r['pose_s']} s/pose (react {r['react_s']}, turn "
                f"{r['turn_s']} for {r['turn_deg']}°, station {r['station_s']}), "
                f"accel 1σ {r['accel_std']}, error {r['accel_error']}"
            )
        out["sessions"] = runs
        out["session_speed"] = args.speed
        out["session_rate_hz"] = args.rate
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
