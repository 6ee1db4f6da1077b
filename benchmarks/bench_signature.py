"""How well the reading signature tells a unit from another of its type (issue 10).

A device known only by its port (``identity_source == "port"``) is checked after a
reconnect by its reading of gravity (:mod:`station.sessions.signature`). For each trial:
one simulated unit (``ImuIntrinsics.random``: misalignment σ 0.01 rad, scale σ 2 %,
offset σ 0.2 m/s²) held at ``poses`` random orientations (mean of a still pose, noise
``--noise`` m/s²), its signature fitted; then the same unit and another unit held at one
new random orientation. Prints, per pose count, the fraction of the same unit accepted
and of other units refused, and a final JSON line.

Usage: ``.venv/bin/python benchmarks/bench_signature.py [--trials 1000]``.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from drivers.simulated.physics import ImuIntrinsics
from station.sessions.signature import FLOOR, K_SIGMA, MIN_POSES, fit_signature

G = 9.80665


def _dirs(rng: np.random.Generator, k: int) -> np.ndarray:
    d = rng.normal(size=(k, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _means(intr: ImuIntrinsics, dirs: np.ndarray, rng: np.random.Generator, noise: float):
    raw, _ = intr.raw_from_true(G * dirs, np.zeros_like(dirs))
    return raw + rng.normal(0.0, noise, raw.shape)


def run(trials: int, noise: float, counts: list[int]) -> dict:
    out = {}
    for k in counts:
        rng = np.random.default_rng(k)
        same = other = made = 0
        for trial in range(trials):
            unit = ImuIntrinsics.random(np.random.default_rng(1000 + trial))
            rival = ImuIntrinsics.random(np.random.default_rng(500_000 + trial))
            sig = fit_signature(_means(unit, _dirs(rng, k), rng, noise), G)
            if sig is None:
                continue
            made += 1
            back = _dirs(rng, 1)
            same += sig.check(_means(unit, back, rng, noise)[0], G, noise)["ok"]
            other += not sig.check(_means(rival, back, rng, noise)[0], G, noise)["ok"]
        out[str(k)] = {
            "signatures": made,
            "same_unit_accepted": same / max(made, 1),
            "other_unit_refused": other / max(made, 1),
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--noise", type=float, default=0.002, help="m/s², of a still mean")
    args = ap.parse_args()
    counts = [MIN_POSES, 16, 24]
    res = run(args.trials, args.noise, counts)
    print(f"K_SIGMA {K_SIGMA:g}, floor {FLOOR:g} m/s², {args.trials} trials per count")
    for k, r in res.items():
        print(
            f"  {k:>2} poses: same unit accepted {r['same_unit_accepted']:.3f}, "
            f"other unit refused {r['other_unit_refused']:.3f}"
        )
    print(json.dumps({"bench": "signature", "trials": args.trials, "by_poses": res}))


if __name__ == "__main__":
    main()
