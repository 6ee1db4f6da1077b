"""Guidance figures: how many poses the guide needs, and how far the operator turns.

Run with ``.venv/bin/python benchmarks/bench_guidance.py`` (about a minute;
``--information --sessions`` about 7 more minutes, the sessions in real time).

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

With ``--sessions`` whole sessions on ``sim:?operator=human`` (the human-like
operator of drivers/simulated/operator.py: ~1 s to react, turns at <= 90°/s peak,
holds until accepted), at the same time one thread each, at ``--speed`` (default 1:
real time), Start → written and verified (the write confirmed as soon as the review
is up; write + reboot + verify timed on the wall clock × speed, the device clock
restarting with the reboot): ``--runs`` plan@rate (default guided at 100, 200 and
400 Hz, box18, cube6 and today's 24-pose default at 100 Hz). Per run: device
seconds to review and to verified, poses, hold, warm-up and why it ended, time per
pose split into reaction / turn / station (stillness seen + hold), the fit's 1σ,
its Cramér-Rao 1σ (the 1σ over its Birge factor) against the default session's,
the guide's last prediction, the true accelerometer error, the gyro model held.
Machine load makes a live session lag its device clock (longer holds, longer
sessions): ``--information`` gives the load-free figures.

With ``--information``: the reference (the 24-pose default session as it runs,
emulated without a station: 30 s warm-up, 3 s holds, the human model, 100 Hz;
the Cramér-Rao 1σ of its fit's intervals); the information bound — the least
total still time any weighting of the 26 box poses (or the uniform sphere) needs
for that 1σ at 100 / 200 / 400 Hz, and the least collecting time with 12 poses;
the session's timeline emulated without load (guided at 100 / 200 / 400 Hz, box18,
cube6); and the fit's 1σ against the guide's prediction at 200 Hz (hold-only
count, whole-interval count, and over the Birge factor max(1, √(χ²/dof)) of the
fit's pose means). Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from station.calibration import coverage as cov
from station.sessions.guidance import REACTION_STILL_S, Guide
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


def session_figures(
    plan: str, speed: float, rate: float, warmup_s: float | None, plans_dir: Path, seed: int = 3
) -> dict:
    """One session by the human model, Start → written and verified (the write confirmed
    as soon as the review is up); timings in device seconds from the session's events."""
    from station.sessions import CreateSession, SessionManager

    with tempfile.TemporaryDirectory() as d:
        settings = SimpleNamespace(data_dir=Path(d), gravity=9.80665, station_id="bench")
        m = SessionManager(settings, None, {}, plans_dir=plans_dir)
        device = f"sim:?operator=human&speed={speed:g}&seed={seed}&rate={rate:g}"
        t0 = time.monotonic()
        s = m.create(CreateSession(device=device, plan=plan, warmup_s=warmup_s))
        s.wait_for({"review", "failed"}, 1800)
        snap = s.snapshot()
        log = list(s.driver._operator.log)
        truth = s.driver.device.intrinsics
        result = s.result() or {}
        review_wall = time.monotonic()
        if snap["state"] == "review" and (snap.get("review") or {}).get("pass"):
            m.write(s.id, confirm=True)  # confirmed at once
            s.wait_for({"done", "failed"}, 600)
        # write + reboot + verify: wall seconds × speed (the device clock restarts with
        # the reboot, so its stamps do not tell)
        after_review = (time.monotonic() - review_wall) * speed
        end = s.snapshot()
        states = {e["to"]: e.get("t_device") for e in s.events.history("state")}
        m.close()
    acc = result.get("accelerometer") or {}
    t_review = snap["live"]["t_device"]
    prompts = np.array([e["t_prompt"] for e in log] + [states.get("fitting") or t_review])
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
    q = result.get("quality") or {}
    birge = (q.get("accel_fit_sigma") or 1.0) / (q.get("accel_noise_sigma") or 1.0)
    # a held group's σ is null (not measured): left out of the figures
    std = {
        k: float(max(x for x in v if x is not None))
        for k, v in (acc.get("std") or {}).items()
        if v and any(x is not None for x in v)
    }
    verified = end["state"] == "done" and bool((end.get("verify") or {}).get("ok"))
    return {
        "plan": plan,
        "rate_hz": rate,
        "state": end["state"],
        "error": end.get("error"),
        "verified": verified,
        # device seconds from Start (the stream's first sample) to each step
        "device_s_to_verified": round(t_review + after_review, 1) if verified else None,
        "device_s_to_review": t_review,
        "write_verify_s": round(after_review, 1),
        "device_s_warmup_end": states.get("collecting"),
        "device_s_collect_end": states.get("fitting"),
        "wall_s": round(time.monotonic() - t0, 1),
        "poses": snap["progress"]["poses_done"],
        "warmup": {k: (snap.get("warmup") or {}).get(k) for k in ("warmup_s", "ended", "why")},
        "hold_s": snap["progress"].get("hold_s"),
        "first_prompt_s": round(float(prompts[0]), 2) if log else None,
        "pose_s": round(float(np.mean(np.diff(prompts))), 2) if log else None,
        "react_s": round(float(react.mean()), 2) if log else None,
        "turn_s": round(float(turn.mean()), 2) if log else None,
        "turn_deg": round(float(np.mean([e["turn_deg"] for e in log])), 1) if log else None,
        "station_s": round(float(station.mean()), 2) if log else None,
        "accel_std": std,
        # the fit's 1σ over its Birge factor max(1, √(χ²/dof)): its Cramér-Rao 1σ
        "accel_crb": {k: v / birge for k, v in std.items()},
        "guide_predicted_std": (snap.get("uncertainty") or {}).get("std"),
        "accel_error": err,
        "gyro_model": (result.get("model_used") or {}).get("gyroscope"),
        "gyro_held": [h["group"] for h in (result.get("model_used") or {}).get("held", [])],
    }


