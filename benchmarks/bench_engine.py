"""Calibration engine figures: accuracy at the statistical limit, the real Xsens
recording, speed and memory, and the gyro bias models (pooled / interpolated /
auto) on the Xsens recording and on sessions whose gyro bias drifts. Prints
tables and ends with one JSON line.

    .venv/bin/python benchmarks/bench_engine.py [--seeds 32] [--quick] [--only-gyro-bias]

Timings are given as wall time (best of several runs) and process CPU time:
on a shared machine the wall time includes waiting for a core, the CPU time
does not. BLAS threads are limited to one (the engine's matrices are 3×3 to
12×12; threads only add overhead).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from drivers.simulated.physics import RecordingConfig, simulate_recording  # noqa: E402
from station.calibration import FitOptions, calibrate, cramer_rao_std  # noqa: E402

XSENS = REPO.parent / "shared" / "data" / "xsens"
XSENS_GRAVITY = 9.81744


def timed(fn, repeat: int) -> tuple[float, float, object]:
    """Best wall and best CPU time (s) of ``repeat`` calls, and the last result."""
    wall, cpu, out = [], [], None
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return min(wall), min(cpu), out


def accuracy(seeds: int) -> dict:
    """Accel error vs the Cramér–Rao bound, gyro errors, normalised errors."""
    ea, za, eg, zg = [], [], [], []
    for seed in range(seeds):
        rec = simulate_recording(RecordingConfig(seed=seed))
        res = calibrate(rec.t, rec.accel, rec.gyro, gravity=rec.gravity)
        i = rec.intrinsics
        ta = np.concatenate([i.acc_misalignment, i.acc_scale, i.acc_bias])
        tg = np.concatenate([i.gyro_misalignment, i.gyro_scale, i.gyro_bias])
        n = np.round((rec.holds[:, 1] - rec.holds[:, 0]) * rec.rate_hz) + 1  # true hold samples
        crb = cramer_rao_std(rec.poses, ta, n, rec.config["acc_noise"], rec.gravity)
        ea.append((res.accel_theta - ta) / crb)
        za.append((res.accel_theta - ta) / res.accel_std)
        eg.append(res.gyro_theta - tg)
        zg.append((res.gyro_theta - tg) / res.gyro_std)
    ea, za, eg, zg = map(np.array, (ea, za, eg, zg))

    def rms(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(x**2)))

    out = {
        "seeds": seeds,
        "accel_error_over_crb_rms": rms(ea),
        "accel_error_over_crb_rms_groups": {
            "misalignment": rms(ea[:, 0:3]),
            "scale": rms(ea[:, 3:6]),
            "bias": rms(ea[:, 6:9]),
        },
        "gyro_misalignment_error_rms": rms(eg[:, 0:6]),
        "gyro_scale_error_rms": rms(eg[:, 6:9]),
        "gyro_misalignment_scale_error_rms": rms(eg[:, 0:9]),
        "z_rms": {
            "accel_misalignment": rms(za[:, 0:3]),
            "accel_scale": rms(za[:, 3:6]),
            "accel_bias": rms(za[:, 6:9]),
            "gyro_misalignment": rms(zg[:, 0:6]),
            "gyro_scale": rms(zg[:, 6:9]),
            "gyro_bias": rms(zg[:, 9:12]),
        },
    }
    print(f"\naccuracy over {seeds} simulated sessions (30 s still, 30 poses of 3–5 s, 100 Hz)")
    print(
        f"  accel error RMS / Cramér–Rao bound: {out['accel_error_over_crb_rms']:.3f}",
        out["accel_error_over_crb_rms_groups"],
    )
    print(
        f"  gyro misalignment error RMS {out['gyro_misalignment_error_rms']:.2e}, scale {out['gyro_scale_error_rms']:.2e}"
    )
    print("  RMS of (estimate − truth)/std:", {k: round(v, 3) for k, v in out["z_rms"].items()})
    return out


def xsens(repeat: int) -> dict:
    acc = np.loadtxt(XSENS / "xsens_acc.mat")
    gyr = np.loadtxt(XSENS / "xsens_gyro.mat")
    t, a, g = acc[:, 0], acc[:, 1:], gyr[:, 1:]
    calibrate(t, a, g, gravity=XSENS_GRAVITY)  # warm-up (imports, caches)
    wall, cpu, res = timed(lambda: calibrate(t, a, g, gravity=XSENS_GRAVITY), repeat)
    out = {
        "static_intervals": res.static_intervals,
        "accel_counts_per_mps2": (1 / res.accel_theta[3:6]).tolist(),
        "gyro_counts_per_radps": (1 / res.gyro_theta[6:9]).tolist(),
        "accel_residual_rms": res.accel_residual_rms,
        "gyro_residual_rms": res.gyro_residual_rms,
        "fit_wall_s": wall,
        "fit_cpu_s": cpu,
        "stages_s": {k: round(v, 4) for k, v in res.timings.items()},
    }
    print("\nxsens (51175 samples, 100 Hz, raw counts)")
    print(
        f"  static intervals {out['static_intervals']}, accel residual RMS {out['accel_residual_rms']:.5f} m/s²,"
        f" gyro residual RMS {out['gyro_residual_rms']:.4f} rad"
    )
    print(
        "  counts per m/s²",
        np.round(out["accel_counts_per_mps2"], 2),
        " counts per rad/s",
        np.round(out["gyro_counts_per_radps"], 1),
    )
    print(
        f"  whole fit: {wall * 1e3:.1f} ms wall (best of {repeat}), {cpu * 1e3:.1f} ms CPU; stages {out['stages_s']}"
    )
    return out


GYRO_BIAS_MODELS = ("pooled", "interpolated", "auto")
GYRO_BIAS_WALKS = (0.0, 1e-4, 3e-4)  # rad/s/√s; 1e-4 raises the gyro_bias_drift flag


def _rms(x) -> float:
    return float(np.sqrt(np.mean(np.asarray(x, dtype=float) ** 2)))


def gyro_bias_xsens(repeat: int) -> dict:
    """The Xsens recording (its bias drifts: the drift flag fires) under each bias model."""
    acc = np.loadtxt(XSENS / "xsens_acc.mat")
    gyr = np.loadtxt(XSENS / "xsens_gyro.mat")
    t, a, g = acc[:, 0], acc[:, 1:], gyr[:, 1:]
    out = {}
    print("\ngyro bias models on xsens")
    for model in GYRO_BIAS_MODELS:
        opts = FitOptions(gyro_bias=model)
        calibrate(t, a, g, gravity=XSENS_GRAVITY, options=opts)  # warm-up
        wall, cpu, res = timed(
            lambda opts=opts: calibrate(t, a, g, gravity=XSENS_GRAVITY, options=opts), repeat
        )
        out[model] = {
            "bias_model_used": res.gyro_bias_model,
            "gyro_residual_rms": res.gyro_residual_rms,
            "gyro_counts_per_radps": (1 / res.gyro_theta[6:9]).tolist(),
            "gyro_scale": res.gyro_theta[6:9].tolist(),
            "gyro_scale_std": res.gyro_std[6:9].tolist(),
            "gyro_misalignment": res.gyro_theta[0:6].tolist(),
            "gyro_chi2_red": res.details["quality"]["gyro_chi2_red"],
            "fit_wall_s": wall,
            "fit_cpu_s": cpu,
            "gyro_stage_s": res.timings["gyroscope"],
        }
        r = out[model]
        print(
            f"  {model:12s} ({r['bias_model_used']:12s}) gyro residual RMS {r['gyro_residual_rms']:.4f} rad,"
            f" counts per rad/s {np.round(r['gyro_counts_per_radps'], 1)},"
            f" fit {wall * 1e3:.1f} ms wall / {cpu * 1e3:.1f} ms CPU (best of {repeat})"
        )
    return out


def gyro_bias_simulated(seeds: int) -> dict:
    """Gyro errors of each bias model on simulated sessions with a gyro bias random
    walk (RecordingConfig.gyro_bias_walk) and without. The truth of the reported bias
    under "interpolated" (the initial still period's) is the walk-free twin session's
    bias minus the walk's mean over that period: the simulator draws the same noise
    for both, so the twins' raw gyro differ by exactly the walk."""
    out: dict = {"seeds": seeds, "walks": {}}
    print(
        f"\ngyro bias models on simulated sessions ({seeds} seeds; errors RMS, z = (est − truth)/std)"
    )
    for walk in GYRO_BIAS_WALKS:
        err = {m: [] for m in GYRO_BIAS_MODELS}
        z = {m: [] for m in GYRO_BIAS_MODELS}
        zb = {m: [] for m in GYRO_BIAS_MODELS}
        used = {m: 0 for m in GYRO_BIAS_MODELS}
        for seed in range(seeds):
            rec = simulate_recording(RecordingConfig(seed=seed, gyro_bias_walk=walk))
            drift = np.zeros_like(rec.gyro)
            if walk > 0:
                twin = simulate_recording(RecordingConfig(seed=seed))
                assert np.array_equal(twin.accel, rec.accel)  # same noise: the trick holds
                drift = rec.gyro - twin.gyro
            i = rec.intrinsics
            tg = np.concatenate([i.gyro_misalignment, i.gyro_scale, i.gyro_bias])
            for m in GYRO_BIAS_MODELS:
                res = calibrate(
                    rec.t, rec.accel, rec.gyro, gravity=rec.gravity, options=FitOptions(gyro_bias=m)
                )
                used[m] += res.gyro_bias_model == "interpolated"
                e = res.gyro_theta - tg
                err[m].append(e[:9])
                z[m].append(e[:9] / res.gyro_std[:9])
                i0, i1 = res.poses[0]["interval"]
                b_true = i.gyro_bias - drift[i0 : i1 + 1].mean(axis=0)  # initial still period's
                zb[m].append((res.gyro_theta[9:12] - b_true) / res.gyro_std[9:12])
        row = {}
        for m in GYRO_BIAS_MODELS:
            ea, za = np.array(err[m]), np.array(z[m])
            row[m] = {
                "misalignment_error_rms": _rms(ea[:, 0:6]),
                "scale_error_rms": _rms(ea[:, 6:9]),
                "z_rms": {
                    "misalignment": _rms(za[:, 0:6]),
                    "scale": _rms(za[:, 6:9]),
                    "bias_vs_initial_period": _rms(zb[m]),  # pooled reports a session bias
                },
                "interpolated_sessions": used[m],
            }
        p = row["pooled"]
        for m in ("interpolated", "auto"):
            row[m]["misalignment_error_vs_pooled"] = (
                row[m]["misalignment_error_rms"] / p["misalignment_error_rms"]
            )
            row[m]["scale_error_vs_pooled"] = row[m]["scale_error_rms"] / p["scale_error_rms"]
        out["walks"][f"{walk:g}"] = row
        print(f"  walk {walk:g} rad/s/√s")
        for m in GYRO_BIAS_MODELS:
            r = row[m]
            ratio = (
                ""
                if m == "pooled"
                else f" (×{r['misalignment_error_vs_pooled']:.3f}, ×{r['scale_error_vs_pooled']:.3f} of pooled)"
            )
            print(
                f"    {m:12s} misalignment {r['misalignment_error_rms']:.2e}, scale {r['scale_error_rms']:.2e}{ratio};"
                f" z RMS {', '.join(f'{k} {v:.2f}' for k, v in r['z_rms'].items())};"
                f" interpolated in {r['interpolated_sessions']}/{seeds}"
            )
    return out


# VmHWM (peak resident set of this process image) rather than ru_maxrss, which
# Linux carries over from the parent across exec
_CHILD = r"""
import os, sys, time, json
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, sys.argv[2])
import numpy as np
from station.calibration import calibrate
def hwm_mb():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
d = sys.argv[1]
t = np.load(d + "/t.npy"); a = np.load(d + "/a.npy"); g = np.load(d + "/g.npy")
before = hwm_mb()
w0, c0 = time.perf_counter(), time.process_time()
res = calibrate(t, a, g)
wall, cpu = time.perf_counter() - w0, time.process_time() - c0
print(json.dumps({"wall_s": wall, "cpu_s": cpu, "peak_rss_mb": hwm_mb(), "rss_before_mb": before,
                  "samples": len(t), "intervals": res.static_intervals, "timings": res.timings}))
"""


def run_child(rec) -> dict:
    """Fit a recording in a fresh process: its peak RSS is the fit's (plus the arrays)."""
    with tempfile.TemporaryDirectory() as d:
        np.save(f"{d}/t.npy", rec.t)
        np.save(f"{d}/a.npy", rec.accel)
        np.save(f"{d}/g.npy", rec.gyro)
        out = subprocess.run(
            [sys.executable, "-c", _CHILD, d, str(REPO)], capture_output=True, text=True, check=True
        )
    return json.loads(out.stdout.strip().splitlines()[-1])


def one_hour() -> dict:
    rec = simulate_recording(
        RecordingConfig(seed=1, poses=120, rate_hz=1000.0, hold_s=(25.0, 30.0))
    )
    out = run_child(rec)
    print(f"\none hour at 1 kHz: {out['samples']} samples, {out['intervals']} static intervals")
    print(
        f"  whole fit {out['wall_s']:.2f} s wall, {out['cpu_s']:.2f} s CPU, peak RSS {out['peak_rss_mb']:.0f} MB"
        f" (of which {out['rss_before_mb']:.0f} MB before the fit: interpreter + the recording's arrays)"
    )
    return out


def scaling(quick: bool) -> dict:
    """How time grows with samples (rate, fixed poses) and with poses (fixed rate)."""
    rows_n, rows_p = [], []
    rates = (100.0, 250.0, 500.0) if quick else (100.0, 250.0, 500.0, 1000.0)
    for rate in rates:
        rec = simulate_recording(RecordingConfig(seed=2, rate_hz=rate))
        wall, cpu, _ = timed(lambda rec=rec: calibrate(rec.t, rec.accel, rec.gyro), 3)
        rows_n.append({"rate_hz": rate, "samples": len(rec.t), "wall_s": wall, "cpu_s": cpu})
    for poses in (15, 30, 60) if quick else (15, 30, 60, 120):
        rec = simulate_recording(RecordingConfig(seed=3, poses=poses))
        wall, cpu, _ = timed(lambda rec=rec: calibrate(rec.t, rec.accel, rec.gyro), 3)
        rows_p.append({"poses": poses, "samples": len(rec.t), "wall_s": wall, "cpu_s": cpu})
    print("\ntime vs samples (30 poses)            time vs poses (100 Hz)")
    for i in range(max(len(rows_n), len(rows_p))):
        left = right = ""
        if i < len(rows_n):
            r = rows_n[i]
            left = (
                f"{r['rate_hz']:6.0f} Hz {r['samples']:8d} samples {r['cpu_s'] * 1e3:7.1f} ms CPU"
            )
        if i < len(rows_p):
            r = rows_p[i]
            right = (
                f"{r['poses']:4d} poses {r['samples']:7d} samples {r['cpu_s'] * 1e3:7.1f} ms CPU"
            )
        print(f"  {left:40s} {right}")
    return {"vs_samples": rows_n, "vs_poses": rows_p}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--seeds",
        type=int,
        default=32,
        help="simulated sessions for the accuracy figures (default 32)",
    )
    parser.add_argument(
        "--quick", action="store_true", help="skip the one-hour recording, smaller scaling table"
    )
    parser.add_argument(
        "--only-gyro-bias",
        action="store_true",
        help="only the gyro bias model figures (the 'gyro_bias' key)",
    )
    args = parser.parse_args()
    gyro_bias = {
        "xsens": gyro_bias_xsens(7) if XSENS.exists() else None,
        "simulated": gyro_bias_simulated(args.seeds),
    }
    if args.only_gyro_bias:
        print(json.dumps({"benchmark": "engine", "gyro_bias": gyro_bias}))
        return
    figures = {"accuracy": accuracy(args.seeds), "xsens": xsens(7) if XSENS.exists() else None}
    figures["scaling"] = scaling(args.quick)
    if not args.quick:
        figures["one_hour_1khz"] = one_hour()
    figures["gyro_bias"] = gyro_bias
    print(json.dumps({"benchmark": "engine", **figures}))


if __name__ == "__main__":
    main()
