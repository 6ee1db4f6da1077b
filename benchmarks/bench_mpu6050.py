"""The MPU-6050 session of issue 8 (../shared/data/mpu6050/, MIT licence): 10 still
poses, raw counts, no time column. Prints our parameters ± 1σ next to the author's
published fit and (ours − theirs)/σ, for the pooled and the auto gyro bias, then a
final JSON line.

    .venv/bin/python benchmarks/bench_mpu6050.py

Conventions (the author's ImuCalibrationModules/imu_calibration.py): accelerometer
``a = T K (raw + bias)`` = ours; gyroscope ``w = T K (raw − bias)`` with their bias the
initial period's mean raw rate = our ``offset`` (−bias).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from station.calibration import FitOptions, calibrate  # noqa: E402
from station.recordings import load_recording  # noqa: E402

CSV = REPO.parent / "shared" / "data" / "mpu6050" / "mpu6050_calibration.csv"
AUTHOR = {
    "accelerometer": {
        "misalignment": [1.04e-5, 2.10e-6, 2.01e-6],
        "scale": [6.0201e-4, 5.9684e-4, 5.8592e-4],
        "bias": [-711.52, 358.51, 1840.13],
    },
    "gyroscope": {
        "misalignment": [-0.00997, 0.00918, -0.00291, 0.00723, -0.00984, 0.00580],
        "scale": [1.37374e-4, 1.32925e-4, 1.33944e-4],
        "offset": [-427.46, 147.95, -80.72],  # their "bias": subtracted from raw
    },
}


def main() -> None:
    rec = load_recording(CSV, rate_hz=100.0)
    out: dict = {"benchmark": "mpu6050", "samples": len(rec)}
    for gyro_bias in ("pooled", "auto"):
        res = calibrate(
            rec.t, rec.accel, rec.gyro, init_s=36.5, options=FitOptions(gyro_bias=gyro_bias)
        )
        r = res.to_record()
        print(
            f"\n== gyro bias {gyro_bias}: {r['static_intervals']} static intervals, models "
            f"accel {r['model_used']['accelerometer']}, gyro {r['model_used']['gyroscope']}; "
            f"held {[(h['sensor'], h['group']) for h in r['model_used']['held']]}"
        )
        figs: dict = {
            "static_intervals": r["static_intervals"],
            "model_used": r["model_used"],
            "flags": [f["code"] for f in r["quality"]["flags"]],
        }
        for sensor, theirs in AUTHOR.items():
            block = r[sensor]
            figs[sensor] = {}
            for group, ref in theirs.items():
                ours = np.array(block[group])
                # a held parameter's σ is null: 0 here, printed "(held)" below
                std = np.array(
                    [
                        0.0 if x is None else x
                        for x in block["std"]["bias" if group == "offset" else group]
                    ],
                    float,
                )
                z = np.where(std > 0, (ours - ref) / np.where(std > 0, std, 1), np.nan)
                figs[sensor][group] = {
                    "ours": ours.tolist(),
                    "std": std.tolist(),
                    "author": ref,
                    "z": z.tolist(),
                }
                for i, (o, s, a, zz) in enumerate(zip(ours, std, ref, z, strict=True)):
                    held = " (held)" if s == 0 else ""
                    print(
                        f"  {sensor[:5]} {group:<12}[{i}] ours {o: .6g} ± {s:.2g}{held:<7} "
                        f"author {a: .6g}   z {zz: .2f}"
                    )
            figs[sensor]["residual_rms"] = block["residual_rms"]
        out[gyro_bias] = figs
    print(json.dumps(out))


if __name__ == "__main__":
    main()