def sessions(speed: float, runs: list[tuple[str, float]], seed: int) -> list[dict]:
    """Whole sessions at the same time (one thread each): ``runs`` of (plan, rate)."""
    from concurrent.futures import ThreadPoolExecutor

    plans_dir = Path(__file__).resolve().parents[1] / "configs" / "plans"
    # default: today's 30 s; the box plans 5 s as in the earlier figures; guided: the
    # plan's (the noise decides, 5-30 s)
    warm = {"default": 30.0, "box18": 5.0, "cube6": 5.0}
    with ThreadPoolExecutor(len(runs)) as ex:
        futs = [
            ex.submit(session_figures, p, speed, r, warm.get(p), plans_dir, seed) for p, r in runs
        ]
        return [f.result() for f in futs]


# ------------------------------------------------------------ information bound
# An unpaced session timeline with the human model (no station in the loop, no machine
# load): prompts at the times the station would give them (turn end + the time until
# stillness is seen + the hold), the recording fitted by the engine. For the reference
# (today's 24-pose default session) and for comparing the fit's 1σ with the prediction.


def offline_session(
    plan_name: str, rate: float, hold: float | None, *, seed: int = 3, warm: float = 5.0,
    poses: int | None = None, settle: float = 0.8,
) -> dict:  # fmt: skip
    """``hold`` None: sized as the session does (``Guide.hold_needed`` with the window's
    lead and the reaction as extra still time); the stop counts each pose's whole still
    interval once the operator turns away (``PoseSequencer.pose_held``)."""
    from drivers.simulated.device import OperatorConfig, SimulatedDevice
    from drivers.simulated.operator import HumanConfig, HumanOperator
    from drivers.simulated.physics import ImuIntrinsics
    from station.calibration import FitOptions, calibrate

    rng = np.random.default_rng(seed)
    dev = SimulatedDevice(
        ImuIntrinsics.random(rng), seed=seed, rate_hz=rate, speed=1e-9,  # device_time() ≈ 0
        operator=OperatorConfig(warmup_s=warm, scripted=False),
    )  # fmt: skip
    op = HumanOperator(HumanConfig(), seed)
    op.attach(dev)
    guide = Guide(load_plan(plan_name))
    guide.noise_std = 0.01
    if hold is None:
        hold = float(guide.hold_needed(rate, extra_still_s=1.0 + REACTION_STILL_S))
    guide.samples_per_pose = (hold + settle) * rate
    chunks: list[dict] = []

    def until(t: float) -> None:
        n = round(t * rate) - dev.imu.index
        while n > 0:
            k = min(n, int(rate))
            op.tick(dev)
            chunks.append(dev.samples(k))
            n -= k

    until(warm)
    dirs, counted = [LEVEL.copy()], [warm * rate]
    while len(dirs) < (poses or guide.plan.pose_limit):
        if poses is None and guide.complete(np.array(dirs), np.array(counted)):
            break
        tgt = guide.next_target(np.array(dirs), dirs[-1])
        if tgt is None:
            break
        op.prompt(dev, tgt)
        if len(op.log) >= 2:  # the previous pose's still interval ends with this turn
            prev = op.log[-2]["t_turn_end"]
            counted[-1] = max(counted[-1], (op.log[-1]["t_turn_start"] - prev) * rate)
        until(op.log[-1]["t_turn_end"] + settle + hold)
        dirs.append(np.asarray(tgt))
        counted.append((settle + hold) * rate)
    until(dev.imu.index / rate + 1.0)
    t = np.concatenate([c["t"] for c in chunks])
    acc = np.vstack([c["accel"] for c in chunks])
    gyr = np.vstack([c["gyro"] for c in chunks])
    plan = guide.plan
    det = FitOptions().detector
    if plan.min_intervals is not None:  # as the session does (phases/warmup.detector_config)
        det = dataclasses.replace(det, min_intervals=plan.min_intervals)
    opts = FitOptions(accel_model=plan.accel_model, detector=det, gyro_nominal_scale=1.0)
    rec = calibrate(t, acc, gyr, init_s=warm, options=opts)
    rec = rec.to_record()
    fit_dirs = np.array([p["gravity_dir"] for p in rec["poses"]])
    fit_n = np.array([p["samples"] for p in rec["poses"]], float)
    q = rec["quality"]
    return {
        # a held parameter's σ is null (not measured): the worst of the fitted ones
        "fit": {
            k: max((float(x) for x in v if x is not None), default=None)
            for k, v in rec["accelerometer"]["std"].items()
        },
        "pred_session_count": guide.predicted_std(np.array(dirs), np.array(counted)),
        "pred_hold_only": guide.predicted_std(
            np.array(dirs), np.array([warm * rate] + [hold * rate] * (len(dirs) - 1))
        ),
        "pred_whole_interval": guide.predicted_std(fit_dirs, fit_n),
        "birge": q["accel_fit_sigma"] / q["accel_noise_sigma"],
        "poses": len(fit_n),
        "hold_s": round(hold, 2),
        "device_s": float(t[-1]),
        "crb_vs_reference": None,
    }


