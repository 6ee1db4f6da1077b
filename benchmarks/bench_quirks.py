"""The engine on real-sensor quirks: each quirk alone on the simulated session,
errors against the truth and the bounds of the samples that are really independent.

    .venv/bin/python benchmarks/bench_quirks.py [--seeds 32] [--only NAME ...]

For each quirk (see QUIRKS) and seed: the simulated recording with that quirk,
the engine's fit, and

* accel error RMS / Cramér–Rao bound, the bound computed on the true holds with
  the samples that are really independent (a stream held or interpolated from a
  slower native rate: hold duration × native rate samples; saturated poses left out);
* gyro error RMS / the gyro Cramér–Rao bound (station/calibration/gyro_bound.py,
  noise per sample scaled by √(rate / native rate) for a held stream), per group,
  on the same samples: the holds the accel bound counts (a clipped hold is no
  pose), the motions without a clipped rate, and a drifting bias as its random walk;
* (estimate − truth)/std RMS per group (1 = honest std).

Prints a table per quirk and ends with one JSON line. BLAS threads limited to one.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from drivers.simulated.physics import RecordingConfig, simulate_recording  # noqa: E402
from station.calibration import FitOptions, calibrate, cramer_rao_std  # noqa: E402
from station.calibration.gyro_bound import (  # noqa: E402
    gyro_cramer_rao_cov,
    true_static_ranges,
)

#: name → (RecordingConfig changes, calibrate keyword arguments, what it exercises)
QUIRKS: dict[str, tuple[dict, dict, str]] = {
    "none": ({}, {}, "the plain simulated session (reference)"),
    "clock_tick": (
        {"rate_hz": 200.0, "clock_tick_s": 0.01},
        {},
        "200 Hz samples stamped in 10 ms ticks (repeated stamps)",
    ),
    "accel_hold": (
        {"rate_hz": 200.0, "acc_native_hz": 100.0, "resample": "hold"},
        {},
        "accel at 100 Hz held to 200 Hz (repeated samples)",
    ),
    "accel_linear": (
        {"rate_hz": 200.0, "acc_native_hz": 100.0, "resample": "linear"},
        {},
        "accel at 100 Hz interpolated to 200 Hz (correlated noise)",
    ),
    "rates": (
        {"rate_hz": 200.0, "acc_native_hz": 50.0, "gyro_native_hz": 100.0, "resample": "hold"},
        {},
        "accel at 50 Hz and gyro at 100 Hz, both held to 200 Hz",
    ),
    "jitter": ({"jitter_s": 0.001}, {}, "stamps jittered by 1 ms RMS (0.1 periods)"),
    "drops": ({"drop": 60}, {}, "60 isolated samples dropped"),
    "short_holds": (
        {"rate_hz": 200.0, "poses": 45, "hold_s": (0.5, 3.0)},
        {},
        "45 poses held 0.5–3 s at 200 Hz",
    ),
    "bias_drift": (
        {"gyro_bias_walk": 1e-4},
        {"options": FitOptions(gyro_bias="interpolated")},
        "gyro bias random walk 1e-4 rad/s/√s (gyro_bias=interpolated)",
    ),
    "saturation": (
        {"acc_range": 9.55, "gyro_range": 1.5},
        {},
        "accel clipped at ±9.55 m/s², gyro at ±1.5 rad/s (raw)",
    ),
    "early_motion": (
        {"init_still_s": 22.0},
        {"init_s": 30.0},
        "the device moves 22 s into a declared 30 s still start",
    ),
}

GROUPS_A = {"misalignment": slice(0, 3), "scale": slice(3, 6), "bias": slice(6, 9)}
GROUPS_G = {"misalignment": slice(0, 6), "scale": slice(6, 9), "bias": slice(9, 12)}


def rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(np.asarray(x, float)))))


_BOUND_CACHE: dict = {}


def gyro_bound(
    cfg: RecordingConfig, acc_eff: float, gyro_eff: float, usable: np.ndarray
) -> np.ndarray:
    """Gyro Cramér–Rao std (12,) of the session ``cfg`` (its trajectory, noiseless),
    with per-sample noise acc_eff, gyro_eff, on the same samples a fit can use:
    only the ``usable`` holds (K,) bool are still poses (a hold with an accel axis
    clipped has no gravity direction: the motions either side of it are one
    motion, as in the engine and in the accel bound above), and motions during
    which the true rate passes ``gyro_range`` bring nothing (no fit can use
    them). A drifting bias (``gyro_bias_walk``) is in the bound as the random
    walk it is (gyro_bound's ``bias_walk``: the bias group is then the first
    interval's mean bias, what the interpolated model reports). Cached: quirks of the clock and the link leave the trajectory unchanged."""
    key = (cfg.seed, cfg.rate_hz, cfg.poses, cfg.hold_s, cfg.init_still_s, acc_eff, gyro_eff,
           cfg.gyro_range, usable.tobytes(), cfg.gyro_bias_walk)  # fmt: skip
    if key not in _BOUND_CACHE:
        clean_cfg = RecordingConfig(
            seed=cfg.seed, rate_hz=cfg.rate_hz, poses=cfg.poses, hold_s=cfg.hold_s,
            init_still_s=cfg.init_still_s, acc_noise=0.0, gyro_noise=0.0,
        )  # fmt: skip
        clean = simulate_recording(clean_cfg)
        i = clean.intrinsics
        ta = np.concatenate([i.acc_misalignment, i.acc_scale, i.acc_bias])
        tg = np.concatenate([i.gyro_misalignment, i.gyro_scale, i.gyro_bias])
        s, e = true_static_ranges(clean.holds[usable], clean.rate_hz)
        exclude = None
        if cfg.gyro_range > 0:
            c = np.concatenate(
                [[0], np.cumsum(np.any(np.abs(clean.gyro) >= cfg.gyro_range, axis=1))]
            )
            exclude = c[s[1:]] > c[e[:-1]]
        cov = gyro_cramer_rao_cov(
            clean.t, clean.accel, clean.gyro, s, e, ta, tg, acc_eff, gyro_eff, clean.gravity,
            exclude_motions=exclude, bias_walk=cfg.gyro_bias_walk,
        )  # fmt: skip
        _BOUND_CACHE[key] = np.sqrt(np.diag(cov))
    return _BOUND_CACHE[key]


def run_quirk(name: str, seeds: int) -> dict:
    changes, kwargs, what = QUIRKS[name]
    ea, za, eg, zg, gb = [], [], [], [], []
    intervals, holds, flags, seconds = [], [], {}, []
    for seed in range(seeds):
        cfg = dataclasses.replace(RecordingConfig(seed=seed), **changes)
        rec = simulate_recording(cfg)
        w0 = time.perf_counter()
        res = calibrate(rec.t, rec.accel, rec.gyro, gravity=rec.gravity, **kwargs)
        seconds.append(time.perf_counter() - w0)
        for f in res.flags:
            flags[f["code"]] = flags.get(f["code"], 0) + 1
        i = rec.intrinsics
        ta = np.concatenate([i.acc_misalignment, i.acc_scale, i.acc_bias])
        tg = np.concatenate([i.gyro_misalignment, i.gyro_scale, i.gyro_bias])
        rate = cfg.rate_hz
        acc_native = cfg.acc_native_hz or rate
        gyro_native = cfg.gyro_native_hz or rate
        # independent samples per true hold; poses an accel rail clips cannot count
        n_ind = (rec.holds[:, 1] - rec.holds[:, 0]) * acc_native + 1
        usable = np.ones(len(rec.holds), dtype=bool)
        if cfg.acc_range > 0:
            g_raw = np.linalg.solve(i.acc_matrix, (rec.gravity * rec.poses).T).T - i.acc_bias
            usable = np.all(np.abs(g_raw) < cfg.acc_range - 5 * cfg.acc_noise, axis=1)
        crb = cramer_rao_std(rec.poses[usable], ta, n_ind[usable], cfg.acc_noise, rec.gravity)
        ea.append((res.accel_theta - ta) / crb)
        za.append((res.accel_theta - ta) / res.accel_std)
        tg_ref = tg.copy()
        if cfg.gyro_bias_walk > 0 and res.gyro_bias_model == "interpolated":
            # the reported bias is the initial still period's: the walk-free twin's
            # readings differ by exactly the walk
            twin = simulate_recording(dataclasses.replace(cfg, gyro_bias_walk=0.0))
            i0, i1 = res.poses[0]["interval"]
            tg_ref[9:12] = tg[9:12] - (rec.gyro - twin.gyro)[i0 : i1 + 1].mean(axis=0)
        eg.append(res.gyro_theta - tg_ref)
        zg.append((res.gyro_theta - tg_ref) / res.gyro_std)
        gb.append(
            gyro_bound(
                cfg,
                cfg.acc_noise * math.sqrt(rate / acc_native),
                cfg.gyro_noise * math.sqrt(rate / gyro_native),
                usable,
            )
        )
        intervals.append(res.static_intervals)
        holds.append(len(rec.holds))
    ea, za, eg, zg, gb = map(np.array, (ea, za, eg, zg, gb))
    out = {
        "what": what,
        "seeds": seeds,
        "accel_error_over_crb_rms": rms(ea),
        "accel_error_over_crb": {k: rms(ea[:, s]) for k, s in GROUPS_A.items()},
        "gyro_error_over_bound": {k: rms(eg[:, s]) / rms(gb[:, s]) for k, s in GROUPS_G.items()},
        "z_rms": {
            **{f"accel_{k}": rms(za[:, s]) for k, s in GROUPS_A.items()},
            **{f"gyro_{k}": rms(zg[:, s]) for k, s in GROUPS_G.items()},
        },
        "intervals_mean": float(np.mean(intervals)),
        "holds_mean": float(np.mean(holds)),
        "flags": flags,
        "fit_s_median": float(np.median(seconds)),
    }
    print(f"\n{name}: {what} ({seeds} seeds)")
    print(
        f"  accel error/CRB {out['accel_error_over_crb_rms']:.3f} "
        f"{ {k: round(v, 3) for k, v in out['accel_error_over_crb'].items()} }"
    )
    print(
        f"  gyro error/bound { {k: round(v, 3) for k, v in out['gyro_error_over_bound'].items()} }"
    )
    print(f"  z RMS { {k: round(v, 3) for k, v in out['z_rms'].items()} }")
    print(
        f"  intervals {out['intervals_mean']:.1f} of {out['holds_mean']:.1f} holds; "
        f"flags {flags}; fit {out['fit_s_median'] * 1e3:.0f} ms median"
    )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=32, help="simulated sessions per quirk (32)")
    ap.add_argument("--only", nargs="*", choices=sorted(QUIRKS), help="run only these quirks")
    args = ap.parse_args()
    names = args.only or list(QUIRKS)
    t0 = time.perf_counter()
    figures = {name: run_quirk(name, args.seeds) for name in names}
    print(
        json.dumps(
            {"benchmark": "quirks", "elapsed_s": time.perf_counter() - t0, "quirks": figures}
        )
    )


if __name__ == "__main__":
    main()
