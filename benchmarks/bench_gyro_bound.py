"""Gyroscope fit against its Cramér–Rao bound on the issue's simulated sessions
(RecordingConfig defaults: 30 s still, 30 poses of 3–5 s, motions 1.5–3 s,
100 Hz, accel noise 0.01 m/s², gyro noise 0.002 rad/s). Prints per group the
bound, the error RMS and their ratio, and ends with one JSON line.

    .venv/bin/python benchmarks/bench_gyro_bound.py [--seeds 32] [--move-s 1.5 3.0]

``--move-s`` sets the range of motion durations between poses (s): the bound
depends on it (a quicker turn integrates less gyro noise for the same angle),
so it says what a given motion profile allows.

The bound (station/calibration/gyro_bound.py) is taken at each session's truth
with the true holds as static intervals, the poses' gravity directions and the
accelerometer intrinsics as nuisances ("joint"); "accel known" drops the
accelerometer nuisances (a looser bound no real fit can reach).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.simulated.physics import RecordingConfig, simulate_recording
from station.calibration import calibrate
from station.calibration.gyro_bound import gyro_cramer_rao_cov, true_static_ranges

GROUPS = {"misalignment": slice(0, 6), "scale": slice(6, 9), "bias": slice(9, 12)}


def session_bound(
    seed: int, accel_known: bool, move_s: tuple[float, float] = (1.5, 3.0)
) -> tuple[np.ndarray, np.ndarray]:
    """(truth θ_g (12,), Cramér–Rao std (12,)) of the session ``seed``."""
    base = RecordingConfig(seed=seed, move_s=move_s)
    # same seed, no noise: the identical trajectory and intrinsics, noiseless readings
    clean = simulate_recording(
        RecordingConfig(seed=seed, acc_noise=0.0, gyro_noise=0.0, move_s=move_s)
    )
    i = clean.intrinsics
    ta = np.concatenate([i.acc_misalignment, i.acc_scale, i.acc_bias])
    tg = np.concatenate([i.gyro_misalignment, i.gyro_scale, i.gyro_bias])
    s, e = true_static_ranges(clean.holds, clean.rate_hz)
    cov = gyro_cramer_rao_cov(
        clean.t, clean.accel, clean.gyro, s, e, ta, tg,
        base.acc_noise, base.gyro_noise, clean.gravity, accel_known=accel_known,
    )  # fmt: skip
    return tg, np.sqrt(np.diag(cov))


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=32, help="simulated sessions (default 32)")
    ap.add_argument(
        "--move-s",
        type=float,
        nargs=2,
        default=(1.5, 3.0),
        metavar=("LO", "HI"),
        help="motion durations between poses, s (default 1.5 3.0, the simulator's)",
    )
    args = ap.parse_args()
    move_s = (float(args.move_s[0]), float(args.move_s[1]))
    err, crb, crb_known, std = [], [], [], []
    t0 = time.perf_counter()
    for seed in range(args.seeds):
        rec = simulate_recording(RecordingConfig(seed=seed, move_s=move_s))
        res = calibrate(rec.t, rec.accel, rec.gyro, gravity=rec.gravity)
        tg, sd = session_bound(seed, accel_known=False, move_s=move_s)
        _, sdk = session_bound(seed, accel_known=True, move_s=move_s)
        err.append(res.gyro_theta - tg)
        crb.append(sd)
        crb_known.append(sdk)
        std.append(res.gyro_std)
    err, crb, crb_known, std = map(np.array, (err, crb, crb_known, std))
    out: dict = {"seeds": args.seeds, "move_s": list(move_s), "groups": {}}
    print(
        f"gyro fit vs Cramér–Rao bound over {args.seeds} simulated sessions, "
        f"motions {move_s[0]:g}–{move_s[1]:g} s"
    )
    print(
        f"  {'group':13s} {'CRB (joint)':>11s} {'CRB (acc known)':>15s} {'error RMS':>10s}"
        f" {'ratio':>6s} {'rms(err/CRB)':>12s} {'fit std':>9s}"
    )
    for name, sl in GROUPS.items():
        g = {
            "crb_rms": rms(crb[:, sl]),
            "crb_accel_known_rms": rms(crb_known[:, sl]),
            "error_rms": rms(err[:, sl]),
            "ratio": rms(err[:, sl]) / rms(crb[:, sl]),
            "normalised_error_rms": rms(err[:, sl] / crb[:, sl]),
            "fit_std_rms": rms(std[:, sl]),
            "fit_std_over_crb": rms(std[:, sl]) / rms(crb[:, sl]),
        }
        out["groups"][name] = g
        print(
            f"  {name:13s} {g['crb_rms']:11.3e} {g['crb_accel_known_rms']:15.3e}"
            f" {g['error_rms']:10.3e} {g['ratio']:6.3f} {g['normalised_error_rms']:12.3f}"
            f" {g['fit_std_rms']:9.3e}"
        )
    out["elapsed_s"] = time.perf_counter() - t0
    print(json.dumps(out))


if __name__ == "__main__":
    main()