def _opt_total_still(dirs: np.ndarray, ref: np.ndarray, rate: float, noise: float) -> float:
    """Least total still seconds over any weighting of ``dirs`` for every 1σ <= ``ref``
    (9,): min over w (Σw = 1) of max_j [F(w)^-1]_jj / ref_j², F(w) the information of 1 s."""
    from scipy.optimize import minimize

    jac = cov.accel_jacobian(dirs)

    def need(z: np.ndarray) -> float:
        w = np.exp(z - z.max())
        w /= w.sum()
        info = (jac * (w * rate / noise**2)[:, None]).T @ jac
        # a weighting that leaves a direction unseen must not look cheap: a tiny ridge
        # (1e-9 of the mean diagonal) keeps the inverse finite and large there
        info += np.eye(9) * 1e-9 * float(np.trace(info)) / 9.0
        return float(np.max(np.diag(np.linalg.inv(info)) / ref**2))

    best = min(
        (
            minimize(need, np.random.default_rng(k).normal(0, 0.1, len(dirs)), method="L-BFGS-B")
            for k in range(3)
        ),
        key=lambda r: r.fun,
    )
    return float(best.fun)


def information_bound(seeds: int) -> dict:
    """Is 90 s to a calibration as good as the 24-pose session an information bound?"""
    from drivers.simulated.operator import HumanConfig

    noise = 0.01
    ref_runs = [offline_session("default", 100.0, 3.0, seed=k, warm=30.0, poses=24) for k in (3, 4)]
    ref_g = {g: float(np.mean([r["pred_whole_interval"][g] for r in ref_runs])) for g in GROUPS}
    ref = np.repeat([ref_g[g] for g in GROUPS], 3)
    box = np.array([t.gravity for t in box_poses(("faces", "edges", "corners"))])
    hc = HumanConfig()
    out: dict = {
        "reference": {
            "what": "24-pose default session, 30 s warm-up, 3 s holds, human model, 100 Hz",
            "crb_std": ref_g,
            "fit_std": [r["fit"] for r in ref_runs],
            "device_s_collecting": [round(r["device_s"], 1) for r in ref_runs],
        },
        "per_rate": {},
    }
    for rate in (100.0, 200.0, 400.0):
        unit = cov.group_std(cov.predicted_std(box, rate / len(box), noise, np.full(9, 1e6)))
        equal26 = max((unit[g] / ref_g[g]) ** 2 for g in GROUPS)
        best = _opt_total_still(box, ref, rate, noise)
        unit_u = cov.group_std(
            cov.predicted_std(cov.fibonacci_sphere(2000), rate / 2000, noise, np.full(9, 1e6))
        )
        uniform = max((unit_u[g] / ref_g[g]) ** 2 for g in GROUPS)
        # the fewest poses the fit takes (12): each at least the window's lead + the
        # shortest hold + the reaction still, each turn at least a 45° box edge's
        per_pose_min = 1.0 + 2.0 + 1.0
        still = max(best, 12 * per_pose_min)
        least = 5.0 + still + 11 * hc.turn_s(45.0)
        out["per_rate"][f"{rate:g}"] = {
            "total_still_s_best_weighting_box26": round(best, 1),
            "total_still_s_uniform_sphere": round(uniform, 1),
            "total_still_s_box26_equal": round(equal26, 1),
            "least_collect_s": round(least, 1),
            "least_collect_s_what": "5 s warm-up + max(CRB still, 12 poses × 4 s) + 11 turns of 45°",
            "feasible_90s_before_fit_write_verify": bool(least < 90.0),
        }
    # the session's timeline without a station in the loop (no machine load): Start →
    # the fit's data, with the adaptive stop and holds as the session has them
    timeline = {}
    for name, rate, kw in (
        ("guided", 100.0, {}), ("guided", 200.0, {}), ("guided", 400.0, {}),
        ("box18", 100.0, {"hold": 3.0}), ("cube6", 100.0, {"hold": 3.0}),
    ):  # fmt: skip
        hold = kw.get("hold")
        r = offline_session(name, rate, hold, seed=3, poses=None if hold is None else 26)
        crb = r["pred_whole_interval"]
        timeline[f"{name}@{rate:g}"] = {
            "device_s_to_fit": round(r["device_s"], 1),
            "poses": r["poses"],
            "hold_s": r["hold_s"],
            "crb_vs_reference": {g: round(crb[g] / ref_g[g], 3) for g in GROUPS},
        }
    out["offline_timeline"] = timeline
    # the fit's 1σ against the guide's prediction (the session counts whole intervals now)
    runs = [offline_session("guided", 200.0, 3.0, seed=k, poses=14) for k in range(seeds)]
    ratio = {
        name: {g: round(float(np.mean([r["fit"][g] / r[name][g] for r in runs])), 3) for g in GROUPS}
        for name in ("pred_hold_only", "pred_session_count", "pred_whole_interval")
    }  # fmt: skip
    out["sigma_check_200hz"] = {
        "runs": len(runs),
        "fit_over_prediction_hold_only": ratio["pred_hold_only"],
        "fit_over_prediction_session_count": ratio["pred_session_count"],
        "fit_over_prediction_whole_interval": ratio["pred_whole_interval"],
        "birge_factor": [round(r["birge"], 3) for r in runs],
        "fit_over_crb_whole_interval": {
            g: round(
                float(
                    np.mean([r["fit"][g] / r["birge"] / r["pred_whole_interval"][g] for r in runs])
                ),
                3,
            )
            for g in GROUPS
        },
    }
    return out


