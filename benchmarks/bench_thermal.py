"""Thermal calibration figures on simulated chamber ramps with known curves.

For each seed: a 0 → 50 °C chamber ramp (1 °C/min after a 60 s soak; the six faces
in turn, 120 s each, at 10 Hz), offsets following a known cubic plus a random-walk
drift and a linear accel scale over temperature. Compared on the same samples:

* the station's fit (:func:`station.calibration.thermal.fit_thermal`),
* ArduPilot's on-board learning replayed (:func:`ardupilot_learn`, TMAX = 50),
* PX4's on-board calibration replayed (:func:`px4_onboard_fit`, defaults),
* no thermal correction.

Residual offset after correction: over the ramp's range, relative to the middle
temperature (where the multi-position offsets are taken: the part the thermal
correction is responsible for), RMS and max over axes and a 101-point temperature grid,
pooled over seeds, for the accelerometer (m/s²) and the gyroscope (rad/s). The
firmware methods see the face changes (they assume one still pose): ArduPilot and
PX4 are also run on a one-pose ramp (``single_pose``), their intended use.

Coefficient errors against truth (c1..c3, and c0 for the gyro) about 25 °C and the
1-sigma honesty: RMS of error / sigma over seeds (want 0.8–1.25), with the drift on
(``drift=1``), on with its intensity known from a spec (``drift=1+spec``:
:class:`ThermalOptions` ``drift_walk``) and off (``drift=0``); and for boards of
``--board`` IMUs (3) through one ramp, the intensity pooled over them
(:func:`fit_thermal_imus`; ``board3,drift=…``).

Usage: ``.venv/bin/python benchmarks/bench_thermal.py [--seeds 32]``. Prints the
figures and a final JSON line.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small matrices: threads only contend
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import json
import time

import numpy as np

from drivers.simulated.thermal import (
    REFERENCE_C,
    TemperatureProfile,
    ThermalSessionConfig,
    simulate_thermal_session,
    truth_offset_relative,
)
from station.calibration.thermal import (
    SENSORS,
    StillSegment,
    ThermalOptions,
    fit_thermal,
    fit_thermal_imus,
)
from station.calibration.thermal_onboard import ardupilot_learn, px4_onboard_fit


def _concat(segments):
    return {k: np.concatenate([s[k] for s in segments]) for k in ("t", "accel", "gyro", "temp")}


def _coef_err(sim, f, sensor: str) -> tuple[np.ndarray, np.ndarray]:
    """(3, k) coefficient errors about REFERENCE_C and their 1σ (accel c1..c3, gyro c0..c3)."""
    c, cov = f.coefficients(sensor, REFERENCE_C)
    tc = (sim.truth.accel_coef if sensor == "accelerometer" else sim.truth.gyro_coef).copy()
    k0 = 1
    if sensor == "gyroscope":
        tc[:, 0] = tc[:, 0] - sim.intrinsics.gyro_bias  # static raw offset
        k0 = 0
    sd = np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
    return (c - tc)[:, k0:], sd[:, k0:]


def _coef_z(sim, f, sensor: str) -> np.ndarray:
    err, sd = _coef_err(sim, f, sensor)
    return err / sd


def run_boards(seeds: int, imus: int) -> dict:
    """Honesty with the drift intensity pooled over a board's ``imus`` IMUs (one ramp,
    each IMU its own truth: seeds 1000 + imus * board + j), drift on and off."""
    profile = TemperatureProfile(start=0.0, end=50.0, rate=1.0, soak_s=60.0)
    out = {}
    for drift in (1, 0):
        z = {s: [] for s in SENSORS}
        for board in range(seeds):
            sims = [
                simulate_thermal_session(
                    ThermalSessionConfig(
                        seed=1000 + imus * board + j,
                        profile=profile,
                        rate_hz=10.0,
                        poses=6,
                        drift=drift,
                    )
                )
                for j in range(imus)
            ]
            segs = {str(j): [StillSegment(**d) for d in sim.segments] for j, sim in enumerate(sims)}
            fits = fit_thermal_imus(segs)
            for j, sim in enumerate(sims):
                for sensor in SENSORS:
                    z[sensor].append(_coef_z(sim, fits[str(j)], sensor))
        out[f"board{imus},drift={drift}"] = {
            sensor: {
                "rms_z_by_order": np.sqrt(np.mean(np.array(v) ** 2, axis=(0, 1))).round(3).tolist(),
                "rms_z": round(float(np.sqrt(np.mean(np.array(v) ** 2))), 3),
            }
            for sensor, v in z.items()
        }
    return out


def run(seeds: int) -> dict:
    profile = TemperatureProfile(start=0.0, end=50.0, rate=1.0, soak_s=60.0)
    resid = {
        m: {s: [] for s in SENSORS}
        for m in (
            "station",
            "ardupilot",
            "px4",
            "none",
            "ardupilot_1pose",
            "px4_1pose",
            "station_1pose",
        )
    }
    z = {d: {s: [] for s in SENSORS} for d in (0, 1, "1+spec")}
    coef_err = {s: [] for s in SENSORS}
    scale_z = []
    t0 = time.perf_counter()
    for seed in range(seeds):
        for drift in (1, 0):
            for poses in (6, 1) if drift == 1 else (6,):
                cfg = ThermalSessionConfig(
                    seed=seed, profile=profile, rate_hz=10.0, poses=poses, drift=drift
                )
                sim = simulate_thermal_session(cfg)
                segs = [StillSegment(**d) for d in sim.segments]
                fit = fit_thermal(segs)
                grid = np.linspace(fit.t_min, fit.t_max, 101)
                t_cal = fit.t_center
                tag = "" if poses == 6 else "_1pose"
                if drift == 1:
                    data = _concat(sim.segments)
                    ap = ardupilot_learn(
                        data["t"], data["accel"], data["gyro"], data["temp"], tmax=49.0
                    )
                    px = px4_onboard_fit(data["t"], data["accel"], data["gyro"], data["temp"])
                    for sensor in SENSORS:
                        truth = truth_offset_relative(sim.truth, sensor, grid, t_cal)
                        st = fit.as_firmware(sensor, fit.t_center, drop_constant=False)
                        resid["station" + tag][sensor].append(truth - st.relative(grid, t_cal))
                        resid["ardupilot" + tag][sensor].append(
                            truth - ap[sensor].relative(grid, t_cal)
                        )
                        resid["px4" + tag][sensor].append(truth - px[sensor].relative(grid, t_cal))
                        if poses == 6:
                            resid["none"][sensor].append(truth)
                fits = [(drift, fit)]
                if poses == 6 and drift == 1:  # the drift intensity known from a spec
                    spec = {"accelerometer": sim.truth.accel_walk, "gyroscope": sim.truth.gyro_walk}
                    fits.append(
                        ("1+spec", fit_thermal(segs, options=ThermalOptions(drift_walk=spec)))
                    )
                for key, f in fits if poses == 6 else ():
                    for sensor in SENSORS:
                        err, sd = _coef_err(sim, f, sensor)
                        z[key][sensor].append(err / sd)
                        if key == 1:
                            coef_err[sensor].append(np.abs(err))
                    if key == 1:
                        a = fit.accelerometer
                        ok = a.scale_observable
                        scale_z.append(
                            np.where(
                                ok, (a.scale_tc - sim.truth.accel_scale_tc) / a.scale_tc_std, np.nan
                            )
                        )
    elapsed = time.perf_counter() - t0
    out: dict = {"seeds": seeds, "elapsed_s": round(elapsed, 1), "residual": {}, "honesty": {}}
    for method, per in resid.items():
        out["residual"][method] = {}
        for sensor, arrs in per.items():
            r = np.abs(np.array(arrs))
            out["residual"][method][sensor] = {
                "rms": float(np.sqrt(np.mean(r**2))),
                "max": float(r.max()),
            }
    for drift, per in z.items():
        out["honesty"][f"drift={drift}"] = {
            sensor: {
                "rms_z_by_order": np.sqrt(np.mean(np.array(v) ** 2, axis=(0, 1))).round(3).tolist(),
                "rms_z": round(float(np.sqrt(np.mean(np.array(v) ** 2))), 3),
            }
            for sensor, v in per.items()
        }
    sz = np.array(scale_z)
    out["honesty"]["accel_scale_tc"] = round(float(np.sqrt(np.nanmean(sz**2))), 3)
    out["coefficient_error_median"] = {
        s: np.median(np.array(v), axis=(0, 1)).tolist() for s, v in coef_err.items()
    }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=32)
    ap.add_argument("--board", type=int, default=3, help="IMUs per board for the pooled rows")
    args = ap.parse_args()
    out = run(args.seeds)
    if args.board > 1:
        out["honesty"].update(run_boards(args.seeds, args.board))
    print(f"seeds {out['seeds']}, {out['elapsed_s']} s")
    print("residual offset over the range after correction (relative to mid-range), pooled:")
    for method, per in out["residual"].items():
        a, g = per["accelerometer"], per["gyroscope"]
        print(
            f"  {method:16s} accel rms {a['rms']:.2e} max {a['max']:.2e} m/s²   "
            f"gyro rms {g['rms']:.2e} max {g['max']:.2e} rad/s"
        )
    print("1-sigma honesty, RMS of error/sigma (want 0.8..1.25):")
    for key, per in out["honesty"].items():
        print(f"  {key}: {per}")
    print("median |coefficient error| (c1..c3 accel; c0..c3 gyro), about 25 °C:")
    for s, v in out["coefficient_error_median"].items():
        print(f"  {s}: {np.array(v)}")
    print(json.dumps({"bench": "thermal", **out}))


if __name__ == "__main__":
    main()