GROUPS = ("misalignment", "scale", "bias")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sessions", action="store_true", help="also run whole sessions (minutes)")
    ap.add_argument("--speed", type=float, default=1.0, help="device clock / wall clock")
    ap.add_argument(
        "--runs",
        default="guided@100,box18@100,cube6@100,default@100,guided@200,guided@400",
        help="plan@rate_hz,... (run at the same time, one thread each)",
    )
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument(
        "--information", action="store_true", help="the information bound and the 1σ check"
    )
    ap.add_argument("--sigma-seeds", type=int, default=8)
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
    if args.information:
        info = information_bound(args.sigma_seeds)
        print("information bound:", json.dumps(info["per_rate"]))
        print("1σ check at 200 Hz:", json.dumps(info["sigma_check_200hz"]))
        out["information"] = info
    if args.sessions:
        runs = [(r.split("@")[0], float(r.split("@")[1])) for r in args.runs.split(",")]
        res = sessions(args.speed, runs, args.seed)
        for r in res:
            print(
                f"session {r['plan']:8s} {r['rate_hz']:g} Hz {r['state']}: "
                f"{r['device_s_to_verified']} s to written+verified ({r['device_s_to_review']:.1f} "
                f"to review), {r['poses']} poses, hold {r['hold_s']}, warm-up {r['warmup']}, "
                f"{r['pose_s']} s/pose (react {r['react_s']}, turn {r['turn_s']} for "
                f"{r['turn_deg']}°, station {r['station_s']}), accel 1σ {r['accel_std']}, "
                f"error {r['accel_error']}, gyro {r['gyro_model']} held {r['gyro_held']}"
            )
        ref = next((r for r in res if r["plan"] == "default"), None)
        for r in res:
            if ref is not None and r is not ref and r["accel_crb"] and ref["accel_crb"]:
                r["crb_vs_default"] = {
                    g: round(r["accel_crb"][g] / ref["accel_crb"][g], 3) for g in GROUPS
                }
        out["sessions"] = res
        out["session_speed"] = args.speed
        out["goal"] = {
            "to_verified_s": 90.0,
            "met": [
                f"{r['plan']}@{r['rate_hz']:g}"
                for r in res
                if r["device_s_to_verified"] is not None
                and r["device_s_to_verified"] <= 90.0
                and all(v <= 1.0 for v in (r.get("crb_vs_default") or {"x": 2.0}).values())
            ],
        }
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
